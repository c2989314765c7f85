"""Nothing lost, nothing silently wrong: one writer per directory, verified checkpoints that fall
back, atomic files and a full disk, bad inputs in one line, MJX without warp-lang."""

import errno
import json
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time

import pytest

from tests.helpers import DEFAULT, ROOT, assert_same_results, cli, cli_run

TEXT_ERROR = "pimax: error: "


def _one_line(proc, text: str) -> str:
  lines = proc.stderr.strip().splitlines()
  assert proc.returncode == 2, proc.stdout + proc.stderr
  assert len(lines) == 1 and text in lines[0] and "Traceback" not in proc.stderr, proc.stderr
  return lines[0]


def _unfinished_copy(ref: pathlib.Path, dest: pathlib.Path) -> pathlib.Path:
  """The finished reference run as a run stopped after its last checkpoint: checkpoints at
  1200, 1600 and 2000 (its last three), no results yet."""
  shutil.copytree(ref, dest)
  for f in ["summary.csv", "intrinsic_pi.png", *(p.name for p in dest.glob("cohort_*.npz"))]:
    (dest / f).unlink()
  assert sorted(int(p.name) for p in (dest / "checkpoints").iterdir()) == [1200, 1600, 2000]
  return dest


def _data_files(step_dir: pathlib.Path) -> list[pathlib.Path]:
  return sorted((p for p in step_dir.rglob("*") if p.is_file() and p.parent.name == "d"), key=lambda p: p.name)


# ------------------------------------------------------------------- one writer per directory


def test_the_lock_names_its_holder_and_a_killed_holder_leaves_none(tmp_path):
  from pimax.results import lock
  d = tmp_path / "d"
  holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from pimax.results import lock; "
                             f"lock.acquire({str(d)!r}); print('held', flush=True); time.sleep(60)"],
                            stdout=subprocess.PIPE, text=True, cwd=ROOT)
  assert holder.stdout.readline().strip() == "held"
  with pytest.raises(lock.Busy, match=f"pid {holder.pid} is writing it"):
    lock.acquire(d)
  holder.kill()  # SIGKILL: the kernel drops the flock; the pid file stays and blocks nothing
  holder.wait()
  assert (d / lock.PID).read_text().strip() == str(holder.pid)
  fd = lock.acquire(d)
  assert (d / lock.PID).read_text().strip() == str(os.getpid())
  lock.release(d, fd)
  assert not (d / lock.PID).exists() and (d / lock.LOCK).exists()


@pytest.mark.slow
def test_a_second_writer_is_refused_and_a_killed_run_resumes_bitwise(long_toy, tmp_path):
  """While a run writes DIR, another `run` into it (here with other seeds) and a `resume` of it
  are refused with the holder's pid; after SIGKILL the lock is gone and resume ends bitwise."""
  cfg, ref = long_toy
  out = tmp_path / "run"
  proc = cli("run", cfg, "--out", out, "--quiet", "--set", "chunk=100", "--set", "checkpoint_every=400")
  deadline = time.time() + 300
  while not (out / "checkpoints" / "400").is_dir():
    assert proc.poll() is None and time.time() < deadline, proc.communicate()[0]
    time.sleep(0.05)
  try:
    _one_line(cli_run("run", cfg, "--out", out, "--set", "seeds=3"), f"pid {proc.pid} is writing it")
    _one_line(cli_run("resume", out), f"pid {proc.pid} is writing it")
  finally:
    proc.send_signal(signal.SIGKILL)
    proc.communicate()
  res = cli_run("resume", out, "--quiet")
  assert res.returncode == 0, res.stdout + res.stderr
  assert json.loads((out / "config.json").read_text())["experiment"]["seeds"] == 2
  assert_same_results(out, ref)


# ------------------------------------------------------------- verified checkpoints, fallback


def _truncate(step: pathlib.Path) -> None:
  """Every data file cut to half (one file alone may hold only what a restore never reads)."""
  for f in _data_files(step):
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])


def _no_metadata(step: pathlib.Path) -> None:
  (step / "default" / "_METADATA").unlink()


def _flip(step: pathlib.Path) -> None:
  """One bit in the middle of every data file: some flips orbax reads as an error, others it
  decodes to other numbers (the digest's case), others it never reads."""
  for f in _data_files(step):
    b = bytearray(f.read_bytes())
    b[len(b) // 2] ^= 0x10
    f.write_bytes(bytes(b))


def _wrong_digest(step: pathlib.Path) -> None:
  """Arrays that orbax reads without complaint but that are not what was saved (as a flipped
  bit in an uncompressed chunk would be)."""
  f = step / "_CHECKPOINT_METADATA"
  meta = json.loads(f.read_text())
  meta["custom_metadata"]["pimax_blake2b"] = "0" * 32
  f.write_text(json.dumps(meta))


def _leftover(step: pathlib.Path) -> None:
  step.rename(step.with_name(f"{step.name}.orbax-checkpoint-tmp"))


DAMAGE = dict(truncated=_truncate, no_metadata=_no_metadata, flipped=_flip, wrong_digest=_wrong_digest,
              leftover_tmp=_leftover)


@pytest.mark.slow
@pytest.mark.parametrize("damage", list(DAMAGE))
def test_a_damaged_newest_checkpoint_is_set_aside_and_resume_ends_bitwise(long_toy, tmp_path, damage):
  _, ref = long_toy
  out = _unfinished_copy(ref, tmp_path / "run")
  DAMAGE[damage](out / "checkpoints" / "2000")
  res = cli_run("resume", out, "--quiet")
  assert res.returncode == 0 and "Traceback" not in res.stderr, res.stdout + res.stderr
  said = [line for line in res.stderr.splitlines() if line.startswith("pimax: ")]
  if damage == "leftover_tmp":
    assert said == [f"pimax: {out}/checkpoints/2000.orbax-checkpoint-tmp: an unfinished save (its process was "
                    f"stopped while writing it); passed over"], res.stderr
  elif damage != "flipped" or said:  # a flip orbax never reads restores the very arrays saved
    assert len(said) == 1 and said[0].startswith(f"pimax: {out}: checkpoint 2,000 is damaged, "), res.stderr
    assert said[0].endswith("; moved to checkpoints.damaged/2000"), said
    assert (out / "checkpoints.damaged" / "2000").is_dir()
  if damage in ("no_metadata", "wrong_digest"):
    assert said and ("unreadable" in said[0]) == (damage == "no_metadata"), said
  assert_same_results(out, ref)


@pytest.mark.slow
def test_with_no_good_checkpoint_left_resume_is_one_line(long_toy, tmp_path):
  _, ref = long_toy
  out = _unfinished_copy(ref, tmp_path / "run")
  for step in (1200, 1600, 2000):
    _no_metadata(out / "checkpoints" / str(step))
  res = cli_run("resume", out, "--quiet")
  assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
  lines = res.stderr.strip().splitlines()
  assert len(lines) == 4 and all("is damaged" in line for line in lines[:3]), res.stderr
  assert lines[-1] == (f"pimax: error: {out}: no good checkpoint left (3 damaged); rerun the `pimax run` command in a "
                       f"fresh --out to start again")


@pytest.mark.slow
def test_a_first_save_killed_is_no_dead_end(long_toy, tmp_path):
  """A run killed in its first save leaves config.json and a tmp directory only: resume says to
  rerun, and the same `run` then starts again (the leftover removed) and ends bitwise."""
  cfg, ref = long_toy
  out = tmp_path / "run"
  out.mkdir()
  shutil.copy(ref / "config.json", out / "config.json")
  (out / "checkpoints" / "400.orbax-checkpoint-tmp" / "default").mkdir(parents=True)
  _one_line(cli_run("resume", out), "no checkpoint yet, nothing to resume: rerunning the same `pimax run`")
  res = cli_run("run", cfg, "--out", out, "--quiet")
  assert res.returncode == 0, res.stdout + res.stderr
  assert not (out / "checkpoints" / "400.orbax-checkpoint-tmp").exists()
  assert_same_results(out, ref)


# ------------------------------------------------------------------ atomic files, a full disk


def test_an_atomic_write_that_fails_leaves_the_old_file_and_names_the_path(tmp_path):
  from pimax.app import cli
  from pimax.results import atomic, atomic_text
  f = tmp_path / "config.json"
  atomic_text(f, "old")

  def full(tmp):
    tmp.write_text("half")
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp))
  with pytest.raises(OSError) as e:
    atomic(f, full)
  assert f.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["config.json"]
  assert e.value.filename == str(f)
  line = cli.file_error(e.value)
  assert line.startswith(f"{f}: No space left on device (") and "bytes free on its file system" in line, line


def test_an_unreadable_timing_json_is_named_and_set_aside(tmp_path, capsys):
  from pimax import results
  (tmp_path / "timing.json").write_text("")
  with pytest.raises(results.NotResults, match=f"{tmp_path}/timing.json: not valid JSON"):
    results.read_timing(tmp_path)
  results.write_timing(tmp_path, dict(began="x", wall_s=1.0))
  assert "moved to timing.json.unreadable" in capsys.readouterr().err
  assert results.read_timing(tmp_path)["segments"] == [dict(began="x", wall_s=1.0)]


def _tmpfs(path: pathlib.Path, size: str, *opts: str) -> bool:
  path.mkdir(parents=True, exist_ok=True)
  if os.geteuid() != 0:
    return False
  return subprocess.run(["mount", "-t", "tmpfs", "-o", ",".join([f"size={size}", *opts]), "tmpfs", str(path)],
                        capture_output=True).returncode == 0


@pytest.mark.slow
def test_a_full_disk_is_one_line_and_the_run_resumes_bitwise(long_toy, tmp_path):
  """On a 150 KB file system the run fills the disk (in a checkpoint or in timing.json beside it,
  whichever comes first): one line naming the path, the free space and how to go on; moved to a
  larger disk, resume ends bitwise."""
  cfg, ref = long_toy
  disk = tmp_path / "disk"
  if not _tmpfs(disk, "150k"):
    pytest.skip("no tmpfs mount here (not root, or no mount permission)")
  try:
    res = cli_run("run", cfg, "--out", disk / "run", "--quiet")
    shutil.copytree(disk / "run", tmp_path / "run")
  finally:
    subprocess.run(["umount", str(disk)], check=True)
  line = _one_line(res, f"{disk}/run/")
  assert "no space left on device" in line.lower() and ("bytes free" in line or " 0 bytes" in line), line
  assert f"`pimax resume {disk}/run` continues from" in line or f"`pimax resume {disk}/run`" in line, line
  res = cli_run("resume", tmp_path / "run", "--quiet")
  assert res.returncode == 0, res.stdout + res.stderr
  assert_same_results(tmp_path / "run", ref)


def test_a_read_only_out_is_one_line(tmp_path):
  ro = tmp_path / "ro"
  if not _tmpfs(ro, "1m", "ro"):
    pytest.skip("no tmpfs mount here (not root, or no mount permission)")
  try:
    _one_line(cli_run("run", DEFAULT, "--out", ro / "run"), f"{ro}/run: cannot write there (read-only file system)")
  finally:
    subprocess.run(["umount", str(ro)], check=True)


# --------------------------------------------------------------------------------- bad inputs


@pytest.mark.parametrize(
  "sets,text",
  [
    (
      ["robots=[70]"],
      "robots=70: a straight chain of 70 is 8.38 m long, longer than the 8 m arena "
      "(physics.arena_side); allowed are robots <= 66 there",
    ),
    (["seeds=[4294967296]"], "seeds: 4294967296 is beyond uint32; allowed are seeds 0 to 4,294,967,295"),
    (["steps=1_000_000_000_000", "chunk=1000"], "must be < 2^31"),
    (
      ["steps=1_000_000_000", "chunk=1000", "metrics.log_every=10"],
      "steps=1,000,000,000: its arrays would need about ",
    ),
    (
      ["checkpoint_every=8000"],
      "keep_period=500000: must be a multiple of checkpoint_every=8000; add --set "
      "keep_period=504000 (the nearest multiple above) or --set keep_period=0",
    ),
  ],
)
def test_bad_values_are_one_line_before_jax(sets, text, tmp_path):
  args = [a for s in sets for a in ("--set", s)]
  code = ("import sys; from pimax.app import cli; "
          f"rc = cli.main(['run', {str(ROOT / 'configs' / 'paper.toml')!r}, '--out', {str(tmp_path / 'o')!r}, "
          f"*{args!r}]); print(rc, 'jax' in sys.modules)")
  proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
  assert proc.stdout.strip() == "2 False", proc.stdout + proc.stderr
  line = proc.stderr.strip()
  assert "\n" not in line and line.startswith(TEXT_ERROR) and text in line, line
  assert not (tmp_path / "o").exists()


def test_migrate_and_a_non_utf8_file_are_one_line(tmp_path):
  (tmp_path / "empty").mkdir()
  _one_line(cli_run("migrate", tmp_path / "empty"), f"{tmp_path / 'empty'}: no config.json, not a results directory")
  bad = tmp_path / "latin1.toml"
  bad.write_bytes('name = "caf\xe9"\n'.encode("latin-1"))
  _one_line(cli_run("run", bad), f"{bad}: not UTF-8 text (byte 11: invalid continuation byte)")


# ------------------------------------------------------------------------ optional dependencies


@pytest.mark.slow
def test_mjx_jax_needs_no_warp(tmp_path):
  """`simulator = "mjx"` with `impl = "jax"` runs end to end with warp-lang hidden."""
  code = ("import sys; sys.modules['warp'] = None; from pimax.app import cli; "
          f"sys.exit(cli.main(['run', {DEFAULT!r}, '--out', {str(tmp_path / 'o')!r}, '--quiet', "
          "'--set', 'simulator=\"mjx\"', '--set', 'impl=\"jax\"', '--set', 'robots=[1]', '--set', 'seeds=2', "
          "'--set', 'steps=200', '--set', 'chunk=100', '--set', 'checkpoint_every=200', "
          "'--set', 'metrics.record_window=100', '--set', 'metrics.traj_head=100', '--set', 'metrics.traj_tail=100']))")
  proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=600)
  assert proc.returncode == 0, proc.stdout + proc.stderr
  assert "No module named 'warp'" not in proc.stderr and (tmp_path / "o" / "summary.csv").is_file()
  assert json.loads((tmp_path / "o" / "config.json").read_text())["layout"]["impl"] == "jax"
