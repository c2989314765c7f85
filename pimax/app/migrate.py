"""`pimax migrate DIR...`: bring results directories written by an earlier pimax of the same
schema up to what this one records, once, so that the reader holds no defaults for them.

What an earlier pimax did not write, and what it meant then:

  experiment.simulator, layout.simulator   every run was MJX before the simulator was a choice
  experiment.warp_graph                     retired: MJX-Warp's substeps are always one call now
  cohorts                                   runs were grouped by (robots, control, bins), in run order
  simulator                                 {"resolved", "why", "where"}: "where" is the one line a
                                            report prints for what stepped the runs (the
                                            simulator's `describe_record`, from the first timing
                                            segment where there is one)
  estimators                                {"recorded_pi": "float32-sorted"}: the end-of-run
                                            recorded PI of every earlier pimax (`engine.finals`)

A directory is rewritten only where it lacks something (config.json, atomically); the numbers
of a run are never touched. Every config.json under DIR is migrated (an analysis run too).
"""

from __future__ import annotations

import json
import pathlib

from pimax import config as cfg
from pimax.results.files import RETIRED, NotResults, atomic_text, needs_migration, read_timing


def migrated(meta: dict, timing: dict | None) -> dict:
  """config.json ``meta`` as this pimax writes it (module docstring)."""
  meta = json.loads(json.dumps(meta))  # a deep copy
  e = meta["experiment"]
  for k in RETIRED:
    e.pop(k, None)
  e.setdefault("simulator", "mjx")
  meta["layout"] = {"simulator": "mjx", **meta["layout"]}
  if "cohorts" not in meta:
    exp = cfg.from_dict(e)
    from pimax import results
    meta["cohorts"] = [results.CohortInfo(index=i, robots=k[0], control=k[1], bins=k[2], runs=tuple(v)).to_record()
                       for i, (k, v) in enumerate(exp.cohorts().items())]
  sim = dict(meta.get("simulator") or dict(resolved=meta["layout"]["simulator"],
                                           why="recorded before the simulator was a choice"))
  if "where" not in sim:
    from pimax.engine import simulator
    seg = ((timing or {}).get("segments") or [{}])[0]
    sim["where"] = simulator.get(meta["layout"]["simulator"]).describe_record(meta["layout"], seg, meta["software"])
  meta["simulator"] = sim
  meta.setdefault("estimators", dict(recorded_pi="float32-sorted"))
  return meta


def migrate(d: pathlib.Path) -> list[tuple[pathlib.Path, list[str]]]:
  """Migrates every config.json under ``d``; returns (file, what it lacked) for each rewritten."""
  d = pathlib.Path(d)
  if not d.is_dir():
    raise NotResults(f"{d}: no such directory, not a results directory")
  if not (d / "config.json").is_file():
    raise NotResults(f"{d}: no config.json, not a results directory (migrate rewrites a run's config.json)")
  done = []
  for f in sorted(d.rglob("config.json")):
    if "checkpoints" in f.relative_to(d).parts:
      continue
    try:
      meta = json.loads(f.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
      raise NotResults(f"{f}: not valid JSON ({e})") from None
    if meta.get("schema_version") != cfg.SCHEMA_VERSION:
      raise ValueError(f"{f}: schema version {meta.get('schema_version') or 1}; migrate converts "
                       f"version {cfg.SCHEMA_VERSION} directories only")
    lacks = needs_migration(meta)
    if not lacks:
      continue
    f.parent / "timing.json"
    new = migrated(meta, read_timing(f.parent))
    atomic_text(f, cfg.dumps(new))
    done.append((f, lacks))
  return done
