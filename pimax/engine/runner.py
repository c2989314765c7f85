"""The host loop: build cohorts, advance them chunk by chunk, checkpoint, write results.

The loop between chunks only logs, checkpoints and drives the progress bar;
all the work is in each cohort's jitted chunk program.

Layout of a results directory:
  config.json       fully resolved experiment + layout (device count, runs per cohort) + parent
  checkpoints/      orbax CheckpointManager, one step per checkpoint
  summary.csv       one row per run
  cohort_<i>.npz    time series of cohort i (keys: see `write_results`)
  intrinsic_pi.png  intrinsic PI over time, one panel per cohort
"""

from __future__ import annotations

import csv
import json
import math
import pathlib
import shutil
import sys
import dataclasses
import time

import jax
import numpy as np
import orbax.checkpoint as ocp
from tqdm import tqdm

from pimax import config as cfg, maps, rule
from pimax.engine import cohort as co
from pimax.engine.fused import Fused


class ResumeError(ValueError):
  pass


def layout(cohorts: list[co.Cohort], fused: "Fused | None" = None) -> dict:
  """What bitwise reproducibility depends on: backend, devices, processes, runs per cohort, and
  which cohorts share an MJX batch (the fused program) or "per-cohort"."""
  return dict(backend=jax.default_backend(), device_count=jax.device_count(),
              process_count=jax.process_count(),
              cohorts=[dict(label=c.label, runs=c.size, padded=c.padded) for c in cohorts],
              program=fused.description if fused is not None else "per-cohort")


def host(tree, n: int | None = None):
  """Global (possibly sharded, possibly multi-host) arrays as NumPy, the first n runs only."""
  if jax.process_count() > 1:
    from jax.experimental import multihost_utils
    tree = multihost_utils.process_allgather(tree, tiled=True)
  return jax.tree.map(lambda x: np.asarray(x)[:n] if n is not None else np.asarray(x), tree)


def is_writer() -> bool:
  return jax.process_index() == 0


def _manager(out: pathlib.Path, exp: cfg.Experiment) -> ocp.CheckpointManager:
  opts = ocp.CheckpointManagerOptions(max_to_keep=exp.keep_checkpoints, create=True,
                                      enable_async_checkpointing=True)
  return ocp.CheckpointManager((out / "checkpoints").absolute(), options=opts)


def _diff(a: dict, b: dict, prefix="") -> list[str]:
  out = []
  for k in sorted(set(a) | set(b)):
    if isinstance(a.get(k), dict) and isinstance(b.get(k), dict):
      out += _diff(a[k], b[k], prefix + k + ".")
    elif a.get(k) != b.get(k):
      out.append(f"{prefix}{k}: {a.get(k)!r} -> {b.get(k)!r}")
  return out


def _parse_from(spec: str):
  if "@" in spec:
    d, s = spec.rsplit("@", 1)
    try:
      return pathlib.Path(d), int(s)
    except ValueError:
      raise cfg.ConfigError(f"--from {spec!r}: the part after @ must be a step number")
  return pathlib.Path(spec), None


class Experiment:
  """An experiment bound to its results directory."""

  def __init__(self, exp: cfg.Experiment, out: pathlib.Path, quiet: bool = False):
    self.exp, self.out, self.quiet = exp, pathlib.Path(out), quiet
    self.timing = dict(wall_s=0.0, steps=0, cohort_s=[])
    self.runs = co.expand(exp)
    self.mesh = co.make_mesh()
    self.cohorts = [co.Cohort.build(exp, runs, self.mesh) for runs in co.group(self.runs).values()]
    self.fused = Fused(self.cohorts) if exp.fuse and len(self.cohorts) > 1 else None
    self.layout = layout(self.cohorts, self.fused)

  # ------------------------------------------------------------ starting
  def fresh_states(self):
    return [c.init_state() for c in self.cohorts]

  def branch_states(self, parent_dir: pathlib.Path, step: int | None, fresh_physics: bool = False,
                    combine_split: bool = False):
    """Initial states copied from the matching runs of a parent experiment's checkpoint.

    With ``combine_split`` each combined controller of robot i is the product of the parent's
    split controllers of that robot's wheels (`maps.combined_from_split`); the seeded policies
    and their intrinsic PI are written to seed.npz for the summary.
    """
    parent_cfg = json.loads((parent_dir / "config.json").read_text())
    pexp = cfg.from_dict(parent_cfg["experiment"])
    parent = Experiment(pexp, parent_dir, quiet=True)
    pstep, saved = parent.load_checkpoint(step)
    saved = [host(sv) for sv in saved]
    single_point = len(pexp.physics_points()) == 1
    key_of = lambda run, control: ((run.robots, control, run.bins, run.seed) if single_point
                                   else (run.robots, control, run.bins, run.seed, run.match_key()[4]))
    by_key = {}
    for c, sv in zip(parent.cohorts, saved):
      for j, run in enumerate(c.runs):
        by_key[key_of(run, run.control)] = (sv, j)
    states, seeded = [], {}
    combine = jax.jit(jax.vmap(maps.combined_from_split))
    for i, c in enumerate(self.cohorts):
      init = host(c.to_saveable(c.init_state()))
      for j, run in enumerate(c.runs):
        key = key_of(run, "split" if combine_split else run.control)
        if key not in by_key:
          raise cfg.ConfigError(
              f"--from {parent_dir}: run robots={run.robots} control={run.control!r} bins={run.bins} "
              f"seed={run.seed} physics={run.physics} has no match"
              f"{' among its split runs' if combine_split else ''} in the parent")
        sv, pj = by_key[key]
        learner = {k: v[pj] for k, v in sv["learner"].items()}
        s = sv["s"][pj]
        if combine_split:
          split = rule.LearnerState(**learner)
          pick = lambda sl: jax.tree.map(lambda x: x[sl], split)
          learner = {k: np.asarray(v) for k, v in
                     dataclasses.asdict(combine(pick(slice(0, None, 2)), pick(slice(1, None, 2)))).items()}
          s = maps.joint_index(s[0::2], s[1::2], run.bins)
        init["learner"] = {k: _set_row(init["learner"][k], j, learner[k]) for k in init["learner"]}
        init["s"] = _set_row(init["s"], j, s)
        for k in ("key",) + (() if fresh_physics else ("physics",)):
          init[k] = _set_row(init[k], j, sv[k][pj])
      states.append(c.from_saveable(init))
      if combine_split:
        pi = jax.vmap(jax.vmap(rule.intrinsic_pi))(states[-1].learner)
        seeded[f"alpha_{i}"] = init["learner"]["alpha"][:c.size]
        seeded[f"intrinsic_pi_{i}"] = host(pi, c.size)
    if seeded and is_writer():
      self.out.mkdir(parents=True, exist_ok=True)
      np.savez_compressed(self.out / "seed.npz", **seeded)
    return states, pstep

  # ------------------------------------------------------------ advancing
  def advance(self, states, inject=None) -> tuple[list, list, list | None]:
    """Every run one chunk further: the fused program, or each cohort's in turn.

    Returns (states, streams per cohort or None each, seconds per cohort or None when fused)."""
    if self.fused is not None:
      states, streams = self.fused.chunk(states, inject)
      jax.block_until_ready([s.t for s in states])
      return states, streams, None
    states, streams, seconds = list(states), [], []
    for i, c in enumerate(self.cohorts):
      t0 = time.perf_counter()
      states[i], ys = c.chunk(states[i], None if inject is None else inject[i])
      jax.block_until_ready(states[i].t)
      seconds.append(time.perf_counter() - t0)
      streams.append(ys)
    return states, streams, seconds

  # ---------------------------------------------------------- checkpoints
  def save(self, mngr, step: int, states):
    items = {f"cohort_{i}": c.to_saveable(s) for i, (c, s) in enumerate(zip(self.cohorts, states))}
    mngr.save(step, args=ocp.args.StandardSave(items))

  def load_checkpoint(self, step: int | None = None):
    mngr = _manager(self.out, self.exp)
    steps = mngr.all_steps()
    if not steps:
      raise ResumeError(f"{self.out}: no finished checkpoint to resume from")
    if step is None:
      step = max(steps)
    elif step not in steps:
      raise ResumeError(f"{self.out}: no checkpoint at step {step}; have {sorted(steps)}")
    template = {f"cohort_{i}": c.abstract_saveable() for i, c in enumerate(self.cohorts)}
    restored = mngr.restore(step, args=ocp.args.StandardRestore(template))
    mngr.close()
    return step, [restored[f"cohort_{i}"] for i in range(len(self.cohorts))]

  # ------------------------------------------------------------ the loop
  def run(self, states, start: int = 0, parent: dict | None = None, inject=None) -> list:
    exp = self.exp
    self.out.mkdir(parents=True, exist_ok=True)
    if start == 0 and is_writer():
      (self.out / "config.json").write_text(json.dumps(
          dict(experiment=exp.to_dict(), layout=self.layout, parent=parent), indent=2, sort_keys=True))
    mngr = _manager(self.out, exp)
    total_runs = len(self.runs)
    bar = tqdm(total=exp.steps, initial=start, unit="step", disable=self.quiet or not is_writer(), file=sys.stderr,
               desc=f"{exp.name} ({total_runs} runs, {len(self.cohorts)} cohorts)", dynamic_ncols=True)
    t_start, step = time.perf_counter(), start
    # Rates count from the end of the first chunk, which includes compilation.
    per_cohort, first = [0.0] * len(self.cohorts), True
    try:
      while step < exp.steps:
        states, streams, seconds = self.advance(states, inject)
        for i, ys in enumerate(streams):
          if ys is not None:
            self._keep_streams(i, ys)
        if seconds is not None and not first:
          per_cohort = [t + dt for t, dt in zip(per_cohort, seconds)]
        step += exp.chunk
        if first:
          first, t_warm, warm_step = False, time.perf_counter(), step
          bar.set_postfix_str(f"compiled in {t_warm - t_start:.0f} s")
        else:
          done = step - warm_step
          rate = f"{done * total_runs / (time.perf_counter() - t_warm):,.0f} run-steps/s"
          bar.set_postfix_str(rate if self.fused is not None else rate + " | " + " ".join(
              f"{c.label}:{done * c.size / max(t, 1e-9):,.0f}/s" for c, t in zip(self.cohorts, per_cohort)))
        bar.update(exp.chunk)
        if step % exp.checkpoint_every == 0 or step == exp.steps:
          self.save(mngr, step, states)
      mngr.wait_until_finished()
    finally:
      mngr.close()
      bar.close()
    self.timing = dict(wall_s=time.perf_counter() - t_start, steps=exp.steps - start,
                       cohort_s=per_cohort)
    return states

  def _keep_streams(self, i, streams):
    self._streams = getattr(self, "_streams", {})
    new = host(streams, self.cohorts[i].size)  # (sensors, centre position, actions)
    prev = self._streams.get(i)
    self._streams[i] = new if prev is None else tuple(np.concatenate([p, x], 1) for p, x in zip(prev, new))

  # ------------------------------------------------------------ results
  def write_results(self, states):
    """summary.csv, cohort_<i>.npz, intrinsic_pi.png.

    npz keys (r = runs of the cohort, C controllers, L = steps/log_every):
      run_index (r,), seed (r,), log_step (L,), intrinsic_pi (r, L, C),
      coverage_entropy (r, L), windowed_coverage (r, steps/coverage_window),
      traj_head (r, n, 2), traj_tail (r, n, 2) [NaN where not reached],
      recorded_pi, recorded_pi_mm (r, robots), coverage_counts (r, G*G),
      alpha (r, C, S, A), p (r, C, S), delta (r, C, S, A, S), n (r, C), n_sa (r, C, S, A),
      failed_at (r,); with metrics.streams: sensors (r, steps, 2 robots), centre_pos (r, steps, 2).
    """
    exp = self.exp
    rows, pi_logs = [], []
    seed_file = self.out / "seed.npz"
    seeded = dict(np.load(seed_file)) if seed_file.is_file() else {}
    for i, (c, st) in enumerate(zip(self.cohorts, states)):
      plug, mm = (np.array(x) for x in host(c.recorded_pi(st), c.size))
      a = host(c.to_saveable(st), c.size)
      pi_logs.append(a["pi_log"])
      failed = a["failed_at"] >= 0
      plug[failed], mm[failed] = np.nan, np.nan
      arrays = dict(
          run_index=np.array([r.index for r in c.runs]), seed=np.array([r.seed for r in c.runs]),
          log_step=np.arange(1, c.sizes["logs"] + 1) * exp.metrics.log_every,
          intrinsic_pi=a["pi_log"], coverage_entropy=a["cov_log"], windowed_coverage=a["win_log"],
          traj_head=a["traj_head"], traj_tail=a["traj_tail"], recorded_pi=plug, recorded_pi_mm=mm,
          coverage_counts=a["cov_counts"], failed_at=a["failed_at"], **a["learner"])
      streams = getattr(self, "_streams", {}).get(i)
      if streams is not None:
        arrays.update(sensors=streams[0], centre_pos=streams[1], actions=streams[2])
      if is_writer():
        np.savez_compressed(self.out / f"cohort_{i}.npz", **arrays)
      bound = math.log2(c.n_states)
      for j, run in enumerate(c.runs):
        pi = a["pi_log"][j]
        win = a["win_log"][j]
        rows.append(dict(
            run=run.index, cohort=i, label=c.label, robots=run.robots, control=run.control, bins=run.bins,
            seed=run.seed, **{f"physics.{k}": v for k, v in run.physics.items()},
            status="failed" if failed[j] else "ok", failed_at=int(a["failed_at"][j]) if failed[j] else "",
            intrinsic_pi_final=float(np.nanmean(pi[-1])) if not failed[j] else float("nan"),
            intrinsic_pi_bound=bound,
            recorded_pi=float(plug[j].mean()), recorded_pi_mm=float(mm[j].mean()),
            coverage_entropy_final=float(a["cov_log"][j][-1]),
            windowed_coverage_mean=float(np.nanmean(win)) if np.any(np.isfinite(win)) else float("nan"),
        ))
        if f"alpha_{i}" in seeded:  # combined-from-split: how far the policy moved, PI before
          rows[-1]["l2_from_seed"] = float(np.mean(np.linalg.norm(
              (a["learner"]["alpha"][j] - seeded[f"alpha_{i}"][j]).reshape(c.n_ctrl, -1), axis=1)))
          rows[-1]["intrinsic_pi_seed"] = float(np.mean(seeded[f"intrinsic_pi_{i}"][j]))
    n_failed = sum(r["status"] == "failed" for r in rows)
    if not is_writer():
      return rows, n_failed
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with open(self.out / "summary.csv", "w", newline="") as f:
      w = csv.DictWriter(f, fieldnames=keys)
      w.writeheader()
      w.writerows(sorted(rows, key=lambda r: r["run"]))
    plot_intrinsic_pi(self.out / "intrinsic_pi.png", self.cohorts, pi_logs, exp)
    return rows, n_failed


def _set_row(arr, j, value):
  arr = np.array(arr, copy=True)
  arr[j] = value
  return arr


def plot_intrinsic_pi(path, cohorts, pi_logs, exp):
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  n = len(cohorts)
  fig, axes = plt.subplots(1, n, figsize=(4 * n, 3.2), squeeze=False, constrained_layout=True)
  for ax, c, pi in zip(axes[0], cohorts, pi_logs):  # pi: (runs, L, C)
    x = (np.arange(pi.shape[1]) + 1) * exp.metrics.log_every * 0.1 / 60  # simulated minutes
    for run in pi:
      ax.plot(x, run, color="0.75", lw=0.5)
    mean = pi.mean(axis=2)  # over controllers (NaN after a run failed)
    ax.plot(x, np.nanmedian(mean, 0), color="k", lw=1.5, label="mean over controllers (median over seeds)")
    if mean.shape[0] > 1:
      ax.fill_between(x, np.nanpercentile(mean, 25, 0), np.nanpercentile(mean, 75, 0), color="k", alpha=0.2)
    ax.axhline(math.log2(c.n_states), color="tab:red", ls="--", lw=0.8, label=f"bound log2 {c.n_states}")
    ax.set_title(f"{c.label}: {c.size} runs")
    ax.set_xlabel("simulated minutes")
    ax.set_ylabel("intrinsic PI [bits]")
  axes[0][0].legend(fontsize=7, loc="lower right")
  fig.savefig(path, dpi=110)
  plt.close(fig)


# ------------------------------------------------------------------ entry points


def run(exp: cfg.Experiment, out: pathlib.Path, from_: str | None = None, fresh_physics: bool = False,
        quiet: bool = False, inject=None):
  """Runs an experiment into ``out``. ``from_``/``fresh_physics`` (the CLI's --from, --fresh-physics)
  override ``exp.init``."""
  out = pathlib.Path(out)
  if (out / "checkpoints").exists() and any((out / "checkpoints").iterdir()):
    raise ResumeError(f"{out} already holds checkpoints: `pimax resume {out}` continues it, "
                      f"or choose another --out")
  if from_:
    exp.init.parent, exp.init.fresh_physics = from_, fresh_physics or exp.init.fresh_physics
  parent = None
  if exp.init.parent:
    pdir, pstep = _parse_from(exp.init.parent)
    if not (pdir / "config.json").is_file():
      raise cfg.ConfigError(f"init.parent={exp.init.parent!r}: {pdir}/config.json not found")
  e = Experiment(exp, out, quiet=quiet)
  if exp.init.parent:
    states, pstep = e.branch_states(pdir, pstep, exp.init.fresh_physics, exp.init.combine_split)
    parent = dict(dir=str(pdir), step=pstep, fresh_physics=exp.init.fresh_physics)
  else:
    states = e.fresh_states()
  states = e.run(states, 0, parent, inject=inject)
  return e, states, e.write_results(states)


def resume(out: pathlib.Path, sets: list[str] = (), quiet: bool = False):
  out = pathlib.Path(out)
  if not (out / "config.json").is_file():
    raise ResumeError(f"{out}: no config.json, not a results directory")
  saved = json.loads((out / "config.json").read_text())
  exp = cfg.from_dict(saved["experiment"])
  if sets:
    changed = cfg.from_dict(json.loads(json.dumps(saved["experiment"])))
    for s in sets:
      data = changed.to_dict()
      cfg._deep_update(data, cfg.parse_set(s))
      changed = cfg.from_dict(data)
    diff = _diff(exp.to_dict(), changed.to_dict())
    if diff:
      raise ResumeError(f"refusing to resume {out} with a different config: " + "; ".join(diff))
  e = Experiment(exp, out, quiet=quiet)
  if e.layout != saved["layout"]:
    raise ResumeError(f"refusing to resume {out}: checkpoint layout {saved['layout']} != this machine's "
                      f"{e.layout}")
  step, sv = e.load_checkpoint()
  states = [c.from_saveable(s) for c, s in zip(e.cohorts, sv)]
  if step < exp.steps:
    states = e.run(states, step, saved.get("parent"))
  return e, states, e.write_results(states)


def analyze(d: pathlib.Path, steps: int = 36_000, quiet: bool = False):
  """The learned controllers of DIR frozen, run `steps` more control steps from where they were,
  recording every action, sensor value and centre position; results in DIR/analysis/."""
  d = pathlib.Path(d)
  if not (d / "config.json").is_file():
    raise ResumeError(f"{d}: no config.json, not a results directory")
  data = json.loads((d / "config.json").read_text())["experiment"]
  chunk = math.gcd(steps, data["chunk"])
  log_every = math.gcd(chunk, data["metrics"]["log_every"])
  data.update(name=data["name"] + "-analysis", steps=steps, chunk=chunk, checkpoint_every=steps)
  data["learning"]["frozen"] = True
  data["metrics"].update(streams=True, record_window=steps, log_every=log_every,
                         coverage_window=math.gcd(steps, max(log_every, data["metrics"]["coverage_window"] // log_every * log_every)),
                         traj_head=min(steps, data["metrics"]["traj_head"]), traj_tail=min(steps, data["metrics"]["traj_tail"]))
  data["init"] = dict(parent=str(d), combine_split=False, fresh_physics=False)
  exp = cfg.from_dict(data)
  out = d / "analysis"
  if out.exists():
    shutil.rmtree(out)
  return run(exp, out, quiet=quiet)
