"""The learning rule of docs/method.md §1, for one controller.

Every function here is written for a single, unbatched controller and is pure,
so callers `jit` and `vmap` it at the call site (a batch of runs, the
controllers of a chain).

Conventions:
  * ``k = n + 1`` is the index of the sample being absorbed. The caller picks
    the policy step ``eta`` from a schedule of ``k`` (`pimax.core.schedules`), so the
    rule itself never hides a learning-rate choice.
  * After the replicator step every entry of ``alpha`` is clamped to at least
    ``floor`` and its row renormalised (`clamp_rows`). The paper is silent on
    this; it keeps alpha a distribution for any eta (a large eta can push an
    entry negative). ``eta`` and ``floor`` may be traced per-run scalars.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from jax.scipy.special import xlogy

LN2 = 0.6931471805599453


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class LearnerState:
  """What one controller knows. All fields are arrays."""

  p: jax.Array  # (S,) float: sampled sensor distribution p(s)
  delta: jax.Array  # (S, A, S) float: sampled world model delta(s'|s,a)
  alpha: jax.Array  # (S, A) float: policy alpha(a|s), rows sum to 1
  n: jax.Array  # () int32: number of updates so far
  n_sa: jax.Array  # (S, A) int32: visits of each (s, a) row

  def replace(self, **kw) -> LearnerState:
    return dataclasses.replace(self, **kw)

  @property
  def n_s(self) -> int:
    return self.alpha.shape[-2]

  @property
  def n_a(self) -> int:
    return self.alpha.shape[-1]


def init(n_s: int, n_a: int, dtype=jnp.float32) -> LearnerState:
  """The starting state: uniform p, delta and alpha, counters zero."""
  if n_s < 1 or n_a < 1:
    raise ValueError(f"n_s and n_a must be >= 1, got n_s={n_s}, n_a={n_a}")
  return LearnerState(
      p=jnp.full((n_s,), 1.0 / n_s, dtype),
      delta=jnp.full((n_s, n_a, n_s), 1.0 / n_s, dtype),
      alpha=jnp.full((n_s, n_a), 1.0 / n_a, dtype),
      n=jnp.zeros((), jnp.int32),
      n_sa=jnp.zeros((n_s, n_a), jnp.int32),
  )


def transition(alpha: jax.Array, delta: jax.Array) -> jax.Array:
  """q(s'|s) = sum_a alpha(a|s) delta(s'|s,a); shape (S, S)."""
  return jnp.einsum("sa,sat->st", alpha, delta)


def policy_gradient(p: jax.Array, delta: jax.Array, alpha: jax.Array) -> jax.Array:
  """F(s,a) = p(s) sum_s' delta(s'|s,a) log2(q(s'|s)/r(s')), i.e. dI/dalpha.

  This is the partial derivative of `intrinsic_pi` with respect to alpha with
  p and delta held fixed (method §1). Shape (S, A).
  """
  q = transition(alpha, delta)
  r = p @ q
  ratio = jnp.where(q > 0, q, 1.0) / jnp.where(r > 0, r, 1.0)[None, :]
  log_ratio = jnp.where(q > 0, jnp.log2(ratio), 0.0)  # (S, S')
  return p[:, None] * jnp.einsum("sat,st->sa", delta, log_ratio)


def pi_of(p: jax.Array, delta: jax.Array, alpha: jax.Array) -> jax.Array:
  """I(S';S) = sum_s p(s) sum_s' q(s'|s) log2(q(s'|s)/r(s')) in bits, with 0 log 0 = 0.

  Summed term by term as written (xlogy of the joint and the ratio), not as H(r) - H(S'|S):
  the difference of two entropies of a few bits loses ~1e-5 of a PI of 0.1 bits in float32.
  """
  q = transition(alpha, delta)
  r = p @ q
  joint = p[:, None] * q
  ratio = jnp.where(q > 0, q, 1.0) / jnp.where(r > 0, r, 1.0)[None, :]
  return jnp.sum(xlogy(joint, ratio)) / LN2


def stationary(q: jax.Array) -> jax.Array:
  """The stationary distribution pi of the chain q (S, S): the solution of
  pi (I - Q + 1 1^T) = 1^T, i.e. pi Q = pi with sum(pi) = 1 (unique where q > 0: docs/method.md
  §7). A linear solve, so `jax.grad` differentiates through it."""
  n = q.shape[-1]
  m = jnp.eye(n, dtype=q.dtype) - q + 1.0
  return jnp.linalg.solve(m.T, jnp.ones((n,), q.dtype))


def j_of(delta: jax.Array, alpha: jax.Array) -> jax.Array:
  """J(alpha) = I(S';S) in bits with p = pi(alpha, delta), the stationary distribution of the
  model chain q(s'|s) = sum_a alpha(a|s) delta(s'|s,a): the PI the policy attains on its model."""
  return pi_of(stationary(transition(alpha, delta)), delta, alpha)


def exact_gradient(delta: jax.Array, alpha: jax.Array) -> jax.Array:
  """F(s,a) = dJ/dalpha(a|s), p's dependence on the policy included (through the linear solve
  of `stationary`). Shape (S, A). Per-row constants do not matter: the replicator step removes
  them."""
  return jax.grad(j_of, argnums=1)(delta, alpha)


def gradient_of(name: str, p: jax.Array, delta: jax.Array, alpha: jax.Array) -> jax.Array:
  """The rule's F by name: "paper" (`policy_gradient`, p held fixed) or "exact" (`exact_gradient`)."""
  if name == "paper":
    return policy_gradient(p, delta, alpha)
  if name == "exact":
    return exact_gradient(delta, alpha)
  raise ValueError(f"gradient={name!r}: allowed are 'paper', 'exact'")


def intrinsic_pi(state: LearnerState) -> jax.Array:
  """The predictive information the controller believes in, in bits."""
  return pi_of(state.p, state.delta, state.alpha)


def update(state: LearnerState, s, a, s_next, eta, floor=1e-6, active=True, gradient: str = "paper") -> LearnerState:
  """Absorbs one transition (s, a, s') and takes one natural-gradient step.

  Args:
    state: the controller before the transition.
    s, a, s_next: int scalars, the observed transition.
    eta: scalar array, the policy step size eta_k for k = state.n + 1.
    floor: lower clamp for alpha entries before each row is renormalised.
    active: bool scalar; where False the controller absorbs nothing and the state is returned
      unchanged (a frozen run). Applied to the one delta row the update touches, so a batch of
      mostly active controllers costs no select over every delta entry.
    gradient: static, "paper" (F with p held fixed, the study's rule) or "exact" (dJ/dalpha
      through the stationary distribution of the model chain; `exact_gradient`).

  Returns:
    The updated LearnerState. The gradient uses the updated p and delta and
    the previous alpha (the method's typo fix, §1).
  """
  dtype = state.p.dtype
  active = jnp.asarray(active)
  k = (state.n + 1).astype(dtype)
  m_int = state.n_sa[s, a] + 1
  m = m_int.astype(dtype)
  onehot = jax.nn.one_hot(s_next, state.n_s, dtype=dtype)

  # k/(k+1) x + e/(k+1) written as x + (e - x)/(k+1): the same number, with
  # less float32 rounding over 10^6 updates.
  p = state.p + (onehot - state.p) / (k + 1)
  old_row = state.delta[s, a]
  row = old_row + (onehot - old_row) / (m + 1)
  delta = state.delta.at[s, a].set(jnp.where(active, row, old_row))

  alpha = replicator(state.alpha, gradient_of(gradient, p, delta, state.alpha), eta, floor)

  return LearnerState(
      p=jnp.where(active, p, state.p),
      delta=delta,
      alpha=jnp.where(active, alpha, state.alpha),
      n=jnp.where(active, state.n + 1, state.n),
      n_sa=state.n_sa.at[s, a].set(jnp.where(active, m_int, state.n_sa[s, a])),
  )


def replicator(alpha: jax.Array, f: jax.Array, eta, floor) -> jax.Array:
  """The natural-gradient step alpha + eta alpha (F - sum_a alpha F), clamped (`clamp_rows`)."""
  mean_f = jnp.sum(alpha * f, axis=-1, keepdims=True)
  return clamp_rows(alpha + jnp.asarray(eta, alpha.dtype) * alpha * (f - mean_f), floor)


def clamp_rows(alpha: jax.Array, floor) -> jax.Array:
  """Clamps each entry to >= floor and renormalises each row to sum 1.

  The renormalisation rescales only the mass above the floor, so clamped
  entries stay at ``floor`` and no entry falls below it however far a large
  eta overshot; a row with nothing to clamp is only divided by its sum.
  """
  x = jnp.maximum(alpha, floor)
  plain = x / jnp.sum(x, axis=-1, keepdims=True)
  excess = x - floor
  free = 1.0 - floor * alpha.shape[-1]
  pinned = floor + excess * (free / jnp.sum(excess, axis=-1, keepdims=True))
  # Plain division where nothing was clamped: subtracting and re-adding the
  # floor costs two roundings a step, which bias float32 alpha over 10^3 steps.
  return jnp.where(jnp.any(alpha < floor, axis=-1, keepdims=True), pinned, plain)


def act(key: jax.Array, state: LearnerState, s) -> jax.Array:
  """Samples a ~ Categorical(alpha[s]) (int32 scalar)."""
  return act_on(key, state.alpha, s)


def act_on(key: jax.Array, alpha: jax.Array, s) -> jax.Array:
  """`act` from the policy table alone (what a batched caller hands it, leaving delta be)."""
  return jax.random.categorical(key, jnp.log(alpha[s])).astype(jnp.int32)
