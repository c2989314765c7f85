"""Every MJX-Warp setting pimax makes, in one place.

Warp keeps its settings per process: its log level, and whether its atomics are run-to-run
deterministic (`warp.config.deterministic`, which every MuJoCo Warp kernel module compiles
with). `configure(deterministic)` sets them once, when a program of impl "warp" is built; a
second program in the same process that asks for the other atomics mode is refused (the mode
is the process's, so one of the two would silently run in the other's). `multistep(n)` is the
wrapper that runs a control step's n physics steps in one MJX-Warp call.

Both reach into names MJX and Warp do not publish (`PRIVATE`); `check_private_names` finds
each when a warp world is built (not at import: Warp is optional and slow to import) and
names the MuJoCo and Warp versions where one is missing.
"""

from __future__ import annotations

import functools
import importlib
import threading

import jax

_ACTIVE: dict = {}  # the settings this process's Warp runs with, once a program has set them
_SHIM_LOCK = threading.Lock()  # MJX reads its shim from its module: one trace swaps it at a time

# (module, attribute) that pimax uses and MJX / Warp keep private.
PRIVATE = (("mujoco.mjx.warp.forward", "_step_shim"), ("mujoco.mjx.warp.forward", "_step_jax_impl"),
           ("mujoco.mjx.warp.ffi", "marshal_jax_warp_callable"), ("mujoco.mjx.warp.ffi", "marshal_custom_vmap"),
           ("mujoco.mjx.third_party.mujoco_warp._src.types", "OverflowType"), ("warp._src.context", "user_modules"))


def check_private_names() -> None:
  """Raises RuntimeError naming the MuJoCo and Warp versions when a private name pimax uses is
  gone (`PRIVATE`, and the `_impl` fields of MJX-Warp's Model.opt and Data)."""
  import mujoco
  missing = []
  for module, name in PRIVATE:
    try:
      if not hasattr(importlib.import_module(module), name):
        missing.append(f"{module}.{name}")
    except ImportError:
      missing.append(f"{module}.{name}")
  from mujoco import mjx
  for cls in (mjx.Data, mjx.Option):
    if "_impl" not in getattr(cls, "__dataclass_fields__", {}) and not hasattr(cls, "_impl"):
      missing.append(f"mujoco.mjx.{cls.__name__}._impl")
  if missing:
    try:
      import warp
      wv = warp.__version__
    except ImportError:
      wv = "not installed"
    raise RuntimeError(f"MJX-Warp: this MuJoCo ({mujoco.__version__}) / Warp ({wv}) lacks {', '.join(missing)}, "
                       f"which pimax's warp implementation uses; install the versions pyproject.toml pins "
                       f"(pip install -e \".[warp]\"), or use impl=\"jax\"")


def reset() -> None:
  """Forgets the atomics mode a program set (for tests: Warp's own setting stays as it is)."""
  _ACTIVE.clear()


def configure(deterministic: bool) -> None:
  """Warp quiet (no start-up banner, no line per kernel module), and its atomics run-to-run
  deterministic or not, for this process.

  Raises:
    ValueError: when this process already runs Warp with the other atomics mode.
  """
  check_private_names()
  import warp
  if _ACTIVE and _ACTIVE["deterministic"] != deterministic:
    raise ValueError(
      f"warp_deterministic={str(deterministic).lower()}: this process already runs MJX-Warp with "
      f"warp_deterministic={str(_ACTIVE['deterministic']).lower()} (Warp's atomics mode is per process); "
      f"run the two experiments in separate processes"
    )
  warp.config.quiet = True  # type: ignore[attr-defined]  # warp.config is a module of plain attributes
  if hasattr(warp, "LOG_WARNING"):
    warp.config.log_level = warp.LOG_WARNING
  mode = warp.DeterministicMode.RUN_TO_RUN if deterministic else warp.DeterministicMode.NOT_GUARANTEED
  warp.config.deterministic = mode  # modules created from now on
  from warp._src import context
  for name, module in list(context.user_modules.items()):  # and those created already
    if "mujoco_warp" in name and module.options.get("deterministic") != mode:
      module.options["deterministic"] = mode
      module.mark_modified()
  _ACTIVE["deterministic"] = deterministic


def overflow_type():
  from mujoco.mjx.third_party.mujoco_warp._src.types import OverflowType
  return OverflowType


def quiet_iteration_limit(mx):
  """The MJX-Warp model with the solver's "iteration limit reached" print off (a fixed, small
  iteration count is a choice here, as in the jax implementation, which never prints);
  overflows of contact and constraint slots still print."""
  ot = overflow_type()
  quiet = int(ot.ALL) & ~int(ot.ITERATIONS | ot.LS_ITERATIONS)
  return mx.replace(opt=mx.opt.replace(_impl=mx.opt._impl.replace(warn_overflow=quiet)))


def multistep(n: int):
  """``step_n(mjx_model, data)``: n physics steps of MJX-Warp in one FFI call.

  MJX's warp `step` is one Python FFI call per physics step, whose cost grows with every
  buffer it passes (the whole mjx.Data); with Warp's graph mode, the kernels of one call are
  captured once and replayed. Here the shim MJX calls inside the FFI runs MuJoCo Warp's step
  n times, so a control step is one call and one captured graph of n steps: the same kernels
  on the same buffers in the same order, bit for bit what n calls compute (tested). It reuses
  MJX's generated marshalling by handing it another shim while `step_n` is traced (MJX reads
  the shim from its module); the module is restored before tracing returns.
  """
  from mujoco.mjx.warp import ffi
  from mujoco.mjx.warp import forward as mjxw_forward
  one = mjxw_forward._step_shim  # pylint: disable=protected-access

  @functools.wraps(one)  # the same signature: MJX derives the FFI's buffers from it
  def shim(*args, **kwargs):
    for _ in range(n):
      one(*args, **kwargs)

  def traced(m, d):
    with _SHIM_LOCK:
      mjxw_forward._step_shim = shim
      try:
        return mjxw_forward._step_jax_impl(m, d)  # pylint: disable=protected-access
      finally:
        mjxw_forward._step_shim = one

  @jax.custom_batching.custom_vmap
  @ffi.marshal_jax_warp_callable
  def step_n(m, d):
    return traced(m, d)

  @step_n.def_vmap
  @ffi.marshal_custom_vmap
  def step_n_vmap(unused_axis_size, is_batched, m, d):
    return step_n(m, d), is_batched[1]

  return step_n
