"""Learning-rate schedules eta_k of docs/method.md §1.

Each is a pure function of the update index ``k`` (the k-th sample, i.e. ``state.n + 1``
before the update) and its parameters, which may be traced arrays (one value per run), and
returns a float32 scalar. ``harmonic`` is the paper's default. `eta(kind, k, params)` picks
one by its index in `pimax.core.kinds.SCHEDULES`, so runs with different schedules share one
compiled program. (optax's schedules have no inverse-time decay 1/(k+1), and we want every
parameter as a per-run array: these five lines each are the whole of it.)
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from pimax.core.kinds import SCHEDULES as NAMES


def harmonic(k):
  """eta_k = 1 / (k + 1)."""
  return 1.0 / (jnp.asarray(k, jnp.float32) + 1.0)


def floored(k, eta_min=1e-3):
  """eta_k = max(1 / (k + 1), eta_min)."""
  return jnp.maximum(harmonic(k), eta_min)


def warm(k, eta0=0.1, k0=1000):
  """Constant eta0 for k < k0, then eta0 / (k - k0 + 1): harmonic decay from eta0.

  The method says "1/(k-k0+1)-style"; we scale it by eta0 so the schedule is continuous at
  k0 rather than jumping up to 1.
  """
  kf = jnp.asarray(k, jnp.float32)
  return jnp.where(kf < k0, jnp.asarray(eta0, jnp.float32), eta0 / (kf - k0 + 1.0))


def warm_floored(k, eta0=0.1, k0=1000, eta_min=1e-3):
  """`warm`, never below eta_min."""
  return jnp.maximum(warm(k, eta0, k0), eta_min)


def constant(k, eta0=0.1):
  """eta_k = eta0."""
  return jnp.broadcast_to(jnp.asarray(eta0, jnp.float32), jnp.shape(k))


def eta(kind, k, eta0, eta_min, k0):
  """The schedule with index ``kind`` (into `NAMES`) at update k; every argument may be a traced
  per-run scalar. Under vmap every schedule is evaluated and one selected, bit for bit the
  value the schedule alone gives."""
  branches = (
      lambda: harmonic(k),
      lambda: floored(k, eta_min),
      lambda: warm(k, eta0, k0),
      lambda: warm_floored(k, eta0, k0, eta_min),
      lambda: constant(k, eta0),
  )
  return jax.lax.switch(kind, branches)


def index(name: str) -> int:
  """The index of a schedule name in `NAMES` (what `eta` takes)."""
  return NAMES.index(name)


def make(name: str, eta_min=1e-3, eta0=0.1, k0=1000):
  """``eta(k)`` of a schedule by name (for a single learner, e.g. the tabular worlds).

  Raises:
    ValueError: naming the bad schedule and what is allowed.
  """
  if name not in NAMES:
    raise ValueError(f"learning.schedule={name!r}: allowed are {', '.join(NAMES)}")
  kind = index(name)
  return lambda k: eta(kind, k, eta0, eta_min, k0)
