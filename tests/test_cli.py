"""The command line as a newcomer meets it: help, version, one-line errors, Ctrl-C, resume."""

import json
import shutil
import subprocess
import sys

import pytest

import pimax
from tests.helpers import (
  DEFAULT,
  ROOT,
  SIGINT,
  SIGTERM,
  assert_same_results,
  cli_run,
  interrupt_after_checkpoint,
  signal_once_running,
)


def _one_line_error(proc, text):
  err = proc.stderr.strip()
  assert proc.returncode == 2, proc.stdout + proc.stderr
  assert err.count("\n") == 0 and err.startswith("pimax: error: "), err
  assert text in err, err
  assert "Traceback" not in proc.stdout + proc.stderr


def test_version_and_help_with_defaults():
  out = cli_run("--version")
  assert out.returncode == 0 and out.stdout.strip() == f"pimax {pimax.__version__}"
  from pimax.app import cli as cli_mod
  parser = cli_mod._parser()
  subs = next(a for a in parser._actions if a.dest == "cmd").choices
  assert set(subs) == {"run", "resume", "analyze", "report", "animate", "slim", "migrate", "join", "optimum",
                         "tabular"}
  for name, sub in subs.items():
    fmt = sub._get_formatter()
    for action in sub._actions:
      if action.dest == "help":
        continue
      assert action.help, (name, action.dest)
      if action.option_strings:
        assert "(default:" in fmt._get_help_string(action), (name, action.dest)
  h = cli_run("analyze", "--help")
  assert h.returncode == 0 and "(default: 36000)" in h.stdout


def test_a_bad_config_is_rejected_before_jax_is_imported(tmp_path):
  code = ("import sys; from pimax.app import cli; "
          f"rc = cli.main(['run', {DEFAULT!r}, '--out', {str(tmp_path / 'o')!r}, '--set', 'bins=[1]']); "
          "print(rc, 'jax' in sys.modules, 'mujoco' in sys.modules)")
  out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
  assert out.stdout.strip() == "2 False False", out.stdout + out.stderr
  assert out.stderr.strip() == "pimax: error: bins=1: must be an integer >= 2"
  assert not (tmp_path / "o").exists()


BAD_OUT = ["file", "under-file", "foreign-dir", "other-experiment"]


@pytest.mark.parametrize("case", BAD_OUT)
def test_a_bad_output_path_is_refused_in_one_line(case, tmp_path):
  (tmp_path / "f").write_text("x")
  (tmp_path / "foreign").mkdir()
  (tmp_path / "foreign" / "notes.txt").write_text("mine")
  (tmp_path / "other").mkdir()
  (tmp_path / "other" / "config.json").write_text(json.dumps(dict(experiment=dict(name="other", seeds=99))))
  out = {"file": tmp_path / "f", "under-file": tmp_path / "f" / "run", "foreign-dir": tmp_path / "foreign",
         "other-experiment": tmp_path / "other"}[case]
  want = {
    "file": "is a file, not a directory",
    "under-file": "is a file, not a directory",
    "foreign-dir": "not empty and not a results directory",
    "other-experiment": "holds results of another experiment",
  }
  _one_line_error(cli_run("run", DEFAULT, "--out", out), want[case])
  assert (tmp_path / "f").read_text() == "x" and sorted(p.name for p in (tmp_path / "foreign").iterdir()) == [
    "notes.txt"
  ]


@pytest.mark.parametrize(
  "args,text",
  [
    (["report", "nowhere"], "nowhere: no such directory, not a results directory"),
    (["resume", "nowhere"], "not a results directory"),
    (["analyze", "nowhere"], "not a results directory"),
    (["animate", "nowhere"], "not a results directory"),
    (["run", DEFAULT, "--from", "nowhere"], "nowhere: no such directory, not a results directory"),
    (["run", "configs/nope.toml"], "config file 'configs/nope.toml' does not exist"),
    (["run", DEFAULT, "--set", "seeds"], "expected dotted.key=value"),
    (["run", DEFAULT, "--threads", "0"], "--threads 0: allowed are 1 to"),
    (["run", DEFAULT, "--threads", "-1"], "--threads -1: allowed are 1 to"),
    (["resume", "nowhere", "--threads", "4096"], "--threads 4096: allowed are 1 to"),
    (["run", str(ROOT / "configs")], "is a directory; name one of its files, e.g."),
    (["run", str(ROOT / "tests")], "is a directory, not an experiment file (TOML)"),
    (["run", DEFAULT, "--set", "seed=3"], "seed: unknown key (did you mean 'seeds'?)"),
    (
      ["run", DEFAULT, "--set", "physics.torque_limt=1"],
      "physics.torque_limt: unknown key (did you mean 'torque_limit'?)",
    ),
  ],
)
def test_missing_inputs_are_one_line_errors(args, text, tmp_path):
  """Run from an empty directory (configs named by absolute path), so nothing a user has
  in results/ changes the answer."""
  args = [str(ROOT / a) if a.startswith("configs/") and a != "configs/nope.toml" else a for a in args]
  _one_line_error(cli_run(*args, cwd=tmp_path), text)


def test_from_a_step_the_parent_does_not_hold_is_refused_before_jax(toy, tmp_path):
  """--from DIR@STEP names the steps DIR holds, in one line, before anything is imported
  (no plan line comes first); a directory without checkpoints is refused the same way."""
  _, out = toy
  proc = cli_run("run", DEFAULT, "--from", f"{out}@12345", "--out", tmp_path / "b")
  _one_line_error(proc, f"no checkpoint at step 12,345; {out} has 200, 400")
  bare = tmp_path / "bare"
  shutil.copytree(out, bare, ignore=shutil.ignore_patterns("checkpoints"))
  _one_line_error(cli_run("run", DEFAULT, "--from", bare, "--out", tmp_path / "c"), "holds no checkpoint to start from")


def test_hints_say_pimax_where_the_pimax_on_path_is_the_one_that_ran(tmp_path, monkeypatch):
  """One rule for every hint and message: the path that ran ('venv/bin/pimax'), or 'pimax'
  where typing that runs the same file (an activated environment)."""
  from pimax.app import cli, stopper
  exe = tmp_path / "venv" / "bin" / "pimax"
  exe.parent.mkdir(parents=True)
  exe.write_text("")
  exe.chmod(0o755)
  monkeypatch.chdir(tmp_path)
  monkeypatch.setattr(sys, "argv", [str(exe)])
  monkeypatch.setenv("PATH", str(tmp_path / "elsewhere"))
  assert cli._prog() == "venv/bin/pimax"
  assert "`venv/bin/pimax run` command" in stopper.message(tmp_path / "run", 10, False, cli._prog())
  monkeypatch.setenv("PATH", str(exe.parent))
  assert cli._prog() == "pimax"


def test_the_plan_line_counts_in_the_singular_too():
  from pimax import config
  from pimax.engine import api
  one = config.from_dict(dict(name="one", robots=[1], control=["split"], seeds=1, steps=400, chunk=200,
                              checkpoint_every=400))
  assert "one: 1 run in 1 cohort (1-2)," in api.announce(api.make_plan(one), threads=1)


def test_from_is_checked_before_the_output_directory(toy, tmp_path):
  """A bad --from names --from even where the output directory is also unusable."""
  _, out = toy
  _one_line_error(cli_run("run", DEFAULT, "--from", tmp_path / "nowhere", "--out", out),
                  "nowhere: no such directory, not a results directory")


def test_report_on_an_empty_directory(tmp_path):
  _one_line_error(cli_run("report", tmp_path), "no config.json, not a results directory")


def test_resume_says_when_there_is_nothing_to_resume(toy, tmp_path):
  _, out = toy
  _one_line_error(cli_run("resume", out), "already complete (400 steps); `pimax report")
  fresh = tmp_path / "fresh"
  fresh.mkdir()
  shutil.copy(out / "config.json", fresh / "config.json")
  _one_line_error(cli_run("resume", fresh), "no checkpoint yet, nothing to resume: rerunning the same `pimax run`")


def test_an_old_results_directory_is_not_reinterpreted(toy, tmp_path):
  _, out = toy
  old = tmp_path / "old"
  shutil.copytree(out, old)
  meta = json.loads((old / "config.json").read_text())
  del meta["schema_version"]
  (old / "config.json").write_text(json.dumps(meta))
  for cmd in ("resume", "report", "analyze"):
    _one_line_error(cli_run(cmd, old), "schema version 1, this pimax reads 2")


@pytest.mark.slow
def test_ctrl_c_stops_cleanly_and_resume_is_bit_identical(long_toy, tmp_path):
  cfg, ref = long_toy
  out = tmp_path / "stopped"
  rc, stdout, stderr = interrupt_after_checkpoint(cfg, out, SIGINT)
  assert rc == 130, stdout + stderr
  first, line = stderr.strip().splitlines()  # the stop at the chunk's end is announced, then done
  assert "Traceback" not in stderr and first.startswith("pimax: SIGINT: stopping at the end of this chunk"), stderr
  assert line.startswith("pimax: interrupted; step ") and f"is saved: `pimax resume {out}`" in line
  assert not (out / "summary.csv").exists()
  res = cli_run("resume", out, "--quiet")
  assert res.returncode == 0, res.stdout + res.stderr
  assert_same_results(out, ref)


@pytest.mark.slow
@pytest.mark.parametrize("sig", [SIGINT, SIGTERM])
def test_a_signal_saves_the_chunk_in_progress_and_resume_is_bit_identical(long_toy, tmp_path, sig):
  """No checkpoint is due before the end (checkpoint_every = steps): SIGINT or SIGTERM once the
  run is under way still saves the step its chunk ends at, exits 128 + the signal, and resume
  gives the uninterrupted run's results."""
  cfg, ref = long_toy
  out = tmp_path / "stopped"
  rc, _, stderr = signal_once_running(cfg, out, [sig], extra=["--set", "checkpoint_every=2000"])
  assert rc == 128 + sig, stderr
  assert "Traceback" not in stderr and "stopping at the end of this chunk" in stderr, stderr
  saved = [int(p.name) for p in (out / "checkpoints").iterdir() if p.name.isdigit()]
  assert len(saved) == 1 and 0 < saved[0] < 2000 and saved[0] % 200 == 0, saved
  what = "interrupted" if sig == SIGINT else "stopped by SIGTERM"
  assert stderr.strip().splitlines()[-1] == (
      f"pimax: {what}; step {saved[0]:,} is saved: `pimax resume {out}` continues from it")
  res = cli_run("resume", out, "--quiet")
  assert res.returncode == 0, res.stdout + res.stderr
  assert_same_results(out, ref)


@pytest.mark.slow
def test_the_chunk_length_changes_no_bit(long_toy, tmp_path):
  """Chunks of 1000 steps give the 200-step chunks' results bit for bit: the chunk sets how
  long a signal waits, not the numbers (with the metrics windows fixed, as a file's defaults are
  for any chunk that is a multiple of 1000)."""
  cfg, ref = long_toy
  out = tmp_path / "long-chunks"
  proc = cli_run("run", cfg, "--out", out, "--quiet", "--set", "chunk=1000", "--set", "checkpoint_every=1000")
  assert proc.returncode == 0, proc.stdout + proc.stderr
  assert_same_results(out, ref)


@pytest.mark.slow
def test_a_second_signal_stops_at_once(long_toy, tmp_path):
  """A second signal does not wait for the chunk (here 1000 steps, 1 s or more): nothing is saved."""
  cfg, _ = long_toy
  out = tmp_path / "twice"
  rc, _, stderr = signal_once_running(cfg, out, [SIGINT, SIGINT],
                                      extra=["--set", "checkpoint_every=2000", "--set", "chunk=1000"])
  assert rc == 130 and "Traceback" not in stderr, stderr
  assert stderr.strip().splitlines()[-1] == (
      "pimax: interrupted before the first checkpoint; rerun the same `pimax run` command to start again")
  assert not (out / "checkpoints").is_dir() or not [p for p in (out / "checkpoints").iterdir() if p.name.isdigit()]


@pytest.mark.slow
def test_the_default_config_at_smoke_size_through_the_cli(tmp_path):
  """The README's smoke line: the metrics windows follow steps and chunk."""
  out = tmp_path / "smoke"
  proc = cli_run("run", DEFAULT, "--out", out, "--set", "steps=200", "--set", "chunk=100", "--set", "seeds=1")
  assert proc.returncode == 0, proc.stdout + proc.stderr
  log = proc.stdout
  assert "1-2" in log and "3-6" in log and "standard deviation over seeds" in log
  assert f"next: pimax analyze {out}, then pimax report {out}" in log  # analyze first, as the README says
  assert "pimax: one checkpoint, at the end (checkpoint_every=10,000 is more than steps=200)" in proc.stderr
  assert "default: writing the results (final arrays, recorded PI and its null, files, figure)" in proc.stderr
  rows = (out / "summary.csv").read_text().splitlines()
  assert len(rows) == 3 and rows[0].startswith("run,cohort,label,robots,control,bins,seed,status")
  meta = json.loads((out / "config.json").read_text())
  assert meta["experiment"]["metrics"]["log_every"] == 100 and meta["layout"]["device_count"] == 1


@pytest.mark.parametrize("args,text", [
    (["run", DEFAULT, "--stepz", "3"], "pimax run: error: unrecognized arguments: --stepz 3"),
    (["tabular", "--n", "0"], "pimax: error: --n 0: must be an integer >= 2"),
    (["report", ROOT / "pyproject.toml"], "pyproject.toml: a file, not a results directory"),
])
def test_each_bad_input_gets_its_own_message(args, text):
  proc = cli_run(*args)
  assert proc.returncode == 2 and text in proc.stderr.strip().splitlines()[-1], proc.stderr
  if args[0] == "run":
    assert "usage: pimax run" in proc.stderr  # the subcommand's usage, not the top level's


def test_refusals_say_whose_directory_it_is(toy, tmp_path):
  path, out = toy
  other = cli_run("run", DEFAULT, "--out", out)
  assert other.returncode == 2 and "holds results of another experiment" in other.stderr
  mine = cli_run("run", path, "--out", out)
  assert mine.returncode == 2 and "holds this experiment's finished results" in mine.stderr
  unfinished = tmp_path / "unfinished"
  shutil.copytree(out, unfinished)
  (unfinished / "summary.csv").unlink()
  proc = cli_run("run", path, "--out", unfinished)
  assert "holds this experiment's unfinished run" in proc.stderr and f"resume {unfinished}" in proc.stderr


@pytest.mark.slow
def test_ctrl_c_during_compilation_exits_130_at_once(long_toy, tmp_path):
  """SIGINT while the program compiles (no checkpoint yet): out within seconds, no traceback,
  no crash, and the line says how to start again."""
  import signal
  import time
  cfg, _ = long_toy
  env = dict(__import__("os").environ, JAX_COMPILATION_CACHE_DIR=str(tmp_path / "cache"))  # compile for real
  proc = subprocess.Popen([sys.executable, "-m", "pimax.app.cli", "run", str(cfg), "--out", str(tmp_path / "o")],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, env=env)
  deadline = time.time() + 120
  while not (tmp_path / "o" / "config.json").is_file():  # written just before the chunk program compiles
    assert proc.poll() is None and time.time() < deadline
    time.sleep(0.02)
  sent = time.time()
  proc.send_signal(signal.SIGINT)
  _, stderr = proc.communicate(timeout=60)
  assert proc.returncode == 130 and time.time() - sent < 10, (proc.returncode, stderr)
  assert "Traceback" not in stderr and stderr.strip().splitlines()[-1] == (
      "pimax: interrupted before the first checkpoint; rerun the same `pimax run` command to start again")


@pytest.mark.slow
def test_ctrl_c_while_the_results_are_written_is_finished_by_resume(long_toy, tmp_path):
  """SIGINT once the last checkpoint is complete and before summary.csv exists: exit 130, no
  half-written file, and `pimax resume` writes the results an uninterrupted run writes."""
  cfg, ref = long_toy
  out = tmp_path / "late"
  rc, _, stderr = interrupt_after_checkpoint(cfg, out, SIGINT, step=2000)
  if (out / "summary.csv").is_file():
    pytest.skip("the results were written before the signal arrived")
  assert rc == 130 and "Traceback" not in stderr, stderr
  assert not list(out.glob("*.part")) and not list(out.glob(".*.part"))
  assert "pimax resume" in stderr.strip().splitlines()[-1]
  res = cli_run("resume", out, "--quiet")
  assert res.returncode == 0, res.stdout + res.stderr
  assert_same_results(out, ref)


def test_the_ctrl_c_watch_undoes_itself(tmp_path):
  """`stopper.watch` takes SIGINT, SIGTERM and the wakeup fd; its undo puts all back as they were."""
  import signal

  from pimax.app import stopper
  from pimax.engine import stop
  before = [signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)]
  undo = stopper.watch(tmp_path, 10)
  assert [signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)] != before
  stop.arm(200, 200, 1.0)
  assert stop.requested() is None and stop.disarm() is None
  undo()
  assert [signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)] == before
  assert stop.requested() is None  # no watch in force: library use keeps KeyboardInterrupt
  assert signal.set_wakeup_fd(-1) == -1  # none was set before the watch, and none is now
