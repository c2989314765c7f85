"""`SavedCohort`: one cohort's whole state as plain arrays, what a checkpoint holds and what the
results and a branch are made from (`program.Engine.to_saveable` / `from_saveable`).

On disk (orbax) each cohort stays the tree it has always been — a dict of these fields, the
learner a dict of its own (`to_tree` / `from_tree`) — so a checkpoint written before this type
existed restores (tests/test_engine.py, a committed one); one written before `j_log` restores
with J NaN up to its step.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax

from pimax.core import rule


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SavedCohort:
  """Every run of one cohort (real runs first, then its padding copies), leading axis runs."""

  learner: rule.LearnerState  # each field (runs, C, ...)
  s: Any  # (runs, C) int32 current sensor state of each controller
  pi_log: Any  # (runs, logs, C) float32 intrinsic PI
  j_log: Any  # (runs, logs, C) float32 J, the PI at the model chain's stationary distribution
  key: Any  # (runs, 2) uint32 PRNG key data
  t: Any  # (runs,) int32 control steps done
  failed_at: Any  # (runs,) int32 step of the first blow-up, -1 if none
  cov_counts: Any  # (runs, G*G) int32
  cov_log: Any  # (runs, logs) float32
  win_counts: Any  # (runs, G*G) int32
  win_log: Any  # (runs, windows) float32
  traj_head: Any  # (runs, head, 2) float32
  traj_tail: Any  # (runs, tail, 2) float32
  record: Any  # (runs, record, 2 r) uint8 record_bins-bin wheel sensors
  physics: Any  # (runs, n) each run's chain state (MuJoCo C: uint32 word pairs of float64; MJX: float32)

  def to_tree(self) -> dict:
    """The orbax tree: a dict of the fields, the learner a dict of its fields."""
    out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
    out["learner"] = {f.name: getattr(self.learner, f.name) for f in dataclasses.fields(rule.LearnerState)}
    return out

  @classmethod
  def from_tree(cls, tree: dict) -> SavedCohort:
    """A checkpoint written before `j_log` existed has none: NaN there (J was not logged)."""
    tree = dict(tree)
    if "j_log" not in tree:
      tree["j_log"] = tree["pi_log"] * float("nan")  # NumPy or JAX alike, the same shape (and sharding)
    return cls(**{**tree, "learner": rule.LearnerState(**tree["learner"])})

  def runs(self, n: int) -> SavedCohort:
    """The first n runs (the real ones of a padded cohort)."""
    return jax.tree.map(lambda x: x[:n], self)
