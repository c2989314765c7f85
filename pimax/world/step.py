"""The pure control step of one chain instance in MJX (SPEC.md §4).

`make_step(model, n_robots)` does the static work once (indices, the MJX
model) and returns ``step(mjx_model, data, actions) -> (data, sensors, pos)``:
a `lax.scan` over ``substeps`` calls of `mjx.step`, written for one instance,
to be vmapped by the caller (over instances, and over model fields for
physics sweeps).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx

from pimax.world import chain


def put_model(model: mujoco.MjModel, impl: str = "jax"):
  """The MJX model of a compiled chain, on this process's first device (multi-host safe)."""
  return mjx.put_model(model, device=jax.local_devices()[0], impl=impl)


def make_step(model: mujoco.MjModel, n_robots: int, params: chain.ChainParams):
  """Builds the one-instance control step of a chain.

  Returns:
    ``step(mjx_model, data, actions)`` where ``actions`` is (2 r,) in [-1, 1]
    (left, right per robot, in robot order). It returns the new data, the
    sensor vector (2 r,) — each wheel's joint velocity relative to its robot
    over v_max, clipped to [-1, 1] — and the centre robot's planar position
    (2,), as computed by the last substep's kinematics (0.01 s stale).
  """
  idx = chain.indices(model, n_robots)
  wheel_dofs = jnp.asarray(idx.wheel_qvel)
  centre = idx.centre_body
  substeps = params.substeps

  def step(mjx_model, data, actions):
    # v_max from the model (the actuators' ctrlrange), so a v_max sweep batches like any field.
    v_max = mjx_model.actuator_ctrlrange[0, 1]
    data = data.replace(ctrl=jnp.clip(actions, -1.0, 1.0) * v_max)

    def sub(d, _):
      return mjx.step(mjx_model, d), None

    data, _ = jax.lax.scan(sub, data, None, length=substeps)
    sensors = jnp.clip(data.qvel[wheel_dofs] / v_max, -1.0, 1.0)
    return data, sensors, data.xpos[centre, :2]

  return step


def sensors_of(model: mujoco.MjModel, n_robots: int, qvel, v_max: float):
  """Sensor vector from a qvel array (C-engine or NumPy side), same as `make_step`."""
  import numpy as np
  idx = chain.indices(model, n_robots)
  return np.clip(np.asarray(qvel)[..., list(idx.wheel_qvel)] / v_max, -1.0, 1.0)
