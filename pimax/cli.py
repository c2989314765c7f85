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

  args = parser.parse_args(argv)
  try:
    if args.cmd == "tabular":
      from pimax import tabular_job
      tabular_job.run(args.out, world=args.world, n=args.n, steps=args.steps, seeds=args.seeds,
                      log_every=args.log_every, schedule=args.schedule, noise=args.noise,
                      gain=args.gain, eta_min=args.eta_min)
  except ValueError as e:
    print(f"pimax: error: {e}", file=sys.stderr)
    return 2
  return 0


if __name__ == "__main__":
  sys.exit(main())
