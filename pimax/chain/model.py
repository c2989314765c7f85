"""The chain of two-wheeled robots (docs/method.md §4) as generated MJCF, and one MuJoCo world
that holds one chain or several.

Design (each choice measured in benchmarks/NOTES.md):
  * Each robot is a Khepera-like disc (10 cm) on two sphere wheels. One robot of the chain (the
    root: robot 0, or the centre robot r // 2 with ``root="centre"``) has a planar base (slide
    x, slide y, slide z, yaw); every other robot hangs off its neighbour nearer the root by one
    limited hinge about the vertical axis. A robot therefore cannot pitch or roll, so it needs
    no passive supports: both wheels carry its whole weight, nothing over-constrains them, and
    nothing can flip. The slide z keeps the weight on the wheel contacts (it is what makes
    friction, and so driving, real). Rooting at the centre robot is the same mechanism with a
    shallower kinematic tree (5 robots: 7 levels -> 5).
  * Contacts are explicit pairs only: wheel–floor (condim 3, the traction) and a frictionless
    bumper sphere per robot against the four wall planes (condim 1). No robot–robot pairs: the
    ±0.9 rad hinge limit keeps neighbours apart (their discs cannot overlap within it), and
    chains that share a world (``mjcf([1, 3, 5])``) never touch each other.
  * Wheels are velocity servos (`ctrl` in rad/s) with gain `kv` and a torque limit, on a joint
    with rotor armature; the torque limit, not the gain, sets how fast a wheel follows a new
    command. That lag is what the learned behaviour exploits (tests/test_chain.py measures it).
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Sequence

import mujoco

from pimax.chain.params import ChainParams, centre_index, validate


def _chains(chains) -> tuple[int, ...]:
  out = (chains,) if isinstance(chains, int) else tuple(chains)
  if not out:
    raise ValueError("chains=(): a world needs at least one chain")
  for r in out:
    if not isinstance(r, int) or r < 1:
      raise ValueError(f"robots={r}: must be >= 1")
  return out


def prefix(k: int, n_chains: int) -> str:
  """Name prefix of chain k in a world of n_chains (none for a world of one chain)."""
  return "" if n_chains == 1 else f"c{k}_"


def _robot(i: int, p: ChainParams, pre: str, inner: str) -> str:
  r, h = p.body_diameter / 2, p.body_height
  wr, y = p.wheel_radius, p.wheel_track / 2
  wheels = []
  for side, sy in (("left", y), ("right", -y)):
    wheels.append(f"""
      <body name="{pre}wheel_{side}_{i}" pos="0 {sy:.6g} 0">
        <joint name="{pre}wheel_{side}_{i}" type="hinge" axis="0 1 0" armature="{p.armature:.6g}" damping="0"/>
        <geom name="{pre}wheel_{side}_{i}" type="sphere" size="{wr:.6g}" mass="{p.wheel_mass:.6g}"
              contype="0" conaffinity="0" rgba=".1 .1 .1 1"/>
      </body>""")
  # The disc's centre is at axle height: it floats above the floor on its wheels.
  return f"""
      <geom name="{pre}body_{i}" type="cylinder" size="{r:.6g} {h / 2:.6g}" pos="0 0 {h / 2 + 0.005:.6g}"
            mass="{p.body_mass:.6g}" contype="0" conaffinity="0" rgba=".2 .5 .8 1"/>
      <geom name="{pre}bumper_{i}" type="sphere" size="{r:.6g}" mass="0" contype="0" conaffinity="0" rgba="0 0 0 0"/>
      <site name="{pre}nose_{i}" pos="{r * 0.8:.6g} 0 {h + 0.006:.6g}" size="0.008" rgba="1 .3 .2 1"/>
      {''.join(wheels)}{inner}"""


def _branch(order: list[int], step: int, p: ChainParams, pre: str) -> str:
  """Nested bodies of the robots in ``order`` (nearest the root first); each sits ``step``
  (+1: ahead, -1: behind) spacings from its parent, joined at the midpoint by hinge link_j,
  where link_j joins robots j-1 and j."""
  inner = ""
  for i in reversed(order):
    link = i + 1 if step > 0 else i
    inner = f"""
      <body name="{pre}robot_{i}" pos="{step * p.spacing:.6g} 0 0">
        <joint name="{pre}link_{link}" type="hinge" axis="0 0 1" pos="{-step * p.spacing / 2:.6g} 0 0" limited="true"
               range="{-p.hinge_range:.6g} {p.hinge_range:.6g}" damping="0"/>
        {_robot(i, p, pre, inner)}
      </body>"""
  return inner


def _chain_body(n_robots: int, p: ChainParams, pre: str) -> str:
  """Robot 0 leads (heading +x); robot i sits ``spacing`` behind robot i-1. The centre robot
  starts at the arena centre, all robots facing +x."""
  c = centre_index(n_robots)
  root = 0 if p.root == "front" else c
  children = _branch(list(range(root - 1, -1, -1)), +1, p, pre) + _branch(list(range(root + 1, n_robots)), -1, p, pre)
  return f"""
    <body name="{pre}robot_{root}" pos="{(c - root) * p.spacing:.6g} 0 {p.wheel_radius:.6g}">
      <joint name="{pre}root_x" type="slide" axis="1 0 0" damping="0"/>
      <joint name="{pre}root_y" type="slide" axis="0 1 0" damping="0"/>
      <joint name="{pre}root_z" type="slide" axis="0 0 1" damping="0"/>
      <joint name="{pre}root_yaw" type="hinge" axis="0 0 1" damping="0"/>
      {_robot(root, p, pre, children)}
    </body>"""


def mjcf(chains: int | Sequence[int], params: ChainParams = ChainParams()) -> str:
  """The MJCF text of one world: a walled arena holding one chain of ``chains`` robots, or one
  chain per entry of a sequence (names prefixed ``c<k>_``; no contact between chains)."""
  chains = _chains(chains)
  validate(params)
  p = params
  half = p.arena_side / 2
  walls = "".join(
      f'\n    <geom name="wall_{k}" type="plane" size="{half:.6g} 0.2 0.01" pos="{px:.6g} {py:.6g} 0.2" '
      f'zaxis="{nx} {ny} 0" contype="0" conaffinity="0" rgba=".7 .7 .7 .4"/>'
      for k, (px, py, nx, ny) in enumerate(((half, 0, -1, 0), (-half, 0, 1, 0), (0, half, 0, -1), (0, -half, 0, 1))))
  bodies, pairs, actuators = [], [], []
  for k, n in enumerate(chains):
    pre = prefix(k, len(chains))
    bodies.append(_chain_body(n, p, pre))
    for i in range(n):
      for side in ("left", "right"):
        pairs.append(f'<pair geom1="floor" geom2="{pre}wheel_{side}_{i}" condim="3" '
                     f'friction="{p.friction:.6g} {p.friction:.6g}"/>')
      for w in range(4):
        pairs.append(f'<pair geom1="wall_{w}" geom2="{pre}bumper_{i}" condim="1"/>')
    for i in range(n):
      for side in ("left", "right"):
        actuators.append(
            f'<velocity name="{pre}wheel_{side}_{i}" joint="{pre}wheel_{side}_{i}" kv="{p.servo_gain:.6g}" '
            f'forcelimited="true" forcerange="{-p.torque_limit:.6g} {p.torque_limit:.6g}" '
            f'ctrllimited="true" ctrlrange="{-p.v_max:.6g} {p.v_max:.6g}"/>')
  nl = "\n    "
  name = "_".join(map(str, chains))
  tol = "" if p.tolerance == 1e-8 else f' tolerance="{p.tolerance:.6g}"'  # MuJoCo's default: the MJCF as before
  return f"""<mujoco model="pimax_chain_{name}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{p.timestep:.6g}" iterations="{p.iterations}" ls_iterations="{p.ls_iterations}"{tol}
          solver="{p.solver}" integrator="{p.integrator}" cone="pyramidal" jacobian="dense">
    <flag eulerdamp="disable"/>
  </option>
  <visual><global offwidth="1280" offheight="960"/></visual>
  <worldbody>
    <light pos="0 0 6" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="{half:.6g} {half:.6g} 0.1" contype="0" conaffinity="0" rgba=".9 .9 .85 1"/>{walls}{''.join(bodies)}
  </worldbody>
  <contact>
    {nl.join(pairs)}
  </contact>
  <actuator>
    {nl.join(actuators)}
  </actuator>
</mujoco>
"""


def build(chains: int | Sequence[int], params: ChainParams = ChainParams()) -> mujoco.MjModel:
  """Compiles `mjcf` into an MjModel."""
  return mujoco.MjModel.from_xml_string(mjcf(chains, params))


def fingerprint(chains: int | Sequence[int], params: ChainParams = ChainParams()) -> str:
  """A short hash of the compiled world (its MJCF and the MuJoCo version that compiles it):
  a checkpoint whose fingerprint differs was made on another model and must not be resumed."""
  text = mjcf(chains, params) + mujoco.__version__
  return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclasses.dataclass(frozen=True)
class Indices:
  """Addresses into qpos/qvel/xpos of one chain of a world built by `build`."""

  wheel_qvel: tuple  # (2 r,) qvel address of wheel_left_i, wheel_right_i, in robot order
  link_qpos: tuple  # (r-1,) qpos address of link_1 .. link_{r-1}
  robot_body: tuple  # (r,) body id of robot_i
  centre_body: int
  actuators: tuple  # (2 r,) actuator ids, wheel_left_i, wheel_right_i in robot order


def indices(model: mujoco.MjModel, n_robots: int, k: int = 0, n_chains: int = 1) -> Indices:
  """Addresses of chain k (of n_chains) with n_robots robots."""
  pre = prefix(k, n_chains)
  obj = lambda kind, name: mujoco.mj_name2id(model, kind, pre + name)
  jid = lambda name: obj(mujoco.mjtObj.mjOBJ_JOINT, name)
  wheels = [f"wheel_{side}_{i}" for i in range(n_robots) for side in ("left", "right")]
  bodies = [obj(mujoco.mjtObj.mjOBJ_BODY, f"robot_{i}") for i in range(n_robots)]
  return Indices(
      wheel_qvel=tuple(int(model.jnt_dofadr[jid(w)]) for w in wheels),
      link_qpos=tuple(int(model.jnt_qposadr[jid(f"link_{i}")]) for i in range(1, n_robots)),
      robot_body=tuple(bodies),
      centre_body=bodies[centre_index(n_robots)],
      actuators=tuple(obj(mujoco.mjtObj.mjOBJ_ACTUATOR, w) for w in wheels))


def state_fingerprint(chains: int | Sequence[int], params: ChainParams = ChainParams()) -> str:
  """A short hash of what a saved integration state means (the order, type and address of
  every joint, dof, body and actuator, and the MuJoCo version): a state saved with another
  fingerprint cannot be restored into this model, whatever its physics values."""
  m = build(chains, params)
  obj = mujoco.mjtObj
  names = lambda kind, n: [mujoco.mj_id2name(m, kind, i) or "" for i in range(n)]
  parts = [mujoco.__version__, str(mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_INTEGRATION)),
           *names(obj.mjOBJ_JOINT, m.njnt), *names(obj.mjOBJ_BODY, m.nbody), *names(obj.mjOBJ_ACTUATOR, m.nu),
           *map(str, m.jnt_type), *map(str, m.jnt_qposadr), *map(str, m.jnt_dofadr), *map(str, m.body_parentid)]
  return hashlib.sha256("|".join(parts).encode()).hexdigest()[:16]
