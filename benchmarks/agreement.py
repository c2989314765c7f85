"""Trajectory agreement: MJX (jax and warp implementations) vs MuJoCo's C engine (float64).

Not a test (tests/test_chain.py and tests/test_warp.py hold the CPU versions with a
tolerance). The same 100 control steps of random wheel commands on one chain, started
from rest; prints and writes, per chain length and implementation, the largest qpos and
sensor deviation from C and the first control step where qpos deviates by more than 1e-3.

  python benchmarks/agreement.py --robots 3,5 --impls jax,warp
  python benchmarks/agreement.py --precision highest   # jax_default_matmul_precision
"""

from __future__ import annotations

import argparse
import json
import pathlib

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from pimax.world import chain, probe, step


def run(n: int, impls: list[str], steps: int = 100) -> list[dict]:
  p = chain.ChainParams()
  m = chain.build(n, p)
  rows = []
  for impl in impls:
    mm = step.put_model(m, impl)
    f = jax.jit(jax.vmap(step.make_step(m, n, p), in_axes=(None, 0, 0)))
    state = dict(d=jax.vmap(lambda _: mjx.forward(mm, step.make_data(m, mm, n, 1)))(jnp.arange(1)))

    def advance(a):
      state["d"], sens, _ = f(mm, state["d"], jnp.asarray(a[None]))
      return state["d"].qpos[0], sens[0]

    dev = probe.versus_c(m, n, p, advance, steps)
    over = dev["qpos_dev"] > 1e-3
    rows.append(dict(robots=n, impl=impl, control_steps=steps, max_qpos_dev=dev["max_qpos_dev"],
                     max_sensor_dev=dev["max_sensor_dev"], c_travel_m=dev["c_travel"],
                     first_step_qpos_dev_over_0_001=int(np.argmax(over)) if over.any() else None))
    print(rows[-1], flush=True)
  return rows


def main():
  ap = argparse.ArgumentParser()
  ap.add_argument("--robots", default="3,5")
  ap.add_argument("--impls", default="jax,warp")
  ap.add_argument("--precision", default=None, help="jax_default_matmul_precision (e.g. highest)")
  ap.add_argument("--out", type=pathlib.Path, default=None)
  args = ap.parse_args()
  if args.precision:
    jax.config.update("jax_default_matmul_precision", args.precision)
  dev = jax.devices()[0]
  device = getattr(dev, "device_kind", dev.platform)
  rows = [r for n in args.robots.split(",") for r in run(int(n), args.impls.split(","))]
  out = args.out or pathlib.Path("results/bench") / f"agreement_{device.replace(' ', '_')}.json"
  out.write_text(json.dumps(dict(card=device, jax=jax.__version__, mujoco=mujoco.__version__,
                                 precision=args.precision, rows=rows), indent=2))
  print(f"wrote {out}")


if __name__ == "__main__":
  main()
