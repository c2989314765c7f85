"""Is a faster physics setting (or another simulator) the same experiment? Fidelity of a
candidate against a baseline, judged physically and statistically (the chain is chaotic: any
two integrators diverge, so trajectories are not compared).

Not a test. For each candidate results directory against a baseline one (same experiment,
other physics or simulator):

  physics      MuJoCo C on the candidate's parameters: wheel lag (fraction of a -3/4 -> +3/4
               command step covered in one control period) within 5 % (relative) of a
               dt = 0.002 s reference, straight-line slip <= 5 % absolute, and 10^4 control
               steps of random commands on chains of 1, 3, 5: hinges within their soft limit,
               every robot inside the walls, upright, finite
  statistics   per configuration, final intrinsic PI, recorded PI (Miller-Madow), coverage
               entropy and windowed coverage over seeds: two one-sided Welch t tests (TOST) of
               equivalence within a margin, at level 0.05; and the smallest margin the seeds
               support (|difference| + t_0.95 * its standard error). Margins: fixed per metric
               (--margins fixed, the MARGINS below), or set per configuration and metric from
               the seed spread (--margins spread: SPREAD x the baseline's standard deviation
               over seeds, half a standard deviation: a small effect); beside it the other
               question, two-sided: do they differ at all (Welch t and Mann-Whitney U p-values)
The physics checks run only where the candidate's physics differ from the baseline's. One new
JSON per call, with the command, commit, machine and versions.

  python -m benchmarks.fidelity --baseline results/fidelity/root-front --candidate results/fidelity/root-centre \
      --name centre --out results/bench/fidelity_root.json
  python -m benchmarks.fidelity --baseline DIR_MJX --candidate DIR_MUJOCO --name mujoco --margins spread \
      --out results/bench/fidelity_simulator.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib

import numpy as np
import scipy.stats

from pimax import results as R
from pimax.chain import probe
from pimax.chain.params import ChainParams
from pimax.report import stats
from tests import sanity as sanity_check  # the physical sanity check the tests apply, at length

# The physics defaults of config.json schema 1 (pimax before the latency work): a schema-1
# directory is read with these, explicitly, here only.
SCHEMA_1_PHYSICS = dict(timestep=0.01, substeps=10, integrator="Euler", root="front")

SPREAD = 0.5
MARGINS = {"intrinsic_pi_final": 0.05, "recorded_pi_mm": 0.10, "coverage_entropy_final": 0.15,
           "windowed_coverage_mean": 0.15}
LEVEL = 0.05


@dataclasses.dataclass(frozen=True)
class Runs:
  """A results directory's summary rows by configuration, and its resolved physics."""

  dir: pathlib.Path
  physics: dict
  by_config: dict  # label -> rows
  steps: int
  seeds: int
  fuse: str
  simulator: str


def load(d: pathlib.Path) -> Runs:
  import csv
  meta = json.loads((d / "config.json").read_text())
  exp = meta["experiment"]
  if meta.get("schema_version", 1) >= 2:
    physics = meta["physics"][0]
  else:
    physics = dataclasses.asdict(ChainParams(**dict(SCHEMA_1_PHYSICS, **exp["physics"])))
  with open(d / "summary.csv") as f:
    rows = [{k: R._typed(v) for k, v in r.items()} for r in csv.DictReader(f)]
  by: dict = {}
  for r in rows:
    by.setdefault(r["label"], []).append(r)
  seeds = exp["seeds"] if isinstance(exp["seeds"], int) else len(exp["seeds"])
  return Runs(d, physics, by, exp["steps"], seeds, str(exp.get("fuse")), meta["layout"].get("simulator", "mjx"))


def physics_checks(p: ChainParams) -> dict:
  ref = dataclasses.replace(p, timestep=0.002, substeps=int(round(p.control_dt / 0.002)))
  lag, slip = probe.lag_and_slip(p)
  lag_ref, slip_ref = probe.lag_and_slip(ref)
  sane = {n: sanity_check.sanity(p, n, seed=n) for n in (1, 3, 5)}
  ok_sane = all(s["finite"] and s["max_hinge"] <= p.hinge_range + 0.05 and
                s["max_xy"] <= p.arena_side / 2 - p.body_diameter / 2 + 0.01 and s["min_up"] > 0.999
                for s in sane.values())
  return dict(lag=lag, lag_reference=lag_ref, lag_rel_dev=abs(lag - lag_ref) / lag_ref, slip=slip,
              slip_reference=slip_ref, sanity=sane,
              passed=bool(abs(lag - lag_ref) / lag_ref <= 0.05 and abs(slip) <= 0.05 and ok_sane))


def equivalence(base: Runs, cand: Runs, margins: str = "fixed") -> list[dict]:
  rows = []
  for label, brows in base.by_config.items():
    crows = cand.by_config.get(label)
    if crows is None:
      continue
    for key, fixed in MARGINS.items():
      x, y = R.finite(crows, key), R.finite(brows, key)
      margin = SPREAD * stats.sd(y) if margins == "spread" else fixed
      diff, p = stats.tost(x, y, margin)
      se = float(np.sqrt(x.var(ddof=1) / len(x) + y.var(ddof=1) / len(y)))
      dof = len(x) + len(y) - 2
      t = float(scipy.stats.t.ppf(1 - LEVEL, dof))
      rows.append(dict(config=label, metric=key, seeds=[len(y), len(x)], baseline_mean=float(y.mean()),
                       candidate_mean=float(x.mean()), baseline_sd=stats.sd(y), candidate_sd=stats.sd(x),
                       difference=diff, ci90=[diff - t * se, diff + t * se], margin=margin, p_tost=p,
                       equivalent=bool(p < LEVEL), smallest_supported_margin=abs(diff) + t * se,
                       # the other question: is there a difference at all (two-sided)?
                       p_welch=float(scipy.stats.ttest_ind(x, y, equal_var=False).pvalue),
                       p_mann_whitney=float(scipy.stats.mannwhitneyu(x, y, alternative="two-sided").pvalue)))
  return rows


def plot(path: pathlib.Path, base: Runs, cands: dict) -> None:
  from pimax.report import figures
  plt = figures.plt()
  keys = list(MARGINS)
  labels = list(base.by_config)
  fig, axes = plt.subplots(len(keys), len(labels), figsize=(3.2 * len(labels), 2.4 * len(keys)), squeeze=False,
                           layout="constrained")
  for j, label in enumerate(labels):
    for i, key in enumerate(keys):
      ax = axes[i][j]
      series = [("baseline", R.finite(base.by_config[label], key))]
      for name, cand in cands.items():
        series.append((name, R.finite(cand.by_config.get(label, []), key)))
      for k, (_name, v) in enumerate(series):
        ax.scatter(np.full(len(v), k) + np.random.default_rng(k).uniform(-0.15, 0.15, len(v)), v, s=6, alpha=0.6)
        ax.errorbar(k + 0.3, v.mean(), yerr=stats.sd(v), fmt="o", color="k", capsize=3)
      ax.set_xticks(range(len(series)), [s[0] for s in series], fontsize=7)
      ax.set(title=label, ylabel=f"{key} [bits]")
  fig.suptitle("Final metrics over seeds (dots), mean ± sd (black), baseline vs candidate physics", fontsize=9)
  fig.savefig(path, dpi=100)
  plt.close(fig)


def main():
  ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("--baseline", type=pathlib.Path, required=True)
  ap.add_argument("--candidate", type=pathlib.Path, action="append", required=True)
  ap.add_argument("--name", action="append", default=None, help="a label per candidate")
  ap.add_argument("--margins", choices=["fixed", "spread"], default="fixed",
                  help="fixed per metric (MARGINS), or SPREAD x the baseline's seed sd per configuration")
  ap.add_argument("--out", type=pathlib.Path, default=pathlib.Path("results/bench/fidelity.json"))
  args = ap.parse_args()
  from benchmarks import common
  base = load(args.baseline)
  names = args.name or [c.name for c in args.candidate]
  out = dict(common.provenance(),
             baseline=dict(dir=str(args.baseline), physics=base.physics, steps=base.steps, seeds=base.seeds,
                           fuse=base.fuse, simulator=base.simulator),
             margins=dict(rule=args.margins, fixed=MARGINS, spread=SPREAD), level=LEVEL, candidates={})
  cands = {}
  for name, d in zip(names, args.candidate, strict=False):
    cand = load(d)
    cands[name] = cand
    p = ChainParams(**{k: v for k, v in cand.physics.items() if k in ChainParams.__dataclass_fields__})
    eq = equivalence(base, cand, args.margins)
    phys = physics_checks(p) if cand.physics != base.physics else dict(passed=True, note="the baseline's physics")
    out["candidates"][name] = dict(dir=str(d), physics=cand.physics, fuse=cand.fuse, steps=cand.steps, seeds=cand.seeds,
                                   simulator=cand.simulator, physics_checks=phys, equivalence=eq,
                                   all_equivalent=all(r["equivalent"] for r in eq))
    if "lag" in phys:
      print(f"\n{name}: lag {phys['lag']:.3f} (reference {phys['lag_reference']:.3f}, {phys['lag_rel_dev']:.1%}), "
            f"slip {phys['slip']:.1%}, sanity {'ok' if phys['passed'] else 'FAILED'}")
    else:
      print(f"\n{name}: {cand.simulator} against {base.simulator}, the same physics")
    print(f"{'config':<8}{'metric':<26}{'baseline':>16}{'candidate':>16}{'diff':>8}{'90% CI':>18}{'margin':>8}"
          f"{'p':>9}{'smallest':>9}")
    for r in eq:
      print(f"{r['config']:<8}{r['metric']:<26}{r['baseline_mean']:>9.3f}±{r['baseline_sd']:.3f}"
            f"{r['candidate_mean']:>9.3f}±{r['candidate_sd']:.3f}{r['difference']:>+8.3f}"
            f"{'[{:+.3f}, {:+.3f}]'.format(*tuple(r['ci90'])):>18}{r['margin']:>8.2f}{r['p_tost']:>9.2g}"
            f"{r['smallest_supported_margin']:>9.3f}{'' if r['equivalent'] else '  not shown'}"
            f"   (difference: Welch p {r['p_welch']:.2g}, Mann-Whitney p {r['p_mann_whitney']:.2g})")
  path = common.write(args.out, out)
  plot(path.with_suffix(".png"), base, cands)
  print(f"wrote {path} and {path.with_suffix('.png')}")


if __name__ == "__main__":
  main()
