"""The mujoco simulator (MuJoCo C threads) and the flat learning step: the same numbers as the
previous per-cohort step and as a serial mj_step loop, per-run physics values as separately
compiled models, bitwise at any thread count, branches across simulators, and the options a
study uses (sensor noise, fresh physics, kept checkpoints)."""

import json

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from pimax import config, results
from pimax.chain import model as chain_model
from pimax.chain import step as chain_step
from pimax.engine import api, checkpoint, layout, program, runs
from pimax.engine import plan as plan_mod
from tests import helpers, percohort, probe
from tests.helpers import TOY, assert_trees_equal, cli_run, npz

T, LOG = 60, 20
FLAT = dict(TOY, robots=[1, 2], control=["split", "combined"], seeds=3, steps=T, chunk=T, checkpoint_every=T,
            learning=dict(schedule=["harmonic", "warm"], eta0=0.2, k0=10), sensor_noise=[0.0, 0.05],
            metrics=dict(log_every=LOG, record_window=40, coverage_window=LOG, traj_head=30, traj_tail=20,
                         traj_every=2, null_shifts=2))


@pytest.mark.slow  # compiles five programs
@pytest.mark.parametrize("gradient", ["paper", "exact"])
def test_flat_learning_is_bitwise_the_per_cohort_step(gradient):
  """Four cohorts (split and combined, 1 and 2 robots) with swept schedules and sensor noise,
  driven by the same made-up sensors and positions for 60 steps (one run of each cohort failing
  at step 30): the flat batches give every learner, state, log (intrinsic PI and J) and buffer,
  and every action, bit for bit as the per-cohort step does, with either gradient."""
  exp = config.from_dict(dict(FLAT, learning=dict(FLAT["learning"], gradient=gradient)))
  plan = plan_mod.make_plan(exp)
  flat = layout.layout(plan, range(len(plan.cohorts)))
  fp = jax.tree.map(jnp.asarray, layout.run_params(plan, flat))
  rng = np.random.default_rng(0)
  sensors = jnp.asarray(rng.uniform(-1.2, 1.2, (T, flat.wheels)), jnp.float32)
  centre = jnp.asarray(rng.uniform(-4.5, 4.5, (T, flat.runs, 2)), jnp.float32)
  bad = jnp.zeros((T, flat.runs), bool).at[30, jnp.asarray([pl.run_lo for pl in flat.places])].set(True)

  def flat_step(st, x):
    s, c, b, k = x
    cmd, carry = runs.act(flat, st)
    st, ys, _ = runs.learn(flat, exp, fp, st, s, c, b, carry)
    actions = ys.actions
    st = jax.lax.cond((k + 1) % LOG == 0, lambda q: runs.log(flat, exp, q), lambda q: q, st)
    return st, (cmd, actions)

  st0 = runs.init(flat, exp, fp, sensors[0])
  st, (cmds, actions) = jax.jit(lambda st, xs: jax.lax.scan(flat_step, st, xs))(st0, (sensors, centre, bad,
                                                                                       jnp.arange(T)))
  got = runs.to_cohorts(flat, st)
  for pl, spec in zip(flat.places, plan.cohorts, strict=False):
    p = percohort.RunParams(**{k: jnp.asarray(v) for k, v in percohort.run_params(spec).items()})
    w0 = int(flat.run_wheel_lo[pl.run_lo])
    sens = sensors[:, w0:w0 + pl.runs * 2 * spec.robots].reshape(T, pl.runs, 2 * spec.robots)
    pos, bd = centre[:, pl.run_lo:pl.run_lo + pl.runs], bad[:, pl.run_lo:pl.run_lo + pl.runs]

    def ref_step(rs, x, spec=spec, p=p):
      s, c, b, k = x
      cmd, carry = jax.lax.map(lambda q: percohort.act(spec, q), rs)
      rs, (_, a), _ = jax.lax.map(lambda xs: percohort.learn(spec, exp, *xs), (p, rs, s, c, b, carry))
      rs = jax.lax.cond((k + 1) % LOG == 0, lambda q: jax.lax.map(lambda r: percohort.log(spec, exp, r), q),
                        lambda q: q, rs)
      return rs, (cmd, a)

    rs0 = jax.vmap(lambda pp, x, spec=spec: percohort.init(spec, exp, pp, x))(p, sens[0])
    rs, (ref_cmd, ref_a) = jax.jit(lambda rs, xs: jax.lax.scan(ref_step, rs, xs))(rs0, (sens, pos, bd, jnp.arange(T)))
    mine = got[pl.cohort]
    for k in ("s", "t", "failed_at", "pi_log", "j_log", "cov_counts", "cov_log", "win_counts", "win_log", "traj_head",
              "traj_tail", "record"):
      np.testing.assert_array_equal(mine[k], getattr(rs, k), err_msg=f"{spec.label} {k}")
    for k in ("p", "delta", "alpha", "n", "n_sa"):
      np.testing.assert_array_equal(getattr(mine["learner"], k), getattr(rs.learner, k), err_msg=f"{spec.label} {k}")
    np.testing.assert_array_equal(jax.random.key_data(mine["key"]), jax.random.key_data(rs.key))
    np.testing.assert_array_equal(cmds[:, w0:w0 + pl.runs * 2 * spec.robots].reshape(ref_cmd.shape), ref_cmd)
    a = actions[pl.part][:, pl.ctrl_lo:pl.ctrl_lo + pl.runs * pl.n_ctrl].reshape(ref_a.shape)
    np.testing.assert_array_equal(a, ref_a)
    assert int(mine["failed_at"][0]) == 30 and np.isfinite(mine["pi_log"][1]).all()
  assert float(jnp.abs(got[0]["learner"].alpha - 1 / 3).max()) > 0.01  # it learned something


def _engine(threads=None, **kw):
  return program.build(api.make_plan(config.from_dict(dict(TOY, **kw))), threads=threads)


def _run(engine, chunks=1):
  state = engine.init()
  for _ in range(chunks):
    state, streams = engine.advance(state)
  return helpers.host_saveable(engine, state), streams


def test_the_engine_steps_exactly_a_serial_mj_step_loop():
  """The actions the engine drew, replayed as wheel commands on a plain MjData stepped by
  mj_step: every sensor value and position the engine recorded, bit for bit (as float32)."""
  saved, streams = _run(_engine(control=["split"], metrics=dict(TOY["metrics"], streams=True), steps=200))
  sens, actions, positions = (np.asarray(x) for x in (streams[0].sensors, streams[0].actions, streams[0].positions))
  p = config.resolved_params(())
  m = chain_model.build(1, p)
  # The commands as the engine computes them from the actions: the bin centres in float32, by
  # XLA (which divides by 3 as a product with its float32 reciprocal: bin 1 of 3 is 3e-8).
  from pimax.engine import metrics
  centres = np.asarray(jax.jit(lambda a: metrics.bin_centre(a, 3))(actions))
  for j in range(2):
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    for t in range(200):
      d.ctrl[:] = np.clip(centres[j, t].astype(np.float64), -1, 1) * p.v_max
      for _ in range(p.substeps):
        mujoco.mj_step(m, d)
      np.testing.assert_array_equal(sens[j, t], probe.sensors_of(m, 1, d.qvel, p.v_max).astype(np.float32))
      body = chain_model.indices(m, 1).robot_body[0]  # xpos as mj_step leaves it: before its last substep
      np.testing.assert_array_equal(positions[j, t, 0], d.xpos[body, :2].astype(np.float32))
    state = np.zeros(mujoco.mj_stateSize(m, chain_step.STATE_SPEC))
    mujoco.mj_getState(m, d, state, chain_step.STATE_SPEC)
    np.testing.assert_array_equal(np.ascontiguousarray(saved[0].physics[j]).view(np.float64), state)


def test_results_do_not_depend_on_the_thread_count():
  """MuJoCo's Batch is bit-identical to a serial loop at any thread count: so is every run."""
  one, _ = _run(_engine(threads=1), 2)
  two, _ = _run(_engine(threads=2), 2)
  assert_trees_equal(one, two)


SWEEP = dict(torque_limit=[0.002, 0.004], servo_gain=0.003, armature=[1e-5, 3e-5], body_mass=[0.06, 0.1],
             friction=0.8, v_max=[8.0, 12.0])


def test_per_run_physics_values_step_as_separately_compiled_models():
  """A cohort sweeping four physics fields (16 points in one Batch) against points run as
  experiments of their own (four of them, each field at both values among them): bit-identical
  physics and learners."""
  swept, _ = _run(_engine(control=["split"], seeds=1, physics=SWEEP))
  exp = config.from_dict(dict(TOY, control=["split"], seeds=1, physics=SWEEP))
  for j, run in list(enumerate(plan_mod.make_plan(exp).runs))[::5]:
    alone, _ = _run(_engine(control=["split"], seeds=1, physics=dict(run.physics)))
    for k in ("physics", "s", "pi_log", "record"):
      np.testing.assert_array_equal(getattr(swept[0], k)[j], getattr(alone[0], k)[0], err_msg=f"{run.physics} {k}")
  rows = np.ascontiguousarray(swept[0].physics).view(np.float64)
  assert len({tuple(r) for r in rows}) == 16  # every point moved otherwise


@pytest.mark.slow
def test_a_branch_carries_learners_and_physics_across_simulators(toy, tmp_path):
  """From a MuJoCo C parent into an MJX child: the learners and keys bit for bit, the physics
  state as float32 of the parent's float64 rows; and with --fresh-physics the world afresh."""
  path, parent = toy
  mine = config.load(path, [f'init.parent="{parent}"', 'simulator="mjx"', "steps=200", "checkpoint_every=200"])
  engine = program.build(api.make_plan(mine))
  from pimax.engine import branch
  saved, info, _ = branch.seed(engine)
  ref = checkpoint.restore_host(parent)[1]
  for c in range(2):
    assert_trees_equal(jax.tree.map(lambda x: np.asarray(x)[:2], saved[c].learner), ref[c].learner)
    np.testing.assert_array_equal(np.asarray(saved[c].physics)[:2],
                                  np.ascontiguousarray(ref[c].physics).view(np.float64).astype(np.float32))
  assert info == dict(dir=str(parent), step=400, fresh_physics=False)
  fresh = program.build(api.make_plan(config.with_values(mine, dict(init=dict(fresh_physics=True)))))
  saved, info, _ = branch.seed(fresh)
  init = helpers.host_saveable(fresh, fresh.init())
  np.testing.assert_array_equal(np.asarray(saved[0].physics)[:2], init[0].physics)
  np.testing.assert_array_equal(np.asarray(saved[0].learner.alpha)[:2], ref[0].learner.alpha)
  assert info["fresh_physics"] is True


def test_sensor_noise_is_drawn_where_its_sd_is_positive_only(tmp_path):
  """Noise 0 and 0.1 in one cohort: the noisy runs' sensors leave the clean ones from the
  first step (same physics, same commands at step 0), by about the sd; the noise-0 runs are
  bit for bit a run without a noise axis."""
  kw = dict(control=["split"], seeds=1, metrics=dict(TOY["metrics"], streams=True), steps=200)
  _, noisy = _run(_engine(sensor_noise=[0.0, 0.1], **kw))
  _, clean = _run(_engine(**kw))
  noisy, clean = noisy[0].sensors, clean[0].sensors
  np.testing.assert_array_equal(noisy[0], clean[0])
  diff = np.abs(noisy[1, 0] - clean[0, 0])
  assert 0.01 < diff.mean() < 0.3 and np.abs(noisy).max() <= 1.0


def test_keep_period_keeps_the_branch_points(tmp_path):
  out = tmp_path / "kept"
  exp = config.from_dict(dict(TOY, control=["split"], steps=600, chunk=100, checkpoint_every=100, keep_checkpoints=1,
                              keep_period=200, metrics=dict(TOY["metrics"], log_every=100, coverage_window=100)))
  api.run(exp, out, quiet=True)
  assert checkpoint.steps(out) == [200, 400, 600]


def test_the_tabular_command_writes_its_figure_and_summary(tmp_path):
  out = tmp_path / "tab"
  proc = cli_run("tabular", "--out", out, "--world", "identity", "--n", "3", "--steps", "2000", "--seeds", "2",
                 "--log-every", "500", "--schedule", "floored", "--eta-min", "0.05")
  assert proc.returncode == 0, proc.stdout + proc.stderr
  summary = json.loads((out / "summary.json").read_text())
  assert summary["max_pi"] == pytest.approx(np.log2(3), rel=1e-4)
  assert summary["true_pi_final_mean"] > 0.9 * np.log2(3)  # the floored rule finds a permutation policy
  assert (out / "pi.png").read_bytes()[:4] == b"\x89PNG" and npz(out / "pi.npz")["true_pi"].shape == (2, 4)


@pytest.mark.slow
def test_an_upscaled_branch_is_reported_against_scratch(toy, tmp_path):
  path, parent = toy
  up, scratch = tmp_path / "up", tmp_path / "scratch"
  base = ['control=["split"]', "bins=[6]", "steps=200", "checkpoint_every=200"]
  api.run(config.load(path, base + [f'init.parent="{parent}"', 'name="up"']), up, quiet=True)
  api.run(config.load(path, base + ["steps=600", "checkpoint_every=600", 'name="scratch"']), scratch, quiet=True)
  from pimax.report import claims
  found = claims.upscaling(results.load(up), results.load(scratch))
  assert [f["finding"] for f in found] == [
      "U: 1-2/b6 upscaled from 3 bins vs from scratch: final intrinsic PI",
      "U: 1-2/b6 upscaled from 3 bins vs from scratch: recorded PI (MM)",
      "U: 1-2/b6 upscaled from 3 bins vs from scratch: windowed coverage"]
  assert all(f["detail"]["total_steps_upscaled"] == 600 == f["detail"]["total_steps_scratch"] for f in found)


def test_the_unrolled_threefry_gives_jaxs_threefry_bits():
  """pimax.core.prng.IMPL against JAX's threefry2x32 on the draws a run makes, jitted and vmapped."""
  from pimax.core import prng
  logits = jnp.log(jnp.arange(1.0, 17.0))

  def draws(k):
    a, b, c = jax.random.split(k, 3)
    return (jax.random.key_data(jax.random.split(b, 7)), jax.random.uniform(c, (16,)), jax.random.normal(a, (10,)),
            jax.random.categorical(b, logits), jax.random.key_data(jax.random.fold_in(k, 0x5EED)),
            jax.random.randint(k, (20,), 3, 10_000))

  seeds = jnp.arange(0, 200, 7, dtype=jnp.uint32)
  ours = jax.jit(jax.vmap(lambda s: draws(prng.key(s))))(seeds)
  theirs = jax.jit(jax.vmap(lambda s: draws(jax.random.key(s))))(seeds)
  assert_trees_equal(ours, theirs)
  np.testing.assert_array_equal(jax.random.key_data(prng.wrap(jax.random.key_data(jax.random.key(5)))),
                                jax.random.key_data(jax.random.key(5)))



@pytest.mark.slow
def test_a_branch_from_an_mjx_parent_into_a_c_child(tmp_path):
  """The other way: an MJX parent's float32 chain states become the C child's float64 rows
  (as uint32 word pairs), value for value; the learners and keys bit for bit."""
  small = dict(TOY, control=["split"], steps=100, chunk=100, checkpoint_every=100,
               metrics=dict(TOY["metrics"], log_every=100, record_window=100, coverage_window=100, traj_head=100,
                            traj_tail=100))
  parent = tmp_path / "mjx"
  api.run(config.from_dict(dict(small, simulator="mjx")), parent, quiet=True)
  child = config.from_dict(dict(small, simulator="mujoco", init=dict(parent=str(parent))))
  engine = program.build(api.make_plan(child))
  from pimax.engine import branch
  saved, info, _ = branch.seed(engine)
  ref = checkpoint.restore_host(parent)[1][0]
  assert ref.physics.dtype == np.float32 and info["step"] == 100
  assert_trees_equal(jax.tree.map(lambda x: np.asarray(x)[:2], saved[0].learner), ref.learner)
  np.testing.assert_array_equal(np.asarray(saved[0].key)[:2], ref.key)
  rows = np.ascontiguousarray(np.asarray(saved[0].physics)[:2]).view(np.float64)
  np.testing.assert_array_equal(rows, ref.physics.astype(np.float64))
  assert np.abs(rows).max() > 0  # the parent's chains had moved

@pytest.mark.parametrize("dtype", ["uint8", "uint16", "uint32", "uint64"])
def test_the_unrolled_threefry_gives_jaxs_bits_at_every_width(dtype):
  """random_bits at 8, 16 and 64 bits too (64 under x64, scoped to this test)."""
  import contextlib

  from pimax.core import prng
  ctx = jax.enable_x64(True) if dtype == "uint64" else contextlib.nullcontext()
  with ctx:
    for seed in (0, 3, 2**31 + 5):
      ours = jax.random.bits(prng.key(seed), (5, 7), dtype=jnp.dtype(dtype))
      theirs = jax.random.bits(jax.random.key(seed), (5, 7), dtype=jnp.dtype(dtype))
      assert ours.dtype == np.dtype(dtype)
      np.testing.assert_array_equal(np.asarray(ours), np.asarray(theirs))
