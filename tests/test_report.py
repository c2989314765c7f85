"""The report: its findings on synthetic results whose answer is known (held and not held), its
figures by what they plot, and analyze, report, animate and the incremental
(combined-from-split) initialisation on the toy."""

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from pimax import config, results
from pimax.core.rule import LearnerState
from pimax.engine import api
from pimax.engine.finals import Finals
from pimax.report import against, animate, claims, figures, report, stats
from tests.helpers import TOY, npz

LOGS = 4


def _synthetic(d, *, rise=True, single_pi=1.95, split_cov=3.0, combined_cov=2.0, torque=None, frozen=False,
               robots=(1, 3), control=("split", "combined"), bins=(4,), estimator="float64-counts"):
  """A results directory written through `results.write` from made-up arrays: 1-2, 1-1, 3-6,
  3-3 (or ``robots`` × ``control``) with 8 seeds; intrinsic PI that rises (or falls), 1-2 ending at ``single_pi`` bits,
  windowed coverage ``split_cov`` (split) and ``combined_cov`` (combined) plus noise; with
  ``torque`` a physics sweep of those torque limits, where only the first point rises."""
  data = dict(name="syn", robots=list(robots), control=list(control), bins=list(bins), seeds=8, steps=400, chunk=100,
              checkpoint_every=400, metrics=dict(log_every=100, coverage_window=100, record_window=400,
                                                 traj_head=10, traj_tail=10, null_shifts=3),
              learning=dict(frozen=frozen))
  if torque:
    data["physics"] = dict(torque_limit=torque)
  exp = config.from_dict(data)
  meta = dict(schema_version=config.SCHEMA_VERSION, experiment=exp.to_dict(),
              layout=dict(simulator="mujoco", backend="cpu", device_count=1),
              physics=[dict(point, timestep=0.01, substeps=10, arena_side=8.0, wheel_lag=0.5 + 0.1 * i)
                       for i, point in enumerate(exp.physics_points())], software=dict(device="cpu"),
              simulator=dict(resolved="mujoco", why="made up", where="made-up data"),
              estimators=dict(recorded_pi=estimator),
              cohorts=[dict(index=i, robots=k[0], control=k[1], bins=k[2], runs=[r.index for r in v])
                       for i, (k, v) in enumerate(exp.cohorts().items())])
  results.write_config(d, meta)
  cohorts = results.cohorts_of(exp, meta)
  rng = np.random.default_rng(0)
  saved, finals = [], []
  for c in cohorts:
    n, C, S = c.size, c.n_ctrl, c.n_states
    end = single_pi if (c.robots, c.control) == (1, "split") else 0.6 * c.bound
    first = 0.1 * np.ones(n)
    last = end + 0.01 * rng.standard_normal(n)
    if not rise:
      first, last = last, first
    if torque:  # only the first torque limit's runs learn
      late = np.array([dict(r.physics)["torque_limit"] != torque[0] for r in c.runs])
      last = np.where(late, first - 0.01, last)
    pi = np.linspace(first, last, LOGS).T[:, :, None].repeat(C, -1).astype(np.float32)
    cov = (split_cov if c.control == "split" else combined_cov) + 0.05 * rng.standard_normal((n, LOGS))
    saved.append(
      SimpleNamespace(  # what results.write reads of a SavedCohort
        pi_log=pi,
        j_log=pi,
        cov_log=np.full((n, LOGS), 5.0, np.float32),
        win_log=cov.astype(np.float32),
        traj_head=rng.uniform(-1, 1, (n, 10, 2)).astype(np.float32),
        traj_tail=rng.uniform(-2, 2, (n, 10, 2)).astype(np.float32),
        cov_counts=np.ones((n, 400), np.int32),
        failed_at=np.full(n, -1, np.int32),
        learner=LearnerState(
          alpha=np.full((n, C, S, S), 1.0 / S, np.float32),
          p=np.full((n, C, S), 1.0 / S),
          delta=np.full((n, C, S, S, S), 1.0 / S),
          n=np.full((n, C), 400),
          n_sa=np.zeros((n, C, S, S), np.int32),
        ),
      )
    )
    rec = 3.0 + 0.1 * rng.standard_normal((n, c.robots))
    finals.append(Finals(rec, rec + 0.01, np.full((n, c.robots, 3), 0.05), np.full((n, c.robots, 3), 0.01)))
  results.write(d, exp, cohorts, saved, finals, [None] * len(cohorts))
  return results.load(d)


def _held(found):
  return {f["finding"]: f["held"] for f in found}


def test_findings_hold_where_the_made_up_data_say_so(tmp_path):
  held = _held(claims.findings(_synthetic(tmp_path / "a")))
  assert held == {
      "1: the rule raises the intrinsic PI in every configuration": True,
      "2: the single robot with split control (1-2) gets close to its bound log2 4": True,
      "3: 1-2 explores more than 1-1 (windowed coverage entropy)": True,
      "3: 3-6 explores more than 3-3 (windowed coverage entropy)": True,
      "3: 3-6 explores more than 1-2 (windowed coverage entropy)": False,  # the same coverage by construction
  }


def test_findings_do_not_hold_where_the_made_up_data_say_not(tmp_path):
  found = claims.findings(_synthetic(tmp_path / "b", rise=False, single_pi=1.2, split_cov=2.0, combined_cov=3.0))
  held = _held(found)
  assert not any(held.values()), held
  two = next(f for f in found if f["finding"].startswith("2:"))
  assert two["statistic"] == pytest.approx(0.1 / 2, abs=0.01)  # falling: 1-2 ends where the others start, 0.1 bits
  assert two["ci"][1] < 0.9


def test_a_physics_sweep_is_reported_per_point_and_an_analysis_run_for_exploration_only(tmp_path):
  res = _synthetic(tmp_path / "c", torque=[0.002, 0.004])
  found = claims.findings(res)
  one = {f["finding"]: f["held"] for f in found if f["finding"].startswith("1:")}
  assert one == {"1: the rule raises the intrinsic PI in every configuration (torque_limit=0.002)": True,
                 "1: the rule raises the intrinsic PI in every configuration (torque_limit=0.004)": False}
  labels = [line.split("|")[1].strip() for line in report.table(res).splitlines()[2:]]
  assert labels[:2] == ["1-2, torque_limit=0.002", "1-2, torque_limit=0.004"] and len(labels) == 8
  frozen = claims.findings(_synthetic(tmp_path / "d", frozen=True))
  assert {f["finding"][:2] for f in frozen} == {"3:"}


def test_a_comparison_repeated_over_a_sweeps_points_is_corrected_by_holm(tmp_path):
  """One family per comparison over the points: its Holm p, and a reading that says whether the
  correction keeps it and, where the test fails, "not shown" with the seed count."""
  res = _synthetic(tmp_path / "h", torque=[0.002, 0.004, 0.008])
  found = claims.findings(res)
  three = [f for f in found if f["finding"].startswith("3: 1-2 explores more than 1-1")]
  assert len(three) == 3 and {f["family_size"] for f in three} == {3}
  np.testing.assert_allclose([f["p_holm"] for f in three], stats.holm([f["p_value"] for f in three]))
  one = [f for f in found if f["finding"].startswith("1:")]
  assert [f["held"] for f in one] == [True, False, False]
  assert [claims.verdict(f, 8) for f in one][1:] == ["not shown (8 seeds)"] * 2
  f = dict(three[0], held=True, held_holm=False)
  assert claims.verdict(f, 8) == "held alone, not under Holm over 3"
  assert claims.verdict(dict(f, held_holm=True), 8) == "**held**, also under Holm over 3"
  from pimax.app import cli
  assert cli.main(["report", str(res.dir)]) == 0
  md = (res.dir / "report.md").read_text()
  assert "| finding | test | reading | result | p | Holm p (of) |" in md and "not shown (8 seeds)" in md
  assert f"| {claims.fmt_p(three[0]['p_holm'])} (3) |" in md


def test_findings_come_in_the_order_of_the_swept_values(tmp_path):
  found = claims.findings(_synthetic(tmp_path / "o", robots=[1], control=["split"], bins=[12, 3, 30],
                                     torque=[0.002, 1e-05]))
  order = [f["finding"].split(" (bins ")[1] for f in found if f["finding"].startswith("1:")]
  assert order == ["3) (torque_limit=1e-05)", "3) (torque_limit=0.002)", "12) (torque_limit=1e-05)",
                   "12) (torque_limit=0.002)", "30) (torque_limit=1e-05)", "30) (torque_limit=0.002)"]


def test_directories_that_ran_parts_of_a_sweep_apart_are_reported_as_one(tmp_path):
  torque = [0.002, 0.004]
  single = _synthetic(tmp_path / "single", robots=[1], control=["split"], split_cov=2.0, torque=torque,
                      estimator="float32-sorted")
  chains = _synthetic(tmp_path / "chains", robots=[3], control=["split"], split_cov=3.0, torque=torque)
  vs = "3: 3-6 explores more than 1-2 (windowed coverage entropy)"
  assert not any(f["finding"].startswith(vs) for f in claims.findings(chains))  # no 1-2 to compare with
  joined = results.join(chains, single)
  assert [c.label for c in joined.cohorts] == ["1-2", "3-6"] and joined.robots == (1, 3)
  assert joined.exp == chains.exp and joined.parts == (chains, single)
  assert len(joined.rows) == 32 and joined.dir == chains.dir
  held = _held(claims.findings(joined))
  assert held[f"{vs} (torque_limit=0.002)"] and held[f"{vs} (torque_limit=0.004)"]
  assert held["2: the single robot with split control (1-2) gets close to its bound log2 4 (torque_limit=0.002)"]
  from pimax.app import cli
  assert cli.main(["report", str(chains.dir), "--with", str(single.dir)]) == 0
  assert _held(json.loads((chains.dir / "findings.json").read_text())) == held
  md = (chains.dir / "report.md").read_text()
  assert "| 1-2, torque_limit=0.002 | 8 |" in md and f"from {single.dir}" in md
  assert (f"The parts computed it differently (the two agree to within ~1e-6 bits on a 5·10^5-step record): "
          f"{chains.dir}: float64, from the histogram's counts; {single.dir}: float32, summed over the sorted codes "
          f"(an earlier pimax).") in md
  other = _synthetic(tmp_path / "other", robots=[1], control=["split"], torque=[0.002])
  with pytest.raises(results.NotResults, match="they differ in physics; only name, robots"):
    results.join(chains, other)
  with pytest.raises(results.NotResults, match="1-2: in more than one of"):
    results.join(single, single)


def test_a_join_validates_its_parts_not_their_union(tmp_path):
  """Split bins 3 and 16 beside combined bins 3 and 8: each part is an experiment, their union
  (combined with bins 16) is not one, and the join reports all four configurations."""
  split = _synthetic(tmp_path / "split", robots=[1], control=["split"], bins=(3, 16))
  combined = _synthetic(tmp_path / "combined", robots=[1], control=["combined"], bins=(3, 8))
  with pytest.raises(config.ConfigError, match="bins=16 with control='combined'"):
    config.with_values(split.exp, dict(control=["split", "combined"]))
  joined = results.join(split, combined)
  assert [c.label for c in joined.cohorts] == ["1-2/b3", "1-2/b16", "1-1/b3", "1-1/b8"]
  assert joined.bins == (3, 16, 8) and joined.controls == ("split", "combined")
  report.report(split.dir, joined=(combined.dir,))
  assert "| 1-1/b8 |" in (split.dir / "report.md").read_text()


def test_rows_are_read_only_and_the_lag_column_is_new_rows(tmp_path):
  res = _synthetic(tmp_path / "r", robots=[1], control=["split"], torque=[0.002, 0.004])
  with pytest.raises(TypeError):
    res.rows[0]["intrinsic_pi_final"] = 0.0
  lagged = report._lags(res)
  assert [r["wheel_lag"] for r in lagged[:1]] == [0.5] and "wheel_lag" not in res.rows[0]
  assert {r["wheel_lag"] for r in lagged} == {0.5, 0.6}


def test_figures_plot_the_data_they_are_given(tmp_path, monkeypatch):
  res = _synthetic(tmp_path / "e")
  drawn = []
  monkeypatch.setattr(figures, "save", lambda fig, path: drawn.append(fig))
  pi = [c.arrays()["intrinsic_pi"] for c in res.cohorts]
  figures.intrinsic_pi(tmp_path / "x.png", [c.spec for c in res.cohorts], pi, 100, 0.1, 400)
  ax = drawn[-1].axes[0]
  median = next(line for line in ax.get_lines() if line.get_label().startswith("mean over controllers"))
  np.testing.assert_allclose(median.get_ydata(), np.nanmedian(pi[0].mean(-1), 0), rtol=1e-6)
  np.testing.assert_allclose(median.get_xdata(), np.arange(1, LOGS + 1) * 100 * 0.1 / 60)  # minutes
  assert ax.get_ylim()[1] == pytest.approx(math.log2(4) * 1.08)
  assert ax.get_title() == "1-2: 8 seeds, bound 2.00 bits"
  swept = _synthetic(tmp_path / "e2", torque=[0.002, 0.004])  # a sweep's points share a cohort: pooled runs
  figures.intrinsic_pi(tmp_path / "x2.png", [c.spec for c in swept.cohorts],
                       [c.arrays()["intrinsic_pi"] for c in swept.cohorts], 100, 0.1, 400)
  assert drawn[-1].axes[0].get_title() == "1-2: 16 runs (8 seeds × 2 points of the sweep, pooled), bound 2.00 bits"
  figures.recorded_pi(tmp_path / "y.png", res)
  from matplotlib.container import BarContainer
  bars = [b for b in drawn[-1].axes[0].containers if isinstance(b, BarContainer)]
  heights = {b.get_label(): [r.get_height() for r in b] for b in bars}
  assert heights["plug-in"] == pytest.approx([np.mean(results.finite(c.rows, "recorded_pi")) for c in res.cohorts])
  assert heights["Miller–Madow null"] == pytest.approx([0.01] * 4) and heights["plug-in null (pairing broken)"] == \
      pytest.approx([0.05] * 4)


def test_the_seeds_figures_draw_the_runs_and_the_ci_of_their_mean(tmp_path, monkeypatch):
  drawn = []
  monkeypatch.setattr(figures, "save", lambda fig, path: drawn.append(fig))
  pi = np.random.default_rng(9).normal(1.9, 0.05, 64)
  rows = [dict(intrinsic_pi_final=float(v)) for v in pi] + [dict(intrinsic_pi_final="")]  # a failed run: no value
  figures.seeds(tmp_path / "h.png", tmp_path / "c.png", rows)
  hist, ci = drawn
  assert sum(p.get_height() for p in hist.axes[0].patches) == 64
  assert hist.axes[0].get_legend().get_texts()[0].get_text() == "64 seeds"
  line = ci.axes[0].get_lines()[0]
  ns = line.get_xdata()
  assert ns[0] == 4 and ns[-1] == 64
  from pimax.report import stats
  np.testing.assert_allclose(line.get_ydata(), [stats.mean_ci(pi[:n])[1] for n in ns])
  ci.canvas.draw()
  labels = [t.get_text() for t in ci.axes[0].get_xticklabels() + ci.axes[0].get_yticklabels() if t.get_text()]
  assert labels and not any("×" in t or "^" in t or "$" in t for t in labels), labels  # plain numbers
  assert {"5", "10", "20", "50"} <= set(labels)


def test_the_coverage_time_axes_are_labelled_in_plain_minutes(tmp_path, monkeypatch):
  drawn = []
  monkeypatch.setattr(figures, "save", lambda fig, path: drawn.append(fig))
  res = _synthetic(tmp_path / "c")
  figures.coverage(tmp_path / "a.png", tmp_path / "b.png", res)
  for fig in drawn:
    fig.canvas.draw()
    labels = [t.get_text() for t in fig.axes[0].get_xticklabels() if t.get_text()]
    assert labels and all(t.replace(".", "").isdigit() for t in labels), labels


def test_report_writes_the_table_findings_and_figures(tmp_path):
  res = _synthetic(tmp_path / "f")
  made = report.report(res.dir)
  assert {"intrinsic_pi.png", "trajectories.png", "policies.png", "recorded_pi.png"} <= set(made["figures"])
  md = (res.dir / "report.md").read_text()
  row = next(line for line in md.splitlines() if line.startswith("| 1-2 |")).split("|")
  assert row[2].strip() == "8" and row[3].strip().startswith("1.95")  # seeds, final intrinsic PI
  assert row[6].strip().startswith("3.0") and row[7].strip() == "0.050 ± 0.000"  # plug-in and its null
  found = json.loads((res.dir / "findings.json").read_text())
  assert found == made["findings"] and all(isinstance(f["held"], bool) for f in found)


# ------------------------------------------------------------------ on the toy (the engine's output)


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
  seeded = results.read_seed(inc)[0]["alpha"]  # (runs, 1, 9, 9)
  for j in range(2):
    left, right = split_alpha[j, 0], split_alpha[j, 1]
    want = np.einsum("lm,rn->rlnm", left, right).reshape(9, 9)  # s = s_l + 3 s_r, a likewise
    np.testing.assert_allclose(seeded[j, 0], want, rtol=1e-6)
    np.testing.assert_allclose(seeded[j, 0][1 + 3 * 2, 2 + 3 * 0], left[1, 2] * right[2, 0], rtol=1e-6)
  rows = results.load(inc).rows
  final = npz(inc / "cohort_0.npz")["alpha"]
  for j, r in enumerate(rows):
    assert r["l2_from_seed"] == pytest.approx(np.linalg.norm(final[j, 0] - seeded[j, 0]), rel=1e-5) and \
        r["l2_from_seed"] > 0
  meta = json.loads((inc / "config.json").read_text())
  assert meta["experiment"]["init"]["combine_split"] is True and meta["parent"]["step"] == 400


def test_analysis_freezes_the_policies_and_records_every_robot(studied):
  out, _ = studied
  z = npz(out / "analysis" / "cohort_0.npz")
  assert z["sensors"].shape == (2, 200, 2) and z["actions"].shape == (2, 200, 2)
  assert z["positions"].shape == (2, 200, 1, 2)
  np.testing.assert_array_equal(z["alpha"], npz(out / "cohort_0.npz")["alpha"])  # frozen
  assert np.abs(z["sensors"]).max() <= 1 and np.ptp(z["positions"][0, :, 0, 0]) > 0.01  # it drove


def test_report_of_the_toy_finds_for_3_bins_and_draws_transients(studied):
  out, inc = studied
  made = report.report(out, inc)
  assert {"transients.png", "recorded_pi.png"} <= set(made["figures"])
  names = [f["finding"][:2] for f in made["findings"]]
  # The toy has 3 bins: its configurations are found by (robots, control, bins), not by label.
  assert names[0] == "1:" and "2:" in names and "3:" in names and "4a" in names and "4b" in names
  two = next(f for f in made["findings"] if f["finding"].startswith("2:"))
  rows = results.load(out).rows
  frac = np.mean([r["intrinsic_pi_final"] for r in rows if r["label"] == "1-2/b3"]) / math.log2(3)
  assert "log2 3" in two["finding"] and two["statistic"] == pytest.approx(frac)
  md = (out / "report.md").read_text()
  assert "| 1-2/b3 | 2 |" in md and "![transients.png](figures/transients.png)" in md


def test_animation_and_still_of_the_learned_chains(studied, tmp_path, capsys):
  out, _ = studied
  gif = animate.animate(out, tmp_path / "chains.gif", seconds=5.0, frames=10, progress=True)
  err = capsys.readouterr().err  # the command line's: a line, then a bar of the frames
  assert f"animate: 2 panels from {out}/analysis, 10 frames (5 simulated s)" in err and "10/10" in err, err
  data = gif.read_bytes()
  assert data[:6] in (b"GIF89a", b"GIF87a") and len(data) > 10_000
  png = animate.animate(out, tmp_path / "still.png", still=3.0)
  assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
  with pytest.raises(ValueError, match=r"--still 99.0: allowed are 0 <= T < 20 s"):
    animate.animate(out, tmp_path / "x.png", still=99.0)
  with pytest.raises(ValueError, match=r"^--seconds -1.0: must be > 0$"):
    animate.animate(out, tmp_path / "x.gif", seconds=-1.0)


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


@pytest.mark.slow
def test_sweep_report_plots_against_the_swept_values_and_the_wheel_lag(tmp_path):
  exp = dict(TOY, name="sweep", control=["split"], physics={"torque_limit": [0.0015, 0.004]})
  api.run(config.from_dict(exp), tmp_path / "sweep", quiet=True)
  res = results.load(tmp_path / "sweep")
  lags = [p["wheel_lag"] for p in res.meta["physics"]]
  assert lags[0] < lags[1]  # a weaker motor follows a command step more slowly
  made = report.report(tmp_path / "sweep")
  assert {"sweep_physics.torque_limit.png", "sweep_wheel_lag.png"} <= set(made["figures"])


def test_slim_can_keep_one_trajectory_per_cohort_or_the_summary_only(studied, tmp_path):
  import shutil
  out, _ = studied
  one, none = tmp_path / "one", tmp_path / "none"
  shutil.copytree(out, one)
  shutil.copytree(out, none)
  info = results.slim(one, trajectories=1)
  assert npz(one / "cohort_0.npz")["traj_tail"].shape[0] == 1 and npz(one / "cohort_0.npz")["alpha"].shape[0] == 2
  assert "cohort_0.npz: traj_head, traj_tail of the first 1 run(s) only" in info["trimmed"]
  assert npz(one / "analysis" / "cohort_0.npz")["traj_tail"].shape[0] == 1
  assert npz(none / "analysis" / "cohort_0.npz")["traj_tail"].shape[0] == 2  # untouched without the option
  assert "trajectories.png" in report.report(one)["figures"]
  model = tmp_path / "model"
  shutil.copytree(out, model)
  info = results.slim(model, trajectories=1, model=False)
  assert "delta" not in npz(model / "cohort_0.npz") and "alpha" in npz(model / "cohort_0.npz")
  assert "delta" in npz(one / "cohort_0.npz")
  assert "cohort_1.npz: delta (the learned transition model) dropped" in info["trimmed"]
  assert "policies.png" in report.report(model)["figures"]
  again = results.slim(one, model=False)  # a second slim keeps the record of the first
  assert "cohort_0.npz: traj_head, traj_tail of the first 1 run(s) only" in again["trimmed"]
  assert "cohort_0.npz: delta (the learned transition model) dropped" in again["trimmed"]
  assert json.loads((one / "slim.json").read_text()) == again
  info = results.slim(none, summary_only=True)
  assert not list(none.glob("cohort_*.npz")) and {"cohort_0.npz", "cohort_1.npz"} <= set(info["removed"])
  assert len(results.load(none, arrays=False).rows) == 4


def test_sweep_lines_never_pool_configurations_or_other_axes():
  """A sweep figure draws one line per chain length, control and value of every other axis: a
  torque sweep over 1-2 and 3-6 at two servo gains is four lines, each the mean of its own seeds
  with a bootstrap CI around it."""
  rows = [dict(robots=r, control="split", bins=4, seed=s, **{"physics.torque_limit": t, "physics.servo_gain": g},
               intrinsic_pi_final=r + 10 * g + t + 0.01 * s, windowed_coverage_mean=1.0 + 0.1 * s)
          for r in (1, 3) for g in (0.0015, 0.002) for t in (0.001, 0.003) for s in range(4)]
  lines = figures.sweep_lines(rows, "physics.torque_limit", ["physics.torque_limit", "physics.servo_gain"])
  assert sorted(lines) == ["robots 1, servo_gain 0.0015", "robots 1, servo_gain 0.002",
                           "robots 3, servo_gain 0.0015", "robots 3, servo_gain 0.002"]
  xs, mean, lo, hi = lines["robots 3, servo_gain 0.002"]["intrinsic_pi_final"]
  np.testing.assert_allclose(xs, [0.001, 0.003])
  np.testing.assert_allclose(mean, [3 + 0.02 + 0.001 + 0.015, 3 + 0.02 + 0.003 + 0.015])
  assert np.all(lo < mean) and np.all(mean < hi) and np.all(hi - lo < 0.05)
  one = figures.sweep_lines([r for r in rows if r["robots"] == 1 and r["physics.servo_gain"] == 0.002],
                            "physics.torque_limit", ["physics.torque_limit", "physics.servo_gain"])
  assert list(one) == ["split"]


def test_a_sweep_over_counts_is_labelled_at_the_swept_values(tmp_path, monkeypatch):
  """The bins sweep's axis is logarithmic: its ticks are the bin counts as given (3, 4, ..., 30),
  not matplotlib's 3×10^0 and unlabelled minor ticks; the chain length's (linear) are whole robots."""
  drawn = []
  monkeypatch.setattr(figures, "save", lambda fig, path: drawn.append(fig))
  rows = [dict(robots=1, control="split", bins=b, seed=s, intrinsic_pi_final=1.0 + 0.01 * s,
               windowed_coverage_mean=2.0) for b in (3, 4, 8, 30) for s in range(3)]
  figures.sweep(tmp_path / "s.png", rows, "bins", "bins", True)
  for ax in drawn[-1].axes:
    assert ax.get_xscale() == "log"
    assert [t.get_text() for t in ax.get_xticklabels()] == ["3", "4", "8", "30"]
    assert list(ax.get_xticks(minor=True)) == []
  chains = [dict(r, robots=r["bins"] // 3, bins=4) for r in rows]  # a count on a linear axis: no 1.5 robots
  figures.sweep(tmp_path / "c.png", chains, "robots", "robots")
  assert [t.get_text() for t in drawn[-1].axes[0].get_xticklabels()] == ["1", "2", "10"]


def _optimum_dir(res, full_ratio, split_ratio, full_distinct=5, split_distinct=5, j_learned=0.5):
  """A made-up `pimax optimum` output for ``res``: every controller's full family ends at
  j_best 1.0; each combined controller's product starts end at ``full_ratio`` (full family) and
  ``split_ratio`` (split subfamily) of the best, with those counts of distinct maxima."""
  import csv

  from pimax.app import optimum
  out = res.dir / "optimum"
  out.mkdir()
  rows, starts = [], {}
  rng = np.random.default_rng(1)
  for c in res.cohorts:
    for r in c.rows:
      fams = [("full", 0.9, 3)] + (
        [("split-subfamily", split_ratio, split_distinct), ("full-from-product", full_ratio, full_distinct)]
        if c.spec.control == "combined"
        else []
      )
      for fam, ratio, distinct in fams:
        ratios = ratio + 0.01 * rng.standard_normal(4)
        rows.append(dict(cohort=c.spec.index, label=c.label, control=c.spec.control, bins=c.spec.bins, run=r["run"],
                         seed=r["seed"], controller=0, family=fam, starts=4, steps=10, j_learned=j_learned, j_best=1.0,
                         ratio_q10=ratio, ratio_q50=ratio, ratio_q90=ratio, share_within_1pct=0.25,
                         converged_share=1.0, distinct_maxima=distinct, low_visit_mass=0.0))
        starts[f"{c.label}|{fam}|{r['run']}|0"] = ratios
  with open(out / "optimum.csv", "w", newline="") as f:
    w = csv.DictWriter(f, fieldnames=optimum.COLUMNS)
    w.writeheader()
    w.writerows(rows)
  np.savez(out / "optimum_starts.npz", **starts)


def test_against_compares_every_shared_configuration_by_distribution(tmp_path, capsys):
  from pimax.app import cli
  here = _synthetic(tmp_path / "here", combined_cov=2.0)
  base = _synthetic(tmp_path / "base", combined_cov=3.0)  # the same draws: only the combined coverage differs
  # the base was written before J was logged: its summary lacks the column, its optimum has J
  f = base.dir / "summary.csv"
  lines = f.read_text().splitlines()
  col = lines[0].split(",").index("pi_at_stationary_final")
  f.write_text("\n".join(",".join(v for i, v in enumerate(line.split(",")) if i != col) for line in lines) + "\n")
  _optimum_dir(results.load(base.dir), 0.8, 0.8, j_learned=0.25)
  assert cli.main(["report", str(here.dir), "--against", str(base.dir)]) == 0
  got = json.loads((here.dir / "against.json").read_text())
  rows = {(r["label"], r["metric"]): r for r in got["compared"]}
  assert len(rows) == 4 * 4 and all(r["family_size"] == 16 for r in rows.values())  # no optimum here: no share
  for label in ("1-1", "3-3"):
    cov = rows[(label, "windowed_coverage_mean")]
    assert cov["mean"] == pytest.approx(cov["mean_base"] - 1.0, abs=0.05) and cov["p_holm"] < 0.05
    assert against.reading(cov).startswith("**lower here**")
    j = rows[(label, "pi_at_stationary_final")]  # here from the summary, the base from its optimum.csv
    assert j["base_values"] == [0.25] * 8 and j["mean"] > 0.5 and j["p_holm"] < 0.05
  for label in ("1-2", "3-6"):
    assert rows[(label, "windowed_coverage_mean")]["p_value"] == pytest.approx(1.0)
  assert rows[("1-2", "intrinsic_pi_final")]["p_value"] == pytest.approx(1.0)
  assert against.reading(rows[("1-2", "intrinsic_pi_final")]).startswith("level")
  md = (here.dir / "report.md").read_text()
  assert f"## Against {base.dir}" in md and "| 1-1 | windowed coverage [bits] |" in md
  assert (here.dir / "figures" / "against.png").is_file()
  _optimum_dir(here, 0.8, 0.8, j_learned=0.5)  # with an optimum on both sides, the share of the attainable too
  rows = {(r["label"], r["metric"]): r for r in report.report(here.dir, against=(base.dir,))["against"]}
  share = rows[("3-6", "learned_over_attainable")]
  assert len(rows) == 4 * 5 and share["values"] == [0.5] * 8 and share["base_values"] == [0.25] * 8
  ones, threes = (_synthetic(tmp_path / f"base-{r}", robots=[r], combined_cov=3.0) for r in (1, 3))  # a base in parts
  assert cli.main(["report", str(here.dir), "--against", str(threes.dir), "--against-with", str(ones.dir)]) == 0
  joined = {(r["label"], r["metric"]): r for r in json.loads((here.dir / "against.json").read_text())["compared"]}
  assert {k[0] for k in joined} == {"1-2", "1-1", "3-6", "3-3"} and joined[("3-3", "windowed_coverage_mean")][
    "p_holm"
  ] < 0.05
  assert cli.main(["report", str(here.dir), "--against-with", str(base.dir)]) == 2
  assert capsys.readouterr().err.strip() == "pimax: error: --against-with needs --against BASE"


def test_the_optimum_sections_test_the_geometric_hypothesis_per_seed(tmp_path):
  lower = _synthetic(tmp_path / "lower")
  _optimum_dir(lower, full_ratio=0.7, split_ratio=0.9, full_distinct=9, split_distinct=9)
  out = report.report(lower.dir)
  geo = {(g["label"], g["hypothesis"]): g for g in out["geometry"]}
  assert set(geo) == {("1-1", "lower"), ("1-1", "more"), ("3-3", "lower"), ("3-3", "more")}
  assert geo[("1-1", "lower")]["p_value"] == pytest.approx(1 / 256)  # 8 of 8 seeds lower: the exact floor
  assert geo[("1-1", "lower")]["held_holm"] and geo[("3-3", "lower")]["held_holm"]
  assert geo[("1-1", "more")]["p_value"] == 1.0 and not geo[("1-1", "more")]["held"]  # the same counts
  assert all(g["family_size"] == 4 for g in geo.values())
  higher = _synthetic(tmp_path / "higher")
  _optimum_dir(higher, full_ratio=0.9, split_ratio=0.7, full_distinct=9, split_distinct=4)
  geo = {(g["label"], g["hypothesis"]): g for g in report.report(higher.dir)["geometry"]}
  assert not geo[("3-3", "lower")]["held"] and geo[("3-3", "lower")]["p_opposite"] == pytest.approx(1 / 256)
  assert geo[("3-3", "more")]["held_holm"] and geo[("3-3", "more")]["seeds_full_higher"] == 8
  att = {a["label"]: a for a in out["attainable"]}
  assert att["3-6"]["learned_over_best"] == pytest.approx(0.5) and att["3-6"]["controllers"] == 8
  md = (higher.dir / "report.md").read_text()
  assert "### The geometric hypothesis" in md and "| 3-3 | 8 | 0.500 ± 0.000 | 1.000 ± 0.000 | 0.50 |" in md
