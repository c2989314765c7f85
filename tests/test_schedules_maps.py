"""Schedules at a few k, index maps, product initialisation, bin upscaling."""

import jax.numpy as jnp
import numpy as np
import pytest

from pimax.core import maps, rule, schedules


def test_schedules_at_a_few_k():
  k = jnp.array([1, 9, 999, 10**6])
  np.testing.assert_allclose(schedules.harmonic(k), [1 / 2, 1 / 10, 1 / 1000, 1 / (10**6 + 1)], rtol=1e-6)
  np.testing.assert_allclose(schedules.floored(k, eta_min=0.01), [0.5, 0.1, 0.01, 0.01], rtol=1e-6)
  np.testing.assert_allclose(schedules.warm(k, eta0=0.2, k0=10), [0.2, 0.2, 0.2 / 990, 0.2 / (10**6 - 9)],
                             rtol=1e-6)
  np.testing.assert_allclose(schedules.warm(jnp.array([10]), eta0=0.2, k0=10), [0.2], rtol=1e-6)
  np.testing.assert_allclose(schedules.warm_floored(k, eta0=0.2, k0=10, eta_min=1e-3),
                             [0.2, 0.2, 1e-3, 1e-3], rtol=1e-6)
  np.testing.assert_allclose(schedules.constant(k, eta0=0.07), [0.07] * 4, rtol=1e-6)


def test_make_schedule_by_name_and_errors():
  f = schedules.make("floored", eta_min=0.2, eta0=5.0)
  assert float(f(100)) == pytest.approx(0.2)
  with pytest.raises(ValueError, match="learning.schedule='cosine'.*harmonic"):
    schedules.make("cosine")


@pytest.mark.parametrize("b", [2, 3, 4])
def test_joint_index_round_trip(b):
  i = np.arange(b * b)
  left, r = maps.split_index(i, b)
  assert np.all((0 <= left) & (left < b) & (0 <= r) & (r < b))
  np.testing.assert_array_equal(maps.joint_index(left, r, b), i)
  assert maps.joint_index(1, 0, b) == 1 and maps.joint_index(0, 1, b) == b


def _random_learner(rng, b):
  st = rule.init(b, b)
  return st.replace(
      p=jnp.asarray(rng.dirichlet(np.ones(b)), jnp.float32),
      delta=jnp.asarray(rng.dirichlet(np.ones(b), size=(b, b)), jnp.float32),
      alpha=jnp.asarray(rng.dirichlet(np.ones(b), size=b), jnp.float32),
      n=jnp.int32(500),
      n_sa=jnp.asarray(rng.integers(0, 50, (b, b)), jnp.int32))


def test_combined_from_split_is_the_product():
  rng = np.random.default_rng(0)
  b = 3
  left, right = _random_learner(rng, b), _random_learner(rng, b)
  c = maps.combined_from_split(left, right)
  for s in range(b * b):
    sl, sr = maps.split_index(s, b)
    assert c.p[s] == pytest.approx(float(left.p[sl] * right.p[sr]), rel=1e-6)
    for a in range(b * b):
      al, ar = maps.split_index(a, b)
      assert c.alpha[s, a] == pytest.approx(float(left.alpha[sl, al] * right.alpha[sr, ar]), rel=1e-6)
      assert int(c.n_sa[s, a]) == min(int(left.n_sa[sl, al]), int(right.n_sa[sr, ar]))
      for t in range(b * b):
        tl, tr = maps.split_index(t, b)
        assert c.delta[s, a, t] == pytest.approx(
            float(left.delta[sl, al, tl] * right.delta[sr, ar, tr]), rel=1e-6)
  np.testing.assert_allclose(c.alpha.sum(-1), 1, rtol=1e-6)
  np.testing.assert_allclose(c.delta.sum(-1), 1, rtol=1e-6)
  assert int(c.n) == 500
  # The product controller's marginal transitions are the factors' own.
  q = rule.transition(c.alpha, c.delta).reshape(b, b, b, b)  # (s_r, s_l, t_r, t_l)
  np.testing.assert_allclose(q.sum(axis=2)[0], rule.transition(left.alpha, left.delta), rtol=1e-5)


def test_upscale_splits_cells():
  rng = np.random.default_rng(1)
  st = _random_learner(rng, 3)
  up = maps.upscale(st)
  assert up.alpha.shape == (6, 6) and up.delta.shape == (6, 6, 6)
  for s in range(6):
    for a in range(6):
      assert up.alpha[s, a] == pytest.approx(float(st.alpha[s // 2, a // 2]) / 2, rel=1e-6)
  np.testing.assert_allclose(up.alpha.sum(-1), 1, rtol=1e-6)
  np.testing.assert_allclose(up.delta.sum(-1), 1, rtol=1e-6)
  np.testing.assert_allclose(up.p.sum(), 1, rtol=1e-6)
  # p and each delta row: every cell's mass split evenly over its two halves, value for value.
  half = np.arange(6) // 2
  np.testing.assert_allclose(up.p, np.asarray(st.p)[half] / 2, rtol=1e-6)
  np.testing.assert_allclose(up.delta, np.asarray(st.delta)[np.ix_(half, half, half)] / 2, rtol=1e-6)
  np.testing.assert_array_equal(up.n_sa, np.asarray(st.n_sa)[np.ix_(half, half)])  # counts carry over
  assert int(up.n) == int(st.n)


def test_eta_picks_each_schedule_bit_for_bit_under_vmap():
  import jax
  k = jnp.array([1, 7, 1500, 10**6], jnp.int32)
  eta0, eta_min, k0 = jnp.float32(0.2), jnp.float32(0.01), jnp.float32(1000)
  for name in schedules.NAMES:
    want = {
      "harmonic": lambda: schedules.harmonic(k),
      "floored": lambda: schedules.floored(k, 0.01),
      "warm": lambda: schedules.warm(k, 0.2, 1000),
      "warm_floored": lambda: schedules.warm_floored(k, 0.2, 1000, 0.01),
      "constant": lambda: schedules.constant(k, 0.2),
    }[name]()
    kinds = jnp.full(k.shape, schedules.index(name), jnp.int32)
    got = jax.jit(jax.vmap(lambda kind, kk: schedules.eta(kind, kk, eta0, eta_min, k0)))(kinds, k)
    np.testing.assert_array_equal(np.asarray(got), np.asarray(want), err_msg=name)
  # Per-run parameters: two runs of one schedule with different eta_min.
  got = jax.vmap(lambda m: schedules.eta(schedules.index("floored"), 10**6, eta0, m, k0))(jnp.array([0.01, 0.1]))
  np.testing.assert_allclose(got, [0.01, 0.1], rtol=1e-6)


def test_warm_from_the_branch_step_restarts_the_harmonic_schedule():
  """configs/upscaling_restart.toml: schedule "warm", eta0 = 1, k0 = the branch step n0. The
  learner keeps its count n = n0, and its j-th update after the branch (k = n0 + j + 1) gets
  the eta a fresh harmonic learner's j-th update (k = j + 1) gets."""
  n0 = 500_000
  j = jnp.arange(0, 5000)
  restarted = schedules.warm(n0 + j + 1, eta0=1.0, k0=n0)
  fresh = schedules.harmonic(j + 1)
  np.testing.assert_allclose(np.asarray(restarted), np.asarray(fresh), rtol=1e-6)
  assert float(restarted[0]) == 0.5 and float(schedules.harmonic(n0 + 1)) < 2.1e-6  # not restarted: ~2e-6
