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
import numpy as np
from mujoco import mjx

from pimax.world import chain


def put_model(model: mujoco.MjModel, impl: str = "jax"):
  """The MJX model of a compiled chain, on this process's first device (multi-host safe).

  For warp, the solver's "iteration limit reached" print is switched off (a fixed, small
  iteration count is a choice here, as in the jax implementation, which never prints);
  overflows of contact and constraint slots still print, and `overflowed` flags them.
  """
  mx = mjx.put_model(model, device=jax.local_devices()[0], impl=impl)
  if impl == "warp":
    ot = _overflow_type()
    quiet = int(ot.ALL) & ~int(ot.ITERATIONS | ot.LS_ITERATIONS)
    mx = mx.replace(opt=mx.opt.replace(_impl=mx.opt._impl.replace(warn_overflow=quiet)))
  return mx


def _overflow_type():
  from mujoco.mjx.third_party.mujoco_warp._src.types import OverflowType
  return OverflowType


def warp_sizes(n_robots: int, batch: int) -> dict:
  """`naconmax` / `njmax` for MJX-Warp, exact upper bounds for a batch of chains.

  Every candidate contact is an explicit sphere–plane pair (at most one contact each):
  6 per robot (2 wheels on the floor, the bumper against 4 walls). Constraint rows per
  world: 4 per wheel contact (condim 3, pyramidal cone), 1 per bumper contact (condim 1),
  at most 1 per hinge limit (a hinge is never near both limits): 12 r + (r - 1).
  `naconmax` counts contacts over the whole batch, `njmax` rows per world. Undersized,
  MJX-Warp drops contacts (NaN or wrong dynamics) without failing; `overflowed` checks.
  """
  return dict(naconmax=batch * 6 * n_robots, njmax=13 * n_robots)


def make_data(model: mujoco.MjModel, mx, n_robots: int, batch: int):
  """One unbatched mjx.Data for ``mx`` (a `put_model` result), sized for a vmapped batch."""
  device = jax.local_devices()[0]
  if mx.impl == mjx.Impl.WARP:
    return mjx.make_data(model, device=device, impl="warp", **warp_sizes(n_robots, batch))
  return mjx.make_data(mx, device=device)


def overflowed(data) -> jax.Array:
  """True where MJX-Warp ran out of contact or constraint slots this step (never for jax)."""
  impl = data._impl
  if not hasattr(impl, "naconmax"):
    return jnp.bool_(False)
  ot = _overflow_type()
  slots = int(ot.NEFC | ot.NJMAX_NNZ | ot.BROADPHASE | ot.NARROWPHASE | ot.CCD)
  return (impl.nacon[0] > impl.naconmax) | jnp.any(impl.nefc > impl.njmax) | jnp.any(
      (impl.overflow & slots) != 0)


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
  idx = chain.indices(model, n_robots)
  return np.clip(np.asarray(qvel)[..., list(idx.wheel_qvel)] / v_max, -1.0, 1.0)


def _batched_leaf(impl: str):
  """``path -> bool``: does this mjx.Data leaf carry the run axis? (warp keeps its contact and
  constraint slots as one array for the whole batch.)"""
  if impl != "warp":
    return lambda path: True
  from mujoco.mjx._src.types import tree_path_to_attr_str
  from mujoco.mjx.warp import types as mjxw_types
  table = mjxw_types._BATCH_DIM["Data"]  # pylint: disable=protected-access
  return lambda path: table.get(tree_path_to_attr_str(path), True)


def merge_data(datas: list, impl: str):
  """Batched mjx.Data of several groups of runs -> one batch (warp's shared slots from the first,
  which must be sized for the whole merged batch)."""
  batched = _batched_leaf(impl)
  return jax.tree_util.tree_map_with_path(
      lambda path, *xs: jnp.concatenate(xs) if batched(path) else xs[0], *datas)


def split_data(data, cuts, impl: str) -> list:
  """Inverse of `merge_data`: the parts before, between and after the run indices ``cuts``
  (as `jnp.split`); each part gets the shared slots."""
  batched = _batched_leaf(impl)
  bounds = [0, *(int(c) for c in cuts), None]
  return [jax.tree_util.tree_map_with_path(lambda path, x: x[lo:hi] if batched(path) else x, data)
          for lo, hi in zip(bounds[:-1], bounds[1:])]
