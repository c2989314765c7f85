"""pimax: many robot chains (MuJoCo's C engine on CPU threads by default, MJX on an accelerator)
learning, with no task and no reward, to maximise the predictive information of their own sensors
(Zahedi, Ay & Der 2010). See docs/method.md."""

from __future__ import annotations

import errno
import json
import os
import pathlib
import sys
from typing import Any

from pimax.app.cli_args import build as _parser
from pimax.app.cli_results import RESULTS_COMMANDS, CliError, writing

EXIT_USAGE, EXIT_INTERRUPTED = 2, 130


def _prog() -> str:
  """The command for the hints pimax prints, as the user can type it: 'pimax' where the pimax
  on PATH is the one that ran (an activated environment, an installed tool) or for `python -m
  pimax.app.cli`; else the path that ran ('.venv/bin/pimax'). Every hint and message uses it."""
  import shutil
  here = pathlib.Path(sys.argv[0]) if sys.argv and sys.argv[0] else pathlib.Path("pimax")
  if here.name != "pimax" or not here.parent.name:
    return "pimax"
  on_path = shutil.which("pimax")
  if on_path and pathlib.Path(on_path).resolve() == here.resolve():
    return "pimax"
  try:
    return str(here.relative_to(pathlib.Path.cwd())) if here.is_absolute() else str(here)
  except ValueError:
    return str(here)


def main(argv=None) -> int:
  parser = _parser()
  args, extra = parser.parse_known_args(argv)
  args.argv = list(sys.argv[1:] if argv is None else argv)  # as typed, for what a command records
  if extra:  # unknown options are the subcommand's to name, with its own usage
    choices = next(a for a in parser._actions if a.dest == "cmd").choices
    assert isinstance(choices, dict)  # the subparsers action: {name: its parser}
    sub = choices[args.cmd]
    sub.error(f"unrecognized arguments: {' '.join(extra)}")
  # Figures are files: matplotlib draws without a display (the one place the backend is chosen;
  # as an environment default, so that it costs no import and a user's own choice stands).
  os.environ.setdefault("MPLBACKEND", "Agg")
  try:
    check_threads(getattr(args, "threads", None))
    return _dispatch(args)
  except KeyboardInterrupt:
    print("pimax: interrupted", file=sys.stderr)
    return EXIT_INTERRUPTED
  except ValueError as e:  # every error of ours: config, results, resume, checkpoints
    print(f"pimax: error: {e}", file=sys.stderr)
    return EXIT_USAGE
  except OSError as e:  # a full disk, a read-only mount, no permission: one line naming the path
    if e.errno not in _FILE_ERRORS:
      raise
    print(f"pimax: error: {file_error(e)}", file=sys.stderr)
    return EXIT_USAGE


_FILE_ERRORS = (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM)


def file_error(e: OSError) -> str:
  """One line for an OSError of the file system: the path, what went wrong, and for a full disk
  the free space where it was writing. The directory is left as its last finished checkpoint
  and atomically written files had it."""
  import shutil
  path = pathlib.Path(e.filename) if e.filename else None
  text = f"{path}: {e.strerror or e}" if path else str(e)
  if e.errno in (errno.ENOSPC, errno.EDQUOT) and path is not None:
    where = next((p for p in [path, *path.parents] if p.exists()), None)
    if where is not None:
      text += f" ({shutil.disk_usage(where).free:,} bytes free on its file system)"
    text += f"; free some space, then {_again(path)}"
  return text


def _again(path: pathlib.Path) -> str:
  """How to go on after a write failed at ``path``: resume the run it is in, if that run has a
  finished checkpoint; else run the same command again."""
  from pimax import results
  run = next((p for p in [path, *path.parents] if (p / "config.json").is_file()), None)
  have = results.checkpoint_steps(run) if run is not None else []
  if have:
    return f"`{_prog()} resume {run}` continues from step {have[-1]:,}"
  return "run the same command again"


def _dispatch(args) -> int:
  """The subcommand's handler (`_run`, `_resume`, ...): each imports only what it needs."""
  return _COMMANDS[args.cmd](args)  # argparse admits only the commands it was built with


def _figure():
  """The end-of-run figure the engine draws for the command line (`figures.intrinsic_pi`)."""
  from pimax.report import figures
  return figures.intrinsic_pi


def _run(args) -> int:
  from pimax import config
  exp = config.load(args.config, args.set)  # before JAX is imported: a bad file fails at once
  if args.from_:
    exp = config.with_values(exp, dict(init=dict(parent=args.from_,
                                                 fresh_physics=exp.init.fresh_physics or args.fresh_physics)))
  if exp.init.parent:
    from pimax import results
    parent, step = config.parse_parent(exp.init.parent)
    results.read_config(parent)
    have = results.checkpoint_steps(parent)
    if not have:
      raise CliError(f"--from {exp.init.parent}: {parent} holds no checkpoint to start from (a branch starts "
                     f"from a parent's checkpoint; `pimax slim` removes them)")
    if step is not None and step not in have:
      raise CliError(f"--from {exp.init.parent}: no checkpoint at step {step:,}; {parent} has "
                     f"{', '.join(f'{s:,}' for s in have) or 'none'}")
  out = args.out or pathlib.Path("results") / exp.name
  check_out(out, exp)
  config.check_memory(exp)
  if exp.checkpoint_every > exp.steps:
    print(f"pimax: one checkpoint, at the end (checkpoint_every={exp.checkpoint_every:,} is more than "
          f"steps={exp.steps:,})", file=sys.stderr)
  with writing(out, create=True):
    check_out(out, exp, locked=True)  # again, now that no other writer can change it
    _cpu_devices(exp, args.threads)
    return _engine(lambda api: api.run(exp, out, quiet=args.quiet, threads=args.threads, figure=_figure()), out,
                   exp.steps)


def _resume(args) -> int:
  from pimax import results
  exp, _ = results.read_config(args.dir)
  with writing(args.dir):
    _cpu_devices(exp, args.threads)
    return _engine(lambda api: api.resume(args.dir, args.set, quiet=args.quiet, threads=args.threads,
                                          figure=_figure()), args.dir, exp.steps, resume=True)


def _analyze(args) -> int:
  from pimax import results
  results.load(args.dir)  # finished?
  if args.steps < 1:
    raise CliError(f"--steps={args.steps}: must be >= 1")
  with writing(args.dir):
    _cpu_devices(results.read_config(args.dir)[0], args.threads)
    return _engine(lambda api: api.analyze(args.dir, args.steps, quiet=args.quiet, threads=args.threads,
                                           figure=_figure()),
                   args.dir / "analysis", args.steps)


_COMMANDS = {"run": _run, "resume": _resume, "analyze": _analyze, **RESULTS_COMMANDS}


def check_threads(threads: int | None) -> None:
  """--threads, before JAX is imported: 1 to the cores this process may use (more threads than
  cores only wait on each other; the results are the same at any count)."""
  if threads is None:
    return
  from pimax import machine
  cores = machine.usable_cores()
  if not 1 <= threads <= cores:
    raise CliError(f"--threads {threads}: allowed are 1 to {cores} (the cores this process may use; "
                   f"leave it out for all {cores})")


def _cpu_devices(exp, threads: int | None) -> None:
  """Before JAX is imported: an experiment on MuJoCo C gets `machine.cpu_devices` CPU devices
  for its learning (XLA_FLAGS), so that it uses more than one core. Its numbers are the same
  bits on any device count (fixed-shape blocks; a Batch per device, bitwise like a serial
  mj_step loop), and a resume may run on another. Left alone: a device count the user set in
  XLA_FLAGS, an experiment on MJX (whose numbers depend on the layout), and multi-host runs."""
  from pimax import machine
  from pimax.engine.plan import resolve_simulator
  if os.environ.get("PIMAX_DISTRIBUTED", "0") == "1" or "jax" in sys.modules:
    return
  if resolve_simulator(exp.simulator, "cpu", 0, exp.impl)[0] != "mujoco":
    return
  env, _ = machine.with_cpu_devices(dict(os.environ), machine.cpu_devices(len(exp.runs()),
                                                                          threads or machine.usable_cores()))
  os.environ.update(env)


def check_out(out: pathlib.Path, exp, locked: bool = False) -> None:
  """Refuses, before anything is built, an output path that is a file (or under one), or a
  non-empty directory that is not this experiment's unfinished results."""
  from pimax import config
  for p in [out, *out.parents]:
    if p.exists() and not p.is_dir():
      raise CliError(f"--out {out}: {p} is a file, not a directory")
  from pimax import results
  from pimax.results import lock
  if not out.is_dir() or lock.empty(out):
    return
  if not locked:
    lock.check_free(out)  # a directory being written: say by whom, before what it holds
  f = out / "config.json"
  if not f.is_file():
    raise CliError(f"--out {out}: not empty and not a results directory; choose another --out")
  try:
    theirs = json.loads(f.read_text()).get("experiment", {})
  except json.JSONDecodeError as e:
    raise CliError(f"--out {out}: holds an unreadable config.json; choose another --out") from e
  changed = config.diff(theirs, exp.to_dict())
  if changed:
    raise CliError(f"--out {out}: holds results of another experiment ({'; '.join(changed[:3])}"
                   f"{'; ...' if len(changed) > 3 else ''}); choose another --out")
  if (out / "summary.csv").is_file():
    raise CliError(f"--out {out}: holds this experiment's finished results; `{_prog()} report {out}` reports them, "
                   f"or choose another --out")
  if results.checkpoint_steps(out):  # an unfinished first save (a tmp directory) is no run: it starts again
    raise CliError(f"--out {out}: holds this experiment's unfinished run; `{_prog()} resume {out}` continues it, "
                   f"or choose another --out")


def _engine(call, out: pathlib.Path, steps: int | None = None, resume: bool = False) -> int:
  """Imports JAX and the engine, runs ``call(api)``, prints the run's table; SIGINT (Ctrl-C) or
  SIGTERM, in any phase, ends it with exit code 130 or 143 and the step that is safe
  (`pimax.app.stopper`: at the end of the chunk once the run is under way)."""
  import logging

  from pimax.app import stopper
  # orbax logs each failure of its threads with a traceback (absl); pimax says what failed in one
  # line (`checkpoint.save_failed`) and what is saved.
  logging.getLogger("absl").setLevel(logging.CRITICAL)
  stopper.watch(out, steps, resume, _prog())
  _maybe_distributed()
  from pimax.engine import api, checkpoint, loop
  try:
    plan, rows, timing = call(api)
  except checkpoint.SaveFailed as e:  # orbax's threads may still hold the failed save: leave at once
    print(f"pimax: error: {e}", file=sys.stderr, flush=True)
    sys.stdout.flush()
    os._exit(EXIT_USAGE)
  except loop.Interrupted as e:
    print(stopper.message(e.out, steps, resume, _prog(), e.signum), file=sys.stderr)
    return stopper.exit_code(e.signum)
  _table(plan, rows, timing, out)
  return 0


def _maybe_distributed():
  """Multi-host: PIMAX_DISTRIBUTED=1 calls jax.distributed.initialize() with the coordinator
  address, process count and id from JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES and
  JAX_PROCESS_ID where set, else as JAX detects them from the cluster (SLURM, Open MPI)."""
  if os.environ.get("PIMAX_DISTRIBUTED", "0") != "1":
    return
  import jax
  kw: dict[str, Any] = {}
  if "JAX_COORDINATOR_ADDRESS" in os.environ:
    kw["coordinator_address"] = os.environ["JAX_COORDINATOR_ADDRESS"]
  for env, key in (("JAX_NUM_PROCESSES", "num_processes"), ("JAX_PROCESS_ID", "process_id")):
    if env in os.environ:
      kw[key] = int(os.environ[env])
  jax.distributed.initialize(**kw)


def _table(plan, rows, timing, out: pathlib.Path) -> None:
  import jax
  import numpy as np
  if jax.process_index() != 0:
    return
  from pimax.report import stats
  exp = plan.exp
  print(f"\n{exp.name}: {len(rows)} runs, {exp.steps:,} control steps each, in {timing['wall_s']:.1f} s -> {out}")
  print("config: robots-controllers, e.g. 1-2 = one robot, a controller per wheel (split); 1-1 = one "
        "controller for both wheels (combined); /b8 = 8 bins (4 unless shown)")
  head = (f"{'config':<9}{'runs':>5}  {'intrinsic PI':>15}  {'of bound':>8}  {'recorded PI (MM)':>16}  "
          f"{'null':>6}  {'win. coverage':>13}")
  print(head)
  for c in plan.cohorts:
    rs = [r for r in rows if r["cohort"] == c.index]
    col = lambda k, rs=rs: np.array([float(r[k]) for r in rs], float)
    pi, mm, null, wc = (
      col("intrinsic_pi_final"),
      col("recorded_pi_mm"),
      col("recorded_pi_mm_null"),
      col("windowed_coverage_mean"),
    )
    print(f"{c.label:<9}{len(rs):>5}  {stats.mean_sd(pi):>15}  {np.nanmean(pi) / rs[0]['intrinsic_pi_bound']:>8.0%}  "
          f"{stats.mean_sd(mm):>16}  {np.nanmean(null):>6.2f}  {stats.mean_sd(wc):>13}")
  print("bits; ± is the standard deviation over seeds (ddof 1, as in report.md); 'of bound' is the mean "
        "final intrinsic PI over its bound log2 S; null: the same Miller–Madow estimate with the pairing of "
        "X_t and X_t+1 broken (its bias)")
  failed = [r for r in rows if r["status"] == "failed"]
  if failed:
    print(f"{len(failed)} run(s) FAILED (NaN or physics blow-up in their world), frozen there: " + "; ".join(
        f"run {r['run']} ({r['label']}, seed {r['seed']}) at step {r['failed_at']}" for r in failed))
  print(f"wrote {out}/summary.csv, cohort_*.npz, intrinsic_pi.png, config.json, timing.json, checkpoints/")
  report_dir = out.parent if plan.exp.learning.frozen and out.name == "analysis" else out
  if report_dir == out:
    print(f"next: {_prog()} analyze {out}, then {_prog()} report {out} (the report draws the analysis run)")
  else:
    print(f"next: {_prog()} report {report_dir}")


if __name__ == "__main__":
  sys.exit(main())
