"""Physics only: MJX (vmapped, jitted) and plain multi-threaded MuJoCo C on the same world.

Not a test. Used by compare.py; on its own it prints a table:

  python -m benchmarks.physics --batches 1,64,256 --robots 1,5          # CPU
  python -m benchmarks.physics --batches 1,256,4096 --robots 1,3,5 --impl warp
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx, rollout

from pimax.chain import model as chain
from pimax.chain import step
from pimax.chain.params import ChainParams


def _chains(chains) -> tuple:
  return (chains,) if isinstance(chains, int) else tuple(chains)


def _ten_calls(m, chains, params):
  """The control step with one MJX-Warp FFI call per substep (what the engine did before
  `mjx_warp.multistep`), returning what `step.make_step`'s step returns."""
  idx = step.chain_indices(m, chains)
  wheels = jnp.asarray([a for i in idx for a in i.wheel_qvel])
  bodies = jnp.asarray([b for i in idx for b in i.robot_body])

  def one(mx, d, actions):
    v_max = mx.actuator_ctrlrange[0, 1]
    d = d.replace(ctrl=jnp.clip(actions, -1.0, 1.0) * v_max)
    d = jax.lax.scan(lambda d, _: (mjx.step(mx, d), None), d, None, length=params.substeps)[0]
    return d, jnp.clip(d.qvel[wheels] / v_max, -1.0, 1.0), d.xpos[bodies, :2]

  return one


def bench_mjx(chains, batch: int, control_steps: int, params: ChainParams, impl: str, one_call: bool = True,
              repeats: int = 3, trace_dir=None) -> dict:
  """One world of ``chains`` (a chain length, or several sharing a world), ``batch`` worlds,
  random commands: µs per batched control step and physics steps per second. With
  ``trace_dir``, one more call runs under jax.profiler and its trace is kept there."""
  chains = _chains(chains)
  n_robots = sum(chains)
  m = chain.build(chains, params)
  mm = step.put_model(m, impl=impl)
  one = step.make_step(m, chains, params) if one_call else _ten_calls(m, chains, params)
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
  finite = bool(np.all(np.isfinite(np.asarray(s))))
  phys = control_steps * params.substeps
  row = dict(engine=f"mjx-{impl}", chains=list(chains), robots=n_robots, batch=batch, substeps=params.substeps,
             one_call=one_call, physics_steps_per_s=batch * phys / t, latency_us_per_physics_step=t / phys * 1e6,
             latency_us_per_control_step=t / control_steps * 1e6, first_call_s=compile_s, timed_s=t, finite=finite)
  if trace_dir is not None:
    import pathlib
    trace_dir = pathlib.Path(trace_dir)
    trace_dir.mkdir(parents=True, exist_ok=True)
    with jax.profiler.trace(str(trace_dir), create_perfetto_trace=True):
      data, key, s = fn(data, key)
      jax.block_until_ready(s)
    row["trace_dir"] = str(trace_dir)
  return row


def bench_c(chains, batch: int, control_steps: int, params: ChainParams, nthread: int) -> dict:
  """MuJoCo C (`mujoco.rollout`, ``nthread`` threads) on the same world, same dt and substeps."""
  chains = _chains(chains)
  m = chain.build(chains, params)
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
  return dict(engine=f"mujoco-c-{nthread}t", chains=list(chains), robots=sum(chains), batch=batch,
              substeps=params.substeps, threads=nthread, physics_steps_per_s=batch * nstep / t,
              us_per_physics_step_per_core=t / nstep / batch * 1e6 * nthread, timed_s=t)


def main():
  ap = argparse.ArgumentParser()
  ap.add_argument("--batches", default="1,16,64,256")
  ap.add_argument("--robots", default="1,3,5")
  ap.add_argument("--control-steps", type=int, default=20)
  ap.add_argument("--c-batch", type=int, default=1024)
  ap.add_argument("--threads", type=int, default=os.cpu_count())
  ap.add_argument("--impl", default="jax")
  ap.add_argument("--physics", default="", help="ChainParams overrides, e.g. timestep=0.02,substeps=5")
  args = ap.parse_args()
  over = {k: type(getattr(ChainParams(), k))(v) for k, v in (kv.split("=") for kv in args.physics.split(",") if kv)}
  params = dataclasses.replace(ChainParams(), **over)
  rows = []
  for r in (int(x) for x in args.robots.split(",")):
    rows.append(bench_c(r, args.c_batch, args.control_steps, params, args.threads))
    for b in (int(x) for x in args.batches.split(",")):
      rows.append(bench_mjx(r, b, args.control_steps, params, args.impl))
  print(f"{'engine':<16}{'robots':>7}{'batch':>8}{'physics steps/s':>17}")
  for row in rows:
    print(f"{row['engine']:<16}{row['robots']:>7}{row['batch']:>8}{row['physics_steps_per_s']:>17,.0f}")


if __name__ == "__main__":
  main()
