"""What a jax.profiler trace says about the GPU: kernels, copies, busy time, span.

  python -m benchmarks.gputrace TRACE_DIR     # a folder jax.profiler.trace wrote
"""

from __future__ import annotations

import json
import pathlib
import sys


def stats(trace_dir: pathlib.Path) -> dict:
  """GPU kernels, copies, busy time and span from a jax.profiler perfetto trace: the events on
  the GPU device's stream threads (its "XLA Ops" / "XLA Modules" lines repeat them)."""
  import gzip
  files = sorted(trace_dir.rglob("perfetto_trace.json.gz")) or sorted(trace_dir.rglob("*.trace.json.gz"))
  if not files:
    return dict(error=f"no trace file under {trace_dir}")
  data = json.loads(gzip.open(files[-1]).read())
  events = data["traceEvents"] if isinstance(data, dict) else data
  pname = {e["pid"]: str(e.get("args", {}).get("name", "")) for e in events
           if e.get("ph") == "M" and e.get("name") == "process_name"}
  tname = {(e["pid"], e.get("tid")): str(e.get("args", {}).get("name", "")) for e in events
           if e.get("ph") == "M" and e.get("name") == "thread_name"}
  gpu = {pid for pid, n in pname.items() if "GPU" in n.upper() and "CPU" not in n.upper() and "HOST" not in n.upper()}
  streams = {k for k, n in tname.items() if k[0] in gpu and n.lower().startswith("stream")}
  spans = [e for e in events if e.get("ph") == "X" and "dur" in e and (e.get("pid"), e.get("tid")) in streams]
  threads: dict = {}
  for e in events:
    if e.get("ph") == "X" and e.get("pid") in gpu:
      key = tname.get((e["pid"], e.get("tid")), str(e.get("tid")))
      threads[key] = threads.get(key, 0) + 1
  info = dict(file=str(files[-1]), gpu_processes=[pname[p] for p in gpu], events_per_gpu_thread=threads)
  if not spans:
    return dict(info, error="no GPU stream events in the trace")
  kernels = [e for e in spans if not str(e.get("name", "")).lower().startswith(("memcpy", "memset"))]
  ivals = sorted((float(e["ts"]), float(e["ts"]) + float(e["dur"])) for e in spans)
  busy, (cur_s, cur_e) = 0.0, ivals[0]
  for s, e in ivals[1:]:
    if s > cur_e:
      busy += cur_e - cur_s
      cur_s, cur_e = s, e
    else:
      cur_e = max(cur_e, e)
  busy += cur_e - cur_s
  names: dict = {}
  for e in kernels:
    names[e["name"]] = names.get(e["name"], 0.0) + float(e["dur"])
  top = sorted(names.items(), key=lambda kv: -kv[1])[:15]
  return dict(info, gpu_events=len(spans), kernels=len(kernels), copies=len(spans) - len(kernels), busy_us=busy,
              span_us=ivals[-1][1] - ivals[0][0], top_kernels_us=top)



if __name__ == "__main__":
  for d in sys.argv[1:]:
    print(json.dumps(stats(pathlib.Path(d)), indent=2))
