"""Is a run bitwise reproducible here? The same config twice, and a run killed with SIGKILL and
resumed, compared array by array (summary, every cohort array, the final checkpoint); or any
two results directories of the same experiment (--compare A B: before and after a change, two
machines, two thread counts).

Not a test (tests/ check the same on CPU for both simulators). For each array that differs it
gives the largest relative difference and, for the time series (intrinsic PI, coverage
entropy), the first logged control step where the two differ. One new JSON per call
(results/bench/determinism_<card>.json), with the command, commit, machine and versions:

  python -m benchmarks.determinism                            # the six configurations, simulator auto
  python -m benchmarks.determinism --set 'simulator="mjx"' --set warp_deterministic=true
  python -m benchmarks.determinism --compare results/a results/b
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np

from benchmarks import common

SMALL = ["robots=[1, 3, 5]", 'control=["split", "combined"]', "seeds=4", "steps=1500", "chunk=100",
         "checkpoint_every=500", "keep_period=0", "metrics.record_window=1000", "metrics.traj_tail=500",
         "metrics.null_shifts=4"]
SERIES = ("intrinsic_pi", "coverage_entropy", "windowed_coverage")


def _diff(a: np.ndarray, b: np.ndarray) -> dict | None:
  if a.shape != b.shape:
    return dict(shape=[list(a.shape), list(b.shape)])
  if np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"):
    return None
  out = {}
  if a.dtype.kind in "fc":
    with np.errstate(invalid="ignore", divide="ignore"):
      rel = np.abs(a.astype(float) - b) / np.maximum(np.abs(a.astype(float)), 1e-30)
    out["max_relative_difference"] = float(np.nanmax(rel)) if np.isfinite(rel).any() else None
    out["nan_where_the_other_is_not"] = int(np.sum(np.isnan(a) != np.isnan(b)))
  else:
    out["elements_differing"] = int(np.sum(a != b))
  return out


def compare(a: pathlib.Path, b: pathlib.Path) -> dict:
  """Which files and arrays differ between two results directories, bit for bit, how much,
  and from which logged step on."""
  from pimax.engine import checkpoint
  diffs = {}
  if (a / "summary.csv").read_text() != (b / "summary.csv").read_text():
    diffs["summary.csv"] = dict(differs=True)
  first = None
  for f in sorted(a.glob("cohort_*.npz")):
    with np.load(f) as za, np.load(b / f.name) as zb:
      log_step = za["log_step"]
      for k in za.files:
        d = _diff(za[k], zb[k]) if k in zb.files else dict(missing_in_second=True)
        if d is None:
          continue
        if k in SERIES and za[k].shape == zb[k].shape:
          steps = np.nonzero(np.any(~np.isclose(za[k], zb[k], rtol=0, atol=0, equal_nan=True),
                                    axis=tuple(i for i in range(za[k].ndim) if i != 1)))[0]
          if len(steps):
            at = int(log_step[steps[0]] if k != "windowed_coverage" else
                     (steps[0] + 1) * (log_step[-1] // za[k].shape[1]))
            d["first_differing_step"] = at
            first = at if first is None else min(first, at)
        diffs[f"{f.name}:{k}"] = d
  both = sorted(set(checkpoint.steps(a)) & set(checkpoint.steps(b)))
  if both:
    import jax
    ca, cb = checkpoint.restore_host(a, both[-1])[1], checkpoint.restore_host(b, both[-1])[1]
    for i, (x, y) in enumerate(zip(ca, cb, strict=False)):
      for (path, u), (_, v) in zip(
        jax.tree_util.tree_leaves_with_path(x), jax.tree_util.tree_leaves_with_path(y), strict=False
      ):
        d = _diff(np.asarray(u), np.asarray(v))
        if d is not None:
          diffs[f"checkpoint {both[-1]} cohort_{i}{jax.tree_util.keystr(path)}"] = d
  return dict(bitwise=not diffs, first_differing_logged_step=first, differing=dict(list(diffs.items())[:60]))


def _run(args, env):
  return subprocess.Popen([sys.executable, "-m", "pimax.app.cli", *args], cwd=common.ROOT, env=env,
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def main():
  ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("--config", default="configs/paper.toml")
  ap.add_argument("--set", action="append", default=[], help="more overrides")
  ap.add_argument("--compare", nargs=2, type=pathlib.Path, default=None, metavar=("A", "B"),
                  help="only compare two results directories")
  ap.add_argument("--out", type=pathlib.Path, default=None)
  args = ap.parse_args()
  out = dict(common.provenance())
  if args.compare:
    out.update(compared=[str(p) for p in args.compare], **compare(*args.compare))
  else:
    sets = [f"--set={s}" for s in SMALL + args.set]
    env = dict(os.environ)
    env.setdefault("JAX_COMPILATION_CACHE_DIR", tempfile.mkdtemp(prefix="pimax-jax-cache-"))
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
      tmp = pathlib.Path(tmp)
      for name in ("first", "second"):
        proc = _run(["run", args.config, "--out", str(tmp / name), "--quiet", *sets], env)
        log = proc.communicate()[0]
        if proc.returncode:
          sys.exit(log)
      killed = tmp / "killed"
      proc = _run(["run", args.config, "--out", str(killed), "--quiet", *sets], env)
      while not (killed / "checkpoints" / "500").is_dir():
        if proc.poll() is not None:
          sys.exit(proc.stdout.read())
        time.sleep(0.02)
      os.kill(proc.pid, signal.SIGKILL)
      proc.wait()
      finished_before_kill = (killed / "summary.csv").exists()
      res = _run(["resume", str(killed), "--quiet"], env)
      log = res.communicate()[0]
      if res.returncode:
        sys.exit(log)
      layout = json.loads((tmp / "first" / "config.json").read_text())["layout"]
      out.update(layout=layout, experiment=f"{args.config} with " + " ".join(SMALL + args.set),
                 run_to_run=compare(tmp / "first", tmp / "second"), resume=compare(tmp / "first", killed),
                 killed_after_step=500, killed_run_had_finished=finished_before_kill, wall_s=time.perf_counter() - t0)
    out["run_to_run_bitwise"] = out["run_to_run"]["bitwise"]
    out["resume_bitwise"] = out["resume"]["bitwise"]
  path = common.write(
    args.out or common.ROOT / "results" / "bench" / f"determinism_{common.card().replace(' ', '_')}.json", out
  )
  print(json.dumps({k: out[k] for k in out if k.endswith("bitwise") or k == "first_differing_logged_step"}))
  print(f"wrote {path}")


if __name__ == "__main__":
  main()
