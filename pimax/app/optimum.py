"""`pimax optimum`: the attainable maximum of J on each controller's learned world model.

J(alpha) = I(S';S) at p = pi(alpha, delta), the stationary distribution of the model chain
(`rule.j_of`). For every controller, its final delta is held fixed and J is maximised over its
own policy family by exact natural-gradient ascent (`rule.exact_gradient`, the replicator step
of the rule, `rule.replicator`) from K random starts at once (vmapped, float32). Each start is
ascended until it converges, tracked per start: its natural-gradient residual
max |alpha (F - <alpha, F>)| (the replicator's own direction, which vanishes at a maximum on the
simplex's boundary as inside it, where the tangent gradient does not) falls below ``tol``; a
converged start is held there while the others go on. ``max_steps`` is a safety cap only; the
share of starts that converged before it is reported. Each start's step is adaptive (`_ascent`),
at most ``eta`` = 4: a fixed step overshoots where J is steep, and some starts cycled.

  j_learned             J of the learned policy on its own model
  j_best                the best J found (over the K starts and an ascent from the learned policy)
  ratio_q10/q50/q90     quantiles over the starts of (the local maximum each reached / j_best)
  share_within_1pct     the share of starts that ended within 1 % of j_best
  converged_share       the share of starts whose residual fell below ``tol`` before ``max_steps``
  distinct_maxima       how many maxima the converged starts found: clusters of their endpoints in
                        policy space, single linkage at `CLUSTER_TV` of the distance
                        d(a, b) = sum_s (pi_a(s) + pi_b(s)) / 2 * TV(a(.|s), b(.|s)) (the total
                        variation per state, weighted by how often each policy's chain visits it,
                        so that states neither visits do not count). Not by J: symmetric maxima
                        (a policy and its mirror image) have one J and are distinct maxima.
  low_visit_mass        the stationary mass pi(s) alpha(a|s) the best policy puts on (s, a) rows of
                        delta visited fewer than 1 000 times: the maximum is attainable on the
                        *model*, which is not the world, and this says how far to trust it

For a combined controller the split subfamily embedded in the same model is ascended too:
alpha(a_l, a_r | s_l, s_r) = alpha_l(a_l|s_l) alpha_r(a_r|s_r) (`maps.combined_policy`, right
wheel major), each factor by its own natural-gradient step, from K product starts; the full
family is ascended from the same product starts (rows ``family = "split-subfamily"`` and
``"full-from-product"``), so the two are paired by controller and start. This tests the
geometry of the joint J on the combined controllers' own models; it does not test what two
split learners do on their own models.

Models: a results directory whose cohort arrays keep delta, a checkpoint (DIR/checkpoints/STEP),
or cohort files recovered from elsewhere (e.g. `git show REV:DIR/cohort_0.npz > c0.npz`) with
``--like DIR`` naming the directory whose config.json describes them.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import pathlib
import re
import time

import numpy as np

from pimax import results

LOW_VISITS = 1000
CLUSTER_TV = 0.01  # endpoints closer than this (weighted total variation) are one maximum
J_SLACK = 1e-6  # bits: a step may lower J by float32 rounding (about 8 ulps at 1 bit), no more
GROW = 1.25  # an accepted step's growth, up to --eta
COLUMNS = ("cohort", "label", "control", "bins", "run", "seed", "controller", "family", "starts", "steps", "j_learned",
           "j_best", "ratio_q10", "ratio_q50", "ratio_q90", "share_within_1pct", "converged_share", "distinct_maxima",
           "low_visit_mass")


@dataclasses.dataclass(frozen=True)
class Models:
  """One cohort's learned controllers: (runs, C, S, A) alpha and n_sa, (runs, C, S, A, S) delta."""

  cohort: results.CohortInfo
  runs: np.ndarray  # (runs,) run index
  seeds: np.ndarray  # (runs,)
  alpha: np.ndarray
  delta: np.ndarray
  n_sa: np.ndarray
  source: str


def _from_arrays(c: results.CohortInfo, z: dict, source: str) -> Models:
  if "delta" not in z:
    raise results.NotResults(f"{source}: holds no delta (the learned model; `pimax slim --drop-model` removes it): "
                             f"point at a checkpoint, or recover the file from before the slim (git show REV:PATH)")
  n = c.size
  return Models(cohort=c, runs=np.asarray([r.index for r in c.runs]), seeds=np.asarray([r.seed for r in c.runs]),
                alpha=np.asarray(z["alpha"])[:n], delta=np.asarray(z["delta"])[:n], n_sa=np.asarray(z["n_sa"])[:n],
                source=source)


def load(paths: list[pathlib.Path], like: pathlib.Path | None = None) -> tuple[pathlib.Path, list[Models]]:
  """(the results directory the models belong to, every cohort's Models) from ``paths``:
  one results directory, one checkpoint directory, or cohort files with ``like``."""
  paths = [pathlib.Path(p) for p in paths]
  first = paths[0]
  if first.is_dir() and (first / "config.json").is_file() and len(paths) == 1:
    res = results.load(first, arrays=False)
    return first, [_from_arrays(c.spec, c.arrays(), str(c.path)) for c in res.cohorts]
  if first.is_dir() and first.name.isdigit() and first.parent.name == "checkpoints" and len(paths) == 1:
    d = first.parent.parent
    from pimax.engine import checkpoint
    exp, meta = results.read_config(d)
    _, saved = checkpoint.restore_host(d, int(first.name))
    out = []
    for c in results.cohorts_of(exp, meta):
      learner = saved[c.index].learner
      out.append(_from_arrays(c, {k: getattr(learner, k) for k in ("alpha", "delta", "n_sa")},
                              f"{first} cohort {c.index}"))
    return d, out
  if like is None:
    raise results.NotResults(f"{first}: not a results directory or a checkpoint (DIR/checkpoints/STEP); cohort "
                             f"files need --like DIR, the results directory whose config.json describes them")
  exp, meta = results.read_config(like)
  cohorts = {c.index: c for c in results.cohorts_of(exp, meta)}
  out = []
  for p in paths:
    m = re.fullmatch(r"cohort_(\d+)\.npz", p.name)
    if not m or int(m.group(1)) not in cohorts:
      raise results.NotResults(f"{p}: expected a file named cohort_<i>.npz, i one of {sorted(cohorts)} of {like}")
    with np.load(p) as z:
      out.append(_from_arrays(cohorts[int(m.group(1))], {k: z[k] for k in z.files}, str(p)))
  return pathlib.Path(like), out


# ------------------------------------------------------------------------------ the ascent


def residual(alpha, f, floor):
  """max |alpha (F - <alpha, F>)| over a policy's rows: the natural-gradient (replicator)
  direction, zero at any maximum on the simplex, its boundary included. The ascent holds each
  entry >= ``floor``: an entry at the floor whose F is below the mean of its row's free entries
  is at its bound (it would go lower) and drops out, and the mean is taken over the free
  entries (the Karush-Kuhn-Tucker conditions of the floored simplex: the free entries of a row
  have one F, the bound ones a lower F)."""
  import jax.numpy as jnp
  low = alpha <= floor * (1 + 1e-3)
  free = lambda x: jnp.where(low, 0.0, x)
  mean = jnp.sum(free(alpha * f), -1, keepdims=True) / jnp.maximum(jnp.sum(free(alpha), -1, keepdims=True), floor)
  gap = f - mean
  at_bound = low & (gap <= 0)
  return jnp.max(jnp.where(at_bound, 0.0, jnp.abs(alpha * gap)))


def _ascent(family, params, tol: float, check_every: int, max_steps: int, floor: float, eta: float):
  """Ascends each of the batch ``params`` until its residual < tol (tested every check_every
  steps; a converged start is held), or max_steps. Each start's step is its own and adaptive: a
  step that lowers J by more than `J_SLACK` is refused and the start's step halved, an accepted
  one grows it by `GROW` up to ``eta``, so J never falls (a fixed step overshoots where the
  model chain is nearly reducible and J is steep, and some starts cycled there for ever).
  Returns (endpoints, their J, steps taken per start, converged per start)."""
  import jax
  import jax.numpy as jnp
  j_of, grad_of, step = family
  res = lambda ps: jax.vmap(residual, in_axes=(0, 0, None))(ps, jax.vmap(grad_of)(ps), floor)

  def one(x, j, e):
    cand = step(x, e)
    jc = j_of(cand)
    ok = jc >= j - J_SLACK
    return jnp.where(ok, cand, x), jnp.where(ok, jc, j), jnp.where(ok, jnp.minimum(e * GROW, eta), e / 2)

  def cond(c):
    _, _, _, done, _, k = c
    return jnp.any(~done) & (k < max_steps)

  def body(c):
    ps, js, es, done, taken, k = c
    moved, mj, me = jax.lax.fori_loop(0, check_every, lambda _, q: jax.vmap(one)(*q), (ps, js, es))
    keep = lambda new, old: jnp.where(done.reshape(done.shape + (1,) * (old.ndim - 1)), old, new)
    ps, js, es = keep(moved, ps), keep(mj, js), keep(me, es)
    taken = jnp.where(done, taken, k + check_every)
    return ps, js, es, done | (res(ps) < tol), taken, k + check_every

  done0 = res(params) < tol
  j0 = jax.vmap(j_of)(params)
  e0 = jnp.full(done0.shape, eta, params.dtype)
  zero = jnp.zeros(done0.shape, jnp.int32)
  ps, js, _, done, taken, _ = jax.lax.while_loop(cond, body, (params, j0, e0, done0, zero, 0))
  return ps, js, taken, done


def _full_family(delta, floor):
  """(J of a policy (S, A) on one model, its gradient F = dJ/dalpha, one natural-gradient step of a given size)."""
  from pimax.core import rule
  grad = lambda a: rule.exact_gradient(delta, a)
  return (lambda a: rule.j_of(delta, a)), grad, (lambda a, eta: rule.replicator(a, grad(a), eta, floor))


def _split_family(delta, floor):
  """The same for a factor pair (2, b, b): alpha = combined_policy(alpha_l, alpha_r), each
  factor stepped by its own gradient."""
  import jax

  from pimax.core import maps, rule
  jf = lambda lr: rule.j_of(delta, maps.combined_policy(lr[0], lr[1]))
  grad = jax.grad(jf)
  return jf, grad, (lambda lr, eta: jax.vmap(rule.replicator, in_axes=(0, 0, None, None))(lr, grad(lr), eta, floor))


def policy_distance(a: np.ndarray, b: np.ndarray, pi_a: np.ndarray, pi_b: np.ndarray) -> float:
  """sum_s (pi_a(s) + pi_b(s)) / 2 * TV(a(.|s), b(.|s)) of two policies (S, A)."""
  return float(np.sum((pi_a + pi_b) / 2 * 0.5 * np.abs(a - b).sum(-1)))


def count_maxima(alphas: np.ndarray, pis: np.ndarray, converged: np.ndarray, threshold: float = CLUSTER_TV) -> int:
  """Clusters (single linkage at ``threshold`` of `policy_distance`) of the converged endpoints
  ``alphas`` (K, S, A) with their stationary distributions ``pis`` (K, S)."""
  from scipy.cluster.hierarchy import fcluster, linkage
  idx = np.flatnonzero(converged)
  if len(idx) <= 1:
    return len(idx)
  a, p = np.asarray(alphas, np.float64)[idx], np.asarray(pis, np.float64)[idx]
  # A float32 stationary solve leaves states its chain hardly visits at about -1e-9: as weights
  # they are 0 (a negative weight would make a distance negative, which no linkage takes).
  p = np.maximum(p, 0.0)
  p /= p.sum(-1, keepdims=True)
  n = len(idx)
  condensed = np.array([policy_distance(a[i], a[j], p[i], p[j]) for i in range(n) for j in range(i + 1, n)])
  return int(fcluster(linkage(condensed, "single"), threshold, "distance").max())


def _dirichlet(rng, shape) -> np.ndarray:
  x = rng.gamma(1.0, size=shape)
  return (x / x.sum(-1, keepdims=True)).astype(np.float32)


def _summary(j_ends: np.ndarray, best: float, converged: np.ndarray, maxima: int) -> dict:
  ratio = j_ends / best if best > 0 else np.full_like(j_ends, np.nan)
  q10, q50, q90 = np.quantile(ratio, [0.1, 0.5, 0.9])
  return dict(ratio_q10=float(q10), ratio_q50=float(q50), ratio_q90=float(q90),
              share_within_1pct=float(np.mean(j_ends >= 0.99 * best)),
              converged_share=float(np.mean(converged)), distinct_maxima=maxima)


def _controller_rows(m: Models, c: int, j: int, starts: int, delta, j_learned: float, a: dict, pis) -> list[dict]:
  """Run j's controller c: its rows (the full family, and for a combined controller the split
  subfamily and the full family from the same product starts) from its ascents ``a``."""
  from pimax.core import rule
  spec = m.cohort
  base = dict(cohort=spec.index, label=spec.label, control=spec.control, bins=spec.bins, run=int(m.runs[j]),
              seed=int(m.seeds[j]), controller=c, starts=starts, j_learned=j_learned)
  low = np.asarray(m.n_sa[j, c]) < LOW_VISITS

  def low_mass(alpha):
    pi = np.asarray(rule.stationary(rule.transition(alpha, delta)))
    return float((pi[:, None] * np.asarray(alpha))[low].sum())

  def maxima(alphas, converged):
    return count_maxima(np.asarray(alphas), np.asarray(pis(alphas, delta)), np.asarray(converged))
  j_end = np.asarray(a["j_ends"], np.float64)
  all_j = np.concatenate([j_end, np.asarray(a["j_from_learned"], np.float64)])
  best_i = int(np.argmax(all_j))
  best_alpha = a["ends"][best_i] if best_i < starts else a["from_learned"][0]
  best = float(all_j[best_i])
  rows = [dict(base, family="full", steps=int(np.max(a["k"])), j_best=best,
               **_summary(j_end, best, np.asarray(a["ok"]), maxima(a["ends"], a["ok"])),
               low_visit_mass=low_mass(best_alpha), ratios=j_end / best)]
  if spec.control == "combined":
    js_split, js_pf = np.asarray(a["j_split"], np.float64), np.asarray(a["j_pf"], np.float64)
    best_pair = max(best, float(js_split.max()), float(js_pf.max()))
    for fam, js, kk, alphas, oks in (("split-subfamily", js_split, a["ks"], a["lr"], a["ok_s"]),
                                     ("full-from-product", js_pf, a["kf"], a["pf"], a["ok_f"])):
      i = int(np.argmax(js))
      rows.append(dict(base, family=fam, steps=int(np.max(kk)), j_best=best_pair,
                       **_summary(js, best_pair, np.asarray(oks), maxima(alphas, oks)),
                       low_visit_mass=low_mass(alphas[i]), ratios=js / best_pair))
  return rows


def optimise(models: list[Models], starts: int = 64, tol: float = 1e-5, max_steps: int = 100_000, check_every: int = 50,
             eta: float = 4.0, floor: float = 1e-6, seed: int = 0, quiet: bool = False) -> list[dict]:
  """The rows of optimum.csv (module docstring), one per controller and family; each also holds
  ``ratios``, every start's (local maximum / j_best), for the figures and optimum_starts.npz."""
  import jax
  import jax.numpy as jnp
  from tqdm import tqdm

  from pimax.core import maps, rule

  # Every run's controller c of a cohort ascends at once (vmap over their models): on a CPU
  # one ascent's small operations cost more in dispatch than in arithmetic.
  many = lambda fam: jax.jit(jax.vmap(lambda d, x: _ascent(fam(d, floor), x, tol, check_every, max_steps, floor, eta)))
  full, split = many(_full_family), many(_split_family)
  j_one = jax.jit(rule.j_of)
  product = jax.jit(jax.vmap(jax.vmap(lambda lr: maps.combined_policy(lr[0], lr[1]))))
  pis = jax.jit(jax.vmap(lambda a, d: rule.stationary(rule.transition(a, d)), in_axes=(0, None)))
  todo = [(m, c) for m in models for c in range(m.alpha.shape[1])]
  rows = []
  bar = tqdm(total=sum(len(m.runs) for m, _ in todo), desc="optimum: controllers", disable=quiet, unit="ctrl")
  for m, c in todo:
    spec = m.cohort
    deltas, learned = jnp.asarray(m.delta[:, c], jnp.float32), jnp.asarray(m.alpha[:, c], jnp.float32)
    s_n, a_n = learned.shape[1:]
    rngs = [np.random.default_rng([seed, int(r), c]) for r in m.runs]
    starts0 = jnp.asarray(np.stack([_dirichlet(rng, (starts, s_n, a_n)) for rng in rngs]))
    ends, j_ends, k, ok = full(deltas, starts0)
    from_learned, j_from_learned, _, _ = full(deltas, learned[:, None])
    fam = dict(ends=ends, j_ends=j_ends, k=k, ok=ok, from_learned=from_learned, j_from_learned=j_from_learned)
    if spec.control == "combined":
      b = spec.bins
      lr0 = jnp.asarray(np.stack([_dirichlet(rng, (starts, 2, b, b)) for rng in rngs]))
      lr, j_split, ks, ok_s = split(deltas, lr0)
      pf, j_pf, kf, ok_f = full(deltas, product(lr0))
      fam.update(lr=product(lr), j_split=j_split, ks=ks, ok_s=ok_s, pf=pf, j_pf=j_pf, kf=kf, ok_f=ok_f)
    for j in range(len(m.runs)):
      rows += _controller_rows(m, c, j, starts, deltas[j], float(j_one(deltas[j], learned[j])),
                               {key: v[j] for key, v in fam.items()}, pis)
      bar.update(1)
  bar.close()
  rows.sort(key=lambda r: (r["cohort"], r["run"], r["controller"]))  # stable: each controller's families in order
  return rows


def run(paths: list[pathlib.Path], out: pathlib.Path | None = None, like: pathlib.Path | None = None,
        quiet: bool = False, command: str | None = None, **kw) -> pathlib.Path:
  """Loads the models, optimises, writes optimum.csv, optimum.json (the settings and what was read)
  and the figures under ``out`` (default: DIR/optimum); ``command``, the command line that asked,
  goes into optimum.json beside the machine. Returns ``out``."""
  import csv
  d, models = load(paths, like)
  out = pathlib.Path(out) if out else d / "optimum"
  out.mkdir(parents=True, exist_ok=True)
  t0 = time.perf_counter()
  rows = optimise(models, quiet=quiet, **kw)
  from pimax.results import atomic, atomic_text

  def table(tmp):
    with open(tmp, "w", newline="") as f:
      w = csv.DictWriter(f, fieldnames=COLUMNS, extrasaction="ignore")
      w.writeheader()
      w.writerows(rows)

  def starts(tmp):
    with open(tmp, "wb") as f:
      np.savez_compressed(f, **{f"{r['label']}|{r['family']}|{r['run']}|{r['controller']}": r["ratios"] for r in rows})
  atomic(out / "optimum.csv", table)
  atomic(out / "optimum_starts.npz", starts)
  import jax
  defaults = {k: p.default for k, p in inspect.signature(optimise).parameters.items()
              if p.default is not inspect.Parameter.empty and k != "quiet"}
  settings = dict(defaults, **kw)
  from pimax import machine
  device = str(jax.devices()[0].device_kind)
  atomic_text(out / "optimum.json", json.dumps(dict(
      experiment=str(d), sources=[m.source for m in models], settings=settings, low_visits=LOW_VISITS,
      wall_s=round(time.perf_counter() - t0, 1), jax=jax.__version__, device=device,
      command=command,
      machine=machine.describe(device)), indent=2))
  from pimax.report import figures_beyond
  figures_beyond.optimum(out, rows)
  return out
