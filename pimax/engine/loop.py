"""The host loop: chunk after chunk, a progress bar, checkpoints, a clean stop on a signal.

It only drives: all the work is in the engine's compiled programs, and turning the final
state into results is `pimax.results`' job.
"""

from __future__ import annotations

import pathlib
import signal
import sys
import time

import jax
import numpy as np
from tqdm import tqdm

from pimax import results
from pimax.engine import checkpoint, program, sharding, stop


class Interrupted(Exception):
  """A signal during a run: carries the last step saved in a finished checkpoint (None: none)
  and the signal (SIGINT for a KeyboardInterrupt)."""

  def __init__(self, out: pathlib.Path, step: int | None, signum: int = signal.SIGINT):
    self.out, self.step, self.signum = out, step, signum
    super().__init__(f"interrupted in {out}")


class _Progress:
  """The run's progress bar: control steps/s, run-steps/s and the ETA. Rates and the ETA count
  from the end of the first chunk, which includes compilation: the bar jumps to it with no rate
  (and so no ETA) until the second chunk is timed."""

  def __init__(self, exp, start: int, n_runs: int, disable: bool):
    self.exp, self.start, self.n_runs = exp, start, n_runs
    self.bar = tqdm(total=exp.steps, initial=start, unit="step", disable=disable, file=sys.stderr, dynamic_ncols=True,
                    smoothing=0, desc=f"{exp.name}: compiling and running the first chunk",
                    bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}<{remaining}, {rate_fmt}{postfix}]")

  def warm(self, step: int, compiled_s: float, cohorts: int) -> None:
    bar = self.bar
    bar.set_description_str(f"{self.exp.name}: {self.n_runs} runs, {cohorts} cohorts", refresh=False)
    bar.set_postfix_str(f"compiled in {compiled_s:.0f} s", refresh=False)
    if not bar.disable:
      bar.n = bar.initial = bar.last_print_n = step
      bar.start_t = bar.last_print_t = time.time()
      bar.refresh()

  def chunk(self, step: int, t_warm: float) -> None:
    self.bar.update(self.exp.chunk)
    done = step - (self.start + self.exp.chunk)
    self.bar.set_postfix_str(f"{done * self.n_runs / (time.perf_counter() - t_warm):,.0f} run-steps/s")

  def close(self) -> None:
    self.bar.close()


class _Clock:
  """A segment's wall clock: its timing record (``segment`` and the wall time, steps and
  compilation so far), written to DIR/timing.json, and the time its checkpoints take, added to
  ``segment["phases_s"]["checkpoints_s"]``."""

  def __init__(self, exp, out: pathlib.Path, start: int, segment: dict | None):
    self.exp, self.out, self.start, self.segment = exp, out, start, segment
    self.phases = segment.setdefault("phases_s", {}) if segment is not None else {}
    self.t_start = time.perf_counter()
    self.t_warm: float | None = None  # the end of the first chunk
    self.began = time.strftime("%Y-%m-%dT%H:%M:%S%z")

  def timing(self, now: int) -> dict:
    wall = time.perf_counter() - self.t_start
    first = (self.t_warm - self.t_start) if self.t_warm else None
    warm_steps = now - self.start - self.exp.chunk
    rate = warm_steps / (time.perf_counter() - self.t_warm) if self.t_warm and warm_steps > 0 else None
    return dict(self.segment or {}, began=self.began, start_step=self.start, end_step=now, steps=now - self.start,
                wall_s=wall, compile_and_first_chunk_s=first, control_steps_per_s_after_first_chunk=rate)

  def saving(self, fn, *args) -> None:  # a checkpoint handed to orbax, or waited for: timed as such
    t = time.perf_counter()
    try:
      fn(*args)
    except Exception as e:  # orbax's own error (in its threads) for what is one line: a full disk, say
      raise checkpoint.save_failed(self.out, e) from None
    self.phases["checkpoints_s"] = self.phases.get("checkpoints_s", 0.0) + time.perf_counter() - t

  def record(self, now: int) -> None:
    if sharding.is_writer():
      results.write_timing(self.out, self.timing(now))


def _gather(streams: list, ys, plan) -> None:
  """Appends this chunk's streams ``ys`` (per cohort, or None) to ``streams``, on the host."""
  for i, y in enumerate(ys):
    if y is not None:
      new = sharding.host(y, plan.cohorts[i].size)
      streams[i] = new if streams[i] is None else jax.tree.map(lambda a, b: np.concatenate([a, b], 1), streams[i], new)


def run(engine: program.Engine, state: program.State, out: pathlib.Path, start: int = 0, quiet: bool = False,
        segment: dict | None = None):
  """Advances every run from control step ``start`` to the experiment's end, saving a
  checkpoint every `checkpoint_every` steps and at the end; at each checkpoint and at the end
  the segment's timing (``segment`` and the wall time, steps and compilation so far) goes to
  DIR/timing.json. The time spent handing checkpoints to orbax and waiting for them is added to
  ``segment["phases_s"]["checkpoints_s"]``.

  Returns (state, streams per cohort or None, timing). Under `pimax.app.stopper.watch` (the command
  line), a SIGINT or SIGTERM after the first chunk ends the loop at the end of its chunk with a
  checkpoint of that step; otherwise Ctrl-C waits for a checkpoint being written. Either way
  it raises `Interrupted` naming the last finished checkpoint.
  """
  exp, plan = engine.plan.exp, engine.plan
  mngr = checkpoint.manager(out, exp.keep_checkpoints, exp.keep_period)
  bar = _Progress(exp, start, len(plan.runs), quiet or not sharding.is_writer())
  streams: list = [None] * len(plan.cohorts)
  clock, step, finished = _Clock(exp, out, start, segment), start, False
  try:
    while step < exp.steps:
      t_chunk = time.perf_counter()
      state, ys = engine.advance(state)
      jax.block_until_ready([st.t for st in state.runs])
      _gather(streams, ys, plan)
      step += exp.chunk
      first, now = clock.t_warm is None, time.perf_counter()
      t_warm = clock.t_warm = now if clock.t_warm is None else clock.t_warm
      signum = stop.disarm() if step == exp.steps else stop.requested()  # after the last, a signal is at once
      if step % exp.checkpoint_every == 0 or step == exp.steps or signum is not None:
        clock.saving(checkpoint.save, mngr, step, engine, state)
        clock.record(step)
      if signum is not None:
        clock.saving(mngr.wait_until_finished)
        raise Interrupted(pathlib.Path(out), step, signum)
      if step < exp.steps and jax.process_count() == 1:
        stop.arm(step, exp.chunk, None if first else now - t_chunk)  # the first includes compilation
      if first:
        bar.warm(step, t_warm - clock.t_start, len(plan.cohorts))
      else:
        bar.chunk(step, t_warm)
    clock.saving(mngr.wait_until_finished)
    finished = True
  except KeyboardInterrupt:
    clock.saving(mngr.wait_until_finished)
    have = checkpoint.steps(out)
    raise Interrupted(pathlib.Path(out), have[-1] if have else None) from None
  finally:
    stop.disarm()
    bar.close()
    try:
      mngr.close()
    except Exception as e:
      if finished:  # else the error in flight is the one to tell
        raise checkpoint.save_failed(out, e) from None
  return state, streams, clock.timing(step)
