"""Ctrl-C for the command line: exit 130 promptly in every phase, with what is safe said.

A long run spends minutes in places a KeyboardInterrupt cannot reach cleanly: compilation
(C++ that ignores Python signals until it returns, and crashes the interpreter if unwound from
under it), an orbax save (its threads), the final write. So `watch(out)` installs a SIGINT
handler that only records the signal, and a thread woken by CPython's signal wakeup fd (which
C code cannot block): it waits for a checkpoint being written to finish (orbax writes into a
temporary directory and renames it when complete), says which step is saved and how to go on,
and leaves with `os._exit(130)`, skipping the interpreter's teardown. Nothing is lost that a
finished checkpoint holds; the results files are written atomically (renamed into place).
"""

from __future__ import annotations

import os
import pathlib
import signal
import sys
import threading
import time

EXIT_INTERRUPTED = 130
SAVE_WAIT_S = 120  # the longest a checkpoint being written is waited for


def _in_progress(ckpt: pathlib.Path) -> bool:
  return ckpt.is_dir() and any(not p.name.isdigit() for p in ckpt.iterdir() if p.is_dir())


def message(out: pathlib.Path, steps: int | None, resume: bool, prog: str = "pimax") -> str:
  """What an interrupted run says: the step a finished checkpoint holds and how to continue."""
  from pimax import results
  have = results.checkpoint_steps(out)
  if not have:
    again = f"`{prog} resume` it again" if resume else f"rerun the same `{prog} run` command"
    return f"pimax: interrupted before the first checkpoint; {again} to start again"
  if steps is not None and have[-1] >= steps and not (out / "summary.csv").is_file():
    return (f"pimax: interrupted while writing the results; step {have[-1]:,} (the last) is saved: "
            f"`{prog} resume {out}` writes them")
  return f"pimax: interrupted; step {have[-1]:,} is saved: `{prog} resume {out}` continues from it"


def watch(out: pathlib.Path, steps: int | None = None, resume: bool = False, prog: str = "pimax"):
  """From now on, Ctrl-C (SIGINT) ends this process with exit code 130 and `message`.
  Returns ``undo()``, which puts the SIGINT handler and the wakeup fd back as they were."""
  out = pathlib.Path(out)
  r, w = os.pipe()
  os.set_blocking(w, False)
  old_fd = signal.set_wakeup_fd(w)
  old_handler = signal.signal(signal.SIGINT, lambda *_: None)  # the thread below acts; the main thread carries on
  done = threading.Event()

  def wait():
    while True:
      byte = os.read(r, 1)
      if done.is_set() or not byte:
        return
      if int.from_bytes(byte, "little") == signal.SIGINT:
        break
    deadline = time.monotonic() + SAVE_WAIT_S
    while _in_progress(out / "checkpoints") and time.monotonic() < deadline:
      time.sleep(0.05)
    for f in (sys.stdout, sys.stderr):
      try:
        f.flush()
      except Exception:  # a closed stream: nothing to flush
        pass
    os.write(2, ("\n" + message(out, steps, resume, prog) + "\n").encode())
    os._exit(EXIT_INTERRUPTED)

  threading.Thread(target=wait, name="pimax-ctrl-c", daemon=True).start()

  def undo() -> None:
    done.set()
    signal.signal(signal.SIGINT, old_handler)
    signal.set_wakeup_fd(old_fd)
    os.write(w, b"\0")  # wakes the thread, which sees `done` and returns
    os.close(w)

  return undo
