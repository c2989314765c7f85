"""Experiment files: defaults, overrides, derived windows, sweeps, plans, one-line errors."""

import subprocess
import sys

import pytest

from pimax import config
from pimax.engine import plan as plan_mod
from tests.helpers import ROOT

SHIPPED = sorted((ROOT / "configs").glob("*.toml")) + sorted((ROOT / "sweeps").glob("*.toml"))


def test_set_overrides_parse_toml_values():
  exp = config.load(ROOT / "configs" / "default.toml",
                    ["robots=[3]", 'control=["split", "combined"]', 'learning.schedule="floored"',
                     "learning.eta_min=0.01", "physics.servo_gain=[0.001, 0.002]"])
  assert exp.robots == (3,) and exp.control == ("split", "combined")
  assert exp.learning.schedule == "floored" and exp.learning.eta_min == 0.01
  assert exp.name == "default"
  assert exp.physics_axes() == {"servo_gain": (0.001, 0.002)}
  assert exp.to_dict()["physics"] == {"servo_gain": [0.001, 0.002]} and exp.to_dict()["robots"] == [3]


def test_an_experiment_is_frozen_and_overrides_build_new_ones():
  import dataclasses
  exp = config.load(ROOT / "configs" / "default.toml")
  with pytest.raises(dataclasses.FrozenInstanceError):
    exp.steps = 5
  with pytest.raises(dataclasses.FrozenInstanceError):
    exp.init.parent = "x"
  child = config.with_values(exp, dict(init=dict(parent="results/x@5"), steps=1000, chunk=500))
  assert (child.init.parent, child.steps, child.metrics.log_every) == ("results/x@5", 1000, 500)
  assert (exp.init.parent, exp.steps, exp.metrics.log_every) == ("", 30_000, 500)  # the original is untouched
  with pytest.raises(config.ConfigError, match="steps=1001: must be a multiple of chunk=500"):
    config.with_values(exp, dict(steps=1001))


def test_runs_are_the_product_and_group_into_cohorts():
  exp = config.from_dict(dict(robots=[1, 3], control=["split", "combined"], bins=[3, 4], seeds=[5, 7],
                              physics={"torque_limit": [0.002, 0.003, 0.004], "servo_gain": 0.002}))
  plan = plan_mod.make_plan(exp)
  assert len(plan.runs) == 2 * 2 * 2 * 2 * 3
  assert len(plan.cohorts) == 8  # physics values and seeds share a cohort
  for c in plan.cohorts:
    assert c.size == 6 and len(c.points) == 3
    assert {dict(r.physics)["torque_limit"] for r in c.runs} == {0.002, 0.003, 0.004}
    assert all(dict(r.physics)["servo_gain"] == 0.002 for r in c.runs)
  assert [r.index for r in plan.runs] == list(range(len(plan.runs)))


def test_learning_values_sweep_like_physics():
  exp = config.from_dict(dict(robots=[1], seeds=2, learning=dict(schedule=["harmonic", "floored"], eta_min=[0.01, 0.1]),
                              sensor_noise=[0.0, 0.05]))
  plan = plan_mod.make_plan(exp)
  assert len(plan.cohorts) == 1 and len(plan.runs) == 2 * 2 * 2 * 2
  assert exp.sweep_axes() == {"learning.schedule": ("harmonic", "floored"), "learning.eta_min": (0.01, 0.1),
                              "sensor_noise": (0.0, 0.05)}
  first = plan.runs[0].learning
  assert first == config.LearningPoint(schedule="harmonic", eta_min=0.01, eta0=0.1, k0=1000, floor=1e-6,
                                       sensor_noise=0.0)
  assert plan.runs[2].values()["sensor_noise"] == 0.05 and plan.runs[4].values()["learning.eta_min"] == 0.1
  assert [r.seed for r in plan.runs[:2]] == [0, 1]  # seeds vary fastest


def test_an_experiment_read_back_from_config_json_has_the_same_runs_in_the_same_order():
  """config.json is written with sorted keys; a sweep over two physics axes given in the file in
  another order (sweeps/embodiment.toml: torque_limit, then servo_gain) must still read back as
  the same physics points and runs, or `pimax resume` refuses it and reports pair runs with the
  wrong points."""
  import json
  exp = config.load(ROOT / "sweeps" / "embodiment.toml")
  back = config.from_dict(json.loads(config.dumps(exp.to_dict())))
  assert back.physics_points() == exp.physics_points() and back.runs() == exp.runs()
  assert [dict(p)["torque_limit"] for p in exp.physics_points()[:2]] == [0.0012, 0.0018]  # servo_gain outer


def test_fuse_modes_group_cohorts_into_worlds():
  base = dict(robots=[1, 3], control=["split", "combined"], seeds=2)
  groups = lambda fuse, **kw: [(g.chains, [[plan.cohorts[c].label for c in s] for s in g.slots])
                               for plan in [plan_mod.make_plan(config.from_dict(dict(base, fuse=fuse, **kw)))]
                               for g in plan.groups]
  assert groups("none") == [((1,), [["1-2"]]), ((1,), [["1-1"]]), ((3,), [["3-6"]]), ((3,), [["3-3"]])]
  assert groups("length") == [((1,), [["1-2", "1-1"]]), ((3,), [["3-6", "3-3"]])]
  assert groups("world") == [((1, 3), [["1-2", "1-1"], ["3-6", "3-3"]])]
  # A cohort sweeping physics keeps a world of its own.
  assert len(groups("world", physics=dict(servo_gain=[0.002, 0.003]))) == 4
  assert len(plan_mod.make_plan(config.from_dict(dict(base, fuse="none"))).programs) == 4
  assert len(plan_mod.make_plan(config.from_dict(dict(base, fuse="world"))).programs) == 1


def test_padding_to_the_device_count():
  plan = plan_mod.make_plan(config.from_dict(dict(robots=[1], control=["split", "combined"], seeds=3)), devices=4)
  assert [c.padded for c in plan.cohorts] == [4, 4] and plan.groups[0].batch == 8
  assert plan.cohorts[0].padded_runs[-1] == plan.cohorts[0].runs[-1]
  assert plan.layout()["cohorts"] == [dict(label="1-2", runs=3, padded=4), dict(label="1-1", runs=3, padded=4)]


def test_impl_auto_is_warp_on_a_gpu_only():
  assert plan_mod.resolve_impl("auto", "gpu") == "warp" and plan_mod.resolve_impl("auto", "cpu") == "jax"
  assert plan_mod.resolve_impl("jax", "gpu") == "jax"


def test_simulator_auto_is_mujoco_on_a_cpu_and_below_the_gpu_crossover():
  grid = config.load(ROOT / "configs" / "paper.toml")  # 96 runs, 288 robots per control step
  wide = config.load(ROOT / "sweeps" / "seeds.toml", ["robots=[5]", "seeds=1024"])  # 5120 robots
  plan = lambda exp, backend: plan_mod.make_plan(exp, backend=backend)
  assert plan(grid, "cpu").simulator == "mujoco" and plan(grid, "gpu").simulator == "mujoco"
  assert plan(wide, "cpu").simulator == "mujoco" and plan(wide, "gpu").simulator == "mjx"
  assert plan(wide, "gpu").impl == "warp" and plan(grid, "gpu").impl is None
  assert "288 robots per control step, below the GPU crossover" in plan(grid, "gpu").simulator_why
  # The mujoco simulator's learning runs on XLA's CPU backend, whatever the default backend.
  assert plan(grid, "gpu").layout()["backend"] == "cpu" and plan(wide, "gpu").layout()["backend"] == "gpu"
  forced = config.with_values(grid, dict(simulator="mjx"))
  assert plan(forced, "cpu").simulator == "mjx" and plan(forced, "cpu").layout()["impl"] == "jax"
  # An explicit MJX implementation asks for MJX.
  assert plan(config.with_values(grid, dict(impl="warp")), "cpu").simulator == "mjx"


def test_metrics_windows_are_derived_where_a_file_leaves_them():
  exp = config.load(ROOT / "configs" / "default.toml", ["steps=200", "chunk=100"])
  assert exp.metrics.log_every == 100 and exp.metrics.coverage_window == 200
  exp = config.from_dict(dict(steps=30_000, chunk=500))
  assert exp.metrics.log_every == 500 and exp.metrics.coverage_window == 1000
  exp = config.from_dict(dict(steps=10_000, chunk=5000))
  assert exp.metrics.log_every == 1000 and exp.metrics.coverage_window == 1000
  exp = config.from_dict(
    dict(steps=300, chunk=300, checkpoint_every=300, metrics=dict(log_every=300))
  )  # what a file sets stays
  assert exp.metrics.log_every == 300 and exp.metrics.coverage_window == 300


BAD = [
    (["robotz=[1]"], "robotz: unknown key"),
    (["robots=[]"], "robots=[]: must be a non-empty list"),
    (["robots=3"], "robots=3: must be a list"),
    (["robots=[0]"], "robots=0: must be an integer >= 1"),
    (['control=["joint"]'], "control='joint': allowed are 'split', 'combined'"),
    (["bins=[1]"], "bins=1: must be an integer >= 2"),
    (['control=["combined"]', "bins=[9]"], "bins=9 with control='combined': allowed are bins <= 8"),
    (["steps=1500", "chunk=1000"], "steps=1500: must be a multiple of chunk=1000"),
    (["seeds=0"], "seeds=0: must be an integer >= 1"),
    (['seeds="many"'], "seeds='many': must be an int"),
    (['learning.schedule="cosine"'], "learning.schedule='cosine': allowed are harmonic"),
    (['learning.schedule=["harmonic", "cosine"]'], "learning.schedule='cosine': allowed are harmonic"),
    (["learning.eta_min=[]"], "learning.eta_min=[]: a swept value must be a non-empty list"),
    (["learning.floor=0.5"], "learning.floor=0.5: must be < 0.25"),
    (["learning.k0=1.5"], "learning.k0=1.5: must be an integer"),
    (["learning.frozen=[true]"], "learning.frozen=[True]: must be of type bool"),
    (["sensor_noise=-0.1"], "sensor_noise=-0.1: must be >= 0"),
    (["learning.rate=0.1"], "learning.rate: unknown key"),
    (["physics.wheel_size=1"], "physics.wheel_size: unknown key"),
    (["physics.servo_gain=[]"], "physics.servo_gain=[]: a swept value must be a non-empty list"),
    (["physics.substeps=[5, 10]"], "physics.substeps=[5, 10]: cannot be swept"),
    (["physics.torque_limit=-1.0"], "physics.torque_limit=-1.0: must be > 0"),
    (['physics.v_max="fast"'], "physics.v_max='fast': must be of type float"),
    (['physics.root="middle"'], "physics.root='middle': allowed are 'front', 'centre'"),
    (["physics.timestep=[0.01, 0.02]"], "timestep * substeps differs between sweep points"),
    (["metrics.log_every=300"], "metrics.log_every=300: must divide chunk=500"),
    (["metrics.log_every=100", "metrics.coverage_window=750"],
     "metrics.coverage_window=750: must be a multiple of metrics.log_every=100"),
    (['impl="cuda"'], "impl='cuda': allowed are 'auto', 'jax', 'warp'"),
    (["fuse=true"], "fuse=True: must be of type str"),
    (['simulator="bullet"'], "simulator='bullet': allowed are 'auto', 'mujoco', 'mjx'"),
    (['simulator="mujoco"', 'impl="warp"'], "impl='warp' with simulator='mujoco': impl picks MJX's implementation"),
    (['fuse="all"'], "fuse='all': allowed are 'auto', 'none', 'length', 'world'"),
    (["keep_period=15000"], "keep_period=15000: must be a multiple of checkpoint_every=10000"),
    (["steps=ten"], "is not a TOML value"),
]


@pytest.mark.parametrize("sets,message", BAD, ids=[b[0][-1] for b in BAD])
def test_bad_config_names_key_value_and_allowed(sets, message):
  with pytest.raises(config.ConfigError) as err:
    config.load(ROOT / "configs" / "default.toml", sets)
  assert message in str(err.value)
  assert "\n" not in str(err.value)


def test_missing_file_is_a_clear_error():
  with pytest.raises(config.ConfigError, match="does not exist"):
    config.load("configs/nope.toml")


def test_loading_a_config_imports_neither_jax_nor_mujoco():
  code = ("import sys; from pimax import config; from pimax.engine import plan; "
          f"e = config.load({str(ROOT / 'configs' / 'paper.toml')!r}); plan.make_plan(e); "
          "print(sorted(m for m in ('jax', 'mujoco', 'orbax') if m in sys.modules))")
  out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
  assert out.stdout.strip() == "[]", out.stdout + out.stderr


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_every_shipped_file_plans_the_product_its_text_asks_for(path):
  """The run count and cohorts, counted from the file's own TOML (not through pimax.config)."""
  import math
  import tomllib
  raw = tomllib.loads(path.read_text())
  exp = config.load(path)
  plan = plan_mod.make_plan(exp)
  axis = lambda v: len(v) if isinstance(v, list) else 1
  seeds = raw.get("seeds", 4)
  n_seeds = seeds if isinstance(seeds, int) else len(seeds)
  per_run = [axis(v) for v in raw.get("learning", {}).values()] + [axis(raw.get("sensor_noise", 0.0))]
  expected = (len(raw["robots"]) * len(raw.get("control", ["split"])) * len(raw.get("bins", [4])) * n_seeds
              * math.prod(axis(v) for v in raw.get("physics", {}).values()) * math.prod(per_run))
  assert len(plan.runs) == expected
  assert [(c.robots, c.control, c.bins) for c in plan.cohorts] == [
      (r, c, b) for r in raw["robots"] for c in raw.get("control", ["split"]) for b in raw.get("bins", [4])]
  assert exp.name == raw.get("name", path.stem)


def test_fuse_auto_is_one_world_on_a_gpu_and_a_batch_per_length_on_a_cpu():
  exp = config.from_dict(dict(robots=[1, 3], control=["split"]))
  assert exp.fuse == "auto"
  exp = config.with_values(exp, dict(simulator="mjx"))
  assert [g.chains for g in plan_mod.make_plan(exp, backend="gpu").groups] == [(1, 3)]
  assert [g.chains for g in plan_mod.make_plan(exp, backend="cpu").groups] == [(1,), (3,)]
  assert plan_mod.make_plan(exp, backend="gpu").layout()["fuse"] == "world"


def test_resume_of_a_warp_gpu_run_says_what_holds():
  """Warp's default atomics are not reproducible on a GPU (measured): resume says so, and says
  how to get bitwise resumes; with deterministic atomics it promises bit-for-bit."""
  from pimax.engine import simulator
  mjx = simulator.get("mjx")
  exp = config.from_dict(dict(robots=[1], control=["split"], impl="warp"))
  assert not exp.warp_deterministic
  note = mjx.resume_note(plan_mod.make_plan(exp, backend="gpu"))
  assert "not bit for bit" in note and "warp_deterministic = true" in note
  note = mjx.resume_note(plan_mod.make_plan(config.with_sets(exp, ["warp_deterministic=true"]), backend="gpu"))
  assert "not bit for bit" not in note and "bit for bit" in note
  # On a CPU (and for MJX's jax implementation, and for MuJoCo C) a resume is bitwise: no note.
  assert mjx.resume_note(plan_mod.make_plan(exp, backend="cpu")) is None
  c = config.from_dict(dict(robots=[1], control=["split"], simulator="mujoco"))
  assert simulator.get("mujoco").resume_note(plan_mod.make_plan(c, backend="cpu")) is None


def test_analysis_of_the_paper_config_validates(monkeypatch):
  """`pimax analyze` of a run that keeps branch points (keep_period) is one checkpoint at its
  end, with learning frozen and every stream recorded: it must validate."""
  from pimax import results
  from pimax.engine import api
  exp = config.load(ROOT / "configs" / "paper.toml")
  monkeypatch.setattr(results, "read_config", lambda d: (exp, {}))
  a = api.analysis_experiment(ROOT / "nowhere", 36_000)
  assert (a.steps, a.checkpoint_every, a.keep_period) == (36_000, 36_000, 0)
  assert a.learning.frozen and a.metrics.streams and a.metrics.record_window == 36_000


def test_cpu_devices_of_an_experiment():
  from pimax import machine
  assert machine.cpu_devices(8, 2) == 1  # the default run: one device (a second one was slower)
  assert machine.cpu_devices(96, 2) == 2  # the paper grid on 2 cores
  assert machine.cpu_devices(96, 16) == 4  # ... on 16: at most MAX_CPU_DEVICES
  assert machine.cpu_devices(1000, 3) == 2  # a power of two, at most the cores
  assert machine.cpu_devices(47, 16) == 1 and machine.cpu_devices(48, 16) == 2
  env, set_ = machine.with_cpu_devices({"XLA_FLAGS": "--xla_cpu_enable_fast_math=false"}, 2)
  assert set_ and env["XLA_FLAGS"] == "--xla_cpu_enable_fast_math=false --xla_force_host_platform_device_count=2"
  mine = {"XLA_FLAGS": "--xla_force_host_platform_device_count=8"}
  assert machine.with_cpu_devices(mine, 2) == (mine, False)  # the user's own count stands
  assert machine.with_cpu_devices({}, 1) == ({}, False)
