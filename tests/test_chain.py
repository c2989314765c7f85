"""The robot chain is physically sane (MuJoCo C for long runs, MJX for agreement)."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from pimax.chain import model as chain
from pimax.chain import step
from pimax.chain.params import ChainParams
from tests import probe
from tests.sanity import sanity

P = ChainParams()


def _wheel_velocity_after_switch(model, idx, steps):
  d = mujoco.MjData(model)
  d.ctrl[:] = -0.75 * P.v_max
  for _ in range(300):
    mujoco.mj_step(model, d)
  v0 = d.qvel[idx.wheel_qvel[0]]
  d.ctrl[:] = 0.75 * P.v_max
  out = {}
  for k in range(1, max(steps) + 1):
    mujoco.mj_step(model, d)
    if k in steps:
      out[k] = d.qvel[idx.wheel_qvel[0]]
  return v0, out


def test_names_and_sizes():
  m = chain.build(3)
  for i in range(3):
    assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"robot_{i}") >= 0
    for side in ("left", "right"):
      assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"wheel_{side}_{i}") >= 0
      assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, f"wheel_{side}_{i}") >= 0
  for i in (1, 2):
    j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"link_{i}")
    np.testing.assert_allclose(m.jnt_range[j], [-0.9, 0.9])
  assert m.nu == 6 and m.npair == 3 * 6
  np.testing.assert_allclose(m.actuator_ctrlrange[0], [-P.v_max, P.v_max])


def test_bad_params_are_refused_by_name():
  with pytest.raises(ValueError, match="physics.hinge_range=1.6"):
    chain.mjcf(3, ChainParams(hinge_range=1.6))
  with pytest.raises(ValueError, match="physics.torque_limit=-1"):
    chain.build(1, ChainParams(torque_limit=-1))
  with pytest.raises(ValueError, match="robots=0"):
    chain.build(0)


def test_wheel_lag():
  m = chain.build(1)
  steps_per_s = round(1 / P.timestep)
  v0, v = _wheel_velocity_after_switch(m, chain.indices(m, 1), (P.substeps, P.substeps + steps_per_s))
  change = 1.5 * P.v_max
  assert v0 == pytest.approx(-0.75 * P.v_max, rel=1e-3)
  frac_01 = (v[P.substeps] - v0) / change
  frac_11 = (v[P.substeps + steps_per_s] - v0) / change
  assert 0.2 <= frac_01 <= 0.8, frac_01
  assert frac_11 > 0.9, frac_11


def test_driving_straight_does_not_slip_and_turning_in_place_works():
  m = chain.build(1)
  idx = chain.indices(m, 1)
  d = mujoco.MjData(m)
  d.ctrl[:] = 0.75 * P.v_max
  for _ in range(200):
    mujoco.mj_step(m, d)
  x0, t0 = d.qpos[0], d.time
  for _ in range(300):
    mujoco.mj_step(m, d)
  body_speed = (d.qpos[0] - x0) / (d.time - t0)
  wheel = d.qvel[idx.wheel_qvel[0]]
  slip = 1 - body_speed / (wheel * P.wheel_radius)
  assert abs(slip) <= 0.05, slip
  assert abs(d.qpos[1]) < 1e-3 and abs(d.qpos[3]) < 1e-3  # straight: no drift, no yaw
  # Turning in place: opposite wheels, the body spins about its centre.
  d = mujoco.MjData(m)
  d.ctrl[:] = [0.75 * P.v_max, -0.75 * P.v_max]
  for _ in range(300):
    mujoco.mj_step(m, d)
  yaw_rate = d.qvel[3]
  expected = -2 * 0.75 * P.v_max * P.wheel_radius / P.wheel_track  # left forward, right back: clockwise
  assert yaw_rate == pytest.approx(expected, rel=0.05)
  assert np.hypot(d.qpos[0], d.qpos[1]) < 0.01


@pytest.mark.parametrize("n_robots", [1, 3, 5])
def test_random_actions_stay_sane(n_robots):
  """10^4 control steps of biased random commands (the chain travels and meets the walls)."""
  s = sanity(P, n_robots, seed=n_robots)
  assert s["finite"]
  # Soft MuJoCo limit (time constant 0.02 s): measured overshoot <= 0.04 rad under impacts.
  assert s["max_hinge"] <= 0.9 + 0.05, s
  assert s["max_xy"] <= P.arena_side / 2 - P.body_diameter / 2 + 0.01, s
  # On the floor: the disc centre stays at axle height within 2 mm (contact softness).
  assert abs(s["z_lo"] - P.wheel_radius) < 2e-3 and abs(s["z_hi"] - P.wheel_radius) < 2e-3, s
  assert s["min_up"] > 0.999  # upright: every body's z axis points up (no flips)
  if n_robots > 1:
    assert s["max_hinge"] > 0.5  # the commands did bend the chain


def test_walls_stop_the_robot():
  m = chain.build(1)
  d = mujoco.MjData(m)
  d.ctrl[:] = P.v_max
  for _ in range(int(40 / P.timestep)):  # 0.2 m/s for 40 s: would reach 8 m without a wall
    mujoco.mj_step(m, d)
  assert 3.5 < d.qpos[0] <= 4.0 - P.body_diameter / 2 + 0.01


@pytest.fixture(scope="module", params=[1, 3])
def mjx_chain(request):
  """MJX programs take tens of seconds to compile: built once per module."""
  n = request.param
  m = chain.build(n)
  mm = step.put_model(m)
  fn = jax.jit(step.make_step(m, n, P))
  d0 = jax.jit(mjx.forward)(mm, mjx.make_data(mm))  # jitted: eager dispatch is ~5x slower
  return n, m, mm, fn, d0


@pytest.mark.slow
def test_mjx_agrees_with_mujoco_c(mjx_chain):
  """100 control steps (1000 physics steps) of the same random actions.

  Tolerance 2e-3 on every qpos coordinate (m or rad) and 2e-3 on the sensors:
  MJX runs in float32 and C in float64, and rounding grows through the contact
  dynamics; we measured <= 6e-5 on both chains. A model difference the size of
  a 5 % gain change moves the wheels by > 1e-2 in this time.
  """
  n, m, mm, fn, d = mjx_chain
  state = dict(d=d)

  def advance(a):
    state["d"], sens, _ = fn(mm, state["d"], jnp.asarray(a))
    return state["d"].qpos, sens

  dev = probe.versus_c(m, n, P, advance)
  assert dev["max_qpos_dev"] < 2e-3 and dev["max_sensor_dev"] < 2e-3, dev
  assert dev["c_travel"] > 0.01  # the chain actually moved


@pytest.mark.slow
@pytest.mark.parametrize("mjx_chain", [1], indirect=True)  # every MJX engine test vmaps the 3-robot step
def test_mjx_step_vmaps_over_instances(mjx_chain):
  n, m, mm, fn, d0 = mjx_chain
  batch = 3
  acts = jnp.asarray(np.random.default_rng(1).uniform(-1, 1, (batch, 2 * n)), jnp.float32)
  db = jax.tree.map(lambda x: jnp.broadcast_to(x, (batch,) + x.shape), d0)
  out, sens, pos = jax.jit(jax.vmap(step.make_step(m, n, P), in_axes=(None, 0, 0)))(mm, db, acts)
  assert sens.shape == (batch, 2 * n) and pos.shape == (batch, 1, 2)
  for i in range(batch):
    _, s1, p1 = fn(mm, d0, acts[i])
    np.testing.assert_allclose(sens[i], s1, atol=1e-5)
    np.testing.assert_allclose(pos[i], p1, atol=1e-6)
  assert np.all(np.abs(sens) <= 1.0)


def _c_trajectory(m, chains, acts, p=P):
  """MuJoCo C: every robot's planar position after each control step of the given commands."""
  d = mujoco.MjData(m)
  idx = step.chain_indices(m, chains)
  bodies = [b for i in idx for b in i.robot_body]
  out = []
  for a in acts:
    d.ctrl[:] = a * p.v_max
    for _ in range(p.substeps):
      mujoco.mj_step(m, d)
    out.append(d.xpos[bodies, :2].copy())
  return np.array(out)


def test_rooting_at_the_centre_robot_is_the_same_mechanism():
  """Same bodies, joints and limits: the centre-rooted tree (5 levels for 5 robots instead of
  7) follows the front-rooted one within 2 mm over a second of random commands (measured
  0.6 mm). Not to rounding: MuJoCo's constraint softness scales with each body's inverse
  weight at qpos0, which depends on the tree, and the difference does not shrink with dt
  (0.6, 1.0, 1.1 mm at dt 0.01, 0.002, 0.0005 s). Statistical equivalence over seeds is in
  benchmarks/fidelity.py."""
  acts = np.random.default_rng(0).uniform(-1, 1, (10, 10))
  front = chain.build(5, ChainParams(root="front"))
  centre = chain.build(5, ChainParams(root="centre"))
  assert np.max(front.body_treeid) == np.max(centre.body_treeid)
  depth = lambda m: max(_depth(m, b) for b in range(m.nbody))
  assert (depth(front), depth(centre)) == (6, 4)
  a, b = _c_trajectory(front, (5,), acts), _c_trajectory(centre, (5,), acts)
  np.testing.assert_allclose(a, b, atol=2e-3)
  assert np.ptp(a[:, :, 0]) > 2e-2  # they moved ten times that


def _depth(m, b):
  d = 0
  while b:
    b, d = m.body_parentid[b], d + 1
  return d


def test_chains_sharing_a_world_never_touch_each_other():
  """A world of chains of 1, 3 and 5 robots moves each chain as it moves alone (no contact
  pairs between chains; the solver's shared convergence moves them at rounding level)."""
  rng = np.random.default_rng(1)
  acts = [rng.uniform(-1, 1, (10, 2 * n)) for n in (1, 3, 5)]
  world = chain.build((1, 3, 5), P)
  assert world.npair == 6 * 9 and world.nu == 18
  together = _c_trajectory(world, (1, 3, 5), np.concatenate(acts, axis=1))
  lo = 0
  for n, a in zip((1, 3, 5), acts, strict=False):
    alone = _c_trajectory(chain.build(n, P), (n,), a)
    np.testing.assert_allclose(together[:, lo:lo + n], alone, atol=1e-6)
    lo += n


def test_state_map_moves_each_chain_between_its_world_and_itself():
  chains = (1, 3)
  world = chain.build(chains, P)
  d = mujoco.MjData(world)
  d.qvel[:] = np.arange(world.nv)
  for _ in range(3):
    mujoco.mj_step(world, d)
  mujoco.mj_forward(world, d)
  full = np.zeros(step.state_size(world))
  mujoco.mj_getState(world, d, full, step.STATE_SPEC)
  for k, n in enumerate(chains):
    alone = chain.build(n, P)
    da = mujoco.MjData(alone)
    mujoco.mj_setState(alone, da, full[step.state_map(world, chains, k, P)], step.STATE_SPEC)
    mujoco.mj_forward(alone, da)
    bodies = step.chain_indices(world, chains)[k].robot_body
    np.testing.assert_allclose(da.xpos[list(chain.indices(alone, n).robot_body)], d.xpos[list(bodies)], atol=1e-12)
