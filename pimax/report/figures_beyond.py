"""The figures of what looks beyond one experiment: `pimax optimum`'s (the learned J against
the attainable maximum, the geometry's local maxima) and `pimax report --against`'s (each
configuration beside another experiment's, one dot per seed). NumPy and matplotlib only."""

from __future__ import annotations

import pathlib

import numpy as np

from pimax.report import figures


def optimum(out, rows) -> list[str]:
  """`pimax optimum`'s figures: the learned J against the attainable maximum per controller, by
  configuration (optimum_learned.png); and per combined configuration the distributions over
  starts of (local maximum / best) for the full family from product starts and for the split
  subfamily (optimum_geometry.png). Returns the file names written."""
  p = figures.plt()
  out = pathlib.Path(out)
  full = [r for r in rows if r["family"] == "full"]
  labels = list(dict.fromkeys(r["label"] for r in full))
  fig, ax = p.subplots(figsize=(5.5, 4), layout="constrained")
  for i, lab in enumerate(labels):
    mine = [r for r in full if r["label"] == lab]
    ax.scatter([r["j_best"] for r in mine], [r["j_learned"] for r in mine], s=10, color=f"C{i}", label=lab)
  top = max(max(r["j_best"] for r in full), 1e-3) * 1.05
  ax.plot([0, top], [0, top], color="0.5", lw=0.8, ls="--", label="learned = attainable")
  ax.set(xlabel="attainable J on the learned model [bits]", ylabel="J of the learned policy [bits]",
         xlim=(0, top), ylim=(0, top), title="each controller: its policy against the maximum on its model")
  ax.legend(fontsize=7)
  figures.save(fig, out / "optimum_learned.png")
  made = ["optimum_learned.png"]
  combined = [lab for lab in labels if any(r["label"] == lab and r["family"] == "split-subfamily" for r in rows)]
  if combined:
    fig, axes = p.subplots(1, len(combined), figsize=(3.2 * len(combined), 3.3), layout="constrained", squeeze=False)
    for ax, lab in zip(axes[0], combined, strict=False):
      data = [np.concatenate([np.asarray(r["ratios"]) for r in rows if r["label"] == lab and r["family"] == fam])
              for fam in ("full-from-product", "split-subfamily")]
      ax.boxplot(data, showfliers=False)
      ax.set_xticks([1, 2], ["full family\n(product starts)", "split subfamily"])
      ax.set(title=f"{lab}: {len(data[0])} ascents each", ylabel="local maximum / best J", ylim=(0, 1.02))
    figures.save(fig, out / "optimum_geometry.png")
    made.append("optimum_geometry.png")
  return made


def against(path, compared: list[dict], base_name: str):
  """`report --against`: per metric, every shared configuration's runs here beside the base's
  (one dot per seed, the bar its mean), a star where Holm's correction keeps the difference."""
  figures.plt()
  metrics = list(dict.fromkeys(r["metric"] for r in compared))
  fig, axes, cols = figures.figure_grid(len(metrics), 4.2, 3.3)
  for k, metric in enumerate(metrics):
    ax = axes[k // cols][k % cols]
    mine = [r for r in compared if r["metric"] == metric]
    for i, r in enumerate(mine):
      for off, vals, colour, lab in (
        (-0.18, r["values"], "tab:blue", "here"),
        (0.18, r["base_values"], "0.5", base_name),
      ):
        v = np.asarray(vals, float)
        v = v[np.isfinite(v)]
        if len(v):
          jitter = np.linspace(-0.06, 0.06, len(v))
          ax.scatter(i + off + jitter, v, s=7, color=colour, label=lab if i == 0 else None)
          ax.hlines(v.mean(), i + off - 0.12, i + off + 0.12, color=colour, lw=1.5)
      if r["p_holm"] is not None and r["p_holm"] < 0.05:
        ax.annotate("*", (i, 1.0), xycoords=("data", "axes fraction"), ha="center", va="top", fontsize=12)
    ax.set_xticks(range(len(mine)), [r["label"] for r in mine])
    ax.set(xlabel="configuration (robots-controllers)", ylabel=mine[0]["name"], title=mine[0]["name"].split(" [")[0])
    if k == 0:
      ax.legend(fontsize=7)
  for k in range(len(metrics), len(axes) * cols):
    axes[k // cols][k % cols].set_visible(False)
  fig.suptitle(f"here against {base_name}: one dot per seed, line at the mean; * differs under Holm", fontsize=9)
  figures.save(fig, path)
