"""The `pimax` command line."""

from __future__ import annotations

import argparse
import pathlib
import sys


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(prog="pimax", description=__doc__)
  sub = parser.add_subparsers(dest="cmd", required=True)

  tab = sub.add_parser("tabular", help="the rule in a tabular world: PI over time and a figure")
  tab.add_argument("--out", type=pathlib.Path, default=pathlib.Path("results/tabular"))
  tab.add_argument("--world", default="noisy_identity")
  tab.add_argument("--n", type=int, default=3)
  tab.add_argument("--steps", type=int, default=100_000)
  tab.add_argument("--seeds", type=int, default=8)
  tab.add_argument("--log-every", type=int, default=1000)
  tab.add_argument("--schedule", default="harmonic")
  tab.add_argument("--noise", type=float, default=0.1)
  tab.add_argument("--gain", type=float, default=0.5)
  tab.add_argument("--eta-min", type=float, default=1e-3)

  runp = sub.add_parser("run", help="run an experiment file")
  runp.add_argument("config", type=pathlib.Path)
  runp.add_argument("--out", type=pathlib.Path, default=None, help="results directory (default results/<name>)")
  runp.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a config value, the value parsed as TOML (repeatable)")
  runp.add_argument("--from", dest="from_", default=None, metavar="DIR[@STEP]",
                    help="start from the learner (and physics) state of a parent experiment's checkpoint")
  runp.add_argument("--fresh-physics", action="store_true",
                    help="with --from: copy only the learners, start the physics afresh")
  runp.add_argument("--quiet", action="store_true")

  res = sub.add_parser("resume", help="continue an experiment from its latest checkpoint")
  res.add_argument("dir", type=pathlib.Path)
  res.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="only to check: a resume with a changed config is refused")
  res.add_argument("--quiet", action="store_true")

  ana = sub.add_parser("analyze", help="freeze the learned controllers of DIR and record a run of them")
  ana.add_argument("dir", type=pathlib.Path)
  ana.add_argument("--steps", type=int, default=36_000)
  ana.add_argument("--quiet", action="store_true")

  rep = sub.add_parser("report", help="figures, table and tested findings of DIR")
  rep.add_argument("dir", type=pathlib.Path)
  rep.add_argument("--incremental", type=pathlib.Path, default=None,
                   help="results of configs/incremental.toml, for finding 4")

  args = parser.parse_args(argv)
  _maybe_distributed()
  try:
    if args.cmd == "report":
      from pimax.report import report
      out = report.report(args.dir, args.incremental)
      for f in out["findings"]:
        print(f"{'HELD    ' if f['held'] else 'NOT HELD'}  {f['finding']}  (statistic {f['statistic']:.4g}, "
              f"p {f['p_value']:.3g})")
      print(f"wrote {args.dir}/report.md, findings.json, figures/ ({len(out['figures'])} figures)")
    elif args.cmd in ("run", "resume", "analyze"):
      from pimax import config
      from pimax.engine import runner
      if args.cmd == "analyze":
        e, states, (rows, n_failed) = runner.analyze(args.dir, args.steps, quiet=args.quiet)
      elif args.cmd == "run":
        exp = config.load(args.config, args.set)
        out = args.out or pathlib.Path("results") / exp.name
        e, states, (rows, n_failed) = runner.run(exp, out, args.from_, args.fresh_physics, quiet=args.quiet)
      else:
        e, states, (rows, n_failed) = runner.resume(args.dir, args.set, quiet=args.quiet)
      _report(e, rows, n_failed)
    elif args.cmd == "tabular":
      from pimax import tabular_job
      tabular_job.run(args.out, world=args.world, n=args.n, steps=args.steps, seeds=args.seeds,
                      log_every=args.log_every, schedule=args.schedule, noise=args.noise,
                      gain=args.gain, eta_min=args.eta_min)
  except (ValueError, FileNotFoundError) as e:
    print(f"pimax: error: {e}", file=sys.stderr)
    return 2
  return 0


def _maybe_distributed():
  """Multi-host: PIMAX_DISTRIBUTED=1 calls jax.distributed.initialize() with the coordinator
  address, process count and id from JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES and
  JAX_PROCESS_ID where set, else as JAX detects them from the cluster (SLURM, Open MPI)."""
  import os
  if os.environ.get("PIMAX_DISTRIBUTED", "0") != "1":
    return
  import jax
  kw = {}
  if "JAX_COORDINATOR_ADDRESS" in os.environ:
    kw["coordinator_address"] = os.environ["JAX_COORDINATOR_ADDRESS"]
  for env, key in (("JAX_NUM_PROCESSES", "num_processes"), ("JAX_PROCESS_ID", "process_id")):
    if env in os.environ:
      kw[key] = int(os.environ[env])
  jax.distributed.initialize(**kw)


def _report(e, rows, n_failed):
  import jax
  if jax.process_index() != 0:
    return
  import numpy as np
  print(f"\n{e.exp.name}: {len(rows)} runs in {e.timing['wall_s']:.1f} s -> {e.out}")
  print(f"{'config':<10}{'runs':>5}{'intrinsic PI':>16}{'bound':>7}{'recorded PI (MM)':>18}{'win. coverage':>15}")
  labels = list(dict.fromkeys(r["label"] for r in rows))
  for lab in labels:
    rs = [r for r in rows if r["label"] == lab]
    f = lambda k: np.array([r[k] for r in rs], float)
    pi, mm, wc = f("intrinsic_pi_final"), f("recorded_pi_mm"), f("windowed_coverage_mean")
    print(f"{lab:<10}{len(rs):>5}{np.nanmean(pi):>9.3f} ± {np.nanstd(pi):<5.3f}{rs[0]['intrinsic_pi_bound']:>7.2f}"
          f"{np.nanmean(mm):>11.3f} ± {np.nanstd(mm):<5.3f}{np.nanmean(wc):>10.3f}")
  if n_failed:
    failed = [f"run {r['run']} ({r['label']}, seed {r['seed']}) at step {r['failed_at']}" for r in rows
              if r["status"] == "failed"]
    print(f"{n_failed} run(s) FAILED (NaN or physics blow-up), frozen there: " + "; ".join(failed))
  print(f"wrote {e.out}/summary.csv, cohort_*.npz, intrinsic_pi.png, config.json, checkpoints/")


if __name__ == "__main__":
  sys.exit(main())
