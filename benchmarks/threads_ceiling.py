"""What a second core gives MuJoCo C on this machine: the ceiling, and what a Batch reaches.

Not a test. For each chain length of the grid (1, 3, 5 robots) and a batch of worlds driven by
random wheel commands (control steps of `substeps` mj_steps each), in one call:

  one_thread_us      one process, a `mujoco.batch.Batch` of one thread: µs per control step
  batch_threads_us   one process, the same Batch on --threads threads
  processes_us       --threads independent processes at once, each a one-thread Batch of its
                     share of the worlds (no hand-over, no shared memory): the machine's ceiling;
                     the wall time of the slowest, per control step
  batch_speedup      one_thread_us / batch_threads_us
  ceiling_speedup    one_thread_us / processes_us

  python -m benchmarks.threads_ceiling                      # results/bench/threads_ceiling_<cpu>.json
  python -m benchmarks.threads_ceiling --worlds 32 --threads 2
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import time

import numpy as np

from benchmarks import common


def _batch(robots: int, worlds: int, threads: int):
  from mujoco import batch as mj_batch

  from pimax import config
  from pimax.engine import sim_mujoco
  params = config.resolved_params(config.load(common.ROOT / "configs" / "paper.toml").physics_points()[0])
  b = mj_batch.Batch(sim_mujoco.c_model((robots,), params), worlds, threads, persistent=True)
  b.reset()
  return b, params.substeps


def _time(robots: int, worlds: int, threads: int, steps: int, start=None) -> float:
  b, substeps = _batch(robots, worlds, threads)
  ctrl = b.bind("ctrl")
  cmds = np.random.default_rng(0).uniform(-1, 1, (steps,) + ctrl.shape) * 0.5
  b.step(None, nstep=substeps)
  if start is not None:
    start.wait()
  t0 = time.perf_counter()
  for k in range(steps):
    ctrl[...] = cmds[k]
    b.step(None, nstep=substeps)
  return (time.perf_counter() - t0) / steps * 1e6


def _worker(args):
  robots, worlds, steps, start, out = args
  out.put(_time(robots, worlds, 1, steps, start))


def measure(robots: int, worlds: int, threads: int, steps: int) -> dict:
  one = _time(robots, worlds, 1, steps)
  many = _time(robots, worlds, threads, steps)
  ctx = mp.get_context("spawn")
  start, out = ctx.Barrier(threads), ctx.Queue()
  procs = [ctx.Process(target=_worker, args=((robots, worlds // threads, steps, start, out),)) for _ in range(threads)]
  for p in procs:
    p.start()
  times = [out.get() for _ in procs]
  for p in procs:
    p.join()
  row = dict(robots=robots, worlds=worlds, threads=threads, steps=steps, one_thread_us=one, batch_threads_us=many,
             processes_us=max(times), batch_speedup=one / many, ceiling_speedup=one / max(times))
  print(f"{robots} robots x {worlds} worlds: 1 thread {one:8.0f} µs, Batch on {threads} {many:8.0f} "
        f"({row['batch_speedup']:.2f}x), {threads} processes {max(times):8.0f} ({row['ceiling_speedup']:.2f}x)",
        flush=True)
  return row


def main():
  ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("--robots", default="1,3,5")
  ap.add_argument("--worlds", type=int, default=32, help="worlds per chain length (the grid: 32 per length)")
  ap.add_argument("--threads", type=int, default=2)
  ap.add_argument("--steps", type=int, default=300)
  ap.add_argument("--out", default=None)
  args = ap.parse_args()
  rows = [measure(int(r), args.worlds, args.threads, args.steps) for r in args.robots.split(",")]
  data = dict(common.provenance(), rows=rows)
  out = common.write(args.out or common.ROOT / "results" / "bench" / f"threads_ceiling_{common.cpu_name()}.json", data)
  print(f"wrote {out}")


if __name__ == "__main__":
  main()
