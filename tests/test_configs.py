"""Every shipped experiment file runs at toy size (tests/test_config.py checks what each one
plans). Toy size: 200 steps, 2 seeds, and the files' single-robot cohorts only, at most 8 bins
(their sweep axes, learning values and parents are what is tested here; longer chains and more
bins compile the same program with larger arrays)."""

import pytest

from pimax import config, results
from pimax.engine import api
from tests.helpers import ROOT

pytestmark = pytest.mark.slow

TOY_SIZE = ["steps=200", "chunk=100", "checkpoint_every=200", "seeds=2", "metrics.null_shifts=2", "robots=[1]"]
SHIPPED = sorted((ROOT / "configs").glob("*.toml")) + sorted((ROOT / "sweeps").glob("*.toml"))


def _toy(path, extra=()):
  exp = config.load(path)
  sets = TOY_SIZE + [f"metrics.traj_every={min(exp.metrics.traj_every, 4)}"] + list(extra)
  if max(exp.bins) > 8:
    sets.append(f"bins={[b for b in exp.bins if b <= 8]}")
  return config.load(path, sets)


@pytest.fixture(scope="module")
def parent(tmp_path_factory):
  """Learned 1-2 runs (4 bins) for the files that branch from a parent (incremental: combined
  from split; upscaling: 8 bins from 4)."""
  out = tmp_path_factory.mktemp("parent") / "paper"
  exp = _toy(ROOT / "configs" / "paper.toml", ['control=["split"]'])
  api.run(exp, out, quiet=True)
  return out


@pytest.mark.parametrize("path", [p for p in SHIPPED if p.name != "default.toml"], ids=lambda p: p.name)
def test_a_shipped_file_runs_at_toy_size(path, parent, tmp_path):
  exp = _toy(path, [f'init.parent="{parent}"'] if config.load(path).init.parent else [])
  plan, rows, _ = api.run(exp, tmp_path / exp.name, quiet=True)
  res = results.load(tmp_path / exp.name)
  assert len(res.rows) == len(plan.runs) and all(r["status"] == "ok" for r in res.rows)
  for key in exp.sweep_axes():  # every sweep value made it into its runs
    assert {r[key] for r in res.rows} == set(exp.sweep_axes()[key])
  assert {(r["control"], r["bins"]) for r in res.rows} == {(c, b) for c in exp.control for b in exp.bins}
  z = res.cohorts[0].arrays()  # traj_every > 1 keeps every n-th position, the first at step 0
  assert z["traj_head"].shape[1] == -(-min(exp.metrics.traj_head, 200) // exp.metrics.traj_every)
