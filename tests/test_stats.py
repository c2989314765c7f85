"""The statistics of the findings behave as their names say, on samples with known answers."""

import numpy as np
import pytest

from pimax.report import stats


def test_mann_whitney_detects_a_shift_and_not_the_reverse():
  rng = np.random.default_rng(2)
  a, b = rng.normal(1, 1, 30), rng.normal(0, 1, 30)
  assert stats.mann_whitney_greater(a, b)[1] < 0.01
  assert stats.mann_whitney_greater(b, a)[1] > 0.9
  # NaNs (failed runs) are dropped, not counted.
  u, p = stats.mann_whitney_greater(np.append(a, np.nan), b)
  assert (u, p) == stats.mann_whitney_greater(a, b)


def test_mann_whitney_u_of_separated_samples_is_all_pairs():
  u, p = stats.mann_whitney_greater([5, 6, 7], [1, 2])
  assert u == 6 and p < 0.2


def test_bootstrap_ci_covers_the_mean_about_95_percent_of_the_time():
  rng = np.random.default_rng(3)
  hits = 0
  for _ in range(200):
    x = rng.exponential(2.0, 40)  # true mean 2
    lo, hi = stats.bootstrap_ci(x, n_boot=2000, seed=int(rng.integers(1 << 30)))
    hits += lo <= 2.0 <= hi
  assert 0.88 <= hits / 200 <= 0.99, hits


def test_tost_accepts_equal_means_and_rejects_a_shift_beyond_the_margin():
  tost = stats.tost  # the two-sample equivalence test of the fidelity benchmark
  rng = np.random.default_rng(4)
  x, y = rng.normal(0, 0.05, 32), rng.normal(0.01, 0.05, 32)
  assert tost(x, y, 0.05)[1] < 0.05
  assert tost(x, y + 0.1, 0.05)[1] > 0.5
  assert tost(x, y, 0.05)[0] == pytest.approx(x.mean() - y.mean())
  assert stats.tost_one(rng.normal(2.0, 0.1, 30), 1.5, 2.5)[1] < 1e-6
  assert stats.tost_one(rng.normal(2.6, 0.1, 30), 1.5, 2.5)[1] > 0.9


def test_t_greater_and_mean_ci():
  rng = np.random.default_rng(5)
  x = rng.normal(1.0, 0.1, 50)
  assert stats.t_greater(x, 0.9)[1] < 1e-6 and stats.t_greater(x, 1.1)[1] > 0.99
  _, h100 = stats.mean_ci(rng.normal(0, 1, 100))
  _, h400 = stats.mean_ci(rng.normal(0, 1, 400))
  assert h400 == pytest.approx(h100 / 2, rel=0.25)
  assert stats.mean_sd([1.0, 2.0, 3.0, np.nan]) == "2.000 ± 1.000"


def test_holm_adjusts_as_the_step_down_definition_says():
  p = [0.01, 0.04, 0.03, 0.005, float("nan")]
  # sorted 0.005, 0.01, 0.03, 0.04 times 4, 3, 2, 1, each at least the one before
  np.testing.assert_allclose(stats.holm(p)[:4], [0.03, 0.06, 0.06, 0.02])
  assert np.isnan(stats.holm(p)[4])
  rng = np.random.default_rng(1)
  for _ in range(200):  # rejections at alpha match the sequential procedure
    q = rng.uniform(0, 0.1, rng.integers(1, 8))
    rejected, m = set(), len(q)
    for i, k in enumerate(np.argsort(q)):
      if q[k] >= 0.05 / (m - i):
        break
      rejected.add(int(k))
    assert {int(k) for k in np.flatnonzero(stats.holm(q) < 0.05)} == rejected
