"""Runs over devices: a 1-D mesh along the run axis, global arrays from host values, and back.

Every cohort's (padded) runs and every group's worlds are split over the devices of all
hosts; each device steps its own runs inside `shard_map`, with no communication.
"""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import AxisType, NamedSharding
from jax.sharding import PartitionSpec as P


def make_mesh(backend: str | None = None, count: int | None = None):
  """A 1-D mesh over every device (all hosts) of ``backend`` (default: JAX's) along the run axis,
  or over its first ``count``.

  Auto axis types: MJX's internal scatters fail under explicit sharding.
  """
  devices = jax.devices(backend)[:count]
  return jax.make_mesh((len(devices),), ("runs",), axis_types=(AxisType.Auto,), devices=devices)


def put_global(x, sharding):
  """A global array from a host value every process holds in full (multi-host safe)."""
  x = np.asarray(x)
  return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])


def runs_sharding(mesh) -> NamedSharding:
  return NamedSharding(mesh, P("runs"))


def host(tree, n: int | None = None):
  """Global (possibly sharded, possibly multi-host) arrays as NumPy, the first n runs only."""
  if jax.process_count() > 1:
    from jax.experimental import multihost_utils
    tree = multihost_utils.process_allgather(tree, tiled=True)
  return jax.tree.map(lambda x: np.asarray(x)[:n] if n is not None else np.asarray(x), tree)


def is_writer() -> bool:
  """Process 0 writes results; every process writes its shards of a checkpoint."""
  return jax.process_index() == 0
