"""Whether a second thread helps MuJoCo C on the small batches of a default run or one run.

Not a test. `mujoco.batch.Batch` of the study's chains (random wheel commands, control steps
of `substeps` mj_steps), µs per control step: each (robots, worlds) on 1 and on 2 threads, and
the default run's two groups (4 worlds of 3 robots, 4 of 1) one after another on one thread
each, on two Python threads at once, and with the 3-robot group on 2 threads. Prints only.

  python -m benchmarks.small_batches
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from benchmarks import common

STEPS = 400


def _batch(robots: int, worlds: int, threads: int):
  from mujoco import batch as mj_batch

  from pimax import config
  from pimax.engine import sim_mujoco
  params = config.resolved_params(config.load(common.ROOT / "configs" / "paper.toml").physics_points()[0])
  b = mj_batch.Batch(sim_mujoco.c_model((robots,), params), worlds, threads, persistent=True)
  b.reset()
  return b, params.substeps


def _time(batches, pool=None) -> float:
  ctrls = [b.bind("ctrl") for b, _ in batches]
  rng = np.random.default_rng(0)
  for b, n in batches:
    b.step(None, nstep=n)
  t0 = time.perf_counter()
  for _ in range(STEPS):
    for c in ctrls:
      c[...] = rng.uniform(-0.5, 0.5, c.shape)
    if pool is None:
      for b, n in batches:
        b.step(None, nstep=n)
    else:
      rest = [pool.submit(b.step, None, nstep=n) for b, n in batches[1:]]
      batches[0][0].step(None, nstep=batches[0][1])
      for f in rest:
        f.result()
  return (time.perf_counter() - t0) / STEPS * 1e6


def main():
  for r, n in ((3, 4), (1, 4), (5, 1), (3, 8), (5, 16)):
    print(
      f"{r} robots x {n} worlds: 1 thread {_time([_batch(r, n, 1)]):.0f} µs, 2 threads {_time([_batch(r, n, 2)]):.0f}"
    )
  serial = _time([_batch(3, 4, 1), _batch(1, 4, 1)])
  with ThreadPoolExecutor(1) as pool:
    concurrent = _time([_batch(3, 4, 1), _batch(1, 4, 1)], pool)
  wide = _time([_batch(3, 4, 2), _batch(1, 4, 1)])
  print(f"default groups: one after another {serial:.0f} µs, at once on two Python threads {concurrent:.0f}, "
        f"the 3-robot group on 2 threads {wide:.0f}")


if __name__ == "__main__":
  main()
