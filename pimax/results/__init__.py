"""The results layer: one writer and one reader of a results directory. A leaf: it writes and
reads files, imports neither the engine nor the report, and computes only what the summary
rows are made of; whoever else computes a value passes it in.

  config.json     schema version, the fully resolved experiment, every physics point in full
                  (each ChainParams field, with the wheel lag and slip it makes), the
                  fingerprint of each chain model, the layout, the cohorts (each one's static
                  shape and runs), the simulator and why, the parent of a branch, versions
  checkpoints/    orbax checkpoints (`pimax.engine.checkpoint`)
  timing.json     wall time, steps and compilation per segment (the run, each resume), the
                  simulator, threads and the machine
  summary.csv     one row per run
  cohort_<i>.npz  time series and final learners of cohort i (keys in `write`)
  seed.npz        the seeded policies of a combined-from-split branch (kept across a resume)
  intrinsic_pi.png

`load(dir)` returns a typed `Results` (the Experiment, the layout and physics, the cohorts as
config.json recorded them, the summary rows with numbers as numbers, every cohort's arrays)
for resume, analyze, branch and report. Reading a results directory imports neither JAX nor
MuJoCo.
"""
from pimax.results.files import (
                                 CohortInfo,
                                 NotResults,
                                 atomic,
                                 atomic_text,
                                 branch_step,
                                 checkpoint_steps,
                                 cohorts_of,
                                 read_config,
                                 read_seed,
                                 read_timing,
                                 write_config,
                                 write_seed,
                                 write_timing,
)
from pimax.results.read import JOINABLE, CohortResult, Results, finite, join, load
from pimax.results.slim import slim
from pimax.results.write import write

__all__ = [
  "atomic",
  "atomic_text",
  "CohortInfo",
  "CohortResult",
  "JOINABLE",
  "NotResults",
  "Results",
  "branch_step",
  "checkpoint_steps",
  "cohorts_of",
  "finite",
  "join",
  "load",
  "read_config",
  "read_seed",
  "read_timing",
  "slim",
  "write",
  "write_config",
  "write_seed",
  "write_timing",
]
