"""The pure control step of one world in MJX (docs/method.md §4).

`make_step(model, chains, params)` does the static work once (indices) and returns
``step(mjx_model, data, actions) -> (data, sensors, positions)``: a `lax.scan` over ``substeps``
calls of `mjx.step`, written for one world, to be vmapped by the caller (over worlds, and over
model fields for physics sweeps). A world holds one chain or several (`model.mjcf`); their
actions, sensors and positions are concatenated in chain order.

Also here: the MJX model and data for either implementation (jax, warp; every Warp setting is
`pimax.chain.mjx_warp`'s) and MJX-Warp's contact slots. The map between a world's integration
state and each chain's own is `pimax.chain.state` (re-exported here), which the MuJoCo C
simulator imports without MJX.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from pimax.chain import mjx_warp
from pimax.chain.params import ChainParams
from pimax.chain.state import STATE_SPEC, chain_indices, state_map, state_size  # noqa: F401 (re-exported)


def put_model(model: mujoco.MjModel, impl: str = "jax"):
  """The MJX model of a compiled world, on this process's first device (multi-host safe); for
  warp with the solver's iteration-limit print off (`mjx_warp.quiet_iteration_limit`)."""
  mx = mjx.put_model(model, device=jax.local_devices()[0], impl=impl)
  return mjx_warp.quiet_iteration_limit(mx) if impl == "warp" else mx


def warp_sizes(n_robots: int, batch: int) -> dict:
  """`naconmax` / `njmax` for MJX-Warp, exact upper bounds for a batch of worlds of n_robots
  robots in all (summed over a world's chains).

  Every candidate contact is an explicit sphere–plane pair (at most one contact each):
  6 per robot (2 wheels on the floor, the bumper against 4 walls). Constraint rows per
  world: 4 per wheel contact (condim 3, pyramidal cone), 1 per bumper contact (condim 1),
  at most 1 per hinge limit (a hinge is never near both limits): 12 r + (r - 1) for a chain,
  at most 13 per robot. `naconmax` counts contacts over the whole batch, `njmax` rows per
  world. Undersized, MJX-Warp drops contacts (NaN or wrong dynamics) without failing;
  `overflowed` checks.
  """
  return dict(naconmax=batch * 6 * n_robots, njmax=13 * n_robots)


def make_data(model: mujoco.MjModel, mx, n_robots: int, batch: int):
  """One unbatched mjx.Data for ``mx`` (a `put_model` result), sized for a vmapped batch of
  ``batch`` worlds of n_robots robots in all (warp's contact slots are shared by the batch)."""
  device = jax.local_devices()[0]
  if mx.impl == mjx.Impl.WARP:
    return mjx.make_data(model, device=device, impl="warp", **warp_sizes(n_robots, batch))
  return mjx.make_data(mx, device=device)


def overflowed(data) -> jax.Array:
  """True where MJX-Warp ran out of contact or constraint slots this step (never for jax)."""
  impl = data._impl
  if not hasattr(impl, "naconmax"):
    return jnp.bool_(False)
  ot = mjx_warp.overflow_type()
  slots = int(ot.NEFC | ot.NJMAX_NNZ | ot.BROADPHASE | ot.NARROWPHASE | ot.CCD)
  return (impl.nacon[0] > impl.naconmax) | jnp.any(impl.nefc > impl.njmax) | jnp.any(
      (impl.overflow & slots) != 0)


def make_step(model: mujoco.MjModel, chains: int | Sequence[int], params: ChainParams):
  """Builds the one-world control step. With MJX-Warp, a control step's substeps run in one
  FFI call (`mjx_warp.multistep`).

  Returns:
    ``step(mjx_model, data, actions)`` where ``actions`` is (2 R,) in [-1, 1] (R robots in
    all; left, right per robot, robots in chain order). It returns the new data, the sensor
    vector (2 R,) — each wheel's joint velocity relative to its robot over v_max, clipped to
    [-1, 1] — and every robot's planar position (R, 2), in chain and robot order, as computed
    by the last substep's kinematics (one physics step stale).
  """
  chains = (chains,) if isinstance(chains, int) else tuple(chains)
  idx = chain_indices(model, chains)
  wheel_dofs = jnp.asarray([a for i in idx for a in i.wheel_qvel])
  bodies = jnp.asarray([b for i in idx for b in i.robot_body])
  actuators = np.asarray([a for i in idx for a in i.actuators])
  if not np.array_equal(actuators, np.arange(model.nu)):
    raise ValueError("make_step: actuators must be in chain and robot order (left, right)")
  substeps = params.substeps

  def step(mjx_model, data, actions):
    # v_max from the model (the actuators' ctrlrange), so a v_max sweep batches like any field.
    v_max = mjx_model.actuator_ctrlrange[0, 1]
    data = data.replace(ctrl=jnp.clip(actions, -1.0, 1.0) * v_max)
    if mjx_model.impl == mjx.Impl.WARP:  # only here is Warp imported: `impl = "jax"` needs no warp-lang
      data = mjx_warp.multistep(substeps)(mjx_model, data)
    else:
      data, _ = jax.lax.scan(lambda d, _: (mjx.step(mjx_model, d), None), data, None, length=substeps)
    sensors = jnp.clip(data.qvel[wheel_dofs] / v_max, -1.0, 1.0)
    return data, sensors, data.xpos[bodies, :2]

  return step
