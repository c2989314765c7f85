"""Every physical constant of the robot chain, and their checks, in plain Python.

The method (docs/method.md §4) fixes the robot: a Khepera-like disc on two velocity-servoed
wheels, neighbours joined by a ±0.9 rad vertical hinge, an 8 m walled arena, 10 Hz control.
`ChainParams` holds the numbers that realise it; `validate` rejects meaningless values with
one line naming the field. Nothing here imports MuJoCo or JAX, so a configuration file is
checked in well under a second.
"""

from __future__ import annotations

import dataclasses
import math


@dataclasses.dataclass(frozen=True)
class ChainParams:
  """Every physical constant of the chain, in SI units (rad, m, kg, s)."""

  body_diameter: float = 0.10  # m, Khepera-like disc
  body_height: float = 0.03  # m
  body_mass: float = 0.08  # kg
  wheel_radius: float = 0.02  # m
  wheel_mass: float = 0.005  # kg
  wheel_track: float = 0.06  # m between the two wheel centres (they sit inside the disc)
  armature: float = 2e-5  # kg m^2, reflected rotor inertia of each geared wheel motor
  v_max: float = 10.0  # rad/s, wheel top speed (0.2 m/s at the rim)
  servo_gain: float = 2e-3  # N m s/rad, velocity servo kv
  torque_limit: float = 3e-3  # N m, servo torque bound (sets the wheel lag)
  link_gap: float = 0.02  # m between neighbouring discs when straight
  hinge_range: float = 0.9  # rad, limit of each inter-robot hinge
  arena_side: float = 8.0  # m, square arena with walls
  friction: float = 1.0  # wheel–floor sliding friction
  timestep: float = 0.01  # s, physics step
  substeps: int = 10  # physics steps per control step (timestep * substeps: the 0.1 s control period)
  iterations: int = 4  # constraint solver iterations
  ls_iterations: int = 6  # line-search iterations
  tolerance: float = 1e-8  # solver tolerance (MuJoCo's default): iterations stop early below it
  solver: str = "Newton"
  integrator: str = "Euler"
  root: str = "centre"  # which robot carries the planar base: "centre" (r // 2, a shallower tree) or "front" (0)

  @property
  def control_dt(self) -> float:
    """Seconds of simulated time per control step."""
    return self.timestep * self.substeps

  @property
  def spacing(self) -> float:
    """Centre-to-centre distance of neighbouring robots when straight."""
    return self.body_diameter + self.link_gap


# Static fields change the compiled program (or, for arena_side, the coverage grid), not just
# numbers in it: one value per experiment, never a sweep axis.
STATIC = ("substeps", "iterations", "ls_iterations", "tolerance", "solver", "integrator", "arena_side", "root")
SOLVERS = ("Newton", "CG")
INTEGRATORS = ("Euler", "implicitfast")
ROOTS = ("front", "centre")


def field_types() -> dict[str, type]:
  return {f.name: type(f.default) for f in dataclasses.fields(ChainParams)}


def validate(params: ChainParams) -> None:
  """Raises ValueError naming the first physically meaningless value."""
  positive = ("body_diameter", "body_height", "body_mass", "wheel_radius", "wheel_mass", "wheel_track",
              "v_max", "servo_gain", "torque_limit", "arena_side", "timestep")
  for name in positive:
    if not getattr(params, name) > 0:
      raise ValueError(f"physics.{name}={getattr(params, name)}: must be > 0")
  for name in ("armature", "link_gap", "friction", "tolerance"):
    if getattr(params, name) < 0:
      raise ValueError(f"physics.{name}={getattr(params, name)}: must be >= 0")
  for name in ("substeps", "iterations", "ls_iterations"):
    if getattr(params, name) < 1:
      raise ValueError(f"physics.{name}={getattr(params, name)}: must be an integer >= 1")
  if not 0 < params.hinge_range < math.pi / 2:
    raise ValueError(f"physics.hinge_range={params.hinge_range}: must be in (0, pi/2)")
  if params.wheel_track / 2 + params.wheel_radius > params.body_diameter / 2 + 1e-9:
    raise ValueError(f"physics.wheel_track={params.wheel_track}: wheels must sit inside the disc "
                     f"(track/2 + wheel_radius <= body_diameter/2)")
  for name, allowed in (("solver", SOLVERS), ("integrator", INTEGRATORS), ("root", ROOTS)):
    if getattr(params, name) not in allowed:
      raise ValueError(f"physics.{name}={getattr(params, name)!r}: allowed are "
                       f"{', '.join(map(repr, allowed))}")
  # Neighbouring discs, each `spacing/2` from the hinge, must stay apart at full deflection.
  gap = params.spacing * math.cos(params.hinge_range / 2)
  if gap < params.body_diameter:
    raise ValueError(f"physics.hinge_range={params.hinge_range}: neighbours would overlap "
                     f"(centre distance {gap:.3f} m < diameter {params.body_diameter} m)")


def centre_index(n_robots: int) -> int:
  """The centre robot of a chain (docs/method.md §5): robot r // 2, 0-based."""
  return n_robots // 2
