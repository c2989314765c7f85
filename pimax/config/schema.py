"""The typed experiment: one default for every key (docs/method.md says what they mean).

Plain Python: nothing here imports JAX or MuJoCo.
"""

from __future__ import annotations

import dataclasses
import itertools
from typing import Any

from pimax.chain import params as chain_params

SCHEMA_VERSION = 2  # of config.json; 1 had no version (and other physics defaults)
SCHEDULES = ("harmonic", "floored", "warm", "warm_floored", "constant")
CONTROL = ("split", "combined")
IMPLS = ("auto", "jax", "warp")
FUSE = ("auto", "none", "length", "world")
LEARNING_SWEEPABLE = ("schedule", "eta_min", "eta0", "k0", "floor")


class ConfigError(ValueError):
  pass


@dataclasses.dataclass
class Learning:
  """Learning-rate schedule eta_k and alpha's floor (docs/method.md §1). Any field but `frozen`
  may be a list: a sweep axis inside one program."""

  schedule: Any = "harmonic"  # harmonic | floored | warm | warm_floored | constant
  eta_min: Any = 1e-3  # floored, warm_floored: eta never below this
  eta0: Any = 0.1  # warm, warm_floored, constant: the starting (or constant) eta
  k0: Any = 1000  # warm, warm_floored: updates at eta0 before the harmonic decay
  floor: Any = 1e-6  # alpha entries are clamped to >= floor and rows renormalised
  frozen: bool = False  # act with the policy, learn nothing (analysis runs, branches)


@dataclasses.dataclass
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


@dataclasses.dataclass
class Init:
  """Where runs start. Empty `parent`: afresh. Else a results directory[@step] (as --from)."""

  parent: str = ""
  combine_split: bool = False  # seed combined controllers from the parent's split ones (method §2)
  fresh_physics: bool = False  # copy only the learners (and keys), start the physics afresh


@dataclasses.dataclass
class Experiment:
  name: str = "default"
  robots: list = dataclasses.field(default_factory=lambda: [1])
  control: list = dataclasses.field(default_factory=lambda: ["split"])
  bins: list = dataclasses.field(default_factory=lambda: [4])
  seeds: Any = 4  # an int n (seeds 0..n-1) or a list of ints
  steps: int = 20_000
  chunk: int = 1000  # control steps per call of the compiled program
  checkpoint_every: int = 10_000
  keep_checkpoints: int = 3  # the newest checkpoints kept; 0 keeps every one
  keep_period: int = 0  # also keep every checkpoint at a multiple of this step (branch points); 0: none
  sensor_noise: Any = 0.0  # sd of Gaussian noise on each sensor value before binning; a list sweeps
  impl: str = "auto"  # MJX implementation: "jax", "warp", or "auto" (warp on a GPU, jax on a CPU)
  fuse: str = "auto"  # "none": a program per cohort; "length": one program, one MJX batch per chain
  #                      length; "world": chains of every length in one MJX world; "auto": world on
  #                      a GPU (latency-bound), length on a CPU (throughput-bound)
  warp_graph: bool = True  # impl warp: a control step's substeps in one FFI call and captured graph
  warp_deterministic: bool = False  # impl warp: run-to-run deterministic atomics (bitwise on a GPU, ~9x slower)
  learning: Learning = dataclasses.field(default_factory=Learning)
  metrics: Metrics = dataclasses.field(default_factory=Metrics)
  init: Init = dataclasses.field(default_factory=Init)
  physics: dict = dataclasses.field(default_factory=dict)  # ChainParams overrides; lists sweep

  # ------------------------------------------------------------------ derived
  @property
  def seed_list(self) -> list[int]:
    return list(range(self.seeds)) if isinstance(self.seeds, int) else list(self.seeds)

  def physics_axes(self) -> dict[str, list]:
    return {k: v for k, v in self.physics.items() if isinstance(v, list)}

  def physics_points(self) -> list[dict]:
    """Every combination of the physics axes, as override dicts (fixed values included)."""
    fixed = {k: v for k, v in self.physics.items() if not isinstance(v, list)}
    axes = self.physics_axes()
    return [dict(fixed, **dict(zip(axes, combo))) for combo in itertools.product(*axes.values())]

  def learning_values(self) -> dict[str, Any]:
    """The per-run learning values (and sensor_noise) by dotted key; lists are sweep axes."""
    out = {f"learning.{k}": getattr(self.learning, k) for k in LEARNING_SWEEPABLE}
    out["sensor_noise"] = self.sensor_noise
    return out

  def learning_axes(self) -> dict[str, list]:
    return {k: v for k, v in self.learning_values().items() if isinstance(v, list)}

  def learning_points(self) -> list[dict]:
    """Every combination of the learning axes: dicts of schedule, eta_min, eta0, k0, floor,
    sensor_noise (plain names)."""
    values = {k.split(".")[-1]: (v if isinstance(v, list) else [v]) for k, v in self.learning_values().items()}
    return [dict(zip(values, combo)) for combo in itertools.product(*values.values())]

  def sweep_axes(self) -> dict[str, list]:
    """Every sweep axis by dotted key (physics.*, learning.*, sensor_noise)."""
    return {**{f"physics.{k}": v for k, v in self.physics_axes().items()}, **self.learning_axes()}

  def to_dict(self) -> dict:
    return dataclasses.asdict(self)


def resolved_params(point: dict) -> chain_params.ChainParams:
  """The full ChainParams of a physics point (override dict)."""
  return chain_params.ChainParams(**point)
