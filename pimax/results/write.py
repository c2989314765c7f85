"""summary.csv and cohort_<i>.npz: the one writer of a run's results."""

from __future__ import annotations

import csv
import dataclasses
import pathlib

import numpy as np

from pimax import config as cfg
from pimax.results.files import atomic


def _row_values(exp: cfg.Experiment, run: cfg.Run) -> dict:
  out = {f"physics.{k}": v for k, v in run.physics}
  swept = exp.learning_axes()
  out.update({k: v for k, v in run.values().items() if k in swept})
  return out


def write(out: pathlib.Path, exp: cfg.Experiment, cohorts, saved: list, finals: list, streams: list,
          seeded: dict | None = None, writer: bool = True) -> list[dict]:
  """summary.csv and cohort_<i>.npz from the final state: per cohort (`CohortInfo`), host
  arrays of its real runs (`saved`: the engine's `SavedCohort`s, or anything with their fields;
  `finals`: recorded PI plug-in, Miller–Madow and their nulls, each cohort's `engine.finals.Finals`
  or the like; `streams`: the analysis streams or None); ``seeded``: per cohort index the
  seeded policies of a combined-from-split branch (`write_seed`'s dict). Each
  estimator's null is its own: recorded_pi_null (plug-in) beside recorded_pi, and
  recorded_pi_mm_null (Miller–Madow) beside recorded_pi_mm.
  Returns the summary rows; ``writer`` false (a process other than the first) writes nothing.

  npz keys (r runs of the cohort, C controllers, L = steps/log_every):
    run_index (r,), seed (r,), log_step (L,), intrinsic_pi (r, L, C), pi_at_stationary (r, L, C)
    [J: the PI at the model chain's stationary distribution, docs/method.md §7], coverage_entropy (r, L),
    windowed_coverage (r, steps/coverage_window), traj_head (r, n, 2), traj_tail (r, n, 2)
    [centre robot, NaN where not reached], recorded_pi, recorded_pi_mm (r, robots),
    recorded_pi_null, recorded_pi_mm_null (r, robots, null_shifts), coverage_counts (r, G*G), alpha (r, C, S, A),
    p (r, C, S), delta (r, C, S, A, S), n (r, C), n_sa (r, C, S, A), failed_at (r,);
    with metrics.streams: sensors (r, steps, 2 robots), actions (r, steps, C) and
    positions (r, steps, robots, 2) [every robot, metres].
  """
  out = pathlib.Path(out)
  seeded = seeded or {}
  rows = []
  for c, arr, fin, ys in zip(cohorts, saved, finals, streams, strict=False):
    i = c.index
    plug, mm, null, mm_null = (np.array(x, dtype=np.float64) for x in (fin.plug, fin.mm, fin.null, fin.mm_null))
    failed = arr.failed_at >= 0
    for x in (plug, mm, null, mm_null):
      x[failed] = np.nan
    arrays = dict(
        run_index=np.array([r.index for r in c.runs]), seed=np.array([r.seed for r in c.runs]),
        log_step=np.arange(1, arr.pi_log.shape[1] + 1) * exp.metrics.log_every,
        intrinsic_pi=arr.pi_log, pi_at_stationary=arr.j_log, coverage_entropy=arr.cov_log,
        windowed_coverage=arr.win_log, traj_head=arr.traj_head, traj_tail=arr.traj_tail, recorded_pi=plug,
        recorded_pi_mm=mm, recorded_pi_null=null, recorded_pi_mm_null=mm_null,
        coverage_counts=arr.cov_counts, failed_at=arr.failed_at,
        **{f.name: getattr(arr.learner, f.name) for f in dataclasses.fields(arr.learner)})
    if ys is not None:
      arrays.update(sensors=ys.sensors, actions=ys.actions, positions=ys.positions)
    if writer:
      atomic(out / f"cohort_{i}.npz", lambda path, arrays=arrays: _savez(path, arrays))
    rows += [_row(exp, c, j, run, arr, plug, mm, null, mm_null, failed[j], seeded.get(i))
             for j, run in enumerate(c.runs)]
  if writer:
    keys = list(dict.fromkeys(k for r in rows for k in r))

    def summary(path):
      with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(sorted(rows, key=lambda r: r["run"]))
    atomic(out / "summary.csv", summary)  # last: a directory with summary.csv is complete
  return rows


def _row(exp: cfg.Experiment, c, j: int, run: cfg.Run, arr, plug, mm, null, mm_null, failed: bool,
         seeded: dict | None) -> dict:
  """Run j of cohort c's summary row from its cohort's arrays (``seeded``: its cohort's seeded
  policies, for a combined-from-split branch)."""
  pi, win = arr.pi_log[j], arr.win_log[j]
  # (shifts,): the mean over robots of each shift's null
  nulls, mm_nulls = (x[j].astype(np.float64).mean(0) if x.shape[-1] else np.full(1, np.nan) for x in (null, mm_null))
  sd = lambda x: float(np.std(x, ddof=1)) if len(x) > 1 else float("nan")
  row = dict(run=run.index, cohort=c.index, label=c.label, robots=run.robots, control=run.control, bins=run.bins,
             seed=run.seed, **_row_values(exp, run),
             status="failed" if failed else "ok", failed_at=int(arr.failed_at[j]) if failed else "",
             intrinsic_pi_final=float(np.nanmean(pi[-1])) if not failed else float("nan"),
             intrinsic_pi_bound=c.bound,
             pi_at_stationary_final=float(np.nanmean(arr.j_log[j][-1])) if not failed else float("nan"),
             recorded_pi=float(plug[j].mean()), recorded_pi_mm=float(mm[j].mean()),
             recorded_pi_null=float(np.mean(nulls)), recorded_pi_null_sd=sd(nulls),
             recorded_pi_mm_null=float(np.mean(mm_nulls)), recorded_pi_mm_null_sd=sd(mm_nulls),
             coverage_entropy_final=float(arr.cov_log[j][-1]),
             windowed_coverage_mean=float(np.nanmean(win)) if np.any(np.isfinite(win)) else float("nan"))
  if seeded is not None:  # combined-from-split: how far the policy moved, PI before
    row["l2_from_seed"] = float(np.mean(np.linalg.norm(
        (arr.learner.alpha[j] - seeded["alpha"][j]).reshape(c.n_ctrl, -1), axis=1)))
    row["intrinsic_pi_seed"] = float(np.mean(seeded["intrinsic_pi"][j]))
  return row


def _savez(path: pathlib.Path, arrays: dict) -> None:
  with open(path, "wb") as f:  # a file object: numpy appends no ".npz" to the name
    np.savez_compressed(f, **arrays)
