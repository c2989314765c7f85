"""`pimax animate DIR`: a GIF of learned chains seen from above, from DIR's analysis run
(`--still T`: one frame, at T simulated seconds, as a PNG).

The analysis run (`pimax analyze`) records every robot's planar position at every control
step; each panel follows one configuration's first seed: discs for the robots, the links
between neighbours, the centre robot's recent path, and the arena walls where in view.
Matplotlib draws it (Pillow writes the GIF): no OpenGL needed.
"""

from __future__ import annotations

import pathlib
import sys

import numpy as np

from pimax import results
from pimax.report import figures

GIF_DPI = 56  # with the default 40 frames, results/paper's six panels come to under 1 MB


def _load(d: pathlib.Path, seconds: float, fps: int, frames: int):
  """(results, its analysis run, the analysis cohorts that kept positions), the settings checked."""
  res = results.load(d)
  analysis = res.analysis()
  if analysis is None:
    raise results.NotResults(f"{d}: no analysis run; `pimax analyze {d}` records the robot positions first")
  cohorts = [c for c in analysis.cohorts if "positions" in c.arrays()]
  if not cohorts:
    raise results.NotResults(f"{d}/analysis: its runs kept no robot positions (made by an older pimax)")
  for name, value, ok, allowed in (("--seconds", seconds, seconds > 0, "> 0"), ("--fps", fps, fps >= 1, ">= 1"),
                                   ("frames", frames, frames >= 2, ">= 2")):
    if not ok:
      raise ValueError(f"{name} {value}: must be {allowed}")
  return res, analysis, cohorts


def _panels(plt, cohorts, pos, radius: float, side: float):
  """The figure, per panel (axes, positions, discs, link, trail, centre index), and the title."""
  n = len(cohorts)
  cols = min(n, 3)
  rows = -(-n // cols)
  fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 3.3 * rows), squeeze=False, layout="constrained")
  for ax in axes.flat[n:]:
    ax.axis("off")
  artists = []
  for ax, c, p in zip(axes.flat, cohorts, pos, strict=False):
    ax.set_aspect("equal")
    ax.set(xlabel="x [m]", ylabel="y [m]", title=f"{c.label}, seed {c.spec.runs[0].seed}")
    ax.add_patch(plt.Rectangle((-side / 2, -side / 2), side, side, fill=False, color="0.3", lw=2))
    discs = [plt.Circle((0, 0), radius, color="tab:blue", alpha=0.7) for _ in range(p.shape[1])]
    for disc in discs:
      ax.add_patch(disc)
    centre = c.spec.robots // 2
    discs[centre].set_color("tab:orange")
    link, = ax.plot([], [], color="k", lw=1)
    trail, = ax.plot([], [], color="tab:orange", lw=0.8, alpha=0.6)
    artists.append((ax, p, discs, link, trail, centre))
  stamp = fig.suptitle("", fontsize=9)

  return fig, artists, stamp


def animate(d: pathlib.Path, out: pathlib.Path | None = None, seconds: float = 30.0, fps: int = 6,
            frames: int = 40, view: float = 1.6, still: float | None = None, progress: bool = False) -> pathlib.Path:
  """Writes the GIF (default DIR/figures/chains.gif): ``seconds`` of simulated time in
  ``frames`` frames, each panel ``view`` metres wide around its chain; with ``still``, the one
  frame at ``still`` simulated seconds as a PNG (default DIR/figures/chains.png). ``progress``:
  a bar of the frames drawn on stderr (the command line's)."""
  res, analysis, cohorts = _load(d, seconds, fps, frames)
  dt = analysis.control_dt
  pos = [c.arrays()["positions"][0] for c in cohorts]  # (steps, robots, 2) of the first seed
  recorded = min(len(p) for p in pos)
  if still is not None:
    if not 0 <= still < recorded * dt:
      raise ValueError(f"--still {still}: allowed are 0 <= T < {recorded * dt:g} s (the recorded analysis run)")
    seconds = still + dt
  steps = min(recorded, max(2, int(round(seconds / dt))))
  idx = np.unique(np.linspace(0, steps - 1, min(frames, steps)).round().astype(int))  # exactly `frames`, evenly
  phys = analysis.meta["physics"][0]
  radius, side = phys["body_diameter"] / 2, phys["arena_side"]
  plt = figures.plt()
  from matplotlib import animation
  n = len(cohorts)
  fig, artists, stamp = _panels(plt, cohorts, pos, radius, side)

  def draw(k):
    t = idx[k]
    for ax, p, discs, link, trail, centre in artists:
      for disc, xy in zip(discs, p[t], strict=False):
        disc.center = tuple(xy)
      link.set_data(p[t, :, 0], p[t, :, 1])
      trail.set_data(p[max(0, t - 300):t + 1, centre, 0], p[max(0, t - 300):t + 1, centre, 1])
      cx, cy = p[t].mean(0)
      ax.set(xlim=(cx - view / 2, cx + view / 2), ylim=(cy - view / 2, cy + view / 2))
    stamp.set_text(f"learned chains, learning frozen: t = {t * dt:5.1f} s simulated\n"
                   f"orange: the centre robot and its path over the last {300 * dt:.0f} s")
    return []

  if still is not None:
    out = pathlib.Path(out) if out else res.dir / "figures" / "chains.png"
    out.parent.mkdir(parents=True, exist_ok=True)
    idx = np.array([int(round(still / dt))])
    draw(0)
    results.atomic(out, lambda tmp: fig.savefig(tmp, dpi=110, format=out.suffix[1:]))
    plt.close(fig)
    return out
  out = pathlib.Path(out) if out else res.dir / "figures" / "chains.gif"
  out.parent.mkdir(parents=True, exist_ok=True)
  anim = animation.FuncAnimation(fig, draw, frames=len(idx), blit=False)
  if progress:
    print(f"animate: {n} panels from {d}/analysis, {len(idx)} frames ({steps * dt:g} simulated s)", file=sys.stderr,
          flush=True)
  from tqdm import tqdm
  with tqdm(total=len(idx), unit="frame", desc=f"animate: {out}", file=sys.stderr, disable=not progress) as bar:
    results.atomic(out, lambda tmp: anim.save(tmp, writer=animation.PillowWriter(fps=fps), dpi=GIF_DPI,
                                              progress_callback=lambda i, n: bar.update()))
  plt.close(fig)
  return out
