"""config.json, timing.json and seed.npz of a results directory: the records beside the
arrays (the package docstring lists every file)."""

from __future__ import annotations

import dataclasses
import json
import pathlib

import numpy as np

from pimax import config as cfg


class NotResults(ValueError):
  """A directory that is not (or not yet, or no longer) a readable results directory."""


@dataclasses.dataclass(frozen=True)
class CohortInfo(cfg.CohortShape):
  """One cohort as config.json records it: its static shape and its runs."""

  index: int
  robots: int
  control: str
  bins: int
  runs: tuple  # config.Run, in run order

  @property
  def size(self) -> int:
    return len(self.runs)


def cohorts_of(exp: cfg.Experiment, meta: dict) -> tuple:
  """The cohorts config.json recorded ("cohorts")."""
  runs = exp.runs()
  return tuple(CohortInfo(index=c["index"], robots=c["robots"], control=c["control"], bins=c["bins"],
                          runs=tuple(runs[i] for i in c["runs"])) for c in meta["cohorts"])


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
  lacks = needs_migration(meta)
  if lacks:
    raise NotResults(f"{d}: written by an earlier pimax, its config.json lacks {', '.join(lacks)}; "
                     f"`pimax migrate {d}` records what that pimax meant (once; no number changes)")
  try:
    exp = cfg.from_dict(meta["experiment"])
  except cfg.ConfigError as e:
    raise NotResults(f"{f}: {e}")
  return exp, meta


RETIRED = ("warp_graph",)  # MJX-Warp's substeps in one call, now always


def needs_migration(meta: dict) -> list[str]:
  """What config.json ``meta`` lacks or holds retired, by key (`pimax.migrate` fills it in)."""
  e = meta.get("experiment", {})
  out = [f"experiment.{k}" for k in RETIRED if k in e]
  out += [k for k, have in (("experiment.simulator", "simulator" in e),
                            ("layout.simulator", "simulator" in meta.get("layout", {})),
                            ("cohorts", "cohorts" in meta),
                            ("simulator.where", "where" in (meta.get("simulator") or {})),
                            ("estimators", "estimators" in meta)) if not have]
  return out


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


def branch_step(meta: dict) -> int:
  """The parent's step a branch started from, from its config.json dict (0 for a run from scratch)."""
  return (meta.get("parent") or {}).get("step") or 0
