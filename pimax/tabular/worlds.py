"""Tabular worlds: a transition tensor T[s, a, s'] stepped with the rule.

A cheap, exactly analysable stand-in for the robot: the true predictive
information of any policy is computable from T (with the policy's stationary
distribution), so we can check that the rule climbs towards a known maximum.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
import scipy.optimize

from pimax.core import rule, schedules

# --------------------------------------------------------------------------- worlds


def identity(n: int) -> np.ndarray:
  """s' = a. Max PI log2 n (any permutation policy)."""
  return np.tile(np.eye(n)[None], (n, 1, 1))


def noisy_identity(n: int, noise: float) -> np.ndarray:
  """s' = a with probability 1 - noise, else one of the other n-1 states uniformly.

  S' depends on S only through A, so I(S';S) <= capacity of this symmetric
  channel, log2 n - H2(noise) - noise log2(n-1), reached by a permutation
  policy (doubly stochastic chain, uniform stationary distribution).
  """
  if not 0.0 <= noise <= 1.0:
    raise ValueError(f"noise={noise}: must be in [0, 1]")
  ch = np.full((n, n), noise / (n - 1)) if n > 1 else np.ones((1, 1))
  np.fill_diagonal(ch, 1.0 - noise if n > 1 else 1.0)
  return np.tile(ch[None], (n, 1, 1))


def lag(n: int, gain: float) -> np.ndarray:
  """A first-order lag imitating a wheel: v' = v + gain (c - v), then binned.

  State and action are bins of [-1, 1] with centres (2i+1)/n - 1; the next
  velocity moves a fraction ``gain`` of the way from the current velocity
  towards the commanded one (gain = 1 is `identity`). Deterministic.
  """
  if not 0.0 < gain <= 1.0:
    raise ValueError(f"gain={gain}: must be in (0, 1]")
  centres = (2 * np.arange(n) + 1) / n - 1
  v = centres[:, None] + gain * (centres[None, :] - centres[:, None])
  nxt = np.clip(np.floor((v + 1) / 2 * n + 1e-9), 0, n - 1).astype(int)
  t = np.zeros((n, n, n))
  s, a = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
  t[s, a, nxt] = 1.0
  return t


# ------------------------------------------------------------------ exact analysis


def stationary(chain: jax.Array) -> jax.Array:
  """A stationary distribution of a row-stochastic (S, S) matrix.

  Least squares on [P^T - I; 1^T] pi = [0; 1]: for a reducible chain this is
  the minimum-norm point of the stationary set, still a distribution.
  """
  n = chain.shape[0]
  a = jnp.concatenate([chain.T - jnp.eye(n, dtype=chain.dtype), jnp.ones((1, n), chain.dtype)])
  b = jnp.concatenate([jnp.zeros((n,), chain.dtype), jnp.ones((1,), chain.dtype)])
  pi = jnp.linalg.lstsq(a, b)[0]
  pi = jnp.clip(pi, 0.0, None)
  return pi / jnp.sum(pi)


def true_pi(world: jax.Array, alpha: jax.Array) -> jax.Array:
  """I(S_{t+1}; S_t) of the policy alpha in the world T at stationarity (bits)."""
  world = jnp.asarray(world, alpha.dtype)
  q = jnp.einsum("sa,sat->st", alpha, world)
  return rule.pi_of(stationary(q), world, alpha)


def max_pi(world: np.ndarray, restarts: int = 16, steps: int = 500, seed: int = 0) -> float:
  """Numerical maximum of `true_pi` over policies (bits), in float64 NumPy/SciPy.

  Deterministic policies are enumerated when there are few (A^S <= 4096);
  then L-BFGS on softmax logits from random interior starts refines. The
  result is the best value found: a lower bound on the supremum, tight for
  the shipped worlds (checked against the closed forms in the tests).
  """
  world = np.asarray(world, np.float64)
  n_s, n_a, _ = world.shape

  def pi_np(alpha):
    q = np.einsum("sa,sat->st", alpha, world)
    w, v = np.linalg.eig(q.T)
    best = -1.0
    # Every closed class has its own stationary distribution; take the best.
    for i in np.flatnonzero(np.abs(w - 1) < 1e-9):
      pi = np.abs(np.real(v[:, i]))
      pi /= pi.sum()
      best = max(best, _pi_np(pi, q))
    return best

  best = 0.0
  if n_a**n_s <= 4096:
    for choice in itertools.product(range(n_a), repeat=n_s):
      alpha = np.eye(n_a)[list(choice)]
      best = max(best, pi_np(alpha))
  rng = np.random.default_rng(seed)

  def neg(lg):
    lg = lg.reshape(n_s, n_a)
    e = np.exp(lg - lg.max(-1, keepdims=True))
    return -pi_np(e / e.sum(-1, keepdims=True))

  for _ in range(restarts):
    res = scipy.optimize.minimize(neg, rng.normal(size=n_s * n_a) * 2.0, method="L-BFGS-B",
                                  options={"maxiter": steps})
    best = max(best, -float(res.fun))
  return float(best)


def _pi_np(pi, q):
  r = pi @ q
  with np.errstate(divide="ignore", invalid="ignore"):
    t = np.where(q > 0, q * np.log2(q / np.where(r > 0, r, 1)[None]), 0.0)
  return float(np.sum(pi[:, None] * t))


# ------------------------------------------------------------------ running the rule


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class TabularState:
  learner: rule.LearnerState
  s: jax.Array  # () int32: current world state
  key: jax.Array  # PRNG key


def make_run(world: np.ndarray, n_steps: int, log_every: int,
             eta_fn: Callable = schedules.harmonic, floor: float = 1e-6):
  """Builds ``run(keys) -> (final_state, log)`` for a batch of seeds.

  ``log`` has ``intrinsic_pi`` and ``true_pi`` of shape (seeds, n_steps // log_every),
  each taken after the steps of that interval. One `lax.scan` over time, one
  `vmap` over seeds, jitted once.
  """
  if n_steps % log_every:
    raise ValueError(f"n_steps={n_steps} must be a multiple of log_every={log_every}")
  world_j = jnp.asarray(world, jnp.float32)
  n_s, n_a, _ = world.shape
  cdf = jnp.cumsum(world_j, axis=-1)

  def step(carry: TabularState, _):
    key, k_act, k_world = jax.random.split(carry.key, 3)
    a = rule.act(k_act, carry.learner, carry.s)
    u = jax.random.uniform(k_world)
    s_next = jnp.minimum(jnp.searchsorted(cdf[carry.s, a], u, side="right"), n_s - 1).astype(jnp.int32)
    eta = eta_fn(carry.learner.n + 1)
    learner = rule.update(carry.learner, carry.s, a, s_next, eta, floor)
    return TabularState(learner=learner, s=s_next, key=key), None

  def interval(carry, _):
    carry, _ = jax.lax.scan(step, carry, None, length=log_every)
    return carry, {
        "intrinsic_pi": rule.intrinsic_pi(carry.learner),
        "true_pi": true_pi(world_j, carry.learner.alpha),
    }

  def run_one(key):
    k0, k1 = jax.random.split(key)
    s0 = jax.random.randint(k0, (), 0, n_s, jnp.int32)
    state = TabularState(learner=rule.init(n_s, n_a), s=s0, key=k1)
    return jax.lax.scan(interval, state, None, length=n_steps // log_every)

  return jax.jit(jax.vmap(run_one))


WORLDS = {
    "identity": lambda n, **kw: identity(n),
    "noisy_identity": lambda n, noise=0.1, **kw: noisy_identity(n, noise),
    "lag": lambda n, gain=0.5, **kw: lag(n, gain),
}
