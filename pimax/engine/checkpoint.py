"""Orbax checkpoints of an experiment's state: save, list, verify, restore.

A checkpoint is `program.Engine.to_checkpoint`'s plain arrays (no zero-size leaves: a whole
mjx.Data cannot be saved, so each run's physics is its chain's integration state; PRNG keys
as key data), one item per cohort. Saves are asynchronous; orbax writes into a temporary
directory and renames it when complete, so a killed process leaves only finished
checkpoints behind (and perhaps a temporary directory, which the next run's manager removes).

Verified: orbax checks no data on restore (its crc32c covers only the shard index; the zstd
codec has none), so each save records a BLAKE2b digest of every array's dtype, shape and bytes
in its step metadata (``custom_metadata``), and a restore recomputes it. A step that fails to
read or to match is damaged: `restore` says so in one line, moves it aside to
DIR/checkpoints.damaged/ (with ``set_aside``; a later save of that step would otherwise fail)
and falls back to the newest good step. A step saved before digests were recorded restores
"unverified", said once. With several processes, each holds only its shards: no digest then.
"""

from __future__ import annotations

import hashlib
import os
import pathlib
import shutil
import sys

import jax
import numpy as np
import orbax.checkpoint as ocp

from pimax import results
from pimax.engine import program, sharding
from pimax.engine.saved import SavedCohort

DIGEST = "pimax_blake2b"  # the step metadata's key for the digest of the saved arrays
DAMAGED = "checkpoints.damaged"  # where a damaged step is moved, beside checkpoints/


class NoCheckpoint(ValueError):
  pass


def manager(out: pathlib.Path, keep: int = 3, keep_period: int = 0) -> ocp.CheckpointManager:
  """keep: the newest checkpoints kept (0: all); keep_period: also keep every checkpoint whose
  step is a multiple of it (0: none), e.g. the branch points of an incremental study."""
  _quiet_orphaned_io()
  opts = ocp.CheckpointManagerOptions(max_to_keep=keep or None, keep_period=keep_period or None, create=True,
                                      enable_async_checkpointing=True, cleanup_tmp_directories=True)
  return ocp.CheckpointManager((pathlib.Path(out) / "checkpoints").absolute(), options=opts)


def save(mngr: ocp.CheckpointManager, step: int, engine: program.Engine, state: program.State) -> None:
  saved = engine.to_checkpoint(state)
  if not engine.sim.layout_bound(engine.plan) and jax.process_count() == 1:
    # The real runs, whole on every device, as NumPy: orbax's first save of replicated device
    # arrays took 9 s on 4 CPU devices (a copy program per array), of NumPy ones 0.1 s.
    saved = jax.device_get(saved)
  trees = {f"cohort_{i}": sv.to_tree() for i, sv in enumerate(saved)}
  meta = {DIGEST: digest(jax.device_get(trees))} if jax.process_count() == 1 else None
  mngr.save(step, args=ocp.args.StandardSave(trees), custom_metadata=meta)


def digest(tree) -> str:
  """BLAKE2b of a nested dict of arrays: every leaf's path, dtype, shape and bytes, in key order."""
  h = hashlib.blake2b(digest_size=16)

  def walk(node, path: str) -> None:
    if isinstance(node, dict):
      for k in sorted(node):
        walk(node[k], f"{path}/{k}")
      return
    a = np.ascontiguousarray(np.asarray(node))
    h.update(f"{path}|{a.dtype.str}|{a.shape}|".encode())
    h.update(a.tobytes())
  walk(tree, "")
  return h.hexdigest()


def steps(out: pathlib.Path) -> list[int]:
  """The finished checkpoints' steps, oldest first."""
  return results.checkpoint_steps(out)


class SaveFailed(ValueError):
  """A checkpoint could not be written (a full disk, say): one line, the directory as it was."""


def save_failed(out: pathlib.Path, e: BaseException) -> SaveFailed:
  """The one line for a failed save: why (the OSError's words where one is in the chain), the
  free space, and the last finished checkpoint, which a resume continues from."""
  import errno
  reason: str | None = None
  x: BaseException | None = e  # the exception, then its causes
  while x is not None and reason is None:
    if isinstance(x, OSError) and x.errno:
      reason = os.strerror(x.errno).lower()
    elif "RESOURCE_EXHAUSTED" in str(x):
      reason = os.strerror(errno.ENOSPC).lower()
    x = x.__cause__ or x.__context__
  if reason is None:
    reason = (str(e).strip().splitlines() or [type(e).__name__])[0][:160]
  where = pathlib.Path(out) / "checkpoints"
  free = f"; {shutil.disk_usage(where).free:,} bytes free there" if where.exists() else ""
  have = steps(out)
  last = f"its last finished checkpoint is step {have[-1]:,}" if have else "it holds no finished checkpoint yet"
  go_on = f"`pimax resume {out}` continues from it" if have else "rerunning the same `pimax run` starts it again"
  return SaveFailed(f"{where}: a checkpoint could not be written ({reason}{free}); {last}: once there is room, "
                    f"{go_on}")


class Damaged(Exception):
  """A step that could not be read, or whose arrays do not match the digest saved with them."""


def _leftovers(out: pathlib.Path) -> list[str]:
  d = pathlib.Path(out) / "checkpoints"
  return sorted(p.name for p in d.iterdir() if p.is_dir() and not p.name.isdigit()) if d.is_dir() else []


def _say(text: str) -> None:
  if sharding.is_writer():
    print(f"pimax: {text}", file=sys.stderr, flush=True)


def _read(out: pathlib.Path, step: int, template) -> dict:
  """Step ``step`` restored with ``template(meta)`` and checked against its digest; raises
  `Damaged` (with the reason) where it cannot be read or does not match."""
  root = (pathlib.Path(out) / "checkpoints").absolute()
  try:
    meta = dict(ocp.StandardCheckpointHandler().metadata(root / str(step) / "default"))
    with ocp.CheckpointManager(root) as mngr:
      restored = mngr.restore(step, args=ocp.args.StandardRestore(template(meta)))
      saved_digest = (mngr.metadata(step).custom_metadata or {}).get(DIGEST)
  except Exception as e:  # orbax and tensorstore raise many kinds for a missing or broken file
    _quiet_orphaned_io()
    first = str(e).strip().splitlines()[0] if str(e).strip() else ""
    raise Damaged(f"unreadable ({type(e).__name__}{': ' + first[:120] if first else ''})") from None
  if saved_digest is None:
    if jax.process_count() == 1:
      _say(f"note: {out}: checkpoint {step:,} was saved without a digest (before pimax recorded them): "
           f"restored unverified")
    return restored
  if digest(jax.device_get(restored)) != saved_digest:
    raise Damaged("its arrays do not match the digest saved with them")
  return restored


def _quiet_orphaned_io() -> None:
  """After a failed save or restore (a full disk, a damaged file), orbax's event loop is closed
  while TensorStore still completes the other writes or reads: each then reports through
  sys.unraisablehook, a traceback apiece ('Event loop is closed', or the error of an orbax read
  coroutine that nobody awaits any more). Those (and only those) are dropped in this process; the
  failure itself is said in one line."""
  default = sys.unraisablehook
  if getattr(default, "pimax_quiet", False):
    return

  def hook(u) -> None:
    if isinstance(u.exc_value, RuntimeError) and str(u.exc_value) == "Event loop is closed":
      return
    code = getattr(u.object, "cr_code", None)  # an orbax coroutine left behind by the failed operation
    if code is not None and f"{os.sep}orbax{os.sep}" in code.co_filename:
      return
    default(u)
  hook.pimax_quiet = True  # type: ignore[attr-defined]
  sys.unraisablehook = hook


def set_aside(out: pathlib.Path, step: int) -> pathlib.Path:
  """Moves a damaged step out of checkpoints/ (to DIR/checkpoints.damaged/STEP[.n])."""
  where = pathlib.Path(out) / DAMAGED
  where.mkdir(exist_ok=True)
  dest, n = where / str(step), 1
  while dest.exists():
    dest, n = where / f"{step}.{n}", n + 1
  shutil.move(str(pathlib.Path(out) / "checkpoints" / str(step)), dest)
  return dest


def _newest_good(out: pathlib.Path, step: int | None, template, move: bool) -> tuple[int, dict]:
  """(step, restored tree) of ``step``, or of the newest step that reads and verifies, saying in
  one line each of what it passes over; ``move``: damaged steps are set aside."""
  have = steps(out)
  for name in _leftovers(out):
    _say(f"{out}/checkpoints/{name}: an unfinished save (its process was stopped while writing it); passed over")
  if not have:
    raise NoCheckpoint(f"{out}: no finished checkpoint yet")
  if step is not None and step not in have:
    raise NoCheckpoint(f"{out}: no checkpoint at step {step}; have {have}")
  for s in ([step] if step is not None else reversed(have)):
    try:
      return s, _read(out, s, template)
    except Damaged as e:
      aside = f"; moved to {set_aside(out, s).relative_to(out)}" if move and sharding.is_writer() else ""
      _say(f"{out}: checkpoint {s:,} is damaged, {e}{aside}")
  if step is not None:
    raise NoCheckpoint(f"{out}: checkpoint {step:,} is damaged (see above)")
  raise NoCheckpoint(f"{out}: no good checkpoint left ({len(have)} damaged); rerun the `pimax run` command in a "
                     f"fresh --out to start again")


def restore(out: pathlib.Path, engine: program.Engine, step: int | None = None) -> tuple[int, tuple]:
  """(step, per cohort the saved arrays as global arrays, for `Engine.from_checkpoint`): the
  newest good step (or ``step``), damaged newer ones set aside (the caller holds the lock)."""
  def template(meta: dict) -> dict:
    if engine.sim.layout_bound(engine.plan):
      trees = {f"cohort_{i}": t.to_tree() for i, t in enumerate(program.abstract_saveable(engine))}
    else:  # the real runs (or every padded run, from before), whole on every device: `from_checkpoint` pads
      rep = jax.sharding.NamedSharding(engine.mesh, jax.sharding.PartitionSpec())
      trees = jax.tree.map(lambda m: jax.ShapeDtypeStruct(m.shape, m.dtype, sharding=rep), meta)
    if "j_log" not in meta.get("cohort_0", {}):
      for tree in trees.values():  # written before J was logged: restored without it (`SavedCohort.from_tree`)
        tree.pop("j_log", None)
    return trees
  step, restored = _newest_good(out, step, template, move=True)
  return step, tuple(SavedCohort.from_tree(restored[f"cohort_{i}"]) for i in range(len(engine.plan.cohorts)))


def restore_host(out: pathlib.Path, step: int | None = None) -> tuple[int, list[SavedCohort]]:
  """(step, per cohort its `SavedCohort` as NumPy), with no engine: for branching, the optimum
  and tests. Reads another run's directory: a damaged step is passed over, not moved."""
  one = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
  template = lambda meta: jax.tree.map(lambda m: jax.ShapeDtypeStruct(m.shape, m.dtype, sharding=one), meta)
  step, restored = _newest_good(out, step, template, move=False)
  keys = sorted(restored, key=lambda k: int(k.split("_")[1]))
  return step, [SavedCohort.from_tree(jax.tree.map(np.array, restored[k])) for k in keys]
