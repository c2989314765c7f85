"""`pimax report DIR`: figures, a table in the study's layout and its findings, tested.

Everything comes from `pimax.results.load`: the configurations from the typed config (not
from label strings, so an experiment of 3 or 8 bins gets its findings too), time from its
control period, bounds from its bins, the wheel lag of every physics point from config.json.
Reads DIR's analysis run if there is one, an incremental experiment's directory (finding 4)
and an upscaling branch with its from-scratch comparison if given. Writes DIR/figures/*.png,
DIR/report.md and DIR/findings.json.
"""

from __future__ import annotations

import json
import math
import pathlib
from collections.abc import Sequence

import numpy as np

from pimax import results
from pimax.report import against as against_
from pimax.report import claims, figures, figures_beyond, stats


def table(res: results.Results) -> str:
  """Final values per configuration (and point of the sweep axes), in the study's layout, over
  seeds. Each recorded-PI
  estimate stands beside its own estimator's null (the pairing of X_t and X_t+1 broken); a
  directory written before the Miller–Madow null existed shows it n/a."""
  rb = res.exp.metrics.record_bins
  lines = ["| config | seeds | intrinsic PI [bits] | 95 % CI | % of bound | recorded PI, plug-in [bits] | its null | "
           f"plug-in − null | recorded PI, Miller–Madow | its null | MM − null | % of log2 {rb * rb} | "
           "windowed coverage [bits] |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
  for c in claims.points(res):
    pi, bound = results.finite(c.rows, "intrinsic_pi_final"), results.finite(c.rows, "intrinsic_pi_bound")
    rec, null, mm, mm_null = (results.finite(c.rows, k) for k in ("recorded_pi", "recorded_pi_null", "recorded_pi_mm",
                                                                 "recorded_pi_mm_null"))
    wc = results.finite(c.rows, "windowed_coverage_mean")
    lo, hi = stats.bootstrap_ci(pi)
    lines.append(f"| {c.label} | {np.isfinite(pi).sum()} | {stats.mean_sd(pi)} | [{lo:.3f}, {hi:.3f}] | "
                 f"{100 * np.nanmean(pi / bound):.1f} | {stats.mean_sd(rec)} | {stats.mean_sd(null)} | "
                 f"{stats.mean_sd(rec - null)} | {stats.mean_sd(mm)} | {stats.mean_sd(mm_null)} | "
                 f"{stats.mean_sd(mm - mm_null)} | {100 * np.nanmean(rec) / math.log2(rb * rb):.1f} | "
                 f"{stats.mean_sd(wc)} |")
  return "\n".join(lines)


def _lags(res: results.Results) -> list[dict]:
  """Each row with its wheel lag (from config.json's physics points) as a 'wheel_lag' column: new rows."""
  axes = res.exp.physics_axes()
  out = []
  for r in res.rows:  # by value: directories from before the points' order was fixed list them in the file's order
    want = {k: float(r[f"physics.{k}"]) for k in axes}
    p = next(p for p in res.meta["physics"] if all(np.isclose(float(p[k]), v) for k, v in want.items()))
    out.append(dict(r, wheel_lag=p["wheel_lag"]))
  return out


ESTIMATORS = {"float32-sorted": "float32, summed over the sorted codes (an earlier pimax)",
              "float64-counts": "float64, from the histogram's counts"}


def estimators_note(parts) -> str:
  """Which recorded-PI estimator computed the values (config.json's ``estimators``); for a join
  whose parts used different ones, which part used which."""
  used = {str(p.dir): p.meta["estimators"]["recorded_pi"] for p in parts}
  kinds = sorted(set(used.values()))
  if len(kinds) == 1:
    return f"Its end-of-run value is computed in {ESTIMATORS.get(kinds[0], kinds[0])}."
  return ("The parts computed it differently (the two agree to within ~1e-6 bits on a 5·10^5-step record): "
          + "; ".join(f"{d}: {ESTIMATORS.get(k, k)}" for d, k in used.items()) + ".")


def _figures(res: results.Results) -> list[str]:
  """Draws every figure the results have data for into DIR/figures; returns their names."""
  figs = res.dir / "figures"
  figs.mkdir(exist_ok=True)
  made = []

  def fig(name, fn, *a):
    fn(*a)
    made.append(name)

  fig("intrinsic_pi.png", figures.intrinsic_pi, figs / "intrinsic_pi.png", [c.spec for c in res.cohorts],
      [c.arrays()["intrinsic_pi"] for c in res.cohorts], res.exp.metrics.log_every, res.control_dt, res.exp.steps,
      res.branch_step)
  fig("trajectories.png", figures.trajectories, figs / "trajectories.png", res)
  figures.coverage(figs / "coverage_entropy.png", figs / "windowed_coverage.png", res)
  made += ["coverage_entropy.png", "windowed_coverage.png"]
  fig("policies.png", figures.policies, figs / "policies.png", res)
  fig("recorded_pi.png", figures.recorded_pi, figs / "recorded_pi.png", res)
  analysis = res.analysis()
  if analysis is not None:
    fig("transients.png", figures.transients, figs / "transients.png", analysis)
  rows = [dict(r) for r in res.rows]
  swept = list(res.swept)
  if len(res.bins) > 1:
    fig("sweep_bins.png", figures.sweep, figs / "sweep_bins.png", rows, "bins", "bins per sensor and action", True,
        swept)
  if len(res.robots) > 2:
    fig("sweep_chain_length.png", figures.sweep, figs / "sweep_chain_length.png", rows, "robots",
        "robots in the chain", False, swept)
  for key in swept:
    fig(f"sweep_{key}.png", figures.sweep, figs / f"sweep_{key}.png", rows, key, key, False, swept)
  if res.exp.physics_axes():
    # the lag is a function of all physics axes together: one line over all of them
    fig("sweep_wheel_lag.png", figures.sweep, figs / "sweep_wheel_lag.png", _lags(res), "wheel_lag",
        "wheel lag: fraction of a command step\ncovered in one control period", False,
        [k for k in swept if not k.startswith("physics.")])
  if len(res.exp.seed_list) >= 64:
    figures.seeds(figs / "seeds_pi_hist.png", figs / "seeds_ci.png", res.rows)
    made += ["seeds_pi_hist.png", "seeds_ci.png"]
  return made


def _markdown(res: results.Results, parts: list, found: list, made: list, joined: bool, extra: Sequence = ()) -> str:
  """report.md: what ran where, the table of final values, the findings, the figures."""
  steps, dt = res.exp.steps, res.control_dt
  where = res.where if not joined else "; ".join(f"{', '.join(c.label for c in p.cohorts)} from {p.dir}: {p.where}"
                                                    for p in parts)
  md = [
    f"# {res.exp.name}: report",
    "",
    f"{len(res.rows)} runs, {steps:,} control steps each ({steps * dt / 3600:.2f} simulated hours at "
    f"{dt:g} s per control step){';' if joined else ','} {where}. "
    f"{sum(r['status'] == 'failed' for r in res.rows)} run(s) "
    f"failed.",
    "",
    "## Final values (mean ± sd over seeds; CI: 95 % bootstrap of the mean)",
    "",
    table(res),
    "",
    "Recorded PI: plug-in and Miller–Madow I(X_t; X_t+1) per robot over the last "
    f"{min(res.exp.metrics.record_window, steps):,} steps; each beside its null: the same estimator with the "
    f"pairing broken ({res.exp.metrics.null_shifts} circular shifts), i.e. that estimator's bias. "
    + estimators_note(parts),
    "",
    "## Findings",
    "",
    f"Each finding names its test, at α = {claims.ALPHA}. Where a sweep repeats a comparison at several points "
    "(bin counts, physics values), Holm's step-down correction runs over those points (the last column, of "
    "how many); a claim about one point needs it, a claim that holds at every point does not. "
    f"'Not shown' means the test did not reach α with {res.exp.seeds} seeds: not that the effect is absent.",
    "",
    "| finding | test | reading | result | p | Holm p (of) |",
    "|---|---|---|---|---|---|",
  ]
  for f in found:
    holm = "" if f.get("family_size", 1) == 1 else f"{claims.fmt_p(f.get('p_holm'))} ({f['family_size']})"
    md.append(f"| {f['finding']} | {f['test']} | {claims.verdict(f, res.exp.seeds)} | {f['summary']} | "
              f"{claims.fmt_p(f['p_value'])} | {holm} |")
  md += [""] + list(extra)
  md += ["## Figures", ""] + [f"![{m}](figures/{m})" for m in made]
  return "\n".join(md) + "\n"


def report(d: pathlib.Path, incremental: pathlib.Path | None = None, upscaled: pathlib.Path | None = None,
           scratch: pathlib.Path | None = None, joined: tuple = (), against: tuple = ()) -> dict:
  """Writes DIR's figures, findings.json and report.md; with ``joined``, directories that ran
  other configurations of the same experiment apart (`results.join`) are reported with it as one;
  with ``against`` (a directory and those joined to it), each configuration both hold compared by
  distribution (`against.compare`). Where DIR or a part has `pimax optimum`'s output, the
  attainable maximum and the geometric hypothesis too; those and the comparison go to
  DIR/against.json."""
  res = results.load(d)
  parts = [res] + [results.load(j) for j in joined]
  res = results.join(*parts) if joined else res
  base = None
  if against:
    base_parts = [results.load(a) for a in against]
    base = results.join(*base_parts) if len(base_parts) > 1 else base_parts[0]
  compared = against_.compare(res, base, claims.points) if base is not None else []
  opt = against_.optimum_rows(res)
  attained, geo = against_.attainable(res, opt), against_.geometry(res, opt)
  inc = results.load(incremental) if incremental else None
  up = results.load(upscaled) if upscaled else None
  scr = results.load(scratch) if scratch else None
  made = _figures(res)
  if compared and base is not None:
    figures_beyond.against(res.dir / "figures" / "against.png", compared, base.dir.name)
    made.append("against.png")
  found = claims.findings(res, inc)
  if up is not None and scr is not None:
    found += claims.upscaling(up, scr)
  results.atomic_text(res.dir / "findings.json", json.dumps(found, indent=2))
  extra = against_.markdown(res, base, compared, attained, geo, claims.fmt_p)
  results.atomic_text(res.dir / "report.md", _markdown(res, parts, found, made, bool(joined), extra))
  if compared or attained:
    results.atomic_text(res.dir / "against.json", json.dumps(dict(
        base=[str(a) for a in against], compared=compared, attainable=attained, geometry=geo), indent=2))
  return dict(figures=made, findings=found, against=compared, attainable=attained, geometry=geo)

