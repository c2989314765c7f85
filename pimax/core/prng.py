"""The runs' random numbers: JAX's threefry2x32 (its partitionable form, JAX's default), bit for
bit, computed in straight-line code.

On a CPU, JAX lowers threefry's 20 rounds as a loop of 5 iterations (it compiles faster), and
XLA runs every iteration as its own few kernels: a control step of the learning makes three
draws per run (split the key, split the act key per controller, one categorical per
controller), which costs more than the learning itself for a small experiment. `IMPL` is the
same hash written out round by round with jax.numpy, which XLA fuses into one kernel per draw.
Keys of `IMPL` hold the same two uint32 words as threefry2x32 keys, and every draw from them
(split, fold_in, uniform, normal, categorical) gives the bits threefry2x32 gives (tested), so
the switch changes no number a run computes.
"""

from __future__ import annotations

import math

import jax
import jax.extend.random as jex_random
import jax.numpy as jnp
import numpy as np

ROTATIONS = ((13, 15, 26, 6), (17, 29, 16, 24))
PARITY = 0x1BD11BDA  # the Threefish key-schedule constant


def _rotate_left(x, r: int):
  return (x << np.uint32(r)) | (x >> np.uint32(32 - r))


def hash2x32(k1, k2, x1, x2):
  """Threefry-2x32 with 20 rounds (Salmon et al. 2011) of counters (x1, x2) under key (k1, k2)."""
  ks = (k1, k2, k1 ^ k2 ^ np.uint32(PARITY))
  x1, x2 = x1 + ks[0], x2 + ks[1]
  for i in range(5):
    for r in ROTATIONS[i % 2]:
      x1 = x1 + x2
      x2 = _rotate_left(x2, r) ^ x1
    x1 = x1 + ks[(i + 1) % 3]
    x2 = x2 + ks[(i + 2) % 3] + np.uint32(i + 1)
  return x1, x2


def _counters(shape):
  """The 64-bit linear index of every element of ``shape`` as (high, low) uint32 words."""
  n = math.prod(shape)
  if n >= 2 ** 32:
    raise NotImplementedError("more than 2^32 random values in one draw")
  low = jnp.arange(n, dtype=jnp.uint32).reshape(shape)
  return jnp.zeros(shape, jnp.uint32), low


def _split(key, shape):
  hi, lo = _counters(tuple(shape))
  b1, b2 = hash2x32(key[0], key[1], hi, lo)
  return jnp.stack([b1, b2], axis=b1.ndim)


def _random_bits(key, bit_width: int, shape):
  hi, lo = _counters(tuple(shape))
  b1, b2 = hash2x32(key[0], key[1], hi, lo)
  if bit_width == 64:
    return (b1.astype(jnp.uint64) << np.uint64(32)) | b2.astype(jnp.uint64)
  bits = b1 ^ b2
  return bits if bit_width == 32 else bits.astype({8: jnp.uint8, 16: jnp.uint16}[bit_width])


def _fold_in(key, data):
  count = jex_random.threefry_prng_impl.seed(jnp.asarray(data, jnp.uint32))  # the counters (0, data)
  b1, b2 = hash2x32(key[0], key[1], count[:1], count[1:])
  return jnp.concatenate([b1, b2])


IMPL = jex_random.define_prng_impl(key_shape=(2,), seed=jex_random.threefry_prng_impl.seed, split=_split,
                                   random_bits=_random_bits, fold_in=_fold_in, name="threefry2x32_unrolled",
                                   tag="fru")


def key(seed):
  """A key of `IMPL` from an integer seed (the words threefry2x32 would make of it)."""
  return jax.random.key(seed, impl=IMPL)


def wrap(data):
  """A key of `IMPL` from its saved key data (..., 2) uint32."""
  return jax.random.wrap_key_data(data, impl=IMPL)
