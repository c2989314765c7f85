"""Every shipped experiment file of at most 4 cohorts runs at toy size (the others only load,
expand and validate: tests/test_config.py). Toy size: 200 steps, 2 seeds, and the files'
single-robot cohorts only (their sweep axes, learning values and parents are what is tested
here; longer chains compile the same program with larger arrays)."""

import pytest

from pimax import config, results
from pimax.engine import api, plan as plan_mod
from tests.conftest import ROOT

pytestmark = pytest.mark.slow

TOY_SIZE = ["steps=200", "chunk=100", "checkpoint_every=200", "seeds=2", "metrics.traj_every=1",
            "metrics.null_shifts=2", "robots=[1]"]
SMALL = [p for p in sorted((ROOT / "configs").glob("*.toml")) + sorted((ROOT / "sweeps").glob("*.toml"))
         if len(plan_mod.make_plan(config.load(p)).cohorts) <= 4]


def test_the_small_files_are_the_ones_expected():
  assert sorted(f"{p.parent.name}/{p.name}" for p in SMALL) == [
      "configs/default.toml", "configs/incremental.toml", "configs/schedules.toml", "configs/upscaling.toml",
      "sweeps/embodiment.toml", "sweeps/seeds.toml"]


@pytest.fixture(scope="module")
def parent(tmp_path_factory):
  """Learned 1-2 runs (4 bins) for the files that branch from a parent (incremental: combined
  from split; upscaling: 8 bins from 4)."""
  out = tmp_path_factory.mktemp("parent") / "paper"
  exp = config.load(ROOT / "configs" / "paper.toml", TOY_SIZE + ["robots=[1]", 'control=["split"]'])
  api.run(exp, out, quiet=True)
  return out


@pytest.mark.parametrize("path", [p for p in SMALL if p.name != "default.toml"], ids=lambda p: p.name)
def test_a_small_file_runs_at_toy_size(path, parent, tmp_path):
  sets = list(TOY_SIZE)
  if config.load(path).init.parent:
    sets.append(f'init.parent="{parent}"')
  exp = config.load(path, sets)
  plan, rows, _ = api.run(exp, tmp_path / exp.name, quiet=True)
  res = results.load(tmp_path / exp.name)
  assert len(res.rows) == len(plan.runs) and all(r["status"] == "ok" for r in res.rows)
  for key in exp.sweep_axes():  # every sweep value made it into its runs
    assert {r[key] for r in res.rows} == set(exp.sweep_axes()[key])
