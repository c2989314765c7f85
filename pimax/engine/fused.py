"""All cohorts of an experiment in one jitted program, one control step at a time.

A cohort alone is latency-bound at the batch sizes of a paper grid (tens of runs): its
physics step costs about the same at 32 runs as at 1024. Run one after the other, six
cohorts cost six latencies per physics step. Here one `lax.scan` advances every cohort
by one control step per iteration, and cohorts that share a physics model (same chain
length, same single physics point: 1-1 and 1-2, 3-3 and 3-6, 5-5 and 5-10) are merged
into one vmapped MJX batch, so a 6-configuration grid costs 3 physics latencies per
step instead of 6. The per-run parts (`Cohort.pre`, `post`, `log_point`) are the
cohort's own, so a fused run computes the same thing; the bits may differ from an
unfused run, as they do between batch sizes (the layout records which program ran).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec as P

from pimax.engine.cohort import Cohort
from pimax.world import step as world_step


def physics_groups(cohorts: list[Cohort]) -> list[list[int]]:
  """Indices of cohorts that can share one MJX batch: same chain length and one identical
  physics point (a cohort sweeping physics fields keeps its own batch)."""
  groups: dict = {}
  for i, c in enumerate(cohorts):
    key = (c.n_robots, c.base_params) if len(c.mj_models) == 1 else ("own", i)
    groups.setdefault(key, []).append(i)
  return list(groups.values())


class Fused:
  """One program for a list of cohorts built for the same experiment and mesh."""

  def __init__(self, cohorts: list[Cohort]):
    self.cohorts = cohorts
    exp = cohorts[0].exp
    self.exp, self.mesh, self.impl = exp, cohorts[0].mesh, exp.impl
    self.groups = physics_groups(cohorts)
    for grp in self.groups:  # warp: contact slots for the whole merged batch
      for i in grp:
        cohorts[i].data_batch = sum(cohorts[j].padded for j in grp) // self.mesh.size
    self.traces = 0
    self._program = self._make_program()

  @property
  def description(self) -> list[list[str]]:
    return [[self.cohorts[i].label for i in grp] for grp in self.groups]

  def _make_program(self):
    cs, groups, impl = self.cohorts, self.groups, self.impl
    m = self.exp.metrics
    per_interval = self.exp.chunk // m.log_every

    def control_step(models, injects, sts):
      pres = [jax.vmap(c.pre)(st) for c, st in zip(cs, sts)]
      phys = [None] * len(cs)
      for grp in groups:
        c0 = cs[grp[0]]
        if len(grp) == 1:
          phys[grp[0]] = jax.vmap(c0.phys_step, in_axes=(c0.model_axes, 0, 0))(
              models[grp[0]], sts[grp[0]].data, pres[grp[0]][0])
          continue
        data = world_step.merge_data([sts[i].data for i in grp], impl)
        cmd = jnp.concatenate([pres[i][0] for i in grp])
        d, sens, pos = jax.vmap(c0.phys_step, in_axes=(None, 0, 0))(models[grp[0]], data, cmd)
        cuts = np.cumsum([sts[i].s.shape[0] for i in grp])[:-1]
        parts = zip(world_step.split_data(d, cuts, impl), jnp.split(sens, cuts), jnp.split(pos, cuts))
        for i, part in zip(grp, parts):
          phys[i] = part
      out = [jax.vmap(c.post)(inj, st, *ph, pre[1])
             for c, inj, st, ph, pre in zip(cs, injects, sts, phys, pres)]
      return tuple(o[0] for o in out), tuple(o[1] for o in out)

    def interval(models, injects, sts):
      sts, ys = jax.lax.scan(lambda c, _: control_step(models, injects, c), sts, None, length=m.log_every)
      return tuple(jax.vmap(c.log_point)(st) for c, st in zip(cs, sts)), ys

    def local(models, injects, sts):
      sts, ys = jax.lax.scan(lambda c, _: interval(models, injects, c), sts, None, length=per_interval)
      if not m.streams:
        return sts, None
      # (intervals, log_every, runs, ...) -> (runs, chunk, ...), as Cohort.chunk returns them
      ys = jax.tree.map(lambda y: jnp.moveaxis(y.reshape((-1,) + y.shape[2:]), 0, 1), ys)
      return sts, ys

    specs = tuple(c.model_specs for c in cs)
    runs = tuple(P("runs") for _ in cs)
    sharded = local if impl == "warp" else jax.shard_map(
        local, mesh=self.mesh, in_specs=(specs, runs, runs), out_specs=P("runs"), check_vma=False)

    def program(models, injects, sts):
      self.traces += 1
      return sharded(models, injects, sts)

    return jax.jit(program, donate_argnums=(2,))

  def chunk(self, states: list, inject=None) -> tuple[list, list]:
    """Advances every cohort by exp.chunk control steps. Returns (states, streams per cohort or Nones)."""
    injects = tuple(c.inject_array(None if inject is None else inject[i]) for i, c in enumerate(self.cohorts))
    sts, ys = self._program(tuple(c.model for c in self.cohorts), injects, tuple(states))
    return list(sts), (list(ys) if ys is not None else [None] * len(self.cohorts))
