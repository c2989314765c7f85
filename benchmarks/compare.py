"""The speed comparison in one call: the engine before and after the latency levers, against
plain multi-threaded MuJoCo C on the same host, same model, same dt and substeps.

Not a test. Sections (each written to the JSON as soon as it is done, so a call that runs out
of time still returns what it measured), each for every --variants entry:

  mujoco_c     MuJoCo C (`mujoco.rollout`, --threads threads), physics only, chains of 1..8
  paper_grid   configs/paper.toml (6 configurations x --grid-seeds seeds) in its program:
               compile + first chunk measured, then chunks -> the wall time of 10^6 steps
               (projected: paper_grid_wall_s) and the same runs' physics on MuJoCo C
               (paper_grid_vs_mujoco_c)
  single_run   one 5-10 run alone -> single_run_wall_s (projected)
  engine       the 4096-run 5-10 cohort, learning and all metrics -> ratio_vs_mujoco_c
  levers       physics only, batch 32: each lever alone on top of "before"
  batch        physics only, 5 robots: latency per control step vs batch 1 .. 65 536
  chain        physics only, batch --chain-batch: vs chain length 1 .. 8
  (levers also traces the grid's physics, before and after, with jax.profiler: kernels per
  physics step, GPU busy time vs span; the trace files go to --trace-dir)

  python -m benchmarks.compare                               # GPU: results/bench/compare_<card>.json
  python -m benchmarks.compare --plot results/bench/compare_<card>.json

Variants: "before" is the engine as it was (dt 0.01 s x 10 Euler substeps, chain rooted at
robot 0, a batch per chain length, one MJX call per substep); "after" is the defaults.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import pathlib
import platform
import time

import numpy as np

from benchmarks import common

ROOT = pathlib.Path(__file__).resolve().parents[1]

# one_call: a control step's substeps in one MJX-Warp call (always so in the engine since; a
# physics-level switch here, for the "before" rows).
BEFORE = dict(physics=dict(timestep=0.01, substeps=10, integrator="Euler", root="front"), fuse="length",
              one_call=False)
VARIANTS = {"before": BEFORE, "after": dict(physics={}, fuse=None, one_call=True)}
# Each lever alone on top of "before" (physics-only microbenchmarks; "world" needs the grid).
LEVERS = {
    "before": {},
    "dt 0.025 x 4, implicitfast": dict(timestep=0.025, substeps=4, integrator="implicitfast"),
    "root at the centre robot": dict(root="centre"),
    "substeps in one warp call": dict(one_call=True),
    "iterations 2, ls_iterations 3": dict(iterations=2, ls_iterations=3),
    "tolerance 1e-4": dict(tolerance=1e-4),
}


def card() -> str:
  import jax
  dev = jax.devices()[0]
  return getattr(dev, "device_kind", dev.platform)


def experiment(variant: dict, impl: str, seeds: int, chunk: int, **over):
  """configs/paper.toml with a variant's physics and program, the seeds and chunk given."""
  from pimax import config
  data = config.load(ROOT / "configs" / "paper.toml").to_dict()
  data.update(seeds=seeds, impl=impl, chunk=chunk, simulator="mjx", **over)
  if variant["fuse"]:
    data["fuse"] = variant["fuse"]
  data["physics"] = dict(data["physics"], **variant["physics"])
  data["metrics"].update(log_every=None, coverage_window=None)
  return config.from_dict(data)


def params_of(variant: dict):
  from pimax.chain.params import ChainParams
  return dataclasses.replace(ChainParams(), **variant["physics"])


def bench_engine(exp, chunks: int = 3, save: bool = True) -> dict:
  """Build + compile + first chunk, then ``chunks`` timed chunks and one orbax save; the
  wall time of the experiment's full length projected from them."""
  import jax

  from pimax.engine import api, checkpoint, program
  t0 = time.perf_counter()
  plan = api.make_plan(exp)
  engine = program.build(plan)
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
    import tempfile
    with tempfile.TemporaryDirectory(prefix="pimax-bench-") as d:
      mngr = checkpoint.manager(pathlib.Path(d))
      t1 = time.perf_counter()
      checkpoint.save(mngr, exp.chunk, engine, state)
      mngr.wait_until_finished()
      save_s = time.perf_counter() - t1
      mngr.close()
  n_ckpt = exp.steps // exp.checkpoint_every
  failed = int(sum((np.asarray(s.failed_at) >= 0).sum() for s in state.runs))
  runs = len(plan.runs)
  return dict(configs=[c.label for c in plan.cohorts], runs=runs, impl=plan.impl, worlds=plan.layout()["worlds"],
              programs=len(plan.programs), chunk=exp.chunk, substeps=plan.cohorts[0].params.substeps,
              compile_and_first_chunk_s=first, chunk_s=times, control_step_latency_us=per_step * 1e6,
              run_steps_per_s=runs / per_step, checkpoint_save_s=save_s, checkpoints=n_ckpt, steps=exp.steps,
              projected_wall_s=first + per_step * (exp.steps - exp.chunk) + n_ckpt * save_s, failed_runs=failed,
              basis=f"measured: build + compile + first chunk, the median of {chunks} chunks of {exp.chunk} steps, "
                    f"one checkpoint save; projected: x the remaining {exp.steps - exp.chunk:,} steps + {n_ckpt} saves")


def c_wall_for(runs_by_robots: dict, c_rows: list, steps: int, substeps: int) -> float:
  """Seconds MuJoCo C (its measured physics steps/s per chain length) needs for the runs'
  physics: sum over chain lengths of runs x steps x substeps / rate."""
  rate = {r["robots"]: r["physics_steps_per_s"] for r in c_rows}
  return sum(n * steps * substeps / rate[r] for r, n in runs_by_robots.items())


def main():
  ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("--impl", default="auto", choices=["auto", "jax", "warp"])
  ap.add_argument("--variants", default="before,after")
  ap.add_argument("--threads", type=int, default=os.cpu_count(), help="MuJoCo C threads")
  ap.add_argument("--runs", type=int, default=4096, help="runs of the engine cohort")
  ap.add_argument("--grid-seeds", type=int, default=16)
  ap.add_argument("--chunk", type=int, default=100, help="control steps per timed chunk")
  ap.add_argument("--batches", default="1,32,256,1024,4096,16384,65536")
  ap.add_argument("--chain-batch", type=int, default=4096)
  ap.add_argument("--chains", default="1,2,3,4,5,6,7,8")
  ap.add_argument("--lever-batch", type=int, default=32)
  ap.add_argument("--sections", default="mujoco_c,paper_grid,single_run,engine,levers,batch,chain")
  ap.add_argument("--budget-s", type=float, default=1e9, help="skip sections once this much time is spent")
  ap.add_argument("--control-steps", type=int, default=5, help="control steps per timed physics call")
  ap.add_argument("--trace-dir", type=pathlib.Path, default=pathlib.Path("/tmp/pimax-trace"))
  ap.add_argument("--out", type=pathlib.Path, default=None)
  ap.add_argument("--plot", nargs="*", type=pathlib.Path, default=None, help="only plot these JSON files")
  args = ap.parse_args()
  if args.plot is not None:
    for p in plot(args.plot):
      print(f"wrote {p}")
    return

  import gputrace
  import jax
  import mujoco
  import physics as physics_bench

  from pimax.engine import plan as plan_mod

  t_start = time.perf_counter()
  device = card()
  impl = plan_mod.resolve_impl(args.impl, jax.default_backend())
  out = args.out or ROOT / "results" / "bench" / f"compare_{device.replace(' ', '_')}.json"
  out.parent.mkdir(parents=True, exist_ok=True)
  out = common.new_path(out)  # one new file per call: sections of two calls never mix
  res = dict(common.provenance())
  res.update(card=device, impl=impl, platform=jax.devices()[0].platform, host_cpus=os.cpu_count(), threads=args.threads,
             jax=jax.__version__, mujoco=mujoco.__version__, python=platform.python_version(),
             variants={k: VARIANTS[k] for k in args.variants.split(",")})
  res.setdefault("skipped", [])
  variants = args.variants.split(",")
  ints = lambda s: [int(x) for x in s.split(",") if x]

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

  if section("mujoco_c"):
    lengths = sorted(set(ints(args.chains)) | {1, 3, 5})  # the grid's chain lengths always
    res["mujoco_c"] = {v: [physics_bench.bench_c(r, 1024, 20, params_of(VARIANTS[v]), args.threads)
                           for r in lengths] for v in variants}
    save()
  c_rows = res.get("mujoco_c", {})
  if section("paper_grid"):
    res.setdefault("paper_grid", {})
    for v in variants:
      exp = experiment(VARIANTS[v], impl, args.grid_seeds, args.chunk)
      row = bench_engine(exp)
      if v in c_rows:
        per_r = {}
        for r in exp.robots:
          per_r[r] = len(exp.control) * len(exp.seed_list)
        row["mujoco_c_wall_s"] = c_wall_for(per_r, c_rows[v], exp.steps, params_of(VARIANTS[v]).substeps)
        row["vs_mujoco_c"] = row["mujoco_c_wall_s"] / row["projected_wall_s"]
      res["paper_grid"][v] = row
      print(
        v, {k: row[k] for k in ("control_step_latency_us", "compile_and_first_chunk_s", "projected_wall_s")}, flush=True
      )
      save()
    if "after" in res["paper_grid"]:
      res["paper_grid_wall_s"] = res["paper_grid"]["after"]["projected_wall_s"]
      res["paper_grid_vs_mujoco_c"] = res["paper_grid"]["after"].get("vs_mujoco_c")
    save()
  if section("single_run"):
    res.setdefault("single_run", {})
    for v in variants:
      exp = experiment(VARIANTS[v], impl, 1, args.chunk, robots=[5], control=["split"])
      res["single_run"][v] = bench_engine(exp)
      print(v, res["single_run"][v]["control_step_latency_us"], flush=True)
      save()
    if "after" in res["single_run"]:
      res["single_run_wall_s"] = res["single_run"]["after"]["projected_wall_s"]
    save()
  if section("engine"):
    res.setdefault("engine", {})
    for v in variants:
      exp = experiment(VARIANTS[v], impl, args.runs, args.chunk, robots=[5], control=["split"])
      row = bench_engine(exp, save=False)
      if v in c_rows:
        c5 = next(r for r in c_rows[v] if r["robots"] == 5)
        row["mujoco_c_run_steps_per_s"] = c5["physics_steps_per_s"] / params_of(VARIANTS[v]).substeps
        row["ratio_vs_mujoco_c"] = row["run_steps_per_s"] / row["mujoco_c_run_steps_per_s"]
      res["engine"][v] = row
      print(v, row.get("ratio_vs_mujoco_c"), flush=True)
      save()
    if "after" in res["engine"]:
      res["ratio_vs_mujoco_c"] = res["engine"]["after"].get("ratio_vs_mujoco_c")
    save()
  if section("levers"):
    res["levers"] = []
    base = params_of(BEFORE)
    for name, over in LEVERS.items():
      if time.perf_counter() - t_start > args.budget_s:
        res["skipped"].append(f"lever {name}")
        continue
      graph = over.get("one_call", False)
      p = dataclasses.replace(base, **{k: v for k, v in over.items() if k != "one_call"})
      row = physics_bench.bench_mjx(5, args.lever_batch, args.control_steps, p, impl, graph)
      row.update(lever=name)
      res["levers"].append(row)
      print(name, round(row["latency_us_per_control_step"]), flush=True)
      save()
    from pimax import config
    for v in variants:  # the paper grid's physics: three batches one after another, or one world
      p, graph = params_of(VARIANTS[v]), VARIANTS[v]["one_call"]
      fuse = plan_mod.resolve_fuse(VARIANTS[v]["fuse"] or config.Experiment().fuse, jax.default_backend())
      chains = [(1, 3, 5)] if fuse == "world" else [1, 3, 5]
      rows = [physics_bench.bench_mjx(c, 2 * args.grid_seeds, 2, p, impl, graph,
                                      trace_dir=args.trace_dir / f"{v}_{'_'.join(map(str, physics_bench._chains(c)))}")
              for c in chains]
      traces = [gputrace.stats(pathlib.Path(r["trace_dir"])) for r in rows]
      phys = 2 * p.substeps
      res["levers"].append(dict(
          lever=f"grid physics, {v}", chains=[r["chains"] for r in rows], batch=2 * args.grid_seeds,
          latency_us_per_control_step=sum(r["latency_us_per_control_step"] for r in rows),
          kernels_per_physics_step=sum(t.get("kernels", 0) for t in traces) / phys,
          gpu_busy_us_per_physics_step=sum(t.get("busy_us", 0) for t in traces) / phys,
          gpu_span_us_per_physics_step=sum(t.get("span_us", 0) for t in traces) / phys, traces=traces))
      print(res["levers"][-1]["lever"], {k: res["levers"][-1][k] for k in (
          "latency_us_per_control_step", "kernels_per_physics_step", "gpu_busy_us_per_physics_step")}, flush=True)
      save()
  for name, _key, values in (("batch", "batch", ints(args.batches)), ("chain", "robots", ints(args.chains))):
    if not section(name):
      continue
    res[name] = {}
    for v in variants:
      res[name][v] = []
      p, graph = params_of(VARIANTS[v]), VARIANTS[v]["one_call"]
      for x in values:
        if time.perf_counter() - t_start > args.budget_s:
          res["skipped"].append(f"{name} {v} {x}")
          continue
        b, r = (x, 5) if name == "batch" else (args.chain_batch, x)
        row = physics_bench.bench_mjx(r, b, args.control_steps, p, impl, graph)
        res[name][v].append(row)
        print(name, v, x, round(row["latency_us_per_control_step"]), flush=True)
        save()
  save()
  print(f"wrote {out} ({res['elapsed_s']:.0f} s)")
  summary(res)
  for png in plot([out]):
    print(f"wrote {png}")


def summary(res: dict) -> None:
  for key in ("paper_grid_wall_s", "paper_grid_vs_mujoco_c", "single_run_wall_s", "ratio_vs_mujoco_c"):
    if res.get(key) is not None:
      print(f"{key} = {res[key]:,.2f}")
  for sec in ("paper_grid", "single_run", "engine"):
    for v, row in res.get(sec, {}).items():
      print(
        f"{sec:<11}{v:<8} {row['control_step_latency_us']:>10,.0f} us/step  "
        f"compile+first {row['compile_and_first_chunk_s']:6.1f} s"
        f"  projected {row['projected_wall_s']:>9,.0f} s"
        + (f"  vs C {row['vs_mujoco_c']:.2f}" if "vs_mujoco_c" in row else "")
        + (f"  ratio {row['ratio_vs_mujoco_c']:.2f}" if "ratio_vs_mujoco_c" in row else "")
      )


def plot(paths: list[pathlib.Path]) -> list[pathlib.Path]:
  """compare_<card>.png: latency per control step vs batch and vs chain length, before and
  after, with MuJoCo C's time for the same batch on the host's threads."""
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  data = [json.loads(p.read_text()) for p in paths]
  fig, ax = plt.subplots(1, 2, figsize=(11, 4.2), layout="constrained")
  styles = {"before": dict(ls="--", marker="o"), "after": dict(ls="-", marker="s")}
  for d in data:
    for v, rows in d.get("batch", {}).items():
      ax[0].loglog([r["batch"] for r in rows], [r["latency_us_per_control_step"] for r in rows],
                   label=f"MJX {d['impl']}, {v}", **styles.get(v, {}))
    for v, rows in d.get("chain", {}).items():
      ax[1].semilogy([r["robots"] for r in rows], [r["latency_us_per_control_step"] for r in rows],
                     label=f"MJX {d['impl']}, {v}, batch {rows[0]['batch']}", **styles.get(v, {}))
    for v, rows in d.get("mujoco_c", {}).items():
      # C's time for a batch: its per-core time per world, over ceil(batch / threads) rounds.
      c_us = lambda r, b, d=d: np.ceil(b / d["threads"]) * r["substeps"] * r["us_per_physics_step_per_core"]
      ls = {k: s for k, s in styles.get(v, {}).items() if k == "ls"}
      five = next((r for r in rows if r["robots"] == 5), None)
      if five and d.get("batch", {}).get(v):
        xs = np.array([r["batch"] for r in d["batch"][v]], float)
        ax[0].loglog(xs, c_us(five, xs), color="k", lw=0.8, label=f"MuJoCo C, {d['threads']} threads, {v}", **ls)
      if d.get("chain", {}).get(v):
        b = d["chain"][v][0]["batch"]
        ax[1].semilogy([r["robots"] for r in rows], [c_us(r, b) for r in rows], color="k", lw=0.8,
                       label=f"MuJoCo C, {d['threads']} threads, {v}, batch {b}", **ls)
  ax[0].set(xlabel="worlds in the batch (5-robot chains)", ylabel="µs per control step (0.1 s simulated)",
            title="latency vs batch")
  ax[1].set(
    xlabel="robots in the chain", ylabel="µs per control step (0.1 s simulated)", title="latency vs chain length"
  )
  ax[1].set_xticks(range(1, 9))
  for a in ax:
    if a.get_legend_handles_labels()[0]:
      a.legend(fontsize=7)
  d0 = data[0]
  fig.suptitle(f"{d0['card']}, jax {d0['jax']}, mujoco {d0['mujoco']}, physics only", fontsize=9)
  out = paths[0].with_suffix(".png")
  fig.savefig(out, dpi=110)
  plt.close(fig)
  return [out]


if __name__ == "__main__":
  main()
