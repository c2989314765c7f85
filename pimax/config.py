"""Experiment configuration: one typed default, TOML files that override it.

An experiment is the product robots × control × bins × physics points × learning points ×
seeds. A `[physics]` value, a `[learning]` value (except `frozen`) or `sensor_noise` given as a
list is a sweep axis: every run carries its own value, and all values of an axis run in one
compiled program. `load(path, sets)` reads a file, applies `--set dotted.key=value` overrides
(values parsed as TOML), derives what the file leaves open (the metrics windows), validates
everything and returns an `Experiment`; any problem is a `ConfigError` whose one-line message
names the key, the value and what is allowed.

Nothing here imports JAX or MuJoCo: a bad file is rejected before either loads.
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
import json
import math
import pathlib
import tomllib
import typing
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


# ---------------------------------------------------------------------------- reading


def _fields(cls) -> dict[str, Any]:
  hints = typing.get_type_hints(cls)
  return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def _type_name(typ) -> str:
  return getattr(typ, "__name__", str(typ))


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
    raise ConfigError(f"{key}={value!r}: must be of type {_type_name(typ)}")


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


def deep_update(a: dict, b: dict) -> dict:
  """Merges nested dict b into a (in place) and returns a."""
  for k, v in b.items():
    if isinstance(v, dict) and isinstance(a.get(k), dict):
      deep_update(a[k], v)
    else:
      a[k] = v
  return a


def from_dict(data: dict) -> Experiment:
  """An Experiment from a (nested) dict of overrides: merged, derived, validated."""
  exp = Experiment()
  _merge(exp, copy.deepcopy(data))
  _derive(exp)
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
    deep_update(data, parse_set(item))
  return from_dict(data)


def with_sets(exp: Experiment, sets: list[str]) -> Experiment:
  """``exp`` with ``--set`` overrides applied (derived fields derived anew where unset)."""
  data = exp.to_dict()
  for item in sets:
    deep_update(data, parse_set(item))
  return from_dict(data)


def _derive(exp: Experiment) -> None:
  """Fills the metrics windows a file leaves open, so that `--set steps=200 --set chunk=100`
  works on any file: log_every divides chunk, coverage_window is a multiple of it."""
  m = exp.metrics
  if m.log_every is None and _is_int(exp.chunk) and exp.chunk > 0:
    m.log_every = math.gcd(exp.chunk, 1000)
  if m.coverage_window is None and _is_int(m.log_every) and m.log_every > 0 and _is_int(exp.steps):
    window = max(m.log_every, 1000 // m.log_every * m.log_every)
    m.coverage_window = max(m.log_every, min(window, exp.steps // m.log_every * m.log_every))


def _is_int(x) -> bool:
  return isinstance(x, int) and not isinstance(x, bool)


# ---------------------------------------------------------------------------- checking


def _positive_int(key, value, minimum=1):
  if not _is_int(value) or value < minimum:
    raise ConfigError(f"{key}={value!r}: must be an integer >= {minimum}")


def _axis_values(key: str, value) -> list:
  if isinstance(value, list):
    if not value:
      raise ConfigError(f"{key}=[]: a swept value must be a non-empty list")
    if len(set(map(repr, value))) != len(value):
      raise ConfigError(f"{key}={value!r}: has repeated entries")
    return value
  return [value]


def _number(key, v, minimum=None, below=None, integer=False):
  if isinstance(v, bool) or not isinstance(v, (int, float)) or (integer and not isinstance(v, int)):
    raise ConfigError(f"{key}={v!r}: must be {'an integer' if integer else 'a number'}")
  if minimum is not None and v < minimum:
    raise ConfigError(f"{key}={v!r}: must be >= {minimum}")
  if below is not None and not v < below:
    raise ConfigError(f"{key}={v!r}: must be < {below}")


def validate(exp: Experiment) -> None:
  for key in ("robots", "control", "bins"):
    value = getattr(exp, key)
    if not value:
      raise ConfigError(f"{key}={value!r}: must be a non-empty list")
    if len(set(map(str, value))) != len(value):
      raise ConfigError(f"{key}={value!r}: has repeated entries")
  if not isinstance(exp.name, str) or not exp.name or "/" in exp.name:
    raise ConfigError(f"name={exp.name!r}: must be a non-empty string without '/'")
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
  _positive_int("keep_checkpoints", exp.keep_checkpoints, 0)
  _positive_int("keep_period", exp.keep_period, 0)
  if exp.keep_period and exp.keep_period % exp.checkpoint_every:
    raise ConfigError(f"keep_period={exp.keep_period}: must be a multiple of checkpoint_every={exp.checkpoint_every}")
  if exp.steps % exp.chunk:
    raise ConfigError(f"steps={exp.steps}: must be a multiple of chunk={exp.chunk}")
  if exp.checkpoint_every % exp.chunk:
    raise ConfigError(f"checkpoint_every={exp.checkpoint_every}: must be a multiple of chunk={exp.chunk}")
  _validate_metrics(exp)
  if exp.impl not in IMPLS:
    raise ConfigError(f"impl={exp.impl!r}: allowed are {', '.join(map(repr, IMPLS))}")
  if exp.fuse not in FUSE:
    raise ConfigError(f"fuse={exp.fuse!r}: allowed are {', '.join(map(repr, FUSE))}")
  if exp.init.combine_split and exp.control != ["combined"]:
    raise ConfigError(f"init.combine_split=true with control={exp.control!r}: allowed only with "
                      f"control=['combined'] (the seeded controllers are combined)")
  if exp.init.combine_split and not exp.init.parent:
    raise ConfigError("init.combine_split=true needs init.parent (a results directory of split runs)")
  _validate_learning(exp)
  _validate_physics(exp)


def _validate_metrics(exp: Experiment) -> None:
  m = exp.metrics
  for key in ("log_every", "record_window", "coverage_window", "traj_every", "record_bins", "coverage_grid"):
    _positive_int(f"metrics.{key}", getattr(m, key))
  for key in ("traj_head", "traj_tail", "null_shifts"):
    _positive_int(f"metrics.{key}", getattr(m, key), 0)
  if not isinstance(m.streams, bool):
    raise ConfigError(f"metrics.streams={m.streams!r}: must be true or false")
  if exp.chunk % m.log_every:
    raise ConfigError(f"metrics.log_every={m.log_every}: must divide chunk={exp.chunk}")
  if m.coverage_window % m.log_every:
    raise ConfigError(f"metrics.coverage_window={m.coverage_window}: must be a multiple of "
                      f"metrics.log_every={m.log_every} (windows close at log points)")
  if m.coverage_window > exp.steps:
    raise ConfigError(f"metrics.coverage_window={m.coverage_window}: must be <= steps={exp.steps}")
  if m.record_bins > 255:
    raise ConfigError(f"metrics.record_bins={m.record_bins}: must be <= 255")


def _validate_learning(exp: Experiment) -> None:
  lr = exp.learning
  if not isinstance(lr.frozen, bool):
    raise ConfigError(f"learning.frozen={lr.frozen!r}: must be true or false (it cannot be swept)")
  n_a = max(exp.bins) ** 2 if "combined" in exp.control else max(exp.bins)
  for name in LEARNING_SWEEPABLE + ("sensor_noise",):
    key = name if name == "sensor_noise" else f"learning.{name}"
    for v in _axis_values(key, exp.sensor_noise if name == "sensor_noise" else getattr(lr, name)):
      if name == "schedule":
        if v not in SCHEDULES:
          raise ConfigError(f"learning.schedule={v!r}: allowed are {', '.join(SCHEDULES)}")
      elif name == "k0":
        _number(key, v, minimum=0, integer=True)
        if v >= 2**24:
          raise ConfigError(f"learning.k0={v}: must be < 2^24 (it is compared in float32)")
      elif name == "floor":
        _number(key, v, minimum=0, below=1.0 / n_a)
      else:
        _number(key, v, minimum=0)


def _validate_physics(exp: Experiment) -> None:
  types = chain_params.field_types()
  for key, value in exp.physics.items():
    if key not in types:
      raise ConfigError(f"physics.{key}: unknown key; allowed are {', '.join(types)}")
    if isinstance(value, list):
      if key in chain_params.STATIC:
        raise ConfigError(f"physics.{key}={value!r}: cannot be swept (it changes the program); "
                          f"sweepable are {', '.join(k for k in types if k not in chain_params.STATIC)}")
      _axis_values(f"physics.{key}", value)
      for v in value:
        _check_type(f"physics.{key}", v, types[key])
    else:
      _check_type(f"physics.{key}", value, types[key])
  for point in exp.physics_points():
    try:
      chain_params.validate(resolved_params(point))
    except ValueError as e:
      raise ConfigError(str(e))
  # One control period per experiment: it is the time axis of every metric and figure.
  dts = sorted({round(resolved_params(p).control_dt, 12) for p in exp.physics_points()})
  if len(dts) > 1:
    raise ConfigError(f"physics: timestep * substeps differs between sweep points ({dts} s); "
                      f"all runs of an experiment share one control period")


# ---------------------------------------------------------------------------- writing


def diff(a: dict, b: dict, prefix: str = "") -> list[str]:
  """'key: old -> new' for every leaf that differs between two nested dicts."""
  out = []
  for k in sorted(set(a) | set(b)):
    if isinstance(a.get(k), dict) and isinstance(b.get(k), dict):
      out += diff(a[k], b[k], prefix + k + ".")
    elif a.get(k) != b.get(k):
      out.append(f"{prefix}{k}: {a.get(k)!r} -> {b.get(k)!r}")
  return out


def dumps(data: dict) -> str:
  return json.dumps(data, indent=2, sort_keys=True)
