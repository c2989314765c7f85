"""The program layouts compute the same runs: a program per cohort ("none") and every chain
length in one MJX world ("world"); the layout between them, a batch per chain length
("length"), is what every other engine test on a CPU runs."""

import numpy as np
import pytest

from pimax import config
from pimax.engine import api, program
from tests.conftest import TOY

pytestmark = pytest.mark.slow

EXP = dict(TOY, robots=[1, 2], control=["split"], steps=200, checkpoint_every=200,
           metrics=dict(TOY["metrics"], streams=True))


@pytest.fixture(scope="module")
def by_fuse():
  out = {}
  for fuse in ("none", "world"):
    engine = program.build(api.make_plan(config.from_dict(dict(EXP, fuse=fuse))))
    state, streams = engine.advance(engine.init())
    out[fuse] = engine, program.host_saveable(engine, state), streams
  return out


def test_layouts_record_which_program_ran(by_fuse):
  worlds = {f: e.plan.layout()["worlds"] for f, (e, _, _) in by_fuse.items()}
  assert [w["chains"] for w in worlds["none"]] == [[1], [2]]
  assert worlds["world"] == [dict(chains=[1, 2], cohorts=[["1-2/b3"], ["2-4/b3"]], batch=2)]
  assert [len(e.plan.programs) for e, _, _ in by_fuse.values()] == [2, 1]


def test_every_layout_computes_the_same_runs(by_fuse):
  """A larger MJX batch rounds differently from a smaller one (float32), and chains sharing a
  world share the solver's convergence test; after 200 control steps the physics agree to
  1e-3 and the discrete path (states, actions, counts) is the same; a 30-bin record sample on
  a bin edge may fall in the neighbouring bin."""
  _, ref, ref_streams = by_fuse["none"]
  for fuse in ("world",):
    _, got, streams = by_fuse[fuse]
    for c, (a, b) in enumerate(zip(ref, got)):
      np.testing.assert_allclose(a["physics"], b["physics"], rtol=1e-3, atol=1e-3, err_msg=f"{fuse} {c}")
      for k in ("s", "cov_counts", "failed_at"):
        np.testing.assert_array_equal(a[k], b[k], err_msg=f"{fuse} {c} {k}")
      off = np.abs(a["record"].astype(int) - b["record"].astype(int))
      assert off.max() <= 1 and (off > 0).mean() < 0.01, (fuse, c)
      np.testing.assert_allclose(a["pi_log"], b["pi_log"], atol=1e-5)
      np.testing.assert_allclose(a["learner"]["alpha"], b["learner"]["alpha"], atol=1e-6)
      np.testing.assert_array_equal(ref_streams[c][1], streams[c][1])  # actions
      np.testing.assert_allclose(ref_streams[c][2], streams[c][2], atol=1e-3)  # robot positions
  assert np.ptp(ref_streams[0][2][..., 0]) > 0.01  # the robots moved


def test_one_layout_is_bitwise_its_own_rerun(by_fuse):
  engine, first, _ = by_fuse["world"]
  state, _ = engine.advance(engine.init())
  again = program.host_saveable(engine, state)
  for a, b in zip(first, again):
    for k in ("physics", "s", "pi_log", "record"):
      np.testing.assert_array_equal(a[k], b[k])
