"""The program layouts compute the same runs.

MJX: a batch per chain length ("length") and every chain length in one MJX world ("world") agree to
float32 rounding (a larger batch rounds differently, chains sharing a world share the
solver's convergence test). MuJoCo C: every simulation is its own, so a program per cohort and
one program for every cohort ("length") give bit-identical runs, in these small layouts and
beside the grid's chains (the learning's reductions run in fixed-shape blocks: engine/blocks.py).
"""

import numpy as np
import pytest

from pimax import config
from pimax.engine import api, program
from tests import helpers
from tests.helpers import TOY, assert_trees_equal

EXP = dict(TOY, robots=[1, 2], control=["split"], steps=200, checkpoint_every=200,
           metrics=dict(TOY["metrics"], streams=True))


def _advance(**kw):
  engine = program.build(api.make_plan(config.from_dict(dict(EXP, **kw))))
  state, streams = engine.advance(engine.init())
  return engine, helpers.host_saveable(engine, state), streams


def test_on_mujoco_a_run_is_bitwise_the_same_alone_or_beside_others():
  """One program per cohort against one program of every cohort (2 and 4 controllers per run,
  flat learner batches of 2 runs or of 4), and a cohort of 4 runs against the same 2 runs
  within it: bit-identical arrays and streams."""
  _, alone, s_alone = _advance(fuse="none")
  engine, together, s_together = _advance(fuse="length")
  assert len(engine.plan.programs) == 1 and [g.chains for g in engine.plan.groups] == [(1,), (2,)]
  assert_trees_equal(alone, together)
  assert_trees_equal(s_alone, s_together)
  _, wide, _ = _advance(fuse="length", seeds=[0, 1, 7, 9])
  for a, b in zip(together, wide, strict=False):
    assert_trees_equal(a, b.runs(2))


def test_on_mujoco_one_world_of_several_chains_is_honoured():
  """fuse = "world" puts chains of 1 and 2 robots in one MuJoCo world: no contacts between
  them, so each moves as alone up to the shared solver's rounding."""
  engine, world, _ = _advance(fuse="world")
  assert engine.plan.layout()["worlds"] == [dict(chains=[1, 2], cohorts=[["1-2/b3"], ["2-4/b3"]], batch=2)]
  _, length, _ = _advance(fuse="length")
  for a, b in zip(world, length, strict=False):
    np.testing.assert_array_equal(a.s, b.s)  # the discrete path is the same
    np.testing.assert_allclose(np.ascontiguousarray(a.physics).view(np.float64),
                               np.ascontiguousarray(b.physics).view(np.float64), atol=1e-6)


@pytest.fixture(scope="module")
def mjx_by_fuse():
  return {fuse: _advance(fuse=fuse, simulator="mjx") for fuse in ("length", "world")}


@pytest.mark.slow
def test_mjx_layouts_record_which_program_ran(mjx_by_fuse):
  worlds = {f: e.plan.layout()["worlds"] for f, (e, _, _) in mjx_by_fuse.items()}
  assert [w["chains"] for w in worlds["length"]] == [[1], [2]]
  assert worlds["world"] == [dict(chains=[1, 2], cohorts=[["1-2/b3"], ["2-4/b3"]], batch=2)]
  assert [len(e.plan.programs) for e, _, _ in mjx_by_fuse.values()] == [1, 1]


@pytest.mark.slow
def test_mjx_one_world_computes_the_runs_of_a_batch_per_chain_length(mjx_by_fuse):
  """After 200 control steps the physics agree to 1e-3 and the discrete path (states, actions,
  counts) is the same; a 30-bin record sample on a bin edge may fall in the neighbouring bin."""
  _, ref, ref_streams = mjx_by_fuse["length"]
  _, got, streams = mjx_by_fuse["world"]
  for c, (a, b) in enumerate(zip(ref, got, strict=False)):
    np.testing.assert_allclose(a.physics, b.physics, rtol=1e-3, atol=1e-3, err_msg=str(c))
    for k in ("s", "cov_counts", "failed_at"):
      np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=f"{c} {k}")
    off = np.abs(a.record.astype(int) - b.record.astype(int))
    assert off.max() <= 1 and (off > 0).mean() < 0.01, c
    np.testing.assert_allclose(a.pi_log, b.pi_log, atol=1e-5)
    np.testing.assert_allclose(a.learner.alpha, b.learner.alpha, atol=1e-6)
    np.testing.assert_array_equal(ref_streams[c].actions, streams[c].actions)  # actions
    np.testing.assert_allclose(ref_streams[c].positions, streams[c].positions, atol=1e-3)  # robot positions
  assert np.ptp(ref_streams[0].positions[..., 0]) > 0.01  # the robots moved


@pytest.mark.slow
def test_mjx_one_layout_is_bitwise_its_own_rerun(mjx_by_fuse):
  engine, first, _ = mjx_by_fuse["world"]
  state, _ = engine.advance(engine.init())
  again = helpers.host_saveable(engine, state)
  for a, b in zip(first, again, strict=False):
    for k in ("physics", "s", "pi_log", "record"):
      np.testing.assert_array_equal(getattr(a, k), getattr(b, k))


BESIDE = dict(name="beside", robots=[1], control=["split", "combined"], bins=[4], seeds=4, steps=3000, chunk=1500,
              checkpoint_every=3000, metrics=dict(log_every=300, record_window=1500, coverage_window=600,
                                                  traj_head=100, traj_tail=100, null_shifts=0))


def _saved(threads=None, **kw):
  engine = program.build(api.make_plan(config.from_dict(dict(BESIDE, **kw))), threads=threads)
  state = engine.init()
  for _ in range(2):
    state, _ = engine.advance(state)
  return {c.label: sv for c, sv in zip(engine.plan.cohorts, helpers.host_saveable(engine, state), strict=False)}


@pytest.mark.slow
def test_on_mujoco_a_run_is_bitwise_the_same_alone_beside_the_grid_and_on_any_thread_count():
  """1-2 and 1-1 alone, and beside 3-6, 3-3, 5-10 and 5-5 in one program (flat learner
  batches of 8 and 72 split, 4 and 36 combined controllers), on 2 threads and on 1: every
  cohort array (learners, keys, metrics, records, physics) bit-identical over 3·10³ steps.
  Before the learning ran in fixed-shape blocks, the coverage entropies and the learners
  differed in float32's last bits."""
  alone = _saved()
  beside = _saved(robots=[1, 3, 5])
  one_thread = _saved(threads=1, robots=[1, 3, 5])
  assert sorted(beside) == ["1-1", "1-2", "3-3", "3-6", "5-10", "5-5"]
  for label in alone:
    assert_trees_equal(alone[label], beside[label], label)
  assert_trees_equal(beside, one_thread)
