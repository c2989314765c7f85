"""The commands that read results or make new ones from finished ones: report, animate, slim,
migrate, join, optimum, tabular; and what every command shares (`CliError`, one writer per
directory). The engine's commands (run, resume, analyze) are in `pimax.app.cli`."""

from __future__ import annotations

import os
import pathlib
import shlex


class CliError(ValueError):
  pass


def _first_process() -> bool:
  """Whether this is the first (or only) process: under PIMAX_DISTRIBUTED, as the launcher
  numbers it (JAX_PROCESS_ID, SLURM_PROCID or Open MPI's rank), before JAX starts."""
  if os.environ.get("PIMAX_DISTRIBUTED", "0") != "1":
    return True
  for var in ("JAX_PROCESS_ID", "SLURM_PROCID", "OMPI_COMM_WORLD_RANK"):
    if var in os.environ:
      return os.environ[var] == "0"
  return True


def writing(d: pathlib.Path, create: bool = False):
  """The lock of one writer per directory (`results.lock`) for the block; a directory that does
  not exist is an error unless ``create``. Only the first process of a multi-process run takes it."""
  from pimax import results
  from pimax.results import lock
  d = pathlib.Path(d)
  if not create and not d.is_dir():
    raise results.NotResults(f"{d}: no such directory, not a results directory")
  return lock.hold(d, take=_first_process())


def _report(args) -> int:
  from pimax.report import report
  if args.against_joined and args.against is None:
    raise CliError("--against-with needs --against BASE")
  out = report.report(args.dir, args.incremental, args.upscaled, args.scratch, tuple(args.joined),
                      against=(args.against, *args.against_joined) if args.against else ())
  for f in out["findings"]:
    print(f"{'HELD    ' if f['held'] else 'NOT HELD'}  {f['finding']}  ({f['summary']})")
  for g in out["geometry"]:
    print(
      f"{'HELD    ' if g['held_holm'] else 'NOT HELD'}  {g['finding']}  (p {g['p_value']:.2g}, Holm {g['p_holm']:.2g})"
    )
  differ = [r for r in out["against"] if r["p_holm"] is not None and r["p_holm"] < 0.05]
  if out["against"]:
    print(f"against {args.against}: {len(out['against'])} comparisons, {len(differ)} differ under Holm"
          + "".join(f"; {r['label']} {r['metric']} {r['text']} vs {r['text_base']}" for r in differ))
  print(f"wrote {args.dir}/report.md, findings.json, figures/ ({len(out['figures'])} figures)")
  return 0


def _animate(args) -> int:
  from pimax.report import animate
  path = animate.animate(args.dir, args.out, seconds=args.seconds, fps=args.fps, frames=args.frames, still=args.still,
                         progress=True)
  print(f"wrote {path}")
  return 0


def _slim(args) -> int:
  from pimax import results
  results.read_config(args.dir)
  with writing(args.dir):
    info = results.slim(args.dir, args.keep_runs, args.keep_steps, args.trajectories, args.summary_only,
                        model=not args.drop_model)
  print(f"{args.dir}: removed {', '.join(info['removed']) or 'nothing'}; trimmed {len(info['trimmed'])} "
        f"file(s) (slim.json says what)")
  return 0


def _join(args) -> int:
  from pimax.results import lock, union
  out = args.out
  if out.is_file() or (out.is_dir() and not lock.empty(out)):
    raise CliError(f"--out {out}: not an empty directory; the join goes into a new one")
  parts = union.load_parts(args.parts, out)
  union.check_parts(parts)  # refused before --out is made
  with writing(out, create=True):
    res = union.join_seeds(parts, out)
    from pimax.report import figures, report
    figures.intrinsic_pi(out / "intrinsic_pi.png", [c.spec for c in res.cohorts],
                         [c.arrays()["intrinsic_pi"] for c in res.cohorts], res.exp.metrics.log_every, res.control_dt,
                         res.exp.steps, res.branch_step)
    made = report.report(out)
  seeds = ", ".join(f"{p['dir']} ({len(p['seeds'])})" for p in res.meta["joined"])
  print(f"joined {len(res.rows)} runs from {seeds} -> {out}: summary.csv, cohort_*.npz, config.json, timing.json"
        f"{', analysis/' if (out / 'analysis').is_dir() else ''}, report.md ({len(made['figures'])} figures)")
  return 0


def _migrate(args) -> int:
  from pimax.app import migrate
  for d in args.dirs:
    with writing(d):
      done = migrate.migrate(d)
    for f, lacks in done:
      print(f"{f}: recorded {', '.join(lacks)}")
    if not done:
      print(f"{d}: already current")
  return 0


def _at_least(*checks: tuple) -> None:
  """(option, value, lowest allowed) each: the first value below its bound is a one-line error."""
  for name, value, low in checks:
    if value < low:
      raise CliError(f"{name} {value}: must be an integer >= {low}")


def _optimum(args) -> int:
  _at_least(("--starts", args.starts, 1), ("--max-steps", args.max_steps, 1))
  if args.tol <= 0:
    raise CliError(f"--tol {args.tol}: must be > 0")
  if args.eta <= 0:
    raise CliError(f"--eta {args.eta}: must be > 0")
  from pimax.app import optimum
  out = optimum.run(args.paths, args.out, args.like, quiet=args.quiet, starts=args.starts, max_steps=args.max_steps,
                    tol=args.tol, eta=args.eta, command=" ".join(["pimax", *map(shlex.quote, map(str, args.argv))]))
  print(f"wrote {out}/optimum.csv, optimum.json, optimum_starts.npz and figures")
  return 0


def _tabular(args) -> int:
  _at_least(("--n", args.n, 2), ("--steps", args.steps, 1), ("--seeds", args.seeds, 1),
            ("--log-every", args.log_every, 1))
  from pimax.tabular import job
  job.run(args.out, world=args.world, n=args.n, steps=args.steps, seeds=args.seeds, log_every=args.log_every,
          schedule=args.schedule, noise=args.noise, gain=args.gain, eta_min=args.eta_min)
  return 0


RESULTS_COMMANDS = {
  "report": _report,
  "animate": _animate,
  "slim": _slim,
  "migrate": _migrate,
  "join": _join,
  "optimum": _optimum,
  "tabular": _tabular,
}
