"""`pimax report DIR`: figures, a study-like table and the four findings of SPEC §6, tested.

Reads DIR/{config.json, summary.csv, cohort_*.npz}, DIR/analysis/ (from `pimax analyze`) if
present, and an incremental experiment's directory if given. Writes DIR/figures/*.png,
DIR/report.md and DIR/findings.json.
"""

from __future__ import annotations

import csv
import json
import math
import pathlib

import numpy as np

from pimax import maps
from pimax.engine import metrics as M
from pimax.report import stats

CONTROL_DT_MIN = 0.1 / 60  # one control step in simulated minutes
ALPHA = 0.05


def _plt():
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  return plt


def load(d: pathlib.Path):
  d = pathlib.Path(d)
  cfg = json.loads((d / "config.json").read_text())
  with open(d / "summary.csv") as f:
    rows = list(csv.DictReader(f))
  cohorts = []
  for i in range(len(cfg["layout"]["cohorts"])):
    with np.load(d / f"cohort_{i}.npz") as z:
      cohorts.append({k: z[k] for k in z.files})
  return cfg, rows, cohorts


def _num(rows, key):
  return np.array([float(r[key]) if r.get(key, "") not in ("", None) else np.nan for r in rows])


def _label(cfg, i):
  return cfg["layout"]["cohorts"][i]["label"]


# ----------------------------------------------------------------------------- figures


def fig_pi(path, cfg, cohorts):
  plt = _plt()
  n = len(cohorts)
  cols = min(n, 3)
  rws = -(-n // cols)
  fig, axes = plt.subplots(rws, cols, figsize=(4.2 * cols, 3.2 * rws), squeeze=False, constrained_layout=True)
  for i, z in enumerate(cohorts):
    ax = axes[i // cols][i % cols]
    t = z["log_step"] * CONTROL_DT_MIN
    pi = z["intrinsic_pi"]  # (runs, L, C)
    mean = pi.mean(-1)
    ax.plot(t, pi[0], color="0.7", lw=0.6)
    ax.plot(t, np.nanmedian(mean, 0), color="k", lw=1.5)
    if len(mean) > 1:
      ax.fill_between(t, np.nanpercentile(mean, 10, 0), np.nanpercentile(mean, 90, 0), color="k", alpha=0.15)
    bound = math.log2(z["alpha"].shape[-2])
    ax.axhline(bound, color="tab:red", ls="--", lw=0.8)
    ax.set(title=f"{_label(cfg, i)} ({len(mean)} seeds)", xlabel="simulated minutes", ylabel="intrinsic PI [bits]",
           ylim=(0, bound * 1.05))
    early = t <= 5.0
    if early.sum() >= 2:
      ins = ax.inset_axes([0.55, 0.12, 0.4, 0.35])
      ins.plot(t[early], pi[0][early], color="0.7", lw=0.6)
      ins.plot(t[early], np.nanmedian(mean, 0)[early], color="k")
      ins.set_title("first 5 min", fontsize=7)
      ins.tick_params(labelsize=6)
  for j in range(n, rws * cols):
    axes[j // cols][j % cols].axis("off")
  fig.suptitle("Intrinsic PI: black median over seeds of the mean over controllers (band 10-90 %), "
               "grey each controller of seed " + str(int(cohorts[0]["seed"][0])), fontsize=8)
  fig.savefig(path, dpi=110)
  plt.close(fig)


def fig_trajectories(path, cfg, cohorts):
  plt = _plt()
  side = cfg["experiment"]["physics"].get("arena_side", 8.0)
  side = side[0] if isinstance(side, list) else side
  n = len(cohorts)
  cols = min(n, 3)
  rws = -(-n // cols)
  m, steps = cfg["experiment"]["metrics"], cfg["experiment"]["steps"]
  head_min = min(m["traj_head"], steps) * CONTROL_DT_MIN
  tail_min = min(m["traj_tail"], steps) * CONTROL_DT_MIN
  fig, axes = plt.subplots(rws, cols, figsize=(3.4 * cols, 3.4 * rws), squeeze=False, constrained_layout=True)
  for j in range(n, rws * cols):
    axes[j // cols][j % cols].axis("off")
  for i, z in enumerate(cohorts):
    ax = axes[i // cols][i % cols]
    ax.plot(*z["traj_head"][0].T, color="0.6", lw=0.6, label=f"first {head_min:.0f} min")
    ax.plot(*z["traj_tail"][0].T, color="k", lw=0.6, label=f"last {tail_min:.0f} min")
    ax.set(xlim=(-side / 2, side / 2), ylim=(-side / 2, side / 2), aspect="equal",
           title=f"{_label(cfg, i)}, seed {int(z['seed'][0])}")
    ax.tick_params(labelsize=6)
  axes[0][0].legend(fontsize=6, loc="upper left")
  fig.savefig(path, dpi=110)
  plt.close(fig)


def fig_coverage(path_total, path_window, cfg, cohorts):
  plt = _plt()
  fig, ax = plt.subplots(figsize=(5.5, 3.4), constrained_layout=True)
  for i, z in enumerate(cohorts):
    ax.plot(z["log_step"] * CONTROL_DT_MIN, np.nanmedian(z["coverage_entropy"], 0), label=_label(cfg, i))
  ax.axhline(math.log2(cfg["experiment"]["metrics"]["coverage_grid"] ** 2), color="0.5", ls="--", lw=0.8)
  ax.set(xlabel="simulated minutes", ylabel="coverage entropy [bits]", title="coverage entropy (median over seeds)")
  ax.legend(fontsize=7)
  fig.savefig(path_total, dpi=110)
  plt.close(fig)
  fig, ax = plt.subplots(figsize=(5.5, 3.4), constrained_layout=True)
  w = cfg["experiment"]["metrics"]["coverage_window"]
  for i, z in enumerate(cohorts):
    y = np.nanmedian(z["windowed_coverage"], 0)
    k = max(1, min(10, len(y) // 5))
    smooth = np.convolve(y, np.ones(k) / k, mode="valid")
    x = (np.arange(len(smooth)) + k) * w * CONTROL_DT_MIN
    ax.plot(x, smooth, label=_label(cfg, i))
  ax.set(xlabel="simulated minutes", ylabel="windowed coverage entropy [bits]",
         title=f"coverage entropy per {w}-step window (median over seeds, moving mean)")
  ax.legend(fontsize=7)
  fig.savefig(path_window, dpi=110)
  plt.close(fig)


def fig_policies(path, cfg, cohorts):
  plt = _plt()
  n = len(cohorts)
  fig, axes = plt.subplots(2, n, figsize=(3.2 * n, 5.6), squeeze=False, constrained_layout=True,
                           gridspec_kw=dict(height_ratios=[3, 1]))
  for i, z in enumerate(cohorts):
    alpha, p = z["alpha"][0, 0], z["p"][0, 0]  # seed 0, controller 0
    S = alpha.shape[0]
    ax = axes[0][i]
    im = ax.imshow(alpha, vmin=0, vmax=1, cmap="viridis", origin="lower")
    if S <= 8:
      centres = [f"{M.bin_centre(k, S):.2f}" for k in range(S)]
      ax.set_xticks(range(S), centres, fontsize=6, rotation=45)
      ax.set_yticks(range(S), centres, fontsize=6)
    ax.set(title=f"{_label(cfg, i)}: alpha(a|s)", xlabel="action (bin centre)", ylabel="sensor (bin centre)")
    axes[1][i].bar(range(S), p, color="tab:blue")
    axes[1][i].set(xlabel="sensor state s", ylabel="p(s)")
  fig.colorbar(im, ax=axes[0].tolist(), shrink=0.6)
  fig.suptitle("final policy and sensor distribution, seed 0, controller 0", fontsize=8)
  fig.savefig(path, dpi=110)
  plt.close(fig)


def fig_transients(path, cfg, analysis, steps: int = 150):
  plt = _plt()
  n = len(analysis)
  fig, axes = plt.subplots(n, 1, figsize=(8, 2.2 * n), squeeze=False, constrained_layout=True)
  for ax, (i, z) in zip(axes[:, 0], enumerate(analysis)):
    r = z["sensors"].shape[-1] // 2
    c = r // 2  # centre robot
    sens = z["sensors"][0, :steps, 2 * c:2 * c + 2]
    acts = z["actions"][0, :steps]
    S = z["alpha"].shape[-2]
    if acts.shape[-1] == 2 * r:  # split: one action per wheel
      wheel_bins = acts[:, 2 * c:2 * c + 2]
      bb = S
    else:  # combined: a = a_l + b a_r
      bb = int(round(math.sqrt(S)))
      wheel_bins = np.stack(maps.split_index(acts[:, c], bb), -1)
    cmd = M.bin_centre(np.asarray(wheel_bins, float), bb)
    t = np.arange(len(sens)) * 0.1
    ax.bar(t - 0.025, cmd[:, 0], width=0.05, color="tab:blue", alpha=0.5, label="left command")
    ax.bar(t + 0.025, cmd[:, 1], width=0.05, color="tab:orange", alpha=0.5, label="right command")
    ax.plot(t, sens[:, 0], color="tab:blue", lw=1, label="left sensor")
    ax.plot(t, sens[:, 1], color="tab:orange", lw=1, label="right sensor")
    ax.set(ylim=(-1.05, 1.05), ylabel=_label(cfg, i), xlabel="seconds (analysis run, learning frozen)")
  axes[0][0].legend(fontsize=6, ncol=4, loc="upper right")
  fig.savefig(path, dpi=110)
  plt.close(fig)


def fig_sweep(path, rows, key, xlabel, log=False):
  plt = _plt()
  fig, axes = plt.subplots(1, 2, figsize=(9, 3.3), constrained_layout=True)
  for control in sorted({r["control"] for r in rows}):
    sub = [r for r in rows if r["control"] == control]
    xs = sorted({float(r[key]) for r in sub})
    for ax, metric, ylabel in ((axes[0], "intrinsic_pi_final", "final intrinsic PI [bits]"),
                               (axes[1], "windowed_coverage_mean", "windowed coverage entropy [bits]")):
      ys = [[float(r[metric]) for r in sub if float(r[key]) == x] for x in xs]
      med = [np.nanmedian(y) for y in ys]
      lo = [np.nanpercentile(y, 25) for y in ys]
      hi = [np.nanpercentile(y, 75) for y in ys]
      ax.errorbar(xs, med, yerr=[np.subtract(med, lo), np.subtract(hi, med)], marker="o", capsize=3, label=control)
      ax.set(xlabel=xlabel, ylabel=ylabel)
      if log:
        ax.set_xscale("log")
  axes[0].legend(fontsize=7)
  fig.savefig(path, dpi=110)
  plt.close(fig)


def fig_seeds(path_hist, path_ci, rows):
  plt = _plt()
  pi = _num(rows, "intrinsic_pi_final")
  pi = pi[np.isfinite(pi)]
  fig, ax = plt.subplots(figsize=(5, 3.2), constrained_layout=True)
  ax.hist(pi, bins=30, color="0.4")
  ax.set(xlabel="final intrinsic PI [bits]", ylabel="runs", title=f"{len(pi)} seeds")
  fig.savefig(path_hist, dpi=110)
  plt.close(fig)
  ns = np.unique(np.geomspace(4, len(pi), 12).astype(int))
  half = [stats.mean_ci(pi[:n])[1] for n in ns]
  fig, ax = plt.subplots(figsize=(5, 3.2), constrained_layout=True)
  ax.loglog(ns, half, marker="o", label="95 % CI half-width of the mean")
  ax.loglog(ns, half[0] * np.sqrt(ns[0] / ns), ls="--", color="0.5", label="1/sqrt(n)")
  ax.set(xlabel="seeds", ylabel="bits")
  ax.legend(fontsize=7)
  fig.savefig(path_ci, dpi=110)
  plt.close(fig)


# ----------------------------------------------------------------------------- findings


def findings(rows, cohorts, cfg, incremental_rows=None) -> list[dict]:
  out = []
  by = lambda label: [r for r in rows if r["label"] == label]
  # 1. The rule raises intrinsic PI in every configuration: final > first logged value over seeds.
  ps = []
  for i, z in enumerate(cohorts):
    mean = z["intrinsic_pi"].mean(-1)
    ps.append((_label(cfg, i), *stats.mann_whitney_greater(mean[:, -1], mean[:, 0])))
  worst = max(ps, key=lambda x: x[2] if np.isfinite(x[2]) else 1.0)
  out.append(dict(finding="1: the rule raises the intrinsic PI in every configuration",
                  test="one-sided Mann-Whitney U per configuration, final vs first logged PI over seeds; "
                       f"held if every p < {ALPHA}", held=bool(all(p < ALPHA for _, _, p in ps)),
                  statistic=worst[1], p_value=worst[2], detail={lab: p for lab, _, p in ps}))
  # 2. 1-2 gets close to its bound.
  r12 = by("1-2")
  if r12:
    frac = _num(r12, "intrinsic_pi_final") / _num(r12, "intrinsic_pi_bound")
    lo, hi = stats.bootstrap_ci(frac)
    boot_p = float(np.mean(_boot_means(frac) < 0.9))
    out.append(dict(finding="2: the single robot with split control (1-2) gets close to its bound log2 4",
                    test="bootstrap 95 % CI of the mean final PI / bound over seeds; held if the lower end >= 0.9",
                    held=bool(lo >= 0.9), statistic=float(np.nanmean(frac)), p_value=boot_p, ci=[lo, hi]))
  # 3. Split beats combined; longer split chains explore better than a single robot.
  for a, b in (("1-2", "1-1"), ("3-6", "3-3"), ("5-10", "5-5"), ("3-6", "1-2"), ("5-10", "1-2")):
    if by(a) and by(b):
      u, p = stats.mann_whitney_greater(_num(by(a), "windowed_coverage_mean"), _num(by(b), "windowed_coverage_mean"))
      out.append(dict(finding=f"3: {a} explores more than {b} (windowed coverage entropy)",
                      test=f"one-sided Mann-Whitney U over seeds; held if p < {ALPHA}", held=bool(p < ALPHA),
                      statistic=u, p_value=p))
  # 4. Combined seeded from split hardly moves, with PI about twice the split value.
  if incremental_rows:
    l2 = _num(incremental_rows, "l2_from_seed")
    fresh = [r for r in rows if r["label"] == "1-1"]
    moved = np.array([np.nan])
    if fresh:
      i11 = [i for i in range(len(cohorts)) if _label(cfg, i) == "1-1"][0]
      a = cohorts[i11]["alpha"]  # (runs, C, S, A)
      moved = np.linalg.norm((a - 1.0 / a.shape[-1]).reshape(a.shape[0], a.shape[1], -1), axis=-1).mean(-1)
    u, p = stats.mann_whitney_greater(moved, l2)
    out.append(dict(finding="4a: a combined controller seeded from two learned split ones hardly moves",
                    test="one-sided Mann-Whitney U: L2 distance a fresh 1-1 policy moved from uniform > the "
                         f"distance the seeded one moved from its seed; held if p < {ALPHA}",
                    held=bool(p < ALPHA), statistic=u, p_value=p,
                    detail=dict(seeded_l2_median=float(np.nanmedian(l2)), fresh_l2_median=float(np.nanmedian(moved)))))
    split_pi = {int(r["seed"]): float(r["intrinsic_pi_final"]) for r in r12}
    ratio = np.array([float(r["intrinsic_pi_final"]) / split_pi.get(int(r["seed"]), np.nan) for r in incremental_rows])
    lo, hi = stats.bootstrap_ci(ratio)
    out.append(dict(finding="4b: ... and its PI is about twice the split value",
                    test="bootstrap 95 % CI of mean(PI combined / PI of the split controller, same seed); "
                         "held if the CI lies within [1.5, 2.5]", held=bool(1.5 <= lo and hi <= 2.5),
                    statistic=float(np.nanmean(ratio)), p_value=float(np.mean(np.abs(_boot_means(ratio) - 2) > 0.5)),
                    ci=[lo, hi]))
  return out


def _boot_means(x, n_boot=10_000, seed=0):
  x = np.asarray(x, float)
  x = x[np.isfinite(x)]
  if len(x) == 0:
    return np.array([np.nan])
  rng = np.random.default_rng(seed)
  return x[rng.integers(0, len(x), (n_boot, len(x)))].mean(1)


# ----------------------------------------------------------------------------- the report


def table(rows, cfg) -> str:
  lines = ["| config | runs | intrinsic PI [bits] | % of bound | recorded PI [bits] | % of log2 900 | recorded PI, Miller-Madow | windowed coverage [bits] |",
           "|---|---|---|---|---|---|---|---|"]
  for label in dict.fromkeys(r["label"] for r in rows):
    sub = [r for r in rows if r["label"] == label]
    pi, bound = _num(sub, "intrinsic_pi_final"), _num(sub, "intrinsic_pi_bound")
    rec, mm, wc = _num(sub, "recorded_pi"), _num(sub, "recorded_pi_mm"), _num(sub, "windowed_coverage_mean")
    f = lambda x: f"{np.nanmean(x):.3f} ± {np.nanstd(x, ddof=1) if np.isfinite(x).sum() > 1 else 0:.3f}"
    lines.append(f"| {label} | {len(sub)} | {f(pi)} | {100 * np.nanmean(pi / bound):.1f} | {f(rec)} | "
                 f"{100 * np.nanmean(rec) / math.log2(900):.1f} | {f(mm)} | {f(wc)} |")
  return "\n".join(lines)


def report(d: pathlib.Path, incremental: pathlib.Path | None = None) -> dict:
  d = pathlib.Path(d)
  cfg, rows, cohorts = load(d)
  figs = d / "figures"
  figs.mkdir(exist_ok=True)
  made = []

  def fig(name, fn, *a, **kw):
    fn(figs / name, *a, **kw)
    made.append(name)

  fig("intrinsic_pi.png", fig_pi, cfg, cohorts)
  fig("trajectories.png", fig_trajectories, cfg, cohorts)
  fig_coverage(figs / "coverage_entropy.png", figs / "windowed_coverage.png", cfg, cohorts)
  made += ["coverage_entropy.png", "windowed_coverage.png"]
  fig("policies.png", fig_policies, cfg, cohorts)
  if (d / "analysis" / "summary.csv").is_file():
    acfg, _, analysis = load(d / "analysis")
    if "sensors" in analysis[0] and "actions" in analysis[0]:
      fig("transients.png", fig_transients, acfg, analysis)
  exp = cfg["experiment"]
  if len(exp["bins"]) > 1:
    fig("sweep_bins.png", fig_sweep, rows, "bins", "bins per sensor / action", log=True)
  if len(exp["robots"]) > 2:
    fig("sweep_chain_length.png", fig_sweep, rows, "robots", "robots in the chain")
  swept = [k for k, v in exp["physics"].items() if isinstance(v, list)]
  for key in swept:
    fig(f"sweep_{key}.png", fig_sweep, rows, f"physics.{key}", key)
  if swept:  # every embodiment as the wheel lag it makes (MuJoCo C step response)
    from pimax.world import chain, probe
    fixed = {k: v for k, v in exp["physics"].items() if not isinstance(v, list)}
    lags = {}
    for r in rows:
      point = dict(fixed, **{k: type(exp["physics"][k][0])(float(r[f"physics.{k}"])) for k in swept})
      key = tuple(sorted(point.items()))
      if key not in lags:
        lags[key] = probe.lag_and_slip(chain.ChainParams(**point))[0]
      r["wheel_lag"] = lags[key]
    fig("sweep_wheel_lag.png", fig_sweep, rows, "wheel_lag", "fraction of a command step covered in 0.1 s")
  n_seeds = exp["seeds"] if isinstance(exp["seeds"], int) else len(exp["seeds"])
  if n_seeds >= 64:
    fig_seeds(figs / "seeds_pi_hist.png", figs / "seeds_ci.png", rows)
    made += ["seeds_pi_hist.png", "seeds_ci.png"]
  inc_rows = load(incremental)[1] if incremental else None
  found = findings(rows, cohorts, cfg, inc_rows)
  (d / "findings.json").write_text(json.dumps(found, indent=2))
  steps = exp["steps"]
  md = [f"# {exp['name']}: report", "",
        f"{len(rows)} runs, {steps:,} control steps each ({steps * 0.1 / 3600:.2f} simulated hours), "
        f"layout {cfg['layout']['backend']} × {cfg['layout']['device_count']}. "
        f"{sum(r['status'] == 'failed' for r in rows)} run(s) failed.", "",
        "## Final values (mean ± sd over seeds)", "", table(rows, cfg), "", "## Findings (SPEC §6)", "",
        "| finding | test | held | statistic | p |", "|---|---|---|---|---|"]
  for f in found:
    md.append(f"| {f['finding']} | {f['test']} | {'**held**' if f['held'] else 'not held'} | "
              f"{f['statistic']:.4g} | {f['p_value']:.3g} |")
  md += ["", "## Figures", ""] + [f"![{m}](figures/{m})" for m in made]
  (d / "report.md").write_text("\n".join(md) + "\n")
  return dict(figures=made, findings=found)
