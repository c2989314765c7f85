"""The metrics of docs/method.md §5 as pure JAX functions (one run; the caller vmaps).

Recorded-data PI is computed from the run's stored record_bins-bin sensor stream of its last
`record_window` steps (uint8, 2 bytes per robot per step) by sorting instead of a 900 × 900
count table per robot (3.2 MB each in int32: five robots alone would use the 16 MB budget of
a 5-10 run). The sum over a histogram's cells of n log n is accumulated along the sorted
codes, element by element, as (j+1) log(j+1) − j log j for the j-th repeat of a code.

Its null breaks the pairing of X_t and X_{t+1} by circularly shifting the second stream: the
marginals stay exactly those of the pairs, so only the joint entropy changes, and what an
estimator reports on a shifted stream is its bias at this sample size and bin count. The null
is computed with both estimators, so that a value is always set against its own estimator's.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.scipy.special import entr, xlogy

LN2 = 0.6931471805599453


def bin_index(x, b: int):
  """Equal-width bins on [-1, 1]: clip(floor((x+1)/2 · b), 0, b-1) (method §3)."""
  return jnp.clip(jnp.floor((x + 1.0) * 0.5 * b), 0, b - 1).astype(jnp.int32)


def bin_centre(i, b: int):
  """The value an action bin stands for: (2i+1)/b − 1."""
  return (2.0 * i + 1.0) / b - 1.0


def entropy_of_counts(counts):
  """Entropy in bits of a count vector (0 log 0 = 0); 0 for all-zero counts."""
  c = counts.astype(jnp.float32)
  p = c / jnp.maximum(jnp.sum(c), 1.0)
  return jnp.sum(entr(p)) / LN2


def coverage_cell(pos, side: float, grid: int):
  """Patch index (0 .. grid²-1) of a planar position in the side × side arena."""
  ij = jnp.clip(jnp.floor((pos + side / 2) / side * grid), 0, grid - 1).astype(jnp.int32)
  return ij[0] + grid * ij[1]


def _sorted_stats(codes):
  """(sum over distinct codes of n log n, number of distinct codes) of an int vector."""
  c = jnp.sort(codes)
  n = c.shape[0]
  i = jnp.arange(n)
  first = jnp.concatenate([jnp.ones((1,), bool), c[1:] != c[:-1]])
  start = jax.lax.cummax(jnp.where(first, i, 0))
  j = (i - start).astype(jnp.float32)
  return jnp.sum(xlogy(j + 1.0, j + 1.0) - xlogy(j, j)), jnp.sum(first)


def _entropy_sorted(codes):
  n = codes.shape[0]
  s, k = _sorted_stats(codes)
  return (jnp.log(n) - s / n) / LN2, k


def transfer_pi(x, size: int):
  """Plug-in and Miller–Madow I(X_t; X_{t+1}) in bits of one integer stream x (T,).

  ``size`` bounds the values (0 <= x < size).

  Uses the T-1 consecutive pairs; marginals are those of the pairs. Miller–
  Madow adds (K-1)/(2 N ln 2) to each entropy, K its number of non-empty bins.
  """
  a, b = x[:-1].astype(jnp.int32), x[1:].astype(jnp.int32)
  n = a.shape[0]
  h_a, k_a = _entropy_sorted(a)
  h_b, k_b = _entropy_sorted(b)
  h_ab, k_ab = _entropy_sorted(a * size + b)
  plug = h_a + h_b - h_ab
  mm = plug + ((k_a - 1) + (k_b - 1) - (k_ab - 1)) / (2.0 * n * LN2)
  return plug, mm


def transfer_pi_null(x, size: int, shifts):
  """I(X_t; X_{t+1+tau}) in bits for each circular shift tau in ``shifts`` (n,) of the second
  stream, by both estimators of `transfer_pi`: the same estimators with the pairing broken.
  Returns (plug_in, miller_madow), each (n,)."""
  a, b = x[:-1].astype(jnp.int32), x[1:].astype(jnp.int32)
  n = a.shape[0]
  h_a, k_a = _entropy_sorted(a)
  h_b, k_b = _entropy_sorted(b)  # a circular shift leaves b's histogram as it is
  h_ab, k_ab = jax.lax.map(lambda tau: _entropy_sorted(a * size + jnp.roll(b, tau)), shifts)
  plug = h_a + h_b - h_ab
  return plug, plug + ((k_a - 1) + (k_b - 1) - (k_ab - 1)) / (2.0 * n * LN2)


def _joint(stream, bins: int):
  s = stream.astype(jnp.int32)
  return s[:, 0::2] + bins * s[:, 1::2]  # (T, r): robot i's joint state (s_l, s_r)


def recorded_pi(stream, bins: int):
  """Per-robot recorded-data PI of a (T, 2 r) uint8 stream of wheel bins.

  The joint state of robot i is (s_l, s_r) = stream[:, 2i] + bins · stream[:, 2i+1].
  Returns (plug_in, miller_madow), each (r,).
  """
  return jax.vmap(lambda x: transfer_pi(x, bins * bins), in_axes=1)(_joint(stream, bins))


def recorded_pi_null(stream, bins: int, shifts):
  """Per-robot recorded-data PI under circular shifts: (plug_in, miller_madow), each
  (r, len(shifts))."""
  return jax.vmap(lambda x: transfer_pi_null(x, bins * bins, shifts), in_axes=1)(_joint(stream, bins))


def null_shifts(key, n_shifts: int, length: int):
  """``n_shifts`` circular offsets drawn uniformly from the middle 80 % of a stream of
  ``length`` pairs (far from 0, where a shifted stream would still be paired)."""
  lo = max(1, length // 10)
  hi = max(lo + 1, length - length // 10)
  return jax.random.randint(key, (n_shifts,), lo, hi)
