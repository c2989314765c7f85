"""`pimax slim`: what a results directory keeps for committing or sharing."""

from __future__ import annotations

import json
import pathlib

import numpy as np

from pimax.results.files import atomic, atomic_text, read_config
from pimax.results.write import _savez


def _cut(f: pathlib.Path, cuts: dict, drop=()) -> None:
  """Rewrites the .npz ``f`` (atomically, once) with each key of ``cuts`` it holds cut to that
  key's index and without ``drop``."""
  with np.load(f) as z:
    arrays = {k: z[k] for k in z.files if k not in drop}
  for k, index in cuts.items():
    if k in arrays:
      arrays[k] = arrays[k][index]
  atomic(f, lambda path: _savez(path, arrays))


def slim(d: pathlib.Path, keep_runs: int = 2, keep_steps: int = 6000, trajectories: int | None = None,
         summary_only: bool = False, model: bool = True) -> dict:
  """Keeps what a results directory's figures, report and animation are drawn from, for
  committing or sharing: drops the checkpoints (here and in analysis/) and trims the analysis
  run's per-step streams to its first ``keep_runs`` runs and ``keep_steps`` steps per cohort.
  With ``trajectories``, each cohort, and the analysis run's, keeps the centre-robot paths
  (traj_head, traj_tail) of its first that many runs only (the trajectories figure draws the
  run's first; no figure draws the analysis run's); with ``summary_only``,
  the cohort arrays go too (summary.csv and config.json stay: enough for tables, the findings
  that use summary columns, and `benchmarks/fidelity.py`); without ``model``, each controller's
  learned transition model `delta` (S x A x S, the largest table; no figure, report or
  animation reads it) goes, here and in analysis/. Writes slim.json saying exactly what went. The
  directory can no longer be resumed or branched from."""
  import shutil
  d = pathlib.Path(d)
  read_config(d)
  removed, trimmed = [], []
  for ck in (d / "checkpoints", d / "analysis" / "checkpoints"):
    if ck.is_dir():
      shutil.rmtree(ck)
      removed.append(str(ck.relative_to(d)))
  drop = () if model else ("delta",)
  dropped = lambda f: [f"{f.relative_to(d)}: delta (the learned transition model) dropped"] if drop else []
  streams = dict.fromkeys(("sensors", "actions", "positions"), np.s_[:keep_runs, :keep_steps])
  paths = dict.fromkeys(("traj_head", "traj_tail"), np.s_[:trajectories]) if trajectories is not None else {}
  for f in sorted((d / "analysis").glob("cohort_*.npz")):
    _cut(f, streams | paths, drop)  # the analysis run's paths too: no figure draws them
    trimmed.append(f"{f.relative_to(d)}: sensors, actions, positions of the first {keep_runs} runs, "
                   f"first {keep_steps} steps")
    if paths:
      trimmed.append(f"{f.relative_to(d)}: traj_head, traj_tail of the first {trajectories} run(s) only")
    trimmed += dropped(f)
  for f in sorted(d.glob("cohort_*.npz")):
    if summary_only:
      f.unlink()
      removed.append(f.name)
    elif trajectories is not None or drop:
      _cut(f, paths, drop)
      if trajectories is not None:
        trimmed.append(f"{f.name}: traj_head, traj_tail of the first {trajectories} run(s) only")
      trimmed += dropped(f)
  if (d / "slim.json").exists():  # slimmed before: what went then is still gone
    before = json.loads((d / "slim.json").read_text())
    removed = list(dict.fromkeys(before.get("removed", []) + removed))
    trimmed = list(dict.fromkeys(before.get("trimmed", []) + trimmed))
  info = dict(removed=removed, trimmed=trimmed,
              note="what is listed was removed or cut; every other file is as the run wrote it")
  atomic_text(d / "slim.json", json.dumps(info, indent=2))
  return info
