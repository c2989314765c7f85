"""Ctrl-C and SIGTERM for the command line: a run stops at the end of its chunk with that step
saved; before the first chunk ends, or on a second signal, the process leaves at once.

A long run spends minutes in places a KeyboardInterrupt cannot reach cleanly: compilation
(C++ that ignores Python signals until it returns, and crashes the interpreter if unwound from
under it), an orbax save (its threads), the final write. So `watch(out)` installs SIGINT and
SIGTERM handlers that only record the signal, and a thread woken by CPython's signal wakeup fd
(which C code cannot block) decides:

- *At the end of the chunk.* Once the run loop has `arm`ed the watch (after the first chunk,
  which includes compilation), the first signal is only recorded: the loop sees it in
  `requested()` when the chunk in progress ends, saves a checkpoint at that step, and leaves
  with 128 + the signal (130 for SIGINT, 143 for SIGTERM). The wait is at most one chunk plus
  its save; the thread prints the step and the last chunk's duration as the bound.
- *At once.* Before the loop arms the watch (imports, plan, compilation, the first chunk),
  after it disarms it (the results being written), and on a second signal, the thread waits
  for a checkpoint being written to finish (orbax writes into a temporary directory and renames
  it when complete), says which step is saved and how to go on, and leaves with `os._exit`,
  skipping the interpreter's teardown. Nothing is lost that a finished checkpoint holds; the
  results files are written atomically (renamed into place).

With several processes (PIMAX_DISTRIBUTED=1) the loop never arms the watch: processes that
stopped at different chunks would wait on each other forever, so each leaves at once.
"""

from __future__ import annotations

import os
import pathlib
import signal
import sys
import threading
import time

from pimax.engine import stop

SIGNALS = (signal.SIGINT, signal.SIGTERM)
SAVE_WAIT_S = 120  # the longest a checkpoint being written is waited for


def exit_code(signum: int) -> int:
  return 128 + int(signum)


def _name(signum: int) -> str:
  return signal.Signals(signum).name


def _in_progress(ckpt: pathlib.Path) -> bool:
  return ckpt.is_dir() and any(not p.name.isdigit() for p in ckpt.iterdir() if p.is_dir())


def message(out: pathlib.Path, steps: int | None, resume: bool, prog: str = "pimax",
            signum: int = signal.SIGINT) -> str:
  """What a stopped run says: the step a finished checkpoint holds and how to continue."""
  from pimax import results
  what = "interrupted" if signum == signal.SIGINT else f"stopped by {_name(signum)}"
  have = results.checkpoint_steps(out)
  if not have:
    again = f"`{prog} resume` it again" if resume else f"rerun the same `{prog} run` command"
    return f"pimax: {what} before the first checkpoint; {again} to start again"
  if steps is not None and have[-1] >= steps and not (out / "summary.csv").is_file():
    return (f"pimax: {what} while writing the results; step {have[-1]:,} (the last) is saved: "
            f"`{prog} resume {out}` writes them")
  return f"pimax: {what}; step {have[-1]:,} is saved: `{prog} resume {out}` continues from it"


def watch(out: pathlib.Path, steps: int | None = None, resume: bool = False, prog: str = "pimax"):
  """From now on SIGINT and SIGTERM stop this process as the module says.
  Returns ``undo()``, which puts the handlers and the wakeup fd back as they were."""
  out = pathlib.Path(out)
  state = stop.begin()
  r, w = os.pipe()
  os.set_blocking(w, False)
  old_fd = signal.set_wakeup_fd(w)
  old = {s: signal.signal(s, lambda *_: None) for s in SIGNALS}  # the thread below acts; the main thread carries on
  done = threading.Event()

  def say(line: str) -> None:
    for f in (sys.stdout, sys.stderr):
      try:
        f.flush()
      except Exception:  # a closed stream: nothing to flush
        pass
    os.write(2, ("\n" + line + "\n").encode())

  def wait():
    while True:
      byte = os.read(r, 1)
      if done.is_set() or not byte:
        return
      signum = int.from_bytes(byte, "little")
      if signum not in SIGNALS:
        continue
      with state.lock:
        later = state.armed and state.signum is None
        if later:
          state.signum = signum
          step, chunk, chunk_s = state.step, state.chunk, state.chunk_s
      if not later:
        break
      bound = f", within about {chunk_s:.{1 if chunk_s < 10 else 0}f} s" if chunk_s is not None else ""
      say(f"pimax: {_name(signum)}: stopping at the end of this chunk (step {step + chunk:,}{bound}) and saving it; "
          f"a second signal stops at once, keeping the last finished checkpoint")
    deadline = time.monotonic() + SAVE_WAIT_S
    while _in_progress(out / "checkpoints") and time.monotonic() < deadline:
      time.sleep(0.05)
    say(message(out, steps, resume, prog, signum))
    os._exit(exit_code(signum))

  threading.Thread(target=wait, name="pimax-signals", daemon=True).start()

  def undo() -> None:
    done.set()
    for s, h in old.items():
      signal.signal(s, h)
    signal.set_wakeup_fd(old_fd)
    stop.end(state)
    os.write(w, b"\0")  # wakes the thread, which sees `done` and returns
    os.close(w)

  return undo
