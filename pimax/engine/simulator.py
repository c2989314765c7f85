"""The simulator interface: what the program asks of a physics engine, declared once.

A backend is one module (`sim_mujoco`: MuJoCo's C engine on CPU threads; `sim_mjx`: MJX on the
JAX devices) holding one object, ``SIMULATOR``, that satisfies `Simulator`. `get(name)` is the
one place outside the plan where a simulator's name picks code: everything that differs
between the engines — the step, the state codec for checkpoints and branches, the precision
context, the mesh, the blow-up test, the words that describe it — sits behind the Protocol,
so a third backend is one new module and one line in `_BACKENDS`.

`build` does a group's static work once and returns a `World` (the shared fields below, a
backend's own after them). Inside the program, per device: `init_data`, `first_sensors`,
`advance` (every group of a program one control step further, a `StepOut` per group),
`freeze`, `chain_states` / `from_chain_states` (a world's state <-> the state of each slot's
chain alone: what a checkpoint holds, so that a branch or an analysis may regroup the runs).
On the host: `physics_values` / `as_physics`, a saved chain state <-> its float64 values (a
branch's parent may have run on the other simulator).
"""

from __future__ import annotations

import dataclasses
import importlib
from contextlib import AbstractContextManager
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import jax
import numpy as np

if TYPE_CHECKING:
  from pimax.engine.plan import GroupSpec, Plan

BLOWUP_QVEL = 1e4  # |qvel| beyond this (rad/s, m/s) is a physics blow-up, on either simulator


@dataclasses.dataclass(frozen=True)
class World:
  """What every backend's world of one group holds (a backend adds its own fields)."""

  spec: GroupSpec
  mj_model: Any  # mujoco.MjModel of the world (its first physics point)
  model: Any  # the backend's per-group arrays (global), passed to every program call
  model_specs: Any  # their PartitionSpecs, leaf for leaf
  wheel_cols: tuple  # per slot, the (start, stop) of the world's sensor vector that is its chain's
  robot_rows: tuple  # per slot, the (start, stop) of the world's robots that is its chain
  state_maps: tuple  # per slot, world integration state -> chain state indices (np.int64)
  state_size: int  # the world's integration state size
  local_batch: int  # worlds per device


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class StepOut:
  """One group's worlds after one control step (per device)."""

  data: Any  # the backend's new physics state of the worlds
  sensors: jax.Array  # (W, 2 R) float32 wheel velocities over v_max
  positions: jax.Array  # (W, R, 2) float32 planar positions of every robot
  bad: jax.Array  # (W,) bool: the world went bad in this step


def slot_layout(chains: tuple, state_map) -> tuple[tuple, tuple, tuple]:
  """(wheel_cols, robot_rows, state_maps) of a world of ``chains``, chains in slot order;
  ``state_map(k)`` is slot k's chain-state indices."""
  wheel_cols, robot_rows, maps = [], [], []
  w0 = r0 = 0
  for k, n in enumerate(chains):
    wheel_cols.append((w0, w0 + 2 * n))
    robot_rows.append((r0, r0 + n))
    maps.append(state_map(k))
    w0, r0 = w0 + 2 * n, r0 + n
  return tuple(wheel_cols), tuple(robot_rows), tuple(maps)


def points_of(plan: Plan, group: GroupSpec) -> tuple[tuple, np.ndarray]:
  """(the group's distinct physics points, (batch,) each world's index into them)."""
  if group.swept:
    cohort = plan.cohorts[group.slots[0][0]]
    return cohort.points, np.asarray(cohort.point_of)
  return (group.params,), np.zeros(group.batch, np.int64)


@runtime_checkable
class Simulator(Protocol):
  """A physics engine for the program (module docstring)."""

  name: str  # as the config spells it

  # -- static, on the host
  def build(self, plan: Plan, group: GroupSpec, mesh, threads: int | None) -> World: ...
  def mesh_backend(self, plan: Plan) -> str | None: ...  # the JAX backend of the mesh (None: the default)
  def precision(self, plan: Plan) -> AbstractContextManager: ...  # around every traced function
  def threads(self, threads: int | None) -> int | None: ...  # the physics threads a run records
  def describe(self, plan: Plan, threads: int | None) -> str: ...  # the plan line's "physics: ..."
  def describe_record(self, layout: dict, segment: dict, software: dict) -> str: ...  # a finished run's
  def resume_note(self, plan: Plan) -> str | None: ...  # what a resume promises, where it is not bitwise
  def layout_bound(self, plan: Plan) -> bool: ...  # a run's numbers depend on the device layout (then a
  # checkpoint holds every padded run and a resume needs the same device count)

  # -- per device, inside the program
  def init_data(self, world: World, model) -> Any: ...
  def first_sensors(self, world: World, model, data) -> jax.Array: ...
  def advance(self, worlds: tuple, models: tuple, datas: tuple, commands: tuple,
              frozen: tuple) -> tuple[StepOut, ...]: ...
  def freeze(self, world: World, failed, new, old) -> Any: ...
  def chain_states(self, world: World, model, data) -> list: ...
  def from_chain_states(self, world: World, model, states: list) -> Any: ...

  # -- the saved state's codec, on the host
  def physics_values(self, saved: np.ndarray) -> np.ndarray: ...
  def as_physics(self, values: np.ndarray) -> np.ndarray: ...


_BACKENDS = {"mujoco": "pimax.engine.sim_mujoco", "mjx": "pimax.engine.sim_mjx"}


def get(name: str) -> Simulator:
  """The simulator called ``name`` (a resolved plan's `simulator`, or a results directory's)."""
  if name not in _BACKENDS:
    raise ValueError(f"simulator={name!r}: allowed are {', '.join(map(repr, _BACKENDS))}")
  return importlib.import_module(_BACKENDS[name]).SIMULATOR
