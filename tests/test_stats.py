"""The statistical helpers against scipy on known samples."""

import numpy as np
import pytest
import scipy.stats

from pimax.report import stats


@pytest.mark.parametrize("x,y", [
    ([1.2, 3.4, 2.2, 5.0, 4.1], [0.5, 1.1, 2.2, 0.9]),
    ([1, 1, 2, 2, 3, 3, 3], [1, 2, 2, 2]),  # ties
    (list(np.random.default_rng(0).normal(0.3, 1, 40)), list(np.random.default_rng(1).normal(0, 1, 35))),
])
def test_mann_whitney_matches_scipy(x, y):
  u, p = stats.mann_whitney_greater(x, y)
  ref = scipy.stats.mannwhitneyu(x, y, alternative="greater", method="asymptotic", use_continuity=True)
  assert u == pytest.approx(ref.statistic)
  assert p == pytest.approx(ref.pvalue, rel=1e-9)


def test_mann_whitney_detects_a_shift_and_not_the_reverse():
  rng = np.random.default_rng(2)
  a, b = rng.normal(1, 1, 30), rng.normal(0, 1, 30)
  assert stats.mann_whitney_greater(a, b)[1] < 0.01
  assert stats.mann_whitney_greater(b, a)[1] > 0.9


def test_bootstrap_ci_matches_scipy_percentile():
  x = np.random.default_rng(3).exponential(2.0, 60)
  lo, hi = stats.bootstrap_ci(x, n_boot=20_000)
  ref = scipy.stats.bootstrap((x,), np.mean, n_resamples=20_000, method="percentile", random_state=0)
  assert lo == pytest.approx(ref.confidence_interval.low, abs=0.05)
  assert hi == pytest.approx(ref.confidence_interval.high, abs=0.05)
  assert lo < x.mean() < hi


def test_mean_ci_shrinks_like_one_over_sqrt_n():
  rng = np.random.default_rng(4)
  x = rng.normal(0, 1, 400)
  _, h100 = stats.mean_ci(x[:100])
  _, h400 = stats.mean_ci(x)
  assert h400 == pytest.approx(h100 / 2, rel=0.2)
