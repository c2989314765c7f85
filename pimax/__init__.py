"""pimax: predictive-information maximisation in many robot chains at once (MuJoCo C threads by
default, MJX on an accelerator)."""

import os as _os
import sys as _sys
import time as _time

__version__ = "0.1.0"
IMPORTED_AT = _time.perf_counter()  # when pimax was first imported: a run's timing counts its imports from here

# XLA:CPU's Eigen threads give the learning nothing (pinned to 2 cores it is no faster than on 1:
# benchmarks/NOTES.md) but compete with MuJoCo C's threads for the cores while the physics runs:
# with them the learning's fixed-shape blocks (engine/blocks.py) cost the grid ~25 %, without
# them a few per cent. A performance setting only (the numbers are the same either way:
# checked). XLA reads its flags once, when JAX starts: set here unless JAX is already imported,
# and never against a value the user gave.
XLA_CPU_FLAGS = ("--xla_cpu_multi_thread_eigen=false",)
if "jax" not in _sys.modules:
  _flags = _os.environ.get("XLA_FLAGS", "")
  _extra = [f for f in XLA_CPU_FLAGS if f.split("=")[0] not in _flags]
  if _extra:
    _os.environ["XLA_FLAGS"] = " ".join([_flags, *_extra]).strip()
