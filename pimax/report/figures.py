"""The report's figures, each from a `pimax.results.Results` or from explicit values (time axes
from the control period). NumPy and matplotlib only: drawing a report imports no JAX.

Every axis says what it shows and in which unit; every line a legend names.
"""

from __future__ import annotations

import math
import pathlib

import numpy as np

from pimax import results
from pimax.report import stats

MIN = 60.0


def bin_centre(i, b: int):
  """The value an action bin stands for: (2i+1)/b − 1 (docs/method.md §3)."""
  return (2.0 * np.asarray(i) + 1.0) / b - 1.0


def split_index(i, b: int):
  """Joint index -> (left, right) bins: (i mod b, i div b) (docs/method.md §2)."""
  return np.asarray(i) % b, np.asarray(i) // b


def plt():
  import matplotlib.pyplot as pyplot
  return pyplot


def figure_grid(n: int, w: float, h: float, rows_per=1, **kw):
  p = plt()
  cols = min(n, 3)
  rws = -(-n // cols)
  fig, axes = p.subplots(rws * rows_per, cols, figsize=(w * cols, h * rws), squeeze=False, layout="constrained", **kw)
  return fig, axes, cols


def save(fig, path):
  path = pathlib.Path(path)
  results.atomic(path, lambda tmp: fig.savefig(tmp, dpi=110, format=path.suffix[1:]))
  plt().close(fig)


def _plain_log(axis) -> None:
  """A log axis labelled in plain numbers at 1, 2 and 5 of each decade (1, 2, 5, 10, 20, ...),
  no minor labels: matplotlib's default writes '2×10¹' and, over a short span, overlaps them."""
  from matplotlib import ticker
  axis.set_major_locator(ticker.LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
  axis.set_major_formatter(ticker.FuncFormatter(lambda v, _: f"{v:g}"))
  axis.set_minor_formatter(ticker.NullFormatter())


def _minutes(res: results.Results, steps) -> np.ndarray:
  return np.asarray(steps) * res.control_dt / MIN


def intrinsic_pi(path, cohorts, pi_logs, log_every: int, control_dt: float, steps: int, after_step: int = 0):
  """Per cohort (`results.CohortInfo`, and its (runs, L, C) intrinsic-PI log): intrinsic PI over
  simulated time, and below it the first 5 minutes where the run is longer than 10; a branch
  (``after_step``: its parent's step) counts its time from the branch."""
  zoom = steps * control_dt / MIN > 10
  rows_per = 2 if zoom else 1
  fig, axes, cols = figure_grid(len(cohorts), 4.3, 2.6 * rows_per + 0.4, rows_per=rows_per)
  for i, (c, pi) in enumerate(zip(cohorts, pi_logs, strict=False)):
    panels = [axes[rows_per * (i // cols) + k][i % cols] for k in range(rows_per)]
    t = (np.arange(pi.shape[1]) + 1) * log_every * control_dt / MIN
    mean = pi.mean(-1)  # (runs, L): mean over controllers
    bound = c.bound
    seed = int(c.runs[0].seed)
    seeds = len({r.seed for r in c.runs})
    over = "seeds" if seeds == len(mean) else "runs"  # a sweep's points pooled: say so
    for ax, keep in zip(panels, (np.ones_like(t, bool), t <= 5.0), strict=False):
      for k in range(pi.shape[2]):
        ax.plot(
          t[keep], pi[0, keep, k], color="0.65", lw=0.6, label=f"each controller of seed {seed}" if k == 0 else None
        )
      ax.plot(
        t[keep], np.nanmedian(mean, 0)[keep], color="k", lw=1.5, label=f"mean over controllers, median over {over}"
      )
      if len(mean) > 1:
        ax.fill_between(t[keep], np.nanpercentile(mean, 10, 0)[keep], np.nanpercentile(mean, 90, 0)[keep],
                        color="k", alpha=0.15, lw=0, label=f"10-90 % of {over}")
      ax.axhline(bound, color="tab:red", ls="--", lw=0.8, label="bound log2 S (S sensor states)")
      ax.set(ylabel="intrinsic PI [bits]", ylim=(0, bound * 1.08), xlabel="simulated time [min]")
    pooled = "" if over == "seeds" else f" ({seeds} seeds × {len(mean) // seeds} points of the sweep, pooled)"
    panels[0].set_title(
      f"{c.label}: {len(mean)} {over}{pooled}, bound {bound:.2f} bits", fontsize=10 if pooled else None
    )
    if zoom:
      panels[1].set_title("the first 5 minutes" + (f" after the branch at step {after_step:,}" if after_step else ""),
                          fontsize=9)
    if after_step:
      for ax in panels:
        ax.set_xlabel(f"simulated time since the branch at step {after_step:,} [min]")
  for j in range(len(cohorts), axes.shape[0] // rows_per * cols):
    for k in range(rows_per):
      axes[rows_per * (j // cols) + k][j % cols].axis("off")
  handles, labels = axes[0][0].get_legend_handles_labels()
  fig.legend(handles, labels, loc="outside lower center", ncol={1: 1, 2: 2}.get(cols, 4), fontsize=7)
  save(fig, path)


def trajectories(path, res: results.Results):
  """The centre robot's path of each cohort's first seed: the first and the last minutes kept."""
  side = res.meta["physics"][0]["arena_side"]
  m, steps = res.exp.metrics, res.exp.steps
  head_min = min(m.traj_head, steps) * res.control_dt / MIN
  tail_min = min(m.traj_tail, steps) * res.control_dt / MIN
  fig, axes, cols = figure_grid(len(res.cohorts), 3.5, 3.6)
  for i, c in enumerate(res.cohorts):
    z = c.arrays()
    ax = axes[i // cols][i % cols]
    ax.plot(*z["traj_tail"][0].T, color="k", lw=0.6, label=f"last {tail_min:.3g} min")
    ax.plot(*z["traj_head"][0].T, color="tab:orange", lw=0.8, label=f"first {head_min:.3g} min")
    ax.add_patch(plt().Rectangle((-side / 2, -side / 2), side, side, fill=False, color="0.4", lw=1))
    ax.set(xlim=(-side / 2 - 0.1, side / 2 + 0.1), ylim=(-side / 2 - 0.1, side / 2 + 0.1), aspect="equal",
           title=f"{c.label}, seed {int(z['seed'][0])}", xlabel="x [m]", ylabel="y [m]")
    ax.legend(fontsize=6, loc="upper right")
  for j in range(len(res.cohorts), axes.size):
    axes.flat[j].axis("off")
  save(fig, path)


def coverage(path_total, path_window, res: results.Results):
  """Coverage entropy of the centre robot over time, and per window (moving mean)."""
  p = plt()
  bound = math.log2(res.exp.metrics.coverage_grid ** 2)
  fig, ax = p.subplots(figsize=(6, 3.6), layout="constrained")
  for c in res.cohorts:
    z = c.arrays()
    ax.plot(_minutes(res, z["log_step"]), np.nanmedian(z["coverage_entropy"], 0), label=c.label)
  ax.axhline(bound, color="0.5", ls="--", lw=0.8, label=f"bound log2 {res.exp.metrics.coverage_grid ** 2}")
  ax.set(xlabel="simulated time [min]", ylabel="coverage entropy [bits]", xscale="log",
         title="Coverage entropy of the visits so far (median over seeds)")
  _plain_log(ax.xaxis)
  ax.legend(fontsize=7, ncol=2)
  save(fig, path_total)
  fig, ax = p.subplots(figsize=(6, 3.6), layout="constrained")
  w = res.exp.metrics.coverage_window
  for c in res.cohorts:
    y = np.nanmedian(c.arrays()["windowed_coverage"], 0)
    k = max(1, min(10, len(y) // 5))
    smooth = np.convolve(y, np.ones(k) / k, mode="valid")
    ax.plot(_minutes(res, (np.arange(len(smooth)) + k) * w), smooth, label=c.label)
  ax.set(xlabel="simulated time [min]", ylabel="coverage entropy per window [bits]", xscale="log")
  _plain_log(ax.xaxis)
  ax.set_title(f"Coverage entropy per {w:,}-step window ({w * res.control_dt / MIN:.1f} min)\n"
               f"median over seeds, moving mean of {k} windows", fontsize=9)
  ax.legend(fontsize=7, ncol=2)
  save(fig, path_window)


def _centres(c) -> list[str]:
  """Bin-centre labels of a controller's states: one wheel's velocity, or (left, right)."""
  b = c.spec.bins
  one = [f"{bin_centre(k, b):+.2f}" for k in range(b)]
  if c.spec.control == "split":
    return one
  return [f"{one[left]}|{one[r]}" for r, left in (split_index(s, b)[::-1] for s in range(b * b))]


def policies(path, res: results.Results):
  """Final policy alpha(a|s) and sensor distribution p(s) of each cohort's first controller."""
  p = plt()
  n = len(res.cohorts)
  fig, axes = p.subplots(2, n, figsize=(3.4 * n, 6.2), squeeze=False, layout="constrained",
                         gridspec_kw=dict(height_ratios=[3, 1.3]))
  im = None
  for i, c in enumerate(res.cohorts):
    z = c.arrays()
    alpha, ps = z["alpha"][0, 0], z["p"][0, 0]
    S = alpha.shape[0]
    labels = _centres(c)
    ax = axes[0][i]
    im = ax.imshow(alpha, vmin=0, vmax=1, cmap="viridis", origin="lower")
    ax.set(
      title=f"{c.label}: alpha(a|s)",
      xlabel="action a: commanded wheel velocity",
      ylabel="sensor state s: wheel velocity",
    )
    axes[1][i].bar(range(S), ps, color="tab:blue")
    axes[1][i].set(xlabel="sensor state s: wheel velocity", ylabel="p(s)", xlim=(-0.5, S - 0.5))
    if S <= 16:
      fs = 7 if S <= 8 else 5
      ax.set_xticks(range(S), labels, fontsize=fs, rotation=90)
      ax.set_yticks(range(S), labels, fontsize=fs)
      axes[1][i].set_xticks(range(S), labels, fontsize=fs, rotation=90)
  cb = fig.colorbar(im, ax=axes[0].tolist(), shrink=0.6)
  cb.set_label("alpha(a|s): probability of action a in state s")
  fig.suptitle(f"Final policy and sensor distribution of seed {res.cohorts[0].spec.runs[0].seed}, controller 0.\n"
               "Bins labelled by their centre as a fraction of v_max; combined controllers: left|right", fontsize=8)
  save(fig, path)


def transients(path, analysis: results.Results, steps: int = 150):
  """Commands and sensors of the centre robot's wheels in the analysis run (learning frozen)."""
  p = plt()
  n = len(analysis.cohorts)
  fig, axes = p.subplots(n, 1, figsize=(8.5, 2.2 * n), squeeze=False, layout="constrained")
  dt = analysis.control_dt
  for ax, c in zip(axes[:, 0], analysis.cohorts, strict=False):
    z = c.arrays()
    r = c.spec.robots
    k = r // 2
    sens = z["sensors"][0, :steps, 2 * k:2 * k + 2]
    acts = z["actions"][0, :steps]
    b = c.spec.bins
    wheel_bins = acts[:, 2 * k:2 * k + 2] if c.spec.control == "split" else np.stack(split_index(acts[:, k], b), -1)
    cmd = bin_centre(np.asarray(wheel_bins, float), b)
    t = np.arange(len(sens)) * dt
    w = dt / 2
    ax.bar(t - w / 2, cmd[:, 0], width=w, color="tab:blue", alpha=0.45, label="left command")
    ax.bar(t + w / 2, cmd[:, 1], width=w, color="tab:orange", alpha=0.45, label="right command")
    ax.plot(t, sens[:, 0], color="tab:blue", lw=1, label="left sensor (wheel velocity)")
    ax.plot(t, sens[:, 1], color="tab:orange", lw=1, label="right sensor (wheel velocity)")
    ax.set(ylim=(-1.05, 1.05), ylabel=f"{c.label}\n[/ v_max]", xlabel="time in the analysis run [s]")
  axes[0][0].legend(fontsize=6, ncol=4, loc="upper right")
  fig.suptitle(f"Centre robot's wheels, seed {analysis.cohorts[0].spec.runs[0].seed}, learning frozen", fontsize=9)
  save(fig, path)


def sweep_lines(rows, key: str, by=()) -> dict:
  """The lines of a sweep figure: one per configuration (robots, control, bins, unless swept as
  `key`) and per value of every other axis in `by`, never pooled over any of them. Each maps
  the x values to the mean over seeds of final intrinsic PI and windowed coverage with the 95 %
  bootstrap CI of the mean: {label: {metric: (xs, means, lows, highs)}}. A label names only the
  keys whose value differs between lines."""
  group_keys = [k for k in ("robots", "control", "bins", *by) if k != key]
  def ident(r):
    return tuple(r[k] for k in group_keys)
  def order(g):
    return tuple((0, float(v), "") if isinstance(v, (int, float)) else (1, 0.0, str(v)) for v in g)
  groups = sorted({ident(r) for r in rows}, key=order)
  varies = [i for i in range(len(group_keys)) if len({g[i] for g in groups}) > 1]
  lines: dict = {}
  for g in groups:
    sub = [r for r in rows if ident(r) == g]
    xs = sorted({float(r[key]) for r in sub})
    label = ", ".join(f"{group_keys[i].split('.')[-1]} {g[i]}" for i in varies) or str(g[group_keys.index("control")])
    at = [[r for r in sub if float(r[key]) == x] for x in xs]
    lines[label] = {}
    for metric in ("intrinsic_pi_final", "windowed_coverage_mean"):
      ys = [results.finite(rows_x, metric) for rows_x in at]
      cis = np.array([stats.bootstrap_ci(y) for y in ys]).reshape(len(xs), 2)
      lines[label][metric] = (np.array(xs), np.array([np.nanmean(y) for y in ys]), cis[:, 0], cis[:, 1])
  return lines


def sweep(path, rows, key: str, xlabel: str, log: bool = False, by=()):
  """Final intrinsic PI and windowed coverage against a swept value: mean over seeds and its 95 %
  bootstrap CI, one line per configuration and per value of the other axes `by` (sweep_lines)."""
  p = plt()
  fig, axes = p.subplots(1, 2, figsize=(10.5, 3.8), layout="constrained")
  lines = sweep_lines(rows, key, by)
  for label, line in lines.items():
    for ax, metric, ylabel in ((axes[0], "intrinsic_pi_final", "final intrinsic PI [bits]"),
                               (axes[1], "windowed_coverage_mean", "mean windowed coverage [bits]")):
      xs, mean, lo, hi = line[metric]
      err = np.nan_to_num(np.array([mean - lo, hi - mean]), nan=0.0)
      ax.errorbar(xs, mean, yerr=err, marker="o", capsize=3, label=label)
      ax.set(xlabel=xlabel, ylabel=ylabel)
  ticks = sorted({float(x) for line in lines.values() for x in line["intrinsic_pi_final"][0]})
  for ax in axes:
    if log:
      ax.set_xscale("log")
      ax.minorticks_off()
    if log or all(t.is_integer() for t in ticks):  # counts (bins, robots) at the values swept, as given
      ax.set_xticks(ticks, [f"{t:g}" for t in ticks])
  axes[0].legend(fontsize=7, title="mean over seeds, 95 % CI", title_fontsize=7)
  save(fig, path)


def recorded_pi(path, res: results.Results):
  """Recorded-data PI per configuration, each estimator beside its own null (the same estimator,
  pairing broken)."""
  p = plt()
  fig, ax = p.subplots(figsize=(1.6 * len(res.cohorts) + 4.5, 3.6), layout="constrained")
  x = np.arange(len(res.cohorts))
  for off, key, colour, lab in ((-0.3, "recorded_pi", "tab:blue", "plug-in"),
                                (-0.1, "recorded_pi_null", "lightsteelblue", "plug-in null (pairing broken)"),
                                (0.1, "recorded_pi_mm", "tab:green", "Miller–Madow"),
                                (0.3, "recorded_pi_mm_null", "darkseagreen", "Miller–Madow null")):
    vals = [results.finite(c.rows, key) for c in res.cohorts]
    if not any(np.isfinite(v).any() for v in vals):
      continue  # a directory written before the Miller–Madow null existed
    ax.bar(x + off, [np.nanmean(v) for v in vals], width=0.2, color=colour, label=lab,
           yerr=[stats.sd(v) for v in vals], capsize=2)
  ax.axhline(math.log2(res.exp.metrics.record_bins ** 2), color="tab:red", ls="--", lw=0.8,
             label=f"bound log2 {res.exp.metrics.record_bins ** 2}")
  ax.set_xticks(x, [c.label for c in res.cohorts])
  ax.set(xlabel="configuration (robots-controllers)", ylabel="recorded-data PI per robot [bits]",
         title=f"Recorded-data PI, {res.exp.metrics.record_bins} bins per wheel\n(mean ± sd over seeds)")
  ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1))  # outside: never over a bar
  save(fig, path)


def seeds(path_hist, path_ci, rows):
  """The distribution of final intrinsic PI over seeds and the CI of its mean against seeds."""
  p = plt()
  pi = results.finite(rows, "intrinsic_pi_final")
  pi = pi[np.isfinite(pi)]
  fig, ax = p.subplots(figsize=(5, 3.3), layout="constrained")
  ax.hist(pi, bins=30, color="0.4", label=f"{len(pi)} seeds")
  ax.set(xlabel="final intrinsic PI [bits]", ylabel="runs")
  ax.legend(fontsize=7)
  save(fig, path_hist)
  ns = np.unique(np.geomspace(4, len(pi), 12).astype(int))
  half = [stats.mean_ci(pi[:n])[1] for n in ns]
  fig, ax = p.subplots(figsize=(5, 3.3), layout="constrained")
  ax.loglog(ns, half, marker="o", label="95 % CI half-width of the mean")
  ax.loglog(ns, half[0] * np.sqrt(ns[0] / ns), ls="--", color="0.5", label="1/sqrt(seeds)")
  ax.set(xlabel="seeds", ylabel="CI half-width [bits]")
  _plain_log(ax.xaxis)
  _plain_log(ax.yaxis)
  ax.legend(fontsize=7)
  save(fig, path_ci)
