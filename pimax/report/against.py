"""Two parts of a report that need more than one directory's summary.

`pimax report DIR --against BASE`: every configuration DIR shares with BASE (same chain length,
control, bins and sweep point), compared by distribution over seeds, metric by metric: another
rule (`learning.gradient`), another commit (whose float32 rounding differs, so no bit-identity
is expected), another machine. Two-sided Mann–Whitney U per configuration and metric, Holm's
step-down correction over all of them together (one family: the question "does anything
differ?").

The optimum's findings: where a directory (or a joined part) holds `pimax optimum`'s output
(DIR/optimum/optimum.csv and optimum_starts.npz), how close each configuration's learned
policies get to the maximum of J on their own models, and the geometric hypothesis on the
combined controllers' models, tested per seed: does ascent over the full policy family from the
same product starts end in lower local maxima, or in more distinct ones, than ascent over the
split subfamily?

Where both have an optimum, the share of the attainable J each run's policies reached (per run,
the mean over its controllers of J learned / J attainable) is compared too. J of a directory
written before J was logged (no ``pi_at_stationary_final``) comes from its
optimum.csv (``j_learned`` of the full family: J of the final policy on its final model, the
same quantity), when there is one.
"""

from __future__ import annotations

import csv
import math
import pathlib

import numpy as np
import scipy.stats

from pimax import results
from pimax.report import stats

ALPHA = 0.05
METRICS = (("intrinsic_pi_final", "intrinsic PI [bits]"),
           ("pi_at_stationary_final", "J, PI at the stationary p [bits]"),
           ("recorded_pi_mm", "recorded PI, Miller–Madow [bits]"),
           ("windowed_coverage_mean", "windowed coverage [bits]"))
J_KEY = "pi_at_stationary_final"
SHARE = ("learned_over_attainable", "J learned / attainable on its model")  # both with an optimum only


def _dirs(res: results.Results) -> list[pathlib.Path]:
  return [p.dir for p in res.parts] if res.parts else [res.dir]


def optimum_rows(res: results.Results) -> list[dict]:
  """optimum.csv's rows of every part of ``res`` that has one (numbers as floats), each with
  ``ratios``: every start's local maximum / best, from optimum_starts.npz."""
  out = []
  for d in _dirs(res):
    f = d / "optimum" / "optimum.csv"
    if not f.is_file():
      continue
    starts = np.load(d / "optimum" / "optimum_starts.npz")
    with open(f, newline="") as fh:
      for r in csv.DictReader(fh):
        row = {k: (v if k in ("label", "control", "family") else float(v)) for k, v in r.items()}
        row["ratios"] = starts[f"{r['label']}|{r['family']}|{r['run']}|{r['controller']}"]
        out.append(row)
  order = {c.label: i for i, c in enumerate(res.cohorts)}  # a join's parts in the whole experiment's order
  return sorted(out, key=lambda r: order.get(r["label"], len(order)))


def _per_run(rows: list[dict], label: str, family: str, key: str) -> dict[int, float]:
  """{run: the mean of ``key`` over the run's controllers} for one configuration and family."""
  by: dict[int, list] = {}
  for r in rows:
    if r["label"] == label and r["family"] == family:
      by.setdefault(int(r["run"]), []).append(r[key])
  return {k: float(np.mean(v)) for k, v in sorted(by.items())}


def values(res: results.Results, point, key: str, opt: list[dict] | None = None) -> np.ndarray:
  """One metric per run of a report point; J from optimum.csv where the summary lacks it."""
  opt = optimum_rows(res) if opt is None and key in (J_KEY, SHARE[0]) else opt
  if key == SHARE[0]:
    assert opt is not None  # optimum_rows returns a list, empty where there is no optimum/
    share = [dict(r, share=r["j_learned"] / r["j_best"]) for r in opt if r["family"] == "full"]
    by = _per_run(share, point.cohort.label, "full", "share")
    return np.array([by.get(int(r["run"]), math.nan) for r in point.rows])
  x = results.finite(point.rows, key)
  if key == J_KEY and not np.isfinite(x).any():
    assert opt is not None
    j = _per_run(opt, point.cohort.label, "full", "j_learned")
    x = np.array([j.get(int(r["run"]), math.nan) for r in point.rows])
  return x


def two_sided(x, y) -> float:
  """Two-sided Mann–Whitney U p over the finite values (NaN if either side has none)."""
  x, y = x[np.isfinite(x)], y[np.isfinite(y)]
  if len(x) == 0 or len(y) == 0:
    return math.nan
  return float(scipy.stats.mannwhitneyu(x, y, alternative="two-sided").pvalue)


def compare(res: results.Results, base: results.Results, points) -> list[dict]:
  """One row per shared configuration and metric: means, sds, medians, the two-sided p, its
  Holm-adjusted p over every row, and ``values``/``base_values`` (per run) for the figure."""
  key = lambda p: (p.spec.robots, p.spec.control, p.spec.bins, p.values)
  theirs = {key(p): p for p in points(base)}
  opt_here, opt_base = optimum_rows(res), optimum_rows(base)
  out = []
  for p in points(res):
    b = theirs.get(key(p))
    if b is None:
      continue
    for metric, name in METRICS + ((SHARE,) if opt_here and opt_base else ()):
      x, y = values(res, p, metric, opt_here), values(base, b, metric, opt_base)
      out.append(dict(label=p.label, metric=metric, name=name, n=int(np.isfinite(x).sum()),
                      n_base=int(np.isfinite(y).sum()), mean=float(np.nanmean(x)) if np.isfinite(x).any() else None,
                      mean_base=float(np.nanmean(y)) if np.isfinite(y).any() else None,
                      text=stats.mean_sd(x), text_base=stats.mean_sd(y), p_value=two_sided(x, y),
                      values=x.tolist(), base_values=y.tolist()))
  adjusted: list = list(stats.holm([r["p_value"] for r in out])) if out else []
  size = int(np.isfinite([r["p_value"] for r in out]).sum()) if out else 0
  for r, a in zip(out, adjusted, strict=False):
    r["p_holm"] = float(a) if np.isfinite(a) else None
    r["p_value"] = r["p_value"] if np.isfinite(r["p_value"]) else None
    r["family_size"] = size
  return out


def reading(r: dict) -> str:
  """'higher here' / 'lower here' (at α, also under Holm, or alone), or level."""
  if r["p_value"] is None:
    return "n/a (no values on one side)"
  if r["p_value"] >= ALPHA:
    return "level (no difference shown)"
  way = "higher here" if r["mean"] > r["mean_base"] else "lower here"
  if r["p_holm"] is not None and r["p_holm"] < ALPHA:
    return f"**{way}**, also under Holm over {r['family_size']}"
  return f"{way} alone, not under Holm over {r['family_size']}"


def attainable(res: results.Results, opt: list[dict] | None = None) -> list[dict]:
  """Per configuration with an optimum: mean J learned and attainable (full family, over
  controllers), their ratio, and the median over controllers of the median start's end / best."""
  opt = optimum_rows(res) if opt is None else opt
  out = []
  for label in dict.fromkeys(r["label"] for r in opt):
    full = [r for r in opt if r["label"] == label and r["family"] == "full"]
    jl, jb = np.array([r["j_learned"] for r in full]), np.array([r["j_best"] for r in full])
    out.append(dict(label=label, controllers=len(full), j_learned=float(jl.mean()), j_learned_sd=stats.sd(jl),
                    j_best=float(jb.mean()), j_best_sd=stats.sd(jb), learned_over_best=float(jl.mean() / jb.mean()),
                    median_start=float(np.median([r["ratio_q50"] for r in full])),
                    share_within_1pct=float(np.mean([r["share_within_1pct"] for r in full])),
                    low_visit_mass_median=float(np.median([r["low_visit_mass"] for r in full]))))
  return out


def geometry(res: results.Results, opt: list[dict] | None = None) -> list[dict]:
  """The geometric hypothesis per combined configuration with an optimum, paired by seed (per
  run, the mean over its controllers and starts): "the full family ends in lower local maxima
  than the split subfamily" (one-sided Wilcoxon signed-rank, full < split, of local maximum /
  best) and "... in more distinct maxima" (full > split). Holm over all of them together."""
  opt = optimum_rows(res) if opt is None else opt
  out = []
  for label in dict.fromkeys(r["label"] for r in opt if r["family"] == "split-subfamily"):
    mean_ratio = lambda fam, label=label: {k: float(np.mean(v)) for k, v in _group(opt, label, fam).items()}
    full, split = mean_ratio("full-from-product"), mean_ratio("split-subfamily")
    runs = sorted(full.keys() & split.keys())
    f, s = np.array([full[k] for k in runs]), np.array([split[k] for k in runs])
    df, ds = (np.array([v[k] for k in runs]) for v in (_per_run(opt, label, "full-from-product", "distinct_maxima"),
                                                         _per_run(opt, label, "split-subfamily", "distinct_maxima")))
    # optimum.csv from before converged_share counted distinct endpoint values, not maxima
    counted = ("distinct maxima (clusters of converged endpoints in policy space)"
               if all("converged_share" in r for r in opt) else "distinct endpoint values (to 1e-3 of the best)")
    for what, x, y, alt, text in (("lower", f, s, "less", "ends in lower local maxima (local maximum / best)"),
                                  ("more", df, ds, "greater", f"ends in more {counted}")):
      p = _wilcoxon(x, y, alt)
      opposite = _wilcoxon(x, y, "greater" if alt == "less" else "less")
      out.append(dict(label=label, hypothesis=what, finding=f"G: on {label}'s own models the full family {text} "
                      "than the split subfamily, from the same product starts", pairs=len(runs),
                      full=float(np.mean(x)), split=float(np.mean(y)), p_value=p, p_opposite=opposite,
                      seeds_full_higher=int((x > y).sum())))
  adjusted: list = list(stats.holm([r["p_value"] for r in out])) if out else []
  for r, a in zip(out, adjusted, strict=False):
    r["p_holm"] = float(a)
    r["family_size"] = len(out)
    r["held"] = bool(r["p_value"] < ALPHA)
    r["held_holm"] = bool(a < ALPHA)
  return out


def _group(opt, label, family) -> dict[int, list[float]]:
  by: dict[int, list[float]] = {}
  for r in opt:
    if r["label"] == label and r["family"] == family:
      by.setdefault(int(r["run"]), []).extend(np.asarray(r["ratios"], float).tolist())
  return by


def _wilcoxon(x, y, alternative: str) -> float:
  if len(x) == 0 or np.all(x == y):
    return math.nan if len(x) == 0 else 1.0
  return float(scipy.stats.wilcoxon(x, y, alternative=alternative).pvalue)


def markdown(res: results.Results, base: results.Results | None, compared: list[dict], attained: list[dict],
             geo: list[dict], fmt_p) -> list[str]:
  """report.md's sections for the comparison and the optimum (empty where there is neither)."""
  md = []
  if base is not None:
    md += [f"## Against {base.dir}", "",
           f"Each configuration both hold, by distribution over seeds (mean ± sd): two-sided Mann–Whitney U, "
           f"and Holm's correction over all {compared[0]['family_size'] if compared else 0} tests together "
           f"(α = {ALPHA}). 'Level' means no difference was shown with these seeds, not that there is none.", "",
           f"| config | metric | here | {base.dir.name} | p | Holm p | reading |", "|---|---|---|---|---|---|---|"]
    md += [f"| {r['label']} | {r['name']} | {r['text']} | {r['text_base']} | {fmt_p(r['p_value'])} | "
           f"{fmt_p(r['p_holm'])} | {reading(r)} |" for r in compared]
    md += [""]
  if attained:
    md += [
      "## The attainable maximum on the learned models (`optimum/`)",
      "",
      "J learned: the final policy's J on its final model; attainable: the best J natural-gradient ascent found on "
      "that model over the controller's own family (mean ± sd over controllers). Median start: the median over "
      "controllers of where the median start ends, as a share of the best.",
      "",
      "| config | controllers | J learned [bits] | J attainable [bits] | learned / attainable | median start | "
      "starts within 1 % | low-visit mass (median) |",
      "|---|---|---|---|---|---|---|---|",
    ]
    md += [f"| {a['label']} | {a['controllers']} | {a['j_learned']:.3f} ± {a['j_learned_sd']:.3f} | "
           f"{a['j_best']:.3f} ± {a['j_best_sd']:.3f} | {a['learned_over_best']:.2f} | {a['median_start']:.2f} | "
           f"{100 * a['share_within_1pct']:.0f} % | {a['low_visit_mass_median']:.2g} |" for a in attained]
    md += [""]
  if geo:
    md += [
      "### The geometric hypothesis",
      "",
      "Per seed, the mean over its controllers and starts; one-sided Wilcoxon signed-rank over the seeds, in the "
      f"hypothesis's direction (p) and the opposite one; Holm over the {len(geo)} tests. It tests the geometry of J "
      "on the combined controllers' own models, not what two split learners do on theirs.",
      "",
      "| finding | pairs | full | split | seeds full higher | p | p opposite | Holm p | reading |",
      "|---|---|---|---|---|---|---|---|---|",
    ]
    md += [f"| {g['finding']} | {g['pairs']} | {g['full']:.3f} | {g['split']:.3f} | {g['seeds_full_higher']} | "
           f"{fmt_p(g['p_value'])} | {fmt_p(g['p_opposite'])} | {fmt_p(g['p_holm'])} | "
           f"{'**held**, also under Holm' if g['held_holm'] else ('held alone' if g['held'] else 'not shown')} |"
           for g in geo]
    md += [""]
  return md
