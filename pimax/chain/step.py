"""The pure control step of one world in MJX (docs/method.md §4).

`make_step(model, chains, params)` does the static work once (indices) and returns
``step(mjx_model, data, actions) -> (data, sensors, pos)``: a `lax.scan` over ``substeps``
calls of `mjx.step`, written for one world, to be vmapped by the caller (over worlds, and over
model fields for physics sweeps). A world holds one chain or several (`model.mjcf`); their
actions, sensors and positions are concatenated in chain order.

Also here: the MJX model and data for either implementation (jax, warp; every Warp setting is
`pimax.chain.mjx_warp`'s), MJX-Warp's contact slots, and the map between a world's integration state and each chain's own, so that a
checkpoint holds one state per run whatever world the run was stepped in.
"""

from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from pimax.chain import model as chain_model, mjx_warp
from pimax.chain.params import ChainParams

STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION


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


def chain_indices(model: mujoco.MjModel, chains: Sequence[int]) -> list[chain_model.Indices]:
  return [chain_model.indices(model, n, k, len(chains)) for k, n in enumerate(chains)]


def make_step(model: mujoco.MjModel, chains: int | Sequence[int], params: ChainParams, one_call: bool = True):
  """Builds the one-world control step. With MJX-Warp, a control step's substeps run in one
  FFI call (`mjx_warp.multistep`; ``one_call=False``, one call each, is for benchmarks).

  Returns:
    ``step(mjx_model, data, actions)`` where ``actions`` is (2 R,) in [-1, 1] (R robots in
    all; left, right per robot, robots in chain order). It returns the new data, the sensor
    vector (2 R,) — each wheel's joint velocity relative to its robot over v_max, clipped to
    [-1, 1] — and each chain's centre robot's planar position (n_chains, 2), as computed by
    the last substep's kinematics (one physics step stale).
  """
  chains = (chains,) if isinstance(chains, int) else tuple(chains)
  idx = chain_indices(model, chains)
  wheel_dofs = jnp.asarray([a for i in idx for a in i.wheel_qvel])
  centres = jnp.asarray([i.centre_body for i in idx])
  actuators = np.asarray([a for i in idx for a in i.actuators])
  if not np.array_equal(actuators, np.arange(model.nu)):
    raise ValueError("make_step: actuators must be in chain and robot order (left, right)")
  substeps = params.substeps
  multistep = mjx_warp.multistep(substeps) if one_call else None

  def step(mjx_model, data, actions):
    # v_max from the model (the actuators' ctrlrange), so a v_max sweep batches like any field.
    v_max = mjx_model.actuator_ctrlrange[0, 1]
    data = data.replace(ctrl=jnp.clip(actions, -1.0, 1.0) * v_max)
    if multistep is not None and mjx_model.impl == mjx.Impl.WARP:
      data = multistep(mjx_model, data)
    else:
      data, _ = jax.lax.scan(lambda d, _: (mjx.step(mjx_model, d), None), data, None, length=substeps)
    sensors = jnp.clip(data.qvel[wheel_dofs] / v_max, -1.0, 1.0)
    return data, sensors, data.xpos[centres, :2]

  return step


def sensors_of(model: mujoco.MjModel, n_robots: int, qvel, v_max: float):
  """Sensor vector of a single-chain world from a qvel array (C-engine or NumPy side), as
  `make_step` computes it."""
  idx = chain_model.indices(model, n_robots)
  return np.clip(np.asarray(qvel)[..., list(idx.wheel_qvel)] / v_max, -1.0, 1.0)


# ------------------------------------------------------------------ states: world <-> chains


def state_size(model: mujoco.MjModel) -> int:
  return mujoco.mj_stateSize(model, STATE_SPEC)


def state_map(world: mujoco.MjModel, chains: Sequence[int], k: int, params: ChainParams) -> np.ndarray:
  """Indices into the world's integration state of chain k's own state, laid out as the
  integration state of a world holding that chain alone: ``chain_state = world_state[map]``.

  Every component of the state is a per-element array (time; qpos by joint; qvel, the
  warm start and applied forces by dof; ctrl by actuator; applied body wrenches by body), so
  each element of the lone chain's state has exactly one counterpart in the world's, found
  by name. A world of one chain maps onto itself.
  """
  chains = tuple(chains)
  alone = chain_model.build(chains[k], params)
  pre = chain_model.prefix(k, len(chains))
  return _layout(alone, world, pre)


def _layout(alone: mujoco.MjModel, world: mujoco.MjModel, pre: str) -> np.ndarray:
  obj = mujoco.mjtObj
  name = lambda m, kind, i: mujoco.mj_id2name(m, kind, i)
  wid = lambda kind, n: mujoco.mj_name2id(world, kind, pre + n if n != "world" else n)
  qpos, dofs = [], []
  for j in range(alone.njnt):
    wj = wid(obj.mjOBJ_JOINT, name(alone, obj.mjOBJ_JOINT, j))
    width = {0: 7, 1: 4}.get(int(alone.jnt_type[j]), 1)
    qpos += list(range(world.jnt_qposadr[wj], world.jnt_qposadr[wj] + width))
    dwidth = {0: 6, 1: 3}.get(int(alone.jnt_type[j]), 1)
    dofs += list(range(world.jnt_dofadr[wj], world.jnt_dofadr[wj] + dwidth))
  acts = [wid(obj.mjOBJ_ACTUATOR, name(alone, obj.mjOBJ_ACTUATOR, a)) for a in range(alone.nu)]
  bodies = [0] + [wid(obj.mjOBJ_BODY, name(alone, obj.mjOBJ_BODY, b)) for b in range(1, alone.nbody)]
  if alone.na or alone.neq or alone.nmocap or alone.nuserdata or alone.nplugin:
    raise ValueError("state_map: activations, equalities, mocap bodies, user data and plugins "
                     "are not part of a chain")
  # mjSTATE_INTEGRATION in MuJoCo's order: time, qpos, qvel, act, warm start, ctrl,
  # qfrc_applied, xfrc_applied (and the empty components above).
  size = {"qpos": world.nq, "qvel": world.nv, "act": world.na, "warm": world.nv, "ctrl": world.nu,
          "qfrc": world.nv, "xfrc": 6 * world.nbody}
  offset, out = 1, [0]
  for comp, idx in (("qpos", qpos), ("qvel", dofs), ("act", []), ("warm", dofs), ("ctrl", acts),
                    ("qfrc", dofs), ("xfrc", [6 * b + e for b in bodies for e in range(6)])):
    out += [offset + i for i in idx]
    offset += size[comp]
  out = np.asarray(out, np.int64)
  if offset != state_size(world) or len(out) != state_size(alone):
    raise ValueError("state_map: the integration state has components this map does not know")
  return out
