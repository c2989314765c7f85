"""Experiment files: defaults, overrides, and one-line errors before anything is written."""

import pathlib
import subprocess
import sys

import pytest

from pimax import config
from pimax.engine import cohort

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_set_overrides_parse_toml_values(tmp_path):
  exp = config.load(ROOT / "configs" / "default.toml",
                    ["robots=[3]", 'control=["split", "combined"]', 'learning.schedule="floored"',
                     "learning.eta_min=0.01", "physics.servo_gain=[0.001, 0.002]"])
  assert exp.robots == [3] and exp.control == ["split", "combined"]
  assert exp.learning.schedule == "floored" and exp.learning.eta_min == 0.01
  assert exp.name == "default" and exp.steps == 30_000
  assert exp.physics_axes() == {"servo_gain": [0.001, 0.002]}


def test_runs_are_the_product_and_group_into_cohorts():
  exp = config.from_dict(dict(robots=[1, 3], control=["split", "combined"], bins=[3, 4], seeds=[5, 7],
                              physics={"torque_limit": [0.002, 0.003, 0.004], "servo_gain": 0.002}))
  runs = cohort.expand(exp)
  assert len(runs) == 2 * 2 * 2 * 2 * 3
  groups = cohort.group(runs)
  assert len(groups) == 8  # physics values and seeds share a cohort
  for key, members in groups.items():
    assert len(members) == 6
    assert all(m.cohort_key == key for m in members)
    assert {m.physics["torque_limit"] for m in members} == {0.002, 0.003, 0.004}
    assert all(m.physics["servo_gain"] == 0.002 for m in members)
  assert [r.index for r in runs] == list(range(len(runs)))


BAD = [
    (["robotz=[1]"], "robotz: unknown key"),
    (["robots=[]"], "robots=[]: must be a non-empty list"),
    (["robots=3"], "robots=3: must be a list"),
    (["robots=[0]"], "robots=0: must be an integer >= 1"),
    (['control=["joint"]'], "control='joint': allowed are 'split', 'combined'"),
    (["bins=[1]"], "bins=1: must be an integer >= 2"),
    (['control=["combined"]', "bins=[9]"], "bins=9 with control='combined': allowed are bins <= 8"),
    (["steps=1500", "chunk=1000"], "steps=1500: must be a multiple of chunk=1000"),
    (["seeds=0"], "seeds=0: must be an integer >= 1"),
    (['seeds="many"'], "seeds='many': must be an int"),
    (['learning.schedule="cosine"'], "learning.schedule='cosine': allowed are harmonic"),
    (["learning.rate=0.1"], "learning.rate: unknown key"),
    (["physics.wheel_size=1"], "physics.wheel_size: unknown key"),
    (["physics.servo_gain=[]"], "physics.servo_gain=[]: a swept value must be a non-empty list"),
    (["physics.substeps=[5, 10]"], "physics.substeps=[5, 10]: cannot be swept"),
    (["physics.torque_limit=-1.0"], "physics.torque_limit=-1.0: must be > 0"),
    (['physics.v_max="fast"'], "physics.v_max='fast': must be of type float"),
    (["metrics.log_every=300"], "metrics.log_every=300: must divide chunk=1000"),
    (["metrics.coverage_window=750"], "metrics.coverage_window=750: must be a multiple of metrics.log_every=500"),
    (['impl="cuda"'], "impl='cuda': allowed are 'jax', 'warp'"),
    (["steps=ten"], "is not a TOML value"),
]


@pytest.mark.parametrize("sets,message", BAD)
def test_bad_config_names_key_value_and_allowed(sets, message):
  with pytest.raises(config.ConfigError, match=None) as err:
    config.load(ROOT / "configs" / "default.toml", sets)
  assert message in str(err.value)
  assert "\n" not in str(err.value)


def test_bad_config_via_cli_writes_nothing(tmp_path):
  out = tmp_path / "out"
  proc = subprocess.run([sys.executable, "-m", "pimax.cli", "run", str(ROOT / "configs" / "default.toml"),
                         "--out", str(out), "--set", "bins=[1]"], capture_output=True, text=True)
  assert proc.returncode == 2
  assert "pimax: error: bins=1: must be an integer >= 2" in proc.stderr
  assert not out.exists()


def test_missing_file_is_a_clear_error():
  with pytest.raises(config.ConfigError, match="does not exist"):
    config.load("configs/nope.toml")


@pytest.mark.parametrize("path", sorted((ROOT / "configs").glob("*.toml")) + sorted((ROOT / "sweeps").glob("*.toml")),
                         ids=lambda p: p.name)
def test_every_shipped_file_loads(path):
  exp = config.load(path)
  assert cohort.expand(exp)
