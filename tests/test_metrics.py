"""The metrics against plain NumPy on small inputs with known answers, and the recorded-data
PI against an independent float64 reference at the real record length."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pimax.engine import finals as F
from pimax.engine import metrics as M


def _entropy(counts):
  p = counts[counts > 0] / counts.sum()
  return float(-(p * np.log2(p)).sum())


def _transfer(x, size):
  a, b = x[:-1], x[1:]
  n = len(a)
  h = lambda c: _entropy(np.bincount(c))
  k = lambda c: len(np.unique(c))
  plug = h(a) + h(b) - h(a * size + b)
  mm = plug + ((k(a) - 1) + (k(b) - 1) - (k(a * size + b) - 1)) / (2 * n * math.log(2))
  return plug, mm


def test_bins_and_centres():
  x = jnp.array([-1.0, -0.51, -0.5, 0.0, 0.49, 0.999, 1.0, 3.0])
  np.testing.assert_array_equal(M.bin_index(x, 4), [0, 0, 1, 2, 2, 3, 3, 3])
  np.testing.assert_allclose(M.bin_centre(jnp.arange(4), 4), [-0.75, -0.25, 0.25, 0.75])


def test_entropy_of_counts_hand_values():
  assert float(M.entropy_of_counts(jnp.array([1, 1, 1, 1]))) == pytest.approx(2.0)
  assert float(M.entropy_of_counts(jnp.array([4, 0, 0]))) == pytest.approx(0.0, abs=1e-7)
  assert float(M.entropy_of_counts(jnp.zeros(5, jnp.int32))) == 0.0
  c = np.array([3, 1, 0, 4])
  assert float(M.entropy_of_counts(jnp.asarray(c))) == pytest.approx(_entropy(c), rel=1e-6)


def test_coverage_cell_corners():
  assert int(M.coverage_cell(jnp.array([-4.0, -4.0]), 8.0, 20)) == 0
  assert int(M.coverage_cell(jnp.array([3.99, 3.99]), 8.0, 20)) == 399
  assert int(M.coverage_cell(jnp.array([0.0, 0.0]), 8.0, 20)) == 10 + 20 * 10


@pytest.mark.parametrize("size,n", [(4, 200), (900, 5000)])
def test_transfer_pi_matches_numpy(size, n):
  rng = np.random.default_rng(size)
  x = rng.integers(0, size, n)
  x[1::3] = x[0:-1:3]  # some structure
  plug, mm = F.transfer_pi(x, size)
  want = _transfer(x, size)
  assert float(plug) == pytest.approx(want[0], abs=1e-9)
  assert float(mm) == pytest.approx(want[1], abs=1e-9)


def test_recorded_pi_null_is_the_bias_of_an_unstructured_stream():
  """A sticky Markov chain (stay with probability 0.9) carries real PI; shifted far apart its
  pairs are independent, so the null falls to the estimator's bias: above the iid first-order
  bias (K-1)^2 / (2 N ln 2), since runs of ~10 equal values leave fewer independent samples."""
  n, size = 20_000, 16
  rng = np.random.default_rng(0)
  x = np.zeros(n, int)
  for t in range(1, n):
    x[t] = x[t - 1] if rng.random() < 0.9 else rng.integers(size)
  shifts = M.null_shifts(jax.random.key(0), 20, n - 1)
  assert shifts.shape == (20,) and int(shifts.min()) >= (n - 1) // 10 and int(shifts.max()) < n - 1 - (n - 1) // 10
  plug, _ = F.transfer_pi(x, size)
  null, null_mm = (np.asarray(v) for v in F.transfer_pi_null(x, size, np.asarray(shifts)))
  assert float(plug) > 2.0
  bias = (size - 1) ** 2 / (2 * n * math.log(2))
  assert bias < null.mean() < 0.1 * float(plug)
  a, b = x[:-1], np.roll(x[1:], int(shifts[3]))  # the same estimator, by hand, for one shift
  h = lambda c: _entropy(np.bincount(c))
  assert null[3] == pytest.approx(h(a) + h(b) - h(a * size + b), abs=1e-9)
  k = lambda c: len(np.unique(c))
  mm = (k(a) - 1 + k(b) - 1 - (k(a * size + b) - 1)) / (2 * len(a) * math.log(2))  # Miller–Madow, same pairs
  assert null_mm[3] == pytest.approx(null[3] + mm, abs=1e-9) and np.all(null_mm < null)  # MM removes part of the bias
  iid = rng.integers(0, size, n)
  assert float(F.transfer_pi(iid, size)[0]) == pytest.approx(bias, rel=0.3)


def test_recorded_pi_of_a_stream_of_wheel_pairs():
  rng = np.random.default_rng(2)
  stream = rng.integers(0, 30, (3000, 4)).astype(np.uint8)  # two robots
  plug, mm = F.recorded_pi(stream, 30)
  for r in range(2):
    joint = stream[:, 2 * r].astype(int) + 30 * stream[:, 2 * r + 1].astype(int)
    want = _transfer(joint, 900)
    assert float(plug[r]) == pytest.approx(want[0], abs=1e-9) and float(mm[r]) == pytest.approx(want[1], abs=1e-9)
  null, null_mm = (np.asarray(v) for v in F.recorded_pi_null(stream, 30, [500, 1500]))
  assert null.shape == null_mm.shape == (2, 2)
  h = lambda c: _entropy(np.bincount(c))
  for r in range(2):
    joint = stream[:, 2 * r].astype(int) + 30 * stream[:, 2 * r + 1].astype(int)
    a, b = joint[:-1], joint[1:]
    for k, tau in enumerate((500, 1500)):  # the second stream shifted circularly, the marginals kept
      shifted = np.roll(b, tau)
      assert null[r, k] == pytest.approx(h(a) + h(shifted) - h(a * 900 + shifted), abs=1e-9)


def _reference_pi(x, size):
  """I(X_t; X_{t+1}) in bits as sum over the pairs' cells of p_ab log2(p_ab / (p_a p_b)),
  counted with Counter and summed with math.fsum: another formula and another summation than
  `finals` (log N - sum n log n / N per entropy, by bincount)."""
  from collections import Counter
  a, b = x[:-1].tolist(), x[1:].tolist()
  n = len(a)
  ca, cb, cab = Counter(a), Counter(b), Counter(zip(a, b, strict=False))
  return math.fsum(k / n * math.log2(k * n / (ca[i] * cb[j])) for (i, j), k in cab.items())


def test_recorded_pi_at_the_real_record_length_is_float64_exact():
  """5 * 10^5 steps of 900 joint states (30 bins, the paper's record): within 1e-9 bits of the
  reference (the float32 estimator before it was 6.8e-7 bits off on this stream)."""
  rng = np.random.default_rng(5)
  n, size = 500_000, 900
  x = rng.integers(0, size, n)
  stay = rng.random(n) < 0.7
  for t in np.flatnonzero(stay)[1:]:  # sticky: real PI, and long runs of repeats
    x[t] = x[t - 1]
  plug, _ = F.transfer_pi(x, size)
  want = _reference_pi(x, size)
  assert want > 1.0
  assert abs(plug - want) < 1e-9, (plug, want)
  stream = np.stack([x % 30, x // 30], axis=1).astype(np.uint8)  # the same as one robot's wheel pair
  assert abs(float(F.recorded_pi(stream, 30)[0][0]) - want) < 1e-9
