"""The metrics of docs/method.md §5 that the program computes as it runs, as pure JAX
functions (one run; the caller vmaps): bins, coverage cells and entropies, and the offsets of
the recorded-data PI's null. The recorded-data PI itself is computed once, at the end, in
float64 on the host (`engine.finals`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.scipy.special import entr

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


def null_shifts(key, n_shifts: int, length: int):
  """``n_shifts`` circular offsets drawn uniformly from the middle 80 % of a stream of
  ``length`` pairs (far from 0, where a shifted stream would still be paired)."""
  lo = max(1, length // 10)
  hi = max(lo + 1, length - length // 10)
  return jax.random.randint(key, (n_shifts,), lo, hi)
