"""The whole speed comparison in one call: MJX engine vs plain multi-threaded MuJoCo C.

Not a test. Sections, in this order, each written to the JSON as soon as it is done (a
call that runs out of time still returns what it measured):

  mujoco_c     MuJoCo C (`mujoco.rollout`, --threads threads), physics only, chains of 1..8
  engine       the 4096-run 5-10 cohort, learning and all metrics on -> ratio_vs_mujoco_c
  paper_grid   the paper grid (6 configurations x --grid-seeds seeds), one fused program:
               compile + measured chunks -> the wall time of 10^6 steps (paper_grid_wall_s)
  batch        MJX physics only, 5 robots, throughput and latency vs batch
  chain        MJX physics only, batch --chain-batch, vs chain length 1..8
  levers       solver and timestep variants on the 5-robot chain (batch 32 and 4096)

  python benchmarks/compare.py --impl jax            # GPU: results/bench/compare_<card>_jax.json
  python benchmarks/compare.py --impl warp
  python benchmarks/compare.py --plot results/bench/compare_*.json   # the figures, anywhere

The ratio is engine runs x control steps / s over MuJoCo C's (physics steps / s / substeps)
for the same 5-robot model on the same host, measured in the same process.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import pathlib
import platform
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).parent))


def card() -> str:
  import jax
  dev = jax.devices()[0]
  return getattr(dev, "device_kind", dev.platform)


def grid_experiment(seeds: int, impl: str, chunk: int, fuse: bool = True):
  """configs/paper.toml as it is (10^6 steps, its metrics), with the seeds and chunk given."""
  from pimax import config
  exp = config.load(pathlib.Path(__file__).parents[1] / "configs" / "paper.toml")
  data = exp.to_dict()
  data.update(seeds=seeds, impl=impl, chunk=chunk, fuse=fuse)
  data["metrics"].update(log_every=min(chunk, data["metrics"]["log_every"]),
                         coverage_window=min(chunk, data["metrics"]["coverage_window"]))
  return config.from_dict(data)


def bench_grid(seeds: int, impl: str, chunk: int, chunks: int, fuse: bool = True) -> dict:
  """Times the paper grid's program: build + compile + first chunk, then `chunks` chunks;
  one orbax checkpoint of the whole grid is timed too (a paper run writes 10)."""
  import jax
  import orbax.checkpoint as ocp
  from pimax.engine import runner
  exp = grid_experiment(seeds, impl, chunk, fuse)
  t0 = time.perf_counter()
  e = runner.Experiment(exp, pathlib.Path("/tmp/pimax-grid"), quiet=True)
  states = e.fresh_states()

  advance = lambda states: e.advance(states)[0]
  states = advance(states)
  first = time.perf_counter() - t0
  times = []
  for _ in range(chunks):
    t1 = time.perf_counter()
    states = advance(states)
    times.append(time.perf_counter() - t1)
  per_step = float(np.median(times)) / chunk
  out = pathlib.Path(f"/tmp/pimax-grid-ckpt-{time.time_ns()}")
  mngr = ocp.CheckpointManager(out, options=ocp.CheckpointManagerOptions(create=True))
  t1 = time.perf_counter()
  e.save(mngr, 1, states)
  mngr.wait_until_finished()
  save_s = time.perf_counter() - t1
  mngr.close()
  n_ckpt = exp.steps // exp.checkpoint_every
  wall = first + per_step * (exp.steps - chunk) + n_ckpt * save_s
  failed = int(sum((np.asarray(s.failed_at) >= 0).sum() for s in states))
  return dict(configs=[c.label for c in e.cohorts], seeds=seeds, runs=len(e.runs), impl=impl,
              program=e.layout["program"], chunk=chunk, compile_and_first_chunk_s=first, chunk_s=times,
              control_step_latency_us=per_step * 1e6, checkpoint_save_s=save_s, checkpoints=n_ckpt,
              steps=exp.steps, projected_wall_s=wall, failed_runs=failed,
              basis=f"compile + first chunk measured, then median of {chunks} chunks of {chunk} steps x "
                    f"the remaining {exp.steps - chunk} steps, + {n_ckpt} x one measured checkpoint save")


def main():
  ap = argparse.ArgumentParser()
  ap.add_argument("--impl", default="jax", choices=["jax", "warp"])
  ap.add_argument("--threads", type=int, default=os.cpu_count())
  ap.add_argument("--runs", type=int, default=4096, help="runs of the engine cohort")
  ap.add_argument("--grid-seeds", type=int, default=32)
  ap.add_argument("--grid-chunk", type=int, default=100)
  ap.add_argument("--unfused", action="store_true", help="also time the grid one cohort after another")
  ap.add_argument("--batches", default="1,32,256,1024,4096,16384,65536")
  ap.add_argument("--chain-batch", type=int, default=4096)
  ap.add_argument("--chains", default="1,2,3,4,5,6,7,8")
  ap.add_argument("--levers", default="iterations=2+ls_iterations=3;iterations=1+ls_iterations=2;"
                                      "solver=CG;timestep=0.02+substeps=5")
  ap.add_argument("--lever-batches", default="32,4096")
  ap.add_argument("--sections", default="mujoco_c,engine,paper_grid,batch,chain,levers")
  ap.add_argument("--budget-s", type=float, default=1e9, help="skip sections once this much time is spent")
  ap.add_argument("--control-steps", type=int, default=5, help="control steps per timed physics call")
  ap.add_argument("--out", type=pathlib.Path, default=None)
  ap.add_argument("--plot", nargs="*", type=pathlib.Path, default=None, help="only plot these JSON files")
  args = ap.parse_args()
  if args.plot is not None:
    for p in plot(args.plot):
      print(f"wrote {p}")
    return

  import jax
  import mujoco
  import engine as engine_bench
  import physics as physics_bench
  from pimax.world import chain

  t_start = time.perf_counter()
  device = card()
  out = args.out or pathlib.Path("results/bench") / f"compare_{device.replace(' ', '_')}_{args.impl}.json"
  out.parent.mkdir(parents=True, exist_ok=True)
  params = chain.ChainParams()
  res = dict(card=device, impl=args.impl, platform=jax.devices()[0].platform, host_cpus=os.cpu_count(),
             threads=args.threads, jax=jax.__version__, mujoco=mujoco.__version__,
             python=platform.python_version(), substeps=params.substeps, timestep=params.timestep,
             command="python " + " ".join(sys.argv), skipped=[])

  def save():
    res["elapsed_s"] = time.perf_counter() - t_start
    out.write_text(json.dumps(res, indent=2))

  def section(name):
    if name not in args.sections.split(","):
      return False
    if time.perf_counter() - t_start > args.budget_s:
      res["skipped"].append(name)
      print(f"== {name}: skipped (budget)", flush=True)
      save()
      return False
    print(f"== {name}", flush=True)
    return True

  ints = lambda s: [int(x) for x in s.split(",") if x]
  if section("mujoco_c"):
    res["mujoco_c"] = [physics_bench.bench_c(r, 1024, 20, params, args.threads) for r in ints(args.chains)]
    save()
  c5 = next((row for row in res.get("mujoco_c", []) if row["robots"] == 5), None)
  if section("engine"):
    row = engine_bench.bench(5, "split", 4, args.runs, 100, 3, args.impl)
    res["engine"] = row
    if c5 is not None:
      c_run_steps = c5["physics_steps_per_s"] / params.substeps
      res["mujoco_c_run_steps_per_s"] = c_run_steps
      res["ratio_vs_mujoco_c"] = row["run_steps_per_s"] / c_run_steps
      print(f"ratio_vs_mujoco_c = {res['ratio_vs_mujoco_c']:.2f}", flush=True)
    save()
  if section("paper_grid"):
    res["paper_grid"] = bench_grid(args.grid_seeds, args.impl, args.grid_chunk, 3)
    res["paper_grid_wall_s"] = res["paper_grid"]["projected_wall_s"]
    print(f"paper_grid_wall_s = {res['paper_grid_wall_s']:.0f}", flush=True)
    save()
    if args.unfused:
      res["paper_grid_unfused"] = bench_grid(args.grid_seeds, args.impl, args.grid_chunk, 2, fuse=False)
      save()
  if section("batch"):
    res["batch"] = []
    for b in ints(args.batches):
      res["batch"].append(physics_bench.bench_mjx(5, b, args.control_steps, params, args.impl))
      print(res["batch"][-1], flush=True)
      save()
  if section("chain"):
    res["chain"] = []
    for r in ints(args.chains):
      res["chain"].append(physics_bench.bench_mjx(r, args.chain_batch, args.control_steps, params, args.impl))
      print(res["chain"][-1], flush=True)
      save()
  if section("levers"):
    res["levers"] = []
    for spec in [""] + args.levers.split(";"):
      over = {k: type(getattr(params, k))(v) for k, v in (kv.split("=") for kv in spec.split("+") if kv)}
      p = dataclasses.replace(params, **over)
      for b in ints(args.lever_batches):
        if time.perf_counter() - t_start > args.budget_s:
          res["skipped"].append(f"levers {spec or 'default'} batch {b}")
          continue
        row = physics_bench.bench_mjx(5, b, args.control_steps, p, args.impl)
        row.update(variant=spec or "default", control_step_latency_us=row["latency_us_per_physics_step"] * p.substeps)
        res["levers"].append(row)
        print(row, flush=True)
        save()
  save()
  print(f"wrote {out} ({res['elapsed_s']:.0f} s)")
  for png in plot([out]):  # this file alone; --plot combines several
    print(f"wrote {png}")


def plot(paths: list[pathlib.Path]) -> list[pathlib.Path]:
  """compare_<card>.png: physics throughput and latency vs batch and vs chain length, every
  impl in the given files, MuJoCo C as reference."""
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  data = [json.loads(p.read_text()) for p in paths]
  fig, ax = plt.subplots(2, 2, figsize=(10, 7.5), constrained_layout=True)
  for d in data:
    lab = f"MJX {d['impl']}"
    if d.get("batch"):
      x = [r["batch"] for r in d["batch"]]
      ax[0, 0].loglog(x, [r["physics_steps_per_s"] for r in d["batch"]], marker="o", label=lab)
      ax[0, 1].loglog(x, [r["latency_us_per_physics_step"] for r in d["batch"]], marker="o", label=lab)
    if d.get("chain"):
      x = [r["robots"] for r in d["chain"]]
      ax[1, 0].loglog(x, [r["physics_steps_per_s"] for r in d["chain"]], marker="o",
                      label=f"{lab}, batch {d['chain'][0]['batch']}")
      ax[1, 1].loglog(x, [r["latency_us_per_physics_step"] for r in d["chain"]], marker="o",
                      label=f"{lab}, batch {d['chain'][0]['batch']}")
  c = next((d["mujoco_c"] for d in data if d.get("mujoco_c")), None)
  if c:
    t = data[0]["threads"]
    for five in (r for r in c if r["robots"] == 5):
      ax[0, 0].axhline(five["physics_steps_per_s"], color="k", ls="--", lw=0.8, label=f"MuJoCo C, {t} threads")
    ax[1, 0].loglog([r["robots"] for r in c], [r["physics_steps_per_s"] for r in c], "k--", marker="s",
                    label=f"MuJoCo C, {t} threads, batch 1024")
  ax[0, 0].set(xlabel="batch (5-robot chains)", ylabel="physics steps / s", title="throughput vs batch")
  ax[0, 1].set(xlabel="batch (5-robot chains)", ylabel="µs per batched physics step", title="latency vs batch")
  ax[1, 0].set(xlabel="robots in the chain", ylabel="physics steps / s", title="throughput vs chain length")
  ax[1, 1].set(xlabel="robots in the chain", ylabel="µs per batched physics step", title="latency vs chain length")
  for a in ax[1]:
    a.set_xticks(range(1, 9), [str(k) for k in range(1, 9)])
    a.minorticks_off()
  for a in ax.flat:
    if a.get_legend_handles_labels()[0]:  # a section may be missing from the files
      a.legend(fontsize=7)
  fig.suptitle(f"{data[0]['card']}, jax {data[0]['jax']}, mujoco {data[0]['mujoco']}", fontsize=9)
  impls = "" if len(data) > 1 else f"_{data[0]['impl']}"
  out = paths[0].parent / f"compare_{data[0]['card'].replace(' ', '_')}{impls}.png"
  fig.savefig(out, dpi=110)
  plt.close(fig)
  return [out]


if __name__ == "__main__":
  main()
