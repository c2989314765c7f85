"""The results layer: one writer and one reader of a results directory. A leaf: it writes and
reads files, imports neither the engine nor the report, and computes only what the summary
rows are made of; whoever else computes a value passes it in.

  config.json     schema version, the fully resolved experiment, every physics point in full
                  (each ChainParams field, with the wheel lag and slip it makes), the
                  fingerprint of each chain model, the layout, the cohorts (each one's static
                  shape and runs), the simulator and why, the parent of a branch, versions
  checkpoints/    orbax checkpoints (`pimax.engine.checkpoint`)
  timing.json     wall time, steps and compilation per segment (the run, each resume), the
                  simulator, threads and the machine
  summary.csv     one row per run
  cohort_<i>.npz  time series and final learners of cohort i (keys in `write`)
  seed.npz        the seeded policies of a combined-from-split branch (kept across a resume)
  intrinsic_pi.png

`load(dir)` returns a typed `Results` (the Experiment, the layout and physics, the cohorts as
config.json recorded them, the summary rows with numbers as numbers, every cohort's arrays)
for resume, analyze, branch and report. Reading a results directory imports neither JAX nor
MuJoCo.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import pathlib

import numpy as np

from pimax import config as cfg

SUMMARY = ("run", "cohort", "label", "robots", "control", "bins", "seed")
METRICS = ("status", "failed_at", "intrinsic_pi_final", "intrinsic_pi_bound", "recorded_pi", "recorded_pi_mm",
           "recorded_pi_null", "recorded_pi_null_sd", "recorded_pi_mm_null", "recorded_pi_mm_null_sd",
           "coverage_entropy_final", "windowed_coverage_mean")


# Keys an older pimax wrote that no longer change a run: read and ignored.
RETIRED = ("warp_graph",)  # MJX-Warp's substeps in one call, now always


class NotResults(ValueError):
  """A directory that is not (or not yet, or no longer) a readable results directory."""


@dataclasses.dataclass(frozen=True)
class CohortInfo:
  """One cohort as config.json records it: its static shape and its runs."""

  index: int
  robots: int
  control: str
  bins: int
  runs: tuple  # config.Run, in run order

  @property
  def label(self) -> str:
    return cfg.label(self.robots, self.control, self.bins)

  @property
  def n_ctrl(self) -> int:
    return cfg.controllers(self.robots, self.control)

  @property
  def n_states(self) -> int:
    return cfg.sensor_states(self.control, self.bins)

  @property
  def bound(self) -> float:
    """The intrinsic-PI bound of one controller: log2 S."""
    return math.log2(self.n_states)

  @property
  def size(self) -> int:
    return len(self.runs)


def cohorts_of(exp: cfg.Experiment, meta: dict) -> tuple:
  """The cohorts config.json recorded ("cohorts"); a directory written before that record
  existed groups its runs as every pimax has: by (robots, control, bins) in run order."""
  runs = exp.runs()
  if "cohorts" in meta:
    return tuple(CohortInfo(index=c["index"], robots=c["robots"], control=c["control"], bins=c["bins"],
                            runs=tuple(runs[i] for i in c["runs"])) for c in meta["cohorts"])
  return tuple(CohortInfo(index=i, robots=k[0], control=k[1], bins=k[2], runs=v)
               for i, (k, v) in enumerate(exp.cohorts().items()))


# ------------------------------------------------------------------------------ config.json


def write_config(out: pathlib.Path, data: dict) -> None:
  out = pathlib.Path(out)
  out.mkdir(parents=True, exist_ok=True)
  (out / "config.json").write_text(cfg.dumps(data))


def checkpoint_steps(out: pathlib.Path) -> list[int]:
  """The steps of DIR's finished checkpoints, oldest first (plain Python: asked before JAX is
  imported, by the command line and the Ctrl-C handler, and by `engine.checkpoint`)."""
  d = pathlib.Path(out) / "checkpoints"
  return sorted(int(p.name) for p in d.iterdir() if p.is_dir() and p.name.isdigit()) if d.is_dir() else []


def read_config(d: pathlib.Path) -> tuple[cfg.Experiment, dict]:
  """(the typed experiment, the whole config.json) of a results directory."""
  d = pathlib.Path(d)
  f = d / "config.json"
  if not d.exists():
    raise NotResults(f"{d}: no such directory, not a results directory")
  if not d.is_dir():
    raise NotResults(f"{d}: a file, not a results directory")
  if not f.is_file():
    raise NotResults(f"{d}: no config.json, not a results directory")
  try:
    meta = json.loads(f.read_text())
  except json.JSONDecodeError as e:
    raise NotResults(f"{f}: not valid JSON ({e})")
  version = meta.get("schema_version")
  if version != cfg.SCHEMA_VERSION:
    raise NotResults(f"{d}: config.json schema version {version or 1}, this pimax reads "
                     f"{cfg.SCHEMA_VERSION}; it was written by another pimax (with other physics "
                     f"defaults), so it is not reinterpreted: rerun it with this one")
  data = {k: v for k, v in meta["experiment"].items() if k not in RETIRED}
  data.setdefault("simulator", "mjx")  # written before the simulator was a choice: every such run was MJX
  try:
    exp = cfg.from_dict(data)
  except cfg.ConfigError as e:
    raise NotResults(f"{f}: {e}")
  return exp, meta


def write_timing(out: pathlib.Path, segment: dict) -> None:
  """timing.json: one record per segment of the run (the run, each resume, an analysis):
  wall time, steps, compilation, simulator, threads, the machine. A segment is rewritten as it
  goes (at every checkpoint), so a killed run keeps what it had timed."""
  path = pathlib.Path(out) / "timing.json"
  segments = json.loads(path.read_text())["segments"] if path.is_file() else []
  segments = [s for s in segments if s.get("began") != segment["began"]] + [segment]
  path.write_text(json.dumps(dict(wall_s=sum(s["wall_s"] for s in segments), segments=segments), indent=2))


def read_timing(d: pathlib.Path) -> dict | None:
  path = pathlib.Path(d) / "timing.json"
  return json.loads(path.read_text()) if path.is_file() else None


def write_seed(out: pathlib.Path, seeded: dict) -> None:
  """seed.npz: per cohort index, the seeded policies (runs, C, S, A) and their intrinsic PI
  (runs, C) of a combined-from-split branch, for its L2 distance at the end (a resume reads it
  back: the parent's checkpoint may be gone by then)."""
  out = pathlib.Path(out)
  out.mkdir(parents=True, exist_ok=True)
  np.savez_compressed(out / "seed.npz", **{f"{k}_{i}": v for i, d in seeded.items() for k, v in d.items()})


def read_seed(d: pathlib.Path) -> dict:
  """seed.npz as written by `write_seed` ({} where there is none)."""
  f = pathlib.Path(d) / "seed.npz"
  if not f.is_file():
    return {}
  out: dict = {}
  with np.load(f) as z:
    for name in z.files:
      key, i = name.rsplit("_", 1)
      out.setdefault(int(i), {})[key] = z[name]
  return out


# ------------------------------------------------------------------------------ writing


def _row_values(exp: cfg.Experiment, run: cfg.Run) -> dict:
  out = {f"physics.{k}": v for k, v in run.physics}
  swept = exp.learning_axes()
  out.update({k: v for k, v in run.values().items() if k in swept})
  return out


def write(out: pathlib.Path, exp: cfg.Experiment, cohorts, saved: list[dict], finals: list, streams: list,
          seeded: dict | None = None, writer: bool = True) -> list[dict]:
  """summary.csv and cohort_<i>.npz from the final state: per cohort (`CohortInfo`), host
  arrays of its real runs (`saved`: the engine's saveable dicts; `finals`: recorded PI
  plug-in, Miller–Madow and null; `streams`: the analysis streams or None); ``seeded``: per
  cohort index the seeded policies of a combined-from-split branch (`write_seed`'s dict). Each
  estimator's null is its own: recorded_pi_null (plug-in) beside recorded_pi, and
  recorded_pi_mm_null (Miller–Madow) beside recorded_pi_mm.
  Returns the summary rows; ``writer`` false (a process other than the first) writes nothing.

  npz keys (r runs of the cohort, C controllers, L = steps/log_every):
    run_index (r,), seed (r,), log_step (L,), intrinsic_pi (r, L, C), coverage_entropy (r, L),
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
  for c, a, fin, ys in zip(cohorts, saved, finals, streams):
    i = c.index
    plug, mm, null, mm_null = (np.array(x, dtype=np.float32) for x in fin)
    failed = a["failed_at"] >= 0
    for x in (plug, mm, null, mm_null):
      x[failed] = np.nan
    arrays = dict(
        run_index=np.array([r.index for r in c.runs]), seed=np.array([r.seed for r in c.runs]),
        log_step=np.arange(1, a["pi_log"].shape[1] + 1) * exp.metrics.log_every,
        intrinsic_pi=a["pi_log"], coverage_entropy=a["cov_log"], windowed_coverage=a["win_log"],
        traj_head=a["traj_head"], traj_tail=a["traj_tail"], recorded_pi=plug, recorded_pi_mm=mm,
        recorded_pi_null=null, recorded_pi_mm_null=mm_null,
        coverage_counts=a["cov_counts"], failed_at=a["failed_at"], **a["learner"])
    if ys is not None:
      arrays.update(sensors=ys[0], actions=ys[1], positions=ys[2])
    if writer:
      _atomic(out / f"cohort_{i}.npz", lambda path, arrays=arrays: _savez(path, arrays))
    for j, run in enumerate(c.runs):
      pi, win = a["pi_log"][j], a["win_log"][j]
      # (shifts,): the mean over robots of each shift's null
      nulls, mm_nulls = (x[j].astype(np.float64).mean(0) if x.shape[-1] else np.full(1, np.nan) for x in (null, mm_null))
      row = dict(run=run.index, cohort=i, label=c.label, robots=run.robots, control=run.control, bins=run.bins,
                 seed=run.seed, **_row_values(exp, run),
                 status="failed" if failed[j] else "ok", failed_at=int(a["failed_at"][j]) if failed[j] else "",
                 intrinsic_pi_final=float(np.nanmean(pi[-1])) if not failed[j] else float("nan"),
                 intrinsic_pi_bound=c.bound,
                 recorded_pi=float(plug[j].mean()), recorded_pi_mm=float(mm[j].mean()),
                 recorded_pi_null=float(np.mean(nulls)),
                 recorded_pi_null_sd=float(np.std(nulls, ddof=1)) if len(nulls) > 1 else float("nan"),
                 recorded_pi_mm_null=float(np.mean(mm_nulls)),
                 recorded_pi_mm_null_sd=float(np.std(mm_nulls, ddof=1)) if len(mm_nulls) > 1 else float("nan"),
                 coverage_entropy_final=float(a["cov_log"][j][-1]),
                 windowed_coverage_mean=float(np.nanmean(win)) if np.any(np.isfinite(win)) else float("nan"))
      if i in seeded:  # combined-from-split: how far the policy moved, PI before
        row["l2_from_seed"] = float(np.mean(np.linalg.norm(
            (a["learner"]["alpha"][j] - seeded[i]["alpha"][j]).reshape(c.n_ctrl, -1), axis=1)))
        row["intrinsic_pi_seed"] = float(np.mean(seeded[i]["intrinsic_pi"][j]))
      rows.append(row)
  if writer:
    keys = list(dict.fromkeys(k for r in rows for k in r))

    def summary(path):
      with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(sorted(rows, key=lambda r: r["run"]))
    _atomic(out / "summary.csv", summary)  # last: a directory with summary.csv is complete
  return rows


def _savez(path: pathlib.Path, arrays: dict) -> None:
  with open(path, "wb") as f:  # a file object: numpy appends no ".npz" to the name
    np.savez_compressed(f, **arrays)


def _atomic(path: pathlib.Path, write) -> None:
  """``write(tmp)`` then rename onto ``path``: a file is whole or absent, never half written."""
  tmp = path.with_name(f".{path.name}.part")
  write(tmp)
  os.replace(tmp, path)


# ------------------------------------------------------------------------------ reading


@dataclasses.dataclass(frozen=True)
class CohortResult:
  index: int
  spec: CohortInfo
  rows: tuple  # summary rows of its runs
  path: pathlib.Path

  @property
  def label(self) -> str:
    return self.spec.label

  def arrays(self) -> dict:
    if not self.path.is_file():
      raise NotResults(f"{self.path}: missing (the run has not finished: `pimax resume` it)")
    with np.load(self.path) as z:
      return {k: z[k] for k in z.files}


@dataclasses.dataclass(frozen=True)
class Results:
  dir: pathlib.Path
  exp: cfg.Experiment
  meta: dict  # the whole config.json
  rows: tuple  # summary rows, numbers as numbers
  cohorts: tuple  # CohortResult per cohort, in plan order

  @property
  def layout(self) -> dict:
    return self.meta["layout"]

  @property
  def simulator(self) -> str:
    """The physics engine the runs stepped on ("mujoco" or "mjx"; "mjx" before it was a choice)."""
    return self.meta["layout"].get("simulator", "mjx")

  @property
  def branch_step(self) -> int:
    """The parent's step a branch started from (0 for a run from scratch)."""
    return branch_step(self.meta)

  @property
  def control_dt(self) -> float:
    """Seconds of simulated time per control step."""
    p = self.meta["physics"][0]
    return p["timestep"] * p["substeps"]

  @property
  def swept(self) -> dict:
    """The sweep axes by dotted key (physics.*, learning.*, sensor_noise)."""
    return self.exp.sweep_axes()

  @property
  def timing(self) -> dict | None:
    return read_timing(self.dir)

  def cohort(self, robots: int, control: str, bins: int) -> CohortResult | None:
    for c in self.cohorts:
      if (c.spec.robots, c.spec.control, c.spec.bins) == (robots, control, bins):
        return c
    return None

  def analysis(self) -> "Results | None":
    d = self.dir / "analysis"
    return load(d) if (d / "summary.csv").is_file() else None


def _typed(value: str):
  if value == "":
    return None
  for t in (int, float):
    try:
      return t(value)
    except ValueError:
      pass
  return value


def load(d: pathlib.Path, arrays: bool = True) -> Results:
  """A results directory as typed values; with arrays=False it need not be finished."""
  d = pathlib.Path(d)
  exp, meta = read_config(d)
  rows: list = []
  if (d / "summary.csv").is_file():
    with open(d / "summary.csv") as f:
      rows = [{k: _typed(v) for k, v in r.items()} for r in csv.DictReader(f)]
  elif arrays:
    raise NotResults(f"{d}: no summary.csv (the run has not finished: `pimax resume {d}`)")
  cohorts = tuple(CohortResult(c.index, c, tuple(r for r in rows if r["cohort"] == c.index), d / f"cohort_{c.index}.npz")
                  for c in cohorts_of(exp, meta))
  return Results(dir=d, exp=exp, meta=meta, rows=tuple(rows), cohorts=cohorts)


# what may differ between directories that `join` makes one experiment of: the configurations each
# ran, its name, and how it was chunked and checkpointed (none of which changes a run's numbers)
JOINABLE = ("name", "robots", "control", "bins", "chunk", "checkpoint_every", "keep_checkpoints", "keep_period")


def join(first: Results, *others: Results) -> Results:
  """One experiment of directories that ran parts of it apart (a sweep's chain lengths on two
  machines, say): every configuration of each, their rows and cohorts, in the order the whole
  experiment would list them. They must agree on everything but `JOINABLE` (seeds, steps,
  physics points by value, learning, metrics, simulator) and hold no configuration twice; the
  result lives at ``first.dir`` (its config.json, timing and analysis run)."""
  parts = (first,) + others
  fixed = lambda r: {k: v for k, v in r.exp.to_dict().items() if k not in JOINABLE + ("physics",)}
  base = fixed(first)
  for o in others:
    here = fixed(o)
    diff = sorted(k for k in base.keys() | here.keys() if base.get(k) != here.get(k))
    if dict(first.exp.physics) != dict(o.exp.physics):
      diff.append("physics")
    if o.simulator != first.simulator:
      diff.append(f"the simulator that ran ({first.simulator} vs {o.simulator})")
    if diff:
      raise NotResults(f"{o.dir} cannot join {first.dir}: they differ in {', '.join(diff)}; only "
                       f"{', '.join(JOINABLE)} may differ")
  keys = [(c.spec.robots, c.spec.control, c.spec.bins) for r in parts for c in r.cohorts]
  twice = sorted({k for k in keys if keys.count(k) > 1})
  if twice:
    raise NotResults(f"{', '.join(cfg.label(*k) for k in twice)}: in more than one of "
                     f"{', '.join(str(r.dir) for r in parts)}; each configuration may come from one directory")
  controls = tuple(dict.fromkeys(c for r in parts for c in r.exp.control))  # in order of first appearance
  exp = dataclasses.replace(first.exp, robots=tuple(sorted({v for r in parts for v in r.exp.robots})),
                            control=controls, bins=tuple(sorted({v for r in parts for v in r.exp.bins})))
  order = lambda c: (exp.robots.index(c.spec.robots), exp.control.index(c.spec.control), exp.bins.index(c.spec.bins))
  cohorts = tuple(sorted((c for r in parts for c in r.cohorts), key=order))
  return Results(dir=first.dir, exp=exp, meta=first.meta, rows=tuple(row for c in cohorts for row in c.rows),
                 cohorts=cohorts)


def finite(rows, key) -> np.ndarray:
  """The values of one summary column as floats (NaN where empty or failed)."""
  return np.array([float(r[key]) if isinstance(r.get(key), (int, float)) else math.nan for r in rows])


def branch_step(meta: dict) -> int:
  """The parent's step a branch started from, from its config.json dict (0 for a run from scratch)."""
  return (meta.get("parent") or {}).get("step") or 0


def _cut(f: pathlib.Path, keys, index, drop=()) -> None:
  """Rewrites the .npz ``f`` (atomically, once) with each of ``keys`` it holds cut to ``index``
  and without ``drop``."""
  with np.load(f) as z:
    arrays = {k: z[k] for k in z.files if k not in drop}
  for k in keys:
    if k in arrays:
      arrays[k] = arrays[k][index]
  _atomic(f, lambda path: _savez(path, arrays))


def slim(d: pathlib.Path, keep_runs: int = 2, keep_steps: int = 6000, trajectories: int | None = None,
         summary_only: bool = False, model: bool = True) -> dict:
  """Keeps what a results directory's figures, report and animation are drawn from, for
  committing or sharing: drops the checkpoints (here and in analysis/) and trims the analysis
  run's per-step streams to its first ``keep_runs`` runs and ``keep_steps`` steps per cohort.
  With ``trajectories``, each cohort keeps the centre-robot paths (traj_head, traj_tail) of its
  first that many runs only (the trajectories figure draws the first); with ``summary_only``,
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
  for f in sorted((d / "analysis").glob("cohort_*.npz")):
    _cut(f, ("sensors", "actions", "positions"), np.s_[:keep_runs, :keep_steps], drop)
    trimmed.append(f"{f.relative_to(d)}: sensors, actions, positions of the first {keep_runs} runs, "
                   f"first {keep_steps} steps")
    trimmed += dropped(f)
  for f in sorted(d.glob("cohort_*.npz")):
    if summary_only:
      f.unlink()
      removed.append(f.name)
    elif trajectories is not None or drop:
      _cut(f, ("traj_head", "traj_tail") if trajectories is not None else (), np.s_[:trajectories], drop)
      if trajectories is not None:
        trimmed.append(f"{f.name}: traj_head, traj_tail of the first {trajectories} run(s) only")
      trimmed += dropped(f)
  if (d / "slim.json").exists():  # slimmed before: what went then is still gone
    before = json.loads((d / "slim.json").read_text())
    removed = list(dict.fromkeys(before.get("removed", []) + removed))
    trimmed = list(dict.fromkeys(before.get("trimmed", []) + trimmed))
  info = dict(removed=removed, trimmed=trimmed,
              note="what is listed was removed or cut; every other file is as the run wrote it")
  (d / "slim.json").write_text(json.dumps(info, indent=2))
  return info
