"""The engine end to end at toy size (MuJoCo C, the CPU default; MJX where named): results,
resume, refusals, branching, metrics, failures."""

import json
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pimax import config, results
from pimax.engine import api, branch, checkpoint, program
from pimax.engine import meta as chain_meta
from tests import helpers
from tests.helpers import (
  ROOT,
  SIGKILL,
  TOY,
  assert_same_results,
  assert_trees_equal,
  cli_run,
  interrupt_after_checkpoint,
  npz,
)


def _ckpt(out, step):
  return checkpoint.restore_host(out, step)[1]


def test_toy_run_writes_every_result(toy):
  _, out = toy
  res = results.load(out)
  assert [c.label for c in res.cohorts] == ["1-2/b3", "1-1/b3"]
  assert len(res.rows) == 4 and all(r["status"] == "ok" for r in res.rows)
  assert res.rows[0]["intrinsic_pi_bound"] == pytest.approx(np.log2(3))
  assert np.isfinite(results.finite(res.rows, "recorded_pi_null")).all()
  z = res.cohorts[0].arrays()
  assert z["intrinsic_pi"].shape == (2, 4, 2) and z["alpha"].shape == (2, 2, 3, 3)
  assert z["recorded_pi_null"].shape == (2, 1, 5) and z["traj_tail"].shape == (2, 100, 2)
  meta = res.meta
  assert meta["schema_version"] == config.SCHEMA_VERSION
  assert meta["physics"][0]["torque_limit"] == 3e-3 and 0.2 < meta["physics"][0]["wheel_lag"] < 0.8
  assert set(meta["physics"][0]) >= {"timestep", "substeps", "integrator", "root", "wheel_lag", "slip"}
  assert set(meta["models"]) == {"1/0"} and len(meta["models"]["1/0"]["model"]) == 16
  assert meta["layout"]["worlds"] == [dict(chains=[1], cohorts=[["1-2/b3", "1-1/b3"]], batch=4)]
  assert meta["layout"]["fuse"] == "length" and meta["layout"]["simulator"] == "mujoco"  # auto, on a CPU
  assert meta["layout"]["impl"] is None and meta["simulator"]["resolved"] == "mujoco"
  assert [c["runs"] for c in meta["cohorts"]] == [[0, 1], [2, 3]] and meta["cohorts"][1]["n_states"] == 9
  assert res.control_dt == pytest.approx(0.1)
  timing = json.loads((out / "timing.json").read_text())
  seg = timing["segments"][-1]
  assert (seg["kind"], seg["simulator"], seg["end_step"], seg["steps"]) == ("run", "mujoco", 400, 400)
  assert seg["wall_s"] > 0 and seg["threads"] >= 1 and "model" in seg["machine"]["cpu"]
  phases = seg["phases_s"]  # every phase of the run timed, each a share of the process's time
  assert set(phases) == {"imports_s", "plan_s", "build_s", "run_s", "checkpoints_s", "results_s", "figure_s"}, phases
  assert all(v >= 0 for v in phases.values()) and phases["checkpoints_s"] > 0 and phases["figure_s"] > 0
  assert phases["checkpoints_s"] < phases["run_s"] and phases["run_s"] >= seg["wall_s"], (phases, seg)



def test_toy_summary_is_what_its_arrays_and_its_record_say(toy):
  """Every number of summary.csv recomputed from the arrays it came from: the final intrinsic PI
  and coverage from the cohort arrays, the recorded PI from the checkpoint's record by the
  tests' own estimator (Counter and fsum, not the engine's)."""
  from tests.test_metrics import _reference_pi
  _, out = toy
  res = results.load(out)
  step, saved = checkpoint.restore_host(out)
  assert step == 400
  record_bins = res.exp.metrics.record_bins
  for c in res.cohorts:
    z = c.arrays()
    record = np.asarray(saved[c.index].record)[:c.spec.size]
    for j, row in enumerate(c.rows):
      assert row["intrinsic_pi_final"] == pytest.approx(float(np.nanmean(z["intrinsic_pi"][j, -1])), rel=1e-6)
      counts = z["coverage_counts"][j]
      p = counts[counts > 0] / counts.sum()
      assert row["coverage_entropy_final"] == pytest.approx(float(-(p * np.log2(p)).sum()), abs=1e-5)
      joint = record[j, :, 0::2].astype(int) + record_bins * record[j, :, 1::2].astype(int)
      want = [_reference_pi(joint[:, r], record_bins ** 2) for r in range(c.spec.robots)]
      np.testing.assert_allclose(z["recorded_pi"][j], want, atol=1e-9)
      assert row["recorded_pi"] == pytest.approx(float(np.mean(want)), abs=1e-9)


def test_resume_continues_bit_exactly(toy, tmp_path):
  _, ref = toy
  part = tmp_path / "part"
  shutil.copytree(ref, part)
  for f in ["summary.csv", "cohort_0.npz", "cohort_1.npz"]:
    (part / f).unlink()
  shutil.rmtree(part / "checkpoints" / "400")
  api.resume(part, quiet=True)
  for name in ("cohort_0.npz", "cohort_1.npz"):
    assert_trees_equal(npz(part / name), npz(ref / name), name)
  assert (part / "summary.csv").read_text() == (ref / "summary.csv").read_text()
  assert_trees_equal(_ckpt(part, 400), _ckpt(ref, 400))


def test_a_finished_run_is_not_resumed_or_overwritten(toy):
  path, out = toy
  with pytest.raises(api.ResumeError, match="already complete"):
    api.resume(out, quiet=True)
  with pytest.raises(api.ResumeError, match="already holds checkpoints"):
    api.run(config.load(path), out, quiet=True)


def test_resume_refuses_another_config_layout_schema_or_model(toy, tmp_path):
  _, ref = toy
  with pytest.raises(api.ResumeError, match=r"learning.schedule: 'harmonic' -> 'floored'"):
    api.resume(ref, ['learning.schedule="floored"'], quiet=True)

  def edited(name, change):
    d = tmp_path / name
    shutil.copytree(ref, d)
    meta = json.loads((d / "config.json").read_text())
    change(meta)
    (d / "config.json").write_text(json.dumps(meta))
    return d

  with pytest.raises(api.ResumeError, match="layout.*'fuse': 'none'"):
    api.resume(edited("layout", lambda m: m["layout"].update(fuse="none")), quiet=True)
  # On MuJoCo C the device count is not part of what a resume must match (a checkpoint holds the
  # real runs only): the resume goes past the layout check, to the finished run's own refusal.
  with pytest.raises(api.ResumeError, match="already complete"):
    api.resume(edited("devices", lambda m: m["layout"].update(device_count=4, process_count=2)), quiet=True)

  def on_mjx(m):
    m["experiment"]["simulator"] = "mjx"
    m["layout"].update(simulator="mjx", device_count=4)
  with pytest.raises(api.ResumeError, match="layout.*'device_count': 4"):  # MJX's numbers depend on the layout
    api.resume(edited("mjx-devices", on_mjx), quiet=True)
  with pytest.raises(results.NotResults, match="schema version 1"):
    api.resume(edited("schema", lambda m: m.pop("schema_version")), quiet=True)
  with pytest.raises(chain_meta.ModelMismatch, match="physics.timestep: 0.02 -> 0.01"):
    api.resume(edited("physics", lambda m: m["physics"][0].update(timestep=0.02)), quiet=True)
  with pytest.raises(chain_meta.ModelMismatch, match="fingerprint of robots/point 1/0"):
    api.resume(edited("model", lambda m: m["models"]["1/0"].update(model="0" * 16)), quiet=True)
  with pytest.raises(api.ResumeError, match="it ran on the mjx simulator and would continue on mujoco"):
    api.resume(edited("simulator", lambda m: m["layout"].update(simulator="mjx")), quiet=True)


def test_chunks_compile_once(toy):
  """A second chunk reuses the first one's executable (JAX's own cache count, no counter of ours)."""
  path, _ = toy
  engine = program.build(api.make_plan(config.load(path)))
  state = engine.init()
  for _ in range(3):
    state, _ = engine.advance(state)
  assert [f._cache_size() for f in engine.programs] == [1]


@pytest.mark.slow
def test_resume_after_sigkill_is_bit_identical(long_toy, tmp_path):
  """Killed after its checkpoint at step 400, resumed on another MuJoCo C thread count."""
  cfg, ref = long_toy
  out = tmp_path / "killed"
  rc, _, _ = interrupt_after_checkpoint(cfg, out, SIGKILL)
  assert rc == -9 and not (out / "summary.csv").exists(), "killed too late: the run had finished"
  res = cli_run("resume", out, "--quiet", "--threads", "1")
  assert res.returncode == 0, res.stdout + res.stderr
  assert_same_results(out, ref)
  assert_trees_equal(_ckpt(out, 2000), _ckpt(ref, 2000))
  segments = json.loads((out / "timing.json").read_text())["segments"]
  assert [s["kind"] for s in segments] == ["run", "resume"] and segments[1]["start_step"] == 400
  assert segments[1]["threads"] == 1


@pytest.mark.slow
def test_branch_with_nothing_changed_continues_like_the_parent(toy, tmp_path):
  path, ref = toy
  exp = config.load(path, [f'init.parent="{ref}@200"', 'name="branch"'])
  api.run(exp, tmp_path / "branch", quiet=True)
  meta = json.loads((tmp_path / "branch" / "config.json").read_text())
  assert meta["parent"] == {"dir": str(ref), "step": 200, "fresh_physics": False}
  mine, parent = _ckpt(tmp_path / "branch", 200), _ckpt(ref, 400)
  for c in range(2):
    for key in ("learner", "physics", "key", "s"):
      assert_trees_equal(getattr(mine[c], key), getattr(parent[c], key), key)
  assert int(np.asarray(mine[0].learner.n).min()) == 400


@pytest.mark.slow
def test_branch_refusals_name_the_run_and_the_reason(toy, tmp_path):
  path, ref = toy
  exp = config.load(path, ["seeds=[0, 9]", f'init.parent="{ref}"'])
  with pytest.raises(config.ConfigError, match="seed=9 .*has no match in the parent"):
    api.run(exp, tmp_path / "b", quiet=True)
  exp = config.load(path, ['physics.root="centre"', "robots=[3]", 'control=["split"]', f'init.parent="{ref}"'])
  with pytest.raises(config.ConfigError, match="robots=3 .*no match"):
    api.run(exp, tmp_path / "c", quiet=True)


@pytest.mark.slow
def test_upscaling_branch_splits_each_cell_of_the_learned_policy(toy, tmp_path):
  """bins 6 from the parent's 3-bin split runs: alpha_6[a|s] = alpha_3[a//2 | s//2] / 2 at step 0."""
  path, ref = toy
  exp = config.load(path, ["bins=[6]", 'control=["split"]', "steps=200", "checkpoint_every=200",
                           f'init.parent="{ref}"', 'name="up"'])
  plan = api.make_plan(exp)
  engine = program.build(plan)
  saved, parent, _ = branch.seed(engine)
  alpha6 = np.asarray(saved[0].learner.alpha)
  alpha3 = npz(ref / "cohort_0.npz")["alpha"]
  for j in range(2):
    for c in range(2):
      want = np.repeat(np.repeat(alpha3[j, c], 2, 0), 2, 1) / 2
      np.testing.assert_allclose(alpha6[j, c], want, rtol=1e-6)
  assert np.asarray(saved[0].learner.n).min() == 400 and parent["step"] == 400
  # The sensor states are rebinned at 6 bins from the copied physics: s6 // 2 == s3.
  s3 = _ckpt(ref, 400)[0].s
  np.testing.assert_array_equal(np.asarray(saved[0].s)[:2] // 2, s3)


STREAMS = dict(name="streams", robots=[1], control=["split"], bins=[4], seeds=3, steps=400, chunk=200,
               checkpoint_every=400, physics={"servo_gain": [0.002, 0.004]},
               metrics=dict(log_every=100, record_window=400, coverage_window=200, traj_head=400, traj_tail=150,
                            streams=True, null_shifts=0))


@pytest.fixture(scope="module")
def streams_run(tmp_path_factory):
  out = tmp_path_factory.mktemp("streams") / "run"
  api.run(config.from_dict(STREAMS), out, quiet=True)
  return out


def _entropy(counts):
  p = counts[counts > 0] / counts.sum()
  return float(-(p * np.log2(p)).sum())


@pytest.mark.slow
def test_physics_axis_shares_one_cohort_and_metrics_equal_offline_numpy(streams_run):
  res = results.load(streams_run)
  assert len(res.cohorts) == 1 and res.cohorts[0].spec.size == 6
  assert [r["physics.servo_gain"] for r in res.rows] == [0.002] * 3 + [0.004] * 3
  z = res.cohorts[0].arrays()
  assert not np.array_equal(z["sensors"][0], z["sensors"][3])  # same seed, other gain: other paths
  m = res.exp.metrics
  f32 = np.float32
  for j in range(6):
    sens, pos = z["sensors"][j], z["positions"][j, :, 0]
    assert sens.shape == (400, 2) and z["positions"].shape == (6, 400, 1, 2)
    bins = np.clip(np.floor((sens + f32(1)) * f32(0.5) * f32(30)), 0, 29).astype(int)
    joint = bins[:, 0] + 30 * bins[:, 1]
    a, b = joint[:-1], joint[1:]
    h = lambda c: _entropy(np.bincount(c))
    assert z["recorded_pi"][j, 0] == pytest.approx(h(a) + h(b) - h(a * 900 + b), abs=2e-4)
    ij = np.clip(np.floor((pos + f32(4)) / f32(8) * f32(20)), 0, 19).astype(int)
    cells = ij[:, 0] + 20 * ij[:, 1]
    np.testing.assert_array_equal(z["coverage_counts"][j], np.bincount(cells, minlength=400))
    for li, t in enumerate(z["log_step"]):
      assert z["coverage_entropy"][j, li] == pytest.approx(_entropy(np.bincount(cells[:t])), abs=1e-5)
    for w in range(400 // m.coverage_window):
      window = cells[w * m.coverage_window:(w + 1) * m.coverage_window]
      assert z["windowed_coverage"][j, w] == pytest.approx(_entropy(np.bincount(window)), abs=1e-5)
    np.testing.assert_array_equal(z["traj_head"][j], pos)
    np.testing.assert_array_equal(z["traj_tail"][j], pos[-150:])
  assert np.ptp(z["traj_head"][:, :, 0]) > 0.05  # the robots moved


def _poison(engine, state, group, world):
  """The state with one world's velocities set to NaN (an initial state that blows up)."""
  d = state.physics[group]
  if engine.plan.simulator == "mjx":
    d = d.replace(qvel=d.qvel.at[world].set(jnp.nan))
  else:  # MuJoCo C rows: float64 values as uint32 word pairs; qvel follows time and qpos
    rows = np.array(d).view(np.float64)
    nq = engine.worlds[group].mj_model.nq
    rows[world, 1 + nq:1 + nq + engine.worlds[group].mj_model.nv] = np.nan
    d = jax.device_put(rows.view(np.uint32), d.sharding)
  return program.State(tuple(d if g == group else x for g, x in enumerate(state.physics)), state.runs)


@pytest.mark.parametrize("simulator,fuse", [("mujoco", "length"), ("mujoco", "world"),
                                            pytest.param("mjx", "world", marks=pytest.mark.slow)])
def test_a_world_that_blows_up_freezes_its_runs_and_leaves_the_others(simulator, fuse, tmp_path, monkeypatch):
  """World 1 is poisoned after the first chunk: every run stepped in it (one per chain of the
  world) fails at step 200, frozen at its state then; every other run is bit-identical to an
  unpoisoned run."""
  monkeypatch.chdir(tmp_path)  # MuJoCo logs the blow-up to MUJOCO_LOG.TXT in the working directory
  exp = config.from_dict(dict(TOY, robots=[1, 2], control=["split"], fuse=fuse, steps=400, simulator=simulator))
  engine = program.build(api.make_plan(exp))
  state, _ = engine.advance(engine.init())
  at_200 = helpers.host_saveable(engine, state)
  clean, _ = engine.advance(state)
  poisoned_state = _poison(engine, engine.advance(engine.init())[0], 0, 1)
  poisoned = helpers.host_saveable(engine, poisoned_state)
  bad, _ = engine.advance(poisoned_state)
  clean, bad = helpers.host_saveable(engine, clean), helpers.host_saveable(engine, bad)
  plan = engine.plan
  in_world_1 = [(c, 1) for c in plan.groups[0].cohorts]  # world 1 of group 0 holds run 1 of each of its cohorts
  assert len(in_world_1) == (2 if fuse == "world" else 1)
  for c in range(len(plan.cohorts)):
    for j in range(plan.cohorts[c].size):
      if (c, j) in in_world_1:
        assert bad[c].failed_at[j] == 200
        np.testing.assert_array_equal(bad[c].learner.alpha[j], at_200[c].learner.alpha[j])
        np.testing.assert_array_equal(bad[c].physics[j], poisoned[c].physics[j])  # frozen where it went bad
        assert np.isnan(bad[c].pi_log[j, 2:]).all() and np.isfinite(bad[c].pi_log[j, :2]).all()
      else:
        assert clean[c].failed_at[j] == -1 == bad[c].failed_at[j]
        for k in ("learner", "physics", "pi_log", "record", "cov_counts"):
          assert_trees_equal(jax.tree.map(lambda x, j=j: x[j], getattr(bad[c], k)),
                             jax.tree.map(lambda x, j=j: x[j], getattr(clean[c], k)), k)


def test_a_checkpoint_written_before_savedcohort_restores_and_resumes(tmp_path):
  """tests/data/checkpoint-v2: a toy run's checkpoint at step 200 of 400, written by pimax before
  the saved state became a `SavedCohort` (the orbax tree of dicts is unchanged): it restores,
  field for field, and `pimax resume` runs it to the end."""
  import shutil

  from pimax.engine.saved import SavedCohort
  d = tmp_path / "old"
  shutil.copytree(ROOT / "tests" / "data" / "checkpoint-v2", d)
  step, saved = checkpoint.restore_host(d)
  assert step == 200 and all(isinstance(sv, SavedCohort) for sv in saved)
  assert [sv.learner.alpha.shape for sv in saved] == [(2, 2, 3, 3), (2, 1, 9, 9)]
  assert saved[0].physics.dtype == np.uint32 and int(saved[0].t.min()) == 200 and saved[0].key.shape == (2, 2)
  np.testing.assert_allclose(saved[1].learner.alpha.sum(-1), 1, rtol=1e-5)
  api.resume(d, quiet=True)
  res = results.load(d)
  assert len(res.rows) == 4 and all(r["status"] == "ok" for r in res.rows)
  assert checkpoint.steps(d) == [200, 400] and int(checkpoint.restore_host(d)[1][0].t.min()) == 400


@pytest.mark.slow
def test_the_exact_gradient_runs_end_to_end_logs_j_and_resumes_bitwise(tmp_path):
  """learning.gradient = "exact" through the engine: other policies than the paper's gradient
  from the same seeds, J logged as the model's stationary PI of the learner (rule.j_of), and a
  resume from the mid-run checkpoint bit for bit."""
  from pimax.core import rule
  data = dict(TOY, name="exact", steps=400, chunk=200, checkpoint_every=200, learning=dict(gradient="exact"))
  exact, paper = tmp_path / "exact", tmp_path / "paper"
  api.run(config.from_dict(data), exact, quiet=True)
  api.run(config.from_dict(dict(data, learning={})), paper, quiet=True)
  assert json.loads((exact / "config.json").read_text())["experiment"]["learning"]["gradient"] == "exact"
  for c in range(2):
    z, zp = npz(exact / f"cohort_{c}.npz"), npz(paper / f"cohort_{c}.npz")
    assert not np.array_equal(z["alpha"], zp["alpha"])
    j = np.asarray(jax.vmap(jax.vmap(rule.j_of))(jnp.asarray(z["delta"]), jnp.asarray(z["alpha"])))
    np.testing.assert_allclose(z["pi_at_stationary"][:, -1], j, rtol=1e-5)
    assert np.isfinite(z["pi_at_stationary"]).all() and np.isfinite(zp["pi_at_stationary"]).all()
  rows = results.load(exact).rows
  assert all(np.isfinite(r["pi_at_stationary_final"]) for r in rows)
  resumed = tmp_path / "resumed"
  shutil.copytree(exact, resumed)
  for f in ("summary.csv", "cohort_0.npz", "cohort_1.npz"):
    (resumed / f).unlink()
  shutil.rmtree(resumed / "checkpoints" / "400")
  assert checkpoint.steps(resumed) == [200]
  api.resume(resumed, quiet=True)
  assert_same_results(resumed, exact)
