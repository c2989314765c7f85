"""Reading a results directory as typed values (`load`), and joining directories that ran
parts of one experiment apart (`join`)."""

from __future__ import annotations

import csv
import dataclasses
import math
import pathlib
import types

import numpy as np

from pimax import config as cfg
from pimax.results.files import CohortInfo, NotResults, branch_step, cohorts_of, read_config, read_timing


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
  rows: tuple  # summary rows (read-only mappings), numbers as numbers
  cohorts: tuple  # CohortResult per cohort, in plan order
  parts: tuple = ()  # a join's Results, first (whose experiment and config.json this holds) first

  @property
  def robots(self) -> tuple:
    """The chain lengths of its cohorts, in their order (a join's: every part's)."""
    return tuple(dict.fromkeys(c.spec.robots for c in self.cohorts))

  @property
  def controls(self) -> tuple:
    return tuple(dict.fromkeys(c.spec.control for c in self.cohorts))

  @property
  def bins(self) -> tuple:
    return tuple(dict.fromkeys(c.spec.bins for c in self.cohorts))

  @property
  def layout(self) -> dict:
    return self.meta["layout"]

  @property
  def simulator(self) -> str:
    """The physics engine the runs stepped on ("mujoco" or "mjx")."""
    return self.meta["layout"]["simulator"]

  @property
  def where(self) -> str:
    """What stepped the runs, on what: one line (the simulator's words, recorded at the start)."""
    return self.meta["simulator"]["where"]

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

  def analysis(self) -> Results | None:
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
      rows = [types.MappingProxyType({k: _typed(v) for k, v in r.items()}) for r in csv.DictReader(f)]
  elif arrays:
    raise NotResults(f"{d}: no summary.csv (the run has not finished: `pimax resume {d}`)")
  cohorts = tuple(
    CohortResult(c.index, c, tuple(r for r in rows if r["cohort"] == c.index), d / f"cohort_{c.index}.npz")
    for c in cohorts_of(exp, meta)
  )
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
  keys = [c.spec.key for r in parts for c in r.cohorts]
  twice = sorted({k for k in keys if keys.count(k) > 1})
  if twice:
    raise NotResults(f"{', '.join(cfg.label(*k) for k in twice)}: in more than one of "
                     f"{', '.join(str(r.dir) for r in parts)}; each configuration may come from one directory")
  # Each part is a valid experiment (read_config validated it); their union need not be one (split
  # bins 3-30 beside combined bins 3-8), so the joined Results keeps the first part's experiment and
  # says what it holds by its cohorts (`robots`, `controls`, `bins`).
  controls = tuple(dict.fromkeys(c for r in parts for c in r.exp.control))  # in order of first appearance
  order = lambda c: (c.spec.robots, controls.index(c.spec.control), c.spec.bins)
  cohorts = tuple(sorted((c for r in parts for c in r.cohorts), key=order))
  return Results(dir=first.dir, exp=first.exp, meta=first.meta, rows=tuple(row for c in cohorts for row in c.rows),
                 cohorts=cohorts, parts=parts)


def finite(rows, key) -> np.ndarray:
  """The values of one summary column as floats (NaN where empty or failed)."""
  return np.array([float(r[key]) if isinstance(r.get(key), (int, float)) else math.nan for r in rows])
