"""Measurements of a chain's embodiment with MuJoCo C (the wheel lag, slip)."""

from __future__ import annotations

import mujoco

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
