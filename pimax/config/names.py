"""The names and plain helpers every part of the config shares (no dataclass here: `schema`
holds the typed experiment, `checks` its validation, and both import this)."""

from __future__ import annotations

from pimax.chain import params as chain_params
from pimax.core.kinds import SCHEDULES as SCHEDULES  # re-exported: the config names them

SCHEMA_VERSION = 2  # of config.json; 1 had no version (and other physics defaults)
CONTROL = ("split", "combined")
SIMULATORS = ("auto", "mujoco", "mjx")
IMPLS = ("auto", "jax", "warp")
FUSE = ("auto", "none", "length", "world")
GRADIENTS = ("paper", "exact")  # learning.gradient: the study's F, or dJ/dalpha through the stationary p
LEARNING_SWEEPABLE = ("schedule", "eta_min", "eta0", "k0", "floor")
# A run's own values (a list of any of them sweeps): the learning schedule and floor, and the
# sensor noise, which sits at the top level of a file.
PER_RUN = LEARNING_SWEEPABLE + ("sensor_noise",)


def dotted(name: str) -> str:
  """The key of a per-run value in a file and in --set: 'learning.eta0', 'sensor_noise'."""
  return "sensor_noise" if name == "sensor_noise" else f"learning.{name}"


class ConfigError(ValueError):
  pass


def frozen_value(value):
  """Lists as tuples, recursively."""
  if isinstance(value, (list, tuple)):
    return tuple(frozen_value(v) for v in value)
  return value


def _plain(x):
  """Tuples as lists, recursively (the JSON and TOML form)."""
  if isinstance(x, dict):
    return {k: _plain(v) for k, v in x.items()}
  if isinstance(x, (list, tuple)):
    return [_plain(v) for v in x]
  return x


def resolved_params(point) -> chain_params.ChainParams:
  """The full ChainParams of a physics point (override pairs or a dict)."""
  return chain_params.ChainParams(**dict(point))
