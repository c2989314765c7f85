"""What several XLA CPU devices give a MuJoCo C experiment: its whole control step on 1, 2, ...
devices, measured in one process, interleaved.

Not a test. Between calls on a shared 2-core machine the figures move by up to ±25 %, more than
the difference measured here, so every device count's engine is built in one process (XLA's
CPU backend asked for the most devices before JAX starts; an engine of d devices takes the
first d) and their chunks are timed in turn, round after round: each round times one chunk of
every engine, and the ratio to one device is taken per round, then its median. Each engine
gets the same --threads in all (a Batch per device, on threads / d of them), as `pimax run`
gives them (`machine.cpu_devices` picks d).

  python -m benchmarks.cpu_devices                                  # the grid, 1 and 2 devices
  python -m benchmarks.cpu_devices --experiments default,grid --devices 1,2,4 --threads 16
"""

from __future__ import annotations

import argparse
import os
import pathlib
import time

import numpy as np

from benchmarks import common

EXPERIMENTS = {"default": ("configs/default.toml", []), "grid": ("configs/paper.toml", [])}


def measure(name: str, devices: list[int], threads: int, steps: int, rounds: int) -> dict:
  import jax

  from pimax import config, machine
  path, sets = EXPERIMENTS[name]
  exp = config.load(common.ROOT / path, sets + [f"chunk={steps}", f"steps={4 * steps}",
                                                f"checkpoint_every={4 * steps}", "keep_period=0"])
  engines = {}
  for d in devices:
    engine = common.c_engine(exp, d, threads)
    engines[d] = [engine, engine.init()]

  def chunk(d):
    engine, state = engines[d]
    t = time.perf_counter()
    state, _ = engine.advance(state)
    jax.block_until_ready([s.t for s in state.runs])
    engines[d][1] = state
    return time.perf_counter() - t

  for d in devices:  # compile and warm up
    chunk(d)
    chunk(d)
  times = {d: [] for d in devices}
  for _ in range(rounds):
    for d in devices:
      times[d].append(chunk(d) / steps * 1e6)
  base = np.asarray(times[devices[0]])
  row = dict(experiment=name, config=path, runs=len(exp.runs()), threads=threads, steps=steps, rounds=rounds,
             picked=machine.cpu_devices(len(exp.runs()), threads),
             us_per_control_step={str(d): float(np.median(t)) for d, t in times.items()},
             vs_first_median_of_rounds={str(d): float(np.median(np.asarray(t) / base)) for d, t in times.items()},
             us_per_round={str(d): t for d, t in times.items()})
  print(f"{name:<8} threads {threads:>2}: " + "  ".join(
      f"{d} dev {row['us_per_control_step'][str(d)]:8.0f} µs ({row['vs_first_median_of_rounds'][str(d)]:.3f}x)"
      for d in devices), flush=True)
  return row


def main():
  ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("--experiments", default="grid")
  ap.add_argument("--devices", default="1,2", help="CPU device counts, the first the baseline")
  ap.add_argument("--threads", type=int, default=None, help="MuJoCo C threads in all (default: every core)")
  ap.add_argument("--steps", type=int, default=500, help="control steps per timed chunk")
  ap.add_argument("--rounds", type=int, default=9)
  ap.add_argument("--out", type=pathlib.Path, default=None)
  args = ap.parse_args()
  devices = [int(d) for d in args.devices.split(",")]
  # before JAX starts: as many CPU devices as the largest count asks for
  os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                             f" --xla_force_host_platform_device_count={max(devices)}").strip()
  from pimax import machine
  threads = args.threads or machine.usable_cores()
  rows = [measure(name, devices, threads, args.steps, args.rounds) for name in args.experiments.split(",")]
  data = dict(common.provenance(), rows=rows)
  out = common.write(args.out or common.ROOT / "results" / "bench" / f"cpu_devices_paired_{common.cpu_name()}.json",
                     data)
  print(f"wrote {out}")


if __name__ == "__main__":
  main()
