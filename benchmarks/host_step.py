"""The GIL-held host work of one MuJoCo C control step, per group of the study's grid.

Not a test. Each group's `sim_mujoco._step` (rows in, commands, the failure checks, rows,
sensors and positions out) is timed on its own Batch of a device's worlds, once as it runs and
once with `Batch.step` a no-op: the difference is the physics (the GIL released), the no-op
figure is what the call holds the GIL for. On a host of many CPU devices those calls queue for
the GIL, so this is the per-device serial cost that bounds how many devices can step at once.
Best of --repeats timings of --calls calls, µs per call.

  python -m benchmarks.host_step                       # results/bench/host_step_<cpu>.json
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import numpy as np

from benchmarks import common


class _NoStep:
  def step(self, *args, **kwargs):
    pass


def _best(fn, calls: int, repeats: int) -> float:
  best = float("inf")
  for _ in range(repeats):
    t = time.perf_counter()
    for _ in range(calls):
      fn()
    best = min(best, (time.perf_counter() - t) / calls * 1e6)
  return best


def measure(config: str, devices: int, calls: int, repeats: int) -> list[dict]:
  from pimax import config as cfg
  from pimax.engine import sim_mujoco
  exp = cfg.load(common.ROOT / config, ["chunk=100", "steps=400", "checkpoint_every=400", "keep_period=0"])
  engine = common.c_engine(exp, devices, devices)
  rows = []
  for w in engine.worlds:
    host, v = w.host, w.host.views[0]
    n = v.state.shape[0]
    args = (v.state.copy().view(np.uint32), np.full((n, len(host.wheel_dofs)), 0.3, np.float32), np.zeros(n, bool),
            np.zeros((n, 2 * v.state.shape[1]), np.uint32), np.zeros((n, len(host.wheel_dofs)), np.float32),
            np.zeros((n, len(host.bodies), 2), np.float32), np.zeros(n, bool))
    step = lambda host=host, args=args: sim_mujoco._step(host, 0, *args)
    full = _best(step, calls, repeats)
    host.views[0] = dataclasses.replace(v, batch=_NoStep())
    held = _best(step, calls, repeats)
    host.views[0] = v
    rows.append(dict(robots=w.spec.n_robots, worlds=n, call_us=full, gil_held_us=held, physics_us=full - held))
    print(f"{w.spec.n_robots} robots x {n} worlds: call {full:7.0f} µs, GIL held {held:5.1f} µs", flush=True)
  return rows


def main():
  ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("--config", default="configs/paper.toml")
  ap.add_argument("--devices", type=int, default=2, help="CPU devices the worlds are split over (one timed)")
  ap.add_argument("--calls", type=int, default=300)
  ap.add_argument("--repeats", type=int, default=5)
  args = ap.parse_args()
  os.environ["XLA_FLAGS"] = (
    os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={args.devices}"
  ).strip()
  rows = measure(args.config, args.devices, args.calls, args.repeats)
  data = dict(common.provenance(), config=args.config, devices=args.devices, rows=rows)
  print(f"wrote {common.write(common.ROOT / 'results' / 'bench' / f'host_step_{common.cpu_name()}.json', data)}")


if __name__ == "__main__":
  main()
