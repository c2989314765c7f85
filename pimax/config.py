"""Experiment configuration: one typed default, TOML files that override it.

An experiment is the cartesian product robots × control × bins × seeds ×
physics axes (a `[physics]` value given as a list). `load(path, sets)` reads
a file, applies `--set dotted.key=value` overrides (values parsed as TOML),
validates everything and returns an `Experiment`; any problem is a
`ConfigError` whose one-line message names the key, the value and what is
allowed, raised before anything is written.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import pathlib
import tomllib
import typing
from typing import Any

from pimax import schedules
from pimax.world import chain


class ConfigError(ValueError):
  pass


@dataclasses.dataclass
class Learning:
  schedule: str = "harmonic"  # one of pimax.schedules.NAMES
  eta_min: float = 1e-3  # floored, warm_floored
  eta0: float = 0.1  # warm, warm_floored, constant
  k0: int = 1000  # warm, warm_floored
  floor: float = 1e-6  # alpha clamp (pimax.rule.clamp_rows)
  frozen: bool = False  # act with the policy, learn nothing (analysis runs, branches)


@dataclasses.dataclass
class Metrics:
  log_every: int = 1000  # control steps between intrinsic-PI / coverage-entropy samples
  record_window: int = 500_000  # last steps whose 30-bin sensor stream gives recorded-data PI
  record_bins: int = 30  # bins per wheel for recorded-data PI
  coverage_grid: int = 20  # the arena is cut into grid × grid patches
  coverage_window: int = 1000  # control steps per windowed-coverage-entropy window
  traj_head: int = 6000  # first control steps of the centre robot's path kept (10 min)
  traj_tail: int = 60000  # last control steps kept (100 min)
  traj_every: int = 1  # keep every n-th position of head and tail
  streams: bool = False  # also save every step's sensors and centre position (debug, short runs)


@dataclasses.dataclass
class Init:
  """Where runs start. Empty `parent`: afresh. Else a results directory[@step] (as --from)."""

  parent: str = ""
  combine_split: bool = False  # seed combined controllers from the parent's split ones (SPEC §2)
  fresh_physics: bool = False  # copy only the learners (and keys), start the physics afresh


@dataclasses.dataclass
class Experiment:
  name: str = "default"
  robots: list = dataclasses.field(default_factory=lambda: [1])
  control: list = dataclasses.field(default_factory=lambda: ["split"])
  bins: list = dataclasses.field(default_factory=lambda: [4])
  seeds: Any = 4  # an int n (seeds 0..n-1) or a list of ints
  steps: int = 20_000
  chunk: int = 1000
  checkpoint_every: int = 10_000
  keep_checkpoints: int = 3
  sensor_noise: float = 0.0  # sd of Gaussian noise on each sensor value before binning
  impl: str = "jax"  # MJX implementation: "jax" or "warp" (fast on a CUDA GPU; runs, slowly, on CPU)
  fuse: bool = True  # all cohorts in one program, cohorts of one chain length in one MJX batch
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
    """Every combination of the physics axes, as full override dicts."""
    fixed = {k: v for k, v in self.physics.items() if not isinstance(v, list)}
    axes = self.physics_axes()
    return [dict(fixed, **dict(zip(axes, combo))) for combo in itertools.product(*axes.values())]

  def to_dict(self) -> dict:
    return dataclasses.asdict(self)


# Static fields change the program, not just numbers in it: they cannot be swept. (arena_side
# also sets the coverage grid, which is one per cohort.)
STATIC_PHYSICS = ("substeps", "iterations", "ls_iterations", "solver", "integrator", "arena_side")
CONTROL = ("split", "combined")
IMPL = ("jax", "warp")


def _fields(cls) -> dict[str, type]:
  hints = typing.get_type_hints(cls)
  return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def _check_type(key: str, value, typ):
  if typ is Any:
    return
  if typ is float and isinstance(value, int) and not isinstance(value, bool):
    return
  if typ is list:
    if not isinstance(value, list):
      raise ConfigError(f"{key}={value!r}: must be a list")
    return
  if typ is int and isinstance(value, bool) or not isinstance(value, typ):
    raise ConfigError(f"{key}={value!r}: must be of type {typ.__name__}")


def _merge(target, data: dict, prefix: str = ""):
  """Applies a (nested) dict of overrides onto a dataclass instance, checking keys and types."""
  fields = _fields(type(target))
  for key, value in data.items():
    full = prefix + key
    if key not in fields:
      raise ConfigError(f"{full}: unknown key; allowed are {', '.join(fields)}")
    typ = fields[key]
    if dataclasses.is_dataclass(typ):
      if not isinstance(value, dict):
        raise ConfigError(f"{full}={value!r}: must be a table [{full}]")
      _merge(getattr(target, key), value, full + ".")
    elif key == "physics":
      if not isinstance(value, dict):
        raise ConfigError(f"{full}={value!r}: must be a table [physics]")
      target.physics.update(value)
    else:
      _check_type(full, value, typ)
      setattr(target, key, value)


def parse_set(item: str) -> dict:
  """'a.b=1' -> {'a': {'b': 1}}, the value parsed as a TOML value."""
  if "=" not in item:
    raise ConfigError(f"--set {item!r}: expected dotted.key=value")
  key, raw = item.split("=", 1)
  try:
    value = tomllib.loads(f"v = {raw}")["v"]
  except tomllib.TOMLDecodeError:
    raise ConfigError(f"--set {item!r}: {raw!r} is not a TOML value (strings need quotes: '\"floored\"')")
  out: dict = {}
  node = out
  parts = key.strip().split(".")
  for part in parts[:-1]:
    node = node.setdefault(part, {})
  node[parts[-1]] = value
  return out


def _deep_update(a: dict, b: dict):
  for k, v in b.items():
    if isinstance(v, dict) and isinstance(a.get(k), dict):
      _deep_update(a[k], v)
    else:
      a[k] = v


def from_dict(data: dict) -> Experiment:
  exp = Experiment()
  _merge(exp, data)
  validate(exp)
  return exp


def load(path: str | pathlib.Path | None, sets: list[str] = ()) -> Experiment:
  data: dict = {}
  if path is not None:
    path = pathlib.Path(path)
    if not path.is_file():
      raise ConfigError(f"config file {str(path)!r} does not exist")
    try:
      data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
      raise ConfigError(f"{path}: not valid TOML ({e})")
    data.setdefault("name", path.stem)
  for item in sets:
    _deep_update(data, parse_set(item))
  return from_dict(data)


def _positive_int(key, value, minimum=1):
  if not isinstance(value, int) or isinstance(value, bool) or value < minimum:
    raise ConfigError(f"{key}={value!r}: must be an integer >= {minimum}")


def validate(exp: Experiment) -> None:
  for key in ("robots", "control", "bins"):
    value = getattr(exp, key)
    if not value:
      raise ConfigError(f"{key}={value!r}: must be a non-empty list")
    if len(set(map(str, value))) != len(value):
      raise ConfigError(f"{key}={value!r}: has repeated entries")
  for r in exp.robots:
    _positive_int("robots", r)
  for c in exp.control:
    if c not in CONTROL:
      raise ConfigError(f"control={c!r}: allowed are {', '.join(map(repr, CONTROL))}")
  for b in exp.bins:
    _positive_int("bins", b, 2)
    if b > 255:
      raise ConfigError(f"bins={b}: must be <= 255")
  if "combined" in exp.control and max(exp.bins) > 8:
    raise ConfigError(f"bins={max(exp.bins)} with control='combined': allowed are bins <= 8 "
                      f"(a combined controller's delta has bins^6 entries)")
  if isinstance(exp.seeds, bool) or not isinstance(exp.seeds, (int, list)):
    raise ConfigError(f"seeds={exp.seeds!r}: must be an int n (seeds 0..n-1) or a list of ints")
  if isinstance(exp.seeds, int):
    _positive_int("seeds", exp.seeds)
  else:
    if not exp.seeds:
      raise ConfigError("seeds=[]: must be a non-empty list")
    for s in exp.seeds:
      _positive_int("seeds", s, 0)
    if len(set(exp.seeds)) != len(exp.seeds):
      raise ConfigError(f"seeds={exp.seeds!r}: has repeated entries")
  _positive_int("steps", exp.steps)
  _positive_int("chunk", exp.chunk)
  _positive_int("checkpoint_every", exp.checkpoint_every)
  _positive_int("keep_checkpoints", exp.keep_checkpoints)
  m = exp.metrics
  if exp.steps % exp.chunk:
    raise ConfigError(f"steps={exp.steps}: must be a multiple of chunk={exp.chunk}")
  if exp.checkpoint_every % exp.chunk:
    raise ConfigError(f"checkpoint_every={exp.checkpoint_every}: must be a multiple of chunk={exp.chunk}")
  for key in ("log_every", "record_window", "coverage_window", "traj_every", "record_bins", "coverage_grid"):
    _positive_int(f"metrics.{key}", getattr(m, key))
  for key in ("traj_head", "traj_tail"):
    _positive_int(f"metrics.{key}", getattr(m, key), 0)
  if exp.chunk % m.log_every:
    raise ConfigError(f"metrics.log_every={m.log_every}: must divide chunk={exp.chunk}")
  if m.coverage_window % m.log_every:
    raise ConfigError(f"metrics.coverage_window={m.coverage_window}: must be a multiple of "
                      f"metrics.log_every={m.log_every} (windows close at log points)")
  if m.coverage_window > exp.steps:
    raise ConfigError(f"metrics.coverage_window={m.coverage_window}: must be <= steps={exp.steps}")
  if m.record_bins > 255:
    raise ConfigError(f"metrics.record_bins={m.record_bins}: must be <= 255")
  if exp.sensor_noise < 0:
    raise ConfigError(f"sensor_noise={exp.sensor_noise}: must be >= 0")
  if exp.impl not in IMPL:
    raise ConfigError(f"impl={exp.impl!r}: allowed are {', '.join(map(repr, IMPL))}")
  if exp.init.combine_split and exp.control != ["combined"]:
    raise ConfigError(f"init.combine_split=true with control={exp.control!r}: allowed only with "
                      f"control=['combined'] (the seeded controllers are combined)")
  if exp.init.combine_split and not exp.init.parent:
    raise ConfigError("init.combine_split=true needs init.parent (a results directory of split runs)")
  lr = exp.learning
  if lr.schedule not in schedules.NAMES:
    raise ConfigError(f"learning.schedule={lr.schedule!r}: allowed are {', '.join(schedules.NAMES)}")
  if not 0 <= lr.floor < 1.0 / (max(exp.bins) ** 2 if "combined" in exp.control else max(exp.bins)):
    raise ConfigError(f"learning.floor={lr.floor}: must be >= 0 and < 1/A")
  # Physics: known fields, right types, lists non-empty, static fields not swept.
  pfields = _fields(chain.ChainParams)
  for key, value in exp.physics.items():
    if key not in pfields:
      raise ConfigError(f"physics.{key}: unknown key; allowed are {', '.join(pfields)}")
    if isinstance(value, list):
      if key in STATIC_PHYSICS:
        raise ConfigError(f"physics.{key}={value!r}: cannot be swept (it changes the program); "
                          f"sweepable are {', '.join(k for k in pfields if k not in STATIC_PHYSICS)}")
      if not value:
        raise ConfigError(f"physics.{key}=[]: a swept value must be a non-empty list")
      for v in value:
        _check_type(f"physics.{key}", v, pfields[key])
    else:
      _check_type(f"physics.{key}", value, pfields[key])
  for point in exp.physics_points():
    try:
      chain.validate(chain.ChainParams(**point))
    except ValueError as e:
      raise ConfigError(str(e))


def params_of(point: dict) -> chain.ChainParams:
  return chain.ChainParams(**point)


def dumps(exp: Experiment, **extra) -> str:
  return json.dumps(dict(exp.to_dict(), **extra), indent=2, sort_keys=True)
