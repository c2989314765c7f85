"""pimax.core.rule against the plain-loop float64 reference and hand-derived cases."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pimax.core import rule, schedules
from tests.reference import RefLearner


def _transitions(rng, n_s, n_a, count):
  return rng.integers(0, n_s, count), rng.integers(0, n_a, count), rng.integers(0, n_s, count)


def _run_pimax(n_s, n_a, s, a, t, etas, dtype, floor=1e-6):
  xs = (jnp.asarray(s), jnp.asarray(a), jnp.asarray(t), jnp.asarray(etas, dtype))
  state, _ = jax.lax.scan(lambda c, x: (rule.update(c, *x[:3], x[3], floor), None),
                          rule.init(n_s, n_a, dtype), xs)
  return state


def _random_run(seed, n_s, n_a, count=1000):
  """Random transitions with a step size large enough that alpha moves far from uniform,
  absorbed by the plain-loop reference."""
  rng = np.random.default_rng(seed)
  s, a, t = _transitions(rng, n_s, n_a, count)
  etas = np.array([max(1.0 / (k + 2), 0.05) for k in range(count)])
  ref = RefLearner(n_s, n_a)
  for i in range(count):
    ref.update(int(s[i]), int(a[i]), int(t[i]), float(etas[i]))
  return (s, a, t, etas), ref


@pytest.mark.parametrize("n_s,n_a", [(2, 2), (3, 5), (5, 3), (4, 4)])
def test_update_matches_reference_float32(n_s, n_a):
  (s, a, t, etas), ref = _random_run(n_s * 10 + n_a, n_s, n_a)
  got = _run_pimax(n_s, n_a, s, a, t, etas, jnp.float32)
  want = ref.arrays()
  for name in ("p", "delta", "alpha"):
    np.testing.assert_allclose(np.asarray(getattr(got, name)), want[name], rtol=1e-5, atol=1e-7,
                               err_msg=name)
  assert int(got.n) == want["n"] == len(s)
  np.testing.assert_array_equal(np.asarray(got.n_sa), want["n_sa"])
  assert abs(float(rule.intrinsic_pi(got)) - ref.pi()) < 1e-5
  assert np.abs(want["alpha"] - 1.0 / n_a).max() > 0.05, "test too weak: alpha never moved"


@pytest.mark.parametrize("n_s,n_a", [(3, 2), (4, 4)])
def test_update_matches_reference_float64(n_s, n_a):
  (s, a, t, etas), ref = _random_run(7 + n_s, n_s, n_a)
  with jax.enable_x64(True):
    got = _run_pimax(n_s, n_a, s, a, t, etas, jnp.float64)
    want = ref.arrays()
    for name in ("p", "delta", "alpha"):
      np.testing.assert_allclose(np.asarray(getattr(got, name)), want[name], rtol=1e-12, atol=1e-14,
                                 err_msg=name)
    np.testing.assert_array_equal(np.asarray(got.n_sa), want["n_sa"])


def test_gradient_is_finite_difference_of_pi():
  rng = np.random.default_rng(3)
  n_s, n_a = 3, 4
  with jax.enable_x64(True):
    p = rng.dirichlet(np.ones(n_s))
    delta = rng.dirichlet(np.ones(n_s), size=(n_s, n_a))
    alpha = rng.dirichlet(np.ones(n_a), size=n_s)
    f = np.asarray(rule.policy_gradient(jnp.asarray(p), jnp.asarray(delta), jnp.asarray(alpha)))
    h = 1e-6
    fd = np.zeros_like(f)
    for s in range(n_s):
      for a in range(n_a):
        up, dn = alpha.copy(), alpha.copy()
        up[s, a] += h
        dn[s, a] -= h
        fd[s, a] = (float(rule.pi_of(p, delta, jnp.asarray(up))) -
                    float(rule.pi_of(p, delta, jnp.asarray(dn)))) / (2 * h)
    # The +log2(e) terms of d(q log q) and d(r log r) cancel: F is the exact derivative.
    np.testing.assert_allclose(f, fd, rtol=1e-6, atol=1e-9)
    assert np.abs(f).max() > 1e-3


def test_hand_derived_two_state_case():
  # S = A = 2. Start uniform. Observe (0, 1, 1): k = 1, m = 1.
  st = rule.update(rule.init(2, 2), 0, 1, 1, jnp.float32(0.5))
  # p = 1/2 * [1/2, 1/2] + [0, 1]/2 = [1/4, 3/4]
  np.testing.assert_allclose(st.p, [0.25, 0.75], rtol=1e-6)
  # delta[0,1] = 1/2 * [1/2,1/2] + [0,1]/2 = [1/4, 3/4]; other rows untouched.
  np.testing.assert_allclose(st.delta[0, 1], [0.25, 0.75], rtol=1e-6)
  np.testing.assert_allclose(st.delta[0, 0], [0.5, 0.5])
  np.testing.assert_allclose(st.delta[1], [[0.5, 0.5], [0.5, 0.5]])
  assert int(st.n) == 1 and np.asarray(st.n_sa).tolist() == [[0, 1], [0, 0]]
  # q(.|0) = 1/2 [1/2,1/2] + 1/2 [1/4,3/4] = [3/8, 5/8]; q(.|1) = [1/2, 1/2]
  # r = 1/4 [3/8,5/8] + 3/4 [1/2,1/2] = [15/32, 17/32]
  # F(0,a) = 1/4 sum_t delta[0,a,t] log2(q(t|0)/r(t)); F(1, .) = 3/4 * sum 1/2 log2(16/15 * 16/17)
  l0 = np.log2((3 / 8) / (15 / 32))
  l1 = np.log2((5 / 8) / (17 / 32))
  f00 = 0.25 * (0.5 * l0 + 0.5 * l1)
  f01 = 0.25 * (0.25 * l0 + 0.75 * l1)
  mean = 0.5 * (f00 + f01)
  a00 = 0.5 + 0.5 * 0.5 * (f00 - mean)
  np.testing.assert_allclose(st.alpha[0], [a00, 1 - a00], rtol=1e-5)
  # Row 1: delta rows equal, so F(1,0) = F(1,1): alpha[1] stays uniform.
  np.testing.assert_allclose(st.alpha[1], [0.5, 0.5], rtol=1e-6)
  # Intrinsic PI of the new state by hand.
  q0 = np.array([a00 * 0.5 + (1 - a00) * 0.25, a00 * 0.5 + (1 - a00) * 0.75])
  q1 = np.array([0.5, 0.5])
  r = 0.25 * q0 + 0.75 * q1
  want = 0.25 * np.sum(q0 * np.log2(q0 / r)) + 0.75 * np.sum(q1 * np.log2(q1 / r))
  np.testing.assert_allclose(float(rule.intrinsic_pi(st)), want, rtol=1e-5)


def test_pi_of_deterministic_two_state_flip_is_one_bit():
  # s' = 1 - s surely, p uniform: I = log2 2 = 1 bit; uniform mixing: 0 bits.
  delta = jnp.array([[[0.0, 1.0]], [[1.0, 0.0]]])
  alpha = jnp.ones((2, 1))
  assert float(rule.pi_of(jnp.array([0.5, 0.5]), delta, alpha)) == pytest.approx(1.0)
  assert float(rule.intrinsic_pi(rule.init(2, 2))) == pytest.approx(0.0, abs=1e-7)


@pytest.mark.parametrize("eta", [1e3, 1e6, -1e3])
def test_alpha_rows_stay_distributions_for_extreme_eta(eta):
  rng = np.random.default_rng(1)
  st = rule.init(4, 4)
  floor = 1e-6
  for s, a, t in zip(*_transitions(rng, 4, 4, 50), strict=False):
    st = rule.update(st, s, a, t, jnp.float32(eta), floor)
  alpha = np.asarray(st.alpha)
  assert np.all(np.isfinite(alpha))
  np.testing.assert_allclose(alpha.sum(-1), 1.0, rtol=1e-5)
  assert alpha.min() >= floor * (1 - 1e-6)
  assert np.isclose(alpha.min(), floor, rtol=1e-3), "eta this large must hit the floor"


def test_jit_equals_eager():
  rng = np.random.default_rng(5)
  st_e = st_j = rule.init(3, 4)
  upd_j = jax.jit(rule.update)
  for s, a, t in zip(*_transitions(rng, 3, 4, 20), strict=False):
    st_e = rule.update(st_e, s, a, t, jnp.float32(0.3))
    st_j = upd_j(st_j, s, a, t, jnp.float32(0.3))
  chex.assert_trees_all_close(st_e, st_j, rtol=1e-6)


def test_vmap_equals_loop_and_compiles_once():
  rng = np.random.default_rng(6)
  batch = 5
  s, a, t = (x.reshape(batch, 30) for x in _transitions(rng, 3, 3, batch * 30))

  @jax.jit
  @chex.assert_max_traces(n=1)
  def run(ss, aa, tt):
    def one(ss, aa, tt):
      def body(c, x):
        return rule.update(c, x[0], x[1], x[2], schedules.floored(c.n + 1, 0.05)), None
      return jax.lax.scan(body, rule.init(3, 3), (ss, aa, tt))[0]
    return jax.vmap(one)(ss, aa, tt)

  batched = run(s, a, t)
  run(s[::-1].copy(), a, t)  # a second call with new values must not retrace
  for i in range(batch):
    st = rule.init(3, 3)
    for j in range(30):
      st = rule.update(st, s[i, j], a[i, j], t[i, j], schedules.floored(st.n + 1, 0.05))
    chex.assert_trees_all_close(jax.tree.map(lambda x, i=i: x[i], batched), st, rtol=1e-5, atol=1e-7)


def test_act_samples_the_policy_row():
  st = rule.init(2, 3).replace(alpha=jnp.array([[0.7, 0.2, 0.1], [0.0, 0.0, 1.0]]))
  keys = jax.random.split(jax.random.key(0), 20000)
  a0 = jax.vmap(lambda k: rule.act(k, st, 0))(keys)
  a1 = jax.vmap(lambda k: rule.act(k, st, 1))(keys)
  freq = np.bincount(np.asarray(a0), minlength=3) / len(keys)
  np.testing.assert_allclose(freq, [0.7, 0.2, 0.1], atol=0.015)
  assert np.all(np.asarray(a1) == 2)


def test_clamped_steps_match_reference_float64():
  # eta large enough that entries hit the floor: the clamp path vs the reference.
  rng = np.random.default_rng(11)
  s, a, t = _transitions(rng, 3, 3, 200)
  etas = np.full(200, 200.0)
  ref = RefLearner(3, 3)
  for i in range(200):
    ref.update(int(s[i]), int(a[i]), int(t[i]), 200.0)
  with jax.enable_x64(True):
    got = _run_pimax(3, 3, s, a, t, etas, jnp.float64)
    want = ref.arrays()["alpha"]
    assert np.isclose(want.min(), 1e-6), "test too weak: the floor was never hit"
    np.testing.assert_allclose(np.asarray(got.alpha), want, rtol=1e-9, atol=1e-14)


def test_blocked_update_gives_a_controller_the_same_bits_in_any_batch():
  """`blocks.blocked(rule.update)`: controller 0..3's new state bit-identical at batch 4, 13
  (a padded last block), 48 and 144 of 16-state controllers, and equal to the plain vmap's
  values to float32 rounding."""
  from pimax.engine.blocks import blocked, rule_block
  rng = np.random.default_rng(3)
  n, s_ = 144, 16
  st = rule.LearnerState(p=jnp.asarray(rng.dirichlet(np.ones(s_), n), jnp.float32),
                         delta=jnp.asarray(rng.dirichlet(np.ones(s_), (n, s_, s_)), jnp.float32),
                         alpha=jnp.asarray(rng.dirichlet(np.ones(s_), (n, s_)), jnp.float32),
                         n=jnp.full((n,), 50, jnp.int32), n_sa=jnp.ones((n, s_, s_), jnp.int32))
  args = (st, *(jnp.asarray(rng.integers(0, s_, n)) for _ in range(3)), jnp.full((n,), 0.05, jnp.float32),
          jnp.full((n,), 1e-6, jnp.float32), jnp.ones((n,), bool))
  update = jax.jit(blocked(rule.update, rule_block(s_)))
  first = lambda k: jax.tree.map(lambda x: np.asarray(x)[:4], update(*jax.tree.map(lambda x: x[:k], args)))
  ref = first(4)
  for k in (13, 48, 144):
    chex.assert_trees_all_equal(ref, first(k))
  chex.assert_trees_all_close(ref, jax.tree.map(lambda x: np.asarray(x)[:4], jax.vmap(rule.update)(*args)),
                              rtol=1e-5, atol=1e-7)


def test_floor_zero_is_allowed_and_a_zero_entry_is_absorbing():
  """floor = 0 validates; the replicator step alpha (F - sum alpha F) leaves a zero entry at
  zero for ever, while the others keep learning (the exact-gradient convergence tests need it)."""
  from pimax import config
  assert config.from_dict(dict(learning=dict(floor=0.0))).learning.floor == 0.0
  st = rule.init(3, 3)
  st = st.replace(alpha=st.alpha.at[0].set(jnp.array([0.0, 0.5, 0.5])))
  rng = np.random.default_rng(7)
  for _k in range(300):
    s, a, t = (int(v) for v in rng.integers(0, 3, 3))
    st = rule.update(st, s, a, t, jnp.float32(0.5), 0.0)
  alpha = np.asarray(st.alpha)
  assert alpha[0, 0] == 0.0 and np.isclose(alpha[0].sum(), 1.0)
  assert np.abs(alpha[1:] - 1 / 3).max() > 1e-3  # the rows without a zero moved


def test_an_inactive_update_returns_the_state_bit_for_bit():
  rng = np.random.default_rng(8)
  st = rule.init(4, 4)
  for _ in range(20):
    s, a, t = (int(v) for v in rng.integers(0, 4, 3))
    st = rule.update(st, s, a, t, jnp.float32(0.3))
  same = rule.update(st, 1, 2, 3, jnp.float32(0.3), active=False)
  for f in ("alpha", "p", "delta", "n", "n_sa"):
    np.testing.assert_array_equal(np.asarray(getattr(same, f)), np.asarray(getattr(st, f)), err_msg=f)
  moved = rule.update(st, 1, 2, 3, jnp.float32(0.3), active=True)
  assert not np.array_equal(np.asarray(moved.delta[1, 2]), np.asarray(st.delta[1, 2]))


# ------------------------------------------------------------------ the exact gradient


@pytest.fixture
def x64():
  """float64 for one test (the rest of the session stays float32)."""
  with jax.enable_x64(True):
    yield


def _random_model(rng, s, a):
  delta = rng.dirichlet(np.full(s, 0.5), (s, a))
  alpha = rng.dirichlet(np.ones(a), s)
  return jnp.asarray(delta), jnp.asarray(alpha)


@pytest.mark.parametrize("s,a", [(3, 3), (4, 4), (16, 16)])
def test_the_exact_gradient_is_the_derivative_of_j_along_the_simplex(x64, s, a):
  """Central differences of J(alpha) = I(S';S) at p = pi(alpha) along directions that stay on
  the simplex (each row's change sums to zero) against the exact gradient, float64, 1e-6
  relative; the paper's F (p held fixed) misses p's part of it."""
  rng = np.random.default_rng(s)
  delta, alpha = _random_model(rng, s, a)
  f = np.asarray(rule.exact_gradient(delta, alpha))
  p = rule.stationary(rule.transition(alpha, delta))
  np.testing.assert_allclose(np.asarray(p @ rule.transition(alpha, delta)), np.asarray(p), atol=1e-12)
  paper = np.asarray(rule.policy_gradient(p, delta, alpha))
  h, misses = 1e-6, []
  for _k in range(5):
    v = rng.standard_normal((s, a)) * np.asarray(alpha)
    v -= np.asarray(alpha) * v.sum(-1, keepdims=True)  # rows sum to zero; alpha + h v stays positive
    fd = (float(rule.j_of(delta, alpha + h * v)) - float(rule.j_of(delta, alpha - h * v))) / (2 * h)
    assert np.sum(f * v) == pytest.approx(fd, rel=1e-6, abs=1e-12)
    misses.append(abs(np.sum(paper * v) - fd) / abs(fd))
  assert max(misses) > 1e-3  # the test tells the two gradients apart
  tangent = np.asarray(alpha) * (f - np.sum(np.asarray(alpha) * f, -1, keepdims=True))
  np.testing.assert_allclose(tangent.sum(-1), 0, atol=1e-12)  # a direction on the simplex


def _ascend(delta, alpha, floor, steps, eta=1.0):
  step = jax.jit(lambda al: rule.replicator(al, rule.exact_gradient(delta, al), eta, floor))
  for _ in range(steps):
    alpha = step(alpha)
  return alpha


def test_exact_ascent_on_the_true_kernel_reaches_the_closed_form(x64):
  """noisy_identity(4, 0.1), delta fixed to the true kernel, floor 0: exact natural-gradient
  steps reach the channel capacity 1.372508 bits (a permutation policy). From another start
  they stop at a local maximum below it (the ascent is local)."""
  from pimax.tabular import worlds as tabular
  from tests import helpers
  delta = jnp.asarray(tabular.noisy_identity(4, 0.1))
  best = helpers.noisy_identity_max_pi(4, 0.1)
  assert best == pytest.approx(1.372508, abs=1e-6)
  start = lambda seed: jnp.asarray(np.random.default_rng(seed).dirichlet(np.ones(4), 4))
  alpha = _ascend(delta, start(0), 0.0, 3000)
  assert float(rule.j_of(delta, alpha)) == pytest.approx(best, abs=1e-8)
  assert np.sort(np.asarray(alpha).max(-1)).min() > 1 - 1e-6  # deterministic rows
  local = float(rule.j_of(delta, _ascend(delta, start(2), 0.0, 3000)))
  assert 1.0 < local < best - 0.1


def test_exact_ascent_with_a_floor_meets_the_kkt_conditions(x64):
  """floor 1e-6: the optimum puts the floor's mass on the other actions, so the tangent
  alpha (F - sum alpha F) plateaus (7e-6 here) instead of vanishing; the KKT conditions hold
  (F equal over a row's free entries, no clamped entry's F above them), and J is within the
  floor's cost (1.2e-5) of the closed form."""
  from pimax.tabular import worlds as tabular
  from tests import helpers
  delta = jnp.asarray(tabular.noisy_identity(4, 0.1))
  floor = 1e-6
  alpha = _ascend(delta, jnp.asarray(np.random.default_rng(0).dirichlet(np.ones(4), 4)), floor, 3000)
  a, f = np.asarray(alpha), np.asarray(rule.exact_gradient(delta, alpha))
  tangent = a * (f - (a * f).sum(-1, keepdims=True))
  assert 1e-6 < np.linalg.norm(tangent) < 1e-4  # the plateau: "below 1e-6" would be the wrong test
  free = a > 2 * floor
  lam = np.array([f[s][free[s]].mean() for s in range(4)])
  residual = np.concatenate([(f - lam[:, None])[free], np.maximum(f - lam[:, None], 0)[~free]])
  assert np.abs(residual).max() < 1e-9 and (~free).sum() == 12
  gap = helpers.noisy_identity_max_pi(4, 0.1) - float(rule.j_of(delta, alpha))
  assert 0 < gap < 1e-4


def test_the_paper_gradient_is_the_rule_as_it_was_bit_for_bit():
  """gradient="paper" (the default) computes, bit for bit, the update as written before the
  exact gradient existed (inline below: the paper's F, the replicator step, the clamp), jitted,
  over 300 updates of a 16-state controller."""
  def before(st, s, a, t, eta, floor):
    k = (st.n + 1).astype(jnp.float32)
    m_int = st.n_sa[s, a] + 1
    onehot = jax.nn.one_hot(t, st.n_s, dtype=jnp.float32)
    p = st.p + (onehot - st.p) / (k + 1)
    row = st.delta[s, a] + (onehot - st.delta[s, a]) / (m_int.astype(jnp.float32) + 1)
    delta = st.delta.at[s, a].set(row)
    f = rule.policy_gradient(p, delta, st.alpha)
    alpha = st.alpha + jnp.asarray(eta, jnp.float32) * st.alpha * (f - jnp.sum(st.alpha * f, axis=-1, keepdims=True))
    return rule.LearnerState(p=p, delta=delta, alpha=rule.clamp_rows(alpha, floor), n=st.n + 1,
                             n_sa=st.n_sa.at[s, a].set(m_int))

  rng = np.random.default_rng(11)
  xs = jnp.asarray(rng.integers(0, 16, (300, 3)), jnp.int32)
  eta = jnp.float32(0.05)
  run = lambda f: jax.jit(lambda st: jax.lax.scan(lambda c, x: (f(c, x[0], x[1], x[2]), None), st, xs)[0])(
      rule.init(16, 16))
  old = run(lambda c, s, a, t: before(c, s, a, t, eta, 1e-6))
  for new in (run(lambda c, s, a, t: rule.update(c, s, a, t, eta)),
              run(lambda c, s, a, t: rule.update(c, s, a, t, eta, gradient="paper"))):
    for name in ("alpha", "p", "delta", "n", "n_sa"):
      np.testing.assert_array_equal(np.asarray(getattr(new, name)), np.asarray(getattr(old, name)), err_msg=name)
  exact = run(lambda c, s, a, t: rule.update(c, s, a, t, eta, gradient="exact"))
  assert not np.array_equal(np.asarray(exact.alpha), np.asarray(old.alpha))
  with pytest.raises(ValueError, match="gradient='newton': allowed are 'paper', 'exact'"):
    rule.update(rule.init(2, 2), 0, 0, 0, eta, gradient="newton")
