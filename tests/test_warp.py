"""MJX's warp implementation: it also runs (slowly) on CPU, so CI tests it."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from pimax import config
from pimax.engine import cohort as co, runner
from pimax.world import chain, probe, step

P = chain.ChainParams()

BASE = dict(name="warp", robots=[1], control=["split"], seeds=2)

pytest.importorskip("warp", reason="warp-lang is in the test extra; CI installs it")


def test_warp_physics_agrees_with_mujoco_c():
  """100 control steps of the same random actions, MJX-Warp (float32) vs C (float64); the
  tolerance of the jax implementation's test (test_chain)."""
  n = 3
  m = chain.build(n)
  mm = step.put_model(m, "warp")
  fn = jax.jit(jax.vmap(step.make_step(m, n, P), in_axes=(None, 0, 0)))
  d = jax.vmap(lambda _: mjx.forward(mm, step.make_data(m, mm, n, 1)))(jnp.arange(1))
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
    d = jax.jit(jax.vmap(lambda _: mjx.forward(mm, d0)))(jnp.arange(batch))
    for _ in range(3):  # the wheels land
      d = jax.jit(jax.vmap(mjx.step, in_axes=(None, 0)))(mm, d)
    assert int(d._impl.ncollision[0]) == batch * 2 * n  # every wheel touches the floor
    assert bool(np.asarray(step.overflowed(d))) == expect, naconmax


def test_warp_cohort_resumes_bit_exactly():
  exp = config.from_dict(dict(BASE, impl="warp", steps=40, chunk=20, checkpoint_every=20,
                              metrics=dict(log_every=20, coverage_window=20, record_window=40, traj_head=40,
                                           traj_tail=20)))
  c = co.Cohort.build(exp, co.expand(exp))
  st, _ = c.chunk(c.init_state())
  saved = runner.host(c.to_saveable(st))
  st, _ = c.chunk(st)
  resumed, _ = c.chunk(c.from_saveable(saved))
  a, b = runner.host(c.to_saveable(st)), runner.host(c.to_saveable(resumed))
  for k in a:
    if isinstance(a[k], dict):
      for j in a[k]:
        np.testing.assert_array_equal(a[k][j], b[k][j], err_msg=f"{k}/{j}")
    else:
      np.testing.assert_array_equal(a[k], b[k], err_msg=k)
  assert np.all(a["failed_at"] == -1) and np.all(a["t"] == 40)


def test_warp_refuses_a_physics_sweep_by_name():
  exp = config.from_dict(dict(BASE, impl="warp",
                              physics=dict(servo_gain=[0.002, 0.003])))
  with pytest.raises(config.ConfigError, match="impl='warp' takes one physics point per cohort; this one has 2"):
    co.Cohort.build(exp, co.expand(exp))
