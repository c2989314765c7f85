"""Batched work whose every number is independent of the batch it sits in.

XLA:CPU emits a reduction or a contraction by the shape of the whole array: a vmapped
`rule.update` of 4 controllers and the same controllers among 144 round their sums
differently, so a run's learning would depend on which other runs share its program (1-2
alone and 1-2 beside the grid's chains differed in float32's last bits from the first 10³
steps). `blocked(fn, size)` instead maps ``fn`` over fixed-shape blocks of ``size`` items
(`lax.map` of a vmap, the last block padded with copies of the last item): XLA compiles one
loop body of one shape, whatever the batch, so an item's numbers are the same alone, beside
others, or in any layout of its program's runs.

The block sizes are static functions of what is batched (a controller's state count for the
rule, a constant for per-run metrics), never of the batch, which is what bit-identity needs.
Measured per control step for each size: `benchmarks/cpu_step.py`.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

RUN_BLOCK = 8  # per-run metrics (coverage entropies): runs per block


def rule_block(n_states: int) -> int:
  """Controllers per block of the batched rule for controllers of ``n_states`` states: as
  many as keep one block's tables small (128 // S, between 2 and 16). Timed on 2 cores (an
  update at grid sizes): 16 or 32 are fastest for S = 4 (16 pads a lone 5-10 run's 10
  controllers less), 4 to 8 for S = 16."""
  return max(2, min(16, 128 // n_states))


def blocked(fn: Callable, size: int) -> Callable:
  """``fn`` (written for one item) over the leading axis of every argument, in blocks of
  ``size`` items: the same values as ``jax.vmap(fn)``, rounded as a batch of ``size`` rounds
  them, for any number of items."""

  def apply(*args):
    n = jax.tree.leaves(args)[0].shape[0]
    blocks = -(-n // size)
    pad = blocks * size - n

    def split(x):
      if pad:
        x = x[jnp.minimum(jnp.arange(n + pad), n - 1)]
      return x.reshape((blocks, size) + x.shape[1:])

    out = jax.lax.map(lambda xs: jax.vmap(fn)(*xs), jax.tree.map(split, args))
    return jax.tree.map(lambda y: y.reshape((blocks * size,) + y.shape[2:])[:n], out)

  return apply
