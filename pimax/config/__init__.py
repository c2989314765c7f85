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
import json
import math
import pathlib
import tomllib

from pimax.config.checks import _check_type, _fields, _is_int, validate
from pimax.config.schema import (CONTROL, FUSE, IMPLS, LEARNING_SWEEPABLE, SCHEDULES, SCHEMA_VERSION, ConfigError,
                                 Experiment, Init, Learning, Metrics, resolved_params)

__all__ = ["CONTROL", "FUSE", "IMPLS", "LEARNING_SWEEPABLE", "SCHEDULES", "SCHEMA_VERSION", "ConfigError",
           "Experiment", "Init", "Learning", "Metrics", "resolved_params", "validate", "load", "from_dict",
           "with_sets", "parse_set", "deep_update", "diff", "dumps"]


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
