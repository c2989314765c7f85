"""config.json, timing.json and seed.npz of a results directory: the records beside the
arrays (the package docstring lists every file)."""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import sys
from collections.abc import Sequence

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

  @classmethod
  def from_record(cls, record: dict, runs: Sequence) -> CohortInfo:
    """The cohort of config.json's entry ``record`` (`CohortShape.to_record`); ``runs``: the
    experiment's runs, which the entry names by index."""
    return cls(index=record["index"], robots=record["robots"], control=record["control"], bins=record["bins"],
               runs=tuple(runs[i] for i in record["runs"]))


def cohorts_of(exp: cfg.Experiment, meta: dict) -> tuple:
  """The cohorts config.json recorded ("cohorts")."""
  runs = exp.runs()
  return tuple(CohortInfo.from_record(c, runs) for c in meta["cohorts"])


# ------------------------------------------------------------------------------ config.json


def atomic(path: pathlib.Path, write) -> None:
  """``write(tmp)`` then rename onto ``path``: a file is whole or absent, never half written
  (a full disk leaves the old file, or none, and the OSError names ``path``)."""
  path = pathlib.Path(path)
  tmp = path.with_name(f".{path.stem}.part{path.suffix}")  # the suffix kept: writers pick a format by it
  try:
    write(tmp)
    os.replace(tmp, path)
  except OSError as e:
    try:
      tmp.unlink(missing_ok=True)
    except OSError:
      pass
    if e.filename is None or str(e.filename) == str(tmp):
      raise OSError(e.errno, e.strerror, str(path)) from None
    raise


def atomic_text(path: pathlib.Path, text: str) -> None:
  """``text`` as ``path``'s contents, written to a temporary name, synced and renamed into place."""
  def write(tmp: pathlib.Path) -> None:
    with open(tmp, "w") as f:
      f.write(text)
      f.flush()
      os.fsync(f.fileno())
  atomic(path, write)


def write_config(out: pathlib.Path, data: dict) -> None:
  out = pathlib.Path(out)
  out.mkdir(parents=True, exist_ok=True)
  atomic_text(out / "config.json", cfg.dumps(data))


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
  except (json.JSONDecodeError, UnicodeDecodeError) as e:
    raise NotResults(f"{f}: not valid JSON ({e})") from e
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
    raise NotResults(f"{f}: {e}") from e
  return exp, meta


RETIRED = ("warp_graph",)  # MJX-Warp's substeps in one call, now always


def needs_migration(meta: dict) -> list[str]:
  """What config.json ``meta`` lacks or holds retired, by key (`pimax.app.migrate` fills it in)."""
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
  try:
    segments = (read_timing(out) or {}).get("segments", [])
  except NotResults as e:  # timing is not results: say so once, set the bad file aside, go on
    aside = path.with_name("timing.json.unreadable")
    os.replace(path, aside)
    print(f"pimax: warning: {e}; moved to {aside.name}, the earlier segments' timing is lost", file=sys.stderr)
    segments = []
  segments = [s for s in segments if s.get("began") != segment["began"]] + [segment]
  atomic_text(path, json.dumps(dict(wall_s=sum(s["wall_s"] for s in segments), segments=segments), indent=2))


def read_timing(d: pathlib.Path) -> dict | None:
  """timing.json (None where there is none); an unreadable one is a `NotResults` naming it."""
  path = pathlib.Path(d) / "timing.json"
  if not path.is_file():
    return None
  try:
    data = json.loads(path.read_text())
  except (json.JSONDecodeError, UnicodeDecodeError) as e:
    raise NotResults(f"{path}: not valid JSON ({e})") from None
  if not isinstance(data, dict) or not isinstance(data.get("segments"), list):
    raise NotResults(f"{path}: not a timing record (no segments)")
  return data


def write_seed(out: pathlib.Path, seeded: dict) -> None:
  """seed.npz: per cohort index, the seeded policies (runs, C, S, A) and their intrinsic PI
  (runs, C) of a combined-from-split branch, for its L2 distance at the end (a resume reads it
  back: the parent's checkpoint may be gone by then)."""
  out = pathlib.Path(out)
  out.mkdir(parents=True, exist_ok=True)

  def write(tmp: pathlib.Path) -> None:
    with open(tmp, "wb") as f:  # a file object: numpy appends no ".npz" to the name
      np.savez_compressed(f, **{f"{k}_{i}": v for i, d in seeded.items() for k, v in d.items()})
  atomic(out / "seed.npz", write)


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
