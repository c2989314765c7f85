"""MJX as the simulator: a group's worlds are one batched MJX world on the JAX devices.

``SIMULATOR`` satisfies `engine.simulator.Simulator`. MJX is imported when a world is built,
not with this module: describing a finished MJX run needs no MJX.

`build` does the static work once — the MuJoCo model of the world (one
chain per slot), its MJX model with the fields that differ between a swept cohort's runs
stacked per world, the one-world step, MJX-Warp's slot sizes, and the maps between the
world's integration state and each slot's chain state — and returns a frozen `World`.

A run's physics state is saved as the state of its chain alone (`step.state_map`), so a
checkpoint holds one state per run whichever world stepped it, and a branch or an analysis
may regroup the runs.
"""

from __future__ import annotations

import contextlib
import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P

from pimax.chain import model as chain_model
from pimax.engine import sharding, simulator
from pimax.engine.plan import GroupSpec, Plan
from pimax.engine.simulator import BLOWUP_QVEL, StepOut


@dataclasses.dataclass(frozen=True)
class World(simulator.World):
  # model: mjx.Model, global arrays; leaves that differ between worlds are stacked (W, ...)
  model_axes: Any  # per leaf of model: 0 (stacked) or None (shared)
  step: Any  # one world's control step (chain.step.make_step)
  wheels: tuple  # qvel addresses of every wheel of the world, in chain and robot order
  data0: Any  # an unbatched mjx.Data template on this process's first device (warp: slots
  #             for one device's worlds)


def _build(plan: Plan, group: GroupSpec, mesh, threads: int | None) -> World:
  """The group's MJX world (``threads`` is MuJoCo C's and unused here)."""
  from pimax.chain import step as chain_step
  chains, impl = group.chains, plan.impl
  assert impl is not None  # an MJX plan names its implementation
  points, point_of = simulator.points_of(plan, group)
  mj_models = [chain_model.build(chains, p) for p in points]
  # One MJX model per distinct physics point; leaves that differ between points are
  # stacked per world (gathered by point), the others shared.
  if impl == "warp":
    from pimax.chain import mjx_warp
    mjx_warp.configure(plan.exp.warp_deterministic)
  mx = [chain_step.put_model(m, impl=impl) for m in mj_models]
  flat = [jax.tree.flatten(x) for x in mx]
  treedef = flat[0][1]
  leaves: list = []
  axes: list[int | None] = []
  for i, leaf in enumerate(flat[0][0]):
    vals = [np.asarray(f[0][i]) for f in flat]
    if all(np.array_equal(vals[0], v) for v in vals[1:]):
      leaves.append(sharding.put_global(vals[0], NamedSharding(mesh, P())) if isinstance(leaf, jax.Array) else leaf)
      axes.append(None)
    else:
      leaves.append(sharding.put_global(np.stack(vals)[point_of], NamedSharding(mesh, P("runs"))))
      axes.append(0)
  model = jax.tree.unflatten(treedef, leaves)
  idx = chain_step.chain_indices(mj_models[0], chains)
  wheel_cols, robot_rows, maps = simulator.slot_layout(
      chains, lambda k: chain_step.state_map(mj_models[0], chains, k, group.params))
  local_batch = group.batch // plan.devices
  return World(spec=group, mj_model=mj_models[0], model=model,
               model_axes=jax.tree.unflatten(treedef, axes),
               model_specs=jax.tree.unflatten(treedef, [P("runs") if a == 0 else P() for a in axes]),
               step=chain_step.make_step(mj_models[0], chains, group.params),
               wheel_cols=wheel_cols, robot_rows=robot_rows, state_maps=maps,
               state_size=chain_step.state_size(mj_models[0]), local_batch=local_batch,
               wheels=tuple(a for i in idx for a in i.wheel_qvel),
               data0=chain_step.make_data(mj_models[0], mx[0], group.n_robots, local_batch))


# --------------------------------------------------------------------- local (per device)


def _advance(worlds, models, datas, commands, frozen) -> tuple[StepOut, ...]:
  """Each group's worlds one control step further. ``frozen`` worlds step too; the caller
  keeps their old data."""
  out = []
  for world, model, data, cmd in zip(worlds, models, datas, commands, strict=False):
    d, sens, pos = jax.vmap(world.step, in_axes=(world.model_axes, 0, 0))(model, data, cmd)
    out.append(StepOut(data=d, sensors=sens, positions=pos, bad=jax.vmap(world_bad)(d)))
  return tuple(out)


def world_bad(data):
  """A NaN or a blow-up anywhere in one MJX world (or MJX-Warp out of contact slots)."""
  from pimax.chain import step as chain_step
  return ~(jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel)) &
           jnp.all(jnp.abs(data.qvel) < BLOWUP_QVEL)) | chain_step.overflowed(data)


def _freeze(world: World, failed, new, old):
  """``old`` data where ``failed`` (W,), else ``new``."""
  return jax.vmap(lambda f, n, o: n.where(f, o))(failed, new, old)


def _init_data(world: World, model):
  """Fresh worlds for this device: (local_batch,) batched mjx.Data after one forward pass."""
  from mujoco import mjx
  d0 = world.data0
  return jax.vmap(lambda mx, _: mjx.forward(mx, d0), in_axes=(world.model_axes, 0))(
      model, jnp.arange(world.local_batch))


def _first_sensors(world: World, model, data):
  """(W, 2 R) wheel velocities over v_max, not yet clipped: what a fresh run first bins."""
  v_max = model.actuator_ctrlrange[..., 0, 1]  # () shared, or (W,) where v_max is swept
  return data.qvel[:, jnp.asarray(world.wheels)] / jnp.reshape(v_max, (-1, 1))


def _chain_states(world: World, model, data) -> list:
  """Per slot, (W, n_k) the integration state of each world's chain in that slot."""
  from mujoco import mjx

  from pimax.chain import step as chain_step
  mx0 = jax.tree.map(lambda x, a: x if a is None else x[0], model, world.model_axes)
  full = jax.vmap(lambda d: mjx.get_state(mx0, d, chain_step.STATE_SPEC))(data)
  return [full[:, m] for m in world.state_maps]


def _from_chain_states(world: World, model, states: list):
  """Worlds (W,) from per-slot chain states (each (W, n_k)); the inverse of `chain_states`."""
  from mujoco import mjx

  from pimax.chain import step as chain_step
  mx0 = jax.tree.map(lambda x, a: x if a is None else x[0], model, world.model_axes)
  d0 = world.data0
  full = jnp.zeros((states[0].shape[0], world.state_size), states[0].dtype)
  for m, s in zip(world.state_maps, states, strict=False):
    full = full.at[:, m].set(s)
  return jax.vmap(lambda s: mjx.set_state(mx0, d0, s, chain_step.STATE_SPEC))(full)


# --------------------------------------------------------------------- the simulator


def _physics_values(saved: np.ndarray) -> np.ndarray:
  """Saved chain states (float32) as float64 values."""
  return np.asarray(saved).astype(np.float64)


def _as_physics(values: np.ndarray) -> np.ndarray:
  """float64 chain-state values as this simulator saves them (float32)."""
  return np.asarray(values, np.float64).astype(np.float32)


def _describe_record(layout: dict, segment: dict, software: dict) -> str:
  return (f"physics on MJX ({layout['impl']}), {layout['backend']} × {layout['device_count']} "
          f"({software['device']})")


@dataclasses.dataclass(frozen=True)
class Mjx:
  """MJX (its jax or warp implementation) on the JAX devices (module docstring)."""

  name: str = "mjx"

  build = staticmethod(_build)
  init_data = staticmethod(_init_data)
  first_sensors = staticmethod(_first_sensors)
  advance = staticmethod(_advance)
  freeze = staticmethod(_freeze)
  chain_states = staticmethod(_chain_states)
  from_chain_states = staticmethod(_from_chain_states)
  physics_values = staticmethod(_physics_values)
  as_physics = staticmethod(_as_physics)
  describe_record = staticmethod(_describe_record)

  def mesh_backend(self, plan: Plan) -> None:
    return None  # JAX's default backend: the accelerator where there is one

  def precision(self, plan: Plan):
    # MJX's jax implementation on a GPU would use TF32 matrix products by default, which
    # strays from MuJoCo C from the first step; full float32 products keep it with C.
    return jax.default_matmul_precision("highest") if plan.impl == "jax" else contextlib.nullcontext()

  def threads(self, threads: int | None) -> None:
    return None  # no CPU threads of its own

  def describe(self, plan: Plan, threads: int | None) -> str:
    return f"MJX ({plan.impl}) on {plan.devices} {plan.backend} device(s)"

  def resume_note(self, plan: Plan) -> str | None:
    """What a resume of an MJX-Warp run on a GPU promises (measured: benchmarks/NOTES.md)."""
    if plan.impl != "warp" or plan.backend == "cpu":
      return None
    if plan.exp.warp_deterministic:
      return ("pimax: note: warp_deterministic = true: this resume continues bit for bit as an uninterrupted "
              "run would (Warp's run-to-run deterministic atomics, on the same GPU model)")
    return ("pimax: note: warp_deterministic = false (the default): on a GPU MJX-Warp's atomics make runs of "
            "several robots differ bit for bit from the first steps, so this resume continues the same "
            "experiment (same config, seeds, state) but not bit for bit as an uninterrupted run would; set "
            "warp_deterministic = true for bitwise reruns and resumes (about 9x slower per step)")

  def layout_bound(self, plan: Plan) -> bool:
    return True  # XLA's batched MJX rounds by the per-device batch: numbers depend on the layout


SIMULATOR = Mjx()
