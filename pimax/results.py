"""The results layer: one writer and one reader of a results directory.

  config.json     schema version, the fully resolved experiment, every physics point in full
                  (each ChainParams field, with the wheel lag and slip it makes), the
                  fingerprint of each chain model, the layout, the parent of a branch, versions
  checkpoints/    orbax checkpoints (`pimax.engine.checkpoint`)
  summary.csv     one row per run
  cohort_<i>.npz  time series and final learners of cohort i (keys in `write`)
  seed.npz        the seeded policies of a combined-from-split branch
  intrinsic_pi.png

`load(dir)` returns a typed `Results` (the Experiment, the layout and physics, the summary
rows with numbers as numbers, every cohort's arrays) for resume, analyze, branch and report.
Reading a results directory imports neither JAX nor MuJoCo.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import pathlib
import platform

import numpy as np

import pimax
from pimax import config as cfg
from pimax.engine import plan as plan_mod

SUMMARY = ("run", "cohort", "label", "robots", "control", "bins", "seed")
METRICS = ("status", "failed_at", "intrinsic_pi_final", "intrinsic_pi_bound", "recorded_pi", "recorded_pi_mm",
           "recorded_pi_null", "recorded_pi_null_sd", "coverage_entropy_final", "windowed_coverage_mean")


class NotResults(ValueError):
  """A directory that is not (or not yet, or no longer) a readable results directory."""


# ------------------------------------------------------------------------------ config.json


def physics_points(exp: cfg.Experiment) -> list[dict]:
  """Every physics point in full (each ChainParams field), with the wheel lag and slip it makes
  (MuJoCo C step response, `pimax.chain.probe`)."""
  from pimax.chain import probe
  out = []
  for point in exp.physics_points():
    params = cfg.resolved_params(point)
    lag, slip = probe.lag_and_slip(params)
    out.append(dict(dataclasses.asdict(params), wheel_lag=lag, slip=slip))
  return out


def model_fingerprints(plan: plan_mod.Plan) -> dict:
  """'<robots>/<point>' -> {"model": fingerprint of that chain's compiled model, "state": of its
  integration-state layout}, for every chain length and physics point of the experiment (a
  run's saved physics is its chain's state)."""
  from pimax.chain import model as chain_model
  points = plan.exp.physics_points()
  return {f"{r}/{i}": dict(model=chain_model.fingerprint(r, cfg.resolved_params(p)),
                           state=chain_model.state_fingerprint(r, cfg.resolved_params(p)))
          for r in plan.exp.robots for i, p in enumerate(points)}


def software() -> dict:
  import jax
  import mujoco
  dev = jax.devices()[0]
  return dict(pimax=pimax.__version__, jax=jax.__version__, mujoco=mujoco.__version__, numpy=np.__version__,
              python=platform.python_version(), device=getattr(dev, "device_kind", dev.platform))


def write_config(out: pathlib.Path, plan: plan_mod.Plan, parent: dict | None = None) -> dict:
  data = dict(schema_version=cfg.SCHEMA_VERSION, experiment=plan.exp.to_dict(), physics=physics_points(plan.exp),
              models=model_fingerprints(plan), layout=plan.layout(), parent=parent, software=software())
  out.mkdir(parents=True, exist_ok=True)
  (out / "config.json").write_text(cfg.dumps(data))
  return data


def read_config(d: pathlib.Path) -> tuple[cfg.Experiment, dict]:
  """(the typed experiment, the whole config.json) of a results directory."""
  d = pathlib.Path(d)
  f = d / "config.json"
  if not d.is_dir():
    raise NotResults(f"{d}: no such directory, not a results directory")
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
  try:
    exp = cfg.from_dict(meta["experiment"])
  except cfg.ConfigError as e:
    raise NotResults(f"{f}: {e}")
  return exp, meta


def check_same_model(meta: dict, plan: plan_mod.Plan, what: str) -> None:
  """Refuses, naming the difference, when the models or resolved physics differ."""
  now = dict(physics=[{k: v for k, v in p.items() if k not in ("wheel_lag", "slip")} for p in physics_points(plan.exp)],
             models=model_fingerprints(plan))
  then = dict(physics=[{k: v for k, v in p.items() if k not in ("wheel_lag", "slip")} for p in meta["physics"]],
              models=meta["models"])
  if now["physics"] != then["physics"]:
    diffs = [d for a, b in zip(then["physics"], now["physics"]) for d in cfg.diff(a, b, "physics.")]
    raise NotResults(f"refusing to {what}: its physics differ from this pimax's: "
                     + ("; ".join(diffs) if diffs else "another number of physics points"))
  if now["models"] != then["models"]:
    bad = [k for k in sorted(set(now["models"]) | set(then["models"])) if now["models"].get(k) != then["models"].get(k)]
    raise NotResults(f"refusing to {what}: the compiled chain model differs (fingerprint of robots/point "
                     f"{', '.join(bad)}), e.g. another MuJoCo or another qpos layout")


# ------------------------------------------------------------------------------ writing


def _row_values(exp: cfg.Experiment, run: plan_mod.RunSpec) -> dict:
  out = {f"physics.{k}": v for k, v in run.physics.items()}
  swept = exp.learning_axes()
  out.update({k: v for k, v in run.values().items() if k in swept})
  return out


def write(out: pathlib.Path, plan: plan_mod.Plan, saved: list[dict], finals: list, streams: list) -> list[dict]:
  """summary.csv, cohort_<i>.npz and intrinsic_pi.png from the final state (host arrays of each
  cohort's real runs: `saved` from `program.host_saveable`, `finals` from the engine's
  `finals`, `streams` from the loop). Returns the summary rows.

  npz keys (r runs of the cohort, C controllers, L = steps/log_every):
    run_index (r,), seed (r,), log_step (L,), intrinsic_pi (r, L, C), coverage_entropy (r, L),
    windowed_coverage (r, steps/coverage_window), traj_head (r, n, 2), traj_tail (r, n, 2)
    [centre robot, NaN where not reached], recorded_pi, recorded_pi_mm (r, robots),
    recorded_pi_null (r, robots, null_shifts), coverage_counts (r, G*G), alpha (r, C, S, A),
    p (r, C, S), delta (r, C, S, A, S), n (r, C), n_sa (r, C, S, A), failed_at (r,);
    with metrics.streams: sensors (r, steps, 2 robots), actions (r, steps, C) and
    positions (r, steps, robots, 2) [every robot, metres].
  """
  exp = plan.exp
  seed_file = out / "seed.npz"
  seeded = dict(np.load(seed_file)) if seed_file.is_file() else {}
  rows, pi_logs = [], []
  for i, (c, a, fin, ys) in enumerate(zip(plan.cohorts, saved, finals, streams)):
    plug, mm, null = (np.array(x, dtype=np.float32) for x in fin)
    failed = a["failed_at"] >= 0
    plug[failed], mm[failed], null[failed] = np.nan, np.nan, np.nan
    arrays = dict(
        run_index=np.array([r.index for r in c.runs]), seed=np.array([r.seed for r in c.runs]),
        log_step=np.arange(1, c.sizes.logs + 1) * exp.metrics.log_every,
        intrinsic_pi=a["pi_log"], coverage_entropy=a["cov_log"], windowed_coverage=a["win_log"],
        traj_head=a["traj_head"], traj_tail=a["traj_tail"], recorded_pi=plug, recorded_pi_mm=mm,
        recorded_pi_null=null,
        coverage_counts=a["cov_counts"], failed_at=a["failed_at"], **a["learner"])
    if ys is not None:
      arrays.update(sensors=ys[0], actions=ys[1], positions=ys[2])
    pi_logs.append(a["pi_log"])
    from pimax.engine import sharding
    if sharding.is_writer():
      np.savez_compressed(out / f"cohort_{i}.npz", **arrays)
    bound = plan_mod.bound_bits(c.n_states)
    for j, run in enumerate(c.runs):
      pi, win = a["pi_log"][j], a["win_log"][j]
      nulls = null[j].astype(np.float64).mean(0) if null.shape[-1] else np.full(1, np.nan)  # (shifts,), over robots
      row = dict(run=run.index, cohort=i, label=c.label, robots=run.robots, control=run.control, bins=run.bins,
                 seed=run.seed, **_row_values(exp, run),
                 status="failed" if failed[j] else "ok", failed_at=int(a["failed_at"][j]) if failed[j] else "",
                 intrinsic_pi_final=float(np.nanmean(pi[-1])) if not failed[j] else float("nan"),
                 intrinsic_pi_bound=bound,
                 recorded_pi=float(plug[j].mean()), recorded_pi_mm=float(mm[j].mean()),
                 recorded_pi_null=float(np.mean(nulls)),
                 recorded_pi_null_sd=float(np.std(nulls, ddof=1)) if len(nulls) > 1 else float("nan"),
                 coverage_entropy_final=float(a["cov_log"][j][-1]),
                 windowed_coverage_mean=float(np.nanmean(win)) if np.any(np.isfinite(win)) else float("nan"))
      if f"alpha_{i}" in seeded:  # combined-from-split: how far the policy moved, PI before
        row["l2_from_seed"] = float(np.mean(np.linalg.norm(
            (a["learner"]["alpha"][j] - seeded[f"alpha_{i}"][j]).reshape(c.n_ctrl, -1), axis=1)))
        row["intrinsic_pi_seed"] = float(np.mean(seeded[f"intrinsic_pi_{i}"][j]))
      rows.append(row)
  from pimax.engine import sharding
  if sharding.is_writer():
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with open(out / "summary.csv", "w", newline="") as f:
      w = csv.DictWriter(f, fieldnames=keys)
      w.writeheader()
      w.writerows(sorted(rows, key=lambda r: r["run"]))
    from pimax.report import figures
    figures.intrinsic_pi(out / "intrinsic_pi.png", load(out, arrays=False), pi_logs)
  return rows


# ------------------------------------------------------------------------------ reading


@dataclasses.dataclass(frozen=True)
class CohortResult:
  index: int
  spec: plan_mod.CohortSpec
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
  def parent(self) -> dict | None:
    return self.meta.get("parent")

  @property
  def control_dt(self) -> float:
    """Seconds of simulated time per control step."""
    p = self.meta["physics"][0]
    return p["timestep"] * p["substeps"]

  @property
  def swept(self) -> dict:
    """The sweep axes by dotted key (physics.*, learning.*, sensor_noise)."""
    return self.exp.sweep_axes()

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
  plan = plan_mod.make_plan(exp)
  cohorts = tuple(CohortResult(i, c, tuple(r for r in rows if r["cohort"] == i), d / f"cohort_{i}.npz")
                  for i, c in enumerate(plan.cohorts))
  return Results(dir=d, exp=exp, meta=meta, rows=tuple(rows), cohorts=cohorts)


def finite(rows, key) -> np.ndarray:
  """The values of one summary column as floats (NaN where empty or failed)."""
  return np.array([float(r[key]) if isinstance(r.get(key), (int, float)) else math.nan for r in rows])


def slim(d: pathlib.Path, keep_runs: int = 2, keep_steps: int = 6000) -> dict:
  """Keeps what a results directory's figures, report and animation are drawn from, for
  committing or sharing: drops the checkpoints (here and in analysis/) and trims the analysis
  run's per-step streams to its first ``keep_runs`` runs and ``keep_steps`` steps per cohort.
  Writes slim.json saying so. The directory can no longer be resumed or branched from."""
  import shutil
  d = pathlib.Path(d)
  read_config(d)
  removed = []
  for ck in (d / "checkpoints", d / "analysis" / "checkpoints"):
    if ck.is_dir():
      shutil.rmtree(ck)
      removed.append(str(ck.relative_to(d)))
  trimmed = []
  for f in sorted((d / "analysis").glob("cohort_*.npz")):
    with np.load(f) as z:
      arrays = {k: z[k] for k in z.files}
    for k in ("sensors", "actions", "positions"):
      if k in arrays:
        arrays[k] = arrays[k][:keep_runs, :keep_steps]
    np.savez_compressed(f, **arrays)
    trimmed.append(str(f.relative_to(d)))
  info = dict(removed=removed, trimmed=trimmed, keep_runs=keep_runs, keep_steps=keep_steps,
              note="checkpoints removed; analysis streams (sensors, actions, positions) cut to the first runs and "
                   "steps; everything else as the run wrote it")
  (d / "slim.json").write_text(json.dumps(info, indent=2))
  return info
