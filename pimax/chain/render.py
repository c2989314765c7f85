"""Pictures of a chain: a MuJoCo render where OpenGL is available, else a top view.

On a CPU-only Linux machine, MuJoCo renders through OSMesa
(`apt-get install libosmesa6`, then MUJOCO_GL=osmesa).
"""

from __future__ import annotations

import pathlib

import mujoco

from pimax.chain import model as chain_model
from pimax.chain.params import ChainParams


def posed(n_robots: int, params: ChainParams, bend: float = 0.35):
  """A chain with every hinge bent by ``bend`` rad (an arc), settled on its wheels."""
  m = chain_model.build(n_robots, params)
  d = mujoco.MjData(m)
  idx = chain_model.indices(m, n_robots)
  for k, adr in enumerate(idx.link_qpos):
    d.qpos[adr] = bend
  for _ in range(50):
    mujoco.mj_step(m, d)
  return m, d


def render_png(path: pathlib.Path, n_robots: int = 5, params: ChainParams = ChainParams(),
               width: int = 800, height: int = 500) -> str:
  """Writes a PNG of a posed chain; returns 'mujoco' or 'top-view' (which was used)."""
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  m, d = posed(n_robots, params)
  path = pathlib.Path(path)
  path.parent.mkdir(parents=True, exist_ok=True)
  try:
    with mujoco.Renderer(m, height, width) as r:
      cam = mujoco.MjvCamera()
      cam.lookat[:] = d.xpos[chain_model.indices(m, n_robots).centre_body]
      cam.distance, cam.azimuth, cam.elevation = 0.25 + 0.12 * n_robots, 120.0, -35.0
      r.update_scene(d, camera=cam)
      img = r.render()
    plt.imsave(path, img)
    return "mujoco"
  except Exception:  # no GL backend: draw the geometry from above instead
    fig, ax = plt.subplots(figsize=(width / 100, height / 100), dpi=100)
    idx = chain_model.indices(m, n_robots)
    for i, b in enumerate(idx.robot_body):
      x, y = d.xpos[b, :2]
      heading = d.xmat[b].reshape(3, 3)[:2, 0]
      ax.add_patch(plt.Circle((x, y), params.body_diameter / 2, color="tab:blue", alpha=0.6))
      ax.arrow(x, y, *(heading * params.body_diameter * 0.4), width=0.004, color="k")
      ax.annotate(f"robot_{i}", (x, y), ha="center", va="center", fontsize=7)
    xy = d.xpos[list(idx.robot_body), :2]
    ax.set_xlim(xy[:, 0].min() - 0.1, xy[:, 0].max() + 0.1)
    ax.set_ylim(xy[:, 1].min() - 0.1, xy[:, 1].max() + 0.1)
    ax.set_aspect("equal")
    ax.set_title(f"chain of {n_robots} (top view)")
    fig.savefig(path)
    plt.close(fig)
    return "top-view"
