"""A newcomer's first hour, timed: the README's commands in a fresh clone, as written there.

  python -m benchmarks.newcomer [--tests] [--fast-tier]

Clones this repository's HEAD into a temporary directory and runs, each timed from launch to
exit: the README's first set-up command in its `&&` parts (the venv, the install, the default
run), the First steps block (smoke run, analyze, report, animate, `run --help`), and with
``--tests`` / ``--fast-tier`` the second set-up command and the fast tier. The default run's own
`timing.json` (compilation and first chunk, control steps/s) is copied in. The machine's load
average before and after says whether it was idle. Writes results/bench/newcomer_<cpu>.json
(`cloned_commit`: what was timed; `git_commit`: this repository's HEAD when it was written).
A command that fails stops the benchmark with its output.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import re
import shutil
import subprocess
import sys
import tempfile
import time

from benchmarks import common

README = common.ROOT / "README.md"


def bash_blocks(text: str) -> list[list[str]]:
  """The README's ```bash blocks, each as its command lines (comments stripped, blank lines out)."""
  blocks = re.findall(r"^```bash\n(.*?)^```$", text, flags=re.S | re.M)
  lines = lambda b: [ln.split("   #")[0].rstrip() for ln in b.splitlines() if ln.strip() and not ln.startswith("#")]
  return [lines(b) for b in blocks]


def timed(cmd: str, cwd: pathlib.Path, env: dict, shown: str | None = None) -> dict:
  """Runs ``cmd`` in bash and times it; the JSON records ``shown`` (the command without this
  machine's paths) where given."""
  t = time.perf_counter()
  proc = subprocess.run(["bash", "-c", cmd], cwd=cwd, env=env, capture_output=True, text=True)
  wall = time.perf_counter() - t
  if proc.returncode != 0:
    sys.exit(f"newcomer: `{cmd}` failed (exit {proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
  tail = (proc.stdout.strip().splitlines() or [""])[-1]
  print(f"{wall:8.1f} s  {cmd}", flush=True)
  return dict(command=shown or cmd, wall_s=wall, last_line=tail[:300])


def main(argv=None) -> None:
  ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  ap.add_argument("--tests", action="store_true", help="also the README's second set-up command (every test)")
  ap.add_argument("--fast-tier", action="store_true", help='also `pytest -q -m "not slow"`')
  ap.add_argument("--out", type=pathlib.Path, default=common.ROOT / "results" / "bench")
  args = ap.parse_args(argv)
  blocks = bash_blocks(README.read_text())
  setup, first_steps = blocks[0], blocks[1]
  load_before = os.getloadavg()
  work = pathlib.Path(tempfile.mkdtemp(prefix="pimax-newcomer-"))
  clone = work / "pimax"
  env = {k: v for k, v in os.environ.items() if not k.startswith(("VIRTUAL_ENV", "PYTHONPATH"))}
  env["PATH"] = ":".join(p for p in env.get("PATH", "").split(":") if ".venv" not in p)
  steps = [timed(f"git clone -q {common.ROOT} {clone}", work, env, shown="git clone -q REPOSITORY pimax")]
  cloned = subprocess.run(["git", "rev-parse", "HEAD"], cwd=clone, capture_output=True, text=True).stdout.strip()
  steps += [timed(part.strip(), clone, env) for part in setup[0].split(" && ")]
  with open(clone / "results" / "default" / "timing.json") as f:
    seg = json.load(f)["segments"][0]
  default_run = {k: seg.get(k) for k in ("wall_s", "compile_and_first_chunk_s", "control_steps_per_s_after_first_chunk",
                                          "phases_s")}
  env_venv = dict(
    env, PATH=f"{clone / '.venv' / 'bin'}:{env['PATH']}"
  )  # `source .venv/bin/activate`, as the README says
  steps += [timed(cmd, clone, env_venv) for cmd in first_steps]
  if args.fast_tier:
    steps.append(timed('.venv/bin/python -m pytest -q -m "not slow"', clone, env))
  if args.tests:
    steps.append(timed(setup[1], clone, env))
  data = dict(
    common.provenance(),
    cloned_commit=cloned,
    load_average_before=load_before,
    load_average_after=os.getloadavg(),
    clone_dir_mb=_mb(clone, exclude=".venv"),
    steps=steps,
    default_run_timing=default_run,
  )
  path = common.write(args.out / f"newcomer_{common.cpu_name()}.json", data)
  shutil.rmtree(work, ignore_errors=True)
  print(f"wrote {path}")


def _mb(path: pathlib.Path, exclude: str) -> float:
  total = sum(p.stat().st_size for p in path.rglob("*") if p.is_file() and exclude not in p.parts)
  return round(total / 2**20, 1)


if __name__ == "__main__":
  main()
