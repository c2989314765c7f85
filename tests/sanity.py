"""Is a chain physically sane under random commands? MuJoCo C, long runs (tests/test_chain.py;
benchmarks/fidelity.py applies it at length). Not part of the package."""

from __future__ import annotations

import mujoco
import numpy as np

from pimax.chain import model as chain_model
from pimax.chain.params import ChainParams


def sanity(p: ChainParams, n_robots: int, steps: int = 10_000, seed: int = 0) -> dict:
  """Random wheel commands, biased so that the chain travels and meets the walls, for
  ``steps`` control steps on MuJoCo C: the extremes a physically sane chain must respect.

  Returns max_hinge (rad, |link angle|), max_xy (m, |robot position| on either axis), z_lo /
  z_hi (m, robot body heights), min_up (smallest z component of a robot's up axis) and
  finite (no NaN anywhere).
  """
  m = chain_model.build(n_robots, p)
  idx = chain_model.indices(m, n_robots)
  d = mujoco.MjData(m)
  rng = np.random.default_rng(seed)
  bias = np.tile([1.0, 0.8], n_robots) * 0.5
  bodies, links = list(idx.robot_body), list(idx.link_qpos)
  hinge, xy, z_lo, z_hi = 0.0, 0.0, np.inf, -np.inf
  for k in range(steps):
    a = np.clip(rng.uniform(-1, 1, 2 * n_robots) + (bias if k % 2000 < 1500 else -bias), -1, 1)
    d.ctrl[:] = a * p.v_max
    for _ in range(p.substeps):
      mujoco.mj_step(m, d)
    if links:
      hinge = max(hinge, float(np.abs(d.qpos[links]).max()))
    xy = max(xy, float(np.abs(d.xpos[bodies, :2]).max()))
    z = d.xpos[bodies, 2]
    z_lo, z_hi = min(z_lo, float(z.min())), max(z_hi, float(z.max()))
  up = d.xmat[bodies].reshape(-1, 3, 3)[:, 2, 2]
  return dict(max_hinge=hinge, max_xy=xy, z_lo=z_lo, z_hi=z_hi, min_up=float(up.min()),
              finite=bool(np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))))
