"""The runs of one program on one device, as flat batches: act, learn, log (docs/method.md §1-§5).

A program advances several cohorts (1-2, 1-1, 3-6, ...). Written cohort by cohort, every
control step would repeat the same small operations once per cohort (a PRNG split, a
categorical draw, a learner update, a scatter per metric buffer), and on a CPU each small
operation costs more in dispatch than in arithmetic. So a program's runs are laid out flat:

  runs         every run of the program's cohorts, cohort after cohort        (N,)
  wheels       every wheel of every run, run after run, left before right     (W,)
  robots       every robot of every run                                       (R,)
  parts        the controllers, one batch per (control, bins): every split controller of
               4 bins of 1-2, 3-6 and 5-10 is one batch, every combined one of 4 bins another

and each step is a handful of batched operations per part and per axis, whatever the number
of cohorts. Every number is computed as a cohort-by-cohort program would: the same
`rule.update` for each controller, the same PRNG derivation for each run (split the run's key
into (key, act, noise), the act key into one key per controller), the same metric updates.

`layout.Flat` is the static layout (NumPy index maps, built once per program; `engine.layout`);
`RunState` the arrays that change; `to_cohorts` / `from_cohorts` convert to and from one dict of arrays per cohort
(the checkpoint's and the results' format).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp

from pimax import config as cfg
from pimax.core import maps, prng, rule, schedules
from pimax.engine import metrics
from pimax.engine.blocks import RUN_BLOCK, blocked, rule_block
from pimax.engine.layout import Flat, Part, RunParams
from pimax.engine.plan import sizes as _sizes


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RunState:
  """Everything of a program's runs that changes, but their physics (which is the worlds')."""

  learner: tuple  # per part: rule.LearnerState, leading axis (K,) controllers
  s: tuple  # per part: (K,) int32 current sensor state of each controller
  pi_log: tuple  # per part: (K, logs) float32 intrinsic PI of each controller
  j_log: tuple  # per part: (K, logs) float32 J, the PI at the model chain's stationary p (rule.j_of)
  key: jax.Array  # (N,) PRNG keys
  t: jax.Array  # (N,) int32 control steps done
  failed_at: jax.Array  # (N,) int32 step of the first NaN / blow-up, -1 if none
  cov_counts: jax.Array  # (N, G*G) int32 visits of the centre robot per patch
  cov_log: jax.Array  # (N, logs) float32 coverage entropy
  win_counts: jax.Array  # (N, G*G) int32 visits within the current window
  win_log: jax.Array  # (N, windows) float32 windowed coverage entropy
  traj_head: jax.Array  # (N, head, 2) float32 centre position, first traj_head steps
  traj_tail: jax.Array  # (N, tail, 2) float32 centre position, last traj_tail steps
  record: jax.Array  # (R, record, 2) uint8 record_bins-bin wheel sensors per robot, last record_window steps

  def replace(self, **kw) -> RunState:
    return dataclasses.replace(self, **kw)


def _sensor_states(part: Part, wheel_bins):
  """Per-wheel bins (W,) -> the part's controller states (K,)."""
  if part.control == "split":
    return wheel_bins[part.wheels[:, 0]]
  return maps.joint_index(wheel_bins[part.wheels[:, 0]], wheel_bins[part.wheels[:, 1]], part.bins)


def _wheel_commands(part: Part, a):
  """The part's actions (K,) -> the commands of the wheels it drives, (K * wheels per controller,)."""
  if part.control == "split":
    return metrics.bin_centre(a, part.bins)
  return metrics.bin_centre(jnp.stack(maps.split_index(a, part.bins), axis=-1).reshape(-1), part.bins)


def init(flat: Flat, exp: cfg.Experiment, params: RunParams, sensors) -> RunState:
  """Fresh runs: uniform learners, the first sensor states from the worlds' first sensors (W,)."""
  grid, size = exp.metrics.coverage_grid, _sizes(exp)
  n = flat.runs
  wheel_bins = {}
  learner, s, pi_log, j_log = [], [], [], []
  for part in flat.parts:
    if part.bins not in wheel_bins:
      wheel_bins[part.bins] = metrics.bin_index(sensors, part.bins)
    k = len(part.run)
    learner.append(jax.vmap(lambda _, n=part.n_states: rule.init(n, n))(jnp.arange(k)))
    s.append(_sensor_states(part, wheel_bins[part.bins]))
    pi_log.append(jnp.full((k, size.logs), jnp.nan, jnp.float32))
    j_log.append(jnp.full((k, size.logs), jnp.nan, jnp.float32))
  return RunState(
      learner=tuple(learner), s=tuple(s), pi_log=tuple(pi_log), j_log=tuple(j_log), key=jax.vmap(prng.key)(params.seed),
      t=jnp.zeros((n,), jnp.int32), failed_at=jnp.full((n,), -1, jnp.int32),
      cov_counts=jnp.zeros((n, grid * grid), jnp.int32), cov_log=jnp.full((n, size.logs), jnp.nan, jnp.float32),
      win_counts=jnp.zeros((n, grid * grid), jnp.int32), win_log=jnp.full((n, size.windows), jnp.nan, jnp.float32),
      traj_head=jnp.full((n, size.head, 2), jnp.nan, jnp.float32),
      traj_tail=jnp.full((n, size.tail, 2), jnp.nan, jnp.float32),
      record=jnp.zeros((flat.robots, size.record, 2), jnp.uint8))


def act(flat: Flat, st: RunState):
  """Every controller's action and every wheel's command. Returns (commands (W,), carry).

  Per run, as a run alone would: its key splits into (next key, act key, noise key), the act
  key into one key per controller (split is prefix-stable: the first C of max_ctrl keys are
  the C keys a run of C controllers splits), and each controller draws from alpha[s].
  """
  keys = jax.vmap(lambda k: jax.random.split(k, 3))(st.key)
  key, k_act, k_noise = keys[:, 0], keys[:, 1], keys[:, 2]
  ctrl_keys = jax.vmap(lambda k: jax.random.split(k, flat.max_ctrl))(k_act)  # (N, max_ctrl)
  actions, commands = [], []
  for part, learner, s in zip(flat.parts, st.learner, st.s, strict=False):
    a = blocked(rule.act_on, rule_block(part.n_states))(ctrl_keys[part.run, part.slot], learner.alpha, s)
    actions.append(a)
    commands.append(_wheel_commands(part, a))
  return jnp.concatenate(commands)[flat.command_order], (tuple(actions), key, k_noise)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Streams:
  """What an analysis run records of every step: per step of the program (flat: sensors (W,),
  actions per part (K,), positions (R, 2)), or per cohort (`streams_to_cohorts`: sensors
  (runs, T, 2r), actions (runs, T, C), positions (runs, T, r, 2), every robot, metres)."""

  sensors: Any  # the noisy wheel sensors the controllers saw
  actions: Any
  positions: Any  # None where `learn` returns it: the program adds the robots' positions


def _learn_parts(flat: Flat, exp: cfg.Experiment, params: RunParams, st: RunState, sensors, actions, failed):
  """Each part's learners updated by this step's transition (held where the run failed or
  learning is frozen), and its next sensor states: (learners, states), one per part."""
  wheel_bins = {}
  learner, s = [], []
  for part, lrn, s_now, a in zip(flat.parts, st.learner, st.s, actions, strict=False):
    if part.bins not in wheel_bins:
      wheel_bins[part.bins] = metrics.bin_index(sensors, part.bins)
    s_next = _sensor_states(part, wheel_bins[part.bins])
    live = ~failed[part.run]
    if exp.learning.frozen:
      learner.append(lrn)
    else:
      r = part.run
      # η from the count of the run's controller 0, as a run alone computes it.
      eta = jax.vmap(schedules.eta)(params.schedule[r], lrn.n[part.first] + 1, params.eta0[r], params.eta_min[r],
                                    params.k0[r])
      update = blocked(functools.partial(rule.update, gradient=exp.learning.gradient), rule_block(part.n_states))
      learner.append(update(lrn, s_now, a, s_next, eta, params.floor[r], live))
    s.append(jnp.where(live, s_next, s_now))
  return learner, s


def learn(flat: Flat, exp: cfg.Experiment, params: RunParams, st: RunState, sensors, centre, bad, carry):
  """Everything after the physics: failure, learning, metrics. ``sensors`` (W,) are the wheel
  sensors, ``centre`` (N, 2) each run's centre robot's planar position, ``bad`` (N,) whether
  the run's world went bad this step.

  Returns (state, `Streams` of this step without positions, which runs are failed (N,): their
  worlds must freeze).
  """
  m, steps, size = exp.metrics, exp.steps, _sizes(exp)
  actions, key, k_noise = carry
  failed = (st.failed_at >= 0) | bad
  if flat.noise:
    # A run draws normal(noise key, (2r,)); drawing max_wheels is prefix-stable.
    noise = jax.vmap(lambda k: jax.random.normal(k, (flat.max_wheels,)))(k_noise)[flat.wheel_run, flat.wheel_index]
    sd = params.sensor_noise[flat.wheel_run]
    noisy = jnp.clip(sensors + sd * noise, -1, 1)
    sensors = jnp.where(sd > 0, noisy, sensors)
  learner, s = _learn_parts(flat, exp, params, st, sensors, actions, failed)
  t = st.t
  live_run = jnp.where(failed, 0, 1).astype(jnp.int32)
  cell = jax.vmap(lambda p: metrics.coverage_cell(p, _arena_side(exp), m.coverage_grid))(centre)
  tail_start = steps - size.tail * m.traj_every
  rec_start = steps - size.record
  head_i = t // m.traj_every
  in_head = (t % m.traj_every == 0) & (head_i < size.head) & ~failed
  tail_i = (t - tail_start) // m.traj_every
  in_tail = (t >= tail_start) & ((t - tail_start) % m.traj_every == 0) & ~failed
  rec_i = (t - rec_start)[flat.robot_run]
  in_rec = ((t >= rec_start) & ~failed)[flat.robot_run]
  rec_row = metrics.bin_index(sensors, m.record_bins).astype(jnp.uint8).reshape(flat.robots, 2)

  def put(buf, i, row, ok):
    i = jnp.clip(i, 0, buf.shape[0] - 1)
    return buf.at[i].set(jnp.where(ok, row, buf[i]))

  rows = jnp.arange(flat.runs)
  new = st.replace(
      learner=tuple(learner), s=tuple(s), key=key, t=t + 1,
      failed_at=jnp.where((st.failed_at < 0) & bad, t, st.failed_at),
      cov_counts=st.cov_counts.at[rows, cell].add(live_run), win_counts=st.win_counts.at[rows, cell].add(live_run),
      traj_head=jax.vmap(put)(st.traj_head, head_i, centre, in_head),
      traj_tail=jax.vmap(put)(st.traj_tail, tail_i, centre, in_tail),
      record=jax.vmap(put)(st.record, rec_i, rec_row, in_rec),
  )
  return new, Streams(sensors=sensors, actions=tuple(actions), positions=None), failed


def _arena_side(exp: cfg.Experiment) -> float:
  return cfg.resolved_params(exp.physics_points()[0]).arena_side  # static: one value per experiment


def log(flat: Flat, exp: cfg.Experiment, st: RunState) -> RunState:
  """The end of a log interval: intrinsic PI and coverage entropy; windows close here (the
  config checks coverage_window % log_every == 0)."""
  m, size = exp.metrics, _sizes(exp)
  li = st.t // m.log_every - 1
  ok = st.failed_at < 0
  pi_log, j_log = [], []
  put = jax.vmap(lambda row, i, v: row.at[i].set(v))
  for part, learner, log_k, log_j in zip(flat.parts, st.learner, st.pi_log, st.j_log, strict=False):
    pi = blocked(rule.intrinsic_pi, rule_block(part.n_states))(learner)
    j = blocked(lambda ls: rule.j_of(ls.delta, ls.alpha), rule_block(part.n_states))(learner)
    r = part.run
    pi_log.append(put(log_k, li[r], jnp.where(ok[r], pi, jnp.nan)))
    j_log.append(put(log_j, li[r], jnp.where(ok[r], j, jnp.nan)))
  entropy = blocked(metrics.entropy_of_counts, RUN_BLOCK)
  h_cov = entropy(st.cov_counts)
  cov_log = put(st.cov_log, li, jnp.where(ok, h_cov, jnp.nan))
  end = (st.t % m.coverage_window) == 0
  wi = jnp.clip(st.t // m.coverage_window - 1, 0, size.windows - 1)
  h = entropy(st.win_counts)
  win_log = jax.vmap(lambda row, i, v, e: row.at[i].set(jnp.where(e, v, row[i])))(st.win_log, wi, h, end & ok)
  return st.replace(pi_log=tuple(pi_log), j_log=tuple(j_log), cov_log=cov_log, win_log=win_log,
                    win_counts=jnp.where(end[:, None], 0, st.win_counts))


# ----------------------------------------------------------------- per cohort (checkpoints, results)


def to_cohorts(flat: Flat, st: RunState) -> list[dict]:
  """Per cohort of the program a dict of its local runs' arrays, in the layout of a cohort
  alone: learner fields (runs, C, ...), s (runs, C), key (runs,) keys, pi_log and j_log (runs, logs, C),
  record (runs, record, 2 r), the run-level arrays (runs, ...)."""
  out = []
  for pl in flat.places:
    runs, c_sl = slice(pl.run_lo, pl.run_lo + pl.runs), slice(pl.ctrl_lo, pl.ctrl_lo + pl.runs * pl.n_ctrl)
    per_ctrl = lambda x, c_sl=c_sl, pl=pl: x[c_sl].reshape((pl.runs, pl.n_ctrl) + x.shape[1:])
    rec = st.record[pl.robot_lo:pl.robot_lo + pl.runs * pl.robots]
    rec = rec.reshape(pl.runs, pl.robots, -1, 2).transpose(0, 2, 1, 3).reshape(pl.runs, -1, 2 * pl.robots)
    out.append(dict(
        learner=jax.tree.map(per_ctrl, st.learner[pl.part]), s=per_ctrl(st.s[pl.part]),
        pi_log=per_ctrl(st.pi_log[pl.part]).transpose(0, 2, 1), j_log=per_ctrl(st.j_log[pl.part]).transpose(0, 2, 1),
        key=st.key[runs], t=st.t[runs],
        failed_at=st.failed_at[runs], cov_counts=st.cov_counts[runs], cov_log=st.cov_log[runs],
        win_counts=st.win_counts[runs], win_log=st.win_log[runs], traj_head=st.traj_head[runs],
        traj_tail=st.traj_tail[runs], record=rec))
  return out


def from_cohorts(flat: Flat, cohorts: list[dict]) -> RunState:
  """The inverse of `to_cohorts`."""
  run_keys = ("key", "t", "failed_at", "cov_counts", "cov_log", "win_counts", "win_log", "traj_head", "traj_tail")
  cat = lambda key: jnp.concatenate([d[key] for d in cohorts])
  learner, s, pi_log, j_log = [], [], [], []
  flat_c = lambda x: x.reshape((-1,) + x.shape[2:])
  for k in range(len(flat.parts)):
    mine = [(pl, d) for pl, d in zip(flat.places, cohorts, strict=False) if pl.part == k]
    learner.append(jax.tree.map(lambda *xs: jnp.concatenate([flat_c(x) for x in xs]),
                                *[d["learner"] for _, d in mine]))
    s.append(jnp.concatenate([flat_c(d["s"]) for _, d in mine]))
    pi_log.append(jnp.concatenate([flat_c(d["pi_log"].transpose(0, 2, 1)) for _, d in mine]))
    j_log.append(jnp.concatenate([flat_c(d["j_log"].transpose(0, 2, 1)) for _, d in mine]))
  record = []
  for pl, d in zip(flat.places, cohorts, strict=False):
    rec = d["record"].reshape(pl.runs, -1, pl.robots, 2).transpose(0, 2, 1, 3)
    record.append(rec.reshape(pl.runs * pl.robots, -1, 2))
  return RunState(
    learner=tuple(learner),
    s=tuple(s),
    pi_log=tuple(pi_log),
    j_log=tuple(j_log),
    record=jnp.concatenate(record),
    **{k: cat(k) for k in run_keys},
  )


def streams_to_cohorts(flat: Flat, ys: Streams) -> list[Streams]:
  """A chunk's flat `Streams` (steps leading) -> per cohort its `Streams` (runs leading)."""
  sensors, actions, positions = ys.sensors, ys.actions, ys.positions
  out = []
  for pl in flat.places:
    w0 = int(flat.run_wheel_lo[pl.run_lo])
    sens = sensors[:, w0:w0 + pl.runs * 2 * pl.robots].reshape(-1, pl.runs, 2 * pl.robots)
    act = actions[pl.part][:, pl.ctrl_lo:pl.ctrl_lo + pl.runs * pl.n_ctrl].reshape(-1, pl.runs, pl.n_ctrl)
    pos = positions[:, pl.robot_lo:pl.robot_lo + pl.runs * pl.robots].reshape(-1, pl.runs, pl.robots, 2)
    out.append(Streams(*(jnp.moveaxis(x, 0, 1) for x in (sens, act, pos))))
  return out
