"""Orbax checkpoints of an experiment's state: save, list, restore.

A checkpoint is `program.Engine.to_checkpoint`'s plain arrays (no zero-size leaves: a whole
mjx.Data cannot be saved, so each run's physics is its chain's integration state; PRNG keys
as key data), one item per cohort. Saves are asynchronous; orbax writes into a temporary
directory and renames it when complete, so a killed process leaves only finished
checkpoints behind.
"""

from __future__ import annotations

import pathlib

import jax
import orbax.checkpoint as ocp

from pimax import results
from pimax.engine import program
from pimax.engine.saved import SavedCohort


class NoCheckpoint(ValueError):
  pass


def manager(out: pathlib.Path, keep: int = 3, keep_period: int = 0) -> ocp.CheckpointManager:
  """keep: the newest checkpoints kept (0: all); keep_period: also keep every checkpoint whose
  step is a multiple of it (0: none), e.g. the branch points of an incremental study."""
  opts = ocp.CheckpointManagerOptions(max_to_keep=keep or None, keep_period=keep_period or None, create=True,
                                      enable_async_checkpointing=True)
  return ocp.CheckpointManager((pathlib.Path(out) / "checkpoints").absolute(), options=opts)


def save(mngr: ocp.CheckpointManager, step: int, engine: program.Engine, state: program.State) -> None:
  saved = engine.to_checkpoint(state)
  if not engine.sim.layout_bound(engine.plan) and jax.process_count() == 1:
    # The real runs, whole on every device, as NumPy: orbax's first save of replicated device
    # arrays took 9 s on 4 CPU devices (a copy program per array), of NumPy ones 0.1 s.
    saved = jax.device_get(saved)
  mngr.save(step, args=ocp.args.StandardSave({f"cohort_{i}": sv.to_tree() for i, sv in enumerate(saved)}))


def steps(out: pathlib.Path) -> list[int]:
  """The finished checkpoints' steps, oldest first."""
  return results.checkpoint_steps(out)


def _step(out: pathlib.Path, step: int | None) -> int:
  """The finished checkpoint to read: ``step``, or the latest."""
  have = steps(out)
  if not have:
    raise NoCheckpoint(f"{out}: no finished checkpoint yet")
  if step is None:
    return have[-1]
  if step not in have:
    raise NoCheckpoint(f"{out}: no checkpoint at step {step}; have {have}")
  return step


def restore(out: pathlib.Path, engine: program.Engine, step: int | None = None) -> tuple[int, tuple]:
  """(step, per cohort the saved arrays as global arrays, for `Engine.from_checkpoint`). Default
  step: the latest."""
  step = _step(out, step)
  path = (pathlib.Path(out) / "checkpoints" / str(step) / "default").absolute()
  meta = dict(ocp.StandardCheckpointHandler().metadata(path))
  if engine.sim.layout_bound(engine.plan):
    template = program.abstract_saveable(engine)
    trees = {f"cohort_{i}": t.to_tree() for i, t in enumerate(template)}
  else:  # the real runs (or every padded run, from before), whole on every device: `from_checkpoint` pads
    rep = jax.sharding.NamedSharding(engine.mesh, jax.sharding.PartitionSpec())
    trees = jax.tree.map(lambda m: jax.ShapeDtypeStruct(m.shape, m.dtype, sharding=rep), meta)
  if "j_log" not in meta.get("cohort_0", {}):
    for tree in trees.values():  # written before J was logged: restored without it (`SavedCohort.from_tree`)
      tree.pop("j_log", None)
  with ocp.CheckpointManager((pathlib.Path(out) / "checkpoints").absolute()) as mngr:
    restored = mngr.restore(step, args=ocp.args.StandardRestore(trees))
  return step, tuple(SavedCohort.from_tree(restored[f"cohort_{i}"]) for i in range(len(engine.plan.cohorts)))


def restore_host(out: pathlib.Path, step: int | None = None) -> tuple[int, list[SavedCohort]]:
  """(step, per cohort its `SavedCohort` as NumPy), with no engine: for branching and tests."""
  step = _step(out, step)
  import jax
  import numpy as np
  one = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
  path = (pathlib.Path(out) / "checkpoints" / str(step) / "default").absolute()
  meta = ocp.StandardCheckpointHandler().metadata(path)
  template = jax.tree.map(lambda m: jax.ShapeDtypeStruct(m.shape, m.dtype, sharding=one), dict(meta))
  with ocp.CheckpointManager((pathlib.Path(out) / "checkpoints").absolute()) as mngr:
    restored = mngr.restore(step, args=ocp.args.StandardRestore(template))
  keys = sorted(restored, key=lambda k: int(k.split("_")[1]))
  return step, [SavedCohort.from_tree(jax.tree.map(np.array, restored[k])) for k in keys]
