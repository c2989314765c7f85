"""Measurements of a chain's embodiment with MuJoCo C (the wheel lag, slip)."""

from __future__ import annotations

import mujoco
import numpy as np

from pimax.chain import model as chain_model
from pimax.chain.params import ChainParams


def lag_and_slip(p: ChainParams) -> tuple[float, float]:
  """(fraction of a −3/4 → +3/4 v_max command step a wheel covers in one control period,
  slip 1 − body speed / (wheel speed × radius) driving straight at +3/4), for a single robot."""
  m = chain_model.build(1, p)
  idx = chain_model.indices(m, 1)
  d = mujoco.MjData(m)
  d.ctrl[:] = -0.75 * p.v_max
  for _ in range(round(3.0 / p.timestep)):
    mujoco.mj_step(m, d)
  v0 = d.qvel[idx.wheel_qvel[0]]
  d.ctrl[:] = 0.75 * p.v_max
  for _ in range(p.substeps):
    mujoco.mj_step(m, d)
  lag = (d.qvel[idx.wheel_qvel[0]] - v0) / (1.5 * p.v_max)
  for _ in range(round(2.0 / p.timestep)):
    mujoco.mj_step(m, d)
  x0, t0 = d.qpos[0], d.time
  for _ in range(round(3.0 / p.timestep)):
    mujoco.mj_step(m, d)
  slip = 1 - (d.qpos[0] - x0) / (d.time - t0) / (d.qvel[idx.wheel_qvel[0]] * p.wheel_radius)
  return float(lag), float(slip)


def versus_c(m: mujoco.MjModel, n_robots: int, p: ChainParams, advance, steps: int = 100,
             seed: int = 0) -> dict:
  """Runs `steps` control steps of the same uniform random wheel commands (seed ``seed``) on
  MuJoCo C (float64) and through ``advance(actions) -> (qpos, sensors)`` (one MJX instance),
  from the state both start in, and returns the deviations:

  max_qpos_dev, max_sensor_dev (over steps and coordinates), qpos_dev (per step, (steps,)),
  c_travel (the largest |x| or |y| the C chain reached: it must have moved for this to mean much).
  """
  from pimax.chain import step  # here, not at the top: it imports jax, which lag_and_slip does not need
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
    ds.append(np.abs(np.asarray(s) - step.sensors_of(m, n_robots, dc.qvel, p.v_max)).max())
    travel = max(travel, float(np.abs(dc.qpos[:2]).max()))
  return dict(max_qpos_dev=float(max(dq)), max_sensor_dev=float(max(ds)), qpos_dev=np.array(dq),
              c_travel=travel)
