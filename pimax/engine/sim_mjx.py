"""MJX as the simulator: a group's worlds are one batched MJX world on the JAX devices.

The simulator interface (the same functions in `sim_mujoco`): `build(plan, group, mesh,
threads)` -> `World`; per device, inside the program: `init_data`, `first_sensors`, `advance`
(every group of a program one control step further under wheel commands, returning sensors,
robot positions and which worlds went bad), `freeze`, `chain_states` / `from_chain_states`.

`build` does the static work once — the MuJoCo model of the world (one
chain per slot), its MJX model with the fields that differ between a swept cohort's runs
stacked per world, the one-world step, MJX-Warp's slot sizes, and the maps between the
world's integration state and each slot's chain state — and returns a frozen `World`.

A run's physics state is saved as the state of its chain alone (`step.state_map`), so a
checkpoint holds one state per run whichever world stepped it, and a branch or an analysis
may regroup the runs.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec as P
from mujoco import mjx

from pimax.chain import model as chain_model, step as chain_step
from pimax.chain.params import centre_index
from pimax.engine import runs, sharding
from pimax.engine.plan import GroupSpec, Plan


@dataclasses.dataclass(frozen=True)
class World:
  spec: GroupSpec
  mj_model: Any  # mujoco.MjModel of the world (its first physics point)
  model: Any  # mjx.Model, global arrays; leaves that differ between worlds are stacked (W, ...)
  model_axes: Any  # per leaf: 0 (stacked) or None (shared)
  model_specs: Any  # per leaf: P("runs") or P()
  step: Any  # one world's control step (chain.step.make_step)
  wheel_cols: tuple  # per slot, the slice of the world's sensor vector that is its chain's
  centre_rows: tuple  # per slot, the index of its chain's centre robot among the world's robots
  robot_rows: tuple  # per slot, the slice of the world's robots that is its chain
  state_maps: tuple  # per slot, world integration state -> chain state indices (np.int64)
  state_sizes: tuple  # (world, per slot chain) integration state sizes
  local_batch: int  # worlds per device
  wheels: tuple  # qvel addresses of every wheel of the world, in chain and robot order
  data0: Any  # an unbatched mjx.Data template on this process's first device (warp: slots
  #             for one device's worlds)


def build(plan: Plan, group: GroupSpec, mesh, threads: int | None = None) -> World:
  """The group's MJX world (``threads`` is MuJoCo C's and unused here)."""
  chains, impl = group.chains, plan.impl
  cohort = plan.cohorts[group.slots[0][0]]
  if group.swept:
    points, point_of = cohort.points, np.asarray(cohort.point_of)
  else:
    points, point_of = (group.params,), np.zeros(group.batch, np.int64)
  mj_models = [chain_model.build(chains, p) for p in points]
  # One MJX model per distinct physics point; leaves that differ between points are
  # stacked per world (gathered by point), the others shared.
  if impl == "warp":
    from pimax.chain import mjx_warp
    mjx_warp.configure(plan.exp.warp_deterministic)
  mx = [chain_step.put_model(m, impl=impl) for m in mj_models]
  flat = [jax.tree.flatten(x) for x in mx]
  treedef = flat[0][1]
  leaves, axes = [], []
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
  wheel_cols, centre_rows, robot_rows, maps = [], [], [], []
  w0 = r0 = 0
  for k, n in enumerate(chains):
    wheel_cols.append((w0, w0 + 2 * n))
    robot_rows.append((r0, r0 + n))
    centre_rows.append(r0 + centre_index(n))
    w0, r0 = w0 + 2 * n, r0 + n
    maps.append(chain_step.state_map(mj_models[0], chains, k, group.params))
  sizes = (chain_step.state_size(mj_models[0]),) + tuple(len(m) for m in maps)
  local_batch = group.batch // plan.devices
  return World(spec=group, mj_model=mj_models[0], model=model,
               model_axes=jax.tree.unflatten(treedef, axes),
               model_specs=jax.tree.unflatten(treedef, [P("runs") if a == 0 else P() for a in axes]),
               step=make_world_step(mj_models[0], chains, group.params, idx),
               wheel_cols=tuple(wheel_cols), centre_rows=tuple(centre_rows), robot_rows=tuple(robot_rows),
               state_maps=tuple(maps), state_sizes=sizes, local_batch=local_batch,
               wheels=tuple(a for i in idx for a in i.wheel_qvel),
               data0=chain_step.make_data(mj_models[0], mx[0], group.n_robots, local_batch))


def make_world_step(mj_model, chains, params, idx):
  """chain.step.make_step, returning every robot's planar position (R, 2) instead of only the
  centres' (the analysis run keeps them all)."""
  base = chain_step.make_step(mj_model, chains, params)
  bodies = jnp.asarray([b for i in idx for b in i.robot_body])

  def step(mm, data, actions):
    data, sensors, _ = base(mm, data, actions)
    return data, sensors, data.xpos[bodies, :2]

  return step


# --------------------------------------------------------------------- local (per device)


def advance(worlds, models, datas, commands, frozen):
  """Each group's worlds one control step further: (datas, sensors (W, 2R), positions
  (W, R, 2), bad (W,)) per group. ``frozen`` worlds step too; the caller keeps their old data."""
  out = [], [], [], []
  for world, model, data, cmd in zip(worlds, models, datas, commands):
    d, sens, pos = jax.vmap(world.step, in_axes=(world.model_axes, 0, 0))(model, data, cmd)
    for acc, x in zip(out, (d, sens, pos, jax.vmap(runs.world_bad)(d))):
      acc.append(x)
  return tuple(tuple(x) for x in out)


def freeze(world: World, failed, new, old):
  """``old`` data where ``failed`` (W,), else ``new``."""
  return jax.vmap(lambda f, n, o: n.where(f, o))(failed, new, old)


def init_data(world: World, model):
  """Fresh worlds for this device: (local_batch,) batched mjx.Data after one forward pass."""
  d0 = world.data0
  return jax.vmap(lambda mm, _: mjx.forward(mm, d0), in_axes=(world.model_axes, 0))(
      model, jnp.arange(world.local_batch))


def first_sensors(world: World, model, data):
  """(W, 2 R) wheel velocities over v_max, not yet clipped: what a fresh run first bins."""
  v_max = model.actuator_ctrlrange[..., 0, 1]  # () shared, or (W,) where v_max is swept
  return data.qvel[:, jnp.asarray(world.wheels)] / jnp.reshape(v_max, (-1, 1))


def chain_states(world: World, model, data) -> list:
  """Per slot, (W, n_k) the integration state of each world's chain in that slot."""
  mm0 = jax.tree.map(lambda x, a: x if a is None else x[0], model, world.model_axes)
  full = jax.vmap(lambda d: mjx.get_state(mm0, d, chain_step.STATE_SPEC))(data)
  return [full[:, m] for m in world.state_maps]


def from_chain_states(world: World, model, states: list):
  """Worlds (W,) from per-slot chain states (each (W, n_k)); the inverse of `chain_states`."""
  mm0 = jax.tree.map(lambda x, a: x if a is None else x[0], model, world.model_axes)
  d0 = world.data0
  full = jnp.zeros((states[0].shape[0], world.state_sizes[0]), states[0].dtype)
  for m, s in zip(world.state_maps, states):
    full = full.at[:, m].set(s)
  return jax.vmap(lambda s: mjx.set_state(mm0, d0, s, chain_step.STATE_SPEC))(full)
