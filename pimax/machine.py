"""What a measurement ran on: the CPU (model, cores, caches, vector flags) and the accelerator.

Plain Python (reads /proc/cpuinfo and lscpu where there are): `describe(device)` is written
beside every timing record and benchmark, so a number always names its machine. No host name.
"""

from __future__ import annotations

import os
import platform
import re
import subprocess

# The instruction-set flags that decide how fast MuJoCo and XLA's CPU code runs.
FLAGS = ("avx", "avx2", "fma", "avx512f", "avx512_bf16", "avx512_fp16", "amx_tile", "sse4_2")


def usable_cores() -> int:
  """The cores this process may run on (its affinity mask, where the system has one)."""
  return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def cpu() -> dict:
  """Model, logical CPUs, the cores this process may use, caches and the vector flags."""
  info = dict(model=platform.processor() or platform.machine(), logical_cpus=os.cpu_count(),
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
