"""`pimax join`: parts of one experiment run apart by seeds, joined into what one run of every
seed writes, bit for bit on MuJoCo C; parts that differ otherwise, or share a seed, refused."""

import json

import pytest

from tests.helpers import DEFAULT, assert_trees_equal, cli_run, npz

# The default run at 2·10³ steps (its windows shortened to fit), as a whole and in two
# interleaved parts.
SHORT = ["--set", "steps=2000", "--set", "checkpoint_every=1000", "--set", "metrics.record_window=1000",
         "--set", "metrics.traj_head=500", "--set", "metrics.traj_tail=1000", "--quiet"]


@pytest.fixture(scope="module")
def parts(tmp_path_factory):
  base = tmp_path_factory.mktemp("join")
  dirs = dict(whole=base / "whole", even=base / "even", odd=base / "odd")
  for name, seeds in (("whole", []), ("even", ["--set", "seeds=[0, 2]"]), ("odd", ["--set", "seeds=[1, 3]"])):
    proc = cli_run("run", DEFAULT, "--out", dirs[name], *SHORT, *seeds)
    assert proc.returncode == 0, proc.stdout + proc.stderr
  return dirs


@pytest.mark.slow
def test_the_join_of_interleaved_seeds_is_the_whole_run_bitwise(parts, tmp_path):
  out = tmp_path / "joined"
  proc = cli_run("join", parts["even"], parts["odd"], "--out", out)
  assert proc.returncode == 0, proc.stdout + proc.stderr
  assert proc.stdout.startswith(f"joined 8 runs from {parts['even']} (2), {parts['odd']} (2) -> {out}")
  whole = parts["whole"]
  assert (out / "summary.csv").read_text() == (whole / "summary.csv").read_text()  # run indices too
  for i in (0, 1):
    assert_trees_equal(npz(out / f"cohort_{i}.npz"), npz(whole / f"cohort_{i}.npz"), f"cohort_{i}")
  meta, ref = (json.loads((d / "config.json").read_text()) for d in (out, whole))
  assert meta["experiment"] == ref["experiment"] and meta["cohorts"] == ref["cohorts"]
  assert meta["joined"] == [dict(dir=str(parts["even"]), seeds=[0, 2]), dict(dir=str(parts["odd"]), seeds=[1, 3])]
  timing = json.loads((out / "timing.json").read_text())
  assert [s["part"] for s in timing["segments"]] == [str(parts["even"]), str(parts["odd"])]
  assert (out / "report.md").is_file() and (out / "intrinsic_pi.png").is_file()
  assert not (out / "checkpoints").exists()


@pytest.mark.slow
def test_parts_that_share_a_seed_or_differ_otherwise_are_refused(parts, tmp_path):
  def refused(*dirs, text):
    proc = cli_run("join", *dirs, "--out", tmp_path / "j")
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and text in lines[0], proc.stderr
    assert not (tmp_path / "j").exists()
  refused(parts["whole"], parts["odd"], text=f"seed 1 is in both {parts['whole']} and {parts['odd']}")
  other = tmp_path / "other"
  proc = cli_run("run", DEFAULT, "--out", other, *SHORT, "--set", "seeds=[5]", "--set", "learning.k0=2")
  assert proc.returncode == 0, proc.stderr
  refused(parts["even"], other, text=f"{other} cannot join {parts['even']}: they differ in learning.k0: 1000 -> 2")
  refused(parts["even"], text="join needs two parts or more (got 1)")
