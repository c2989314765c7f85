"""Trajectory agreement of the two simulators: MJX (jax and warp implementations, float32) vs
MuJoCo's C engine (float64), which the mujoco simulator steps exactly (a Batch is bit for bit a
serial mj_step loop: tests/test_mujoco.py).

Not a test (tests/test_chain.py and tests/test_warp.py hold the CPU versions with a
tolerance). The same 100 control steps of random wheel commands on one chain, started from
rest; per chain length, implementation and matmul precision of the jax implementation, the
largest qpos and sensor deviation from C, the deviation at every control step, and the first
control step where qpos deviates by more than 1e-3. The engine runs the jax implementation at
"highest" (full float32) precision. One new JSON per call, with command, commit, machine.

  python -m benchmarks.agreement --robots 3,5 --impls jax,warp --precisions highest,default
  python -m benchmarks.agreement --physics timestep=0.01,substeps=10,integrator=Euler,root=front
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from pimax.chain import model as chain
from pimax.chain import step
from pimax.chain.params import ChainParams
from tests import probe  # MJX against C on the same commands, as the tests measure it


def run(n: int, impl: str, p: ChainParams, precision: str | None, steps: int = 100) -> dict:
  m = chain.build(n, p)
  mm = step.put_model(m, impl)
  ctx = jax.default_matmul_precision(precision) if precision else contextlib.nullcontext()
  with ctx:
    f = jax.jit(jax.vmap(step.make_step(m, n, p), in_axes=(None, 0, 0)))
    d0 = step.make_data(m, mm, n, 1)
    state = dict(d=jax.jit(jax.vmap(lambda _: mjx.forward(mm, d0)))(jnp.arange(1)))

    def advance(a):
      state["d"], sens, _ = f(mm, state["d"], jnp.asarray(a[None]))
      return state["d"].qpos[0], sens[0]

    dev = probe.versus_c(m, n, p, advance, steps)
  over = dev["qpos_dev"] > 1e-3
  return dict(robots=n, impl=impl, precision=precision if impl == "jax" else None, control_steps=steps,
              max_qpos_dev=dev["max_qpos_dev"], max_sensor_dev=dev["max_sensor_dev"], c_travel_m=dev["c_travel"],
              first_step_qpos_dev_over_0_001=int(np.argmax(over)) if over.any() else None,
              qpos_dev_per_step=[float(x) for x in dev["qpos_dev"]])


def main():
  ap = argparse.ArgumentParser()
  ap.add_argument("--robots", default="3,5")
  ap.add_argument("--impls", default="jax,warp")
  ap.add_argument(
    "--precisions", default="highest,default", help="jax_default_matmul_precision values ('default': none)"
  )
  ap.add_argument("--physics", default="", help="ChainParams overrides, e.g. timestep=0.01,substeps=10")
  ap.add_argument("--out", type=pathlib.Path, default=None)
  args = ap.parse_args()
  over = {k: type(getattr(ChainParams(), k))(v) for k, v in (kv.split("=") for kv in args.physics.split(",") if kv)}
  p = dataclasses.replace(ChainParams(), **over)
  dev = jax.devices()[0]
  device = getattr(dev, "device_kind", dev.platform)
  rows = []
  for n in (int(x) for x in args.robots.split(",")):
    for impl in args.impls.split(","):
      for prec in (args.precisions.split(",") if impl == "jax" else ["default"]):
        rows.append(run(n, impl, p, None if prec == "default" else prec))
        print(rows[-1], flush=True)
  from benchmarks import common
  out = common.write(args.out or common.ROOT / "results" / "bench" / f"agreement_{device.replace(' ', '_')}.json",
                     dict(common.provenance(), card=device, physics=dataclasses.asdict(p), rows=rows))
  print(f"wrote {out}")


if __name__ == "__main__":
  main()
