"""The static shape of an experiment: runs, cohorts, physics groups, programs (plain Python).

  run       one learning chain: (robots, control, bins, physics point, learning point, seed)
  cohort    the runs of one static shape (robots, control, bins): one batch of learners
  group     one batched world (a MuJoCo C Batch or an MJX batch): the cohorts that step
            together. A world holds one chain per *slot*; with `fuse = "world"` chains of
            several lengths share a world
  program   one compiled function advancing some groups by a chunk: one for everything
            (`fuse = "length"` or `"world"`), or one per cohort (`fuse = "none"`)

`make_plan(exp, devices, backend)` computes all of it from the typed config, the device count
and the backend; nothing here touches a device, so the layout recorded in config.json (and
checked on resume) is known before anything is built. It also resolves the *simulator*, the
physics engine every world steps on: MuJoCo's C engine on CPU threads (`mujoco`) or MJX on the
JAX devices (`mjx`).
"""

from __future__ import annotations

import dataclasses

from pimax import config as cfg
from pimax.chain import params as chain_params


@dataclasses.dataclass(frozen=True)
class Sizes:
  """Lengths of a run's metric buffers."""

  logs: int  # intrinsic PI / coverage samples: steps / log_every
  windows: int  # windowed coverage: steps / coverage_window
  head: int  # trajectory head positions kept
  tail: int  # trajectory tail positions kept
  record: int  # recorded-data PI stream length


@dataclasses.dataclass(frozen=True)
class CohortSpec(cfg.CohortShape):
  index: int
  robots: int
  control: str
  bins: int
  runs: tuple  # config.Run, the real runs
  padded: int  # runs including padding (copies of the last run) to a multiple of the devices
  points: tuple  # distinct ChainParams of the cohort, in order of first appearance
  point_of: tuple  # (padded,) index into points of each (padded) run
  sizes: Sizes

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
  simulator: str  # "mujoco" (C threads) or "mjx" (auto resolved)
  simulator_why: str  # why auto chose it (or "set in the experiment"); recorded, not part of the layout
  impl: str | None  # MJX implementation, "jax" or "warp" (auto resolved); None for the mujoco simulator
  fuse: str  # "none", "length" or "world" (auto resolved)
  devices: int
  processes: int
  backend: str
  runs: tuple  # config.Run
  cohorts: tuple  # CohortSpec
  groups: tuple  # GroupSpec
  programs: tuple  # per program, the group indices it advances

  def cohort_records(self) -> list[dict]:
    """config.json's "cohorts": each cohort's static shape and its runs, written once and read
    back by `pimax.results` (which never plans)."""
    return [c.to_record() for c in self.cohorts]

  def layout(self) -> dict:
    """What bitwise reproducibility depends on (config.json's "layout"; a resume must match)."""
    return dict(simulator=self.simulator, backend=self.backend, impl=self.impl, fuse=self.fuse,
                device_count=self.devices,
                process_count=self.processes,
                cohorts=[dict(label=c.label, runs=c.size, padded=c.padded) for c in self.cohorts],
                worlds=[dict(chains=list(g.chains), cohorts=[[self.cohorts[i].label for i in s] for s in g.slots],
                             batch=g.batch) for g in self.groups],
                programs=[list(p) for p in self.programs])


def resume_key(layout: dict, bound: bool) -> dict:
  """The part of a "layout" a resume must match. Where a run's numbers do not depend on the
  device layout (``bound`` false: MuJoCo C) the device and process counts, and with them the
  padding and the worlds' batch, are not in it: a checkpoint then holds the real runs only."""
  if bound:
    return layout
  out = {k: v for k, v in layout.items() if k not in ("device_count", "process_count")}
  out["cohorts"] = [{k: v for k, v in c.items() if k != "padded"} for c in layout.get("cohorts", [])]
  out["worlds"] = [{k: v for k, v in w.items() if k != "batch"} for w in layout.get("worlds", [])]
  return out


def sizes(exp: cfg.Experiment) -> Sizes:
  """The metric buffers' lengths (the same for every run of an experiment)."""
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


def resolve_fuse(fuse: str, backend: str, simulator: str = "mjx") -> str:
  """"auto" is one world for every chain length for MJX on a GPU, where a physics step costs
  its latency whatever the batch, and a batch per chain length elsewhere (MuJoCo C, or MJX on
  a CPU), where a merged world's larger dense solve costs more arithmetic than the batches it
  replaces."""
  if fuse != "auto":
    return fuse
  return "world" if simulator == "mjx" and _gpu(backend) else "length"


# Robots stepped per control step (summed over every run) above which MJX-Warp on a GPU beats
# MuJoCo C on the host's CPU threads: derived from physics-only measurements on one H100 host of
# 16 cores (MJX-Warp's latency at 256 and 1024 five-robot worlds, C's 16-thread rate), ~670
# five-robot runs; benchmarks/NOTES.md shows the arithmetic. `benchmarks/speed.py --gpu`
# measures it for the whole engine.
CROSSOVER_ROBOTS = 3400


def resolve_simulator(simulator: str, backend: str, robots_per_step: int, impl: str = "auto") -> tuple[str, str]:
  """(simulator, why): "auto" is MuJoCo C wherever JAX has no accelerator, and on an
  accelerator below `CROSSOVER_ROBOTS` robots per control step (C's cost grows with the
  robots, a GPU's barely), MJX above; an explicit MJX ``impl`` ("jax", "warp") means MJX."""
  if simulator != "auto":
    return simulator, "set in the experiment"
  if impl != "auto":
    return "mjx", f"auto: impl={impl!r} names an MJX implementation"
  if not _gpu(backend):
    return "mujoco", f"auto: JAX backend {backend} (no accelerator): MuJoCo C on the CPU threads"
  if robots_per_step < CROSSOVER_ROBOTS:
    return "mujoco", (f"auto: {robots_per_step} robots per control step, below the GPU crossover of "
                      f"{CROSSOVER_ROBOTS}: MuJoCo C on the CPU threads")
  return "mjx", (f"auto: {robots_per_step} robots per control step, at or above the GPU crossover of "
                 f"{CROSSOVER_ROBOTS}: MJX on the GPU")


def make_plan(exp: cfg.Experiment, devices: int = 1, backend: str = "cpu", processes: int = 1,
              cpu_devices: int | None = None) -> Plan:
  """The plan of ``exp`` on ``devices`` JAX devices of the default ``backend`` (and
  ``cpu_devices`` CPU devices, where the mujoco simulator's learning runs: beside the C
  physics, on XLA's CPU backend, even on a host with an accelerator)."""
  simulator, why = resolve_simulator(exp.simulator, backend, _robots_per_step(exp, devices), exp.impl)
  if simulator == "mujoco":
    backend, devices = "cpu", cpu_devices or (devices if backend == "cpu" else 1)
  runs = exp.runs()
  by_key = exp.cohorts()
  buffers = sizes(exp)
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
        sizes=buffers))
  fuse = resolve_fuse(exp.fuse, backend, simulator)
  groups = _groups(fuse, cohorts)
  programs = tuple((g.index,) for g in groups) if fuse == "none" else (tuple(g.index for g in groups),)
  return Plan(exp=exp, simulator=simulator, simulator_why=why,
              impl=resolve_impl(exp.impl, backend) if simulator == "mjx" else None, fuse=fuse, devices=devices,
              processes=processes, backend=backend, runs=tuple(runs), cohorts=tuple(cohorts), groups=tuple(groups),
              programs=programs)


@dataclasses.dataclass
class _Draft:
  """A group being assembled: its slots' chain lengths and cohorts, physics and batch."""

  chains: list
  slots: list
  params: chain_params.ChainParams
  batch: int
  swept: bool


def _robots_per_step(exp: cfg.Experiment, devices: int) -> int:
  """Robots stepped per control step (padding included), for the simulator choice."""
  return sum((len(v) + (-len(v) % devices)) * robots for (robots, _, _), v in exp.cohorts().items())


def _groups(fuse: str, cohorts: list[CohortSpec]) -> list[GroupSpec]:
  """Cohorts that step in one MJX batch: alone (fuse "none", or a cohort sweeping physics);
  those of one chain length and one identical physics point ("length"); and then, for
  "world", such groups of every chain length that share the physics point and the number of
  worlds, in one world of several chains."""
  drafts: list[_Draft] = []
  by_key: dict = {}
  for c in cohorts:
    swept = len(c.points) > 1
    key: tuple | None = None if fuse == "none" or swept else (c.robots, c.params)
    if key is not None and key in by_key:
      d = drafts[by_key[key]]
      d.slots[0].append(c.index)
      d.batch += c.padded
      continue
    if key is not None:
      by_key[key] = len(drafts)
    drafts.append(_Draft(chains=[c.robots], slots=[[c.index]], params=c.params, batch=c.padded, swept=swept))
  if fuse == "world":
    merged: list[_Draft] = []
    where: dict = {}
    for d in drafts:
      key = None if d.swept else (d.params, d.batch)  # another key: of a draft, not a cohort
      if key is not None and key in where:
        m = merged[where[key]]
        m.chains += d.chains
        m.slots += d.slots
        continue
      if key is not None:
        where[key] = len(merged)
      merged.append(d)
    drafts = merged
  return [GroupSpec(index=i, chains=tuple(d.chains), slots=tuple(tuple(s) for s in d.slots), params=d.params,
                    batch=d.batch, swept=d.swept) for i, d in enumerate(drafts)]


