"""The previous engine's learning step, one run of one cohort at a time: a test oracle.

`pimax.engine.runs` lays every run of a program out flat and batches each operation over all
cohorts; it must compute exactly what this per-run, per-cohort version computes (mapped over
a cohort's runs one at a time, `lax.map`), bit for bit. Both batch their reductions in the
same fixed-shape blocks (`pimax.engine.blocks`), whose bits do not depend on what else a block
holds: a run's controllers here, every run's in the flat layout. Kept here, not in the package. A control step is
(docs/method.md §1-§5):

  `act`    every controller samples its action from alpha[s] -> wheel commands at bin centres
  (the physics of the run's world, in `pimax.engine.program`)
  `learn`  sensors binned -> `rule.update` for every controller -> metrics
  `log`    at the end of every log interval: intrinsic PI, coverage entropy, windows

A run whose world produced a NaN or a blow-up freezes at its last good state; the step is
recorded in `failed_at`.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from pimax import config as cfg
from pimax.core import maps, rule, schedules
from pimax.engine import layout
from pimax.engine import metrics as M
from pimax.engine.blocks import RUN_BLOCK, blocked, rule_block
from pimax.engine.plan import CohortSpec


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RunParams:
  """The per-run values of a sweep (learning, sensor noise), batched over a cohort's runs."""

  schedule: jax.Array  # () int32 index into config.SCHEDULES
  eta0: jax.Array  # () float32
  eta_min: jax.Array  # () float32
  k0: jax.Array  # () float32 (exact for k0 < 2^24)
  floor: jax.Array  # () float32
  sensor_noise: jax.Array  # () float32
  seed: jax.Array  # () uint32


def run_params(spec: CohortSpec) -> dict:
  """Host (NumPy) RunParams fields of a cohort's padded runs (the engine's columns)."""
  return dataclasses.asdict(layout.params_of(spec.padded_runs))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RunState:
  """Everything of one run that changes, but its physics (which lives in its world)."""

  learner: rule.LearnerState  # leading axis (C,) controllers
  s: jax.Array  # (C,) int32 current sensor state per controller
  key: jax.Array  # PRNG key
  t: jax.Array  # () int32 control steps done
  failed_at: jax.Array  # () int32 step of the first NaN / blow-up, -1 if none
  pi_log: jax.Array  # (logs, C) float32 intrinsic PI per controller
  j_log: jax.Array  # (logs, C) float32 J (the PI at the model chain's stationary p) per controller
  cov_counts: jax.Array  # (G*G,) int32 visits of the centre robot per patch
  cov_log: jax.Array  # (logs,) float32 coverage entropy
  win_counts: jax.Array  # (G*G,) int32 visits within the current window
  win_log: jax.Array  # (windows,) float32 windowed coverage entropy
  traj_head: jax.Array  # (head, 2) float32 centre position, first traj_head steps
  traj_tail: jax.Array  # (tail, 2) float32 centre position, last traj_tail steps
  record: jax.Array  # (record, 2 r) uint8 record_bins-bin wheel sensors, last record_window steps

  def replace(self, **kw) -> RunState:
    return dataclasses.replace(self, **kw)


def states_of(spec: CohortSpec, wheel_bins):
  """Per-wheel bins (2r,) -> controller states (C,)."""
  if spec.control == "split":
    return wheel_bins
  return maps.joint_index(wheel_bins[0::2], wheel_bins[1::2], spec.bins)


def wheel_actions(spec: CohortSpec, a):
  """Controller actions (C,) -> per-wheel bins (2r,)."""
  if spec.control == "split":
    return a
  return jnp.stack(maps.split_index(a, spec.bins), axis=-1).reshape(-1)


def init(spec: CohortSpec, exp: cfg.Experiment, params: RunParams, sensors) -> RunState:
  """A fresh run: uniform learners, its first sensor state from the world's first sensors."""
  C, S = spec.n_ctrl, spec.n_states
  g, z = exp.metrics.coverage_grid, spec.sizes
  return RunState(
      learner=jax.vmap(lambda _: rule.init(S, S))(jnp.arange(C)),
      s=states_of(spec, M.bin_index(sensors, spec.bins)), key=jax.random.key(params.seed),
      t=jnp.int32(0), failed_at=jnp.int32(-1),
      pi_log=jnp.full((z.logs, C), jnp.nan, jnp.float32), j_log=jnp.full((z.logs, C), jnp.nan, jnp.float32),
      cov_counts=jnp.zeros((g * g,), jnp.int32), cov_log=jnp.full((z.logs,), jnp.nan, jnp.float32),
      win_counts=jnp.zeros((g * g,), jnp.int32), win_log=jnp.full((z.windows,), jnp.nan, jnp.float32),
      traj_head=jnp.full((z.head, 2), jnp.nan, jnp.float32),
      traj_tail=jnp.full((z.tail, 2), jnp.nan, jnp.float32),
      record=jnp.zeros((z.record, 2 * spec.robots), jnp.uint8),
  )


def act(spec: CohortSpec, st: RunState):
  """Every controller's action and the wheel commands. Returns (commands (2r,), carry)."""
  key, k_act, k_noise = jax.random.split(st.key, 3)
  a = blocked(rule.act_on, rule_block(spec.n_states))(jax.random.split(k_act, spec.n_ctrl), st.learner.alpha, st.s)
  return M.bin_centre(wheel_actions(spec, a), spec.bins), (a, key, k_noise)


def learn(spec: CohortSpec, exp: cfg.Experiment, params: RunParams, st: RunState, sensors, pos, bad, carry):
  """Everything after the physics: failure, learning, metrics. ``pos`` is the centre robot's
  planar position, ``bad`` whether the run's world went bad this step.

  Returns (state, (sensors, actions)) and whether the run is failed (its world must freeze).
  """
  m, steps, b, z = exp.metrics, exp.steps, spec.bins, spec.sizes
  a, key, k_noise = carry
  failed = (st.failed_at >= 0) | bad
  noisy = jnp.clip(sensors + params.sensor_noise * jax.random.normal(k_noise, sensors.shape), -1, 1)
  sensors = jnp.where(params.sensor_noise > 0, noisy, sensors)
  s_next = states_of(spec, M.bin_index(sensors, b))
  if exp.learning.frozen:
    learner = st.learner
  else:
    eta = schedules.eta(params.schedule, st.learner.n[0] + 1, params.eta0, params.eta_min, params.k0)
    learner = blocked(lambda ls, s, a, t: rule.update(ls, s, a, t, eta, params.floor, gradient=exp.learning.gradient),
                      rule_block(spec.n_states))(st.learner, st.s, a, s_next)
  keep = lambda new, old: jax.tree.map(lambda x, y: jnp.where(failed, y, x), new, old)
  t = st.t
  live = jnp.where(failed, 0, 1).astype(jnp.int32)
  cell = M.coverage_cell(pos, spec.params.arena_side, m.coverage_grid)
  tail_start = steps - z.tail * m.traj_every
  rec_start = steps - z.record
  head_i = t // m.traj_every
  in_head = (t % m.traj_every == 0) & (head_i < z.head) & ~failed
  tail_i = (t - tail_start) // m.traj_every
  in_tail = (t >= tail_start) & ((t - tail_start) % m.traj_every == 0) & ~failed
  rec_i = t - rec_start
  in_rec = (t >= rec_start) & ~failed
  rec_row = M.bin_index(sensors, m.record_bins).astype(jnp.uint8)

  def put(buf, i, row, ok):
    i = jnp.clip(i, 0, buf.shape[0] - 1)
    return buf.at[i].set(jnp.where(ok, row, buf[i]))

  new = st.replace(
      learner=keep(learner, st.learner), s=keep(s_next, st.s),
      key=key, t=t + 1, failed_at=jnp.where((st.failed_at < 0) & bad, t, st.failed_at),
      cov_counts=st.cov_counts.at[cell].add(live), win_counts=st.win_counts.at[cell].add(live),
      traj_head=put(st.traj_head, head_i, pos, in_head),
      traj_tail=put(st.traj_tail, tail_i, pos, in_tail),
      record=put(st.record, rec_i, rec_row, in_rec),
  )
  return new, (sensors, a), failed


def log(spec: CohortSpec, exp: cfg.Experiment, st: RunState) -> RunState:
  """The end of a log interval: intrinsic PI and coverage entropy; windows close here (the
  config checks coverage_window % log_every == 0)."""
  m, z = exp.metrics, spec.sizes
  li = st.t // m.log_every - 1
  ok = st.failed_at < 0
  pi = blocked(rule.intrinsic_pi, rule_block(spec.n_states))(st.learner)
  j = blocked(lambda ls: rule.j_of(ls.delta, ls.alpha), rule_block(spec.n_states))(st.learner)
  entropy = lambda counts: blocked(M.entropy_of_counts, RUN_BLOCK)(counts[None])[0]
  st = st.replace(
    pi_log=st.pi_log.at[li].set(jnp.where(ok, pi, jnp.nan)),
    j_log=st.j_log.at[li].set(jnp.where(ok, j, jnp.nan)),
    cov_log=st.cov_log.at[li].set(jnp.where(ok, entropy(st.cov_counts), jnp.nan)),
  )
  end = (st.t % m.coverage_window) == 0
  wi = jnp.clip(st.t // m.coverage_window - 1, 0, z.windows - 1)
  h = entropy(st.win_counts)
  return st.replace(win_log=st.win_log.at[wi].set(jnp.where(end & ok, h, st.win_log[wi])),
                    win_counts=jnp.where(end, 0, st.win_counts))
