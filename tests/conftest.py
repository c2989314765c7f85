"""Session-wide test setup and the fixtures several test files share (helpers: tests/helpers.py).

One JAX persistent compilation cache per test session: several tests compile the same
program in subprocesses (a run, its kill, its resume; the same grid on one and on four fake
devices). A cache in a fresh temporary folder, inherited by the subprocesses through the
environment, lets the later ones load what the first compiled. Nothing outlives the session,
so a test never sees an executable from another code version.

Tiers: `pytest -m "not slow"` (the rule, config, metrics, statistics, the engine at toy size on
MuJoCo C, its resume and refusals) for day-to-day work; `pytest` runs everything (MJX,
subprocess kills, sharding, every shipped file).
"""

import os
import tempfile

os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", tempfile.mkdtemp(prefix="pimax-test-jax-cache-"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")
os.environ.setdefault("MPLBACKEND", "Agg")  # as the command line sets it: figures are files

import pytest  # noqa: E402

import pimax  # noqa: E402,F401 (before JAX: its XLA CPU flags, as the command line has them)
from tests.helpers import TOY, cli_run, toml  # noqa: E402


def pytest_configure(config):
  config.addinivalue_line("markers", "slow: compiles MJX programs, many programs, or runs subprocesses (the full tier)")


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
  """The toy experiment run once in this process (MuJoCo C, the default on a CPU):
  (its file, its results directory)."""
  from pimax import config
  from pimax.engine import api
  base = tmp_path_factory.mktemp("toy")
  path = base / "toy.toml"
  path.write_text(toml(TOY))
  out = base / "run"
  api.run(config.load(path), out, quiet=True)
  return path, out
