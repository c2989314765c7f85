"""What several test files share: the toy experiment, running pimax as a user would, comparing
arrays bit for bit, writing experiment files, interrupting a run."""

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
DEFAULT = str(ROOT / "configs" / "default.toml")

# The tiny experiment most engine tests share: two cohorts (split and combined) of one chain
# length in one batch, 3 bins so that a combined controller is small, 400 steps.
TOY = dict(name="toy", robots=[1], control=["split", "combined"], bins=[3], seeds=2, steps=400, chunk=200,
           checkpoint_every=200, metrics=dict(log_every=100, record_window=300, coverage_window=200,
                                              traj_head=200, traj_tail=100, null_shifts=5))


def cli(*args, env=None, **kw) -> subprocess.Popen:
  """`pimax ARGS` in a subprocess, from the repository root, output merged."""
  return subprocess.Popen([sys.executable, "-m", "pimax.app.cli", *map(str, args)], stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True, cwd=ROOT, env=env, **kw)


def cli_run(*args, timeout=600, env=None, cwd=ROOT) -> subprocess.CompletedProcess:
  return subprocess.run([sys.executable, "-m", "pimax.app.cli", *map(str, args)], capture_output=True, text=True,
                        cwd=cwd, env=env, timeout=timeout)


def npz(path) -> dict:
  with np.load(path) as z:
    return {k: z[k] for k in z.files}


def assert_trees_equal(a, b, path=""):
  """Bit for bit (NaN equal to NaN), through nested dicts, sequences and dataclasses."""
  import dataclasses
  if dataclasses.is_dataclass(a):
    assert type(a) is type(b), path
    for f in dataclasses.fields(a):
      assert_trees_equal(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}")
  elif a is None or b is None:
    assert a is None and b is None, path
  elif isinstance(a, dict):
    assert set(a) == set(b), path
    for k in a:
      assert_trees_equal(a[k], b[k], f"{path}/{k}")
  elif isinstance(a, (list, tuple)):
    assert len(a) == len(b), path
    for i, (x, y) in enumerate(zip(a, b, strict=False)):
      assert_trees_equal(x, y, f"{path}[{i}]")
  else:
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=path)


def assert_same_results(a: pathlib.Path, b: pathlib.Path):
  """Two results directories hold the same summary and cohort arrays, bit for bit."""
  assert (a / "summary.csv").read_text() == (b / "summary.csv").read_text()
  files = sorted(p.name for p in a.glob("cohort_*.npz"))
  assert files and files == sorted(p.name for p in b.glob("cohort_*.npz"))
  for name in files:
    assert_trees_equal(npz(a / name), npz(b / name), name)


def toml(d: dict) -> str:
  """A flat-and-one-level-nested dict as TOML text (for writing experiment files)."""
  top = [f"{k} = {json.dumps(v)}" for k, v in d.items() if not isinstance(v, dict)]
  tables = [f"[{k}]\n" + "\n".join(f"{kk} = {json.dumps(vv)}" for kk, vv in v.items())
            for k, v in d.items() if isinstance(v, dict)]
  return "\n".join(top + tables) + "\n"


def interrupt_after_checkpoint(config_path, out, sig, step=400, extra=(), timeout=300):
  """Starts `pimax run CONFIG --out OUT`, waits until the checkpoint at ``step`` is complete
  (orbax renames it into place when it is), sends ``sig`` and returns (returncode, stdout,
  stderr). Raises if the run ends first."""
  proc = subprocess.Popen([sys.executable, "-m", "pimax.app.cli", "run", str(config_path), "--out", str(out), "--quiet",
                           *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
  deadline = time.time() + timeout
  while not (pathlib.Path(out) / "checkpoints" / str(step)).is_dir():
    if proc.poll() is not None:
      raise AssertionError(f"the run ended before checkpoint {step}: " + "".join(proc.communicate()))
    if time.time() > deadline:
      proc.kill()
      raise AssertionError(f"no checkpoint {step} within {timeout} s")
    time.sleep(0.02)
  os.kill(proc.pid, sig)
  stdout, stderr = proc.communicate(timeout=120)
  return proc.returncode, stdout, stderr


def signal_once_running(config_path, out, sigs, extra=(), timeout=300):
  """Starts `pimax run CONFIG --out OUT` with its progress bar on stderr, waits until the bar
  says the program is compiled (the first chunk has ended), sends ``sigs`` one by one, each
  after the last was announced (signals sent back to back merge into one), and returns
  (returncode, stdout, stderr)."""
  import threading
  proc = subprocess.Popen([sys.executable, "-m", "pimax.app.cli", "run", str(config_path), "--out", str(out), *extra],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=ROOT)
  err, grew = [], threading.Condition()

  def read():
    while chunk := os.read(proc.stderr.fileno(), 4096):
      with grew:
        err.append(chunk)
        grew.notify_all()
  reader = threading.Thread(target=read, daemon=True)
  reader.start()
  for i, (text, sig) in enumerate(
    zip([b"compiled in", *[b"stopping at the end of this chunk"] * len(sigs)], sigs, strict=False)
  ):
    with grew:
      if not grew.wait_for(lambda text=text, i=i: b"".join(err).count(text) > (i > 1), timeout):
        proc.kill()
        raise AssertionError(f"the run never said {text!r}: " + b"".join(err).decode())
    os.kill(proc.pid, sig)
  stdout = proc.stdout.read()
  proc.wait(timeout=120)
  reader.join(10)
  return proc.returncode, stdout.decode(), b"".join(err).decode()


SIGKILL, SIGINT, SIGTERM = signal.SIGKILL, signal.SIGINT, signal.SIGTERM


def host_saveable(engine, state) -> list[dict]:
  """`to_saveable` as NumPy, the real runs of each cohort only."""
  import jax

  from pimax.engine import sharding
  saved = sharding.host(engine.to_saveable(state))
  return [jax.tree.map(lambda x, n=c.size: x[:n], sv) for c, sv in zip(engine.plan.cohorts, saved, strict=False)]


def noisy_identity_max_pi(n: int, noise: float) -> float:
  """Closed-form maximum PI of `noisy_identity` (bits)."""
  h = 0.0
  for q in (1.0 - noise, noise):
    if q > 0:
      h -= q * np.log2(q)
  return float(np.log2(n) - h - (noise * np.log2(n - 1) if n > 1 else 0.0))
