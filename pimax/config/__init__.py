"""Experiment configuration: one typed default, TOML files that override it.

An experiment is the product robots × control × bins × physics points × learning points ×
seeds. A `[physics]` value, a `[learning]` value (except `frozen`) or `sensor_noise` given as a
list is a sweep axis: every run carries its own value, and all values of an axis run in one
compiled program. `load(path, sets)` reads a file, applies `--set dotted.key=value` overrides
(values parsed as TOML), derives what the file leaves open (the metrics windows), validates
everything and returns a frozen `Experiment`; any problem is a `ConfigError` whose one-line
message names the key, the value and what is allowed. `with_values(exp, overrides)` and
`with_sets(exp, sets)` build a new experiment from one (nothing is ever changed in place).

Nothing here imports JAX or MuJoCo: a bad file is rejected before either loads.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import pathlib
import tomllib
from collections.abc import Sequence

from pimax.config.checks import _check_type, _fields, did_you_mean, validate
from pimax.config.limits import check_memory
from pimax.config.schema import (
  CONTROL,
  FUSE,
  IMPLS,
  LEARNING_SWEEPABLE,
  PER_RUN,
  SCHEDULES,
  SCHEMA_VERSION,
  SIMULATORS,
  CohortShape,
  ConfigError,
  Experiment,
  Init,
  Learning,
  LearningPoint,
  Metrics,
  Run,
  _plain,
  controllers,
  dotted,
  label,
  resolved_params,
  sensor_states,
)

__all__ = [
  "check_memory",
  "CONTROL",
  "FUSE",
  "IMPLS",
  "SIMULATORS",
  "LEARNING_SWEEPABLE",
  "PER_RUN",
  "SCHEDULES",
  "SCHEMA_VERSION",
  "CohortShape",
  "ConfigError",
  "Experiment",
  "Init",
  "Learning",
  "LearningPoint",
  "Metrics",
  "Run",
  "controllers",
  "dotted",
  "label",
  "resolved_params",
  "sensor_states",
  "validate",
  "load",
  "from_dict",
  "parse_parent",
  "with_sets",
  "with_values",
  "parse_set",
  "deep_update",
  "diff",
  "dumps",
]


def _merge(cls, base: dict, data: dict, prefix: str = "") -> dict:
  """``base`` (a plain dict of ``cls``'s fields) with the (nested) overrides ``data`` applied,
  every key and type checked against ``cls``."""
  fields = _fields(cls)
  out = dict(base)
  for key, value in data.items():
    full = prefix + key
    if key not in fields:
      raise ConfigError(f"{full}: unknown key{did_you_mean(key, fields)}; allowed are {', '.join(fields)}")
    typ = fields[key]
    if dataclasses.is_dataclass(typ):
      if not isinstance(value, dict):
        raise ConfigError(f"{full}={value!r}: must be a table [{full}]")
      out[key] = _merge(typ, base[key], value, full + ".")
    elif key == "physics":
      if not isinstance(value, dict):
        raise ConfigError(f"{full}={value!r}: must be a table [physics]")
      out[key] = dict(base[key], **value)
    else:
      _check_type(full, value, typ)
      out[key] = value
  return out


def _build(data: dict) -> Experiment:
  """A frozen, validated Experiment from a merged plain dict (`Experiment.__post_init__`
  normalises it: the [physics] table sorted by field, so the physics points and the runs come
  in one order whether the experiment was read from its file or from config.json)."""
  kw = {k: v for k, v in data.items() if k not in ("learning", "metrics", "init")}
  return Experiment(**kw, learning=Learning(**data["learning"]), metrics=Metrics(**data["metrics"]),
                    init=Init(**data["init"]))


def _defaults() -> dict:
  """Experiment's field defaults as the nested dict a file would give (the metrics windows
  still open: `from_dict` merges a file over this, and the windows are derived after)."""
  base = {f.name: (dataclasses.asdict(f.default)
                   if dataclasses.is_dataclass(f.default) and not isinstance(f.default, type) else f.default)
          for f in dataclasses.fields(Experiment)}
  base["physics"] = {}
  return _plain(base)


def parse_set(item: str) -> dict:
  """'a.b=1' -> {'a': {'b': 1}}, the value parsed as a TOML value."""
  if "=" not in item:
    raise ConfigError(f"--set {item!r}: expected dotted.key=value")
  key, raw = item.split("=", 1)
  try:
    value = tomllib.loads(f"v = {raw}")["v"]
  except tomllib.TOMLDecodeError as e:
    raise ConfigError(f"--set {item!r}: {raw!r} is not a TOML value (strings need quotes: '\"floored\"')") from e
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
  return _build(_merge(Experiment, _defaults(), copy.deepcopy(data)))


def load(path: str | pathlib.Path | None, sets: Sequence[str] = ()) -> Experiment:
  data: dict = {}
  if path is not None:
    path = pathlib.Path(path)
    if path.is_dir():
      raise ConfigError(f"config file {str(path)!r} is a directory; name one of its files, e.g. "
                        f"{str(path / 'default.toml')!r}" if (path / "default.toml").is_file() else
                        f"config file {str(path)!r} is a directory, not an experiment file (TOML)")
    if not path.is_file():
      raise ConfigError(f"config file {str(path)!r} does not exist")
    try:
      data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as e:
      raise ConfigError(f"{path}: not valid TOML ({e})") from e
    except UnicodeDecodeError as e:
      raise ConfigError(f"{path}: not UTF-8 text (byte {e.start}: {e.reason}); an experiment file is TOML, "
                        f"which is UTF-8") from e
    data.setdefault("name", path.stem)
  for item in sets:
    deep_update(data, parse_set(item))
  return from_dict(data)


def with_values(exp: Experiment, overrides: dict) -> Experiment:
  """A new experiment: ``exp`` with the nested ``overrides`` applied (the metrics windows
  derived anew where the overrides leave them unset)."""
  return from_dict(deep_update(exp.to_dict(), copy.deepcopy(overrides)))


def with_sets(exp: Experiment, sets: list[str]) -> Experiment:
  """``exp`` with ``--set`` overrides applied."""
  overrides: dict = {}
  for item in sets:
    deep_update(overrides, parse_set(item))
  return with_values(exp, overrides)


def parse_parent(spec: str) -> tuple[pathlib.Path, int | None]:
  """'DIR' or 'DIR@STEP' (init.parent, --from) -> (DIR, STEP or None: the latest checkpoint)."""
  if "@" in spec:
    d, s = spec.rsplit("@", 1)
    try:
      return pathlib.Path(d), int(s)
    except ValueError as e:
      raise ConfigError(f"--from {spec!r}: the part after @ must be a step number") from e
  return pathlib.Path(spec), None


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
