"""The fused all-cohort program: one jitted scan, cohorts of one model in one MJX batch."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from pimax import config
from pimax.engine import cohort as co, runner
from pimax.engine.fused import physics_groups
from pimax.world import chain, step

P = chain.ChainParams()

TWO_COHORTS = dict(name="fuse", robots=[1], control=["split", "combined"], seeds=2, steps=100, chunk=50,
                   checkpoint_every=100, metrics=dict(log_every=50, coverage_window=50, record_window=100,
                                                      traj_head=100, traj_tail=50, streams=True))


def _run(tmp_path, name, **kw):
  exp = config.from_dict(dict(TWO_COHORTS, **kw))
  e = runner.Experiment(exp, tmp_path / name, quiet=True)
  states = e.run(e.fresh_states())
  e.write_results(states)
  return e, states


def test_fused_program_computes_what_the_cohorts_compute_alone(tmp_path):
  fused, fs = _run(tmp_path, "fused")
  alone, as_ = _run(tmp_path, "alone", fuse=False)
  assert fused.layout["program"] == [["1-2", "1-1"]] and alone.layout["program"] == "per-cohort"
  assert fused.fused.traces == 1  # two chunks, one compilation
  for i, c in enumerate(fused.cohorts):
    a = runner.host(c.to_saveable(fs[i]))
    b = runner.host(alone.cohorts[i].to_saveable(as_[i]))
    # A merged MJX batch rounds differently from a smaller one (float32, ~1e-4 after 100 steps);
    # the discrete path (states, actions, counts) is the same.
    np.testing.assert_allclose(a["physics"], b["physics"], rtol=1e-3, atol=1e-3)
    for k in ("s", "cov_counts", "record", "failed_at"):
      np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    np.testing.assert_allclose(a["pi_log"], b["pi_log"], atol=1e-5)
    np.testing.assert_allclose(a["learner"]["alpha"], b["learner"]["alpha"], atol=1e-6)
    sens, pos, act = fused._streams[i]
    sens_b, pos_b, act_b = alone._streams[i]
    assert sens.shape == sens_b.shape and pos.shape == pos_b.shape
    np.testing.assert_array_equal(act, act_b)
    np.testing.assert_allclose(sens, sens_b, atol=1e-3)
    np.testing.assert_allclose(pos, pos_b, atol=1e-3)
  assert np.ptp(fused._streams[0][1][:, :, 0]) > 0.01  # the robots moved


def test_physics_groups_merge_equal_models_only():
  exp = config.from_dict(dict(TWO_COHORTS, robots=[1, 2]))
  cohorts = [co.Cohort.build(exp, runs) for runs in co.group(co.expand(exp)).values()]
  assert [[cohorts[i].label for i in g] for g in physics_groups(cohorts)] == [["1-2", "1-1"], ["2-4", "2-2"]]
  swept = config.from_dict(dict(TWO_COHORTS, physics=dict(servo_gain=[0.002, 0.003])))
  cohorts = [co.Cohort.build(swept, runs) for runs in co.group(co.expand(swept)).values()]
  assert len(physics_groups(cohorts)) == 2  # a physics sweep keeps its own batch
