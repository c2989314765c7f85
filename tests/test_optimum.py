"""`pimax optimum`: exact natural-gradient ascent reaches the known maximum of a tabular model,
the split subfamily of a combined controller is ascended factor by factor, and the command
runs on a results directory, a checkpoint and a recovered cohort file."""

import csv
import json
import shutil

import numpy as np
import pytest

from pimax import results
from pimax.app import optimum
from pimax.core import maps
from pimax.tabular import worlds as tabular
from tests import helpers
from tests.helpers import cli_run


def _models(delta, alpha, n_sa, control, bins):
  runs = (results.files.CohortInfo(index=0, robots=1, control=control, bins=bins, runs=()),)
  c = runs[0]
  return optimum.Models(cohort=c, runs=np.arange(1), seeds=np.arange(1), alpha=alpha[None, None],
                        delta=delta[None, None], n_sa=n_sa[None, None], source="made up")


def test_the_ascent_finds_the_capacity_of_a_noisy_identity_model():
  delta = tabular.noisy_identity(4, 0.1).astype(np.float32)
  uniform = np.full((4, 4), 0.25, np.float32)
  for visits, low in ((np.full((4, 4), 5000), 0.0), (np.zeros((4, 4), int), 1.0)):
    (row,) = optimum.optimise([_models(delta, uniform, visits, "split", 4)], starts=16, max_steps=2000, quiet=True)
    assert row["j_best"] == pytest.approx(helpers.noisy_identity_max_pi(4, 0.1), abs=2e-4)
    assert row["j_learned"] == pytest.approx(0.0, abs=1e-5)  # the uniform policy: no information
    assert row["family"] == "full" and 0 < row["share_within_1pct"] <= 1
    assert np.all(np.asarray(row["ratios"]) <= 1 + 1e-6) and row["ratio_q10"] <= row["ratio_q50"] <= row["ratio_q90"]
    assert row["low_visit_mass"] == pytest.approx(low, abs=1e-4)


def test_a_combined_controller_is_ascended_over_its_split_subfamily_too():
  """Two independent noisy-identity wheels as one combined model (right wheel major): the split
  subfamily holds the optimum (the sum of the wheels' capacities), and both families reach it."""
  w = tabular.noisy_identity(2, 0.05).astype(np.float32)
  b = 2
  delta = np.einsum("lmx,rny->rlnmyx", w, w).reshape(b * b, b * b, b * b)
  alpha = np.asarray(maps.combined_policy(np.full((b, b), 0.5), np.full((b, b), 0.5)), np.float32)
  rows = optimum.optimise([_models(delta, alpha, np.full((4, 4), 5000), "combined", b)], starts=8, max_steps=2000,
                          quiet=True)
  assert [r["family"] for r in rows] == ["full", "split-subfamily", "full-from-product"]
  both = 2 * helpers.noisy_identity_max_pi(2, 0.05)
  for r in rows:
    assert r["j_best"] == pytest.approx(both, abs=2e-4)
  assert max(rows[1]["ratios"]) == pytest.approx(1.0, abs=2e-4)  # the subfamily reaches it itself


def _ends(delta, starts: int, seed: int = 0):
  """Endpoints, their J, and whether each converged, of the full family's ascent from random starts."""
  import jax
  import jax.numpy as jnp

  from pimax.core import rule
  n_s, n_a = delta.shape[:2]
  a0 = jnp.asarray(optimum._dirichlet(np.random.default_rng(seed), (starts, n_s, n_a)))
  ends, j, _, ok = jax.jit(lambda a: optimum._ascent(optimum._full_family(jnp.asarray(delta), 1e-6), a, 1e-5, 50,
                                                      20_000, 1e-6, 1.0))(a0)
  pis = jax.vmap(lambda a: rule.stationary(rule.transition(a, jnp.asarray(delta))))(ends)
  return np.asarray(ends), np.asarray(j), np.asarray(pis), np.asarray(ok)


@pytest.mark.parametrize("n,maxima", [(2, 2), (3, 6)])
def test_maxima_are_counted_as_clusters_of_converged_endpoints(n, maxima):
  """A noisy identity world's maxima are its n! permutation policies, one J apiece: counted in
  policy space they are n! maxima (J alone would merge them into one)."""
  delta = tabular.noisy_identity(n, 0.1).astype(np.float32)
  ends, j, pis, ok = _ends(delta, 48)
  assert ok.all()
  top = j >= 0.999 * j.max()
  assert optimum.count_maxima(ends[top], pis[top], ok[top]) == maxima
  assert len(np.unique(np.round(j[top] / j.max(), 3))) == 1  # what counting J values saw
  perms = {tuple(e.argmax(-1)) for e in ends[top]}
  assert len(perms) == maxima and all(len(set(p)) == n for p in perms)  # each a permutation
  assert optimum.count_maxima(ends, pis, np.zeros(len(ends), bool)) == 0  # unconverged ones count for none


def test_the_adaptive_step_never_lowers_j_where_a_fixed_one_does():
  """A nearly deterministic 4-state model (each command sends each state to one next state):
  from one of 32 starts the fixed step eta = 4 ends 2 000 steps lower than it began (it
  overshoots where J is steep); the ascent's refused-and-halved steps never lower J."""
  import jax
  import jax.numpy as jnp

  from pimax.core import rule
  rng = np.random.default_rng(1)
  for _ in range(2):  # the second draw of this generator is such a model
    nxt = rng.integers(0, 4, size=(4, 4))
  delta = np.full((4, 4, 4), 1e-3)
  delta[np.arange(4)[:, None], np.arange(4)[None], nxt] += 1
  d = jnp.asarray((delta / delta.sum(-1, keepdims=True)).astype(np.float32))
  x0 = jnp.asarray(optimum._dirichlet(np.random.default_rng(0), (32, 4, 4)))
  j0 = np.asarray(jax.vmap(lambda a: rule.j_of(d, a))(x0))
  j_of, _, step = optimum._full_family(d, 1e-6)
  fixed = jax.jit(lambda x: jax.lax.fori_loop(0, 2000, lambda _, q: jax.vmap(lambda a: step(a, 4.0))(q), x))(x0)
  assert np.sum(np.asarray(jax.vmap(j_of)(fixed)) < j0 - 1e-3) >= 1
  _, j, _, _ = jax.jit(lambda a: optimum._ascent(optimum._full_family(d, 1e-6), a, 1e-5, 50, 2000, 1e-6, 4.0))(x0)
  assert np.all(np.asarray(j) >= j0 - optimum.J_SLACK)


def test_the_distance_weighs_states_by_how_often_the_chains_visit_them():
  a = np.array([[0.9, 0.1], [0.5, 0.5]])
  b = np.array([[0.9, 0.1], [0.0, 1.0]])  # differs only in state 1
  assert optimum.policy_distance(a, b, np.array([1.0, 0.0]), np.array([1.0, 0.0])) == 0.0
  assert optimum.policy_distance(a, b, np.array([0.5, 0.5]), np.array([0.5, 0.5])) == pytest.approx(0.25)
  assert optimum.count_maxima(np.stack([a, b]), np.array([[1.0, 0], [1.0, 0]]), np.ones(2, bool)) == 1


def test_the_residual_vanishes_at_a_vertex_and_not_before():
  import jax.numpy as jnp
  f = jnp.asarray([[0.04, -1.23], [-1.23, 0.04]])
  vertex = jnp.asarray([[1 - 1e-6, 1e-6], [1e-6, 1 - 1e-6]])
  assert float(optimum.residual(vertex, f, 1e-6)) == 0.0  # at the floor and wanting lower: at its bound
  inside = jnp.asarray([[0.9, 0.1], [0.1, 0.9]])
  assert float(optimum.residual(inside, f, 1e-6)) == pytest.approx(0.9 * 0.1 * 1.27, rel=1e-5)


@pytest.mark.slow  # a toy run (compiled) and the command in a subprocess
def test_the_command_on_a_directory_a_checkpoint_and_a_recovered_file(toy, tmp_path):
  _, out = toy
  d = tmp_path / "toy"
  shutil.copytree(out, d)
  proc = cli_run("optimum", d, "--starts", "4", "--max-steps", "100", "--quiet")
  assert proc.returncode == 0, proc.stdout
  with open(d / "optimum" / "optimum.csv") as f:
    rows = list(csv.DictReader(f))
  res = results.load(d)
  # 1-2/b3: 2 runs x 2 controllers; 1-1/b3: 2 runs x 1 controller x 3 families
  assert len(rows) == 2 * 2 + 2 * 3 and {r["label"] for r in rows} == {c.label for c in res.cohorts}
  assert all(float(r["j_best"]) >= float(r["j_learned"]) - 1e-5 for r in rows if r["family"] == "full")
  assert (d / "optimum" / "optimum_learned.png").is_file() and (d / "optimum" / "optimum_geometry.png").is_file()
  meta = json.loads((d / "optimum" / "optimum.json").read_text())
  assert meta["settings"]["starts"] == 4 and meta["machine"]["cpu"]["logical_cpus"] >= 1
  assert meta["command"] == f"pimax optimum {d} --starts 4 --max-steps 100 --quiet"
  ck = sorted((d / "checkpoints").iterdir())[-1]
  proc = cli_run("optimum", ck, "--starts", "4", "--max-steps", "100", "--quiet", "--out", tmp_path / "ck")
  assert proc.returncode == 0, proc.stdout
  with open(tmp_path / "ck" / "optimum.csv") as f:
    again = list(csv.DictReader(f))
  assert [r["j_learned"] for r in again] == [r["j_learned"] for r in rows]  # the same models, from the checkpoint
  recovered = tmp_path / "cohort_0.npz"
  shutil.copy(d / "cohort_0.npz", recovered)
  proc = cli_run("optimum", recovered, "--like", d, "--starts", "4", "--max-steps", "100", "--quiet", "--out",
                 tmp_path / "file")
  assert proc.returncode == 0, proc.stdout
  results.slim(d, model=False)
  proc = cli_run("optimum", d, "--starts", "4")
  assert proc.returncode == 2 and "holds no delta" in proc.stderr


def test_a_stationary_weight_rounded_below_zero_counts_as_none():
  """A float32 solve gives an unvisited state a weight of about -1e-9: the endpoints still
  cluster (no negative distance), and that state's policy row does not split them."""
  a = np.array([[0.5, 0.5], [1.0, 0.0]])
  b = np.array([[0.5, 0.5], [0.0, 1.0]])
  c = np.array([[1.0, 0.0], [0.5, 0.5]])
  pis = np.array([[1.0 + 2e-9, -2e-9], [1.0 + 1e-9, -1e-9], [0.5, 0.5]])
  assert optimum.count_maxima(np.stack([a, b, c]), pis, np.ones(3, bool)) == 2
