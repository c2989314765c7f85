"""`pimax report DIR`: figures, a table in the study's layout and its findings, tested.

Everything comes from `pimax.results.load`: the configurations from the typed config (not
from label strings, so an experiment of 3 or 8 bins gets its findings too), time from its
control period, bounds from its bins, the wheel lag of every physics point from config.json.
Reads DIR's analysis run if there is one, an incremental experiment's directory (finding 4)
and an upscaling branch with its from-scratch comparison if given. Writes DIR/figures/*.png,
DIR/report.md and DIR/findings.json.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
from collections.abc import Sequence

import numpy as np

from pimax import results
from pimax.report import against as against_
from pimax.report import figures, stats

ALPHA = 0.05


@dataclasses.dataclass(frozen=True)
class Point:
  """One configuration at one point of the experiment's sweep axes: a cohort's runs that share
  every swept value. An experiment without sweeps has one point per cohort."""

  cohort: results.CohortResult
  values: tuple  # ((dotted key, value), ...) of the sweep axes
  index: np.ndarray  # the runs' positions in the cohort's arrays (and rows)

  @property
  def rows(self) -> list:
    return [self.cohort.rows[j] for j in self.index]

  @property
  def spec(self):
    return self.cohort.spec

  @property
  def label(self) -> str:
    return self.cohort.label + (f", {_values_text(self.values)}" if self.values else "")

  def mean_pi(self):
    """(first, final) logged intrinsic PI per run, the mean over its controllers."""
    pi = self.cohort.arrays()["intrinsic_pi"][self.index].mean(-1)
    return pi[:, 0], pi[:, -1]


def _values_text(values) -> str:
  """'torque_limit=0.003, servo_gain=0.002' for ((dotted key, value), ...)."""
  return ", ".join(f"{k.split('.')[-1]}={v:g}" if isinstance(v, float) else f"{k.split('.')[-1]}={v}"
                   for k, v in values)


def points(res: results.Results) -> list[Point]:
  """Every cohort at every point of the sweep axes, in cohort order, then point order."""
  axes = list(res.swept)
  out = []
  for c in res.cohorts:
    by: dict = {}
    for j, row in enumerate(c.rows):
      by.setdefault(tuple(row.get(k) for k in axes), []).append(j)
    out += [Point(c, tuple(zip(axes, key, strict=False)), np.asarray(idx)) for key, idx in by.items()]
  return out


def _by_value(key):
  """(bins, ((dotted key, value), ...)) ordered by number where a value is one (3 bins before 12,
  1e-05 before 0.002), else by its text."""
  bins, values = key
  num = lambda v: (0, float(v), "") if isinstance(v, (int, float)) and not isinstance(v, bool) else (1, 0.0, str(v))
  return (bins, tuple((k, num(v)) for k, v in values))


def _finding(name, test, held, statistic=None, p_value=None, ci=None, summary="", family=None, **detail):
  """One finding; ``family``: the same comparison at every point and bin count of a sweep (default:
  the name), the set Holm's correction runs over (`corrected`)."""
  return dict(finding=name, test=test, held=bool(held), statistic=statistic, p_value=p_value, ci=ci,
              summary=summary, family=family or name, detail=detail)


def corrected(found: list[dict]) -> list[dict]:
  """Each finding with ``p_holm`` (Holm's step-down correction over its family, the same
  comparison at each point of the sweep), ``family_size`` and ``held_holm`` (held, and still so
  with the corrected p)."""
  out = [dict(f) for f in found]
  for fam in dict.fromkeys(f["family"] for f in out):
    members = [f for f in out if f["family"] == fam]
    adjusted = stats.holm([np.nan if f["p_value"] is None else f["p_value"] for f in members])
    for f, p in zip(members, adjusted, strict=False):
      f["p_holm"] = None if not np.isfinite(p) else float(p)
      f["family_size"] = len(members)
      f["held_holm"] = bool(f["held"] and (len(members) == 1 or (f["p_holm"] is not None and f["p_holm"] < ALPHA)))
  return out


def verdict(f: dict, seeds: int) -> str:
  """A finding's reading: held (and whether Holm's correction over its family keeps it), or not
  shown with these seeds, which is not the same as absent."""
  if not f["held"]:
    return f"not shown ({seeds} seeds)"
  if f.get("family_size", 1) == 1:
    return "**held**"
  return (f"**held**, also under Holm over {f['family_size']}" if f["held_holm"]
          else f"held alone, not under Holm over {f['family_size']}")


def _fmt_p(p) -> str:
  return "n/a" if p is None or not np.isfinite(p) else (f"{p:.2g}" if p >= 1e-4 else "< 1e-4")


def findings(res: results.Results, incremental: results.Results | None = None) -> list[dict]:
  """The findings of docs/method.md §6, per bins value and per point of the sweep axes (a
  physics sweep is never pooled). An analysis run (learning frozen) is tested for exploration
  only: the learning findings are about learning."""
  out = []
  learned = not res.exp.learning.frozen
  pts = points(res)
  keys = sorted({(p.spec.bins, p.values) for p in pts}, key=_by_value)
  for b, values in keys:
    here = [p for p in pts if p.spec.bins == b and p.values == values]
    sfx = (f" (bins {b})" if len(res.bins) > 1 else "") + (f" ({_values_text(values)})" if values else "")
    find = lambda robots, control, here=here: next(
      (p for p in here if (p.spec.robots, p.spec.control) == (robots, control)), None
    )
    if learned:
      # 1. The rule raises intrinsic PI in every configuration: final > first logged value over seeds.
      tests = {p.cohort.label: stats.mann_whitney_greater(*p.mean_pi()[::-1]) for p in here}
      worst = max(tests.items(), key=lambda kv: kv[1][1] if np.isfinite(kv[1][1]) else 1.0)
      out.append(_finding(
          f"1: the rule raises the intrinsic PI in every configuration{sfx}",
          f"one-sided Mann-Whitney U per configuration, final vs first logged PI over seeds; held if every p < "
          f"{ALPHA}", all(p < ALPHA for _, p in tests.values()), statistic=worst[1][0], p_value=worst[1][1],
          summary=f"largest p {_fmt_p(worst[1][1])} ({worst[0]})", p_by_config={k: v[1] for k, v in tests.items()},
          family="1"))
      # 2. 1-2 gets close to its bound.
      single = find(1, "split")
      if single is not None:
        frac = results.finite(single.rows, "intrinsic_pi_final") / math.log2(b)
        lo, hi = stats.bootstrap_ci(frac)
        t, p = stats.t_greater(frac, 0.9)
        out.append(_finding(
            f"2: the single robot with split control ({single.cohort.label}) gets close to its bound log2 {b}{sfx}",
            "mean final PI / bound over seeds: held if the lower end of its 95 % bootstrap CI >= 0.9 "
            "(p: one-sided t test of mean > 0.9)", lo >= 0.9, statistic=float(np.nanmean(frac)), p_value=p,
            ci=[lo, hi], summary=f"{np.nanmean(frac):.1%} of the bound, 95 % CI [{lo:.1%}, {hi:.1%}]", family="2"))
    # 3. Split beats combined; longer split chains explore better than a single robot.
    pairs = [((r, "split"), (r, "combined")) for r in res.robots]
    pairs += [((r, "split"), (1, "split")) for r in res.robots if r > 1]
    for (ra, ca), (rb, cb) in pairs:
      a, bb = find(ra, ca), find(rb, cb)
      if a is None or bb is None:
        continue
      x, y = results.finite(a.rows, "windowed_coverage_mean"), results.finite(bb.rows, "windowed_coverage_mean")
      u, p = stats.mann_whitney_greater(x, y)
      out.append(_finding(
          f"3: {a.cohort.label} explores more than {bb.cohort.label} (windowed coverage entropy){sfx}",
          f"one-sided Mann-Whitney U over seeds; held if p < {ALPHA}", p < ALPHA, statistic=u, p_value=p,
          summary=f"medians {np.nanmedian(x):.2f} vs {np.nanmedian(y):.2f} bits, p {_fmt_p(p)}",
          family=f"3: {ra}-{ca} vs {rb}-{cb}"))
  if incremental is not None and learned:
    out += _finding_4(res, incremental)
  return corrected(out)


def _finding_4(res: results.Results, inc: results.Results) -> list[dict]:
  """4: a combined controller seeded from two learned split ones hardly moves, with PI about
  twice the split value."""
  out = []
  for seeded in (c for c in inc.cohorts if c.spec.control == "combined"):
    b = seeded.spec.bins
    fresh, split = res.cohort(seeded.spec.robots, "combined", b), res.cohort(seeded.spec.robots, "split", b)
    l2 = results.finite(seeded.rows, "l2_from_seed")
    moved = np.array([np.nan])
    if fresh is not None:
      a = fresh.arrays()["alpha"]  # (runs, C, S, A)
      moved = np.linalg.norm((a - 1.0 / a.shape[-1]).reshape(a.shape[0], a.shape[1], -1), axis=-1).mean(-1)
    u, p = stats.mann_whitney_greater(moved, l2)
    out.append(_finding(
        f"4a: a combined controller ({seeded.label}) seeded from two learned split ones hardly moves",
        "one-sided Mann-Whitney U: the L2 distance a fresh policy moved from uniform > the distance the seeded one "
        f"moved from its seed; held if p < {ALPHA}", p < ALPHA, statistic=u, p_value=p,
        summary=f"median L2 moved: seeded {np.nanmedian(l2):.3f}, fresh {np.nanmedian(moved):.3f}, p {_fmt_p(p)}",
        seeded_l2_median=float(np.nanmedian(l2)), fresh_l2_median=float(np.nanmedian(moved))))
    if split is None:
      continue
    split_pi = {int(r["seed"]): float(r["intrinsic_pi_final"]) for r in split.rows}
    ratio = np.array([float(r["intrinsic_pi_final"]) / split_pi.get(int(r["seed"]), np.nan) for r in seeded.rows])
    lo, hi = stats.bootstrap_ci(ratio)
    mean, p = stats.tost_one(ratio, 1.5, 2.5)
    out.append(_finding(
        f"4b: ... and its PI is about twice the split value ({seeded.label} / {split.label})",
        "mean of PI(seeded combined) / PI(its split controller, same seed): held if its 95 % bootstrap CI lies "
        "within [1.5, 2.5] (p: two one-sided t tests against 1.5 and 2.5)", 1.5 <= lo and hi <= 2.5,
        statistic=mean, p_value=p, ci=[lo, hi], summary=f"ratio {mean:.2f}, 95 % CI [{lo:.2f}, {hi:.2f}]"))
  return out


def upscaling(upscaled: results.Results, scratch: results.Results) -> list[dict]:
  """Bin upscaling (proposed in the study, never run there): runs of 2b bins seeded from
  learned b-bin runs against 2b bins from scratch, at equal total control steps."""
  out = []
  for c in upscaled.cohorts:
    s = scratch.cohort(c.spec.robots, c.spec.control, c.spec.bins)
    if s is None:
      continue
    total_up = upscaled.branch_step + upscaled.exp.steps
    for key, what in (("intrinsic_pi_final", "final intrinsic PI"), ("recorded_pi_mm", "recorded PI (MM)"),
                      ("windowed_coverage_mean", "windowed coverage")):
      x, y = results.finite(c.rows, key), results.finite(s.rows, key)
      _, p_greater = stats.mann_whitney_greater(x, y)
      _, p_less = stats.mann_whitney_greater(y, x)
      p = min(1.0, 2 * min(p_greater, p_less))
      out.append(_finding(
          f"U: {c.label} upscaled from {c.spec.bins // 2} bins vs from scratch: {what}",
          f"two-sided Mann-Whitney U over seeds, {total_up:,} vs {scratch.exp.steps:,} total control steps; "
          f"'held' means the upscaled runs are higher at p < {ALPHA}", p < ALPHA and np.nanmedian(x) > np.nanmedian(y),
          p_value=p, summary=f"medians {np.nanmedian(x):.3f} vs {np.nanmedian(y):.3f}, p {_fmt_p(p)}",
          total_steps_upscaled=total_up, total_steps_scratch=scratch.exp.steps))
  return corrected(out)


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
  for c in points(res):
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
    f"Each finding names its test, at α = {ALPHA}. Where a sweep repeats a comparison at several points "
    "(bin counts, physics values), Holm's step-down correction runs over those points (the last column, of "
    "how many); a claim about one point needs it, a claim that holds at every point does not. "
    f"'Not shown' means the test did not reach α with {res.exp.seeds} seeds: not that the effect is absent.",
    "",
    "| finding | test | reading | result | p | Holm p (of) |",
    "|---|---|---|---|---|---|",
  ]
  for f in found:
    holm = "" if f.get("family_size", 1) == 1 else f"{_fmt_p(f.get('p_holm'))} ({f['family_size']})"
    md.append(f"| {f['finding']} | {f['test']} | {verdict(f, res.exp.seeds)} | {f['summary']} | "
              f"{_fmt_p(f['p_value'])} | {holm} |")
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
  compared = against_.compare(res, base, points) if base is not None else []
  opt = against_.optimum_rows(res)
  attained, geo = against_.attainable(res, opt), against_.geometry(res, opt)
  inc = results.load(incremental) if incremental else None
  up = results.load(upscaled) if upscaled else None
  scr = results.load(scratch) if scratch else None
  made = _figures(res)
  if compared and base is not None:
    figures.against(res.dir / "figures" / "against.png", compared, base.dir.name)
    made.append("against.png")
  found = findings(res, inc)
  if up is not None and scr is not None:
    found += upscaling(up, scr)
  results.atomic_text(res.dir / "findings.json", json.dumps(found, indent=2))
  extra = against_.markdown(res, base, compared, attained, geo, _fmt_p)
  results.atomic_text(res.dir / "report.md", _markdown(res, parts, found, made, bool(joined), extra))
  if compared or attained:
    results.atomic_text(res.dir / "against.json", json.dumps(dict(
        base=[str(a) for a in against], compared=compared, attainable=attained, geometry=geo), indent=2))
  return dict(figures=made, findings=found, against=compared, attainable=attained, geometry=geo)

