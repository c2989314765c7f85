"""Statistics for the findings: one-sided Mann–Whitney U and bootstrap intervals (NumPy only).

`mann_whitney_greater` is the large-sample test with tie and continuity corrections (what
scipy.stats.mannwhitneyu computes with method="asymptotic"); the tests compare the two.
"""

from __future__ import annotations

import math

import numpy as np


def _rank(values: np.ndarray) -> np.ndarray:
  """Average ranks (1-based) with ties sharing their mean rank."""
  order = np.argsort(values, kind="mergesort")
  ranks = np.empty(len(values))
  sorted_v = values[order]
  i = 0
  while i < len(values):
    j = i
    while j + 1 < len(values) and sorted_v[j + 1] == sorted_v[i]:
      j += 1
    ranks[order[i:j + 1]] = (i + j) / 2 + 1
    i = j + 1
  return ranks


def mann_whitney_greater(x, y) -> tuple[float, float]:
  """One-sided test that x tends to be larger than y. Returns (U of x, p value)."""
  x, y = np.asarray(x, float), np.asarray(y, float)
  x, y = x[np.isfinite(x)], y[np.isfinite(y)]
  n1, n2 = len(x), len(y)
  if n1 == 0 or n2 == 0:
    return float("nan"), float("nan")
  both = np.concatenate([x, y])
  ranks = _rank(both)
  u = ranks[:n1].sum() - n1 * (n1 + 1) / 2
  _, counts = np.unique(both, return_counts=True)
  n = n1 + n2
  var = n1 * n2 / 12 * ((n + 1) - (counts**3 - counts).sum() / (n * (n - 1)))
  if var <= 0:
    return float(u), 1.0 if u <= n1 * n2 / 2 else 0.0
  z = (u - n1 * n2 / 2 - 0.5) / math.sqrt(var)
  return float(u), float(0.5 * math.erfc(z / math.sqrt(2)))


def bootstrap_ci(x, stat=np.mean, level: float = 0.95, n_boot: int = 10_000, seed: int = 0):
  """Percentile bootstrap interval of ``stat`` over the finite values of x: (low, high)."""
  x = np.asarray(x, float)
  x = x[np.isfinite(x)]
  if len(x) == 0:
    return float("nan"), float("nan")
  rng = np.random.default_rng(seed)
  samples = stat(x[rng.integers(0, len(x), (n_boot, len(x)))], axis=1)
  a = (1 - level) / 2
  return float(np.quantile(samples, a)), float(np.quantile(samples, 1 - a))


def mean_ci(x, level: float = 0.95):
  """Mean and the half-width of its normal-approximation interval (for CI-vs-seeds plots)."""
  x = np.asarray(x, float)
  x = x[np.isfinite(x)]
  if len(x) < 2:
    return float(np.mean(x)) if len(x) else float("nan"), float("nan")
  from scipy.stats import norm
  return float(x.mean()), float(norm.ppf(0.5 + level / 2) * x.std(ddof=1) / math.sqrt(len(x)))
