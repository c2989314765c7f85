"""`pimax migrate`: a directory written by an earlier pimax is refused with the command that
brings it up to date, and the migration writes what that pimax meant (and nothing else)."""

import json
import shutil

import pytest

from pimax import results
from pimax.app import migrate
from tests.helpers import ROOT

COMMITTED = sorted(p.parent for p in (ROOT / "results").rglob("config.json") if "checkpoints" not in p.parts)


def test_every_committed_directory_is_current():
  assert len(COMMITTED) >= 20
  stale = {str(d.relative_to(ROOT)): results.files.needs_migration(json.loads((d / "config.json").read_text()))
           for d in COMMITTED}
  assert not {d: lacks for d, lacks in stale.items() if lacks}


def _as_an_earlier_pimax_wrote_it(meta: dict, simulator: bool) -> dict:
  """What an earlier pimax left out; ``simulator``: from before the simulator was a choice."""
  old = json.loads(json.dumps(meta))
  del old["cohorts"], old["estimators"]
  if simulator:
    del old["experiment"]["simulator"], old["layout"]["simulator"], old["simulator"]
  else:
    del old["simulator"]["where"]
  old["experiment"]["warp_graph"] = True
  return old


# results/paper ran on MuJoCo C before the cohorts were recorded (with timing.json); bins8 on
# MJX before the simulator was a choice (without timing.json).
@pytest.mark.parametrize("name,before_the_choice", [("paper", False), ("bins8", True)])
def test_migrating_what_an_earlier_pimax_wrote_gives_the_committed_record(tmp_path, name, before_the_choice):
  src = ROOT / "results" / name
  d = tmp_path / name
  d.mkdir()
  meta = json.loads((src / "config.json").read_text())
  (d / "config.json").write_text(json.dumps(_as_an_earlier_pimax_wrote_it(meta, before_the_choice)))
  if (src / "timing.json").is_file():
    shutil.copy(src / "timing.json", d)
  lacks = ("experiment.warp_graph, experiment.simulator, layout.simulator, cohorts, simulator.where, estimators"
           if before_the_choice else "experiment.warp_graph, cohorts, simulator.where, estimators")
  with pytest.raises(results.NotResults, match=rf"lacks {lacks}; `pimax migrate {d}`"):
    results.read_config(d)
  done = migrate.migrate(d)
  assert [f for f, _ in done] == [d / "config.json"]
  new = json.loads((d / "config.json").read_text())
  assert new == meta  # exactly the committed (migrated) record
  assert new["simulator"]["where"].startswith("physics on MJX (" if before_the_choice else "physics on MuJoCo C (")
  assert new["estimators"] == dict(recorded_pi="float32-sorted")
  exp, _ = results.read_config(d)  # now readable, and a second migration changes nothing
  assert exp.simulator == ("mjx" if before_the_choice else "auto") and migrate.migrate(d) == []


def test_a_mujoco_directory_gets_its_threads_and_cpu_from_the_first_timing_segment(tmp_path):
  src = ROOT / "results" / "bins-1-2"
  meta = json.loads((src / "config.json").read_text())
  del meta["simulator"]["where"], meta["estimators"]
  (tmp_path / "config.json").write_text(json.dumps(meta))
  timing = json.loads((src / "timing.json").read_text())
  seg = timing["segments"][0]
  seg["threads"], seg["machine"]["cpu"]["model"] = 7, "Test CPU"
  (tmp_path / "timing.json").write_text(json.dumps(timing))
  migrate.migrate(tmp_path)
  where = json.loads((tmp_path / "config.json").read_text())["simulator"]["where"]
  assert where == "physics on MuJoCo C (7 threads of a Test CPU), learning on 1 cpu device(s)"


def test_a_directory_of_another_schema_is_not_migrated(tmp_path):
  (tmp_path / "config.json").write_text(json.dumps(dict(schema_version=1, experiment={})))
  with pytest.raises(ValueError, match="schema version 1"):
    migrate.migrate(tmp_path)
