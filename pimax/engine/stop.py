"""What the run loop and the command line's signal watch share (`pimax.app.stopper` installs
the watch): the loop `arm`s it after each chunk, asks whether a stop was `requested`, and
`disarm`s it when it leaves. Without a watch in force (library use) each is a no-op and Ctrl-C
stays a KeyboardInterrupt."""

from __future__ import annotations

import threading


class State:
  """What the signal thread and the run loop share, under one lock."""

  def __init__(self):
    self.lock = threading.Lock()
    self.armed = False  # the loop stops at its chunk's end
    self.signum: int | None = None  # the first signal received while armed
    self.step = 0  # the last step the loop finished
    self.chunk = 0
    self.chunk_s: float | None = None  # the last chunk's wall time


_STATE: State | None = None  # the watch in force (None: none; library use keeps KeyboardInterrupt)


def begin() -> State:
  """A new watch's state, in force from now on."""
  global _STATE
  _STATE = State()
  return _STATE


def end(state: State) -> None:
  """``state``'s watch is over (another begun since stays in force)."""
  global _STATE
  if _STATE is state:
    _STATE = None


def arm(step: int, chunk: int, chunk_s: float | None) -> None:
  """The run loop, after each chunk: a signal from now on stops it at the next chunk's end."""
  if _STATE is not None:
    with _STATE.lock:
      _STATE.armed, _STATE.step, _STATE.chunk, _STATE.chunk_s = True, step, chunk, chunk_s


def disarm() -> int | None:
  """The run loop, leaving: a signal from now on ends the process at once. Returns the signal
  that came while armed (None: none), for the loop to act on."""
  if _STATE is None:
    return None
  with _STATE.lock:
    _STATE.armed = False
    return _STATE.signum


def requested() -> int | None:
  """The signal that asked the loop to stop at this chunk's end (None: none)."""
  return None if _STATE is None else _STATE.signum
