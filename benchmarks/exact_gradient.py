"""The rule's update with the exact gradient against the paper's, per call of a vmapped batch of
controllers as the study's grid holds them (docs/method.md §7), interleaved in one process.

  python -m benchmarks.exact_gradient              # results/bench/exact_gradient_<cpu>.json

Batches: 144 combined controllers of 16 states (1-1, 3-3, 5-5 × 16 seeds) and 288 split ones of
4 states (1-2, 3-6, 5-10 × 16 seeds); each timed as `scan` over ``--steps`` updates in one jitted
call (the engine's pattern), the median of ``--repeats``, paper and exact alternating. Also: the
largest condition number of I - Q + 1 1^T and the largest float32-float64 difference of the exact
gradient, over the same random models (learned models are in results/paper/optimum's sources).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from benchmarks import common


def _batch(rng, k: int, s: int):
  import jax.numpy as jnp

  from pimax.core import rule
  st = rule.init(s, s)
  stack = lambda x: jnp.broadcast_to(x, (k,) + x.shape)
  delta = rng.dirichlet(np.full(s, 0.3), (k, s, s)).astype(np.float32)
  return rule.LearnerState(p=stack(st.p), delta=jnp.asarray(delta), alpha=jnp.asarray(rng.dirichlet(np.ones(s), (k, s)),
                                                                                      jnp.float32),
                           n=jnp.full((k,), 1000, jnp.int32), n_sa=jnp.full((k, s, s), 10, jnp.int32))


def measure(k: int, s: int, steps: int, repeats: int) -> dict:
  import jax
  import jax.numpy as jnp

  from pimax.core import rule
  rng = np.random.default_rng(s)
  st = _batch(rng, k, s)
  xs = jnp.asarray(rng.integers(0, s, (steps, k, 3)), jnp.int32)

  def program(gradient):
    up = jax.vmap(lambda c, x: rule.update(c, x[0], x[1], x[2], jnp.float32(1e-3), gradient=gradient))
    return jax.jit(lambda st: jax.lax.scan(lambda c, x: (up(c, x), None), st, xs)[0])

  fns = {g: program(g) for g in ("paper", "exact")}
  for f in fns.values():
    jax.block_until_ready(f(st))
  times = {g: [] for g in fns}
  for _ in range(repeats):
    for g, f in fns.items():
      t = time.perf_counter()
      jax.block_until_ready(f(st))
      times[g].append((time.perf_counter() - t) / steps * 1e6)
  q = jax.vmap(rule.transition)(st.alpha, st.delta)
  m = np.eye(s)[None] - np.asarray(q, np.float64) + 1.0
  with jax.enable_x64(True):
    g64 = np.asarray(
      jax.vmap(rule.exact_gradient)(jnp.asarray(st.delta, jnp.float64), jnp.asarray(st.alpha, jnp.float64))
    )
  g32 = np.asarray(jax.vmap(rule.exact_gradient)(st.delta, st.alpha), np.float64)
  med = {g: float(np.median(v)) for g, v in times.items()}
  return dict(controllers=k, states=s, steps=steps, repeats=repeats, paper_us_per_update_batch=med["paper"],
              exact_us_per_update_batch=med["exact"], exact_over_paper=med["exact"] / med["paper"],
              all_us=times, max_condition_number=float(np.linalg.cond(m).max()),
              max_rel_float32_float64=float((np.abs(g32 - g64).max(axis=(1, 2)) / np.abs(g64).max(axis=(1, 2))).max()))


def main():
  ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("--steps", type=int, default=500)
  ap.add_argument("--repeats", type=int, default=5)
  ap.add_argument("--out", default=None)
  args = ap.parse_args()
  res = dict(common.provenance(), batches=[measure(144, 16, args.steps, args.repeats),
                                           measure(288, 4, args.steps, args.repeats)])
  cpu = res["machine"]["cpu"]["model"].replace("(R)", "").replace(" ", "_").replace("/", "_")
  out = common.new_path(args.out or common.ROOT / "results" / "bench" / f"exact_gradient_{cpu}.json")
  out.write_text(json.dumps(res, indent=2) + "\n")
  for b in res["batches"]:
    print(
      f"{b['controllers']} x S={b['states']}: paper {b['paper_us_per_update_batch']:.0f} us, exact "
      f"{b['exact_us_per_update_batch']:.0f} us ({b['exact_over_paper']:.2f}x); "
      f"cond <= {b['max_condition_number']:.0f}, "
      f"float32 vs 64 <= {b['max_rel_float32_float64']:.1e}"
    )
  print(f"wrote {out}")


if __name__ == "__main__":
  main()
