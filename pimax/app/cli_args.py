"""The command line's arguments (`pimax --help`): one parser, a subcommand per action."""

from __future__ import annotations

import argparse
import pathlib

import pimax

DESCRIPTION = ("pimax: many robot chains (MuJoCo C threads or MJX) learning, with no task and no reward, to "
               "maximise the predictive information of their own sensors (Zahedi, Ay & Der 2010). See docs/method.md.")


class _Defaults(argparse.ArgumentDefaultsHelpFormatter):
  """Shows every option's default, unless its help already says it."""

  def _get_help_string(self, action):
    if "(default:" in (action.help or ""):
      return action.help
    return super()._get_help_string(action)


def build() -> argparse.ArgumentParser:
  fmt = _Defaults
  parser = argparse.ArgumentParser(prog="pimax", description=DESCRIPTION, formatter_class=fmt)
  parser.add_argument("--version", action="version", version=f"pimax {pimax.__version__}")
  sub = parser.add_subparsers(dest="cmd", required=True, metavar="COMMAND")
  sets = dict(action="append", default=[], metavar="KEY=VALUE",
              help="override a config value, the value parsed as TOML, e.g. --set seeds=8 --set "
                   "'learning.schedule=\"floored\"' (repeatable)")
  quiet = dict(action="store_true", help="no progress bar")
  threads = dict(type=int, default=None, metavar="N",
                 help="MuJoCo C threads for the mujoco simulator, in all (default: every core this process may use; "
                      "a wide experiment's CPU devices share them, and get no more devices than N); "
                      "results do not depend on it")
  _engine_commands(sub, fmt, sets, quiet, threads)
  _results_commands(sub, fmt)
  _derived_commands(sub, fmt)
  return parser


def _engine_commands(sub, fmt, sets: dict, quiet: dict, threads: dict) -> None:
  """run, resume, analyze: the commands that step the engine."""
  runp = sub.add_parser("run", help="run an experiment file", formatter_class=fmt,
                        epilog="Every config key, with its default and what it allows: docs/experiments.md, "
                               "'Experiment files' (the defaults live in pimax/config/schema.py).",
                        description="Run an experiment file (TOML, see configs/) into a results directory.")
  runp.add_argument("config", type=pathlib.Path, help="experiment file, e.g. configs/default.toml")
  runp.add_argument("--out", type=pathlib.Path, default=None, help="results directory (default: results/<name>)")
  runp.add_argument("--set", **sets)
  runp.add_argument("--from", dest="from_", default=None, metavar="DIR[@STEP]",
                    help="start every run from the learners, keys and physics of its match in a parent results "
                         "directory's checkpoint (default step: the latest)")
  runp.add_argument("--fresh-physics", action="store_true", help="with --from: copy only the learners and keys")
  runp.add_argument("--threads", **threads)
  runp.add_argument("--quiet", **quiet)

  res = sub.add_parser("resume", help="continue an experiment from its latest checkpoint", formatter_class=fmt)
  res.add_argument("dir", type=pathlib.Path, help="results directory of an interrupted run")
  res.add_argument("--set", **dict(sets, help="only to check: a resume with a changed config is refused"))
  res.add_argument("--threads", **threads)
  res.add_argument("--quiet", **quiet)

  ana = sub.add_parser("analyze", help="freeze the learned controllers of DIR and record a run of them",
                       formatter_class=fmt)
  ana.add_argument("dir", type=pathlib.Path, help="a finished results directory; writes DIR/analysis/")
  ana.add_argument("--steps", type=int, default=36_000, help="control steps of the analysis run")
  ana.add_argument("--threads", **threads)
  ana.add_argument("--quiet", **quiet)


def _results_commands(sub, fmt) -> None:
  """report, animate, slim, migrate: the commands that read (or make small) results."""
  rep = sub.add_parser("report", help="figures, a table and the tested findings of DIR", formatter_class=fmt)
  rep.add_argument("dir", type=pathlib.Path, help="a finished results directory")
  rep.add_argument("--incremental", type=pathlib.Path, default=None,
                   help="results of configs/incremental.toml, for finding 4")
  rep.add_argument("--upscaled", type=pathlib.Path, default=None,
                   help="results of an upscaling branch (bins 2b from b), compared with --scratch")
  rep.add_argument("--scratch", type=pathlib.Path, default=None,
                   help="the same configurations at 2b bins from scratch, for --upscaled")
  rep.add_argument("--with", dest="joined", type=pathlib.Path, action="append", default=[], metavar="OTHER",
                   help="a directory that ran other configurations of the same experiment apart (its chain "
                        "lengths on another machine, say): reported with DIR as one experiment; repeatable")
  rep.add_argument("--against", type=pathlib.Path, default=None, metavar="BASE",
                   help="another experiment (another rule or commit; a directory, or several joined with "
                        "--against-with): each configuration both hold compared by distribution over seeds")
  rep.add_argument("--against-with", dest="against_joined", type=pathlib.Path, action="append", default=[],
                   metavar="OTHER", help="a directory joined to --against as --with joins to DIR; repeatable")

  ani = sub.add_parser("animate", help="a GIF of learned chains seen from above (from DIR/analysis)",
                       formatter_class=fmt)
  ani.add_argument("dir", type=pathlib.Path, help="a results directory with an analysis run (`pimax analyze`)")
  ani.add_argument("--out", type=pathlib.Path, default=None,
                   help="the file written (default: DIR/figures/chains.gif, or chains.png with --still)")
  ani.add_argument("--seconds", type=float, default=30.0, help="simulated seconds shown")
  ani.add_argument("--frames", type=int, default=40,
                   help="frames of the GIF (with the defaults under 1 MB for six panels)")
  ani.add_argument("--fps", type=int, default=6, help="frames per second of the GIF")
  ani.add_argument("--still", type=float, default=None, metavar="T",
                   help="write one frame, at T simulated seconds, as a PNG instead of the GIF (default: the GIF)")

  slim = sub.add_parser("slim", help="keep only what DIR's figures and animation are drawn from (to commit or share)",
                        formatter_class=fmt)
  slim.add_argument("dir", type=pathlib.Path, help="a finished results directory (it can no longer be resumed)")
  slim.add_argument("--keep-runs", type=int, default=2, help="analysis runs kept per cohort")
  slim.add_argument("--keep-steps", type=int, default=6000, help="analysis steps kept per run")
  slim.add_argument("--trajectories", type=int, default=None, metavar="N",
                    help="keep each cohort's centre-robot paths of its first N runs only (default: all)")
  slim.add_argument("--summary-only", action="store_true", help="drop the cohort arrays too (tables, not figures)")
  slim.add_argument("--drop-model", action="store_true",
                    help="drop each controller's learned transition model (delta, the largest table; no figure "
                         "reads it)")

  mig = sub.add_parser("migrate", help="record in DIR's config.json what an earlier pimax left unsaid (once)",
                       formatter_class=fmt)
  mig.add_argument("dirs", type=pathlib.Path, nargs="+", metavar="DIR",
                   help="results directories (and their analysis runs)")



def _derived_commands(sub, fmt) -> None:
  """join, optimum, tabular: the commands that make new results from finished ones (or none)."""
  join = sub.add_parser("join", help="one results directory from parts that ran apart by seeds (and its report)",
                        formatter_class=fmt,
                        description="Join results directories that differ only in their seeds (a sweep split over "
                                    "hosts) into one, as one run of all the seeds writes it, and report it. "
                                    "Not `report --with`, which reports other configurations run apart.")
  join.add_argument("parts", type=pathlib.Path, nargs="+", metavar="PART", help="finished results directories")
  join.add_argument("--out", type=pathlib.Path, required=True, help="the joined results directory (new or empty)")

  opt = sub.add_parser("optimum", help="the attainable maximum of J on each controller's learned model",
                       formatter_class=fmt)
  opt.add_argument("paths", type=pathlib.Path, nargs="+", metavar="PATH",
                   help="a results directory with models, a checkpoint (DIR/checkpoints/STEP), or cohort_<i>.npz files "
                        "(with --like)")
  opt.add_argument("--like", type=pathlib.Path, default=None, metavar="DIR",
                   help="the results directory whose config.json describes the cohort files")
  opt.add_argument("--out", type=pathlib.Path, default=None,
                   help="where optimum.csv and the figures go (default: DIR/optimum)")
  opt.add_argument("--starts", type=int, default=64, help="random starts per controller")
  opt.add_argument("--eta", type=float, default=4.0,
                   help="the largest natural-gradient (replicator) step: each start's own is adaptive, halved "
                        "where it would lower J")
  opt.add_argument("--max-steps", type=int, default=100_000,
                   help="natural-gradient steps at most per start (a safety cap: converged_share says how many "
                        "converged)")
  opt.add_argument("--tol", type=float, default=1e-5,
                   help="a start has converged once its natural-gradient residual max|alpha (F - <alpha,F>)| is "
                        "below this")
  opt.add_argument("--quiet", action="store_true", help="no progress bar")

  tab = sub.add_parser("tabular", help="the rule in a tabular world: PI over time and a figure", formatter_class=fmt)
  tab.add_argument("--out", type=pathlib.Path, default=pathlib.Path("results/tabular"), help="results directory")
  tab.add_argument("--world", default="noisy_identity", help="identity, noisy_identity or lag")
  tab.add_argument("--n", type=int, default=3, help="states (= actions) of the world")
  tab.add_argument("--steps", type=int, default=100_000, help="updates per seed")
  tab.add_argument("--seeds", type=int, default=8, help="independent learners")
  tab.add_argument("--log-every", type=int, default=1000, help="updates between PI samples")
  tab.add_argument("--schedule", default="harmonic", help="learning-rate schedule")
  tab.add_argument("--noise", type=float, default=0.1, help="noisy_identity: probability of a wrong next state")
  tab.add_argument("--gain", type=float, default=0.5, help="lag: fraction of the way to the command per step")
  tab.add_argument("--eta-min", type=float, default=1e-3, help="floored schedules: eta never below this")
