"""The engine's speed in the figures a researcher plans with, on the machine it runs on.

Not a test. One JSON per call (results/bench/speed_<machine>.json, never merged into), with the
command, the git commit, the CPU (model, cores, caches, flags), the threads, versions and date:

  default_run_wall_s          `pimax run configs/default.toml` as a user types it: the process from
                              start to exit (imports, compilation, the run, the results)
  short_run_wall_s            (--sections short_run) the same at 500 steps (windows to fit), the median
                              of 3: launch to exit, the plan line's time after launch, its phases
  single_run_wall_s           one 5-10 run at 10^6 control steps, one thread: build + compile + first
                              chunk measured, then chunks, projected to 10^6 steps with its checkpoints
  paper_grid_wall_s           configs/paper.toml (96 runs) at 10^6 steps, all threads, projected the same way
  paper_grid_physics_only_s   the same runs' MuJoCo C physics alone (the engine's Batches stepped
                              without learning, the wheels driven by random commands), projected
                              to 10^6 steps: one device's Batches, on all the threads

Each MuJoCo C section runs on the CPU devices `pimax run` would give it (`machine.cpu_devices`:
the grid 2 on 2 cores, 4 on 16; `devices` in its record); a device count in XLA_FLAGS makes
every section use all of that count.
  threads, simulator
and, on a host with a GPU (MJX-Warp installed), in the same call:
  mjx_warp_grid_wall_s        the grid on MJX-Warp (fuse auto: one world), projected the same way
  paper_grid_vs_mjx_warp      mjx_warp_grid_wall_s / paper_grid_wall_s
  crossover                   per chain length (1, 3, 5 robots) and batch, µs per control step of the
                              whole engine on each simulator, and the robots per control step where
                              MJX-Warp becomes the faster (log-interpolated between measured batches)
and, with --sections mujoco_batches (any host): the whole engine on MuJoCo C per chain length and
batch, µs per control step (the C side of a crossover, for hosts where MJX-Warp is not at hand)

  python -m benchmarks.speed                       # CPU figures
  python -m benchmarks.speed --gpu                 # and the GPU sections (a GPU host)
  python -m benchmarks.speed --sections single_run,paper_grid --threads 16
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

import numpy as np

from benchmarks import common

SMALL_METRICS = ["metrics.record_window=1000", "metrics.traj_head=100", "metrics.traj_tail=100",
                 "metrics.null_shifts=2"]


def _cpu_devices_flag(threads: int) -> None:
  """Before JAX starts: as many CPU devices as `pimax run` would give the paper grid (the widest
  experiment here), unless XLA_FLAGS names a count (then every section uses all of them)."""
  from pimax import machine
  runs = len(load("configs/paper.toml", []).runs())
  env, _ = machine.with_cpu_devices(dict(os.environ), machine.cpu_devices(runs, threads))
  os.environ.update(env)


def _engine(exp, threads: int | None, devices: int | None = None):
  """The engine of ``exp`` as `pimax run` lays it out: on MuJoCo C on the CPU devices
  `machine.cpu_devices` picks (``devices`` to override), of those this process has; else (MJX)
  on every device."""
  import jax

  from pimax import machine
  from pimax.engine import api, program
  plan = api.make_plan(exp)
  if plan.simulator != "mujoco" or _USER_DEVICES:
    return program.build(plan, threads=threads)
  d = min(devices or machine.cpu_devices(len(plan.runs), threads or machine.usable_cores()), jax.device_count("cpu"))
  return common.c_engine(exp, d, threads)


_USER_DEVICES = "--xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", "")


def engine_rate(exp, threads: int | None, chunks: int = 3, save: bool = True) -> dict:
  """Build + compile + first chunk, the median of ``chunks`` timed chunks, one orbax save; and
  the experiment's wall time at its full length projected from them."""
  import jax

  from pimax.engine import checkpoint
  t0 = time.perf_counter()
  engine = _engine(exp, threads)
  plan = engine.plan
  state, _ = engine.advance(engine.init())
  jax.block_until_ready([s.t for s in state.runs])
  first = time.perf_counter() - t0
  times = []
  for _ in range(chunks):
    t1 = time.perf_counter()
    state, _ = engine.advance(state)
    jax.block_until_ready([s.t for s in state.runs])
    times.append(time.perf_counter() - t1)
  per_step = float(np.median(times)) / exp.chunk
  save_s = 0.0
  if save:
    with tempfile.TemporaryDirectory(prefix="pimax-speed-") as d:
      mngr = checkpoint.manager(pathlib.Path(d))
      t1 = time.perf_counter()
      checkpoint.save(mngr, exp.chunk, engine, state)
      mngr.wait_until_finished()
      save_s = time.perf_counter() - t1
      mngr.close()
  saves = exp.steps // exp.checkpoint_every
  return dict(runs=len(plan.runs), simulator=plan.simulator, impl=plan.impl, fuse=plan.fuse, devices=plan.devices,
              chunk=exp.chunk,
              compile_and_first_chunk_s=first, chunk_s=times, us_per_control_step=per_step * 1e6,
              checkpoint_save_s=save_s, checkpoints=saves, steps=exp.steps,
              projected_wall_s=first + per_step * (exp.steps - exp.chunk) + saves * save_s,
              basis=f"measured: build + compile + first chunk, the median of {chunks} chunks of {exp.chunk} steps, "
                    f"one checkpoint save; projected: x the remaining {exp.steps - exp.chunk:,} steps + {saves} saves")


def physics_only(exp, threads: int | None, steps: int = 200) -> float:
  """µs per control step of the experiment's MuJoCo C Batches stepped alone, the wheels driven
  by random commands (driven chains cost more than resting ones), after 100 driven steps: on
  one device's Batches, so on all ``threads``."""
  engine = _engine(exp, threads, devices=1)
  views = [(v, w.host.substeps) for w in engine.worlds for v in w.host.views.values()]
  rng = np.random.default_rng(0)
  cmds = [rng.uniform(-1, 1, (steps + 100,) + v.ctrl.shape) * v.v_max for v, _ in views]

  def step(k):
    for (v, n), c in zip(views, cmds, strict=False):
      v.ctrl[:] = c[k]
      v.batch.step(None, nstep=n)
  for k in range(100):
    step(k)
  t0 = time.perf_counter()
  for k in range(100, 100 + steps):
    step(k)
  return (time.perf_counter() - t0) / steps * 1e6


def load(path: str, sets: list[str]):
  from pimax import config
  return config.load(common.ROOT / path, sets)


def default_run(threads: int | None) -> dict:
  with tempfile.TemporaryDirectory(prefix="pimax-speed-") as d:
    cmd = [sys.executable, "-m", "pimax.app.cli", "run", "configs/default.toml", "--out", f"{d}/default", "--quiet"]
    if threads:
      cmd += ["--threads", str(threads)]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=common.ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode:
      sys.exit(proc.stdout + proc.stderr)
    timing = json.loads((pathlib.Path(d) / "default" / "timing.json").read_text())
  seg = timing["segments"][0]
  return dict(default_run_wall_s=wall, run_wall_s_from_timing=seg["wall_s"],
              compile_and_first_chunk_s=seg["compile_and_first_chunk_s"], command=" ".join(cmd[2:4] + cmd[4:5]))


SHORT = ["steps=500", "chunk=250", "checkpoint_every=500", "metrics.record_window=500", "metrics.traj_head=500",
         "metrics.traj_tail=500", "metrics.coverage_window=250", "metrics.log_every=250"]


def short_run(threads: int | None, repeats: int = 3) -> dict:
  """The default run at 500 steps, as a user types it: launch to exit, when its plan line (the
  first line it prints) came, and its own phases (timing.json); the median of ``repeats``."""
  calls = []
  for _ in range(repeats):
    with tempfile.TemporaryDirectory(prefix="pimax-speed-") as d:
      cmd = [sys.executable, "-m", "pimax.app.cli", "run", "configs/default.toml", "--out", f"{d}/short"]
      cmd += [a for kv in SHORT for a in ("--set", kv)] + (["--threads", str(threads)] if threads else [])
      t0 = time.perf_counter()
      proc = subprocess.Popen(cmd, cwd=common.ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                              env=dict(os.environ, PYTHONUNBUFFERED="1"))
      plan_at, out = None, []
      for line in proc.stdout:  # the plan line: "pimax: NAME: N runs in ..."
        out.append(line)
        if plan_at is None and line.startswith("pimax: "):
          plan_at = time.perf_counter() - t0
      rc = proc.wait()
      wall = time.perf_counter() - t0
      if rc:
        sys.exit("".join(out))
      seg = json.loads((pathlib.Path(d) / "short" / "timing.json").read_text())["segments"][0]
      calls.append(dict(launch_to_exit_s=wall, plan_line_after_launch_s=plan_at, run_wall_s_from_timing=seg["wall_s"],
                        phases_s=seg.get("phases_s")))
  med = lambda k: float(np.median([c[k] for c in calls]))
  return dict(short_run_wall_s=med("launch_to_exit_s"), plan_line_after_launch_s=med("plan_line_after_launch_s"),
              calls=calls, command="pimax run configs/default.toml " + " ".join(f"--set {kv}" for kv in SHORT))


def crossover(threads: int | None, batches: list[int], robots: list[int], chunk: int) -> dict:
  """Per chain length, µs per control step of the whole engine (split control, small metric
  windows) on MuJoCo C and on MJX-Warp, and where MJX-Warp becomes faster."""
  out = {}
  for r in robots:
    rows = []
    for b in batches:
      sets = [f"robots=[{r}]", 'control=["split"]', f"seeds={b}", f"chunk={chunk}", f"steps={4 * chunk}",
              f"checkpoint_every={4 * chunk}", "keep_period=0"] + SMALL_METRICS
      row = dict(batch=b, robots_per_step=r * b)
      for sim in ("mujoco", "mjx"):
        exp = load("configs/paper.toml", sets + [f'simulator="{sim}"'])
        rate = engine_rate(exp, threads, chunks=2, save=False)
        row[f"{sim}_us_per_control_step"] = rate["us_per_control_step"]
        row[f"{sim}_compile_and_first_chunk_s"] = rate["compile_and_first_chunk_s"]
      rows.append(row)
      print("crossover", r, b, {k: round(v) for k, v in row.items() if k.endswith("step")}, flush=True)
    ratio = np.array([x["mujoco_us_per_control_step"] / x["mjx_us_per_control_step"] for x in rows])
    at = None
    for i in range(1, len(rows)):
      if ratio[i - 1] < 1 <= ratio[i]:  # log-linear between the two batches around the crossing
        f = np.log(ratio[i - 1]) / (np.log(ratio[i - 1]) - np.log(ratio[i]))
        at = float(np.exp(np.log(rows[i - 1]["robots_per_step"]) +
                          f * (np.log(rows[i]["robots_per_step"]) - np.log(rows[i - 1]["robots_per_step"]))))
    if at is None and len(ratio) and ratio[0] >= 1:
      at = f"MJX-Warp faster already at {rows[0]['robots_per_step']} robots per step"
    out[str(r)] = dict(rows=rows, crossover_robots_per_step=at)
  return out


def main():
  ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("--sections", default="default_run,single_run,paper_grid")
  ap.add_argument("--gpu", action="store_true", help="also the MJX-Warp grid and the crossover (a GPU host)")
  ap.add_argument("--threads", type=int, default=None, help="MuJoCo C threads (default: every core)")
  ap.add_argument(
    "--chunk",
    type=int,
    default=1000,
    help="control steps per timed chunk (a program call has a fixed cost: shipped files use 500 to 5000)",
  )
  ap.add_argument("--batches", default="32,256,1024,4096,16384")
  ap.add_argument("--robots", default="1,3,5")
  ap.add_argument("--out", type=pathlib.Path, default=None)
  args = ap.parse_args()
  from pimax import machine
  threads = args.threads or machine.usable_cores()
  _cpu_devices_flag(threads)
  res = dict(common.provenance(), threads=threads, simulator="mujoco")
  sections = args.sections.split(",")
  cpu = res["machine"]["cpu"]["model"].replace("(R)", "").replace(" ", "_").replace("/", "_")
  out = common.new_path(args.out or common.ROOT / "results" / "bench" / f"speed_{cpu}_{threads}t.json")

  def save():  # after every section: a call cut short keeps what it measured
    out.write_text(json.dumps(res, indent=2) + "\n")
  grid_sets = [f"chunk={args.chunk}", f"steps={4 * args.chunk}", f"checkpoint_every={4 * args.chunk}", "keep_period=0"]

  def project(rate, path, sets):
    """A rate measured on a short experiment, projected to the file's own length and saves."""
    full = load(path, sets)
    saves = full.steps // full.checkpoint_every
    return (rate["compile_and_first_chunk_s"] + rate["us_per_control_step"] * 1e-6 * (full.steps - rate["chunk"])
            + saves * rate["checkpoint_save_s"])

  if "default_run" in sections:
    res["default_run"] = default_run(args.threads)
    res["default_run_wall_s"] = res["default_run"]["default_run_wall_s"]
    print("default_run_wall_s", round(res["default_run_wall_s"], 1), flush=True)
    save()
  if "short_run" in sections:
    res["short_run"] = short_run(args.threads)
    res["short_run_wall_s"] = res["short_run"]["short_run_wall_s"]
    print("short_run_wall_s", round(res["short_run_wall_s"], 1), "plan line at",
          round(res["short_run"]["plan_line_after_launch_s"], 1), flush=True)
    save()
  if "single_run" in sections:
    sets = ['robots=[5]', 'control=["split"]', "seeds=1"]
    rate = engine_rate(load("configs/paper.toml", sets + grid_sets), 1)
    res["single_run"] = dict(rate, threads=1)
    res["single_run_wall_s"] = project(rate, "configs/paper.toml", sets)
    print("single_run_wall_s", round(res["single_run_wall_s"]), flush=True)
    save()
  if "paper_grid" in sections:
    exp = load("configs/paper.toml", grid_sets)
    rate = engine_rate(exp, threads)
    res["paper_grid"] = rate
    res["paper_grid_wall_s"] = project(rate, "configs/paper.toml", [])
    phys = physics_only(exp, threads)
    res["paper_grid_physics_only_s"] = phys * 1e-6 * 1e6
    res["paper_grid_physics_us_per_step"] = phys
    print("paper_grid_wall_s", round(res["paper_grid_wall_s"]), "physics only", round(res["paper_grid_physics_only_s"]),
          flush=True)
    save()
  if "mujoco_batches" in sections:
    res["mujoco_batches"] = {}
    for r in [int(x) for x in args.robots.split(",")]:
      rows = []
      for b in [int(x) for x in args.batches.split(",")]:
        sets = [f"robots=[{r}]", 'control=["split"]', f"seeds={b}", f"chunk={args.chunk // 2}",
                f"steps={2 * args.chunk}", f"checkpoint_every={2 * args.chunk}", "keep_period=0",
                'simulator="mujoco"'] + SMALL_METRICS
        rate = engine_rate(load("configs/paper.toml", sets), threads, chunks=2, save=False)
        rows.append(dict(batch=b, robots_per_step=r * b, us_per_control_step=rate["us_per_control_step"],
                         compile_and_first_chunk_s=rate["compile_and_first_chunk_s"]))
        print("mujoco", r, b, round(rate["us_per_control_step"]), flush=True)
        res["mujoco_batches"][str(r)] = rows
        save()
  if args.gpu:
    exp = load("configs/paper.toml", grid_sets + ['simulator="mjx"'])
    rate = engine_rate(exp, threads)
    res["mjx_warp_grid"] = rate
    res["mjx_warp_grid_wall_s"] = project(rate, "configs/paper.toml", [])
    if "paper_grid_wall_s" in res:
      res["paper_grid_vs_mjx_warp"] = res["mjx_warp_grid_wall_s"] / res["paper_grid_wall_s"]
    print("mjx_warp_grid_wall_s", round(res["mjx_warp_grid_wall_s"]), "ratio", res.get("paper_grid_vs_mjx_warp"),
          flush=True)
    save()
    res["crossover"] = crossover(threads, [int(x) for x in args.batches.split(",")],
                                 [int(x) for x in args.robots.split(",")], args.chunk // 2)
  save()
  print(f"wrote {out}")


if __name__ == "__main__":
  main()
