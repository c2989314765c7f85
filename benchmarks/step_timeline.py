"""A MuJoCo C control step on a timeline, per CPU device: where the time goes before choosing
how to overlap it.

Not a test. The experiment's engine on --devices CPU devices (`pimax run`'s layout: a Batch per
device on threads / devices threads each), one chunk to compile, then one timed chunk with the
physics callback wrapped (no hook in pimax itself: the benchmark replaces `sim_mujoco._step`
and each Batch by timing proxies). Per device and per control step it records the callback's
entry and exit and the `Batch.step` inside it, and derives:

  callback_us     the whole host callback of one group (entry to exit)
  batch_us        `Batch.step` inside it (the GIL released: MuJoCo's own threads)
  gil_us          the rest of the callback: NumPy loads, checks and copies with the GIL held
  between_us      from a device's last callback exit of one control step to its first entry
                  of the next: its XLA work (act, learn, coupling), its Batch threads idle
  overlap         the share of a device's callback time during which another device was also in
                  its callback (devices stepping their physics at once)
  gil_wait_share  the share of all GIL-held callback time that ran while another device's
                  callback was also holding the GIL: an upper bound of the GIL's serialisation

  python -m benchmarks.step_timeline                          # the grid on pimax's own device count
  python -m benchmarks.step_timeline --devices 4 --threads 16
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import os
import time

import numpy as np

from benchmarks import common


class _TimedBatch:
  """A Batch whose `step` is timed into ``log`` (everything else forwarded)."""

  def __init__(self, batch, log, dev):
    self._b, self._log, self._dev = batch, log, dev

  def step(self, *a, **kw):
    t = time.perf_counter()
    try:
      return self._b.step(*a, **kw)
    finally:
      self._log.append(("batch", self._dev, t, time.perf_counter()))

  def __getattr__(self, name):
    return getattr(self._b, name)


def _intervals(log, kind):
  by = collections.defaultdict(list)
  for k, dev, t0, t1 in log:
    if k == kind:
      by[dev].append((t0, t1))
  return {d: sorted(v) for d, v in by.items()}


def _overlap(mine, others) -> float:
  """The length of ``mine``'s intervals covered by any of ``others``."""
  total = 0.0
  for a0, a1 in mine:
    for b0, b1 in others:
      lo, hi = max(a0, b0), min(a1, b1)
      if hi > lo:
        total += hi - lo
  return total


def measure(config: str, devices: int, threads: int, steps: int, groups_per_step: int | None = None) -> dict:
  import jax

  from pimax import config as cfg
  from pimax.engine import sim_mujoco
  exp = cfg.load(common.ROOT / config, [f"chunk={steps}", f"steps={4 * steps}", f"checkpoint_every={4 * steps}",
                                        "keep_period=0"])
  engine = common.c_engine(exp, devices, threads)
  state = engine.init()
  state, _ = engine.advance(state)  # compile
  jax.block_until_ready([s.t for s in state.runs])
  log: list = []
  for w in engine.worlds:
    for dev, v in list(w.host.views.items()):
      w.host.views[dev] = dataclasses.replace(v, batch=_TimedBatch(v.batch, log, dev))
  plain = sim_mujoco._step

  def timed(host, dev, *args):
    t = time.perf_counter()
    try:
      return plain(host, dev, *args)
    finally:
      log.append(("callback", dev, t, time.perf_counter()))
  sim_mujoco._step = timed
  try:
    t0 = time.perf_counter()
    state, _ = engine.advance(state)
    jax.block_until_ready([s.t for s in state.runs])
    wall = time.perf_counter() - t0
  finally:
    sim_mujoco._step = plain
  groups = len(engine.worlds)
  calls, batches = _intervals(log, "callback"), _intervals(log, "batch")
  per_dev = {}
  gil_all, gil_shared = 0.0, 0.0
  gil = {}
  for d, cs in calls.items():  # the GIL-held parts: each callback less its Batch.step
    bs = batches.get(d, [])
    parts = []
    for (c0, c1) in cs:
      inner = [(b0, b1) for b0, b1 in bs if c0 <= b0 and b1 <= c1]
      edges = [c0] + [x for b in inner for x in b] + [c1]
      parts += [(edges[i], edges[i + 1]) for i in range(0, len(edges), 2)]
    gil[d] = parts
  for d, cs in calls.items():
    cb = np.array([c1 - c0 for c0, c1 in cs]) * 1e6
    bt = np.array([b1 - b0 for b0, b1 in batches.get(d, [])]) * 1e6
    steps_here = [cs[i:i + groups] for i in range(0, len(cs), groups)]
    between = [(nxt[0][0] - cur[-1][1]) * 1e6 for cur, nxt in zip(steps_here, steps_here[1:], strict=False)]
    others = [iv for e, v in calls.items() if e != d for iv in v]
    own_gil = sum(b - a for a, b in gil[d])
    shared = _overlap(gil[d], [iv for e, v in gil.items() if e != d for iv in v])
    gil_all += own_gil
    gil_shared += shared
    per_dev[str(d)] = dict(
      callbacks=len(cs),
      callback_us=float(cb.mean()),
      batch_us=float(bt.mean()) if len(bt) else 0.0,
      gil_us=float(own_gil / len(cs) * 1e6),
      between_us=float(np.median(between)) if between else None,
      overlap=float(_overlap(cs, others) / max(sum(c1 - c0 for c0, c1 in cs), 1e-12)),
    )
  row = dict(config=config, runs=len(exp.runs()), devices=devices, threads=threads, steps=steps, groups=groups,
             us_per_control_step=wall / steps * 1e6, per_device=per_dev,
             gil_wait_share=float(gil_shared / gil_all) if gil_all else 0.0)
  print(f"{config} on {devices} device(s), {threads} threads: {row['us_per_control_step']:,.0f} µs a control step; "
        f"GIL-held callback time overlapping another's: {row['gil_wait_share']:.0%}", flush=True)
  for d, r in per_dev.items():
    print(f"  device {d}: callback {r['callback_us']:6.0f} µs (Batch.step {r['batch_us']:6.0f}, GIL-held "
          f"{r['gil_us']:4.0f}) x {groups} groups; between control steps {r['between_us'] or 0:6.0f} µs; "
          f"overlapping another device's callback {r['overlap']:.0%}", flush=True)
  return row


def main():
  ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("--config", default="configs/paper.toml")
  ap.add_argument("--devices", type=int, default=None, help="CPU devices (default: what pimax run picks)")
  ap.add_argument("--threads", type=int, default=None, help="MuJoCo C threads in all (default: every core)")
  ap.add_argument("--steps", type=int, default=200, help="control steps of the timed chunk")
  args = ap.parse_args()
  from pimax import config as cfg
  from pimax import machine
  threads = args.threads or machine.usable_cores()
  devices = args.devices or machine.cpu_devices(len(cfg.load(common.ROOT / args.config).runs()), threads)
  os.environ["XLA_FLAGS"] = (
    os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={devices}"
  ).strip()
  row = measure(args.config, devices, threads, args.steps)
  data = dict(common.provenance(), rows=[row])
  print(f"wrote {common.write(common.ROOT / 'results' / 'bench' / f'step_timeline_{common.cpu_name()}.json', data)}")


if __name__ == "__main__":
  main()
