"""The study's grid against its physics ceiling, in one call: how near `pimax run` comes to what
the machine's cores can step.

Not a test. The grid's worlds (32 each of 1, 3 and 5 robots, `configs/paper.toml`'s physics)
under random wheel commands, µs per control step (`substeps` mj_steps), stepped:

  sequential_us    one 1-thread `mujoco.batch.Batch` per chain length, one after another
  batch_threads_us one --threads-thread Batch per length, one after another
  concurrent_us    the three Batches at once from three Python threads, the threads split by
                   cost (robots per world: 1 : 3 : 5, each at least one)
  ceiling_us       --threads independent processes at once, each stepping 1-thread Batches of
                   its share of every length (no hand-over, no shared memory): the ceiling; the
                   slowest process's wall time per control step

and then `pimax run configs/paper.toml` as a user types it (``--steps`` steps, chunks of 1000,
one checkpoint at the end) in a subprocess: its control steps/s after the first chunk
(timing.json), as µs per control step and as a ratio to the ceiling of this call. pimax picks
its CPU devices and threads itself; ``--threads`` caps both. The run's row is appended to
results/bench/grid_end_to_end_<cpu>.json (one row per call: threads, devices,
control_steps_per_s, ceiling_us, the command and the commit); the whole call, with every mode,
goes to results/bench/grid_probe_<cpu>.json.

  python -m benchmarks.grid_probe                       # every core
  taskset -c 0,1 python -m benchmarks.grid_probe --threads 2
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import pathlib
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np

from benchmarks import common

LENGTHS = (1, 3, 5)


def _params():
  from pimax import config
  return config.resolved_params(config.load(common.ROOT / "configs" / "paper.toml").physics_points()[0])


def _batches(worlds: int, threads: dict):
  from mujoco import batch as mj_batch

  from pimax.engine import sim_mujoco
  p = _params()
  out = {}
  for r in LENGTHS:
    b = mj_batch.Batch(sim_mujoco.c_model((r,), p), worlds, threads[r], persistent=True)
    b.reset()
    out[r] = b
  return out, p.substeps


def _drive(batches: dict, substeps: int, steps: int, lengths=LENGTHS, start=None) -> float:
  """µs per control step of stepping ``lengths``' Batches one after another."""
  ctrls = {r: batches[r].bind("ctrl") for r in lengths}
  rng = np.random.default_rng(0)
  cmds = {r: rng.uniform(-1, 1, (steps,) + ctrls[r].shape) * 0.5 for r in lengths}
  for r in lengths:
    batches[r].step(None, nstep=substeps)
  if start is not None:
    start.wait()
  t0 = time.perf_counter()
  for k in range(steps):
    for r in lengths:
      ctrls[r][...] = cmds[r][k]
      batches[r].step(None, nstep=substeps)
  return (time.perf_counter() - t0) / steps * 1e6


def by_cost(threads: int) -> dict:
  """Threads per chain length in proportion to its cost (robots per world), at least one each."""
  share = np.array(LENGTHS, float) / sum(LENGTHS) * threads
  n = np.maximum(1, np.floor(share)).astype(int)
  while n.sum() < threads:
    n[np.argmax(share - n)] += 1
  return dict(zip(LENGTHS, map(int, n), strict=False))


def concurrent(worlds: int, threads: int, steps: int) -> float:
  batches, substeps = _batches(worlds, by_cost(threads))
  times, go = {}, threading.Barrier(len(LENGTHS) + 1)

  def one(r):
    times[r] = _drive(batches, substeps, steps, (r,), start=go)
  ts = [threading.Thread(target=one, args=(r,)) for r in LENGTHS]
  for t in ts:
    t.start()
  t0 = time.perf_counter()
  go.wait()
  for t in ts:
    t.join()
  return (time.perf_counter() - t0) / steps * 1e6


def _worker(args):
  worlds, steps, start, out = args
  batches, substeps = _batches(worlds, {r: 1 for r in LENGTHS})
  out.put(_drive(batches, substeps, steps, start=start))


def ceiling(worlds: int, threads: int, steps: int) -> float:
  ctx = mp.get_context("spawn")
  start, out = ctx.Barrier(threads), ctx.Queue()
  shares = [len(s) for s in np.array_split(np.arange(worlds), threads)]
  procs = [ctx.Process(target=_worker, args=((n, steps, start, out),)) for n in shares]
  for p in procs:
    p.start()
  times = [out.get() for _ in procs]
  for p in procs:
    p.join()
  return max(times)


def end_to_end(steps: int, threads: int | None) -> dict:
  """`pimax run configs/paper.toml` at ``steps`` steps in a subprocess; its first segment's record."""
  with tempfile.TemporaryDirectory() as d:
    cmd = [sys.executable, "-m", "pimax.app.cli", "run", "configs/paper.toml", "--out", str(pathlib.Path(d) / "grid"),
           "--quiet", "--set", f"steps={steps}", "--set", "chunk=1000", "--set", f"checkpoint_every={steps}",
           "--set", "keep_period=0", "--set", f"metrics.record_window={steps // 2}",
           "--set", f"metrics.traj_head={min(6000, steps)}", "--set", f"metrics.traj_tail={min(60000, steps)}",
           *(["--threads", str(threads)] if threads else [])]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=common.ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode:
      raise SystemExit(proc.stdout + proc.stderr)
    seg = json.loads((pathlib.Path(d) / "grid" / "timing.json").read_text())["segments"][0]
  shown = ["pimax", *cmd[3:]]
  shown[shown.index("--out") + 1] = "TMP/grid"
  return dict(command=" ".join(shown), launch_to_exit_s=wall, threads=seg["threads"], devices=seg["devices"],
              control_steps_per_s=seg["control_steps_per_s_after_first_chunk"])


def append_row(path: pathlib.Path, row: dict) -> pathlib.Path:
  """One more row in a per-machine table of calls (each row its own command and commit)."""
  data = json.loads(path.read_text()) if path.is_file() else dict(what=__doc__.splitlines()[0], rows=[])
  data["rows"].append(row)
  path.parent.mkdir(parents=True, exist_ok=True)
  path.write_text(json.dumps(data, indent=2) + "\n")
  return path


def main():
  ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("--threads", type=int, default=None, help="threads in all (default: every core this process may use)")
  ap.add_argument("--worlds", type=int, default=32, help="worlds per chain length (the grid: 32)")
  ap.add_argument("--steps", type=int, default=200, help="control steps of each physics mode")
  ap.add_argument("--run-steps", type=int, default=4000, help="control steps of the end-to-end run (chunks of 1000)")
  ap.add_argument("--skip-run", action="store_true", help="the physics modes only")
  args = ap.parse_args()
  from pimax import machine
  threads = args.threads or machine.usable_cores()
  modes = {}
  b1, substeps = _batches(args.worlds, {r: 1 for r in LENGTHS})
  modes["sequential_us"] = _drive(b1, substeps, args.steps)
  del b1
  bt, _ = _batches(args.worlds, {r: threads for r in LENGTHS})
  modes["batch_threads_us"] = _drive(bt, substeps, args.steps)
  del bt
  modes["concurrent_us"] = concurrent(args.worlds, threads, args.steps)
  modes["ceiling_us"] = ceiling(args.worlds, threads, args.steps)
  print(" ".join(f"{k} {v:,.0f}" for k, v in modes.items()), flush=True)
  data = dict(common.provenance(), threads=threads, worlds_per_length=args.worlds, steps=args.steps,
              threads_by_cost=by_cost(threads), **modes)
  if not args.skip_run:
    run = end_to_end(args.run_steps, args.threads)
    run["us_per_step"] = 1e6 / run["control_steps_per_s"]
    run["over_ceiling"] = run["us_per_step"] / modes["ceiling_us"]
    print(f"pimax run: {run['control_steps_per_s']:.1f} control steps/s = {run['us_per_step']:,.0f} µs, "
          f"{run['over_ceiling']:.2f}x the ceiling ({run['devices']} devices, {run['threads']} threads)", flush=True)
    data["end_to_end"] = run
    cpu = common.cpu_name() + (f"_{os.cpu_count()}" if (os.cpu_count() or 0) > 2 else "")
    table = append_row(
      common.ROOT / "results" / "bench" / f"grid_end_to_end_{cpu}.json",
      dict(
        threads=run["threads"],
        devices=run["devices"],
        control_steps_per_s=run["control_steps_per_s"],
        ceiling_us=modes["ceiling_us"],
        over_ceiling=run["over_ceiling"],
        command=run["command"],
        commit=data["git_commit"],
        date=data["date"],
      ),
    )
    print(f"appended a row to {table}")
  print(f"wrote {common.write(common.ROOT / 'results' / 'bench' / f'grid_probe_{common.cpu_name()}.json', data)}")


if __name__ == "__main__":
  main()
