"""Learning-rate schedules eta_k of SPEC.md §1.

Each is a pure function of the update index ``k`` (the k-th sample, i.e.
``state.n + 1`` before the update) and its parameters, jit-able, returning a
float32 scalar. ``harmonic`` is the paper's default.
"""

from __future__ import annotations

import jax.numpy as jnp

NAMES = ("harmonic", "floored", "warm", "warm_floored", "constant")


def harmonic(k):
  """eta_k = 1 / (k + 1)."""
  return 1.0 / (jnp.asarray(k, jnp.float32) + 1.0)


def floored(k, eta_min: float = 1e-3):
  """eta_k = max(1 / (k + 1), eta_min)."""
  return jnp.maximum(harmonic(k), eta_min)


def warm(k, eta0: float = 0.1, k0: int = 1000):
  """Constant eta0 for k < k0, then eta0 / (k - k0 + 1): harmonic decay from eta0.

  SPEC says "1/(k-k0+1)-style"; we scale it by eta0 so the schedule is
  continuous at k0 rather than jumping up to 1.
  """
  kf = jnp.asarray(k, jnp.float32)
  return jnp.where(kf < k0, jnp.float32(eta0), eta0 / (kf - k0 + 1.0))


def warm_floored(k, eta0: float = 0.1, k0: int = 1000, eta_min: float = 1e-3):
  """`warm`, never below eta_min."""
  return jnp.maximum(warm(k, eta0, k0), eta_min)


def constant(k, eta0: float = 0.1):
  """eta_k = eta0."""
  return jnp.full(jnp.shape(k), eta0, jnp.float32)


_PARAMS = {
    "harmonic": (),
    "floored": ("eta_min",),
    "warm": ("eta0", "k0"),
    "warm_floored": ("eta0", "k0", "eta_min"),
    "constant": ("eta0",),
}


def make(name: str, **params):
  """Returns ``eta(k)`` for a schedule by name, with only its own parameters.

  Raises:
    ValueError: naming the bad schedule or parameter and what is allowed.
  """
  if name not in _PARAMS:
    raise ValueError(f"learning.schedule={name!r}: allowed are {', '.join(NAMES)}")
  fn = globals()[name]
  kw = {key: params[key] for key in _PARAMS[name] if key in params}
  return lambda k: fn(k, **kw)
