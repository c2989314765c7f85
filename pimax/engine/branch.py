"""Starting an experiment from a parent's checkpoint: continue, combine, or upscale.

Each run of the new experiment takes the learners, PRNG key and (unless fresh physics) the
physics state of its match in the parent: same robots, control and seed, same values of
every axis the parent swept, and same bins — or half the bins, when the new run's
controllers are seeded by bin upscaling (method §2: each cell of alpha, p and delta is split
between its two children, `maps.upscale`). With ``combine_split`` a combined controller of
robot i is the product of the parent's two split controllers of that robot's wheels
(`maps.combined_from_split`); the seeded policies and their intrinsic PI are returned, for
the L2 distance the results report at the end.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from pimax import config as cfg
from pimax import results
from pimax.chain import model as chain_model
from pimax.core import maps, rule
from pimax.engine import checkpoint, program, sharding, simulator
from pimax.engine import meta as chain_meta
from pimax.engine.saved import SavedCohort


def _match(by_key: dict, key_of, run, exp, pdir, swept: list) -> tuple:
  """(cohort index, position, run) of ``run``'s parent run, and whether its bins are upscaled from it."""
  if any(k not in run.values() for k in swept):
    raise cfg.ConfigError(f"--from {pdir}: the parent swept {', '.join(swept)}; the new experiment must "
                          f"give every run a value of each")
  control = "split" if exp.init.combine_split else run.control
  match = by_key.get(key_of(run, control, run.bins))
  up = False
  if match is None and run.bins % 2 == 0:
    match, up = by_key.get(key_of(run, control, run.bins // 2)), True
  if match is None:
    raise cfg.ConfigError(
        f"--from {pdir}: run robots={run.robots} control={run.control!r} bins={run.bins} seed={run.seed} "
        f"{_describe(run, swept)}has no match{' among its split runs' if exp.init.combine_split else ''} "
        f"in the parent (bins {run.bins} or, upscaled, {run.bins // 2})")
  if up and (control != "split" or exp.init.combine_split):
    raise cfg.ConfigError(f"--from {pdir}: bins={run.bins} from bins={run.bins // 2}: bin upscaling seeds split "
                          f"controllers only (control={run.control!r})")
  return (*match, up)


def seed(engine: program.Engine) -> tuple[tuple, dict, dict]:
  """The child's initial saveable arrays (global), config.json's "parent" entry, and per
  combined-from-split cohort index its seeded policies and their intrinsic PI."""
  plan, exp = engine.plan, engine.plan.exp
  pdir, pstep = cfg.parse_parent(exp.init.parent)
  parent = results.load(pdir, arrays=False)
  pexp = parent.exp
  pstep, psaved = checkpoint.restore_host(pdir, pstep)
  theirs_sim = simulator.get(parent.simulator)  # a parent may have run on the other simulator
  swept = list(pexp.sweep_axes())
  key_of = lambda run, control, bins: (run.robots, control, bins, run.seed, tuple(run.values()[k] for k in swept))
  by_key = {}
  for c in parent.cohorts:  # as the parent's config.json recorded them: its checkpoint's order
    for j, run in enumerate(c.spec.runs):
      by_key[key_of(run, run.control, run.bins)] = (c.index, j, run)
  child_models = chain_meta.model_fingerprints(exp)
  init = jax.tree.map(np.array, sharding.host(engine.to_saveable(engine.init())))
  seeded = {}
  combine = jax.jit(jax.vmap(maps.combined_from_split))
  upscale = jax.jit(jax.vmap(maps.upscale))
  for c in plan.cohorts:
    child = init[c.index]
    for j, run in enumerate(c.runs):
      parent_cohort, parent_j, parent_run, up = _match(by_key, key_of, run, exp, pdir, swept)
      parent_run_saved = jax.tree.map(lambda x, j=parent_j: x[j], psaved[parent_cohort])
      learner, s = _learner_from(parent_run_saved, exp.init.combine_split, up, run.bins, combine, upscale)
      for k, v in learner.items():
        getattr(child.learner, k)[j] = v
      child.key[j] = parent_run_saved.key
      if not exp.init.fresh_physics:
        theirs = parent.meta["models"][chain_meta.model_key(pexp, parent_run)]["state"]
        mine = child_models[chain_meta.model_key(exp, run)]["state"]
        if theirs != mine:
          raise cfg.ConfigError(f"--from {pdir}: the parent's physics state of robots={run.robots} does not fit this "
                                f"chain model (state layout {theirs} != {mine}, e.g. another root or MuJoCo); "
                                f"use --fresh-physics to copy only the learners")
        values = theirs_sim.physics_values(parent_run_saved.physics)
        child.physics[j] = engine.sim.as_physics(values)
        if up:
          s = _states_from_physics(run, values)
      if not (up and exp.init.fresh_physics):
        child.s[j] = s
    if exp.init.combine_split:
      pi = jax.vmap(jax.vmap(rule.intrinsic_pi))(child.learner)
      seeded[c.index] = dict(alpha=child.learner.alpha[:c.size], intrinsic_pi=np.asarray(pi)[:c.size])
  return (program.put_saveable(engine, init), dict(dir=str(pdir), step=pstep, fresh_physics=exp.init.fresh_physics),
          seeded)


def _learner_from(
  parent_run_saved: SavedCohort, combine_split: bool, up: bool, bins: int, combine, upscale
) -> tuple[dict, np.ndarray]:
  """(learner arrays, sensor states) a child run takes from its parent's saved run ``parent_run_saved``: as
  they are, the product of its split pairs (``combine_split``), or upscaled (``up``)."""
  learner, s = {k: np.asarray(v) for k, v in dataclasses.asdict(parent_run_saved.learner).items()}, parent_run_saved.s
  if combine_split:
    split = rule.LearnerState(**learner)  # type: ignore[arg-type]  # NumPy leaves: LearnerState is a pytree of any arrays
    pick = lambda sl: jax.tree.map(lambda x: x[sl], split)
    product = combine(pick(slice(0, None, 2)), pick(slice(1, None, 2)))
    return {k: np.asarray(v) for k, v in dataclasses.asdict(product).items()}, maps.joint_index(s[0::2], s[1::2], bins)
  if up:
    grown = upscale(rule.LearnerState(**learner))  # type: ignore[arg-type]  # NumPy leaves, as above
    return {k: np.asarray(v) for k, v in dataclasses.asdict(grown).items()}, s
  return learner, s


def _describe(run: cfg.Run, swept: list) -> str:
  return "".join(f"{k}={run.values()[k]!r} " for k in swept)


def _states_from_physics(run: cfg.Run, state: np.ndarray) -> np.ndarray:
  """A split run's sensor states binned from its saved physics state (its chain's integration
  state: time, qpos, qvel, ...), as the engine bins them (float32)."""
  params = cfg.resolved_params(run.physics)
  m = chain_model.build(run.robots, params)
  idx = chain_model.indices(m, run.robots)
  qvel = np.asarray(state, np.float32)[1 + m.nq:1 + m.nq + m.nv]
  x = qvel[list(idx.wheel_qvel)] / np.float32(params.v_max)
  b = np.float32(run.bins)
  return np.clip(np.floor((x + np.float32(1)) * np.float32(0.5) * b), 0, run.bins - 1).astype(np.int32)
