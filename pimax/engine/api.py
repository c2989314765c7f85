"""The entry points: run an experiment, resume it, branch from a parent, analyse a result.

config -> plan (`engine.plan`) -> engine (`engine.program`) -> state (fresh, seeded from a
parent, or restored) -> loop (`engine.loop`) -> results (`pimax.results`).
"""

from __future__ import annotations

import math
import pathlib
import shutil
import sys
import time
from collections.abc import Callable, Sequence

import jax

import pimax
from pimax import config as cfg
from pimax import results
from pimax.engine import branch, checkpoint, finals, loop, program, sharding, simulator
from pimax.engine import meta as chain_meta
from pimax.engine import plan as plan_mod

# The end-of-run figure: (path, cohorts, per-cohort PI logs, log_every, control_dt, steps, branch step).
Figure = Callable[..., object]


class ResumeError(ValueError):
  pass


def make_plan(exp: cfg.Experiment) -> plan_mod.Plan:
  return plan_mod.make_plan(exp, devices=jax.device_count(), backend=jax.default_backend(),
                            processes=jax.process_count(), cpu_devices=jax.device_count("cpu"))


def config_record(plan: plan_mod.Plan, parent: dict | None, seg: dict) -> dict:
  """config.json: everything a results directory says about how it was made, written once
  (``seg``: the first timing segment's static part, for the simulator's one-line description)."""
  import platform

  import mujoco
  import numpy as np
  dev = jax.devices()[0]
  device = getattr(dev, "device_kind", dev.platform)
  layout = plan.layout()
  where = simulator.get(plan.simulator).describe_record(layout, seg, dict(device=device))
  return dict(schema_version=cfg.SCHEMA_VERSION, experiment=plan.exp.to_dict(),
              physics=chain_meta.physics_points(plan.exp), models=chain_meta.model_fingerprints(plan.exp),
              layout=layout, cohorts=plan.cohort_records(), estimators=dict(recorded_pi=finals.ESTIMATOR),
              simulator=dict(resolved=plan.simulator, why=plan.simulator_why, where=where), parent=parent,
              software=dict(pimax=pimax.__version__, jax=jax.__version__, mujoco=mujoco.__version__,
                            numpy=np.__version__, python=platform.python_version(), device=device))


def _finish(engine: program.Engine, state: program.State, streams: list, out: pathlib.Path, meta: dict,
            clock: _Phases | None = None, figure: Figure | None = None) -> list[dict]:
  """The results of the final state, and the end-of-run figure (``figure``, if given: the
  engine draws nothing itself), from the values in hand."""
  plan = engine.plan
  saved = [sv.runs(c.size) for c, sv in zip(plan.cohorts, sharding.host(engine.to_saveable(state)), strict=False)]
  finals = engine.finals(saved)
  cohorts = results.cohorts_of(plan.exp, meta)
  rows = results.write(out, plan.exp, cohorts, saved, finals, streams, seeded=results.read_seed(out),
                       writer=sharding.is_writer())
  if clock:
    clock.lap("results_s")
  if figure is not None and sharding.is_writer():
    figure(out / "intrinsic_pi.png", cohorts, [sv.pi_log for sv in saved], plan.exp.metrics.log_every,
           plan.cohorts[0].params.control_dt, plan.exp.steps, results.branch_step(meta))
  if clock:
    clock.lap("figure_s")
  return rows


def announce(plan: plan_mod.Plan, threads: int | None) -> str:
  """The run's first line: what runs where, before anything is compiled."""
  where = simulator.get(plan.simulator).describe(plan, threads)
  runs, cohorts = len(plan.runs), len(plan.cohorts)
  return (f"pimax: {plan.exp.name}: {runs} run{'s' * (runs != 1)} in {cohorts} cohort{'s' * (cohorts != 1)} "
          f"({', '.join(c.label for c in plan.cohorts)}), {plan.exp.steps:,} control steps each; "
          f"physics: {where} ({plan.simulator_why}); learning on {plan.devices} {plan.backend} device(s)")


def run(exp: cfg.Experiment, out: pathlib.Path, quiet: bool = False, threads: int | None = None, kind: str = "run",
        figure: Figure | None = None):
  """Runs ``exp`` into ``out`` (afresh, or from ``exp.init.parent``); ``figure`` draws the
  end-of-run figure (the command line passes `pimax.report.figures.intrinsic_pi`). Returns
  (plan, rows, timing)."""
  out = pathlib.Path(out)
  if checkpoint.steps(out):
    raise ResumeError(f"{out} already holds checkpoints: `pimax resume {out}` continues it, or choose another --out")
  clock = _Phases()
  plan = make_plan(exp)
  clock.lap("plan_s")
  if not quiet and sharding.is_writer():
    print(announce(plan, threads), file=sys.stderr, flush=True)
  engine = program.build(plan, threads=threads)
  seeded: dict = {}
  if exp.init.parent:
    saved, parent, seeded = branch.seed(engine)
    state = engine.from_saveable(saved)
  else:
    state, parent = engine.init(), None
  seg = segment(plan, kind, threads, clock.phases)
  meta = config_record(plan, parent, seg)
  if sharding.is_writer():
    results.write_config(out, meta)
    if seeded:
      results.write_seed(out, seeded)
  return plan, *_loop_and_finish(engine, state, out, 0, quiet, meta, clock, seg, figure)


class _Phases:
  """The wall time of a run's phases, for timing.json's ``phases_s``: imports (from pimax's
  first import), plan, build (worlds, programs' tracing, the fresh, seeded or restored state),
  run (the loop: compiling and the first chunk, the chunks, and the checkpoints, of which
  ``checkpoints_s`` is the loop's handing them to orbax and waiting), results (final arrays,
  recorded PI, files) and the end-of-run figure. Together they are the process's time after
  pimax was imported, but its exit."""

  def __init__(self):
    now = time.perf_counter()
    self.phases = dict(imports_s=now - pimax.IMPORTED_AT)
    self._t = now

  def lap(self, name: str) -> None:
    now = time.perf_counter()
    self.phases[name] = self.phases.get(name, 0.0) + now - self._t
    self._t = now


def _loop_and_finish(engine: program.Engine, state: program.State, out: pathlib.Path, start: int, quiet: bool,
                     meta: dict, clock: _Phases, seg: dict, figure: Figure | None) -> tuple[list[dict], dict]:
  """The loop from ``start``, then the results: (rows, timing), the segment's last timing
  record carrying every phase and rewritten into timing.json."""
  clock.lap("build_s")
  state, streams, timing = loop.run(engine, state, out, start, quiet, seg)
  clock.lap("run_s")
  if not quiet and sharding.is_writer():  # a few seconds more (the recorded PI's null compiles): say so
    print(f"{engine.plan.exp.name}: writing the results (final arrays, recorded PI and its null, files, figure)",
          file=sys.stderr, flush=True)
  rows = _finish(engine, state, streams, out, meta, clock, figure)
  timing = dict(timing, phases_s=dict(clock.phases))
  if sharding.is_writer():
    results.write_timing(out, timing)
  return rows, timing


def segment(plan: plan_mod.Plan, kind: str, threads: int | None, phases: dict | None = None) -> dict:
  """The static part of a timing record: what ran, on what (and ``phases``, the loop adds its
  checkpoints to it)."""
  import mujoco

  from pimax import machine
  dev = jax.devices()[0]
  return dict(kind=kind, simulator=plan.simulator, impl=plan.impl, backend=plan.backend, devices=plan.devices,
              threads=simulator.get(plan.simulator).threads(threads),
              runs=len(plan.runs), machine=machine.describe(getattr(dev, "device_kind", dev.platform)),
              versions=dict(jax=jax.__version__, mujoco=mujoco.__version__), phases_s=phases or {})


def resume(out: pathlib.Path, sets: Sequence[str] = (), quiet: bool = False, threads: int | None = None,
           figure: Figure | None = None):
  """Continues ``out`` from its latest finished checkpoint, bit-identical to an uninterrupted
  run on the same layout. Refuses another config, layout, simulator, physics or chain model."""
  out = pathlib.Path(out)
  exp, meta = results.read_config(out)
  if sets:
    changed = cfg.diff(exp.to_dict(), cfg.with_sets(exp, list(sets)).to_dict())
    if changed:
      raise ResumeError(f"refusing to resume {out} with a different config: " + "; ".join(changed))
  clock = _Phases()
  plan = make_plan(exp)
  clock.lap("plan_s")
  then = meta["layout"]
  if plan.simulator != then["simulator"]:
    raise ResumeError(f"refusing to resume {out}: it ran on the {then['simulator']} simulator and would continue on "
                      f"{plan.simulator} here ({plan.simulator_why}); a run continues on the simulator it began on")
  bound = simulator.get(plan.simulator).layout_bound(plan)
  if plan_mod.resume_key(plan.layout(), bound) != plan_mod.resume_key(then, bound):
    raise ResumeError(f"refusing to resume {out}: checkpoint layout {then} != this machine's "
                      f"{plan.layout()}")
  chain_meta.check_same_model(meta, exp, f"resume {out}")
  have = checkpoint.steps(out)
  if not have:
    raise ResumeError(f"{out}: no checkpoint yet, nothing to resume: rerunning the same `pimax run` command "
                      f"starts it again")
  if have[-1] >= exp.steps and (out / "summary.csv").is_file():
    raise ResumeError(f"{out}: already complete ({exp.steps:,} steps); `pimax report {out}` reports it")
  note = simulator.get(plan.simulator).resume_note(plan)
  if note and sharding.is_writer():
    print(note, file=sys.stderr)
  if not quiet and sharding.is_writer():
    print(announce(plan, threads), file=sys.stderr, flush=True)
  engine = program.build(plan, threads=threads)
  step, saved = checkpoint.restore(out, engine)
  state = engine.from_checkpoint(saved)
  return plan, *_loop_and_finish(engine, state, out, step, quiet, meta, clock,
                                 segment(plan, "resume", threads, clock.phases), figure)


def analysis_experiment(d: pathlib.Path, steps: int) -> cfg.Experiment:
  """DIR's experiment with learning frozen, every action, sensor value and robot position
  recorded, for ``steps`` more control steps from DIR's latest checkpoint."""
  exp, _ = results.read_config(d)
  data = exp.to_dict()
  chunk = math.gcd(steps, data["chunk"])
  m = data["metrics"]
  log_every = math.gcd(chunk, m["log_every"])
  data.update(name=data["name"] + "-analysis", steps=steps, chunk=chunk, checkpoint_every=steps, keep_period=0)
  data["learning"]["frozen"] = True
  m.update(streams=True, record_window=steps, log_every=log_every,
           coverage_window=math.gcd(steps, max(log_every, m["coverage_window"] // log_every * log_every)),
           traj_head=min(steps, m["traj_head"]), traj_tail=min(steps, m["traj_tail"]))
  data["init"] = dict(parent=str(d), combine_split=False, fresh_physics=False)
  return cfg.from_dict(data)


def analyze(d: pathlib.Path, steps: int = 36_000, quiet: bool = False, threads: int | None = None,
            figure: Figure | None = None):
  """The learned controllers of DIR frozen, run ``steps`` more control steps from where they
  were, recording every action, sensor value and robot position; results in DIR/analysis/."""
  d = pathlib.Path(d)
  exp = analysis_experiment(d, steps)
  out = d / "analysis"
  if out.exists():
    shutil.rmtree(out)
  return run(exp, out, quiet=quiet, threads=threads, kind="analysis", figure=figure)
