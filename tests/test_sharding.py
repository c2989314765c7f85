"""Runs sharded over 4 (fake CPU) devices: padding, bitwise agreement with 1 device, resume on
any device count, layouts.

Each case runs pimax in a subprocess with XLA_FLAGS=--xla_force_host_platform_device_count=N,
since the device count is fixed when JAX starts.
"""

import csv
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from tests.helpers import ROOT
from tests.helpers import npz as _npz

pytestmark = pytest.mark.slow

MIXED = """
name = "mixed"
robots = [1]
control = ["split", "combined"]
bins = [2]
seeds = 3
steps = 500
chunk = 250
checkpoint_every = 250
[metrics]
log_every = 250
record_window = 500
coverage_window = 250
traj_head = 250
traj_tail = 250
null_shifts = 3
"""


def _pimax(devices, *args):
  env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={devices}")
  proc = subprocess.run([sys.executable, "-m", "pimax.app.cli", *args, "--quiet"], capture_output=True,
                        text=True, cwd=ROOT, env=env, timeout=900)
  return proc


def _rows(out):
  with open(out / "summary.csv") as f:
    return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
  base = tmp_path_factory.mktemp("shard")
  cfg = base / "mixed.toml"
  cfg.write_text(MIXED)
  out = {}
  for n in (4, 1):
    out[n] = base / f"d{n}"
    proc = _pimax(n, "run", str(cfg), "--out", str(out[n]))
    assert proc.returncode == 0, proc.stdout + proc.stderr
  return base, out


def test_sharded_grid_has_one_row_per_run_and_no_padding(runs):
  base, out = runs
  rows = _rows(out[4])
  assert len(rows) == 6 and sorted(int(r["run"]) for r in rows) == list(range(6))
  assert all(r["status"] == "ok" for r in rows)
  layout = json.loads((out[4] / "config.json").read_text())["layout"]
  assert layout["device_count"] == 4
  assert [c["runs"] for c in layout["cohorts"]] == [3, 3] and [c["padded"] for c in layout["cohorts"]] == [4, 4]
  for i in range(2):
    z = _npz(out[4] / f"cohort_{i}.npz")
    assert z["seed"].tolist() == [0, 1, 2]
    assert all(v.shape[0] == 3 for k, v in z.items() if k != "log_step")


def test_four_devices_agree_with_one_bitwise(runs):
  """On MuJoCo C every array of a run is the same bits on any device count: the learning and
  the metrics run in fixed-shape blocks, and each device's Batch is bitwise a serial mj_step
  loop. (MJX's numbers depend on the per-device batch: `test_warp_on_two_devices...`.)"""
  base, out = runs
  assert (out[4] / "summary.csv").read_text() == (out[1] / "summary.csv").read_text()
  for i in range(2):
    z4, z1 = _npz(out[4] / f"cohort_{i}.npz"), _npz(out[1] / f"cohort_{i}.npz")
    assert sorted(z4) == sorted(z1)
    for k in z4:
      np.testing.assert_array_equal(z4[k], z1[k], err_msg=k)


def test_checkpoints_hold_the_real_runs_only(runs):
  import jax

  from pimax.engine import checkpoint
  base, out = runs
  for n in (4, 1):
    step, saved = checkpoint.restore_host(out[n])
    assert step == 500 and len(saved) == 2
    for sv in saved:  # 3 seeds, padded to 4 on 4 devices: the checkpoint has no padding copy
      assert {x.shape[0] for x in jax.tree.leaves(sv)} == {3}


@pytest.mark.parametrize("devices", [2, 1])
def test_resume_on_another_device_count_is_bit_exact(runs, devices):
  """A run of 4 devices, resumed from its step-250 checkpoint on 2 or on 1: the same bits. (A
  resume on the run's own layout: `test_engine`'s SIGKILL and SIGINT resumes.)"""
  base, out = runs
  part = base / f"part{devices}"
  shutil.copytree(out[4], part)
  for f in ("summary.csv", "cohort_0.npz", "cohort_1.npz", "intrinsic_pi.png"):
    (part / f).unlink()
  shutil.rmtree(part / "checkpoints" / "500")
  proc = _pimax(devices, "resume", str(part))
  assert proc.returncode == 0, proc.stdout + proc.stderr
  assert (part / "summary.csv").read_text() == (out[4] / "summary.csv").read_text()
  for i in range(2):
    a, b = _npz(part / f"cohort_{i}.npz"), _npz(out[4] / f"cohort_{i}.npz")
    for k in a:
      np.testing.assert_array_equal(a[k], b[k], err_msg=k)
  segments = json.loads((part / "timing.json").read_text())["segments"]
  assert [sg["kind"] for sg in segments] == ["run", "resume"] and segments[-1]["devices"] == devices


def test_two_processes_of_two_devices_agree_with_one_process_of_four(runs):
  """Multi-host on one machine: two processes, jax.distributed over localhost, 2 CPU devices each."""
  base, out = runs
  mh = base / "mh"
  procs = []
  for i in range(2):
    env = dict(os.environ, PIMAX_DISTRIBUTED="1", JAX_COORDINATOR_ADDRESS="127.0.0.1:23471", JAX_NUM_PROCESSES="2",
               JAX_PROCESS_ID=str(i), JAX_PLATFORMS="cpu", XLA_FLAGS="--xla_force_host_platform_device_count=2")
    procs.append(subprocess.Popen([sys.executable, "-m", "pimax.app.cli", "run", str(base / "mixed.toml"), "--out",
                                   str(mh), "--quiet"], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                                  stderr=subprocess.STDOUT, text=True))
  logs = [p.communicate(timeout=900)[0] for p in procs]
  assert all(p.returncode == 0 for p in procs), logs
  layout = json.loads((mh / "config.json").read_text())["layout"]
  assert layout["device_count"] == 4 and layout["process_count"] == 2
  for a, b in zip(_rows(mh), _rows(out[4]), strict=False):
    for k in ("intrinsic_pi_final", "recorded_pi_mm", "windowed_coverage_mean"):
      assert float(a[k]) == pytest.approx(float(b[k]), abs=1e-5), k


def test_warp_on_two_devices_gives_each_its_own_contact_slots(runs, tmp_path):
  """MJX-Warp keeps one contact buffer per batch: sharded, each device steps its own worlds
  with its own slots, and the runs agree with one device's."""
  pytest.importorskip("warp")
  base, out = runs
  cfg = base / "mixed.toml"
  results = {}
  for n in (2, 1):
    results[n] = tmp_path / f"w{n}"
    short = [f"--set={kv}" for kv in ("steps=50", "chunk=25", "checkpoint_every=25", "metrics.log_every=25",
                                      "metrics.coverage_window=25", "metrics.record_window=50", "metrics.traj_head=25",
                                      "metrics.traj_tail=25", 'impl="warp"', 'fuse="world"')]
    proc = _pimax(n, "run", str(cfg), "--out", str(results[n]), *short)
    assert proc.returncode == 0, proc.stdout + proc.stderr
  layout = json.loads((results[2] / "config.json").read_text())["layout"]
  assert layout["impl"] == "warp" and layout["device_count"] == 2
  for a, b in zip(_rows(results[2]), _rows(results[1]), strict=False):
    for k in ("intrinsic_pi_final", "recorded_pi_mm", "windowed_coverage_mean"):
      assert float(a[k]) == pytest.approx(float(b[k]), abs=1e-5), k


def test_pimax_gives_a_wide_c_experiment_cpu_devices_of_its_own(tmp_path):
  """With no device count in XLA_FLAGS, `pimax run` asks XLA for `machine.cpu_devices` CPU
  devices before JAX starts: 48 runs on 2 threads get 2 (and the numbers are those of 1 device,
  `test_four_devices_agree_with_one_bitwise`)."""
  from pimax import machine
  if machine.usable_cores() < 2:
    pytest.skip("needs 2 cores")
  cfg = tmp_path / "wide.toml"
  cfg.write_text(MIXED.replace('name = "mixed"', 'name = "wide"').replace('control = ["split", "combined"]',
                                                                          'control = ["split"]')
                 .replace("seeds = 3", "seeds = 48"))
  env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
  proc = subprocess.run([sys.executable, "-m", "pimax.app.cli", "run", str(cfg), "--out", str(tmp_path / "w"),
                          "--threads", "2"], capture_output=True, text=True, cwd=ROOT, env=env, timeout=900)
  assert proc.returncode == 0, proc.stdout + proc.stderr
  assert "learning on 2 cpu device(s)" in proc.stderr
  assert json.loads((tmp_path / "w" / "config.json").read_text())["layout"]["device_count"] == 2
