"""Engine throughput: learning and all metrics on, runs × control steps per second.

Not a test. Also reports the device memory of one run's state at paper length
(10^6 steps, default metrics) from the state's shapes (jax.eval_shape).

  python benchmarks/engine.py --robots 5 --control split --runs 4096 --chunk 1000 --chunks 3
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import jax
import numpy as np

from pimax import config
from pimax.engine import cohort as co


def state_bytes(robots: int, control: str, bins: int, steps: int = 1_000_000) -> int:
  exp = config.from_dict(dict(robots=[robots], control=[control], bins=[bins], seeds=1, steps=steps,
                              chunk=1000, checkpoint_every=steps))
  c = co.Cohort.build(exp, co.expand(exp))
  shapes = jax.eval_shape(c.init_state)
  return int(sum(np.prod(x.shape) * x.dtype.itemsize for x in jax.tree.leaves(shapes)))


def bench(robots: int, control: str, bins: int, runs: int, chunk: int, chunks: int, impl: str,
          physics: dict | None = None) -> dict:
  exp = config.from_dict(dict(robots=[robots], control=[control], bins=[bins], seeds=runs, physics=physics or {},
                              steps=chunk * (chunks + 1), chunk=chunk, checkpoint_every=chunk * (chunks + 1),
                              impl=impl, metrics=dict(log_every=min(1000, chunk), coverage_window=min(1000, chunk))))
  t0 = time.perf_counter()
  c = co.Cohort.build(exp, co.expand(exp))
  st = c.init_state()
  st, _ = c.chunk(st)
  jax.block_until_ready(st.t)
  first = time.perf_counter() - t0
  print(f"  {robots}-robot x {runs} runs: build + first chunk {first:.1f} s", flush=True)
  times = []
  for _ in range(chunks):
    t0 = time.perf_counter()
    st, _ = c.chunk(st)
    jax.block_until_ready(st.t)
    times.append(time.perf_counter() - t0)
    print(f"  chunk {times[-1]:.2f} s", flush=True)
  t = float(np.median(times))
  failed = int((np.asarray(st.failed_at) >= 0).sum())
  return dict(config=f"{robots}-{c.n_ctrl}", bins=bins, runs=runs, chunk=chunk, impl=impl, physics=physics or {},
              run_steps_per_s=runs * chunk / t, physics_steps_per_s=runs * chunk * c.base_params.substeps / t,
              control_step_latency_us=t / chunk * 1e6, first_chunk_s=first, chunk_s=times, failed_runs=failed,
              state_bytes_per_run_at_1e6_steps=state_bytes(robots, control, bins))


def main():
  ap = argparse.ArgumentParser()
  ap.add_argument("--robots", default="5")
  ap.add_argument("--control", default="split")
  ap.add_argument("--bins", type=int, default=4)
  ap.add_argument("--runs", default="4096")
  ap.add_argument("--chunk", type=int, default=1000)
  ap.add_argument("--chunks", type=int, default=3)
  ap.add_argument("--impl", default="jax")
  ap.add_argument("--physics", action="append", default=[],
                  help="a variant: comma-separated ChainParams overrides, e.g. timestep=0.02,substeps=5 (repeatable)")
  ap.add_argument("--out", type=pathlib.Path, default=None)
  args = ap.parse_args()
  variants = [{}] if not args.physics else [
      {k: config.parse_set(f"{k}={v}")[k] for k, v in (kv.split("=") for kv in spec.split(",") if kv)}
      for spec in args.physics]
  dev = jax.devices()[0]
  device = getattr(dev, "device_kind", dev.platform)
  rows = []
  for r in (int(x) for x in args.robots.split(",")):
    for n in (int(x) for x in args.runs.split(",")):
      for v in variants:
        rows.append(bench(r, args.control, args.bins, n, args.chunk, args.chunks, args.impl, v))
        print(rows[-1], flush=True)
  print(f"\n{'config':<8}{'runs':>7}{'run-steps/s':>14}{'physics steps/s':>17}{'us/ctrl step':>14}{'MB/run@1e6':>12}  physics")
  for row in rows:
    print(f"{row['config']:<8}{row['runs']:>7}{row['run_steps_per_s']:>14,.0f}{row['physics_steps_per_s']:>17,.0f}"
          f"{row['control_step_latency_us']:>14.0f}{row['state_bytes_per_run_at_1e6_steps'] / 2**20:>12.2f}  {row['physics']}")
  out = args.out or pathlib.Path("results/bench") / f"engine_{device.replace(' ', '_')}.json"
  out.parent.mkdir(parents=True, exist_ok=True)
  out.write_text(json.dumps(dict(device=device, jax=jax.__version__, rows=rows), indent=2))
  print(f"wrote {out}")


if __name__ == "__main__":
  main()
