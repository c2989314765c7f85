"""`pimax join`: one results directory from parts of one experiment that ran apart by seeds.

A sweep that outgrows one host is split by its seeds (`seeds = [0, 2]` on one, `[1, 3]` on
another: a SLURM job array, a loop over ssh) and put back together here. The parts must agree
on everything but their seeds and how they were chunked, checkpointed and named
(`BOOKKEEPING`), and on where a branch started (`init.parent` may differ); no seed may be in two
parts. The joined directory holds what one run of all the seeds writes, in its order: config.json
(the union of the seeds, the cohorts' runs renumbered, and ``joined``: each part's directory and
seeds), summary.csv, cohort_<i>.npz, timing.json (every part's segments, each naming its part)
and, where every part has one, the joined analysis run. It holds no checkpoints: it cannot be
resumed or branched from (its parts can).

On MuJoCo C a run's numbers depend only on its seed, so the join equals the one-host run of all
seeds bit for bit in every array and summary column (tests/test_join.py). On MJX a run's numbers
depend on the batch it shared (the layout), so a join is an experiment of runs made in several
layouts: compare it by distribution over seeds, as any MJX runs of different layouts.

Not `report --with` (`read.join`), which reads configurations run apart (other chain lengths,
other control) as one report without writing anything.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import pathlib

import numpy as np

from pimax import config as cfg
from pimax.results.files import NotResults, atomic, atomic_text, write_config
from pimax.results.read import Results, load

BOOKKEEPING = ("name", "chunk", "checkpoint_every", "keep_checkpoints", "keep_period")  # change no number


def _seeds(exp: cfg.Experiment) -> tuple:
  return exp.seeds if isinstance(exp.seeds, tuple) else tuple(range(exp.seeds))


def _fixed(res: Results) -> dict:
  d = res.exp.to_dict()
  for k in BOOKKEEPING + ("seeds",):
    d.pop(k, None)
  d.get("init", {}).pop("parent", None)
  return d


def check_parts(parts: list[Results]) -> None:
  """Refuses parts that differ in more than their seeds, or share a seed, naming how."""
  first = parts[0]
  for o in parts[1:]:
    changed = cfg.diff(_fixed(first), _fixed(o))
    if first.simulator != o.simulator:
      changed.append(f"the simulator that ran: {first.simulator!r} -> {o.simulator!r}")
    if first.meta.get("models") != o.meta.get("models"):
      changed.append("the chain models (their fingerprints differ: another MuJoCo or model code)")
    if changed:
      raise NotResults(f"{o.dir} cannot join {first.dir}: they differ in {'; '.join(changed[:4])}"
                       f"{'; ...' if len(changed) > 4 else ''}; parts may differ only in seeds and "
                       f"{', '.join(BOOKKEEPING)}")
  seen: dict = {}
  for p in parts:
    for s in _seeds(p.exp):
      if s in seen:
        raise NotResults(f"seed {s} is in both {seen[s]} and {p.dir}; each seed may come from one part")
      seen[s] = p.dir


def _joined_experiment(parts: list[Results]) -> cfg.Experiment:
  seeds = sorted(s for p in parts for s in _seeds(p.exp))
  data = parts[0].exp.to_dict()
  data["seeds"] = len(seeds) if seeds == list(range(len(seeds))) else seeds
  return cfg.from_dict(data)


def _coordinates(run: cfg.Run) -> cfg.Run:
  return dataclasses.replace(run, index=-1)


def _sources(exp: cfg.Experiment, parts: list[Results]) -> list[tuple[int, int, int]]:
  """Per run of the joined experiment: (part, cohort index there, row in that cohort)."""
  where = {}
  for i, p in enumerate(parts):
    for c in p.cohorts:
      for j, run in enumerate(c.spec.runs):
        where[_coordinates(run)] = (i, c.index, j)
  return [where[_coordinates(r)] for r in exp.runs()]


def _cohort_records(exp: cfg.Experiment) -> list[dict]:
  by_key: dict = {}
  for r in exp.runs():
    by_key.setdefault(r.cohort_key, []).append(r.index)
  return [dict(index=i, label=cfg.label(*k), robots=k[0], control=k[1], bins=k[2], n_ctrl=cfg.controllers(k[0], k[1]),
               n_states=cfg.sensor_states(k[1], k[2]), runs=runs) for i, (k, runs) in enumerate(by_key.items())]


def _write_arrays(out: pathlib.Path, records: list[dict], src: list, parts: list[Results]) -> None:
  cache: dict = {}

  def arrays(part: int, cohort: int) -> dict:
    if (part, cohort) not in cache:
      cache[part, cohort] = parts[part].cohorts[cohort].arrays()
    return cache[part, cohort]
  for rec in records:
    rows = [src[r] for r in rec["runs"]]
    names = list(arrays(*rows[0][:2]))
    joined = {}
    for name in names:
      if name == "log_step":  # the one array without a run axis: the same in every part
        joined[name] = arrays(*rows[0][:2])[name]
      elif name == "run_index":
        joined[name] = np.asarray(rec["runs"], dtype=arrays(*rows[0][:2])[name].dtype)
      else:
        joined[name] = np.stack([arrays(p, c)[name][j] for p, c, j in rows])

    def save(tmp, joined=joined):
      with open(tmp, "wb") as f:
        np.savez_compressed(f, **joined)
    atomic(out / f"cohort_{rec['index']}.npz", save)


def _write_summary(out: pathlib.Path, records: list[dict], src: list, parts: list[Results]) -> None:
  cohort_of = {r: rec["index"] for rec in records for r in rec["runs"]}
  rows = []
  for run, (p, c, j) in enumerate(src):
    row = dict(parts[p].cohorts[c].rows[j])
    rows.append(dict(row, run=run, cohort=cohort_of[run]))
  keys = list(dict.fromkeys(k for r in rows for k in r))

  def write(tmp):
    with open(tmp, "w", newline="") as f:
      w = csv.DictWriter(f, fieldnames=keys)
      w.writeheader()
      w.writerows({k: ("" if v is None else v) for k, v in r.items()} for r in rows)
  atomic(out / "summary.csv", write)  # last: a directory with summary.csv is complete


def _write_timing(out: pathlib.Path, parts: list[Results]) -> None:
  segments = [dict(s, part=str(p.dir)) for p in parts for s in (p.timing or {}).get("segments", [])]
  atomic_text(out / "timing.json", json.dumps(dict(wall_s=sum(s["wall_s"] for s in segments), segments=segments),
                                              indent=2))


def load_parts(dirs: list[pathlib.Path], out: pathlib.Path) -> list[Results]:
  """The parts, read (their arrays on demand); at least two, none of them ``out``."""
  if len(dirs) < 2:
    raise NotResults(f"join needs two parts or more (got {len(dirs)})")
  if pathlib.Path(out).resolve() in [pathlib.Path(d).resolve() for d in dirs]:
    raise NotResults(f"--out {out}: is one of the parts; the join goes into a directory of its own")
  return [load(d) for d in dirs]


def join_seeds(parts: list[Results], out: pathlib.Path) -> Results:
  """Writes the join of ``parts`` (`load_parts`: finished results directories) into ``out``
  (module docstring) and returns it as read back; the analysis runs too where every part has one."""
  out = pathlib.Path(out)
  check_parts(parts)
  exp = _joined_experiment(parts)
  src = _sources(exp, parts)
  records = _cohort_records(exp)
  meta = dict(parts[0].meta, experiment=exp.to_dict(), cohorts=records,
              joined=[dict(dir=str(p.dir), seeds=list(_seeds(p.exp))) for p in parts])
  write_config(out, meta)
  _write_timing(out, parts)
  _write_arrays(out, records, src, parts)
  analyses = [a for a in (p.analysis() for p in parts) if a is not None]
  if len(analyses) == len(parts):
    join_seeds(analyses, out / "analysis")
  _write_summary(out, records, src, parts)
  return load(out)
