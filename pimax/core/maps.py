"""Index maps and controller surgery of docs/method.md §2 (pure functions).

Joint index of a combined controller over two wheels: ``s = s_l + b * s_r``
(so ``s_l = s mod b``, ``s_r = s div b``), likewise for actions. In an array
indexed by the joint state, reshaping an axis of size b*b to (b, b) therefore
gives (s_r, s_l), right wheel major.
"""

from __future__ import annotations

import jax.numpy as jnp

from pimax.core.rule import LearnerState


def joint_index(i_l, i_r, b: int):
  """(left, right) bin pair -> joint index i_l + b * i_r."""
  return i_l + b * i_r


def split_index(i, b: int):
  """Joint index -> (left, right) bins: (i mod b, i div b)."""
  return i % b, i // b


def combined_policy(alpha_l, alpha_r):
  """The combined policy of two split ones: alpha[s, a] = alpha_l[s_l, a_l] alpha_r[s_r, a_r]
  over joint indices (right wheel major), (b, b) x (b, b) -> (b^2, b^2)."""
  b = alpha_l.shape[-1]
  return jnp.einsum("lm,rn->rlnm", alpha_l, alpha_r).reshape(b * b, b * b)


def combined_from_split(left: LearnerState, right: LearnerState) -> LearnerState:
  """A combined controller whose tables are the products of two split ones.

  alpha_c[s,a] = alpha_l[s_l,a_l] alpha_r[s_r,a_r], p_c[s] = p_l[s_l] p_r[s_r],
  delta_c[s,a,s'] = delta_l[s_l,a_l,s'_l] delta_r[s_r,a_r,s'_r].

  Counters: ``n`` is the smaller of the two (they are equal for wheels of one
  robot, which update every step together); ``n_sa[s,a]`` is the minimum of
  the two factor rows' counts, a lower bound on how often the joint row can
  have been visited, so the seeded delta rows are neither over- nor
  under-trusted by more than the factors were.
  """
  b = left.n_s
  if left.alpha.shape != right.alpha.shape or left.n_s != left.n_a:
    raise ValueError(
        f"combined_from_split needs two square controllers of one size, got "
        f"{left.alpha.shape} and {right.alpha.shape}")
  bb = b * b
  # Index letters: l/r = left/right sensor, m/n = left/right action,
  # x/y = left/right next sensor. Joint axes are laid out (right, left).
  alpha = combined_policy(left.alpha, right.alpha)
  p = jnp.einsum("l,r->rl", left.p, right.p).reshape(bb)
  delta = jnp.einsum("lmx,rny->rlnmyx", left.delta, right.delta).reshape(bb, bb, bb)
  n_sa = jnp.minimum(left.n_sa[None, :, None, :], right.n_sa[:, None, :, None]).reshape(bb, bb)
  return LearnerState(p=p, delta=delta, alpha=alpha, n=jnp.minimum(left.n, right.n), n_sa=n_sa)


def upscale_policy(alpha):
  """alpha_2b[a|s] ∝ alpha_b[a div 2 | s div 2] (each row renormalised)."""
  up = jnp.repeat(jnp.repeat(alpha, 2, axis=-2), 2, axis=-1)
  return up / jnp.sum(up, axis=-1, keepdims=True)


def upscale(state: LearnerState) -> LearnerState:
  """Seeds a controller of 2b bins from one of b bins by splitting each cell.

  Policy as `upscale_policy`; p and each delta row split each cell's mass
  evenly over its two halves; counts carry over to both halves (the seeded
  tables are as trusted as the cells they came from).
  """
  p = _repeat_axes(state.p, (0,)) / 2
  delta = _repeat_axes(state.delta, (0, 1, 2)) / 2
  return LearnerState(
      p=p,
      delta=delta,
      alpha=upscale_policy(state.alpha),
      n=state.n,
      n_sa=_repeat_axes(state.n_sa, (0, 1)),
  )


def _repeat_axes(x, axes):
  for ax in axes:
    x = jnp.repeat(x, 2, axis=ax)
  return x
