"""The chain of two-wheeled robots of SPEC.md §4, as generated MJCF.

Design (each choice measured in benchmarks/NOTES.md):
  * Each robot is a Khepera-like disc (10 cm) on two sphere wheels. The chain's
    first robot has a planar base (slide x, slide y, slide z, yaw); every
    other robot hangs off its front neighbour by one limited hinge about the
    vertical axis. A robot therefore cannot pitch or roll, so it needs no
    passive supports: both wheels carry its whole weight, nothing
    over-constrains them, and nothing can flip. The slide z keeps the weight
    on the wheel contacts (it is what makes friction, and so driving, real).
  * Contacts are explicit pairs only: wheel–floor (condim 3, the traction)
    and a frictionless bumper sphere per robot against the four wall planes
    (condim 1). No robot–robot pairs: the ±0.9 rad hinge limit keeps
    neighbours apart (their discs cannot overlap within it, see `mjcf`).
  * Wheels are velocity servos (`ctrl` in rad/s) with gain `kv` and a torque
    limit, on a joint with rotor armature; the torque limit, not the gain,
    sets how fast a wheel follows a new command. That lag is what the
    learned behaviour exploits (tests/test_chain.py measures it).
  * Euler integration with eulerdamp off, a few Newton iterations.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco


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
  substeps: int = 10  # physics steps per 0.1 s control step
  iterations: int = 4  # constraint solver iterations
  ls_iterations: int = 6  # line-search iterations
  solver: str = "Newton"
  integrator: str = "Euler"

  @property
  def control_dt(self) -> float:
    return self.timestep * self.substeps

  @property
  def spacing(self) -> float:
    """Centre-to-centre distance of neighbouring robots when straight."""
    return self.body_diameter + self.link_gap


def validate(params: ChainParams) -> None:
  """Raises ValueError naming the first physically meaningless value."""
  positive = ("body_diameter", "body_height", "body_mass", "wheel_radius", "wheel_mass", "wheel_track",
              "v_max", "servo_gain", "torque_limit", "arena_side", "timestep")
  for name in positive:
    if not getattr(params, name) > 0:
      raise ValueError(f"physics.{name}={getattr(params, name)}: must be > 0")
  if params.substeps < 1:
    raise ValueError(f"physics.substeps={params.substeps}: must be an integer >= 1")
  if not 0 < params.hinge_range < math.pi / 2:
    raise ValueError(f"physics.hinge_range={params.hinge_range}: must be in (0, pi/2)")
  if params.wheel_track / 2 + params.wheel_radius > params.body_diameter / 2 + 1e-9:
    raise ValueError(f"physics.wheel_track={params.wheel_track}: wheels must sit inside the disc "
                     f"(track/2 + wheel_radius <= body_diameter/2)")
  if params.solver not in ("Newton", "CG"):
    raise ValueError(f"physics.solver={params.solver!r}: allowed are 'Newton', 'CG'")
  if params.integrator not in ("Euler", "implicitfast"):
    raise ValueError(f"physics.integrator={params.integrator!r}: allowed are 'Euler', 'implicitfast'")
  # Neighbouring discs, each `spacing/2` from the hinge, must stay apart at full deflection.
  gap = params.spacing * math.cos(params.hinge_range / 2)
  if gap < params.body_diameter:
    raise ValueError(f"physics.hinge_range={params.hinge_range}: neighbours would overlap "
                     f"(centre distance {gap:.3f} m < diameter {params.body_diameter} m)")


def centre_index(n_robots: int) -> int:
  """The centre robot of a chain (SPEC §5): robot r // 2."""
  return n_robots // 2


def _robot(i: int, p: ChainParams, inner: str) -> str:
  r, h = p.body_diameter / 2, p.body_height
  wr, y = p.wheel_radius, p.wheel_track / 2
  body_z = wr  # disc centre at the axle height; it floats above the floor on the wheels
  wheels = []
  for side, sy in (("left", y), ("right", -y)):
    wheels.append(f"""
      <body name="wheel_{side}_{i}" pos="0 {sy:.6g} 0">
        <joint name="wheel_{side}_{i}" type="hinge" axis="0 1 0" armature="{p.armature:.6g}" damping="0"/>
        <geom name="wheel_{side}_{i}" type="sphere" size="{wr:.6g}" mass="{p.wheel_mass:.6g}"
              contype="0" conaffinity="0" rgba=".1 .1 .1 1"/>
      </body>""")
  return f"""
      <geom name="body_{i}" type="cylinder" size="{r:.6g} {h / 2:.6g}" pos="0 0 {h / 2 + 0.005 - body_z + wr:.6g}"
            mass="{p.body_mass:.6g}" contype="0" conaffinity="0" rgba=".2 .5 .8 1"/>
      <geom name="bumper_{i}" type="sphere" size="{r:.6g}" mass="0" contype="0" conaffinity="0" rgba="0 0 0 0"/>
      <site name="nose_{i}" pos="{r * 0.8:.6g} 0 {h + 0.006:.6g}" size="0.008" rgba="1 .3 .2 1"/>
      {''.join(wheels)}{inner}"""


def mjcf(n_robots: int, params: ChainParams = ChainParams()) -> str:
  """The MJCF text of a chain of ``n_robots`` robots (see module docstring).

  Robot 0 leads (heading +x); robot i sits ``spacing`` behind robot i-1, joined
  at the midpoint by hinge ``link_i``. The centre robot starts at the arena
  centre, all robots facing +x.
  """
  if n_robots < 1:
    raise ValueError(f"robots={n_robots}: must be >= 1")
  validate(params)
  p = params
  half = p.arena_side / 2
  x0 = centre_index(n_robots) * p.spacing
  inner = ""
  for i in reversed(range(1, n_robots)):
    inner = f"""
      <body name="robot_{i}" pos="{-p.spacing:.6g} 0 0">
        <joint name="link_{i}" type="hinge" axis="0 0 1" pos="{p.spacing / 2:.6g} 0 0" limited="true"
               range="{-p.hinge_range:.6g} {p.hinge_range:.6g}" damping="0"/>
        {_robot(i, p, inner)}
      </body>"""
  root = f"""
    <body name="robot_0" pos="{x0:.6g} 0 {p.wheel_radius:.6g}">
      <joint name="root_x" type="slide" axis="1 0 0" damping="0"/>
      <joint name="root_y" type="slide" axis="0 1 0" damping="0"/>
      <joint name="root_z" type="slide" axis="0 0 1" damping="0"/>
      <joint name="root_yaw" type="hinge" axis="0 0 1" damping="0"/>
      {_robot(0, p, inner)}
    </body>"""
  walls = "".join(
      f'\n    <geom name="wall_{k}" type="plane" size="{half:.6g} 0.2 0.01" pos="{px:.6g} {py:.6g} 0.2" '
      f'zaxis="{nx} {ny} 0" contype="0" conaffinity="0" rgba=".7 .7 .7 .4"/>'
      for k, (px, py, nx, ny) in enumerate(((half, 0, -1, 0), (-half, 0, 1, 0), (0, half, 0, -1), (0, -half, 0, 1))))
  pairs = []
  for i in range(n_robots):
    for side in ("left", "right"):
      pairs.append(f'<pair geom1="floor" geom2="wheel_{side}_{i}" condim="3" friction="{p.friction:.6g} {p.friction:.6g}"/>')
    for k in range(4):
      pairs.append(f'<pair geom1="wall_{k}" geom2="bumper_{i}" condim="1"/>')
  actuators = []
  for i in range(n_robots):
    for side in ("left", "right"):
      actuators.append(
          f'<velocity name="wheel_{side}_{i}" joint="wheel_{side}_{i}" kv="{p.servo_gain:.6g}" '
          f'forcelimited="true" forcerange="{-p.torque_limit:.6g} {p.torque_limit:.6g}" '
          f'ctrllimited="true" ctrlrange="{-p.v_max:.6g} {p.v_max:.6g}"/>')
  nl = "\n    "
  return f"""<mujoco model="pimax_chain_{n_robots}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{p.timestep:.6g}" iterations="{p.iterations}" ls_iterations="{p.ls_iterations}"
          solver="{p.solver}" integrator="{p.integrator}" cone="pyramidal" jacobian="dense">
    <flag eulerdamp="disable"/>
  </option>
  <visual><global offwidth="1280" offheight="960"/></visual>
  <worldbody>
    <light pos="0 0 6" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="{half:.6g} {half:.6g} 0.1" contype="0" conaffinity="0" rgba=".9 .9 .85 1"/>{walls}{root}
  </worldbody>
  <contact>
    {nl.join(pairs)}
  </contact>
  <actuator>
    {nl.join(actuators)}
  </actuator>
</mujoco>
"""


def build(n_robots: int, params: ChainParams = ChainParams()) -> mujoco.MjModel:
  """Compiles `mjcf` into an MjModel."""
  return mujoco.MjModel.from_xml_string(mjcf(n_robots, params))


@dataclasses.dataclass(frozen=True)
class Indices:
  """Addresses into qpos/qvel/xpos of a chain built by `build`."""

  wheel_qvel: tuple  # (2 r,) qvel address of wheel_left_i, wheel_right_i, in robot order
  link_qpos: tuple  # (r-1,) qpos address of link_1 .. link_{r-1}
  robot_body: tuple  # (r,) body id of robot_i
  centre_body: int


def indices(model: mujoco.MjModel, n_robots: int) -> Indices:
  jid = lambda name: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
  bid = lambda name: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
  wheels = [model.jnt_dofadr[jid(f"wheel_{side}_{i}")] for i in range(n_robots) for side in ("left", "right")]
  links = [model.jnt_qposadr[jid(f"link_{i}")] for i in range(1, n_robots)]
  bodies = [bid(f"robot_{i}") for i in range(n_robots)]
  return Indices(tuple(int(w) for w in wheels), tuple(int(x) for x in links), tuple(bodies),
                 bodies[centre_index(n_robots)])
