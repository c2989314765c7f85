"""The study's findings as tests, with their corrections: findings 1-3 on one experiment's
summary, finding 4 on an incremental experiment, the upscaling comparison, Holm over a sweep's
points, and the verdict each gets in report.md."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from pimax import results
from pimax.report import stats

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


def fmt_p(p) -> str:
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
          summary=f"largest p {fmt_p(worst[1][1])} ({worst[0]})", p_by_config={k: v[1] for k, v in tests.items()},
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
          summary=f"medians {np.nanmedian(x):.2f} vs {np.nanmedian(y):.2f} bits, p {fmt_p(p)}",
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
        summary=f"median L2 moved: seeded {np.nanmedian(l2):.3f}, fresh {np.nanmedian(moved):.3f}, p {fmt_p(p)}",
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
          p_value=p, summary=f"medians {np.nanmedian(x):.3f} vs {np.nanmedian(y):.3f}, p {fmt_p(p)}",
          total_steps_upscaled=total_up, total_steps_scratch=scratch.exp.steps))
  return corrected(out)
