"""analyze, report and the incremental (combined-from-split) initialisation on a tiny real run."""

import json

import numpy as np
import pytest

from pimax import config
from pimax.engine import runner
from pimax.report import report

TINY = dict(name="tiny", robots=[1], control=["split", "combined"], bins=[4], seeds=3, steps=1000, chunk=500,
            checkpoint_every=500, metrics=dict(log_every=250, record_window=1000, coverage_window=250,
                                               traj_head=500, traj_tail=500))


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
  base = tmp_path_factory.mktemp("report")
  runner.run(config.from_dict(TINY), base / "tiny", quiet=True)
  return base


def test_incremental_init_is_the_product_policy_at_step_0(tiny):
  inc = dict(TINY, name="inc", control=["combined"], steps=500, checkpoint_every=500,
             init=dict(parent=str(tiny / "tiny"), combine_split=True))
  e, states, (rows, _) = runner.run(config.from_dict(inc), tiny / "inc", quiet=True)
  with np.load(tiny / "tiny" / "cohort_0.npz") as z:  # cohort 0 is 1-2 (split)
    split_alpha = z["alpha"]
  with np.load(tiny / "inc" / "seed.npz") as s:
    seeded = s["alpha_0"]  # (runs, 1, 16, 16)
  for j in range(3):
    left, right = split_alpha[j, 0], split_alpha[j, 1]
    want = np.einsum("lm,rn->rlnm", left, right).reshape(16, 16)  # s = s_l + 4 s_r, a likewise
    np.testing.assert_allclose(seeded[j, 0], want, rtol=1e-6)
    np.testing.assert_allclose(seeded[j, 0][1 + 4 * 2, 3 + 4 * 0], left[1, 3] * right[2, 0], rtol=1e-6)
  assert all("l2_from_seed" in r and float(r["l2_from_seed"]) > 0 for r in rows)
  cfg = json.loads((tiny / "inc" / "config.json").read_text())
  assert cfg["experiment"]["init"]["combine_split"] is True and cfg["parent"]["step"] == 1000


def test_analyze_and_report_make_every_figure_and_the_findings(tiny):
  runner.analyze(tiny / "tiny", steps=500, quiet=True)
  with np.load(tiny / "tiny" / "analysis" / "cohort_0.npz") as z:
    assert z["sensors"].shape == (3, 500, 2) and z["actions"].shape == (3, 500, 2)
    with np.load(tiny / "tiny" / "cohort_0.npz") as parent:
      np.testing.assert_array_equal(z["alpha"], parent["alpha"])  # frozen: the policy did not move
  if not (tiny / "inc" / "summary.csv").is_file():
    pytest.skip("needs test_incremental_init_is_the_product_policy_at_step_0")
  out = report.report(tiny / "tiny", tiny / "inc")
  expected = {"intrinsic_pi.png", "trajectories.png", "coverage_entropy.png", "windowed_coverage.png",
              "policies.png", "transients.png"}
  assert expected <= set(out["figures"])
  for name in expected:
    assert (tiny / "tiny" / "figures" / name).stat().st_size > 5_000, name
  found = json.loads((tiny / "tiny" / "findings.json").read_text())
  names = [f["finding"][:2] for f in found]
  assert names[0] == "1:" and "2:" in names and "3:" in names and "4a" in names and "4b" in names
  for f in found:
    assert set(f) >= {"finding", "held", "statistic", "p_value"} and isinstance(f["held"], bool)
  md = (tiny / "tiny" / "report.md").read_text()
  assert "| 1-2 | 3 |" in md and "| 1-1 | 3 |" in md and "![transients.png](figures/transients.png)" in md


def test_sweep_report_plots_against_the_swept_values(tmp_path):
  exp = dict(TINY, name="sweep", control=["split"], seeds=2, physics={"torque_limit": [0.0015, 0.004]})
  runner.run(config.from_dict(exp), tmp_path / "sweep", quiet=True)
  out = report.report(tmp_path / "sweep")
  assert {"sweep_torque_limit.png", "sweep_wheel_lag.png"} <= set(out["figures"])
