"""The typed experiment: one default for every key (docs/method.md says what they mean).

Frozen all the way down: an `Experiment` holds tuples and frozen dataclasses, so a value once
loaded never changes; `--set` and `--from` build new ones (`pimax.config.with_values`).
Plain Python: nothing here imports JAX or MuJoCo.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from typing import Any

from pimax.config.checks import validate
from pimax.config.names import (
  CONTROL,
  FUSE,
  IMPLS,
  LEARNING_SWEEPABLE,
  PER_RUN,
  SCHEDULES,
  SCHEMA_VERSION,
  SIMULATORS,
  ConfigError,
  _plain,
  dotted,
  frozen_value,
  resolved_params,
)

__all__ = [
  "CONTROL",
  "FUSE",
  "IMPLS",
  "LEARNING_SWEEPABLE",
  "PER_RUN",
  "SCHEDULES",
  "SCHEMA_VERSION",
  "SIMULATORS",
  "CohortShape",
  "ConfigError",
  "Experiment",
  "Init",
  "Learning",
  "LearningPoint",
  "Metrics",
  "Run",
  "controllers",
  "derived_metrics",
  "dotted",
  "frozen_value",
  "label",
  "resolved_params",
  "sensor_states",
]


@dataclasses.dataclass(frozen=True)
class Learning:
  """Learning-rate schedule eta_k and alpha's floor (docs/method.md §1). Any field but `frozen`
  and `gradient` (one program's, docs/method.md §7) may be a list: a sweep axis inside one program."""

  schedule: Any = "harmonic"  # harmonic | floored | warm | warm_floored | constant
  eta_min: Any = 1e-3  # floored, warm_floored: eta never below this
  eta0: Any = 0.1  # warm, warm_floored, constant: the starting (or constant) eta
  k0: Any = 1000  # warm, warm_floored: updates at eta0 before the harmonic decay
  floor: Any = 1e-6  # alpha entries are clamped to >= floor and rows renormalised
  frozen: bool = False  # act with the policy, learn nothing (analysis runs, branches)
  gradient: Any = "paper"  # paper (p held fixed, the study's F) | exact (dJ/dalpha through p = pi); static, not swept

  def __post_init__(self):
    for f in dataclasses.fields(self):  # a list given directly is a sweep axis: kept as a tuple
      object.__setattr__(self, f.name, frozen_value(getattr(self, f.name)))


@dataclasses.dataclass(frozen=True)
class Metrics:
  """What is measured (docs/method.md §5). Fields left as None are derived from steps and chunk."""

  log_every: Any = None  # control steps between intrinsic-PI / coverage samples (default gcd(chunk, 1000))
  record_window: int = 500_000  # last steps whose record_bins-bin sensor stream gives recorded-data PI
  record_bins: int = 30  # bins per wheel for recorded-data PI
  null_shifts: int = 20  # circular shifts of the sensor stream for the recorded-PI null
  coverage_grid: int = 20  # the arena is cut into grid × grid patches
  coverage_window: Any = None  # control steps per windowed-coverage window (default ~1000, a multiple of log_every)
  traj_head: int = 6000  # first control steps of the centre robot's path kept (10 min)
  traj_tail: int = 60000  # last control steps kept (100 min)
  traj_every: int = 1  # keep every n-th position of head and tail
  streams: bool = False  # also keep every step's sensors, actions and robot positions (analysis runs)


@dataclasses.dataclass(frozen=True)
class Init:
  """Where runs start. Empty `parent`: afresh. Else a results directory[@step] (as --from)."""

  parent: str = ""
  combine_split: bool = False  # seed combined controllers from the parent's split ones (method §2)
  fresh_physics: bool = False  # copy only the learners (and keys), start the physics afresh


@dataclasses.dataclass(frozen=True)
class LearningPoint:
  """One run's per-run values (one point of the learning and sensor-noise axes)."""

  schedule: str
  eta_min: float
  eta0: float
  k0: int
  floor: float
  sensor_noise: float

  def dotted(self) -> dict:
    """{'learning.schedule': ..., ..., 'sensor_noise': ...}."""
    return {dotted(k): getattr(self, k) for k in PER_RUN}


@dataclasses.dataclass(frozen=True)
class Run:
  """One run of an experiment: its grid coordinates."""

  index: int  # position in the experiment's run list
  robots: int
  control: str
  bins: int
  seed: int
  physics: tuple  # the physics point: ((ChainParams field, value), ...) overrides
  learning: LearningPoint  # schedule, eta_min, eta0, k0, floor, sensor_noise

  @property
  def cohort_key(self) -> tuple:
    return (self.robots, self.control, self.bins)

  def values(self) -> dict:
    """Every per-run value by dotted key (physics.* overrides and the learning values)."""
    return {**{f"physics.{k}": v for k, v in self.physics}, **self.learning.dotted()}


def derived_metrics(m: Metrics, chunk, steps) -> Metrics:
  """The metrics windows left open (None) filled in, so that `--set steps=200 --set chunk=100`
  works on any file: log_every divides chunk, coverage_window is a multiple of it."""
  ints = lambda *v: all(isinstance(x, int) and not isinstance(x, bool) and x > 0 for x in v)
  log_every = m.log_every
  if log_every is None and ints(chunk):
    log_every = math.gcd(chunk, 1000)
  window = m.coverage_window
  if window is None and ints(log_every, steps):
    w = max(log_every, 1000 // log_every * log_every)
    window = max(log_every, min(w, steps // log_every * log_every))
  return dataclasses.replace(m, log_every=log_every, coverage_window=window)


def controllers(robots: int, control: str) -> int:
  """Controllers of a run: one per wheel (split) or per robot (combined)."""
  return 2 * robots if control == "split" else robots


def sensor_states(control: str, bins: int) -> int:
  """Sensor states (= actions) of one controller: bins (split) or bins^2 (combined)."""
  return bins if control == "split" else bins ** 2


def label(robots: int, control: str, bins: int) -> str:
  """'r-c' (robots-controllers), with '/b<bins>' where bins != 4: '1-2', '3-3', '1-2/b8'."""
  return f"{robots}-{controllers(robots, control)}" + ("" if bins == 4 else f"/b{bins}")


class CohortShape:
  """What a cohort's static shape (``robots``, ``control``, ``bins`` attributes) implies: shared by
  the plan's `CohortSpec` and the results' `CohortInfo`."""

  index: int  # the subclasses' fields (annotations only: this class is not a dataclass)
  robots: int
  control: str
  bins: int
  runs: tuple  # config.Run (or a plan's runs), each with its ``index``

  @property
  def key(self) -> tuple:
    """(robots, control, bins): the configuration, as `Run.cohort_key` names it."""
    return (self.robots, self.control, self.bins)

  @property
  def n_ctrl(self) -> int:
    """Controllers per run: one per wheel (split) or per robot (combined)."""
    return controllers(self.robots, self.control)

  @property
  def n_states(self) -> int:
    """Sensor states (= actions) per controller: b (split) or b^2 (combined)."""
    return sensor_states(self.control, self.bins)

  @property
  def label(self) -> str:
    """'r-c' (robots-controllers), with '/b<bins>' where bins != 4: '1-2', '3-3', '1-2/b8'."""
    return label(self.robots, self.control, self.bins)

  @property
  def bound(self) -> float:
    """The intrinsic-PI bound of one controller: log2 S."""
    return math.log2(self.n_states)

  def to_record(self) -> dict:
    """config.json's entry for the cohort (its "cohorts" list): the static shape and its runs'
    indices. `pimax.results.CohortInfo.from_record` reads it back."""
    return dict(index=self.index, label=self.label, robots=self.robots, control=self.control, bins=self.bins,
                n_ctrl=self.n_ctrl, n_states=self.n_states, runs=[r.index for r in self.runs])


@dataclasses.dataclass(frozen=True)
class Experiment:
  name: str = "default"
  robots: tuple = (1,)
  control: tuple = ("split",)
  bins: tuple = (4,)
  seeds: Any = 4  # an int n (seeds 0..n-1) or a list of ints
  steps: int = 20_000
  chunk: int = 1000  # control steps per call of the compiled program
  checkpoint_every: int = 10_000
  keep_checkpoints: int = 3  # the newest checkpoints kept; 0 keeps every one
  keep_period: int = 0  # also keep every checkpoint at a multiple of this step (branch points); 0: none
  sensor_noise: Any = 0.0  # sd of Gaussian noise on each sensor value before binning; a list sweeps
  simulator: str = "auto"  # physics engine: "mujoco" (MuJoCo C on CPU threads), "mjx" (MJX on the JAX devices),
  #                           "auto" (mujoco without an accelerator or below the GPU crossover, else mjx)
  impl: str = "auto"  # MJX implementation: "jax", "warp", or "auto" (warp on a GPU, jax on a CPU)
  fuse: str = "auto"  # "none": a program per cohort; "length": one program, one batch per chain length;
  #                      "world": chains of every length in one world; "auto": world for MJX on a GPU
  #                      (latency-bound), length elsewhere (throughput-bound)
  warp_deterministic: bool = False  # impl warp: run-to-run deterministic atomics (bitwise on a GPU, ~9x slower)
  learning: Learning = Learning()
  metrics: Metrics = Metrics()
  init: Init = Init()
  physics: tuple = ()  # ((ChainParams field, value), ...): overrides, a tuple value sweeps

  def __post_init__(self):
    """Normalised and validated however it was made (from a file, a dict, or directly): lists
    become tuples, a [physics] dict the sorted override pairs, the metrics windows left open are
    derived from steps and chunk; a bad value raises ConfigError."""
    for name in ("robots", "control", "bins", "seeds", "sensor_noise"):
      object.__setattr__(self, name, frozen_value(getattr(self, name)))
    physics = self.physics.items() if isinstance(self.physics, dict) else self.physics
    object.__setattr__(self, "physics", tuple(sorted((k, frozen_value(v)) for k, v in physics)))
    object.__setattr__(self, "metrics", derived_metrics(self.metrics, self.chunk, self.steps))
    validate(self)

  # ------------------------------------------------------------------ derived
  @property
  def seed_list(self) -> tuple:
    return tuple(range(self.seeds)) if isinstance(self.seeds, int) else tuple(self.seeds)

  def physics_axes(self) -> dict:
    return {k: v for k, v in self.physics if isinstance(v, tuple)}

  def physics_points(self) -> tuple:
    """Every combination of the physics axes, as override tuples ((field, value), ...) with
    the fixed values included: hashable, and `resolved_params` gives the ChainParams."""
    fixed = tuple((k, v) for k, v in self.physics if not isinstance(v, tuple))
    axes = self.physics_axes()
    return tuple(fixed + tuple(zip(axes, combo, strict=False)) for combo in itertools.product(*axes.values()))

  def per_run_values(self) -> dict:
    """The per-run values by dotted key (learning.*, sensor_noise); tuples are sweep axes."""
    return {dotted(k): (self.sensor_noise if k == "sensor_noise" else getattr(self.learning, k)) for k in PER_RUN}

  def learning_axes(self) -> dict:
    return {k: v for k, v in self.per_run_values().items() if isinstance(v, tuple)}

  def learning_points(self) -> tuple:
    """Every combination of the learning and sensor-noise axes, as LearningPoint."""
    values = [v if isinstance(v, tuple) else (v,) for v in self.per_run_values().values()]
    return tuple(LearningPoint(*combo) for combo in itertools.product(*values))

  def sweep_axes(self) -> dict:
    """Every sweep axis by dotted key (physics.*, learning.*, sensor_noise)."""
    return {**{f"physics.{k}": v for k, v in self.physics_axes().items()}, **self.learning_axes()}

  def runs(self) -> tuple:
    """The runs in order: robots × control × bins × physics points × learning points × seeds."""
    out: list[Run] = []
    for r in self.robots:
      for c in self.control:
        for b in self.bins:
          for point in self.physics_points():
            for learning in self.learning_points():
              for seed in self.seed_list:
                out.append(Run(len(out), r, c, b, seed, point, learning))
    return tuple(out)

  def cohorts(self) -> dict:
    """(robots, control, bins) -> the runs of that static shape, in order of first appearance."""
    out: dict = {}
    for run in self.runs():
      out.setdefault(run.cohort_key, []).append(run)
    return {k: tuple(v) for k, v in out.items()}

  def to_dict(self) -> dict:
    """The experiment as the nested dict a file would give (lists, a [physics] table)."""
    out = _plain(dataclasses.asdict(self))
    out["physics"] = {k: _plain(v) for k, v in self.physics}
    return out
