"""Session-wide test setup and the fixtures several test files share.

One JAX persistent compilation cache per test session: several tests compile the same
program in subprocesses (a run, its kill, its resume; the same grid on one and on four fake
devices). A cache in a fresh temporary folder, inherited by the subprocesses through the
environment, lets the later ones load what the first compiled. Nothing outlives the session,
so a test never sees an executable from another code version.

Tiers: `pytest -m "not slow"` (the rule, config, metrics, statistics, one tiny engine run and
its resume: a few minutes) for day-to-day work; `pytest` runs everything.
"""

import os
import pathlib
import subprocess
import sys
import tempfile

os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", tempfile.mkdtemp(prefix="pimax-test-jax-cache-"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]

# The tiny experiment most engine tests share: two cohorts (split and combined) of one chain
# length in one MJX batch, 3 bins so that a combined controller is small, 400 steps.
TOY = dict(name="toy", robots=[1], control=["split", "combined"], bins=[3], seeds=2, steps=400, chunk=200,
           checkpoint_every=200, metrics=dict(log_every=100, record_window=300, coverage_window=200,
                                              traj_head=200, traj_tail=100, null_shifts=5))


def pytest_configure(config):
  config.addinivalue_line("markers", "slow: compiles several MJX programs or runs subprocesses (the full tier)")


def cli(*args, env=None, **kw) -> subprocess.Popen:
  """`pimax ARGS` in a subprocess, from the repository root, output merged."""
  return subprocess.Popen([sys.executable, "-m", "pimax.cli", *map(str, args)], stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True, cwd=ROOT, env=env, **kw)


def cli_run(*args, timeout=600, env=None) -> subprocess.CompletedProcess:
  return subprocess.run([sys.executable, "-m", "pimax.cli", *map(str, args)], capture_output=True, text=True,
                        cwd=ROOT, env=env, timeout=timeout)


def npz(path) -> dict:
  with np.load(path) as z:
    return {k: z[k] for k in z.files}


def assert_trees_equal(a, b, path=""):
  """Bit for bit (NaN equal to NaN), through nested dicts."""
  if isinstance(a, dict):
    assert set(a) == set(b), path
    for k in a:
      assert_trees_equal(a[k], b[k], f"{path}/{k}")
  elif isinstance(a, (list, tuple)):
    assert len(a) == len(b), path
    for i, (x, y) in enumerate(zip(a, b)):
      assert_trees_equal(x, y, f"{path}[{i}]")
  else:
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=path)


def toml(d: dict) -> str:
  """A flat-and-one-level-nested dict as TOML text (for writing experiment files)."""
  import json
  top = [f"{k} = {json.dumps(v)}" for k, v in d.items() if not isinstance(v, dict)]
  tables = [f"[{k}]\n" + "\n".join(f"{kk} = {json.dumps(vv)}" for kk, vv in v.items())
            for k, v in d.items() if isinstance(v, dict)]
  return "\n".join(top + tables) + "\n"


@pytest.fixture(scope="session")
def long_toy(tmp_path_factory):
  """The toy for 2000 steps (checkpoints every 400), run once through the CLI: the reference
  that killed, interrupted and resumed runs are compared with. (its file, its results)"""
  base = tmp_path_factory.mktemp("long")
  path = base / "long.toml"
  path.write_text(toml(dict(TOY, name="long", steps=2000, checkpoint_every=400)))
  out = base / "ref"
  proc = cli_run("run", path, "--out", out, "--quiet")
  assert proc.returncode == 0, proc.stdout + proc.stderr
  return path, out


@pytest.fixture(scope="session")
def toy(tmp_path_factory):
  """The toy experiment run once in this process: (its file, its results directory)."""
  from pimax import config
  from pimax.engine import api
  base = tmp_path_factory.mktemp("toy")
  path = base / "toy.toml"
  path.write_text(toml(TOY))
  out = base / "run"
  api.run(config.load(path), out, quiet=True)
  return path, out
