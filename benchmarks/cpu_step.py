"""Where a control step's time goes on the mujoco simulator: physics, learning, coupling.

Not a test. For each experiment (the default run, one 5-10 run, the paper grid) and thread
count, in one call:

  physics    the host side of the engine's physics callback alone, on its own Batches: load
             the rows, command the wheels (random commands: driven chains, as in a run),
             `substeps` mj_steps per world, read sensors and positions, check for failure;
             the groups one after another, as the program does; µs per control step
  learning   `runs.act` + `runs.learn` of every run, in one jitted scan over control steps
             with random sensors instead of physics (no callback), and `runs.log` every
             log_every steps: µs per control step
  engine     the whole program: a chunk of control steps, physics through the callback
  coupling   engine − physics − learning: the program's own work outside both (freezing,
             binning, the chunk's bookkeeping) and the callback's dispatch

Each figure is the median of --repeats timings of --steps control steps, after one warm-up.

  python benchmarks/cpu_step.py                                  # results/bench/cpu_step_<cpu>.json
  python benchmarks/cpu_step.py --experiments grid --threads 1,2,16
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).parent))
import common  # noqa: E402

EXPERIMENTS = {
    "default": ("configs/default.toml", []),
    "single_5_10": ("configs/paper.toml", ["robots=[5]", 'control=["split"]', "seeds=1"]),
    "grid": ("configs/paper.toml", []),
}


def _time(fn, repeats: int) -> float:
  fn()
  times = []
  for _ in range(repeats):
    t0 = time.perf_counter()
    fn()
    times.append(time.perf_counter() - t0)
  return float(np.median(times))


def measure(name: str, threads: int, steps: int, repeats: int) -> dict:
  import jax
  import jax.numpy as jnp
  from pimax import config
  from pimax.engine import api, program, runs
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

  # learning alone, per program: act + learn (+ log) in a scan, random sensors
  learn_s = 0.0
  for flat, params in zip(engine.flats, engine.params):
    p = jax.tree.map(np.asarray, params)
    p = runs.RunParams(**{k: jnp.asarray(getattr(p, k)) for k in runs.RunParams.__dataclass_fields__})
    st = runs.init(flat, exp, p, jnp.zeros(flat.wheels))
    log_every = exp.metrics.log_every

    def body(st, xs):
      sens, k = xs
      cmd, carry = runs.act(flat, st)
      st, _, _ = runs.learn(flat, exp, p, st, sens, jnp.zeros((flat.runs, 2)), jnp.zeros(flat.runs, bool), carry)
      st = jax.lax.cond((k + 1) % log_every == 0, lambda s: runs.log(flat, exp, s), lambda s: s, st)
      return st, cmd[0]

    fn = jax.jit(lambda st, xs: jax.lax.scan(body, st, xs))
    xs = (jnp.asarray(np.random.default_rng(0).uniform(-1, 1, (steps, flat.wheels)), jnp.float32),
          jnp.arange(steps))
    learn_s += _time(lambda: jax.block_until_ready(fn(st, xs)), repeats)
  row["learning_us"] = learn_s / steps * 1e6

  # the whole program
  state = [engine.init()]

  def chunk():
    state[0], _ = engine.advance(state[0])
    jax.block_until_ready([s.t for s in state[0].runs])
  row["engine_us"] = _time(chunk, repeats) / steps * 1e6
  row["coupling_us"] = row["engine_us"] - row["physics_us"] - row["learning_us"]
  row["projected_wall_s_at_1e6_steps"] = row["engine_us"] * 1e-6 * 1e6
  print(f"{name:<12} threads {threads:>2}: engine {row['engine_us']:8.0f} µs  physics {row['physics_us']:8.0f}  "
        f"learning {row['learning_us']:7.0f}  coupling {row['coupling_us']:7.0f}", flush=True)
  return row


def main():
  ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("--experiments", default="default,single_5_10,grid")
  ap.add_argument("--threads", default="1,2")
  ap.add_argument("--steps", type=int, default=1000, help="control steps per timing (one chunk: a program call has a fixed cost, which a short chunk would overstate)")
  ap.add_argument("--repeats", type=int, default=3)
  ap.add_argument("--out", type=pathlib.Path, default=None)
  args = ap.parse_args()
  rows = [measure(name, int(t), args.steps, args.repeats)
          for t in args.threads.split(",") for name in args.experiments.split(",")]
  data = dict(common.provenance(), rows=rows)
  cpu = data["machine"]["cpu"]["model"].replace(" ", "_").replace("(R)", "").replace("/", "_")
  out = common.write(args.out or common.ROOT / "results" / "bench" / f"cpu_step_{cpu}.json", data)
  print(f"wrote {out}")


if __name__ == "__main__":
  main()
