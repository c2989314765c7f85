"""Fidelity of larger physics timesteps against a small-timestep reference (MuJoCo C, CPU).

For each (timestep, substeps) with timestep × substeps = 0.1 s: the wheel lag (fraction of a
−3/4 → +3/4 command step covered after one control period), straight-line slip, and the
deviation of a 100-control-step random-command trajectory of a 3-robot chain from the
reference (dt = 2.5 ms). Writes results/bench/timestep.json.

  python benchmarks/timestep.py
"""

from __future__ import annotations

import dataclasses
import json
import pathlib

import mujoco
import numpy as np

from pimax.world import chain
from pimax.world.probe import lag_and_slip


def trajectory(p: chain.ChainParams, acts):
  m = chain.build(3, p)
  idx = chain.indices(m, 3)
  d = mujoco.MjData(m)
  out = []
  for a in acts:
    d.ctrl[:] = a * p.v_max
    for _ in range(p.substeps):
      mujoco.mj_step(m, d)
    out.append(np.concatenate([d.xpos[list(idx.robot_body), :2].ravel(), d.qvel[list(idx.wheel_qvel)] / p.v_max]))
  return np.array(out)


def main():
  base = chain.ChainParams()
  acts = np.random.default_rng(0).uniform(-1, 1, (100, 6))
  ref_p = dataclasses.replace(base, timestep=0.0025, substeps=40)
  ref = trajectory(ref_p, acts)
  rows = []
  for dt, n in ((0.0025, 40), (0.005, 20), (0.01, 10), (0.02, 5), (0.025, 4), (0.05, 2)):
    p = dataclasses.replace(base, timestep=dt, substeps=n)
    lag, slip = lag_and_slip(p)
    tr = trajectory(p, acts)
    pos_err = float(np.abs(tr[:, :6] - ref[:, :6]).max())
    sens_err = float(np.abs(tr[:, 6:] - ref[:, 6:]).max())
    rows.append(dict(timestep=dt, substeps=n, lag_fraction_01s=lag, slip=slip, max_pos_err_m=pos_err,
                     max_sensor_err=sens_err, finite=bool(np.isfinite(tr).all())))
    print(rows[-1], flush=True)
  out = pathlib.Path("results/bench/timestep.json")
  out.parent.mkdir(parents=True, exist_ok=True)
  out.write_text(json.dumps(rows, indent=2))
  print(f"wrote {out}")


if __name__ == "__main__":
  main()
