"""What every benchmark writes beside its numbers: the command, the code, the machine, the date.

`provenance()` is called by each script; `write(path, data)` writes one new JSON per call
(a file that exists is never merged into: a new name is chosen), so no file mixes two calls.
"""

from __future__ import annotations

import datetime
import json
import pathlib
import subprocess
import sys

import pimax  # noqa: F401 (before JAX, as the command line: pimax's XLA CPU flags)

ROOT = pathlib.Path(__file__).resolve().parents[1]


def git_commit() -> str | None:
  try:
    out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, timeout=10)
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT, capture_output=True,
                           text=True, timeout=10).stdout.strip()
    return out.stdout.strip() + ("+uncommitted" if dirty else "") if out.returncode == 0 else None
  except (OSError, subprocess.SubprocessError):
    return None


def provenance() -> dict:
  """argv, git commit, the machine (CPU model, cores, caches, flags; the JAX device), versions, date."""
  import jax
  import mujoco
  import numpy as np

  from pimax import machine
  dev = jax.devices()[0]
  return dict(argv=[pathlib.Path(sys.argv[0]).name] + sys.argv[1:], git_commit=git_commit(),
              date=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
              machine=machine.describe(getattr(dev, "device_kind", dev.platform)),
              versions=dict(jax=jax.__version__, mujoco=mujoco.__version__, numpy=np.__version__))


def cpu_name() -> str:
  """This machine's CPU model as a file-name part (results/bench/<what>_<cpu>.json)."""
  from pimax import machine
  return machine.cpu()["model"].replace(" ", "_").replace("(R)", "").replace("/", "_")


def c_engine(exp, devices: int, threads: int | None):
  """The engine of a MuJoCo C experiment on the first ``devices`` CPU devices of this process
  (which may have more): a plan and a mesh of that many."""
  from pimax.engine import plan as plan_mod
  from pimax.engine import program, sharding
  plan = plan_mod.make_plan(exp, devices=devices, backend="cpu", cpu_devices=devices)
  return program.build(plan, mesh=sharding.make_mesh("cpu", devices), threads=threads)


def card() -> str:
  import jax
  dev = jax.devices()[0]
  return getattr(dev, "device_kind", dev.platform)


def new_path(path: pathlib.Path) -> pathlib.Path:
  """``path``, or ``path`` with -2, -3 ... where it exists: a call never writes into another's file."""
  path = pathlib.Path(path)
  path.parent.mkdir(parents=True, exist_ok=True)
  out, k = path, 2
  while out.exists():
    out = path.with_name(f"{path.stem}-{k}{path.suffix}")
    k += 1
  return out


def write(path: pathlib.Path, data: dict) -> pathlib.Path:
  """Writes ``data`` as a new JSON file (`new_path`)."""
  out = new_path(path)
  out.write_text(json.dumps(data, indent=2) + "\n")
  return out
