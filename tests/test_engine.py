"""The engine end to end at toy size: resume after SIGKILL, branching, metrics, failures."""

import json
import math
import os
import pathlib
import signal
import subprocess
import sys
import time

import numpy as np
import orbax.checkpoint as ocp
import pytest

from pimax import config
from pimax.engine import runner

ROOT = pathlib.Path(__file__).resolve().parents[1]

TOY = """
name = "toy"
robots = [1]
control = ["split"]
bins = [4]
seeds = 2
steps = 4000
chunk = 500
checkpoint_every = 1000
[metrics]
log_every = 250
record_window = 3000
coverage_window = 500
traj_head = 1000
traj_tail = 1000
"""


def _cli(*args, **kw):
  return subprocess.Popen([sys.executable, "-m", "pimax.cli", *args], stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True, cwd=ROOT, **kw)


def _npz(path):
  with np.load(path) as z:
    return {k: z[k] for k in z.files}


def _checkpoint(out, step):
  with ocp.CheckpointManager((out / "checkpoints").absolute()) as m:
    return m.restore(step)


def _assert_trees_equal(a, b, path=""):
  if isinstance(a, dict):
    assert set(a) == set(b), path
    for k in a:
      _assert_trees_equal(a[k], b[k], f"{path}/{k}")
  else:
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=path)


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
  base = tmp_path_factory.mktemp("engine")
  cfg_path = base / "toy.toml"
  cfg_path.write_text(TOY)
  out = base / "straight"
  runner.run(config.load(cfg_path), out, quiet=True)
  return cfg_path, out


def test_resume_after_sigkill_is_bit_identical(straight):
  cfg_path, ref = straight
  out = cfg_path.parent / "killed"
  proc = _cli("run", str(cfg_path), "--out", str(out), "--quiet")
  deadline = time.time() + 300
  while not (out / "checkpoints" / "2000").is_dir():  # orbax renames a checkpoint when it is complete
    assert proc.poll() is None, proc.stdout.read()
    assert time.time() < deadline
    time.sleep(0.05)
  os.kill(proc.pid, signal.SIGKILL)
  proc.wait()
  assert not (out / "summary.csv").exists(), "killed too late: the run had finished"
  res = _cli("resume", str(out), "--quiet")
  log = res.communicate(timeout=300)[0]
  assert res.returncode == 0, log
  assert (out / "summary.csv").read_text() == (ref / "summary.csv").read_text()
  for name in ("cohort_0.npz",):
    _assert_trees_equal(_npz(out / name), _npz(ref / name))
  _assert_trees_equal(_checkpoint(out, 4000), _checkpoint(ref, 4000))


def test_resume_with_another_config_is_refused(straight):
  _, ref = straight
  with pytest.raises(runner.ResumeError, match=r"learning.schedule: 'harmonic' -> 'floored'"):
    runner.resume(ref, ['learning.schedule="floored"'], quiet=True)


def test_resume_on_another_layout_is_refused(straight, tmp_path):
  _, ref = straight
  import shutil
  copy = tmp_path / "copy"
  shutil.copytree(ref, copy)
  cfg = json.loads((copy / "config.json").read_text())
  cfg["layout"]["device_count"] = 4
  (copy / "config.json").write_text(json.dumps(cfg))
  with pytest.raises(runner.ResumeError, match="layout"):
    runner.resume(copy, quiet=True)


def test_run_into_a_finished_directory_is_refused(straight):
  cfg_path, ref = straight
  with pytest.raises(runner.ResumeError, match="already holds checkpoints"):
    runner.run(config.load(cfg_path), ref, quiet=True)


def test_branch_with_nothing_changed_continues_like_the_parent(straight):
  cfg_path, ref = straight
  out = cfg_path.parent / "branch"
  exp = config.load(cfg_path, ["steps=2000", 'name="branch"'])
  runner.run(exp, out, from_=f"{ref}@2000", quiet=True)
  saved = json.loads((out / "config.json").read_text())
  assert saved["parent"] == {"dir": str(ref), "step": 2000, "fresh_physics": False}
  mine, parent = _checkpoint(out, 2000)["cohort_0"], _checkpoint(ref, 4000)["cohort_0"]
  for key in ("learner", "physics", "key", "s"):
    _assert_trees_equal(mine[key], parent[key], key)
  assert int(np.asarray(mine["learner"]["n"]).min()) == 4000


def test_branch_without_a_matching_run_is_an_error(straight, tmp_path):
  cfg_path, ref = straight
  exp = config.load(cfg_path, ["seeds=[0, 9]", "steps=1000", "checkpoint_every=1000"])
  with pytest.raises(config.ConfigError, match="seed=9.*no match in the parent"):
    runner.run(exp, tmp_path / "b", from_=f"{ref}@2000", quiet=True)


STREAMS = dict(name="streams", robots=[1], control=["split"], bins=[4], seeds=3, steps=2000, chunk=500,
               checkpoint_every=2000, physics={"servo_gain": [0.002, 0.004]},
               metrics=dict(log_every=250, record_window=2000, coverage_window=500, traj_head=2000,
                            traj_tail=600, streams=True))


@pytest.fixture(scope="module")
def stream_runs(tmp_path_factory):
  """One experiment object run twice: clean, and with a NaN forced into run 1 at step 300."""
  base = tmp_path_factory.mktemp("streams")
  exp = config.from_dict(STREAMS)
  e = runner.Experiment(exp, base / "clean", quiet=True)
  clean = e.run(e.fresh_states())
  clean_rows, _ = e.write_results(clean)
  traces = e.cohorts[0].traces
  e2 = runner.Experiment(exp, base / "nan", quiet=True)
  e2.cohorts = e.cohorts  # the same compiled program
  inject = [np.array([-1, 300, -1, -1, -1, -1], np.int32)]
  bad = e2.run(e2.fresh_states(), inject=inject)
  bad_rows, n_failed = e2.write_results(bad)
  return e, base, clean_rows, bad_rows, n_failed, traces


def test_physics_axis_shares_one_cohort_and_compiles_once(stream_runs):
  e, base, rows, *_ = stream_runs
  assert len(e.cohorts) == 1 and e.cohorts[0].size == 6
  assert e.cohorts[0].traces == 1  # 4 chunks, then 4 more in the second experiment: one trace
  z = _npz(base / "clean" / "cohort_0.npz")
  # Same seed, different wheel gain: different trajectories.
  assert not np.array_equal(z["sensors"][0], z["sensors"][3])
  assert [r["physics.servo_gain"] for r in rows] == [0.002] * 3 + [0.004] * 3


def _entropy(counts):
  p = counts[counts > 0] / counts.sum()
  return float(-(p * np.log2(p)).sum())


def _transfer(x):
  a, b = x[:-1], x[1:]
  n = len(a)
  h = lambda c: _entropy(np.bincount(c))
  k = lambda c: len(np.unique(c))
  plug = h(a) + h(b) - h(a * 900 + b)
  mm = plug + ((k(a) - 1) + (k(b) - 1) - (k(a * 900 + b) - 1)) / (2 * n * math.log(2))
  return plug, mm


def test_online_metrics_equal_offline_numpy(stream_runs):
  e, base, *_ = stream_runs
  z = _npz(base / "clean" / "cohort_0.npz")
  m = e.exp.metrics
  for j in range(6):
    sens, pos = z["sensors"][j], z["centre_pos"][j]
    assert sens.shape == (2000, 2) and pos.shape == (2000, 2)
    # Same float32 arithmetic as the engine: a value on a bin edge lands where float32 puts it.
    f32 = np.float32
    bins = np.clip(np.floor((sens + f32(1)) * f32(0.5) * f32(30)), 0, 29).astype(int)
    plug, mm = _transfer(bins[:, 0] + 30 * bins[:, 1])
    assert z["recorded_pi"][j, 0] == pytest.approx(plug, abs=2e-4)
    assert z["recorded_pi_mm"][j, 0] == pytest.approx(mm, abs=2e-4)
    ij = np.clip(np.floor((pos + f32(4)) / f32(8) * f32(20)), 0, 19).astype(int)
    cells = ij[:, 0] + 20 * ij[:, 1]
    np.testing.assert_array_equal(z["coverage_counts"][j], np.bincount(cells, minlength=400))
    for li, t in enumerate(z["log_step"]):
      assert z["coverage_entropy"][j, li] == pytest.approx(_entropy(np.bincount(cells[:t])), abs=1e-5)
    for w in range(2000 // m.coverage_window):
      window = cells[w * m.coverage_window:(w + 1) * m.coverage_window]
      assert z["windowed_coverage"][j, w] == pytest.approx(_entropy(np.bincount(window)), abs=1e-5)
    np.testing.assert_array_equal(z["traj_head"][j], pos)
    np.testing.assert_array_equal(z["traj_tail"][j], pos[-600:])
  assert np.ptp(z["traj_head"][:, :, 0]) > 0.05  # the robots moved


def test_a_nan_in_one_run_fails_it_and_leaves_the_others(stream_runs):
  e, base, clean_rows, bad_rows, n_failed, _ = stream_runs
  assert n_failed == 1
  assert bad_rows[1]["status"] == "failed" and bad_rows[1]["failed_at"] == 300
  clean, bad = _npz(base / "clean" / "cohort_0.npz"), _npz(base / "nan" / "cohort_0.npz")
  others = [0, 2, 3, 4, 5]
  for k in clean:
    if k in ("run_index", "seed", "log_step"):
      continue
    np.testing.assert_array_equal(clean[k][others], bad[k][others], err_msg=k)
  assert bad["failed_at"][1] == 300 and np.all(bad["failed_at"][others] == -1)
  assert np.all(np.isnan(bad["intrinsic_pi"][1, 2:])) and np.all(np.isfinite(bad["intrinsic_pi"][0]))
  assert np.all(np.isfinite(bad["alpha"][1]))  # frozen at its last good state
  assert [r["status"] for r in clean_rows] == ["ok"] * 6


def test_default_config_runs_at_toy_size_via_cli(tmp_path):
  out = tmp_path / "default"
  proc = _cli("run", "configs/default.toml", "--out", str(out), "--set", "steps=1000", "--set", "chunk=500",
              "--set", "checkpoint_every=500", "--set", "seeds=1")
  log = proc.communicate(timeout=600)[0]
  assert proc.returncode == 0, log
  assert "1-2" in log and "3-6" in log and "steps/s" in log
  rows = (out / "summary.csv").read_text().splitlines()
  assert len(rows) == 3 and rows[0].startswith("run,cohort,label,robots,control,bins,seed,status")
  assert (out / "intrinsic_pi.png").stat().st_size > 10_000
  cfg = json.loads((out / "config.json").read_text())
  assert cfg["experiment"]["steps"] == 1000 and cfg["layout"]["device_count"] == 1
