"""Is a run bitwise reproducible on this device? The same config twice, and a run killed with
SIGKILL and resumed, compared array by array (summary, every cohort array, the final
checkpoint). MJX-Warp fills contact slots with atomic counters, so on a GPU this is a
question, not a given.

Not a test (tests/test_engine.py checks the same on CPU). Writes
results/bench/gpu_determinism_<card>.json (or determinism_<card>.json off a GPU):

  python benchmarks/determinism.py                 # impl "auto": warp on a GPU
  python benchmarks/determinism.py --impl jax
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

ROOT = pathlib.Path(__file__).resolve().parents[1]
SMALL = ["robots=[1, 3, 5]", 'control=["split", "combined"]', "seeds=4", "steps=1500", "chunk=100",
         "checkpoint_every=500", "metrics.record_window=1000", "metrics.traj_tail=500", "metrics.null_shifts=4"]


def _run(args, env):
  return subprocess.Popen([sys.executable, "-m", "pimax.cli", *args], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True)


def compare(a: pathlib.Path, b: pathlib.Path) -> dict:
  """Which files and arrays differ between two results directories (bit for bit)."""
  from pimax.engine import checkpoint
  diffs = []
  if (a / "summary.csv").read_text() != (b / "summary.csv").read_text():
    diffs.append("summary.csv")
  for f in sorted(a.glob("cohort_*.npz")):
    with np.load(f) as za, np.load(b / f.name) as zb:
      diffs += [f"{f.name}:{k}" for k in za.files if not np.array_equal(za[k], zb[k], equal_nan=True)]
  step = checkpoint.steps(a)[-1]
  ca, cb = checkpoint.restore_host(a, step)[1], checkpoint.restore_host(b, step)[1]
  import jax
  for i, (x, y) in enumerate(zip(ca, cb)):
    for (path, u), (_, v) in zip(jax.tree_util.tree_leaves_with_path(x), jax.tree_util.tree_leaves_with_path(y)):
      if not np.array_equal(u, v, equal_nan=True):
        diffs.append(f"checkpoint {step} cohort_{i}{jax.tree_util.keystr(path)}")
  return dict(bitwise=not diffs, differing=diffs[:50])


def main():
  ap = argparse.ArgumentParser()
  ap.add_argument("--impl", default="auto")
  ap.add_argument("--config", default="configs/paper.toml")
  ap.add_argument("--set", action="append", default=[], help="more overrides (a smaller check on CPU)")
  ap.add_argument("--out", type=pathlib.Path, default=None)
  args = ap.parse_args()
  import jax
  dev = jax.devices()[0]
  device = getattr(dev, "device_kind", dev.platform)
  sets = [f"--set={s}" for s in SMALL + [f'impl="{args.impl}"'] + args.set]
  env = dict(os.environ)
  env.setdefault("JAX_COMPILATION_CACHE_DIR", tempfile.mkdtemp(prefix="pimax-jax-cache-"))
  t0 = time.perf_counter()
  with tempfile.TemporaryDirectory() as tmp:
    tmp = pathlib.Path(tmp)
    logs = {}
    for name in ("first", "second"):
      proc = _run(["run", args.config, "--out", str(tmp / name), "--quiet", *sets], env)
      logs[name] = proc.communicate()[0]
      if proc.returncode:
        sys.exit(logs[name])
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
    logs["resume"] = res.communicate()[0]
    if res.returncode:
      sys.exit(logs["resume"])
    layout = json.loads((tmp / "first" / "config.json").read_text())["layout"]
    out = dict(card=device, impl=layout["impl"], jax=jax.__version__, layout=layout,
               command="python benchmarks/determinism.py " + " ".join(sys.argv[1:]),
               experiment=f"{args.config} with " + " ".join(SMALL + args.set),
               run_to_run=compare(tmp / "first", tmp / "second"), resume=compare(tmp / "first", killed),
               killed_after_step=500, killed_run_had_finished=finished_before_kill, wall_s=time.perf_counter() - t0)
  out["run_to_run_bitwise"] = out["run_to_run"]["bitwise"]
  out["resume_bitwise"] = out["resume"]["bitwise"]
  prefix = "gpu_determinism" if dev.platform == "gpu" else "determinism"
  path = args.out or ROOT / "results" / "bench" / f"{prefix}_{device.replace(' ', '_')}.json"
  path.parent.mkdir(parents=True, exist_ok=True)
  path.write_text(json.dumps(out, indent=2))
  print(json.dumps({k: out[k] for k in ("card", "impl", "run_to_run_bitwise", "resume_bitwise", "wall_s")}))
  print(f"wrote {path}")


if __name__ == "__main__":
  main()
