"""Physics-only throughput: MJX (vmapped, jitted) vs plain multi-threaded MuJoCo C.

Not a test. Prints a table and writes JSON (default results/bench/physics_<device>.json).

  python benchmarks/physics.py --batches 1,64,256 --robots 1,5          # CPU
  python benchmarks/physics.py --batches 1,256,4096,16384 --robots 1,3,5 # GPU
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx, rollout

from pimax.world import chain, step


def bench_mjx(n_robots: int, batch: int, control_steps: int, params: chain.ChainParams, impl: str,
              repeats: int = 3):
  m = chain.build(n_robots, params)
  mm = step.put_model(m, impl=impl)
  one = step.make_step(m, n_robots, params)
  d0 = step.make_data(m, mm, n_robots, batch)

  def run(data, key):
    def body(carry, _):
      d, k = carry
      k, sub = jax.random.split(k)
      acts = jax.random.uniform(sub, (batch, 2 * n_robots), minval=-1, maxval=1)
      d, sens, _ = jax.vmap(one, in_axes=(None, 0, 0))(mm, d, acts)
      return (d, k), sens[:, 0]
    (data, key), s = jax.lax.scan(body, (data, key), None, length=control_steps)
    return data, key, s

  fn = jax.jit(run, donate_argnums=(0,))
  data = jax.jit(jax.vmap(lambda _: mjx.forward(mm, d0)))(jnp.arange(batch))
  key = jax.random.key(0)
  t0 = time.perf_counter()
  data, key, s = fn(data, key)
  jax.block_until_ready(s)
  compile_s = time.perf_counter() - t0
  times = []
  for _ in range(repeats):
    t0 = time.perf_counter()
    data, key, s = fn(data, key)
    jax.block_until_ready(s)
    times.append(time.perf_counter() - t0)
  t = float(np.median(times))
  assert np.all(np.isfinite(np.asarray(s))), "NaN in MJX state"
  phys = control_steps * params.substeps
  return dict(engine=f"mjx-{impl}", robots=n_robots, batch=batch, physics_steps_per_s=batch * phys / t,
              latency_us_per_physics_step=t / phys * 1e6, first_call_s=compile_s, timed_s=t)


def bench_c(n_robots: int, batch: int, control_steps: int, params: chain.ChainParams, nthread: int):
  m = chain.build(n_robots, params)
  datas = [mujoco.MjData(m) for _ in range(nthread)]
  d = datas[0]
  mujoco.mj_forward(m, d)
  spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
  state0 = np.empty(mujoco.mj_stateSize(m, spec))
  mujoco.mj_getState(m, d, state0, spec)
  nstep = control_steps * params.substeps
  rng = np.random.default_rng(0)
  ctrl = np.repeat(rng.uniform(-1, 1, (batch, control_steps, m.nu)) * params.v_max, params.substeps, axis=1)
  init = np.tile(state0, (batch, 1))
  with rollout.Rollout(nthread=nthread) as r:
    r.rollout([m] * batch, datas, init, ctrl, nstep=nstep)  # warm the pool
    times = []
    for _ in range(3):
      t0 = time.perf_counter()
      r.rollout([m] * batch, datas, init, ctrl, nstep=nstep)
      times.append(time.perf_counter() - t0)
  t = float(np.median(times))
  return dict(engine=f"mujoco-c-{nthread}t", robots=n_robots, batch=batch,
              physics_steps_per_s=batch * nstep / t, latency_us_per_physics_step=t / nstep * 1e6 * nthread / batch
              if batch >= nthread else t / nstep * 1e6, timed_s=t)


def main():
  ap = argparse.ArgumentParser()
  ap.add_argument("--batches", default="1,16,64,256")
  ap.add_argument("--robots", default="1,3,5")
  ap.add_argument("--control-steps", type=int, default=20)
  ap.add_argument("--c-batch", type=int, default=1024)
  ap.add_argument("--threads", type=int, default=os.cpu_count())
  ap.add_argument("--impl", default="jax")
  ap.add_argument("--out", type=pathlib.Path, default=None)
  args = ap.parse_args()
  params = chain.ChainParams()
  dev = jax.devices()[0]
  device = getattr(dev, "device_kind", dev.platform)
  rows = []
  for r in (int(x) for x in args.robots.split(",")):
    rows.append(bench_c(r, args.c_batch, args.control_steps, params, args.threads))
    print(rows[-1], flush=True)
    for b in (int(x) for x in args.batches.split(",")):
      rows.append(bench_mjx(r, b, args.control_steps, params, args.impl))
      print(rows[-1], flush=True)
  print(f"\n{'engine':<16}{'robots':>7}{'batch':>8}{'steps/s':>14}{'us/step':>10}")
  for row in rows:
    print(f"{row['engine']:<16}{row['robots']:>7}{row['batch']:>8}{row['physics_steps_per_s']:>14,.0f}"
          f"{row['latency_us_per_physics_step']:>10.1f}")
  out = args.out or pathlib.Path("results/bench") / f"physics_{device.replace(' ', '_')}.json"
  out.parent.mkdir(parents=True, exist_ok=True)
  meta = dict(device=device, platform=dev.platform, host_cpus=os.cpu_count(), threads=args.threads,
              jax=jax.__version__, mujoco=mujoco.__version__, python=platform.python_version(),
              substeps=params.substeps, timestep=params.timestep, control_steps=args.control_steps)
  out.write_text(json.dumps(dict(meta=meta, rows=rows), indent=2))
  print(f"wrote {out}")


if __name__ == "__main__":
  main()
