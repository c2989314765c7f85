"""MJX against MuJoCo C on the same commands (tests of both MJX implementations; also
benchmarks/agreement.py). Not part of the package."""

from __future__ import annotations

import mujoco
import numpy as np

from pimax.chain import model as chain_model
from pimax.chain.params import ChainParams


def versus_c(m: mujoco.MjModel, n_robots: int, p: ChainParams, advance, steps: int = 100,
             seed: int = 0) -> dict:
  """Runs `steps` control steps of the same uniform random wheel commands (seed ``seed``) on
  MuJoCo C (float64) and through ``advance(actions) -> (qpos, sensors)`` (one MJX instance),
  from the state both start in, and returns the deviations:

  max_qpos_dev, max_sensor_dev (over steps and coordinates), qpos_dev (per step, (steps,)),
  c_travel (the largest |x| or |y| the C chain reached: it must have moved for this to mean much).
  """
  acts = np.random.default_rng(seed).uniform(-1, 1, (steps, 2 * n_robots)).astype(np.float32)
  dc = mujoco.MjData(m)
  mujoco.mj_forward(m, dc)
  dq, ds, travel = [], [], 0.0
  for k in range(steps):
    q, s = advance(acts[k])
    dc.ctrl[:] = acts[k] * p.v_max
    for _ in range(p.substeps):
      mujoco.mj_step(m, dc)
    dq.append(np.abs(np.asarray(q) - dc.qpos).max())
    ds.append(np.abs(np.asarray(s) - sensors_of(m, n_robots, dc.qvel, p.v_max)).max())
    travel = max(travel, float(np.abs(dc.qpos[:2]).max()))
  return dict(max_qpos_dev=float(max(dq)), max_sensor_dev=float(max(ds)), qpos_dev=np.array(dq),
              c_travel=travel)


def sensors_of(model: mujoco.MjModel, n_robots: int, qvel, v_max: float):
  """Sensor vector of a single-chain world from a qvel array (C-engine or NumPy side), as
  `make_step` computes it."""
  idx = chain_model.indices(model, n_robots)
  return np.clip(np.asarray(qvel)[..., list(idx.wheel_qvel)] / v_max, -1.0, 1.0)
