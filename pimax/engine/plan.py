"""The static shape of an experiment: runs, cohorts, physics groups, programs (plain Python).

  run       one learning chain: (robots, control, bins, physics point, learning point, seed)
  cohort    the runs of one static shape (robots, control, bins): one batch of learners
  group     one batched MJX world: the cohorts that step together. A world holds one chain
            per *slot*; with `fuse = "world"` chains of several lengths share a world
  program   one compiled function advancing some groups by a chunk: one for everything
            (`fuse = "length"` or `"world"`), or one per cohort (`fuse = "none"`)

`make_plan(exp, devices, backend)` computes all of it from the typed config, the device count
and the backend; nothing here touches a device, so the layout recorded in config.json (and
checked on resume) is known before anything is built.
"""

from __future__ import annotations

import dataclasses
import math

from pimax import config as cfg
from pimax.chain import params as chain_params


@dataclasses.dataclass(frozen=True)
class RunSpec:
  """One run of an experiment: its grid coordinates."""

  index: int  # position in the experiment's run list
  robots: int
  control: str
  bins: int
  seed: int
  physics: dict  # the physics point (ChainParams overrides)
  learning: dict  # schedule, eta_min, eta0, k0, floor, sensor_noise

  @property
  def cohort_key(self) -> tuple:
    return (self.robots, self.control, self.bins)

  def values(self) -> dict:
    """Every per-run value by dotted key (physics.* overrides and the learning values)."""
    out = {f"physics.{k}": v for k, v in self.physics.items()}
    out.update({("sensor_noise" if k == "sensor_noise" else f"learning.{k}"): v for k, v in self.learning.items()})
    return out


@dataclasses.dataclass(frozen=True)
class Sizes:
  """Lengths of a run's metric buffers."""

  logs: int  # intrinsic PI / coverage samples: steps / log_every
  windows: int  # windowed coverage: steps / coverage_window
  head: int  # trajectory head positions kept
  tail: int  # trajectory tail positions kept
  record: int  # recorded-data PI stream length


@dataclasses.dataclass(frozen=True)
class CohortSpec:
  index: int
  robots: int
  control: str
  bins: int
  runs: tuple  # RunSpec, the real runs
  padded: int  # runs including padding (copies of the last run) to a multiple of the devices
  points: tuple  # distinct ChainParams of the cohort, in order of first appearance
  point_of: tuple  # (padded,) index into points of each (padded) run
  sizes: Sizes

  @property
  def n_ctrl(self) -> int:
    """Controllers per run: one per wheel (split) or per robot (combined)."""
    return 2 * self.robots if self.control == "split" else self.robots

  @property
  def n_states(self) -> int:
    """Sensor states (= actions) per controller: b (split) or b^2 (combined)."""
    return self.bins if self.control == "split" else self.bins ** 2

  @property
  def label(self) -> str:
    """'r-c' (robots-controllers), with '/b<bins>' where bins != 4: '1-2', '3-3', '1-2/b8'."""
    return f"{self.robots}-{self.n_ctrl}" + ("" if self.bins == 4 else f"/b{self.bins}")

  @property
  def size(self) -> int:
    return len(self.runs)

  @property
  def params(self) -> chain_params.ChainParams:
    """The first physics point (the static fields are the same in all)."""
    return self.points[0]

  @property
  def padded_runs(self) -> tuple:
    return self.runs + (self.runs[-1],) * (self.padded - self.size)


@dataclasses.dataclass(frozen=True)
class GroupSpec:
  """One batched MJX world. Slot k holds one chain of ``chains[k]`` robots per world; the
  worlds of slot k are the (padded) runs of the cohorts ``slots[k]``, concatenated per device."""

  index: int
  chains: tuple  # robots per slot
  slots: tuple  # per slot, the cohort indices whose runs fill it
  params: chain_params.ChainParams  # the world's physics (the first point if the cohort sweeps)
  batch: int  # worlds (all devices)
  swept: bool  # one cohort whose runs differ in physics values (model fields batched per world)

  @property
  def cohorts(self) -> tuple:
    return tuple(c for slot in self.slots for c in slot)

  @property
  def n_robots(self) -> int:
    return sum(self.chains)


@dataclasses.dataclass(frozen=True)
class Plan:
  exp: cfg.Experiment
  impl: str  # "jax" or "warp" (auto resolved)
  fuse: str  # "none", "length" or "world" (auto resolved)
  devices: int
  processes: int
  backend: str
  runs: tuple  # RunSpec
  cohorts: tuple  # CohortSpec
  groups: tuple  # GroupSpec
  programs: tuple  # per program, the group indices it advances

  def layout(self) -> dict:
    """What bitwise reproducibility depends on (config.json's "layout"; a resume must match)."""
    return dict(backend=self.backend, impl=self.impl, fuse=self.fuse, device_count=self.devices,
                process_count=self.processes,
                cohorts=[dict(label=c.label, runs=c.size, padded=c.padded) for c in self.cohorts],
                worlds=[dict(chains=list(g.chains), cohorts=[[self.cohorts[i].label for i in s] for s in g.slots],
                             batch=g.batch) for g in self.groups],
                programs=[list(p) for p in self.programs])


def expand(exp: cfg.Experiment) -> list[RunSpec]:
  """The runs in order: robots × control × bins × physics points × learning points × seeds."""
  runs = []
  for r in exp.robots:
    for c in exp.control:
      for b in exp.bins:
        for point in exp.physics_points():
          for learning in exp.learning_points():
            for seed in exp.seed_list:
              runs.append(RunSpec(len(runs), r, c, b, seed, point, learning))
  return runs


def _sizes(exp: cfg.Experiment) -> Sizes:
  m = exp.metrics
  return Sizes(logs=exp.steps // m.log_every, windows=exp.steps // m.coverage_window,
               head=-(-min(m.traj_head, exp.steps) // m.traj_every),
               tail=-(-min(m.traj_tail, exp.steps) // m.traj_every),
               record=min(m.record_window, exp.steps))


def _gpu(backend: str) -> bool:
  return backend in ("gpu", "cuda", "rocm")


def resolve_impl(impl: str, backend: str) -> str:
  """"auto" is warp on a GPU and jax elsewhere."""
  if impl != "auto":
    return impl
  return "warp" if _gpu(backend) else "jax"


def resolve_fuse(fuse: str, backend: str) -> str:
  """"auto" is one world for every chain length on a GPU, where a physics step costs its
  latency whatever the batch, and a batch per chain length on a CPU, where a merged world's
  larger dense solve costs more arithmetic than the batches it replaces."""
  if fuse != "auto":
    return fuse
  return "world" if _gpu(backend) else "length"


def make_plan(exp: cfg.Experiment, devices: int = 1, backend: str = "cpu", processes: int = 1) -> Plan:
  runs = expand(exp)
  by_key: dict = {}
  for run in runs:
    by_key.setdefault(run.cohort_key, []).append(run)
  sizes = _sizes(exp)
  cohorts = []
  for i, members in enumerate(by_key.values()):
    padded = len(members) + (-len(members) % devices)
    members = tuple(members)
    all_runs = members + (members[-1],) * (padded - len(members))
    points: dict = {}
    for run in all_runs:
      points.setdefault(cfg.resolved_params(run.physics), len(points))
    cohorts.append(CohortSpec(
        index=i, robots=members[0].robots, control=members[0].control, bins=members[0].bins, runs=members,
        padded=padded, points=tuple(points), point_of=tuple(points[cfg.resolved_params(r.physics)] for r in all_runs),
        sizes=sizes))
  fuse = resolve_fuse(exp.fuse, backend)
  groups = _groups(fuse, cohorts)
  programs = tuple((g.index,) for g in groups) if fuse == "none" else (tuple(g.index for g in groups),)
  return Plan(exp=exp, impl=resolve_impl(exp.impl, backend), fuse=fuse, devices=devices, processes=processes,
              backend=backend, runs=tuple(runs), cohorts=tuple(cohorts), groups=tuple(groups), programs=programs)


def _groups(fuse: str, cohorts: list[CohortSpec]) -> list[GroupSpec]:
  """Cohorts that step in one MJX batch: alone (fuse "none", or a cohort sweeping physics);
  those of one chain length and one identical physics point ("length"); and then, for
  "world", such groups of every chain length that share the physics point and the number of
  worlds, in one world of several chains."""
  singles: list[list] = []  # [chains, slots, params, batch, swept]
  by_key: dict = {}
  for c in cohorts:
    swept = len(c.points) > 1
    key = None if fuse == "none" or swept else (c.robots, c.params)
    if key is not None and key in by_key:
      g = singles[by_key[key]]
      g[1][0].append(c.index)
      g[3] += c.padded
      continue
    if key is not None:
      by_key[key] = len(singles)
    singles.append([(c.robots,), [[c.index]], c.params, c.padded, swept])
  if fuse == "world":
    merged: list[list] = []
    where: dict = {}
    for g in singles:
      key = None if g[4] else (g[2], g[3])
      if key is not None and key in where:
        m = merged[where[key]]
        m[0] += g[0]
        m[1] += g[1]
        continue
      if key is not None:
        where[key] = len(merged)
      merged.append([g[0], list(g[1]), g[2], g[3], g[4]])
    singles = merged
  return [GroupSpec(index=i, chains=tuple(g[0]), slots=tuple(tuple(s) for s in g[1]), params=g[2], batch=g[3],
                    swept=g[4]) for i, g in enumerate(singles)]


def control_dt(plan: Plan) -> float:
  """Seconds of simulated time per control step (the same for every physics point)."""
  return plan.cohorts[0].params.control_dt


def bound_bits(n_states: int) -> float:
  """The intrinsic-PI bound of a controller with n_states sensor states: log2 S."""
  return math.log2(n_states)
