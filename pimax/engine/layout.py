"""The static layout of one program's runs on one device (NumPy index maps, built once): which
run, wheel, robot and controller sits where in the flat batches `engine.runs` steps
(its docstring draws them), and each run's per-run values (`RunParams`)."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from pimax.core import schedules
from pimax.engine.plan import Plan


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RunParams:
  """The per-run values of a sweep (learning, sensor noise), one entry per flat run: NumPy on
  the host (`params_of`), JAX arrays in the program."""

  schedule: jax.Array | np.ndarray  # (N,) int32 index into config.SCHEDULES
  eta0: jax.Array | np.ndarray  # (N,) float32
  eta_min: jax.Array | np.ndarray  # (N,) float32
  k0: jax.Array | np.ndarray  # (N,) float32 (exact for k0 < 2^24)
  floor: jax.Array | np.ndarray  # (N,) float32
  sensor_noise: jax.Array | np.ndarray  # (N,) float32
  seed: jax.Array | np.ndarray  # (N,) uint32


@dataclasses.dataclass(frozen=True)
class Part:
  """The controllers of one (control, bins): one batch of learners."""

  control: str
  bins: int
  n_states: int  # S = A: bins (split) or bins^2 (combined)
  run: np.ndarray  # (K,) flat run of each controller
  slot: np.ndarray  # (K,) the controller's index within its run
  first: np.ndarray  # (K,) index within this part of its run's controller 0
  wheels: np.ndarray  # (K, 1) its wheel (split) or (K, 2) its robot's left and right wheels (combined)


@dataclasses.dataclass(frozen=True)
class CohortPlace:
  """Where one cohort's local runs sit in the flat layout."""

  cohort: int  # index into plan.cohorts
  runs: int  # its runs on this device
  run_lo: int  # its first flat run
  robot_lo: int  # its first flat robot
  part: int  # the part holding its controllers
  ctrl_lo: int  # its first controller in that part
  n_ctrl: int
  robots: int


@dataclasses.dataclass(frozen=True)
class Flat:
  """The static layout of one program's runs on one device."""

  places: tuple  # CohortPlace per cohort of the program, in program order
  parts: tuple  # Part
  run_robots: np.ndarray  # (N,) robots of each run's chain
  run_wheel_lo: np.ndarray  # (N,) first flat wheel of each run
  run_centre: np.ndarray  # (N,) flat robot index of each run's centre robot (robot r // 2)
  wheel_run: np.ndarray  # (W,) flat run of each wheel
  wheel_index: np.ndarray  # (W,) the wheel's index within its run (0 .. 2r-1)
  robot_run: np.ndarray  # (R,) flat run of each robot
  command_order: np.ndarray  # (W,) the parts' wheel commands, concatenated, reordered into flat wheels
  max_ctrl: int  # the most controllers of any run
  max_wheels: int  # the most wheels of any run
  noise: bool  # some run has sensor noise (else no noise is drawn)

  @property
  def runs(self) -> int:
    return len(self.run_robots)

  @property
  def wheels(self) -> int:
    return len(self.wheel_run)

  @property
  def robots(self) -> int:
    return len(self.robot_run)


def layout(plan: Plan, cohorts) -> Flat:
  """The flat layout of ``cohorts`` (indices into plan.cohorts) on one device."""
  places: list = []
  part_keys: list = []
  part_rows: list[dict] = []
  robots_of: list[int] = []
  robot_run: list[int] = []
  wheel_run: list[int] = []
  wheel_index: list[int] = []
  n_run = n_robot = n_wheel = 0
  wheel_lo = []
  for c in cohorts:
    spec = plan.cohorts[c]
    n = spec.padded // plan.devices
    key = (spec.control, spec.bins)
    if key not in part_keys:
      part_keys.append(key)
      part_rows.append(dict(run=[], slot=[], first=[], wheels=[]))
    k = part_keys.index(key)
    rows = part_rows[k]
    places.append(CohortPlace(cohort=c, runs=n, run_lo=n_run, robot_lo=n_robot, part=k, ctrl_lo=len(rows["run"]),
                              n_ctrl=spec.n_ctrl, robots=spec.robots))
    for j in range(n):
      run = n_run + j
      first = len(rows["run"])
      w0 = n_wheel + 2 * spec.robots * j
      for i in range(spec.n_ctrl):
        rows["run"].append(run)
        rows["slot"].append(i)
        rows["first"].append(first)
        rows["wheels"].append([w0 + i] if spec.control == "split" else [w0 + 2 * i, w0 + 2 * i + 1])
      wheel_lo.append(w0)
      robots_of.append(spec.robots)
      robot_run += [run] * spec.robots
      wheel_run += [run] * (2 * spec.robots)
      wheel_index += list(range(2 * spec.robots))
    n_run += n
    n_robot += n * spec.robots
    n_wheel += n * 2 * spec.robots
  parts = []
  for (control, bins), rows in zip(part_keys, part_rows, strict=False):
    parts.append(Part(control=control, bins=bins, n_states=bins if control == "split" else bins ** 2,
                      run=np.asarray(rows["run"], np.int32), slot=np.asarray(rows["slot"], np.int32),
                      first=np.asarray(rows["first"], np.int32), wheels=np.asarray(rows["wheels"], np.int32)))
  # Each part commands the wheels of its controllers; concatenated, their order is the parts',
  # and `command_order` puts every command on its wheel.
  commanded = np.concatenate([p.wheels.reshape(-1) for p in parts])
  order = np.empty(n_wheel, np.int32)
  order[commanded] = np.arange(n_wheel)
  run_robots = np.asarray(robots_of, np.int32)
  robot_lo = np.concatenate([[0], np.cumsum(run_robots)[:-1]]).astype(np.int32)
  noise = any(r.learning.sensor_noise > 0 for c in cohorts for r in plan.cohorts[c].runs)
  return Flat(places=tuple(places), parts=tuple(parts), run_robots=run_robots,
              run_wheel_lo=np.asarray(wheel_lo, np.int32), run_centre=robot_lo + run_robots // 2,
              wheel_run=np.asarray(wheel_run, np.int32), wheel_index=np.asarray(wheel_index, np.int32),
              robot_run=np.asarray(robot_run, np.int32), command_order=order,
              max_ctrl=max(p.n_ctrl for p in places), max_wheels=2 * int(run_robots.max()), noise=noise)


def run_params(plan: Plan, flat: Flat) -> RunParams:
  """Host (NumPy) RunParams of every device's flat runs, device after device."""
  runs = []
  for d in range(plan.devices):
    for place in flat.places:
      spec = plan.cohorts[place.cohort]
      runs += spec.padded_runs[d * place.runs:(d + 1) * place.runs]
  return params_of(runs)


def params_of(runs) -> RunParams:
  """Host (NumPy) RunParams of ``runs`` (config.Run), in their order."""
  col = lambda f, dtype: np.asarray([f(r) for r in runs], dtype)
  return RunParams(schedule=col(lambda r: schedules.index(r.learning.schedule), np.int32),
              eta0=col(lambda r: r.learning.eta0, np.float32),
              eta_min=col(lambda r: r.learning.eta_min, np.float32),
              k0=col(lambda r: r.learning.k0, np.float32),
              floor=col(lambda r: r.learning.floor, np.float32),
              sensor_noise=col(lambda r: r.learning.sensor_noise, np.float32),
              seed=col(lambda r: r.seed, np.uint32))
