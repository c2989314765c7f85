"""Log-log plots of throughput and per-step latency against batch, from benchmarks/physics.py JSON.

  python benchmarks/plot.py results/bench/physics_H100.json   # writes results/bench/physics_H100.png
"""

from __future__ import annotations

import json
import pathlib
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt


def plot(path: pathlib.Path) -> pathlib.Path:
  data = json.loads(path.read_text())
  rows = data["rows"]
  fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8), constrained_layout=True)
  for r in sorted({row["robots"] for row in rows}):
    mjx = sorted((row for row in rows if row["robots"] == r and row["engine"].startswith("mjx")),
                 key=lambda row: row["batch"])
    x = [row["batch"] for row in mjx]
    line, = a.loglog(x, [row["physics_steps_per_s"] for row in mjx], marker="o", label=f"MJX, {r} robot(s)")
    b.loglog(x, [row["latency_us_per_physics_step"] for row in mjx], marker="o", color=line.get_color(),
             label=f"MJX, {r} robot(s)")
    for row in rows:
      if row["robots"] == r and row["engine"].startswith("mujoco-c"):
        a.axhline(row["physics_steps_per_s"], color=line.get_color(), ls="--", lw=0.8,
                  label=f"{row['engine']}, {r} robot(s)")
  a.set(xlabel="batch (instances)", ylabel="physics steps / s", title="throughput")
  b.set(xlabel="batch (instances)", ylabel="µs per batched physics step", title="latency")
  a.legend(fontsize=7)
  b.legend(fontsize=7)
  fig.suptitle(f"{data['meta']['device']}, jax {data['meta']['jax']}, mujoco {data['meta']['mujoco']}", fontsize=9)
  out = path.with_suffix(".png")
  fig.savefig(out, dpi=110)
  plt.close(fig)
  return out


if __name__ == "__main__":
  for p in sys.argv[1:]:
    print(f"wrote {plot(pathlib.Path(p))}")
