"""Scaling of one experiment over device counts: wall time, throughput, agreement of results.

Runs `pimax run CONFIG` once per device count in a subprocess, with the visible devices limited
(CUDA_VISIBLE_DEVICES on GPUs; --cpu fakes N host devices with XLA_FLAGS), then compares every
run's summary row against the 1-device run. Writes results/bench/scaling_<tag>.json.

  python benchmarks/scaling.py sweeps/seeds.toml --devices 1,2,4 --cpu --set steps=2000 ...
  python benchmarks/scaling.py sweeps/seeds.toml --devices 1,2,8          # a GPU host
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

METRICS = ("intrinsic_pi_final", "recorded_pi", "recorded_pi_mm", "coverage_entropy_final", "windowed_coverage_mean")


def main():
  ap = argparse.ArgumentParser()
  ap.add_argument("config")
  ap.add_argument("--devices", default="1,2,4")
  ap.add_argument("--cpu", action="store_true", help="fake N CPU devices instead of selecting GPUs")
  ap.add_argument("--set", action="append", default=[])
  ap.add_argument("--tag", default=None)
  args = ap.parse_args()
  counts = [int(x) for x in args.devices.split(",")]
  rows, summaries = [], {}
  with tempfile.TemporaryDirectory() as tmp:
    for n in counts:
      env = dict(os.environ)
      if args.cpu:
        env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={n}"
        env["JAX_PLATFORMS"] = "cpu"
      else:
        env["CUDA_VISIBLE_DEVICES"] = ",".join(str(i) for i in range(n))
      out = pathlib.Path(tmp) / f"d{n}"
      cmd = [sys.executable, "-m", "pimax.cli", "run", args.config, "--out", str(out), "--quiet"]
      for s in args.set:
        cmd += ["--set", s]
      t0 = time.perf_counter()
      proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
      wall = time.perf_counter() - t0
      if proc.returncode:
        sys.exit(proc.stdout + proc.stderr)
      cfg = json.loads((out / "config.json").read_text())
      with open(out / "summary.csv") as f:
        summaries[n] = list(csv.DictReader(f))
      n_runs, steps = len(summaries[n]), cfg["experiment"]["steps"]
      rows.append(dict(devices=n, layout=cfg["layout"], wall_s=wall, runs=n_runs, steps=steps,
                       run_steps_per_s=n_runs * steps / wall))
      print(rows[-1], flush=True)
  base = summaries[counts[0]]
  for row in rows:
    other = summaries[row["devices"]]
    row["max_abs_diff_vs_first"] = max(abs(float(a[k]) - float(b[k])) for a, b in zip(base, other) for k in METRICS)
    row["bit_identical_to_first"] = all(a[k] == b[k] for a, b in zip(base, other) for k in METRICS)
    row["mean_over_runs"] = {k: sum(float(r[k]) for r in other) / len(other) for k in METRICS}
    row["efficiency_vs_first"] = row["run_steps_per_s"] / rows[0]["run_steps_per_s"] / (row["devices"] / rows[0]["devices"])
  print(f"\n{'devices':>8}{'wall s':>10}{'run-steps/s':>14}{'efficiency':>12}{'max |diff|':>12}  bit-identical")
  for r in rows:
    print(f"{r['devices']:>8}{r['wall_s']:>10.1f}{r['run_steps_per_s']:>14,.0f}{r['efficiency_vs_first']:>12.2f}"
          f"{r['max_abs_diff_vs_first']:>12.2e}  {r['bit_identical_to_first']}  "
          f"mean intrinsic PI {r['mean_over_runs']['intrinsic_pi_final']:.4f}")
  import jax
  tag = args.tag or ("cpu" if args.cpu else jax.devices()[0].device_kind.replace(" ", "_"))
  path = pathlib.Path("results/bench") / f"scaling_{tag}.json"
  path.parent.mkdir(parents=True, exist_ok=True)
  path.write_text(json.dumps(dict(config=args.config, sets=args.set, note="wall time includes start-up and compilation",
                                  rows=rows), indent=2))
  print(f"wrote {path}")


if __name__ == "__main__":
  main()
