"""Limits of the world and the machine that a value can pass every type check and still break:
a chain longer than its arena, a seed PRNG keys cannot hold, a run whose arrays cannot fit in
memory. Each is one `ConfigError` line naming the value and the limit. Plain Python.
"""

from __future__ import annotations

import os

from pimax.chain import params as chain_params
from pimax.config.names import ConfigError, resolved_params

SEED_MAX = 2**32 - 1  # seeds become uint32 PRNG keys


def max_robots(p: chain_params.ChainParams) -> int:
  """The longest chain that starts straight inside the arena's walls (it lies along x, centred)."""
  return int((p.arena_side - p.body_diameter) // p.spacing) + 1


def check_world(exp) -> None:
  """The chain fits its arena at every physics point; the seeds fit uint32; steps fit int32."""
  if exp.steps >= 2**31:
    raise ConfigError(f"steps={exp.steps:,}: must be < 2^31 = {2**31:,} (a run counts its steps in int32)")
  longest = max(exp.robots)
  for point in exp.physics_points():
    p = resolved_params(point)
    if longest > max_robots(p):
      raise ConfigError(
        f"robots={longest}: a straight chain of {longest} is {(longest - 1) * p.spacing + p.body_diameter:.2f} m "
        f"long, longer than the {p.arena_side:g} m arena (physics.arena_side); allowed are robots <= "
        f"{max_robots(p)} there"
      )
  seeds = exp.seeds if isinstance(exp.seeds, tuple) else (exp.seeds - 1,)
  for s in seeds:
    if s > SEED_MAX:
      raise ConfigError(f"seeds: {s} is beyond uint32; allowed are seeds 0 to {SEED_MAX:,}")


def state_bytes(exp) -> int:
  """About how many bytes one copy of the experiment's state and logs takes (the arrays that
  grow with `steps`: the logs, the analysis streams, the recorded window; and the learners)."""
  m = exp.metrics
  logs, windows = exp.steps // m.log_every, exp.steps // m.coverage_window
  total = 0
  for run in exp.runs():
    split = run.control == "split"  # a controller per wheel, of `bins` states; or per robot, of bins^2
    c, s = (2 * run.robots, run.bins) if split else (run.robots, run.bins ** 2)
    total += 4 * (logs * (2 * c + 1) + windows) + 2 * run.robots * m.record_window
    total += 4 * c * s * s * (2 * s + 2) + 8 * (m.traj_head + m.traj_tail)  # learners; the two paths
    if m.streams:
      total += 4 * exp.steps * (2 * run.robots + c + 2 * run.robots)
  return total


def memory_bytes() -> int | None:
  """This machine's physical memory (None where the OS does not say)."""
  try:
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
  except (ValueError, OSError, AttributeError):
    return None


def _size(n: float) -> str:
  for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
    if n < 1024 or unit == "PiB":
      return f"{n:.1f} {unit}" if unit != "B" else f"{n:.0f} B"
    n /= 1024
  raise AssertionError


def check_memory(exp, memory: int | None = None) -> None:
  """Refuses a run whose state (twice: on the devices and copied to the host at the end) would
  not fit this machine's memory, before anything is allocated. Asked when a run starts, not when
  a results directory is read (a run made on a larger machine still reads here)."""
  memory = memory_bytes() if memory is None else memory
  need = 2 * state_bytes(exp)
  if memory and need > memory:
    raise ConfigError(f"steps={exp.steps:,}: its arrays would need about {_size(need)} (logs every "
                      f"metrics.log_every={exp.metrics.log_every:,} steps"
                      f"{', every step streamed' if exp.metrics.streams else ''}, {len(exp.runs())} runs), "
                      f"more than this machine's {_size(memory)} of memory; lower steps or raise metrics.log_every")
