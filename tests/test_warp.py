"""MJX's warp implementation: it also runs (slowly) on CPU, so CI tests it."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

from pimax import config
from pimax.chain import mjx_warp, step
from pimax.chain import model as chain
from pimax.chain.params import ChainParams
from pimax.engine import api, program
from tests import helpers, probe
from tests.helpers import TOY, assert_trees_equal

pytest.importorskip("warp", reason="warp-lang is in the test extra; CI installs it")
pytestmark = pytest.mark.slow

P = ChainParams()
WARP = dict(TOY, name="warp", robots=[1], control=["split"], impl="warp", steps=40, chunk=20, checkpoint_every=20,
            metrics=dict(log_every=20, coverage_window=20, record_window=40, traj_head=40, traj_tail=20, null_shifts=2))


def test_warp_physics_agrees_with_mujoco_c():
  """100 control steps of the same random actions, MJX-Warp (float32) vs C (float64); the
  tolerance of the jax implementation's test (test_chain)."""
  n = 3
  m = chain.build(n)
  mm = step.put_model(m, "warp")
  fn = jax.jit(jax.vmap(step.make_step(m, n, P), in_axes=(None, 0, 0)))
  d0 = step.make_data(m, mm, n, 1)
  d = jax.jit(jax.vmap(lambda _: mjx.forward(mm, d0)))(jnp.arange(1))
  state = dict(d=d)

  def advance(a):
    state["d"], sens, _ = fn(mm, state["d"], jnp.asarray(a[None]))
    assert not np.asarray(step.overflowed(state["d"]))
    return state["d"].qpos[0], sens[0]

  dev = probe.versus_c(m, n, P, advance)
  assert dev["max_qpos_dev"] < 2e-3 and dev["max_sensor_dev"] < 2e-3, dev
  assert dev["c_travel"] > 0.01


def test_warp_contact_slots_too_few_are_flagged():
  n, batch = 2, 2
  m = chain.build(n)
  mm = step.put_model(m, "warp")
  ok = step.warp_sizes(n, batch)
  for naconmax, expect in ((ok["naconmax"], False), (batch * 2 * n - 1, True)):  # 2 wheels per robot touch
    d0 = mjx.make_data(m, impl="warp", naconmax=naconmax, njmax=ok["njmax"])
    d = jax.jit(jax.vmap(lambda _, d0=d0: mjx.forward(mm, d0)))(jnp.arange(batch))
    for _ in range(3):  # the wheels land
      d = jax.jit(jax.vmap(mjx.step, in_axes=(None, 0)))(mm, d)
    assert int(d._impl.ncollision[0]) == batch * 2 * n  # every wheel touches the floor
    assert bool(np.asarray(step.overflowed(d))) == expect, naconmax


def test_warp_sweeps_physics_inside_one_cohort_and_resumes_bit_exactly():
  """Each run of a servo-gain sweep steps exactly as a run of that gain alone would, and the
  swept cohort resumed from its saved state continues bit for bit."""
  swept = program.build(api.make_plan(config.from_dict(dict(WARP, physics=dict(servo_gain=[0.002, 0.004])))))
  alone = program.build(api.make_plan(config.from_dict(dict(WARP, physics=dict(servo_gain=0.004)))))
  st, _ = swept.advance(swept.init())
  saved = helpers.host_saveable(swept, st)
  a, b = saved[0], helpers.host_saveable(alone, alone.advance(alone.init())[0])[0]
  np.testing.assert_allclose(a.physics[2:], b.physics, atol=1e-5)
  np.testing.assert_array_equal(a.s[2:], b.s)
  assert not np.allclose(a.physics[:2], b.physics, atol=1e-3)  # the other gain moved otherwise
  st, _ = swept.advance(st)
  resumed, _ = swept.advance(swept.from_saveable(program.put_saveable(swept, saved)))
  a, b = helpers.host_saveable(swept, st), helpers.host_saveable(swept, resumed)
  assert_trees_equal(a, b)
  assert np.all(a[0].failed_at == -1) and np.all(a[0].t == 40)


def test_a_control_step_in_one_warp_call_is_bitwise_ten_calls():
  """`mjx_warp.multistep`: the substeps of a control step in one FFI call compute bit for bit
  what one call per substep computes."""
  n, batch = 2, 2
  m = chain.build(n)
  mm = step.put_model(m, "warp")
  acts = jnp.asarray(np.random.default_rng(3).uniform(-1, 1, (5, batch, 2 * n)), jnp.float32)
  one_call = step.make_step(m, n, P)

  def ten_calls(mx, d, a):  # one FFI call per substep: mjx.step in a scan
    d = d.replace(ctrl=jnp.clip(a, -1.0, 1.0) * mx.actuator_ctrlrange[0, 1])
    return jax.lax.scan(lambda d, _: (mjx.step(mx, d), None), d, None, length=P.substeps)[0]

  out = {}
  for name, fn in (("one", lambda mx, d, a: one_call(mx, d, a)[0]), ("ten", ten_calls)):
    f = jax.jit(jax.vmap(fn, in_axes=(None, 0, 0)))
    d0 = step.make_data(m, mm, n, batch)
    d = jax.jit(jax.vmap(lambda _, d0=d0: mjx.forward(mm, d0)))(jnp.arange(batch))
    for a in acts:
      d = f(mm, d, a)
    out[name] = (np.asarray(d.qpos), np.asarray(d.qvel))
  for a, b in zip(out["one"], out["ten"], strict=False):
    np.testing.assert_array_equal(a, b)
  assert np.ptp(out["one"][0][:, 0]) > 0  # the worlds moved apart


def test_warp_atomics_mode_is_per_process_and_a_second_mode_is_refused():
  """Warp's deterministic mode belongs to the process: the engine sets it once from the config,
  and a program asking for the other mode in the same process is refused, not silently run in
  the first one's. (It starts from a forgotten mode, whichever warp test ran before.)"""
  mjx_warp.reset()
  mjx_warp.configure(True)
  with pytest.raises(ValueError, match="warp_deterministic=false: this process already runs"):
    mjx_warp.configure(False)
  mjx_warp.reset()
  engine = program.build(api.make_plan(config.from_dict(WARP)))  # warp_deterministic = false
  assert engine.plan.impl == "warp" and engine.plan.simulator == "mjx"
  with pytest.raises(ValueError, match="warp_deterministic=true: this process already runs MJX-Warp with "
                                       "warp_deterministic=false"):
    program.build(api.make_plan(config.from_dict(dict(WARP, warp_deterministic=True))))
  mjx_warp.configure(False)  # the same mode again is fine


def test_every_private_name_the_warp_backend_uses_is_there_or_named(monkeypatch):
  mjx_warp.check_private_names()  # the pinned MuJoCo and Warp have them all
  monkeypatch.setattr(mjx_warp, "PRIVATE", mjx_warp.PRIVATE + (("mujoco.mjx.warp.forward", "_gone"),
                                                               ("no_such_module", "x")))
  with pytest.raises(RuntimeError, match=r"MJX-Warp: this MuJoCo \(3\.[0-9.]+\) / Warp \([0-9.]+\) lacks "
                                         r"mujoco\.mjx\.warp\.forward\._gone, no_such_module\.x"):
    mjx_warp.check_private_names()
