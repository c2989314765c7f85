"""Where a control step's time goes on the mujoco simulator: physics, learning, coupling.

Not a test. For each experiment (the default run, one 5-10 run, the paper grid) and thread
count, in one call:

  physics    the host side of the engine's physics callback alone, on its own Batches: load
             the rows, command the wheels (random commands: driven chains, as in a run),
             `substeps` mj_steps per world, read sensors and positions, check for failure;
             the groups one after another, as the program does; µs per control step
  learning   `runs.act` + `runs.learn` of every run, in one jitted scan over control steps
             with random sensors instead of physics (no callback), and `runs.log` every
             log_every steps, each CPU device learning its own runs: µs per control step
  engine     the whole program: a chunk of control steps, physics through the callback
  coupling   engine − physics − learning: the program's own work outside both (freezing,
             binning, the chunk's bookkeeping) and the callback's dispatch

"coupling", broken down (each measured, not derived, except where it says "−"):

  batch_us           within physics: `Batch.step` alone (the C engine and the Batch's threads)
  batch_1thread_us   the same worlds' `Batch.step` on Batches of one thread each: what the
                     Batches' thread hand-over costs or saves
  host_numpy_us      physics − batch_us: the callback's NumPy work on the host (rows in and
                     out, commands, the failure checks, sensors, positions)
  noop_program_us    the whole program with the callback's body a no-op (rows passed through,
                     zero sensors): learning + XLA's work outside act/learn + the dispatch
  dispatch_us        a scan of the same length whose body is only the callback, a no-op: the
                     callback's dispatch and its buffers, per control step
  xla_outside_us     noop_program − learning − dispatch: binning, metrics, records, freezing,
                     the chunk's bookkeeping
  in_program_us      engine − noop_program − physics: what the host work costs more inside
                     the program than alone (the thread it runs on, caches)
  learning_cores_us  {cores: µs}: the learning alone with the process pinned (`taskset`) to
                     1 core and to 2 (what a second core gives XLA's CPU backend), or to
                     each of --learning-cores

Each figure is the median of --repeats timings of --steps control steps, after one warm-up.

  python -m benchmarks.cpu_step                                  # results/bench/cpu_step_<cpu>.json
  python -m benchmarks.cpu_step --experiments grid --threads 1,2,16
  python -m benchmarks.cpu_step --experiments grid --threads 16 --learning-cores 1,2,4,8,16   # a 16-core host
  python -m benchmarks.cpu_step --experiments single_5_10,single_5_10_exact   # what the exact gradient costs
  XLA_FLAGS=--xla_force_host_platform_device_count=2 python -m benchmarks.cpu_step --experiments grid --threads 1

With several CPU devices (the last line: 2 devices of 1 thread each, what `pimax run` picks for
the grid on 2 cores) only engine_us, learning_us and dispatch_us compare with one device's:
physics_us and batch_us step every device's Batches one after another.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import time

import numpy as np

from benchmarks import common

EXPERIMENTS = {
    "default": ("configs/default.toml", []),
    "single_5_10": ("configs/paper.toml", ["robots=[5]", 'control=["split"]', "seeds=1"]),
    "grid": ("configs/paper.toml", []),
}
EXACT = 'learning.gradient="exact"'  # docs/method.md §7: the same experiments with the exact gradient
EXPERIMENTS.update({f"{k}_exact": (path, sets + [EXACT]) for k, (path, sets) in list(EXPERIMENTS.items())})


def _time(fn, repeats: int) -> float:
  fn()
  times = []
  for _ in range(repeats):
    t0 = time.perf_counter()
    fn()
    times.append(time.perf_counter() - t0)
  return float(np.median(times))


def measure(name: str, threads: int, steps: int, repeats: int, learning_cores=(1, 2)) -> dict:
  import jax

  from pimax import config
  from pimax.engine import api, program
  path, sets = EXPERIMENTS[name]
  exp = config.load(common.ROOT / path, sets + [f"chunk={steps}", f"steps={4 * steps}",
                                                f"checkpoint_every={4 * steps}", "keep_period=0"])
  plan = api.make_plan(exp)
  engine = program.build(plan, threads=threads)
  row = dict(experiment=name, config=path, sets=sets, runs=len(plan.runs), robots=sum(r.robots for r in plan.runs),
             simulator=plan.simulator, threads=threads, steps=steps, repeats=repeats)

  # physics alone: the callback's host work for every group, as the program calls it, the wheels
  # driven by random commands (driven chains cost more than resting ones)
  from pimax.engine import sim_mujoco
  rng = np.random.default_rng(0)
  groups = []
  for w in engine.worlds:
    for dev, v in w.host.views.items():
      n = v.state.shape[0]
      rows = np.ascontiguousarray(v.state).view(np.uint32).copy()
      outs = (np.empty_like(rows), np.empty((n, 2 * w.spec.n_robots), np.float32),
              np.empty((n, w.spec.n_robots, 2), np.float32), np.empty(n, bool))
      cmds = rng.uniform(-1, 1, (steps, n, 2 * w.spec.n_robots)).astype(np.float32)
      groups.append((w.host, dev, rows, cmds, np.zeros(n, bool), outs))

  def physics():
    for k in range(steps):
      for host, dev, rows, cmds, frozen, outs in groups:
        sim_mujoco._step(host, dev, rows, cmds[k], frozen, *outs)
        rows[...] = outs[0]
  row["physics_us"] = _time(physics, repeats) / steps * 1e6
  row["batch_threads"] = [v.batch.nthread if hasattr(v.batch, "nthread") else None
                          for w in engine.worlds for v in w.host.views.values()]
  row["batch_us"] = _time_batches(engine, steps, repeats, one_thread=False)
  row["batch_1thread_us"] = _time_batches(engine, steps, repeats, one_thread=True)
  row["host_numpy_us"] = row["physics_us"] - row["batch_us"]

  # learning alone, per program: act + learn (+ log) in a scan, random sensors
  learn_s = _learning_s(engine, exp, steps, repeats)
  row["learning_us"] = learn_s / steps * 1e6

  # the whole program
  state = [engine.init()]

  def chunk():
    state[0], _ = engine.advance(state[0])
    jax.block_until_ready([s.t for s in state[0].runs])
  row["engine_us"] = _time(chunk, repeats) / steps * 1e6
  row["coupling_us"] = row["engine_us"] - row["physics_us"] - row["learning_us"]

  # the program with the callback's body a no-op, and the callback alone in a scan
  real = sim_mujoco._step

  def noop(host, dev, rows, commands, frozen, out_rows, out_sensors, out_positions, out_bad):
    out_rows[...] = rows
    out_sensors[...] = 0.0
    out_positions[...] = 0.0
    out_bad[...] = False

  sim_mujoco._step = noop
  try:
    hollow = program.build(plan, threads=threads)
    state = [hollow.init()]

    def hollow_chunk():
      state[0], _ = hollow.advance(state[0])
      jax.block_until_ready([s.t for s in state[0].runs])
    row["noop_program_us"] = _time(hollow_chunk, repeats) / steps * 1e6
    row["dispatch_us"] = _time_dispatch(hollow, steps, repeats)
  finally:
    sim_mujoco._step = real
  row["xla_outside_us"] = row["noop_program_us"] - row["learning_us"] - row["dispatch_us"]
  row["in_program_us"] = row["engine_us"] - row["noop_program_us"] - row["physics_us"]
  row["learning_cores_us"] = {str(c): _pinned_learning(name, c, steps, repeats) for c in learning_cores
                              if c <= len(os.sched_getaffinity(0))}
  row["projected_wall_s_at_1e6_steps"] = row["engine_us"] * 1e-6 * 1e6
  print(f"{name:<12} threads {threads:>2}: engine {row['engine_us']:8.0f} µs  physics {row['physics_us']:8.0f}  "
        f"learning {row['learning_us']:7.0f}  coupling {row['coupling_us']:7.0f}", flush=True)
  return row


def _time_batches(engine, steps: int, repeats: int, one_thread: bool) -> float:
  """µs per control step of `Batch.step` alone (substeps of every world of every group), on
  fresh Batches of the engine's worlds: of its thread count, or of one thread each."""
  import mujoco
  from mujoco import batch as mj_batch
  rng = np.random.default_rng(1)
  work = []
  for w in engine.worlds:
    for v in w.host.views.values():
      n = v.state.shape[0]
      b = mj_batch.Batch(w.mj_model, n, 1 if one_thread else max(1, getattr(v.batch, "nthread", 1)),
                         persistent=True)
      b.reset()
      ctrl = b.bind("ctrl")
      cmds = rng.uniform(-1, 1, (steps,) + ctrl.shape) * v.v_max
      work.append((b, ctrl, cmds, w.host.substeps))

  def run():
    for k in range(steps):
      for b, ctrl, cmds, substeps in work:
        ctrl[...] = cmds[k]
        b.step(None, nstep=substeps)
  del mujoco
  return _time(run, repeats) / steps * 1e6


def _time_dispatch(engine, steps: int, repeats: int) -> float:
  """µs per control step of a scan whose body is only the engine's physics callback (a no-op
  body), on the program's own buffers."""
  import jax
  import jax.numpy as jnp
  from jax.sharding import PartitionSpec as P

  from pimax.engine import sim_mujoco
  worlds = engine.worlds

  def local(datas):
    def body(datas, _):
      cmds = tuple(
        jnp.zeros((d.shape[0], 2 * w.spec.n_robots), jnp.float32) for w, d in zip(worlds, datas, strict=False)
      )
      frozen = tuple(jnp.zeros((d.shape[0],), bool) for d in datas)
      return tuple(o.data for o in sim_mujoco.SIMULATOR.advance(worlds, None, datas, cmds, frozen)), None
    return jax.lax.scan(body, datas, None, length=steps)[0]

  fn = jax.jit(jax.shard_map(local, mesh=engine.mesh, in_specs=P("runs"), out_specs=P("runs"), check_vma=False))
  state = [engine.init().physics]

  def go():
    state[0] = jax.block_until_ready(fn(state[0]))
  return _time(go, repeats) / steps * 1e6


def _pinned_learning(name: str, cores: int, steps: int, repeats: int) -> float:
  """The learning alone (`--learning-only`) in a process pinned to the first ``cores`` cores."""
  cpus = sorted(os.sched_getaffinity(0))[:cores]
  cmd = [
    "taskset",
    "-c",
    ",".join(map(str, cpus)),
    sys.executable,
    "-m",
    "benchmarks.cpu_step",
    "--learning-only",
    name,
    "--steps",
    str(steps),
    "--repeats",
    str(repeats),
  ]
  out = subprocess.run(cmd, capture_output=True, text=True, check=True, cwd=common.ROOT).stdout
  return json.loads(out.strip().splitlines()[-1])["learning_us"]


def learning_only(name: str, steps: int, repeats: int) -> dict:
  """The learning alone of one experiment (as in `measure`), for a pinned process."""
  from pimax import config
  from pimax.engine import api, program
  path, sets = EXPERIMENTS[name]
  exp = config.load(common.ROOT / path, sets + [f"chunk={steps}", f"steps={4 * steps}",
                                                f"checkpoint_every={4 * steps}", "keep_period=0"])
  engine = program.build(api.make_plan(exp), threads=1)
  return dict(learning_us=_learning_s(engine, exp, steps, repeats) / steps * 1e6)


def _learning_s(engine, exp, steps: int, repeats: int) -> float:
  """Seconds for ``steps`` control steps of every program's learning alone, each device
  learning its own runs (`shard_map`, as the program does), on random sensors."""
  import jax
  import jax.numpy as jnp
  from jax.sharding import PartitionSpec as P

  from pimax.engine import runs
  smap = lambda f, n_in: jax.jit(jax.shard_map(f, mesh=engine.mesh, in_specs=(P("runs"),) * n_in,
                                               out_specs=P("runs"), check_vma=False))
  devices = engine.mesh.size
  learn_s = 0.0
  log_every = exp.metrics.log_every
  for flat, params in zip(engine.flats, engine.params, strict=False):
    st = smap(lambda p, flat=flat: runs.init(flat, exp, p, jnp.zeros(flat.wheels)), 1)(params)

    def body(st, xs, flat=flat, p=None):
      sens, k = xs
      cmd, carry = runs.act(flat, st)
      st, _, _ = runs.learn(flat, exp, p, st, sens, jnp.zeros((flat.runs, 2)), jnp.zeros(flat.runs, bool), carry)
      st = jax.lax.cond((k + 1) % log_every == 0, lambda s: runs.log(flat, exp, s), lambda s: s, st)
      return st, cmd[0]

    def local(p, st, sens, body=body):
      return jax.lax.scan(lambda c, xs: body(c, xs, p=p), st, (sens[0], jnp.arange(steps)))

    fn = smap(local, 3)
    # per device (steps, its wheels) of random sensors, stacked along the device axis
    sens = jnp.asarray(np.random.default_rng(0).uniform(-1, 1, (devices, steps, flat.wheels)), jnp.float32)
    learn_s += _time(lambda fn=fn, st=st, sens=sens, params=params: jax.block_until_ready(fn(params, st, sens)),
                     repeats)
  return learn_s


def main():
  ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("--experiments", default="default,single_5_10,grid")
  ap.add_argument("--threads", default="1,2")
  ap.add_argument(
    "--steps",
    type=int,
    default=1000,
    help="control steps per timing (one chunk: a program call has a fixed cost, which a short chunk would overstate)",
  )
  ap.add_argument("--repeats", type=int, default=5)
  ap.add_argument(
    "--learning-cores",
    default="1,2",
    help="core counts the pinned learning is timed on (those above the cores this process may use are skipped)",
  )
  ap.add_argument("--learning-only", default=None, metavar="EXPERIMENT", help=argparse.SUPPRESS)
  ap.add_argument("--out", type=pathlib.Path, default=None)
  args = ap.parse_args()
  if args.learning_only:
    print(json.dumps(learning_only(args.learning_only, args.steps, args.repeats)))
    return
  cores = tuple(int(c) for c in args.learning_cores.split(","))
  rows = [measure(name, int(t), args.steps, args.repeats, cores)
          for t in args.threads.split(",") for name in args.experiments.split(",")]
  data = dict(common.provenance(), rows=rows)
  cpu = data["machine"]["cpu"]["model"].replace(" ", "_").replace("(R)", "").replace("/", "_")
  out = common.write(args.out or common.ROOT / "results" / "bench" / f"cpu_step_{cpu}.json", data)
  print(f"wrote {out}")


if __name__ == "__main__":
  main()
