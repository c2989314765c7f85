"""The one program factory: advance some groups of runs by a chunk of control steps.

`build(plan)` does all static work once — the mesh, every group's `World`, every cohort's
per-run values — and returns a frozen `Engine` whose jitted functions are pure functions of
arrays: `init` (fresh state), `chunk[p]` (program p of `plan.programs` one chunk further),
`to_saveable` / `from_saveable` (the checkpoint's plain arrays) and `finals` (recorded-data
PI and its null at the end).

A chunk is `lax.scan` over log intervals of `lax.scan` over control steps; one control step
is, for every cohort, `runs.act` (vmapped over its runs); for every group, one vmapped MJX
step of its worlds; for every cohort, `runs.learn`; and a world whose step went bad is
frozen at its last good state, with every run in it. A lone cohort is a group of one.
Each device steps its own runs (`shard_map`, no communication).
"""

from __future__ import annotations

import contextlib
import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp
from jax.sharding import PartitionSpec as P

from pimax import rule
from pimax.engine import metrics as M, runs, sharding, worlds as W
from pimax.engine.plan import Plan

NULL_SALT = 0x5EED  # folds a run's seed into the key of its recorded-PI null shifts


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class State:
  """The whole experiment on the devices."""

  worlds: tuple  # per group: mjx.Data batched over its worlds
  runs: tuple  # per cohort: runs.RunState batched over its (padded) runs


@dataclasses.dataclass(frozen=True)
class Engine:
  plan: Plan
  mesh: Any
  worlds: tuple  # World per group
  params: tuple  # runs.RunParams per cohort (global arrays)
  init: Callable  # () -> State
  chunk: tuple  # per program: (models, params, worlds, runs) -> (worlds, runs, streams)
  to_saveable: Callable  # State -> list of dicts (one per cohort) of plain arrays
  from_saveable: Callable  # list of dicts -> State
  finals: Callable  # State -> per cohort (recorded_pi, recorded_pi_mm, recorded_pi_null)

  def models(self, groups) -> tuple:
    return tuple(self.worlds[g].model for g in groups)

  def advance(self, state: State) -> tuple[State, list]:
    """Every run one chunk further. Returns (state, per cohort its streams or None)."""
    worlds, rs, streams = list(state.worlds), list(state.runs), [None] * len(state.runs)
    for p, groups in enumerate(self.plan.programs):
      cohorts = _cohorts(self.plan, groups)
      out_w, out_r, ys = self.chunk[p](self.models(groups), tuple(self.params[c] for c in cohorts),
                                       tuple(worlds[g] for g in groups), tuple(rs[c] for c in cohorts))
      for g, d in zip(groups, out_w):
        worlds[g] = d
      for c, st, y in zip(cohorts, out_r, ys if ys is not None else [None] * len(cohorts)):
        rs[c], streams[c] = st, y
    return State(tuple(worlds), tuple(rs)), streams


def _cohorts(plan: Plan, groups) -> list[int]:
  return [c for g in groups for c in plan.groups[g].cohorts]


def _precision(impl: str):
  # MJX's jax implementation on a GPU would use TF32 matrix products by default, which
  # strays from MuJoCo C from the first step; full float32 products keep it with C.
  return jax.default_matmul_precision("highest") if impl == "jax" else contextlib.nullcontext()


def build(plan: Plan, mesh=None) -> Engine:
  mesh = mesh or sharding.make_mesh()
  if mesh.size != plan.devices:
    raise ValueError(f"the plan is for {plan.devices} devices, the mesh has {mesh.size}")
  worlds = tuple(W.build(plan, g, mesh) for g in plan.groups)
  shard = sharding.runs_sharding(mesh)
  params = tuple(runs.RunParams(**{k: sharding.put_global(v, shard) for k, v in runs.run_params(c).items()})
                 for c in plan.cohorts)
  smap = lambda f, in_specs: jax.shard_map(f, mesh=mesh, in_specs=in_specs, out_specs=P("runs"), check_vma=False)
  specs = lambda groups: tuple(worlds[g].model_specs for g in groups)
  every = tuple(range(len(plan.groups)))

  def init_local(models, params):
    with _precision(plan.impl):
      return _init(plan, worlds, models, params)

  init = jax.jit(smap(init_local, (specs(every), P("runs"))))
  chunks = tuple(jax.jit(smap(_make_chunk(plan, worlds, groups), (specs(groups), P("runs"), P("runs"), P("runs"))),
                         donate_argnums=(2, 3)) for groups in plan.programs)
  to_saveable = jax.jit(smap(lambda models, st: _to_saveable(plan, worlds, models, st), (specs(every), P("runs"))))
  from_saveable = jax.jit(smap(lambda models, sv: _from_saveable(plan, worlds, models, sv), (specs(every), P("runs"))))
  finals = jax.jit(smap(lambda params, st: _finals(plan, params, st), (P("runs"), P("runs"))))
  models = tuple(w.model for w in worlds)
  return Engine(plan=plan, mesh=mesh, worlds=worlds, params=params,
                init=lambda: init(models, params),
                chunk=chunks,
                to_saveable=lambda st: to_saveable(models, st),
                from_saveable=lambda sv: from_saveable(models, tuple(sv)),
                finals=lambda st: finals(params, st.runs))


# ------------------------------------------------------------------- local, per device


def _slot_rows(plan: Plan, world: W.World, k: int) -> list[tuple[int, int, int]]:
  """(cohort, first row, last row) of each cohort of slot k among a device's worlds."""
  out, lo = [], 0
  for c in world.spec.slots[k]:
    n = plan.cohorts[c].padded // plan.devices
    out.append((c, lo, lo + n))
    lo += n
  return out


def _init(plan, worlds, models, params):
  data, rs = [], {}
  for world, model in zip(worlds, models):
    d = W.init_data(world, model)
    sens = W.first_sensors(world, model, d)
    for k in range(len(world.spec.chains)):
      a, b = world.wheel_cols[k]
      for c, lo, hi in _slot_rows(plan, world, k):
        spec = plan.cohorts[c]
        rs[c] = jax.vmap(lambda p, x: runs.init(spec, plan.exp, p, x))(params[c], sens[lo:hi, a:b])
    data.append(d)
  return State(tuple(data), tuple(rs[c] for c in range(len(plan.cohorts))))


def _make_chunk(plan: Plan, worlds, groups):
  exp = plan.exp
  m = exp.metrics
  cohorts = _cohorts(plan, groups)
  pos_of = {c: i for i, c in enumerate(cohorts)}
  per_interval = exp.chunk // m.log_every

  def control_step(models, params, datas, sts):
    acts = [jax.vmap(lambda st: runs.act(plan.cohorts[c], st))(sts[pos_of[c]]) for c in cohorts]
    out_sts, ys, new_datas = [None] * len(cohorts), [None] * len(cohorts), []
    for gi, g in enumerate(groups):
      world, model, data = worlds[g], models[gi], datas[gi]
      slot_rows = [_slot_rows(plan, world, k) for k in range(len(world.spec.chains))]
      cmd = jnp.concatenate([jnp.concatenate([acts[pos_of[c]][0] for c, _, _ in rows]) for rows in slot_rows], axis=-1)
      d, sens, rpos = jax.vmap(world.step, in_axes=(world.model_axes, 0, 0))(model, data, cmd)
      bad = jax.vmap(runs.world_bad)(d)
      failed_world = jnp.zeros_like(bad)
      for k, rows in enumerate(slot_rows):
        (a, b), (r0, r1) = world.wheel_cols[k], world.robot_rows[k]
        centre = world.centre_rows[k]
        failed_slot = []
        for c, lo, hi in rows:
          i = pos_of[c]
          spec = plan.cohorts[c]
          st, (s_out, a_out), failed = jax.vmap(
              lambda p, st, x, pos, bd, carry: runs.learn(spec, exp, p, st, x, pos, bd, carry))(
                  params[i], sts[i], sens[lo:hi, a:b], rpos[lo:hi, centre], bad[lo:hi], acts[i][1])
          out_sts[i], ys[i] = st, (s_out, a_out, rpos[lo:hi, r0:r1])
          failed_slot.append(failed)
        failed_world = failed_world | jnp.concatenate(failed_slot)
      # A world that went bad stays at its last good state, with every run in it.
      new_datas.append(jax.vmap(lambda f, new, old: new.where(f, old))(failed_world, d, data))
    return tuple(new_datas), tuple(out_sts), tuple(ys)

  def interval(models, params, datas, sts):
    (datas, sts), ys = jax.lax.scan(lambda c, _: _pair(control_step(models, params, *c)), (datas, sts), None,
                                    length=m.log_every)
    sts = tuple(jax.vmap(lambda st: runs.log(plan.cohorts[c], exp, st))(st) for c, st in zip(cohorts, sts))
    return (datas, sts), ys

  def local(models, params, datas, sts):
    with _precision(plan.impl):
      (datas, sts), ys = jax.lax.scan(lambda c, _: interval(models, params, *c), (datas, sts), None,
                                      length=per_interval)
    if not m.streams:
      return datas, sts, None
    # (intervals, log_every, runs, ...) -> (runs, chunk, ...)
    ys = jax.tree.map(lambda y: jnp.moveaxis(y.reshape((-1,) + y.shape[2:]), 0, 1), ys)
    return datas, sts, ys

  return local


def _pair(out):
  datas, sts, ys = out
  return (datas, sts), ys


def _to_saveable(plan, worlds, models, state: State) -> tuple:
  """Per cohort a dict of plain arrays: the run state, keys as key data, and each run's
  physics as the integration state of its chain alone."""
  out = [None] * len(plan.cohorts)
  for world, model, data in zip(worlds, models, state.worlds):
    chains = W.chain_states(world, model, data)
    for k in range(len(world.spec.chains)):
      for c, lo, hi in _slot_rows(plan, world, k):
        st = state.runs[c]
        d = {f.name: getattr(st, f.name) for f in dataclasses.fields(runs.RunState) if f.name not in ("learner", "key")}
        d["physics"] = chains[k][lo:hi]
        d["key"] = jax.random.key_data(st.key)
        d["learner"] = {f.name: getattr(st.learner, f.name) for f in dataclasses.fields(rule.LearnerState)}
        out[c] = d
  return tuple(out)


def _from_saveable(plan, worlds, models, saved) -> State:
  datas, rs = [], [None] * len(plan.cohorts)
  for world, model in zip(worlds, models):
    states = []
    for k in range(len(world.spec.chains)):
      states.append(jnp.concatenate([saved[c]["physics"] for c, _, _ in _slot_rows(plan, world, k)]))
    datas.append(W.from_chain_states(world, model, states))
  for c, sv in enumerate(saved):
    kw = {k: v for k, v in sv.items() if k not in ("physics", "key", "learner")}
    rs[c] = runs.RunState(learner=rule.LearnerState(**sv["learner"]), key=jax.random.wrap_key_data(sv["key"]), **kw)
  return State(tuple(datas), tuple(rs))


def _finals(plan, params, run_states) -> tuple:
  """Per cohort (plug-in, Miller–Madow, null) recorded-data PI, (runs, robots) and
  (runs, robots, null_shifts): one run at a time (lax.map), to bound memory."""
  m = plan.exp.metrics
  out = []
  for c, (p, st) in enumerate(zip(params, run_states)):
    n = st.record.shape[1] - 1

    def one(args):
      record, seed = args
      plug, mm = M.recorded_pi(record, m.record_bins)
      if m.null_shifts == 0:
        return plug, mm, jnp.zeros(plug.shape + (0,), plug.dtype)
      shifts = M.null_shifts(jax.random.fold_in(jax.random.key(seed), NULL_SALT), m.null_shifts, n)
      return plug, mm, M.recorded_pi_null(record, m.record_bins, shifts)

    out.append(jax.lax.map(one, (st.record, p.seed)))
  return tuple(out)


def host_saveable(engine: Engine, state: State) -> list[dict]:
  """`to_saveable` as NumPy, the real runs of each cohort only."""
  saved = sharding.host(engine.to_saveable(state))
  return [jax.tree.map(lambda x: x[:c.size], sv) for c, sv in zip(engine.plan.cohorts, saved)]


def abstract_saveable(engine: Engine) -> tuple:
  """Shapes, dtypes and shardings of `to_saveable`'s output (an orbax restore template)."""
  shapes = jax.eval_shape(lambda: engine.to_saveable(engine.init()))
  shard = sharding.runs_sharding(engine.mesh)
  return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=shard), shapes)


def put_saveable(engine: Engine, saved: list[dict]) -> tuple:
  """Host dicts (every padded run) as global arrays, ready for `from_saveable`."""
  shard = sharding.runs_sharding(engine.mesh)
  return tuple(jax.tree.map(lambda x: x if isinstance(x, jax.Array) else sharding.put_global(x, shard), sv)
               for sv in saved)
