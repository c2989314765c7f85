"""A tabular-world experiment: the rule on a known world, PI over time, one figure."""

from __future__ import annotations

import json
import pathlib
import time

import jax
import numpy as np

from pimax.core import schedules
from pimax.results.files import atomic, atomic_text
from pimax.tabular import worlds as tabular


def run(out: pathlib.Path, world: str = "noisy_identity", n: int = 3, steps: int = 100_000,
        seeds: int = 8, log_every: int = 1000, schedule: str = "harmonic", noise: float = 0.1,
        gain: float = 0.5, eta_min: float = 1e-3, eta0: float = 0.1, k0: int = 1000) -> dict:
  """Runs ``seeds`` learners in one world and writes config.json, summary.json and pi.png."""
  if world not in tabular.WORLDS:
    raise ValueError(f"world={world!r}: allowed are {', '.join(tabular.WORLDS)}")
  if steps % log_every:
    raise ValueError(f"steps={steps} must be a multiple of log_every={log_every}")
  config = dict(world=world, n=n, steps=steps, seeds=seeds, log_every=log_every, schedule=schedule,
                noise=noise, gain=gain, eta_min=eta_min, eta0=eta0, k0=k0)
  eta_fn = schedules.make(schedule, eta_min=eta_min, eta0=eta0, k0=k0)
  T = tabular.WORLDS[world](n, noise=noise, gain=gain)
  out.mkdir(parents=True, exist_ok=True)
  atomic_text(out / "config.json", json.dumps(config, indent=2))

  t0 = time.perf_counter()
  fn = tabular.make_run(T, steps, log_every, eta_fn)
  _, log = fn(jax.random.split(jax.random.key(0), seeds))
  log = jax.tree.map(np.asarray, log)
  wall = time.perf_counter() - t0
  best = tabular.max_pi(T)
  x = np.arange(1, steps // log_every + 1) * log_every
  for i in np.unique(np.geomspace(1, len(x), 6).astype(int)) - 1:
    print(f"step {x[i]:>9d}  true PI {log['true_pi'][:, i].mean():.4f}  "
          f"intrinsic PI {log['intrinsic_pi'][:, i].mean():.4f}  (max {best:.4f} bits)")
  summary = dict(
      max_pi=best,
      true_pi_final_mean=float(log["true_pi"][:, -1].mean()),
      true_pi_final_sd=float(log["true_pi"][:, -1].std(ddof=1)) if seeds > 1 else 0.0,
      intrinsic_pi_final_mean=float(log["intrinsic_pi"][:, -1].mean()),
      wall_s=wall,
  )
  atomic_text(out / "summary.json", json.dumps(summary, indent=2))

  def arrays(tmp):
    with open(tmp, "wb") as f:
      np.savez(f, step=x, true_pi=log["true_pi"], intrinsic_pi=log["intrinsic_pi"])
  atomic(out / "pi.npz", arrays)
  _plot(out / "pi.png", x, log, best, config)
  print(f"wrote {out}/summary.json, pi.npz, pi.png ({wall:.1f} s)")
  return summary


def _plot(path, x, log, best, config):
  import matplotlib.pyplot as plt
  fig, ax = plt.subplots(figsize=(6, 3.5), constrained_layout=True)
  for key, colour in (("true_pi", "black"), ("intrinsic_pi", "tab:blue")):
    y = log[key]
    ax.plot(x, np.median(y, 0), color=colour, label=key.replace("_", " ") + " (median)")
    ax.fill_between(x, y.min(0), y.max(0), color=colour, alpha=0.15)
  ax.axhline(best, color="grey", ls="--", label=f"max {best:.3f} bits")
  ax.set_xscale("log")
  ax.set_xlabel("update k")
  ax.set_ylabel("PI [bits]")
  ax.set_title(f"{config['world']} (n={config['n']}), {config['schedule']}, {config['seeds']} seeds")
  ax.legend(fontsize=8)
  atomic(path, lambda tmp: fig.savefig(tmp, dpi=120, format=path.suffix[1:]))
  plt.close(fig)
