"""The one program factory: advance some groups of runs by a chunk of control steps.

`build(plan)` does all static work once — the mesh, every group's world on the plan's
simulator (`engine.simulator`: one `Simulator` per backend), every
program's flat layout of runs and per-run values — and returns a frozen `Engine` whose jitted
functions are pure functions of arrays: `init` (fresh state), `programs[p]` (program p of
`plan.programs` one chunk further), `to_saveable` / `from_saveable` (every run's state as
plain arrays, one `SavedCohort` per cohort), `to_checkpoint` / `from_checkpoint` (what a
checkpoint holds: on MuJoCo C the real runs only, padded again on restore, so that no device
count is in it) and `finals` (recorded-data PI and its null at the end, on the
host: `engine.finals`).

A chunk is `lax.scan` over log intervals of `lax.scan` over control steps; one control step
is `runs.act` for every run of the program at once; one physics step of every group's worlds
under those wheel commands (the simulator's `advance`); `runs.learn`; and a world whose step
went bad is frozen at its last good state, with every run in it. Each device steps its own
runs (`shard_map`, no communication).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec as P

from pimax.core import prng
from pimax.engine import finals as finals_mod
from pimax.engine import layout, runs, sharding, simulator
from pimax.engine.plan import Plan
from pimax.engine.saved import SavedCohort


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class State:
  """The whole experiment on the devices."""

  physics: tuple  # per group: its worlds' physics (mjx.Data, or MuJoCo C state rows)
  runs: tuple  # per program: runs.RunState of its cohorts, flat


@dataclasses.dataclass(frozen=True)
class Wiring:
  """How one program's flat runs sit in its groups' worlds (static, per device)."""

  groups: tuple  # the program's group indices
  commands: tuple  # per group: (worlds, 2 R) flat wheel of each world wheel
  sensors: np.ndarray  # (W,) index into the groups' world wheels, concatenated, of each flat wheel
  positions: np.ndarray  # (R,) index into the groups' world robots, concatenated, of each flat robot
  run_world: np.ndarray  # (N,) index into the groups' worlds, concatenated, of each flat run
  world_lo: tuple  # per group, its first world in that concatenation
  worlds: int  # worlds of the program on one device


@dataclasses.dataclass(frozen=True)
class Engine:
  plan: Plan
  sim: simulator.Simulator
  mesh: Any
  worlds: tuple  # per group: the simulator's World
  flats: tuple  # per program: layout.Flat
  params: tuple  # per program: runs.RunParams (global arrays)
  seeds: tuple  # per cohort: (padded,) uint32 seeds (global arrays)
  init: Callable  # () -> State
  programs: tuple  # per program: (models, params, physics, runs) -> (physics, runs, streams)
  to_saveable: Callable  # State -> per cohort a SavedCohort (global arrays, every padded run)
  from_saveable: Callable  # per cohort SavedCohorts (every padded run) -> State
  to_checkpoint: Callable  # State -> per cohort what a checkpoint holds (MuJoCo C: the real runs only)
  from_checkpoint: Callable  # per cohort what a checkpoint holds (or every padded run) -> State
  finals: Callable  # per cohort host saveable (real runs) -> per cohort finals.Finals (on the host, float64)

  def models(self, groups) -> tuple:
    return tuple(self.worlds[g].model for g in groups)

  def advance(self, state: State) -> tuple[State, list]:
    """Every run one chunk further. Returns (state, per cohort its streams or None)."""
    physics, rs, streams = list(state.physics), list(state.runs), [None] * len(self.plan.cohorts)
    for p, groups in enumerate(self.plan.programs):
      out_phys, rs[p], ys = self.programs[p](self.models(groups), self.params[p],
                                             tuple(physics[g] for g in groups), rs[p])
      for g, d in zip(groups, out_phys, strict=False):
        physics[g] = d
      if ys is not None:
        for place, y in zip(self.flats[p].places, ys, strict=False):
          streams[place.cohort] = y
    return State(tuple(physics), tuple(rs)), streams


def build(plan: Plan, mesh=None, threads: int | None = None) -> Engine:
  """The engine of a plan. ``threads``: MuJoCo C threads per device (default: every core the
  process may use, shared by the devices of this process); not part of the layout."""
  sim = simulator.get(plan.simulator)
  mesh = mesh or sharding.make_mesh(sim.mesh_backend(plan))
  if mesh.size != plan.devices:
    raise ValueError(f"the plan is for {plan.devices} devices, the mesh has {mesh.size}")
  worlds = tuple(sim.build(plan, g, mesh, threads) for g in plan.groups)
  shard = sharding.runs_sharding(mesh)
  flats = tuple(layout.layout(plan, _cohorts(plan, groups)) for groups in plan.programs)
  wirings = tuple(_wiring(plan, worlds, flat, groups) for flat, groups in zip(flats, plan.programs, strict=False))
  params = tuple(jax.tree.map(lambda v: sharding.put_global(v, shard), layout.run_params(plan, f)) for f in flats)
  seeds = tuple(sharding.put_global(np.asarray([r.seed for r in c.padded_runs], np.uint32), shard)
                for c in plan.cohorts)
  smap = lambda f, in_specs: jax.shard_map(f, mesh=mesh, in_specs=in_specs, out_specs=P("runs"), check_vma=False)
  specs = lambda groups: tuple(worlds[g].model_specs for g in groups)
  every = tuple(range(len(plan.groups)))

  def init_local(models, params):
    with sim.precision(plan):
      return _init(plan, sim, worlds, flats, wirings, models, params)

  # Every state array is sharded along the runs, whichever function made it: one executable per
  # program (a replicated and a run-sharded spec would be two cache entries on one device).
  init = jax.jit(smap(init_local, (specs(every), P("runs"))), out_shardings=shard)
  programs = tuple(
      jax.jit(smap(_make_chunk(plan, sim, worlds, flat, wiring), (specs(groups), P("runs"), P("runs"), P("runs"))),
              donate_argnums=(2, 3), out_shardings=shard)
      for flat, wiring, groups in zip(flats, wirings, plan.programs, strict=False))
  to_saveable = jax.jit(smap(lambda models, st: _to_saveable(plan, sim, worlds, flats, models, st),
                             (specs(every), P("runs"))))
  from_saveable = jax.jit(smap(lambda models, sv: _from_saveable(plan, sim, worlds, flats, models, sv),
                               (specs(every), P("runs"))), out_shardings=shard)
  to_checkpoint, from_checkpoint = to_saveable, from_saveable
  if not sim.layout_bound(plan):
    # The C path's checkpoints hold the real runs only (replicated: the device count is not in
    # them); a restore pads each cohort again with copies of its last real run, as the plan
    # pads it, on any device count. (A checkpoint written padded restores the same way.)
    real = jax.sharding.NamedSharding(mesh, P())
    sizes = tuple(c.size for c in plan.cohorts)
    pads = tuple(np.minimum(np.arange(c.padded), c.size - 1) for c in plan.cohorts)
    to_checkpoint = jax.jit(lambda models, st: tuple(sv.runs(n) for sv, n in zip(to_saveable(models, st), sizes,
                                                                                  strict=False)),
                            out_shardings=real)
    from_checkpoint = jax.jit(lambda models, sv: from_saveable(
        models, tuple(jax.tree.map(lambda x, i=i: x[i], c) for c, i in zip(sv, pads, strict=False))),
        out_shardings=shard)
  m = plan.exp.metrics
  models = tuple(w.model for w in worlds)
  return Engine(plan=plan, sim=sim, mesh=mesh, worlds=worlds, flats=flats, params=params, seeds=seeds,
                init=lambda: init(models, params),
                programs=programs,
                to_saveable=lambda st: to_saveable(models, st),
                from_saveable=lambda sv: from_saveable(models, tuple(sv)),
                to_checkpoint=lambda st: to_checkpoint(models, st),
                from_checkpoint=lambda sv: from_checkpoint(models, tuple(sv)),
                finals=lambda saved: [finals_mod.of_cohort(sv.record, [r.seed for r in c.runs], m.record_bins,
                                                           m.null_shifts)
                                      for c, sv in zip(plan.cohorts, saved, strict=False)])


def _cohorts(plan: Plan, groups) -> list[int]:
  return [c for g in groups for c in plan.groups[g].cohorts]


def _slot_rows(plan: Plan, world, k: int) -> list[tuple[int, int, int]]:
  """(cohort, first row, last row) of each cohort of slot k among a device's worlds."""
  out, lo = [], 0
  for c in world.spec.slots[k]:
    n = plan.cohorts[c].padded // plan.devices
    out.append((c, lo, lo + n))
    lo += n
  return out


def _wiring(plan: Plan, worlds, flat: layout.Flat, groups) -> Wiring:
  place = {pl.cohort: pl for pl in flat.places}
  wheel_lo = np.concatenate([[0], np.cumsum(2 * flat.run_robots)[:-1]])
  robot_lo = np.concatenate([[0], np.cumsum(flat.run_robots)[:-1]])
  commands, world_lo = [], []
  sensors = np.zeros(flat.wheels, np.int64)
  positions = np.zeros(flat.robots, np.int64)
  run_world = np.zeros(flat.runs, np.int64)
  w_base = wheel_base = robot_base = 0
  for g in groups:
    world = worlds[g]
    n_w, n_wheels, n_robots = world.local_batch, 2 * world.spec.n_robots, world.spec.n_robots
    cmd = np.zeros((n_w, n_wheels), np.int64)
    for k in range(len(world.spec.chains)):
      (a, b), (r0, r1) = world.wheel_cols[k], world.robot_rows[k]
      for c, lo, hi in _slot_rows(plan, world, k):
        pl = place[c]
        for j in range(hi - lo):
          run, w = pl.run_lo + j, lo + j
          run_world[run] = w_base + w
          wheels = wheel_lo[run] + np.arange(b - a)
          cmd[w, a:b] = wheels
          sensors[wheels] = wheel_base + w * n_wheels + np.arange(a, b)
          positions[robot_lo[run] + np.arange(r1 - r0)] = robot_base + w * n_robots + np.arange(r0, r1)
    commands.append(cmd)
    world_lo.append(w_base)
    w_base += n_w
    wheel_base += n_w * n_wheels
    robot_base += n_w * n_robots
  return Wiring(groups=tuple(groups), commands=tuple(commands), sensors=sensors, positions=positions,
                run_world=run_world, world_lo=tuple(world_lo), worlds=w_base)


# ------------------------------------------------------------------- local, per device


def _init(plan, sim, worlds, flats, wirings, models, params):
  physics = tuple(sim.init_data(w, m) for w, m in zip(worlds, models, strict=False))
  first = [sim.first_sensors(w, m, d) for w, m, d in zip(worlds, models, physics, strict=False)]
  states = []
  for flat, wiring, p in zip(flats, wirings, params, strict=False):
    sens = jnp.concatenate([first[g].reshape(-1) for g in wiring.groups])[wiring.sensors]
    states.append(runs.init(flat, plan.exp, p, sens))
  return State(physics, tuple(states))


def _make_chunk(plan: Plan, sim, worlds, flat: layout.Flat, wiring: Wiring):
  exp = plan.exp
  m = exp.metrics
  mine = tuple(worlds[g] for g in wiring.groups)
  per_interval = exp.chunk // m.log_every

  def control_step(models, params, datas, st):
    cmd, carry = runs.act(flat, st)
    world_failed = jnp.zeros((wiring.worlds,), bool).at[wiring.run_world].max(st.failed_at >= 0)
    split = lambda x: [x[lo:lo + w.local_batch] for lo, w in zip(wiring.world_lo, mine, strict=False)]
    out = sim.advance(mine, models, datas, tuple(cmd[c] for c in wiring.commands), tuple(split(world_failed)))
    sensors = jnp.concatenate([o.sensors.reshape(-1) for o in out])[wiring.sensors]
    positions = jnp.concatenate([o.positions.reshape(-1, 2) for o in out])[wiring.positions]
    bad_run = jnp.concatenate([o.bad for o in out])[wiring.run_world]
    st, ys, failed = runs.learn(flat, exp, params, st, sensors, positions[flat.run_centre], bad_run,
                                              carry)
    # A world that went bad stays at its last good state, with every run in it.
    frozen = jnp.zeros((wiring.worlds,), bool).at[wiring.run_world].max(failed)
    datas = tuple(sim.freeze(w, f, o.data, d) for w, f, o, d in zip(mine, split(frozen), out, datas, strict=False))
    return datas, st, dataclasses.replace(ys, positions=positions)

  def interval(models, params, datas, st):
    def body(carry, _):
      datas, st, ys = control_step(models, params, *carry)
      return (datas, st), ys
    (datas, st), ys = jax.lax.scan(body, (datas, st), None, length=m.log_every)
    return (datas, runs.log(flat, exp, st)), ys

  def local(models, params, datas, st):
    with sim.precision(plan):
      (datas, st), ys = jax.lax.scan(lambda c, _: interval(models, params, *c), (datas, st), None,
                                     length=per_interval)
    if not m.streams:
      return datas, st, None
    ys = jax.tree.map(lambda y: y.reshape((-1,) + y.shape[2:]), ys)  # (intervals, log_every, ...) -> (chunk, ...)
    return datas, st, tuple(runs.streams_to_cohorts(flat, ys))

  return local


def _to_saveable(plan, sim, worlds, flats, models, state: State) -> tuple:
  """Per cohort its `SavedCohort`: the run state, keys as key data, and each run's physics as
  the integration state of its chain alone."""
  out: list[dict] = [{} for _ in plan.cohorts]
  for flat, st in zip(flats, state.runs, strict=False):
    for place, d in zip(flat.places, runs.to_cohorts(flat, st), strict=False):
      d["key"] = jax.random.key_data(d["key"])
      out[place.cohort] = d
  for world, model, data in zip(worlds, models, state.physics, strict=False):
    chains = sim.chain_states(world, model, data)
    for k in range(len(world.spec.chains)):
      for c, lo, hi in _slot_rows(plan, world, k):
        out[c]["physics"] = chains[k][lo:hi]
  return tuple(SavedCohort(**d) for d in out)


def _from_saveable(plan, sim, worlds, flats, models, saved) -> State:
  physics = []
  for world, model in zip(worlds, models, strict=False):
    chains = [jnp.concatenate([saved[c].physics for c, _, _ in _slot_rows(plan, world, k)])
              for k in range(len(world.spec.chains))]
    physics.append(sim.from_chain_states(world, model, chains))
  states = []
  for flat in flats:
    dicts = []
    for place in flat.places:
      sv = saved[place.cohort]
      d = {f.name: getattr(sv, f.name) for f in dataclasses.fields(sv) if f.name not in ("physics", "key")}
      dicts.append(dict(d, key=prng.wrap(sv.key)))
    states.append(runs.from_cohorts(flat, dicts))
  return State(tuple(physics), tuple(states))


def abstract_saveable(engine: Engine) -> tuple:
  """Shapes, dtypes and shardings of `to_saveable`'s output (an orbax restore template)."""
  shapes = jax.eval_shape(lambda: engine.to_saveable(engine.init()))
  shard = sharding.runs_sharding(engine.mesh)
  return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=shard), shapes)


def put_saveable(engine: Engine, saved: list[SavedCohort]) -> tuple:
  """Host `SavedCohort`s (every padded run) as global arrays, ready for `from_saveable`."""
  shard = sharding.runs_sharding(engine.mesh)
  return tuple(jax.tree.map(lambda x: x if isinstance(x, jax.Array) else sharding.put_global(x, shard), sv)
               for sv in saved)
