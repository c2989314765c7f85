"""One writer per results directory: an OS lock held while a command writes it.

`hold(dir)` takes an exclusive `flock` on DIR/.pimax.lock (creating DIR) and writes the
holder's pid beside it in DIR/.pimax.pid; a second writer is refused at once with a
`Busy` error naming that pid. The kernel drops a flock when its holder exits in any way
(SIGKILL included), so a lock left behind never blocks: only the pid file stays, and it is
read only to name a live holder.

`flock`, not `lockf`/`fcntl` record locks: a POSIX record lock is dropped when *any*
descriptor of the file closes in the process (orbax and NumPy open and close files freely),
while a flock belongs to its one open file description. On NFS, Linux emulates flock with a
POSIX lock held by the server: it still excludes writers on other hosts, but the above
caveat applies there (docs/results.md).

Both files are hidden and ignored by the "is this directory empty or ours" check (`OURS`).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import pathlib

from pimax.results.files import NotResults, atomic_text

LOCK, PID = ".pimax.lock", ".pimax.pid"
OURS = frozenset({LOCK, PID})  # files of the lock itself, never results


class Busy(NotResults):
  """Another process writes the directory."""


class Unwritable(NotResults):
  """The directory cannot be created or written."""


def empty(d: pathlib.Path) -> bool:
  """Whether directory ``d`` holds nothing but the lock's own files."""
  return not any(p.name not in OURS for p in pathlib.Path(d).iterdir())


def _holder(d: pathlib.Path) -> str:
  try:
    pid = (d / PID).read_text().strip()
  except OSError:
    pid = ""
  return f"pid {pid}" if pid.isdigit() else "another process"


def acquire(d: pathlib.Path) -> int:
  """Locks ``d`` for this process (module docstring); returns the lock's descriptor."""
  d = pathlib.Path(d)
  try:
    d.mkdir(parents=True, exist_ok=True)
    fd = os.open(d / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
  except OSError as e:
    raise Unwritable(f"{d}: cannot write there ({e.strerror.lower() if e.strerror else e}); "
                     f"choose a writable --out") from None
  try:
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
  except OSError as e:
    os.close(fd)
    if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
      raise Busy(f"{d}: {_holder(d)} is writing it (one writer per directory); wait for it to end, "
                 f"or choose another directory") from None
    raise Unwritable(f"{d}: cannot lock it ({e.strerror}); choose another directory") from None
  try:
    atomic_text(d / PID, f"{os.getpid()}\n")
  except OSError as e:
    os.close(fd)
    raise Unwritable(f"{d}: cannot write there ({e.strerror.lower() if e.strerror else e}); "
                     f"choose a writable --out") from None
  return fd


def check_free(d: pathlib.Path) -> None:
  """Raises `Busy` if another process holds ``d``'s lock; creates nothing (a probe, for the
  checks that refuse a directory before it is locked)."""
  try:
    fd = os.open(pathlib.Path(d) / LOCK, os.O_RDONLY)
  except OSError:
    return  # no lock file: nobody has written it with this pimax
  try:
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
  except OSError as e:
    if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
      raise Busy(f"{d}: {_holder(pathlib.Path(d))} is writing it (one writer per directory); wait for it to end, "
                 f"or choose another directory") from None
  finally:
    os.close(fd)


def release(d: pathlib.Path, fd: int) -> None:
  """Drops the lock (the pid file first, while the lock still keeps others out)."""
  with contextlib.suppress(OSError):
    os.unlink(pathlib.Path(d) / PID)
  os.close(fd)


@contextlib.contextmanager
def hold(d: pathlib.Path, take: bool = True):
  """The lock on ``d`` for the ``with`` block (``take`` false: no lock, e.g. a process other
  than the first of a multi-process run)."""
  if not take:
    yield
    return
  fd = acquire(d)
  try:
    yield
  finally:
    release(d, fd)
