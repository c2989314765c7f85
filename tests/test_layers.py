"""The package's import graph (every import, at the top of a module or inside a function, read
with `ast`; not those under `if TYPE_CHECKING:`, which run only for a type checker): no cycle,
the packages in layers (the learning math at the bottom, the application on top), the results
layer a leaf, the report above the results and beside the engine, and the report and animation
commands free of JAX."""

import ast
import pathlib
import subprocess
import sys

import pytest

from tests.helpers import ROOT

PACKAGE = ROOT / "pimax"


def _module(path: pathlib.Path) -> str:
  parts = list(path.relative_to(ROOT).with_suffix("").parts)
  return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _runtime_nodes(tree: ast.AST):
  """Every node of ``tree`` but those under `if TYPE_CHECKING:`."""
  todo = [tree]
  while todo:
    node = todo.pop()
    yield node
    for child in ast.iter_child_nodes(node):
      if isinstance(child, ast.If) and isinstance(child.test, ast.Name) and child.test.id == "TYPE_CHECKING":
        todo += child.orelse
      else:
        todo.append(child)


def _graph() -> dict:
  """module -> the pimax modules it imports (a `from pimax.x import y` counts pimax.x.y where
  that is a module, else pimax.x)."""
  files = {_module(p): p for p in PACKAGE.rglob("*.py")}
  graph = {}
  for name, path in files.items():
    deps = set()
    for node in _runtime_nodes(ast.parse(path.read_text())):
      if isinstance(node, ast.Import):
        deps |= {a.name for a in node.names if a.name.startswith("pimax")}
      elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("pimax"):
        for a in node.names:
          deps.add(f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in files else node.module)
    graph[name] = {d for d in deps if d in files and d != name}
  return graph


def _reaches(graph, start) -> set:
  seen, todo = set(), list(graph[start])
  while todo:
    m = todo.pop()
    if m not in seen:
      seen.add(m)
      todo += graph[m]
  return seen


def test_the_graph_is_read():
  graph = _graph()
  assert "pimax.engine.program" in graph["pimax.engine.api"] and "pimax.config" in graph["pimax.results.files"]
  assert len(graph) > 30


def test_no_import_cycle():
  graph = _graph()
  cycles = [m for m in graph if m in _reaches(graph, m) and m != "pimax"]
  assert not cycles, cycles


# The package DAG: a package imports only packages of lower rank (the same rank: not each
# other). `pimax` itself (its version) and `pimax.machine` (what a machine is) are below all.
RANK = {"pimax": 0, "pimax.machine": 0, "pimax.core": 1, "pimax.chain": 2, "pimax.config": 3, "pimax.results": 4,
        "pimax.engine": 5, "pimax.report": 5, "pimax.tabular": 5, "pimax.app": 6}


def _package(module: str) -> str:
  return ".".join(module.split(".")[:2])


def test_the_packages_form_layers():
  graph = _graph()
  edges = {(_package(m), _package(d)) for m, deps in graph.items() for d in deps if _package(m) != _package(d)}
  assert {_package(m) for m in graph} == set(RANK)  # a new package takes a rank here
  upward = sorted((a, b) for a, b in edges if RANK[a] <= RANK[b])
  assert not upward, upward
  assert ("pimax.app", "pimax.engine") in edges and ("pimax.engine", "pimax.core") in edges  # the graph is read
  assert not {b for a, b in edges if a == "pimax.core"} - {"pimax"}  # the learning math imports no other layer


def test_results_is_a_leaf_and_the_report_does_not_reach_the_engine():
  graph = _graph()
  leaf = {"pimax", "pimax.config", "pimax.config.names", "pimax.config.schema", "pimax.config.checks",
          "pimax.config.limits", "pimax.chain", "pimax.chain.params", "pimax.core", "pimax.core.kinds"}
  assert {d for d in _reaches(graph, "pimax.results") if not d.startswith("pimax.results.")} <= leaf
  assert "pimax.results.files" in _reaches(graph, "pimax.results")
  for m in ("pimax.report.report", "pimax.report.figures", "pimax.report.animate", "pimax.report.stats"):
    assert not {d for d in _reaches(graph, m) if d.startswith("pimax.engine")}, m


@pytest.mark.slow  # subprocesses
def test_report_and_animate_import_no_jax(toy, tmp_path):
  """Run as a user does, with the analysis a report and an animation need (made here with the
  engine, in another process)."""
  _, out = toy
  d = tmp_path / "copy"
  import shutil
  shutil.copytree(out, d)
  from pimax.engine import api
  api.analyze(d, steps=100, quiet=True)
  code = ("import sys; from pimax.app import cli; "
          f"a = cli.main(['report', {str(d)!r}]); b = cli.main(['animate', {str(d)!r}, '--seconds', '2']); "
          "print(a, b, sorted(m for m in ('jax', 'jaxlib', 'mujoco.mjx') if m in sys.modules))")
  proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
  assert proc.stdout.strip().splitlines()[-1] == "0 0 []", proc.stdout + proc.stderr
