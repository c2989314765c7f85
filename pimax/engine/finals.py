"""The recorded-data PI of a finished run, and its null (docs/method.md §5), in float64 on the
host: computed once per run, from the run's stored record_bins-bin sensor stream of its last
`record_window` steps (uint8, two bytes per robot per step).

Each entropy is log N − Σ_k n_k log n_k / N over the histogram of a stream's codes (one
`np.bincount`, ≤ record_bins⁴ cells), in float64: below 10⁻⁹ bits from an independent
reference at the record length of 5·10⁵ (tests/test_metrics.py). The float32 estimator before
it (XLA's sum over the sorted codes of (j+1) log(j+1) − j log j, terms near 10⁶ of which the
result keeps the small difference) was 6.8·10⁻⁷ bits off on that test's stream; a sequential
float32 sum would be ~10⁻⁴ off. config.json's ``estimators`` says which a directory used.

The null breaks the pairing of X_t and X_{t+1} by circularly shifting the second stream: the
marginals stay exactly those of the pairs, so only the joint entropy changes, and what an
estimator reports on a shifted stream is its bias at this sample size and bin count. It is
computed with both estimators, so that a value is always set against its own estimator's. The
shifts are drawn in JAX from the run's seed (`metrics.null_shifts`), as before.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

ESTIMATOR = "float64-counts"  # config.json's estimators.recorded_pi for runs of this pimax
NULL_SALT = 0x5EED  # folds a run's seed into the key of its recorded-PI null shifts


@dataclasses.dataclass(frozen=True)
class Finals:
  """One cohort's recorded-data PI at the end (real runs only), in bits, float64."""

  plug: np.ndarray  # (runs, robots) plug-in
  mm: np.ndarray  # (runs, robots) Miller–Madow
  null: np.ndarray  # (runs, robots, null_shifts) plug-in of the shifted streams
  mm_null: np.ndarray  # (runs, robots, null_shifts) Miller–Madow of the shifted streams


def _entropy(codes: np.ndarray, size: int) -> tuple[float, int]:
  """(entropy in bits, non-empty bins) of the integer codes (0 <= code < size)."""
  n = np.bincount(codes, minlength=size)
  n = n[n > 0].astype(np.float64)
  total = n.sum()
  return float((math.log(total) - np.dot(n, np.log(n)) / total) / math.log(2)), len(n)


def transfer_pi(x: np.ndarray, size: int) -> tuple[float, float]:
  """Plug-in and Miller–Madow I(X_t; X_{t+1}) in bits of one integer stream x (T,) of values
  0 <= x < size, over its T-1 consecutive pairs (marginals those of the pairs). Miller–Madow
  adds (K-1)/(2 N ln 2) to each entropy, K its number of non-empty bins."""
  a, b = np.asarray(x[:-1], np.int64), np.asarray(x[1:], np.int64)
  return _pi(a, b, a * size + b, size)


def _pi(a, b, ab, size: int, marginals=None) -> tuple[float, float]:
  (h_a, k_a), (h_b, k_b) = marginals or (_entropy(a, size), _entropy(b, size))
  h_ab, k_ab = _entropy(ab, size * size)
  plug = h_a + h_b - h_ab
  return plug, plug + ((k_a - 1) + (k_b - 1) - (k_ab - 1)) / (2.0 * len(a) * math.log(2))


def transfer_pi_null(x: np.ndarray, size: int, shifts) -> tuple[np.ndarray, np.ndarray]:
  """I(X_t; X_{t+1+tau}) in bits for each circular shift tau of the second stream, by both
  estimators of `transfer_pi`. Returns (plug_in, miller_madow), each (len(shifts),)."""
  a, b = np.asarray(x[:-1], np.int64), np.asarray(x[1:], np.int64)
  marginals = (_entropy(a, size), _entropy(b, size))  # a circular shift leaves b's histogram as it is
  out = np.array([_pi(a, b, a * size + np.roll(b, int(t)), size, marginals) for t in shifts], np.float64)
  return (out[:, 0], out[:, 1]) if len(out) else (np.zeros(0), np.zeros(0))


def _joint(stream: np.ndarray, bins: int) -> np.ndarray:
  s = np.asarray(stream, np.int64)
  return s[:, 0::2] + bins * s[:, 1::2]  # (T, r): robot i's joint state (s_l, s_r)


def recorded_pi(stream: np.ndarray, bins: int) -> tuple[np.ndarray, np.ndarray]:
  """Per-robot recorded-data PI of a (T, 2 r) stream of wheel bins: robot i's joint state is
  stream[:, 2i] + bins · stream[:, 2i+1]. Returns (plug_in, miller_madow), each (r,)."""
  j = _joint(stream, bins)
  out = np.array([transfer_pi(j[:, r], bins * bins) for r in range(j.shape[1])], np.float64).reshape(-1, 2)
  return out[:, 0], out[:, 1]


def recorded_pi_null(stream: np.ndarray, bins: int, shifts) -> tuple[np.ndarray, np.ndarray]:
  """Per-robot recorded-data PI under circular shifts: (plug_in, miller_madow), each (r, len(shifts))."""
  j = _joint(stream, bins)
  out = [transfer_pi_null(j[:, r], bins * bins, shifts) for r in range(j.shape[1])]
  return (np.stack([o[0] for o in out]).reshape(len(out), -1), np.stack([o[1] for o in out]).reshape(len(out), -1))


@functools.cache
def _shift_draw(n_shifts: int, length: int):
  """The jitted draw of (runs,) seeds -> (runs, n_shifts) offsets, compiled once per shape of
  null (every cohort of a run, and a resume's, share it)."""
  import jax

  from pimax.core import prng
  from pimax.engine import metrics
  return jax.jit(jax.vmap(lambda s: metrics.null_shifts(jax.random.fold_in(prng.key(s), NULL_SALT), n_shifts, length)))


def null_shifts(seeds, n_shifts: int, length: int) -> np.ndarray:
  """(runs, n_shifts) the circular offsets of each run's null, drawn from its seed."""
  if n_shifts == 0:
    return np.zeros((len(seeds), 0), np.int64)
  return np.asarray(_shift_draw(n_shifts, length)(np.asarray(seeds, np.uint32)), np.int64)


def of_cohort(record: np.ndarray, seeds, bins: int, n_shifts: int) -> Finals:
  """A cohort's `Finals` from its runs' records (runs, T, 2 r) and seeds (runs,)."""
  shifts = null_shifts(seeds, n_shifts, record.shape[1] - 1)
  plug, mm, null, mm_null = [], [], [], []
  for rec, sh in zip(record, shifts, strict=False):
    p, m = recorded_pi(rec, bins)
    n, nm = recorded_pi_null(rec, bins, sh)
    plug.append(p)
    mm.append(m)
    null.append(n)
    mm_null.append(nm)
  return Finals(*(np.stack(x) for x in (plug, mm, null, mm_null)))
