"""The pure control step of one world in MJX (docs/method.md §4).

`make_step(model, chains, params)` does the static work once (indices) and returns
``step(mjx_model, data, actions) -> (data, sensors, pos)``: a `lax.scan` over ``substeps``
calls of `mjx.step`, written for one world, to be vmapped by the caller (over worlds, and over
model fields for physics sweeps). A world holds one chain or several (`model.mjcf`); their
actions, sensors and positions are concatenated in chain order.

Also here: the MJX model and data for either implementation (jax, warp), MJX-Warp's contact
slots, and the map between a world's integration state and each chain's own, so that a
checkpoint holds one state per run whatever world the run was stepped in.
"""

from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from pimax.chain import model as chain_model
from pimax.chain.params import ChainParams

STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION


def warp_deterministic(on: bool = True) -> None:
  """Warp's run-to-run deterministic atomics for every MuJoCo Warp kernel module (this
  process): its float sums and contact-slot counters otherwise depend on thread timing on a
  GPU, and runs of one config differ bit for bit. Warp sorts the atomic records instead."""
  import warp
  mode = warp.DeterministicMode.RUN_TO_RUN if on else warp.DeterministicMode.NOT_GUARANTEED
  warp.config.deterministic = mode  # modules created from now on
  from warp._src import context
  for name, module in list(context.user_modules.items()):  # and those created already
    if "mujoco_warp" in name and module.options.get("deterministic") != mode:
      module.options["deterministic"] = mode
      module.mark_modified()


def put_model(model: mujoco.MjModel, impl: str = "jax", deterministic: bool = False):
  """The MJX model of a compiled world, on this process's first device (multi-host safe).

  For warp, the solver's "iteration limit reached" print is switched off (a fixed, small
  iteration count is a choice here, as in the jax implementation, which never prints);
  overflows of contact and constraint slots still print, and `overflowed` flags them. With
  ``deterministic``, Warp's atomics are run-to-run deterministic (bitwise on a GPU, measured
  about 9x slower per control step on an H100: benchmarks/NOTES.md).
  """
  if impl == "warp":
    import warp
    warp.config.quiet = True  # no start-up banner, no line per kernel module loaded
    if hasattr(warp, "LOG_WARNING"):
      warp.config.log_level = warp.LOG_WARNING
  mx = mjx.put_model(model, device=jax.local_devices()[0], impl=impl)
  if impl == "warp":
    warp_deterministic(deterministic)
    ot = _overflow_type()
    quiet = int(ot.ALL) & ~int(ot.ITERATIONS | ot.LS_ITERATIONS)
    mx = mx.replace(opt=mx.opt.replace(_impl=mx.opt._impl.replace(warn_overflow=quiet)))
  return mx


def _overflow_type():
  from mujoco.mjx.third_party.mujoco_warp._src.types import OverflowType
  return OverflowType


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
  ot = _overflow_type()
  slots = int(ot.NEFC | ot.NJMAX_NNZ | ot.BROADPHASE | ot.NARROWPHASE | ot.CCD)
  return (impl.nacon[0] > impl.naconmax) | jnp.any(impl.nefc > impl.njmax) | jnp.any(
      (impl.overflow & slots) != 0)


def chain_indices(model: mujoco.MjModel, chains: Sequence[int]) -> list[chain_model.Indices]:
  return [chain_model.indices(model, n, k, len(chains)) for k, n in enumerate(chains)]


def make_step(model: mujoco.MjModel, chains: int | Sequence[int], params: ChainParams, warp_graph: bool = True):
  """Builds the one-world control step. With MJX-Warp and ``warp_graph``, a control step's
  substeps run in one FFI call (`warp_multistep`) instead of one call each.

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

  def step(mjx_model, data, actions):
    # v_max from the model (the actuators' ctrlrange), so a v_max sweep batches like any field.
    v_max = mjx_model.actuator_ctrlrange[0, 1]
    data = data.replace(ctrl=jnp.clip(actions, -1.0, 1.0) * v_max)
    if warp_graph and mjx_model.impl == mjx.Impl.WARP:
      data = warp_multistep(substeps)(mjx_model, data)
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


# ------------------------------------------------------------------ MJX-Warp: substeps in one call

_MULTISTEP: dict = {}


def warp_multistep(n: int):
  """``step_n(mjx_model, data)``: n physics steps of MJX-Warp in one FFI call.

  MJX's warp `step` is one Python FFI call per physics step, whose cost grows with every
  buffer it passes (the whole mjx.Data); with Warp's graph mode, the kernels of one call are
  captured once and replayed. Here the shim MJX calls inside the FFI runs MuJoCo Warp's step
  n times, so a control step is one call and one captured graph of n steps: the same kernels
  on the same buffers in the same order, bit for bit what n calls compute. (It reuses MJX's
  generated marshalling by swapping the shim it calls while the function is traced.)
  """
  if n in _MULTISTEP:
    return _MULTISTEP[n]
  import functools
  from mujoco.mjx.warp import ffi
  from mujoco.mjx.warp import forward as mjxw_forward
  one = mjxw_forward._step_shim  # pylint: disable=protected-access

  @functools.wraps(one)  # the same signature: MJX derives the FFI's buffers from it
  def shim(*args, **kwargs):
    for _ in range(n):
      one(*args, **kwargs)

  def traced(m, d):
    mjxw_forward._step_shim = shim
    try:
      return mjxw_forward._step_jax_impl(m, d)  # pylint: disable=protected-access
    finally:
      mjxw_forward._step_shim = one

  @jax.custom_batching.custom_vmap
  @ffi.marshal_jax_warp_callable
  def step_n(m, d):
    return traced(m, d)

  @step_n.def_vmap
  @ffi.marshal_custom_vmap
  def step_n_vmap(unused_axis_size, is_batched, m, d):
    return step_n(m, d), is_batched[1]

  _MULTISTEP[n] = step_n
  return step_n
