"""Statistics of the findings, over seeds: scipy.stats does the work.

Every test drops non-finite values (failed runs) first. p-values are p-values; confidence
intervals are reported beside them, never in their place.

`scipy.stats` loads on its first use (SciPy's submodules load lazily): its import, about a
second, stays out of a run's end, whose summary needs only `mean_sd`.
"""

from __future__ import annotations

import math

import numpy as np
import scipy


def _finite(x) -> np.ndarray:
  x = np.asarray(x, float)
  return x[np.isfinite(x)]


def mann_whitney_greater(x, y) -> tuple[float, float]:
  """One-sided Mann–Whitney U test that x tends to be larger than y: (U of x, p)."""
  x, y = _finite(x), _finite(y)
  if len(x) == 0 or len(y) == 0:
    return math.nan, math.nan
  res = scipy.stats.mannwhitneyu(x, y, alternative="greater")
  return float(res.statistic), float(res.pvalue)


def bootstrap_ci(x, level: float = 0.95, n_boot: int = 10_000, seed: int = 0) -> tuple[float, float]:
  """Bias-corrected and accelerated bootstrap interval of the mean: (low, high)."""
  x = _finite(x)
  if len(x) < 2:
    return math.nan, math.nan
  if np.ptp(x) == 0:
    return float(x[0]), float(x[0])
  res = scipy.stats.bootstrap((x,), np.mean, confidence_level=level, n_resamples=n_boot, method="BCa",
                              random_state=np.random.default_rng(seed))
  return float(res.confidence_interval.low), float(res.confidence_interval.high)


def t_greater(x, value: float) -> tuple[float, float]:
  """One-sample t test that the mean of x exceeds ``value``: (t, p)."""
  x = _finite(x)
  if len(x) < 2:
    return math.nan, math.nan
  res = scipy.stats.ttest_1samp(x, value, alternative="greater")
  return float(res.statistic), float(res.pvalue)


def tost_one(x, low: float, high: float) -> tuple[float, float]:
  """Two one-sided one-sample t tests that mean(x) lies within [low, high]: (mean, p)."""
  x = _finite(x)
  if len(x) < 2:
    return math.nan, math.nan
  p_low = scipy.stats.ttest_1samp(x, low, alternative="greater").pvalue
  p_high = scipy.stats.ttest_1samp(x, high, alternative="less").pvalue
  return float(x.mean()), float(max(p_low, p_high))


def tost(x, y, margin: float) -> tuple[float, float]:
  """Two one-sided Welch t tests that mean(x) - mean(y) lies within ±margin (equivalence).
  Returns (the difference of the means, p): equivalent at level a if p < a."""
  x, y = _finite(x), _finite(y)
  if len(x) < 2 or len(y) < 2:
    return math.nan, math.nan
  lower = scipy.stats.ttest_ind(x + margin, y, equal_var=False, alternative="greater").pvalue
  upper = scipy.stats.ttest_ind(x - margin, y, equal_var=False, alternative="less").pvalue
  return float(x.mean() - y.mean()), float(max(lower, upper))


def mean_ci(x, level: float = 0.95) -> tuple[float, float]:
  """Mean and the half-width of its t interval (for CI-against-seeds plots)."""
  x = _finite(x)
  if len(x) < 2:
    return (float(np.mean(x)) if len(x) else math.nan), math.nan
  return float(x.mean()), float(scipy.stats.t.ppf(0.5 + level / 2, len(x) - 1) * scipy.stats.sem(x))


def sd(x) -> float:
  """The standard deviation over seeds (ddof 1), as every table reports it."""
  x = _finite(x)
  return float(np.std(x, ddof=1)) if len(x) > 1 else 0.0


def mean_sd(x, digits: int = 3) -> str:
  """'mean ± sd' over the finite values (sd with ddof 1)."""
  x = _finite(x)
  if not len(x):
    return "n/a"
  return f"{x.mean():.{digits}f} ± {sd(x):.{digits}f}"


def holm(p_values) -> np.ndarray:
  """Holm's step-down adjusted p-values of one family of tests (NaN stays NaN and is left out
  of the family): the family-wise error stays <= alpha when every adjusted p < alpha is held."""
  p = np.asarray(p_values, float)
  out = np.full(p.shape, np.nan)
  ok = np.flatnonzero(np.isfinite(p))
  order = ok[np.argsort(p[ok], kind="stable")]
  m = len(order)
  running = 0.0
  for i, k in enumerate(order):
    running = max(running, min(1.0, (m - i) * p[k]))
    out[k] = running
  return out
