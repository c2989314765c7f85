"""Checks of an Experiment: every problem is a ConfigError whose one line names the key, the
value (as a file writes it: a list, not a tuple) and what is allowed. Plain Python: physics
checks run on the parameters, not a model.
"""

from __future__ import annotations

import dataclasses
import difflib
import typing
from typing import TYPE_CHECKING, Any

from pimax.chain import params as chain_params
from pimax.config import limits
from pimax.config.names import (
  CONTROL,
  FUSE,
  GRADIENTS,
  IMPLS,
  PER_RUN,
  SCHEDULES,
  SIMULATORS,
  ConfigError,
  _plain,
  dotted,
  resolved_params,
)

if TYPE_CHECKING:
  from pimax.config.schema import Experiment  # schema imports this module

# (An `Experiment` in the annotations is pimax.config.schema's, which imports this module.)


def _fields(cls) -> dict[str, Any]:
  hints = typing.get_type_hints(cls)
  return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def _r(value) -> str:
  """A value as the file wrote it (tuples shown as lists)."""
  return repr(_plain(value))


def _type_name(typ) -> str:
  return getattr(typ, "__name__", str(typ))


def _check_type(key: str, value, typ):
  if typ is Any:
    return
  if typ is float and isinstance(value, int) and not isinstance(value, bool):
    return
  if typ is tuple:
    if not isinstance(value, (list, tuple)):
      raise ConfigError(f"{key}={_r(value)}: must be a list")
    return
  if typ is int and isinstance(value, bool) or not isinstance(value, typ):
    raise ConfigError(f"{key}={_r(value)}: must be of type {_type_name(typ)}")


def _is_int(x) -> bool:
  return isinstance(x, int) and not isinstance(x, bool)


def _positive_int(key, value, minimum=1):
  if not _is_int(value) or value < minimum:
    raise ConfigError(f"{key}={_r(value)}: must be an integer >= {minimum}")


def _axis_values(key: str, value) -> tuple:
  if isinstance(value, tuple):
    if not value:
      raise ConfigError(f"{key}=[]: a swept value must be a non-empty list")
    if len(set(map(repr, value))) != len(value):
      raise ConfigError(f"{key}={_r(value)}: has repeated entries")
    return value
  return (value,)


def _number(key, v, minimum=None, below=None, integer=False):
  if isinstance(v, bool) or not isinstance(v, (int, float)) or (integer and not isinstance(v, int)):
    raise ConfigError(f"{key}={_r(v)}: must be {'an integer' if integer else 'a number'}")
  if minimum is not None and v < minimum:
    raise ConfigError(f"{key}={_r(v)}: must be >= {minimum}")
  if below is not None and not v < below:
    raise ConfigError(f"{key}={_r(v)}: must be < {below}")


def _validate_seeds(exp: Experiment) -> None:
  if isinstance(exp.seeds, bool) or not isinstance(exp.seeds, (int, tuple)):
    raise ConfigError(f"seeds={_r(exp.seeds)}: must be an int n (seeds 0..n-1) or a list of ints")
  if isinstance(exp.seeds, int):
    _positive_int("seeds", exp.seeds)
  else:
    if not exp.seeds:
      raise ConfigError("seeds=[]: must be a non-empty list")
    for s in exp.seeds:
      _positive_int("seeds", s, 0)
    if len(set(exp.seeds)) != len(exp.seeds):
      raise ConfigError(f"seeds={_r(exp.seeds)}: has repeated entries")


def _validate_simulator(exp: Experiment) -> None:
  if exp.simulator not in SIMULATORS:
    raise ConfigError(f"simulator={_r(exp.simulator)}: allowed are {', '.join(map(repr, SIMULATORS))}")
  if exp.impl not in IMPLS:
    raise ConfigError(f"impl={_r(exp.impl)}: allowed are {', '.join(map(repr, IMPLS))}")
  if exp.simulator == "mujoco" and exp.impl != "auto":
    raise ConfigError(f"impl={_r(exp.impl)} with simulator='mujoco': impl picks MJX's implementation; allowed with "
                      f"the mujoco simulator is only impl='auto' (or set simulator='mjx')")
  if exp.fuse not in FUSE:
    raise ConfigError(f"fuse={_r(exp.fuse)}: allowed are {', '.join(map(repr, FUSE))}")


def validate(exp: Experiment) -> None:
  for key in ("robots", "control", "bins"):
    value = getattr(exp, key)
    if not value:
      raise ConfigError(f"{key}={_r(value)}: must be a non-empty list")
    if len(set(map(str, value))) != len(value):
      raise ConfigError(f"{key}={_r(value)}: has repeated entries")
  if not isinstance(exp.name, str) or not exp.name or "/" in exp.name:
    raise ConfigError(f"name={_r(exp.name)}: must be a non-empty string without '/'")
  for r in exp.robots:
    _positive_int("robots", r)
  for c in exp.control:
    if c not in CONTROL:
      raise ConfigError(f"control={_r(c)}: allowed are {', '.join(map(repr, CONTROL))}")
  for b in exp.bins:
    _positive_int("bins", b, 2)
    if b > 255:
      raise ConfigError(f"bins={b}: must be <= 255")
  if "combined" in exp.control and max(exp.bins) > 8:
    raise ConfigError(f"bins={max(exp.bins)} with control='combined': allowed are bins <= 8 "
                      f"(a combined controller's delta has bins^6 entries)")
  _validate_seeds(exp)
  _positive_int("steps", exp.steps)
  _positive_int("chunk", exp.chunk)
  _positive_int("checkpoint_every", exp.checkpoint_every)
  _positive_int("keep_checkpoints", exp.keep_checkpoints, 0)
  _positive_int("keep_period", exp.keep_period, 0)
  if exp.keep_period and exp.keep_period % exp.checkpoint_every:
    raise ConfigError(_keep_period_error(exp))
  if exp.steps % exp.chunk:
    raise ConfigError(f"steps={exp.steps}: must be a multiple of chunk={exp.chunk}")
  if exp.checkpoint_every % exp.chunk:
    raise ConfigError(f"checkpoint_every={exp.checkpoint_every}: must be a multiple of chunk={exp.chunk}")
  _validate_metrics(exp)
  _validate_simulator(exp)
  if exp.init.combine_split and exp.control != ("combined",):
    raise ConfigError(f"init.combine_split=true with control={_r(exp.control)}: allowed only with "
                      f"control=['combined'] (the seeded controllers are combined)")
  if exp.init.combine_split and not exp.init.parent:
    raise ConfigError("init.combine_split=true needs init.parent (a results directory of split runs)")
  _validate_learning(exp)
  _validate_physics(exp)
  limits.check_world(exp)


def _keep_period_error(exp: Experiment) -> str:
  """keep_period against checkpoint_every, with the `--set` that mends it (a file's keep_period
  often meets a checkpoint_every changed on the command line)."""
  every, period = exp.checkpoint_every, exp.keep_period
  up = -(-period // every) * every
  return (f"keep_period={period}: must be a multiple of checkpoint_every={every}; add --set keep_period={up} "
          f"(the nearest multiple above) or --set keep_period=0 (keep no extra checkpoints)")


def _validate_metrics(exp: Experiment) -> None:
  m = exp.metrics
  for key in ("log_every", "record_window", "coverage_window", "traj_every", "record_bins", "coverage_grid"):
    _positive_int(f"metrics.{key}", getattr(m, key))
  for key in ("traj_head", "traj_tail", "null_shifts"):
    _positive_int(f"metrics.{key}", getattr(m, key), 0)
  if not isinstance(m.streams, bool):
    raise ConfigError(f"metrics.streams={_r(m.streams)}: must be true or false")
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
    raise ConfigError(f"learning.frozen={_r(lr.frozen)}: must be true or false (it cannot be swept)")
  if isinstance(lr.gradient, tuple):
    raise ConfigError(f"learning.gradient={_r(lr.gradient)}: one value per experiment (it is static in the compiled "
                      f"program, so it cannot be swept); run each as its own directory and `report --with` them")
  if lr.gradient not in GRADIENTS:
    raise ConfigError(f"learning.gradient={_r(lr.gradient)}: allowed are {', '.join(GRADIENTS)}")
  n_a = max(exp.bins) ** 2 if "combined" in exp.control else max(exp.bins)
  values = exp.per_run_values()
  for name in PER_RUN:
    key = dotted(name)
    for v in _axis_values(key, values[key]):
      if name == "schedule":
        if v not in SCHEDULES:
          raise ConfigError(f"learning.schedule={_r(v)}: allowed are {', '.join(SCHEDULES)}")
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
  for key, value in exp.physics:
    if key not in types:
      raise ConfigError(f"physics.{key}: unknown key{did_you_mean(key, types)}; allowed are {', '.join(types)}")
    if isinstance(value, tuple):
      if key in chain_params.STATIC:
        raise ConfigError(f"physics.{key}={_r(value)}: cannot be swept (it changes the program); "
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
      raise ConfigError(str(e)) from e
  # One control period per experiment: it is the time axis of every metric and figure.
  dts = sorted({round(resolved_params(p).control_dt, 12) for p in exp.physics_points()})
  if len(dts) > 1:
    raise ConfigError(f"physics: timestep * substeps differs between sweep points ({dts} s); "
                      f"all runs of an experiment share one control period")


def did_you_mean(key: str, allowed) -> str:
  """' (did you mean 'seeds'?)' for a key close to an allowed one, else ''."""
  close = difflib.get_close_matches(key, list(allowed), n=1)
  return f" (did you mean {close[0]!r}?)" if close else ""
