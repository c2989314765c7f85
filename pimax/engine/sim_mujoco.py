"""MuJoCo's C engine as the simulator: each group's worlds are the simulations of one
`mujoco.batch.Batch` per device, stepped on the host's CPU threads.

``SIMULATOR`` satisfies `engine.simulator.Simulator`.

A group's physics state is its worlds' integration-state rows (`mjSTATE_INTEGRATION`: time,
qpos, qvel, the solver's warm start, ctrl, applied forces; float64), carried through the
program as pairs of uint32 words (JAX holds no float64 without x64), so that the program stays
a pure function of its state: a control step hands every group's rows and wheel commands to
one `jax.pure_callback`, which loads them into the Batches, steps the worlds that are not
frozen by `substeps` calls of mj_step, and returns the new rows, the wheel sensors, the
robots' positions and which worlds went bad. A Batch is bit-identical to a serial mj_step
loop at any thread count, so no number of a run depends on `threads`; a checkpoint holds the
rows, so a resume continues bit for bit, on any thread count.

Failure: MuJoCo resets a simulation whose state went bad (a NaN, a huge acceleration) to the
model's defaults, saying so only in `Batch.warning`; with `mjDSBL_AUTORESET` the bad state
stays, and a world is bad after a step when its state holds a NaN or a |qvel| above
`simulator.BLOWUP_QVEL`, when it raised a MuJoCo warning, or when MuJoCo raised an error in it. The
program then freezes it at its last good rows, as it does an MJX world.
"""

from __future__ import annotations

import contextlib
import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax.experimental.buffer_callback import buffer_callback
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P
from mujoco import batch as mj_batch

from pimax import machine
from pimax.chain import model as chain_model
from pimax.chain import state as chain_state
from pimax.engine import sharding, simulator
from pimax.engine.plan import GroupSpec, Plan
from pimax.engine.simulator import BLOWUP_QVEL, StepOut


@dataclasses.dataclass(frozen=True)
class Views:
  """One Batch, the live arrays a control step reads and writes (bound once), and the index maps
  and scratch buffers that keep a control step's host work to a few whole-array NumPy calls."""

  batch: Any  # mujoco.batch.Batch
  state: np.ndarray  # (W, nstate) float64 integration-state rows
  ctrl: np.ndarray  # (W, nu) a view of the rows
  qvel: np.ndarray  # (W, nv) a view of the rows
  xpos: np.ndarray  # (W, nbody, 3) refreshed by every step, one substep behind (as mj_step leaves it)
  warning: np.ndarray  # (W, mjNWARNING, 2) counts and last info of MuJoCo's warnings
  v_max: np.ndarray  # (W, 1) float64 wheel top speed of each simulation
  warned: np.ndarray  # (W,) int64 each simulation's MuJoCo warnings counted so far (updated in place)
  total: np.ndarray  # (1,) int64 warned.sum(): the count a step that raised no warning leaves
  wheel_at: np.ndarray  # (W, 2 R) flat index into state of each world's wheel velocities
  body_at: np.ndarray  # (W, R, 2) flat index into xpos of each world's robots' planar positions
  sensors: np.ndarray  # (W, 2 R) float64 scratch: the wheel velocities


def _views(b, v_max: np.ndarray, wheel_dofs: np.ndarray, bodies: np.ndarray) -> Views:
  xpos = b.bind("xpos")  # an output is copied out only by calls after it is bound: before the first step
  b.reset()
  state, qvel = b.state, b.bind("qvel")
  w = state.shape[0]
  qvel_at = (qvel.__array_interface__["data"][0] - state.__array_interface__["data"][0]) // state.itemsize
  wheel_at = np.arange(w)[:, None] * state.shape[1] + qvel_at + wheel_dofs[None, :]
  body_at = (np.arange(w)[:, None, None] * xpos[0].size + 3 * bodies[None, :, None] + np.arange(2)[None, None, :])
  warned = b.warning[:, :, 0].sum(axis=1).astype(np.int64)
  return Views(batch=b, state=state, ctrl=b.bind("ctrl"), qvel=qvel, xpos=xpos, warning=b.warning, v_max=v_max,
               warned=warned, total=np.asarray([warned.sum()]), wheel_at=wheel_at, body_at=body_at,
               sensors=np.zeros(wheel_at.shape))


@dataclasses.dataclass(frozen=True)
class Host:
  """What the callback steps: per device of this process (by mesh position), its Batch."""

  views: dict  # mesh position -> Views
  wheel_dofs: np.ndarray  # (2 R,) qvel addresses of the world's wheels, in chain and robot order
  bodies: np.ndarray  # (R,) body ids of the world's robots, in chain and robot order
  substeps: int


@dataclasses.dataclass(frozen=True)
class World(simulator.World):
  host: Host  # model: dict(rows0 (W, 2 nstate) uint32, sensors0 (W, 2 R) float32), the fresh worlds


SIMS_PER_THREAD = 2  # a Batch gets at most one thread per this many simulations


def c_model(chains, params) -> mujoco.MjModel:
  """The world's MuJoCo model as the Batch steps it: MuJoCo's automatic reset of a bad state is
  off (`mjDSBL_AUTORESET`), so that a blow-up is seen and frozen instead of silently undone."""
  m = chain_model.build(chains, params)
  m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)
  return m


def _build(plan: Plan, group: GroupSpec, mesh, threads: int | None) -> World:
  chains = group.chains
  points, point_of = simulator.points_of(plan, group)
  models = [c_model(chains, p) for p in points]
  local = group.batch // plan.devices
  positions = [i for i, d in enumerate(mesh.devices.flat) if d.process_index == jax.process_index()]
  per_device = max(1, (threads or machine.usable_cores()) // len(positions))
  # A thread per two simulations at most: on the idle 2-core machine a second thread nearly
  # halves a Batch of 4 worlds (results/bench/sims_per_thread_AMD_EPYC.json), and a lone world
  # keeps one. The numbers do not depend on it.
  per_batch = min(per_device, max(1, local // SIMS_PER_THREAD))
  idx = chain_state.chain_indices(models[0], chains)
  wheel_dofs = np.asarray([a for i in idx for a in i.wheel_qvel])
  bodies = np.asarray([b for i in idx for b in i.robot_body])
  views, rows0 = {}, np.zeros((group.batch, mujoco.mj_stateSize(models[0], chain_state.STATE_SPEC)))
  for i in positions:
    sims = point_of[i * local:(i + 1) * local]
    b = mj_batch.Batch(models[0], local, per_batch, persistent=True)
    if group.swept:
      b.set_models([models[k] for k in sims])
    views[i] = _views(b, np.asarray([points[k].v_max for k in sims], np.float64)[:, None], wheel_dofs, bodies)
    rows0[i * local:(i + 1) * local] = b.state
  host = Host(views=views, wheel_dofs=wheel_dofs, bodies=bodies, substeps=group.params.substeps)
  wheel_cols, robot_rows, maps = simulator.slot_layout(
      chains, lambda k: chain_state.state_map(models[0], chains, k, group.params))
  shard = NamedSharding(mesh, P("runs"))
  sensors0 = np.zeros((group.batch, 2 * group.n_robots), np.float32)  # a fresh world is at rest
  model = dict(rows0=sharding.put_global(rows0.view(np.uint32), shard), sensors0=sharding.put_global(sensors0, shard))
  return World(spec=group, mj_model=models[0], model=model, model_specs=dict(rows0=P("runs"), sensors0=P("runs")),
               wheel_cols=wheel_cols, robot_rows=robot_rows, state_maps=maps,
               state_size=chain_state.state_size(models[0]), local_batch=local, host=host)


# --------------------------------------------------------------------- on the host


def _step(host: Host, dev: int, rows, commands, frozen, out_rows, out_sensors, out_positions, out_bad) -> None:
  """One control step of one device's worlds of one group, in C, written into the out arrays.

  Each call holds Python's GIL but for `Batch.step`, so on a host of many devices these calls
  queue for it: the work is a dozen whole-array NumPy calls into bound buffers (no temporaries,
  no `np.clip`, whose wrapper costs several plain ufuncs). The program clips (`_advance`): the
  commands before (float32, exact), the sensors after (``qvel / v_max`` in float64, rounded to
  float32: clipping after the rounding gives the same bits). The failure checks run over the
  whole batch first (the warning total, one finite sum, the largest and smallest qvel) and per
  world only when one of them fails.
  """
  v = host.views[dev]
  v.state[:] = rows.view(np.float64)
  np.multiply(commands, v.v_max, out=v.ctrl)
  ids = np.flatnonzero(~frozen) if frozen.any() else None
  failed = None
  if ids is None or len(ids):
    try:
      v.batch.step(ids, nstep=host.substeps)
    except mj_batch.SimulationError as e:  # those simulations kept their state; the others ran
      failed = np.asarray(e.ids)
  counts = v.warning[:, :, 0]
  total = counts.sum()
  warned = failed is not None or total != v.total[0]
  if not warned and np.isfinite(v.state.sum()) and v.qvel.max() < BLOWUP_QVEL and v.qvel.min() > -BLOWUP_QVEL:
    out_bad[...] = False
  else:
    went_bad = ((counts.sum(axis=1) > v.warned) | ~np.isfinite(v.state).all(axis=1)
                | (np.abs(v.qvel) >= BLOWUP_QVEL).any(axis=1))
    if failed is not None:
      went_bad[failed] = True
    out_bad[...] = went_bad & ~frozen
  if warned:
    v.warned[:] = counts.sum(axis=1)
    v.total[0] = total
  out_rows[...] = v.state.view(np.uint32)
  np.take(v.state, v.wheel_at, out=v.sensors)
  np.divide(v.sensors, v.v_max, out=out_sensors, casting="same_kind")
  np.take(v.xpos, v.body_at, out=out_positions)


def _advance(worlds, models, datas, commands, frozen) -> tuple[StepOut, ...]:
  """Each group's worlds one control step further in MuJoCo C, in one callback for all
  groups. Frozen worlds are not stepped.

  `buffer_callback` hands the callback XLA's own CPU buffers (no copies: a pure_callback's
  conversions cost ~0.2 ms a control step here); the rows are updated in place.
  """
  shapes = []
  for w, rows in zip(worlds, datas, strict=False):
    n, r = rows.shape[0], w.spec.n_robots
    shapes.append((jax.ShapeDtypeStruct(rows.shape, jnp.uint32), jax.ShapeDtypeStruct((n, 2 * r), jnp.float32),
                   jax.ShapeDtypeStruct((n, r, 2), jnp.float32), jax.ShapeDtypeStruct((n,), jnp.bool_)))

  def host_step(ctx, out, dev, *args):
    dev = int(np.asarray(dev))
    for k, w in enumerate(worlds):
      rows, cmd, fr = (np.asarray(a) for a in args[3 * k:3 * k + 3])
      _step(w.host, dev, rows, cmd, fr, *(np.asarray(o) for o in out[k]))

  args = [x for trio in zip(datas, (jnp.clip(c, -1.0, 1.0) for c in commands), frozen, strict=False) for x in trio]
  # Input 1 + 3k (group k's rows) is output 4k (its new rows): stepped in place.
  alias = {1 + 3 * k: 4 * k for k in range(len(worlds))}
  out = buffer_callback(host_step, tuple(shapes), input_output_aliases=alias)(jax.lax.axis_index("runs"), *args)
  return tuple(StepOut(data=o[0], sensors=jnp.clip(o[1], -1.0, 1.0), positions=o[2], bad=o[3]) for o in out)


# --------------------------------------------------------------------- local (per device)


def _init_data(world: World, model):
  """Fresh worlds for this device: (local_batch, 2 nstate) uint32 rows, as `Batch.reset` made them."""
  return model["rows0"]


def _first_sensors(world: World, model, data):
  """(W, 2 R) wheel velocities over v_max of the fresh worlds (at rest)."""
  return model["sensors0"]


def _freeze(world: World, failed, new, old):
  """``old`` rows where ``failed`` (W,), else ``new``."""
  return jnp.where(failed[:, None], old, new)


def _words(m: np.ndarray) -> np.ndarray:
  """float64 element indices -> the indices of their two uint32 words."""
  return np.stack([2 * m, 2 * m + 1], axis=-1).reshape(-1)


def _chain_states(world: World, model, data) -> list:
  """Per slot, (W, 2 n_k) uint32: the integration state of each world's chain in that slot."""
  return [data[:, _words(m)] for m in world.state_maps]


def _from_chain_states(world: World, model, states: list):
  """Rows (W, 2 nstate) from per-slot chain states; the inverse of `chain_states`."""
  full = jnp.zeros((states[0].shape[0], 2 * world.state_size), jnp.uint32)
  for m, s in zip(world.state_maps, states, strict=False):
    full = full.at[:, _words(m)].set(s)
  return full


# --------------------------------------------------------------------- the simulator


def _physics_values(saved: np.ndarray) -> np.ndarray:
  """Saved chain states (uint32 word pairs) as their float64 values."""
  return np.ascontiguousarray(saved).view(np.float64)


def _as_physics(values: np.ndarray) -> np.ndarray:
  """float64 chain-state values as this simulator saves them (pairs of uint32 words)."""
  return np.ascontiguousarray(values, np.float64).view(np.uint32)


def _describe_record(layout: dict, segment: dict, software: dict) -> str:
  cpu = segment.get("machine", {}).get("cpu", {})
  return (f"physics on MuJoCo C ({segment.get('threads', '?')} threads of a {cpu.get('model', 'CPU')}), "
          f"learning on {layout['device_count']} {layout['backend']} device(s)")


@dataclasses.dataclass(frozen=True)
class MujocoC:
  """MuJoCo's C engine on the host's CPU threads (module docstring)."""

  name: str = "mujoco"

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

  def mesh_backend(self, plan: Plan) -> str | None:
    return plan.backend  # the learning runs on the CPU devices beside the C threads

  def precision(self, plan: Plan):
    return contextlib.nullcontext()  # the physics is C's float64; the learning has no matrix products

  def threads(self, threads: int | None) -> int:
    return threads or machine.usable_cores()

  def describe(self, plan: Plan, threads: int | None) -> str:
    return f"MuJoCo C on {self.threads(threads)} CPU threads"

  def resume_note(self, plan: Plan) -> None:
    return None  # a resume is bitwise on any thread count

  def layout_bound(self, plan: Plan) -> bool:
    return False  # a Batch per device is bitwise a serial mj_step loop; the learning is in fixed-shape blocks


SIMULATOR = MujocoC()
