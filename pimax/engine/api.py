"""The entry points: run an experiment, resume it, branch from a parent, analyse a result.

config -> plan (`engine.plan`) -> engine (`engine.program`) -> state (fresh, seeded from a
parent, or restored) -> loop (`engine.loop`) -> results (`pimax.results`).
"""

from __future__ import annotations

import math
import pathlib
import shutil
import sys

import jax

from pimax import config as cfg, results
from pimax.engine import branch, checkpoint, loop, plan as plan_mod, program, sharding


class ResumeError(ValueError):
  pass


def make_plan(exp: cfg.Experiment) -> plan_mod.Plan:
  return plan_mod.make_plan(exp, devices=jax.device_count(), backend=jax.default_backend(),
                            processes=jax.process_count())


def _finish(engine: program.Engine, state: program.State, streams: list, out: pathlib.Path) -> list[dict]:
  saved = program.host_saveable(engine, state)
  finals = [sharding.host(f, c.size) for f, c in zip(engine.finals(state), engine.plan.cohorts)]
  return results.write(out, engine.plan, saved, finals, streams)


def run(exp: cfg.Experiment, out: pathlib.Path, quiet: bool = False):
  """Runs ``exp`` into ``out`` (afresh, or from ``exp.init.parent``). Returns (plan, rows, timing)."""
  out = pathlib.Path(out)
  if checkpoint.steps(out):
    raise ResumeError(f"{out} already holds checkpoints: `pimax resume {out}` continues it, or choose another --out")
  plan = make_plan(exp)
  engine = program.build(plan)
  if exp.init.parent:
    saved, parent = branch.seed(engine, out)
    state = engine.from_saveable(saved)
  else:
    state, parent = engine.init(), None
  if sharding.is_writer():
    results.write_config(out, plan, parent)
  state, streams, timing = loop.run(engine, state, out, 0, quiet)
  return plan, _finish(engine, state, streams, out), timing


def resume(out: pathlib.Path, sets: list[str] = (), quiet: bool = False):
  """Continues ``out`` from its latest finished checkpoint, bit-identical to an uninterrupted
  run on the same layout. Refuses another config, layout, physics or chain model."""
  out = pathlib.Path(out)
  exp, meta = results.read_config(out)
  if sets:
    changed = cfg.diff(exp.to_dict(), cfg.with_sets(exp, list(sets)).to_dict())
    if changed:
      raise ResumeError(f"refusing to resume {out} with a different config: " + "; ".join(changed))
  plan = make_plan(exp)
  if plan.layout() != meta["layout"]:
    raise ResumeError(f"refusing to resume {out}: checkpoint layout {meta['layout']} != this machine's "
                      f"{plan.layout()}")
  results.check_same_model(meta, plan, f"resume {out}")
  have = checkpoint.steps(out)
  if not have:
    raise ResumeError(f"{out}: no checkpoint yet, nothing to resume: rerunning the same `pimax run` command "
                      f"starts it again")
  if have[-1] >= exp.steps and (out / "summary.csv").is_file():
    raise ResumeError(f"{out}: already complete ({exp.steps:,} steps); `pimax report {out}` reports it")
  if plan.impl == "warp" and plan.backend != "cpu" and sharding.is_writer():
    print(resume_note(exp), file=sys.stderr)
  engine = program.build(plan)
  step, saved = checkpoint.restore(out, engine)
  state = engine.from_saveable(saved)
  state, streams, timing = loop.run(engine, state, out, step, quiet)
  return plan, _finish(engine, state, streams, out), timing


def resume_note(exp: cfg.Experiment) -> str:
  """What a resume of an MJX-Warp run on a GPU promises (measured: benchmarks/NOTES.md)."""
  if exp.warp_deterministic:
    return ("pimax: note: warp_deterministic = true: this resume continues bit for bit as an uninterrupted "
            "run would (Warp's run-to-run deterministic atomics, on the same GPU model)")
  return ("pimax: note: warp_deterministic = false (the default): on a GPU MJX-Warp's atomics make runs of "
          "several robots differ bit for bit from the first steps, so this resume continues the same experiment "
          "(same config, seeds, state) but not bit for bit as an uninterrupted run would; set "
          "warp_deterministic = true for bitwise reruns and resumes (about 9x slower per step)")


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


def analyze(d: pathlib.Path, steps: int = 36_000, quiet: bool = False):
  """The learned controllers of DIR frozen, run ``steps`` more control steps from where they
  were, recording every action, sensor value and robot position; results in DIR/analysis/."""
  d = pathlib.Path(d)
  exp = analysis_experiment(d, steps)
  out = d / "analysis"
  if out.exists():
    shutil.rmtree(out)
  return run(exp, out, quiet=quiet)
