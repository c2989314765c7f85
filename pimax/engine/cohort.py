"""One cohort: runs of equal static shape (chain length, control mode, bins).

`Cohort.build(...)` does all static, Python-side work once (models, indices,
the jitted chunk program); `Cohort.chunk(state)` advances every run of the
cohort by `exp.chunk` control steps in one call: `jit(vmap(scan))`, no host
sync inside, the state buffers donated.

Per control step, for every run (SPEC §1-§5): each controller samples its
action from alpha → wheel commands at bin centres → `substeps` MJX steps →
sensors binned → `rule.update` for every controller → metrics.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax.sharding import AxisType, NamedSharding, PartitionSpec as P
from mujoco import mjx

from pimax import maps, rule, schedules
from pimax.config import ConfigError, Experiment, params_of
from pimax.engine import metrics as M
from pimax.world import chain, step as world_step

STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION
BLOWUP_QVEL = 1e4  # |qvel| beyond this (rad/s, m/s) is a physics blow-up


@dataclasses.dataclass(frozen=True)
class RunSpec:
  """One run of an experiment: its grid coordinates."""

  index: int  # position in the experiment's run list
  robots: int
  control: str
  bins: int
  seed: int
  physics: dict  # the physics point (ChainParams overrides)

  @property
  def cohort_key(self):
    return (self.robots, self.control, self.bins)

  def match_key(self):
    return (self.robots, self.control, self.bins, self.seed, tuple(sorted(self.physics.items())))


def expand(exp: Experiment) -> list[RunSpec]:
  runs = []
  for r in exp.robots:
    for c in exp.control:
      for b in exp.bins:
        for point in exp.physics_points():
          for seed in exp.seed_list:
            runs.append(RunSpec(len(runs), r, c, b, seed, point))
  return runs


def group(runs: list[RunSpec]) -> dict[tuple, list[RunSpec]]:
  cohorts: dict[tuple, list[RunSpec]] = {}
  for run in runs:
    cohorts.setdefault(run.cohort_key, []).append(run)
  return cohorts


def put_global(x, sharding):
  """A global array from a host value every process holds in full (multi-host safe)."""
  x = np.asarray(x)
  return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])


def make_mesh():
  """A 1-D mesh over every device (all hosts) along the run axis.

  Auto axis types: MJX's internal scatters fail under explicit sharding.
  """
  return jax.make_mesh((jax.device_count(),), ("runs",), axis_types=(AxisType.Auto,))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RunState:
  """Everything that changes in one run (batched over runs in a cohort)."""

  data: Any  # mjx.Data
  learner: rule.LearnerState  # leading axis (C,) controllers
  s: jax.Array  # (C,) int32 current sensor state per controller
  key: jax.Array  # PRNG key
  t: jax.Array  # () int32 control steps done
  failed_at: jax.Array  # () int32 step of the first NaN / blow-up, -1 if none
  pi_log: jax.Array  # (steps/log_every, C) float32 intrinsic PI per controller
  cov_counts: jax.Array  # (G*G,) int32 visits of the centre robot per patch
  cov_log: jax.Array  # (steps/log_every,) float32 coverage entropy
  win_counts: jax.Array  # (G*G,) int32 visits within the current window
  win_log: jax.Array  # (steps/coverage_window,) float32 windowed coverage entropy
  traj_head: jax.Array  # (n_head, 2) float32 centre position, first traj_head steps
  traj_tail: jax.Array  # (n_tail, 2) float32 centre position, last traj_tail steps
  record: jax.Array  # (n_record, 2 r) uint8 record_bins-bin wheel sensors, last record_window steps

  def replace(self, **kw):
    return dataclasses.replace(self, **kw)


@dataclasses.dataclass
class Cohort:
  exp: Experiment
  runs: list[RunSpec]
  n_robots: int
  control: str
  bins: int
  model: Any  # batched mjx.Model leaves where runs differ
  model_axes: Any
  model0: Any  # the first run's mjx.Model (for layout-only uses: make_data, get/set_state)
  base_params: chain.ChainParams
  mj_models: list  # per physics point
  n_ctrl: int
  n_states: int
  sizes: dict
  _chunk: Any = None
  mesh: Any = None
  padded: int = 0  # runs including padding (a multiple of the device count)
  seeds: Any = None
  run_sharding: Any = None
  model_specs: Any = None
  data_batch: int = 0  # warp: runs per device the contact slots are sized for (0: this cohort's)

  # --------------------------------------------------------------- building
  @classmethod
  def build(cls, exp: Experiment, runs: list[RunSpec], mesh=None) -> "Cohort":
    """The cohort's program. Runs are padded (with copies of the last run) to a multiple of the
    device count; padding is computed, never reported."""
    mesh = mesh or make_mesh()
    r, control, b = runs[0].cohort_key
    if exp.impl == "warp" and mesh.size > 1:
      raise ConfigError(f"impl='warp' runs on one device; this mesh has {mesh.size} "
                        f"(use impl='jax' to shard runs over devices)")
    n_pad = -len(runs) % mesh.size
    padded = list(runs) + [runs[-1]] * n_pad
    params = [params_of(run.physics) for run in padded]
    uniq: dict = {}
    for p in params:
      uniq.setdefault(p, len(uniq))
    point = np.asarray([uniq[p] for p in params])  # each run's physics point
    if exp.impl == "warp" and len(uniq) > 1:
      raise ConfigError(f"impl='warp' takes one physics point per cohort; this one has {len(uniq)} "
                        f"(a physics sweep needs impl='jax')")
    mj_models = [chain.build(r, p) for p in uniq]
    # One MJX model per distinct physics point; leaves that differ between points are
    # stacked per run (gathered by point), the others shared.
    leaves_u = [jax.tree.flatten(world_step.put_model(m, impl=exp.impl)) for m in mj_models]
    treedef = leaves_u[0][1]
    batched, axes = [], []
    for i, leaf in enumerate(leaves_u[0][0]):
      vals = [np.asarray(lu[0][i]) for lu in leaves_u]
      if all(np.array_equal(vals[0], v) for v in vals[1:]):
        batched.append(leaf)
        axes.append(None)
      else:
        batched.append(jnp.asarray(np.stack(vals)[point]))
        axes.append(0)
    run_sharding = NamedSharding(mesh, P("runs"))
    model = jax.tree.unflatten(treedef, [
        put_global(x, run_sharding if a == 0 else NamedSharding(mesh, P())) for x, a in zip(batched, axes)])
    model_axes = jax.tree.unflatten(treedef, axes)
    model0 = jax.tree.unflatten(treedef, [x if a is None else x[0] for x, a in zip(batched, axes)])  # local
    n_ctrl = 2 * r if control == "split" else r
    n_states = b if control == "split" else b * b
    m = exp.metrics
    sizes = dict(
        logs=exp.steps // m.log_every,
        windows=exp.steps // m.coverage_window,
        head=-(-min(m.traj_head, exp.steps) // m.traj_every),
        tail=-(-min(m.traj_tail, exp.steps) // m.traj_every),
        record=min(m.record_window, exp.steps),
    )
    self = cls(exp, list(runs), r, control, b, model, model_axes, model0, params[0], mj_models,
               n_ctrl, n_states, sizes)
    self.mesh, self.padded = mesh, len(padded)
    self.seeds = np.asarray([run.seed for run in padded], np.uint32)
    self.run_sharding = run_sharding
    self.model_specs = jax.tree.unflatten(treedef, [P("runs") if a == 0 else P() for a in axes])
    self._make_program()
    return self

  @property
  def label(self) -> str:
    return f"{self.n_robots}-{self.n_ctrl}" + ("" if self.bins == 4 else f"/b{self.bins}")

  @property
  def size(self) -> int:
    return len(self.runs)

  # ---------------------------------------------------------- run state init
  def init_state(self) -> RunState:
    """The starting state of every run (batched)."""
    d0 = self._data0()
    fn = jax.vmap(lambda m, seed: self._init_one(m, d0, seed), in_axes=(self.model_axes, 0))
    return jax.jit(fn, out_shardings=self.run_sharding)(self.model, put_global(self.seeds, self.run_sharding))

  def _data0(self):
    """An unbatched mjx.Data (for warp: contact and constraint slots for the whole batch)."""
    return world_step.make_data(self.mj_models[0], self.model0, self.n_robots,
                                self.data_batch or self.padded // self.mesh.size)

  def _init_one(self, mm, d0, seed) -> RunState:
    data = mjx.forward(mm, d0)
    C, S, b = self.n_ctrl, self.n_states, self.bins
    learner = jax.vmap(lambda _: rule.init(S, S))(jnp.arange(C))
    sensors = data.qvel[jnp.asarray(chain.indices(self.mj_models[0], self.n_robots).wheel_qvel)]
    s = self._states_of(M.bin_index(sensors / self._v_max(mm), b))
    g = self.exp.metrics.coverage_grid
    z = self.sizes
    return RunState(
        data=data, learner=learner, s=s, key=jax.random.key(seed), t=jnp.int32(0),
        failed_at=jnp.int32(-1),
        pi_log=jnp.full((z["logs"], C), jnp.nan, jnp.float32),
        cov_counts=jnp.zeros((g * g,), jnp.int32), cov_log=jnp.full((z["logs"],), jnp.nan, jnp.float32),
        win_counts=jnp.zeros((g * g,), jnp.int32), win_log=jnp.full((z["windows"],), jnp.nan, jnp.float32),
        traj_head=jnp.full((z["head"], 2), jnp.nan, jnp.float32),
        traj_tail=jnp.full((z["tail"], 2), jnp.nan, jnp.float32),
        record=jnp.zeros((z["record"], 2 * self.n_robots), jnp.uint8),
    )

  # -------------------------------------------------------------- the step
  def _v_max(self, mm):
    return mm.actuator_ctrlrange[0, 1]

  def _states_of(self, wheel_bins):
    """Per-wheel bins (2r,) -> controller states (C,)."""
    if self.control == "split":
      return wheel_bins
    return maps.joint_index(wheel_bins[0::2], wheel_bins[1::2], self.bins)

  def _wheel_actions(self, a):
    """Controller actions (C,) -> per-wheel bins (2r,)."""
    if self.control == "split":
      return a
    return jnp.stack(maps.split_index(a, self.bins), axis=-1).reshape(-1)

  def _make_program(self):
    """Builds the one-run parts of a control step (``pre`` -> physics -> ``post``, and the
    ``log_point`` at the end of every log interval) and this cohort's jitted chunk program.
    `engine.fused` assembles the same parts for several cohorts into one program."""
    exp, m = self.exp, self.exp.metrics
    lr = exp.learning
    eta_fn = schedules.make(lr.schedule, eta_min=lr.eta_min, eta0=lr.eta0, k0=lr.k0)
    self.phys_step = world_step.make_step(self.mj_models[0], self.n_robots, self.base_params)
    b, C, steps = self.bins, self.n_ctrl, exp.steps
    side = self.base_params.arena_side
    g = m.coverage_grid
    z = self.sizes
    tail_start = steps - z["tail"] * m.traj_every
    rec_start = steps - z["record"]
    per_interval = exp.chunk // m.log_every

    def pre(st: RunState):
      """Actions of every controller and the wheel commands. Returns (commands, carry)."""
      key, k_act, k_noise = jax.random.split(st.key, 3)
      a = jax.vmap(rule.act, in_axes=(0, 0, 0))(jax.random.split(k_act, C), st.learner, st.s)
      return M.bin_centre(self._wheel_actions(a), b), (a, key, k_noise)

    def post(inject_at, st: RunState, data, sensors, pos, carry):
      """Everything after the physics: failure checks, learning, metrics."""
      a, key, k_noise = carry
      qvel = jnp.where(st.t == inject_at, jnp.nan, data.qvel)  # test hook; -1 never fires
      data = data.replace(qvel=qvel)
      sensors = jnp.where(st.t == inject_at, jnp.nan, sensors)
      bad = ~(jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(qvel)) &
              jnp.all(jnp.abs(qvel) < BLOWUP_QVEL)) | world_step.overflowed(data)
      failed = (st.failed_at >= 0) | bad
      if exp.sensor_noise > 0:
        sensors = jnp.clip(sensors + exp.sensor_noise * jax.random.normal(k_noise, sensors.shape), -1, 1)
      s_next = self._states_of(M.bin_index(sensors, b))
      if lr.frozen:
        learner = st.learner
      else:
        eta = eta_fn(st.learner.n[0] + 1)
        learner = jax.vmap(lambda l, s, a, t: rule.update(l, s, a, t, eta, lr.floor))(st.learner, st.s, a, s_next)
      keep = lambda new, old: jax.tree.map(lambda x, y: jnp.where(failed, y, x), new, old)
      t = st.t
      live = jnp.where(failed, 0, 1).astype(jnp.int32)
      cell = M.coverage_cell(pos, side, g)
      head_i = t // m.traj_every
      in_head = (t % m.traj_every == 0) & (head_i < z["head"]) & ~failed
      tail_i = (t - tail_start) // m.traj_every
      in_tail = (t >= tail_start) & ((t - tail_start) % m.traj_every == 0) & ~failed
      rec_i = t - rec_start
      in_rec = (t >= rec_start) & ~failed
      rec_row = M.bin_index(sensors, m.record_bins).astype(jnp.uint8)

      def put(buf, i, row, ok):
        i = jnp.clip(i, 0, buf.shape[0] - 1)
        return buf.at[i].set(jnp.where(ok, row, buf[i]))

      new = st.replace(
          data=data.where(failed, st.data), learner=keep(learner, st.learner), s=keep(s_next, st.s),
          key=key, t=t + 1, failed_at=jnp.where((st.failed_at < 0) & bad, t, st.failed_at),
          cov_counts=st.cov_counts.at[cell].add(live), win_counts=st.win_counts.at[cell].add(live),
          traj_head=put(st.traj_head, head_i, pos, in_head),
          traj_tail=put(st.traj_tail, tail_i, pos, in_tail),
          record=put(st.record, rec_i, rec_row, in_rec),
      )
      return new, (sensors, pos, a)

    def log_point(st: RunState):
      li = st.t // m.log_every - 1
      ok = st.failed_at < 0
      pi = jax.vmap(rule.intrinsic_pi)(st.learner)
      st = st.replace(pi_log=st.pi_log.at[li].set(jnp.where(ok, pi, jnp.nan)),
                      cov_log=st.cov_log.at[li].set(jnp.where(ok, M.entropy_of_counts(st.cov_counts), jnp.nan)))
      # Windows close at log points (the config checks coverage_window % log_every == 0).
      end = (st.t % m.coverage_window) == 0
      wi = jnp.clip(st.t // m.coverage_window - 1, 0, z["windows"] - 1)
      h = M.entropy_of_counts(st.win_counts)
      return st.replace(win_log=st.win_log.at[wi].set(jnp.where(end & ok, h, st.win_log[wi])),
                        win_counts=jnp.where(end, 0, st.win_counts))

    self.pre, self.post, self.log_point = pre, post, log_point

    def control_step(mm, inject_at, st: RunState):
      cmd, carry = pre(st)
      data, sensors, pos = self.phys_step(mm, st.data, cmd)
      return post(inject_at, st, data, sensors, pos, carry)

    def interval(mm, inject_at, st: RunState):
      st, ys = jax.lax.scan(lambda c, _: control_step(mm, inject_at, c), st, None, length=m.log_every)
      return log_point(st), ys

    def chunk_one(mm, inject_at, st: RunState):
      st, ys = jax.lax.scan(lambda c, _: interval(mm, inject_at, c), st, None, length=per_interval)
      return st, jax.tree.map(lambda y: y.reshape((-1,) + y.shape[2:]), ys)

    batched = jax.vmap(chunk_one, in_axes=(self.model_axes, 0, 0))
    self.traces = 0

    def local(model, inject, state):
      st, ys = batched(model, inject, state)
      return st, (ys if m.streams else None)

    # Each device steps its own runs: no communication. check_vma off around MJX. (warp: one
    # device, no shard_map: its contact slots are one array for the whole batch.)
    sharded = local if exp.impl == "warp" else jax.shard_map(
        local, mesh=self.mesh, in_specs=(self.model_specs, P("runs"), P("runs")),
        out_specs=P("runs"), check_vma=False)

    def chunk_all(model, inject, state):
      self.traces += 1  # counts compilations: a second chunk must not retrace
      return sharded(model, inject, state)

    self._chunk = jax.jit(chunk_all, donate_argnums=(2,))

  def inject_array(self, inject=None):
    full = np.full((self.padded,), -1, np.int32)
    if inject is not None:
      full[:self.size] = inject
    return put_global(full, self.run_sharding)

  def chunk(self, state: RunState, inject=None):
    """Advances every run by exp.chunk control steps. Returns (state, streams or None)."""
    return self._chunk(self.model, self.inject_array(inject), state)

  # ------------------------------------------------------------ finishing
  def recorded_pi(self, state: RunState):
    """(plug-in, Miller–Madow) recorded-data PI, each (runs, robots)."""
    per = lambda rec: jax.lax.map(lambda r: M.recorded_pi(r, self.exp.metrics.record_bins), rec)
    f = jax.jit(jax.shard_map(per, mesh=self.mesh, in_specs=P("runs"), out_specs=P("runs"), check_vma=False))
    return f(state.record)

  # -------------------------------------------------- checkpointable arrays
  def to_saveable(self, state: RunState) -> dict:
    """The state as a dict of plain arrays (MJX data as its integration state, keys as data)."""
    mm0 = self.model0
    phys = jax.jit(jax.vmap(lambda d: mjx.get_state(mm0, d, STATE_SPEC)),
                   out_shardings=self.run_sharding)(state.data)
    out = {f.name: getattr(state, f.name) for f in dataclasses.fields(RunState)
           if f.name not in ("data", "learner", "key")}
    out["physics"] = phys
    out["key"] = jax.random.key_data(state.key)
    out["learner"] = {f.name: getattr(state.learner, f.name) for f in dataclasses.fields(rule.LearnerState)}
    return out

  def from_saveable(self, saved: dict) -> RunState:
    mm0 = self.model0
    d0 = self._data0()
    put = lambda x: x if isinstance(x, jax.Array) else put_global(x, self.run_sharding)
    data = jax.jit(jax.vmap(lambda s: mjx.set_state(mm0, d0, s, STATE_SPEC)),
                   out_shardings=self.run_sharding)(put(saved["physics"]))
    kw = {k: put(v) for k, v in saved.items() if k not in ("physics", "key", "learner")}
    return RunState(data=data, learner=rule.LearnerState(**{k: put(v) for k, v in saved["learner"].items()}),
                    key=jax.random.wrap_key_data(put(saved["key"])), **kw)

  def abstract_saveable(self) -> dict:
    """Shapes, dtypes and shardings of `to_saveable`'s output (a restore template)."""
    shapes = jax.eval_shape(lambda: self.to_saveable(self.init_state()))
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=self.run_sharding), shapes)
