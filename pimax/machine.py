"""What a measurement ran on: the CPU (model, cores, caches, vector flags) and the accelerator.

Plain Python (reads /proc/cpuinfo and lscpu where there are): `describe(device)` is written
beside every timing record and benchmark, so a number always names its machine. No host name.
"""

from __future__ import annotations

import os
import platform
import re
import subprocess
from typing import Any

# The instruction-set flags that decide how fast MuJoCo and XLA's CPU code runs.
FLAGS = ("avx", "avx2", "fma", "avx512f", "avx512_bf16", "avx512_fp16", "amx_tile", "sse4_2")


def usable_cores() -> int:
  """The cores this process may run on (its affinity mask, where the system has one)."""
  return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def cpu() -> dict:
  """Model, logical CPUs, the cores this process may use, caches and the vector flags."""
  info: dict[str, Any] = dict(model=platform.processor() or platform.machine(), logical_cpus=os.cpu_count(),
                              usable_cpus=usable_cores())
  try:
    text = open("/proc/cpuinfo").read()
    m = re.search(r"^model name\s*:\s*(.+)$", text, re.M)
    if m:
      info["model"] = m.group(1).strip()
    flags = re.search(r"^flags\s*:\s*(.+)$", text, re.M)
    if flags:
      have = set(flags.group(1).split())
      info["flags"] = [f for f in FLAGS if f in have]
  except OSError:
    pass
  try:
    out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=5).stdout
    for key in ("L1d cache", "L2 cache", "L3 cache", "Core(s) per socket", "Socket(s)", "Thread(s) per core"):
      m = re.search(rf"^{re.escape(key)}:\s*(.+)$", out, re.M)
      if m:
        info[key.lower().replace("(s)", "s").replace(" ", "_")] = m.group(1).strip()
  except (OSError, subprocess.SubprocessError):
    pass
  return info


def describe(device: str | None = None) -> dict:
  """The CPU and, where the run used one, the accelerator's model (JAX's device kind)."""
  out = dict(cpu=cpu(), python=platform.python_version(), system=platform.system())
  if device:
    out["device"] = device
  return out


# The learning of a MuJoCo C run is XLA CPU work on one device, which XLA's CPU backend hardly
# spreads over cores (pinned to 2 cores: 0.82 of its 1-core time; on 16: none faster). Several
# CPU devices split the runs instead, each device stepping its own Batch (on its share of the
# threads) and learning its own runs at once. Measured, paired in one process
# (benchmarks/cpu_devices.py, results/bench/cpu_devices_paired_*.json): the grid (96 runs) on 2
# cores, 2 devices 0.93x the step of 1; on 16 cores 2 devices 0.68-0.71x, 4 0.69-0.76x, 8 1.28x
# (not diagnosed: each device's callback needs Python's GIL, each its own Batch threads); the
# default run (8 runs) 1.02x on 2 cores, 1.13x on 16 (slower). Hence at most 4 devices and at
# least RUNS_PER_CPU_DEVICE runs on each. The results are the same bits at any count.
MAX_CPU_DEVICES = 4
RUNS_PER_CPU_DEVICE = 24


def cpu_devices(runs: int, cores: int) -> int:
  """The CPU devices a MuJoCo C experiment of ``runs`` runs gets on ``cores`` cores: the largest
  power of two at most MAX_CPU_DEVICES, ``cores`` and runs / RUNS_PER_CPU_DEVICE (at least 1)."""
  most = min(MAX_CPU_DEVICES, cores, runs // RUNS_PER_CPU_DEVICE)
  d = 1
  while 2 * d <= most:
    d *= 2
  return d


DEVICE_FLAG = "--xla_force_host_platform_device_count"


def with_cpu_devices(env: dict, devices: int) -> tuple[dict, bool]:
  """``env`` with XLA_FLAGS asking XLA's CPU backend for ``devices`` devices (for a process
  that has not imported JAX yet), and whether it was set: a device count already in XLA_FLAGS
  (the user's own) stands."""
  flags = env.get("XLA_FLAGS", "")
  if DEVICE_FLAG in flags or devices <= 1:
    return env, False
  return dict(env, XLA_FLAGS=f"{flags} {DEVICE_FLAG}={devices}".strip()), True
