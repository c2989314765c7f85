"""analyze, report, animate and the incremental (combined-from-split) initialisation on the toy."""

import json

import numpy as np
import pytest

from pimax import config, results
from pimax.engine import api
from pimax.report import animate, report
from tests.conftest import TOY, npz

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def studied(toy, tmp_path_factory):
  """The toy, its analysis run, and an incremental experiment seeded from its split runs."""
  path, out = toy
  api.analyze(out, steps=200, quiet=True)
  inc = tmp_path_factory.mktemp("inc") / "inc"
  exp = config.from_dict(dict(TOY, name="inc", control=["combined"], steps=200, checkpoint_every=200,
                              init=dict(parent=str(out), combine_split=True)))
  api.run(exp, inc, quiet=True)
  return out, inc


def test_incremental_init_is_the_product_policy_at_step_0(studied):
  out, inc = studied
  split_alpha = npz(out / "cohort_0.npz")["alpha"]  # cohort 0 is 1-2/b3 (split)
  seeded = npz(inc / "seed.npz")["alpha_0"]  # (runs, 1, 9, 9)
  for j in range(2):
    left, right = split_alpha[j, 0], split_alpha[j, 1]
    want = np.einsum("lm,rn->rlnm", left, right).reshape(9, 9)  # s = s_l + 3 s_r, a likewise
    np.testing.assert_allclose(seeded[j, 0], want, rtol=1e-6)
    np.testing.assert_allclose(seeded[j, 0][1 + 3 * 2, 2 + 3 * 0], left[1, 2] * right[2, 0], rtol=1e-6)
  rows = results.load(inc).rows
  assert all(r["l2_from_seed"] > 0 for r in rows)
  meta = json.loads((inc / "config.json").read_text())
  assert meta["experiment"]["init"]["combine_split"] is True and meta["parent"]["step"] == 400


def test_analysis_freezes_the_policies_and_records_every_robot(studied):
  out, _ = studied
  z = npz(out / "analysis" / "cohort_0.npz")
  assert z["sensors"].shape == (2, 200, 2) and z["actions"].shape == (2, 200, 2)
  assert z["positions"].shape == (2, 200, 1, 2)
  np.testing.assert_array_equal(z["alpha"], npz(out / "cohort_0.npz")["alpha"])  # frozen


def test_report_makes_every_figure_and_finds_for_3_bins(studied):
  out, inc = studied
  made = report.report(out, inc)
  expected = {"intrinsic_pi.png", "trajectories.png", "coverage_entropy.png", "windowed_coverage.png",
              "policies.png", "transients.png", "recorded_pi.png"}
  assert expected <= set(made["figures"])
  for name in expected:
    assert (out / "figures" / name).stat().st_size > 5_000, name
  found = json.loads((out / "findings.json").read_text())
  names = [f["finding"][:2] for f in found]
  # The toy has 3 bins: its configurations are found by (robots, control, bins), not by label.
  assert names[0] == "1:" and "2:" in names and "3:" in names and "4a" in names and "4b" in names
  two = next(f for f in found if f["finding"].startswith("2:"))
  assert "log2 3" in two["finding"] and len(two["ci"]) == 2 and 0 <= two["p_value"] <= 1
  for f in found:
    assert set(f) >= {"finding", "held", "statistic", "p_value", "ci", "summary"} and isinstance(f["held"], bool)
  md = (out / "report.md").read_text()
  assert "| 1-2/b3 | 2 |" in md and "| 1-1/b3 | 2 |" in md and "![transients.png](figures/transients.png)" in md
  assert "null" in md and "p 0 " not in md


def test_animation_of_the_learned_chains(studied, tmp_path):
  out, _ = studied
  gif = animate.animate(out, tmp_path / "chains.gif", seconds=5.0, frames=10)
  data = gif.read_bytes()
  assert data[:6] in (b"GIF89a", b"GIF87a") and len(data) > 10_000


def test_slim_keeps_what_the_figures_and_the_animation_need(studied, tmp_path):
  out, _ = studied
  copy = tmp_path / "slim"
  import shutil
  shutil.copytree(out, copy)
  info = results.slim(copy, keep_runs=1, keep_steps=50)
  assert not (copy / "checkpoints").exists() and not (copy / "analysis" / "checkpoints").exists()
  assert npz(copy / "analysis" / "cohort_0.npz")["positions"].shape == (1, 50, 1, 2)
  np.testing.assert_array_equal(npz(copy / "cohort_0.npz")["alpha"], npz(out / "cohort_0.npz")["alpha"])
  assert info["removed"] == ["checkpoints", "analysis/checkpoints"]
  assert "transients.png" in report.report(copy)["figures"]
  assert animate.animate(copy, tmp_path / "a.gif", seconds=4.0, frames=5).stat().st_size > 1000


def test_sweep_report_plots_against_the_swept_values_and_the_wheel_lag(tmp_path):
  exp = dict(TOY, name="sweep", control=["split"], physics={"torque_limit": [0.0015, 0.004]})
  api.run(config.from_dict(exp), tmp_path / "sweep", quiet=True)
  res = results.load(tmp_path / "sweep")
  lags = [p["wheel_lag"] for p in res.meta["physics"]]
  assert lags[0] < lags[1]  # a weaker motor follows a command step more slowly
  made = report.report(tmp_path / "sweep")
  assert {"sweep_physics.torque_limit.png", "sweep_wheel_lag.png"} <= set(made["figures"])
