"""The linters configured in pyproject.toml, clean: ruff on pimax/, tests/ and benchmarks/, mypy
(check_untyped_defs) on pimax/. Both are in the test extra, so the README's test command runs them."""

import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _run(*args: str) -> subprocess.CompletedProcess:
  return subprocess.run([sys.executable, "-m", *args], cwd=ROOT, capture_output=True, text=True)


def test_ruff_finds_nothing():
  out = _run("ruff", "check", "--no-cache", "pimax", "tests", "benchmarks")
  assert out.returncode == 0, out.stdout + out.stderr


def test_mypy_finds_nothing():
  out = _run("mypy", "--cache-dir", "/dev/null" if sys.platform != "win32" else "nul")
  assert out.returncode == 0, out.stdout + out.stderr
