"""Tabular worlds: exact PI, known maxima, and that the rule learns."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pimax.core import schedules
from pimax.tabular import worlds as tabular
from tests import helpers


def test_worlds_are_stochastic_tensors():
  for w in (tabular.identity(4), tabular.noisy_identity(4, 0.2), tabular.lag(4, 0.5)):
    assert w.shape == (4, 4, 4)
    np.testing.assert_allclose(w.sum(-1), 1.0)
  # Entry by entry: s' = a (identity); s' = a with 0.8, each other state 0.2 / 3 (noisy), whatever s.
  for s in range(4):
    np.testing.assert_array_equal(tabular.identity(4)[s], np.eye(4))
    np.testing.assert_allclose(tabular.noisy_identity(4, 0.2)[s], np.where(np.eye(4) == 1, 0.8, 0.2 / 3))
  assert set(np.unique(tabular.lag(4, 0.5))) == {0.0, 1.0}  # deterministic


def test_lag_world_moves_part_way():
  w = tabular.lag(4, 0.5)
  nxt = w.argmax(-1)
  # Half-way from -3/4 to +3/4 (either way) is 0, which bins to 2; -3/4 -> -1/4 is bin 1.
  assert nxt[0, 3] == 2 and nxt[3, 0] == 2 and nxt[0, 1] == 1
  assert np.all(nxt[np.arange(4), np.arange(4)] == np.arange(4))
  np.testing.assert_array_equal(tabular.lag(4, 1.0), tabular.identity(4))


def test_true_pi_known_values():
  n = 3
  perm = jnp.asarray(np.eye(n)[[1, 2, 0]], jnp.float32)
  uniform = jnp.full((n, n), 1.0 / n)
  assert float(tabular.true_pi(tabular.identity(n), perm)) == pytest.approx(np.log2(3), rel=1e-5)
  assert float(tabular.true_pi(tabular.identity(n), uniform)) == pytest.approx(0.0, abs=1e-6)
  ni = tabular.noisy_identity(n, 0.1)
  assert float(tabular.true_pi(ni, perm)) == pytest.approx(helpers.noisy_identity_max_pi(n, 0.1), rel=1e-4)


@pytest.mark.parametrize("world,closed", [
    (tabular.identity(3), np.log2(3)),
    (tabular.noisy_identity(3, 0.1), helpers.noisy_identity_max_pi(3, 0.1)),
])
def test_max_pi_finds_the_closed_form(world, closed):
  assert tabular.max_pi(world, restarts=4) == pytest.approx(closed, rel=1e-6)


def test_max_pi_of_lag_world_bounds_random_policies():
  world = tabular.lag(4, 0.5)
  best = tabular.max_pi(world, restarts=8)
  # A 3-cycle of deterministic commands exists (0 -> 2 -> 3 -> ... ), so >= log2 3.
  assert best >= np.log2(3) - 1e-4  # eig-based stationary distributions: ~1e-5 accurate
  rng = np.random.default_rng(0)
  alphas = rng.dirichlet(np.ones(4) * 0.3, size=(300, 4))
  pis = np.asarray(jax.vmap(lambda a: tabular.true_pi(world, a))(jnp.asarray(alphas, jnp.float32)))
  assert pis.max() <= best + 1e-4
  assert pis.max() > 0.5 * best  # the random policies are not all trivial


def test_the_rule_learns_on_noisy_identity():
  """S = A = 3, 8 seeds, 2*10^4 steps, floored schedule.

  The uniform policy has true PI exactly 0 here (s' ignores s), and the max is
  1.016 bits. We ask for a mean above 0.9 bits (89 % of the max): in our runs
  every seed was at 1.0160 bits by step 5000, while a learner that does not
  move its policy stays at 0 and one that climbs the wrong way falls below.
  """
  world = tabular.noisy_identity(3, 0.1)
  run = tabular.make_run(world, 20000, 5000, schedules.make("floored", eta_min=0.01))
  state, log = run(jax.random.split(jax.random.key(0), 8))
  final = np.asarray(log["true_pi"][:, -1])
  assert final.mean() > 0.9, final
  assert np.all(np.diff(np.asarray(log["true_pi"]).mean(0)) > -0.05)
  np.testing.assert_allclose(np.asarray(state.learner.alpha).sum(-1), 1, rtol=1e-5)
