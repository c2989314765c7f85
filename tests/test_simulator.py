"""The declared simulator interface: both backends satisfy it, member for member, and the
choice of simulator is read in one place outside the backends and the plan."""

import inspect
import re

import pytest

from pimax.engine import simulator
from tests.helpers import ROOT

MEMBERS = [n for n in simulator.Simulator.__dict__ if not n.startswith("_")] + ["name"]


@pytest.mark.parametrize("name", ["mujoco", "mjx"])
def test_each_backend_satisfies_the_protocol(name):
  sim = simulator.get(name)
  assert isinstance(sim, simulator.Simulator) and sim.name == name
  for member in MEMBERS:
    if member == "name":
      continue
    want = [p for p in inspect.signature(getattr(simulator.Simulator, member)).parameters if p != "self"]
    have = list(inspect.signature(getattr(sim, member)).parameters)
    assert have == want, (name, member)


def test_an_unknown_simulator_is_named_with_what_is_allowed():
  with pytest.raises(ValueError, match=r"simulator='bullet': allowed are 'mujoco', 'mjx'"):
    simulator.get("bullet")


def test_a_world_of_either_backend_is_the_shared_world():
  from pimax.engine import sim_mjx, sim_mujoco
  shared = {f.name for f in simulator.World.__dataclass_fields__.values()}
  for backend in (sim_mujoco, sim_mjx):
    assert issubclass(backend.World, simulator.World)
    assert shared <= set(backend.World.__dataclass_fields__)


# A comparison of a simulator or an MJX implementation with a name.
NAMED = re.compile(r"""(simulator|impl)\s*[!=]=\s*["']|["'](mujoco|mjx|jax|warp)["']\s*[!=]=""")
# The backends; the plan, which resolves the choice; and MJX's own step (chain/step.py,
# chain/mjx_warp.py), which picks between MJX's implementations inside the MJX backend.
OWNERS = {"pimax/engine/sim_mujoco.py", "pimax/engine/sim_mjx.py", "pimax/engine/simulator.py", "pimax/engine/plan.py",
          "pimax/chain/step.py", "pimax/chain/mjx_warp.py"}


def test_no_module_outside_the_backends_and_the_plan_branches_on_the_simulator():
  hits = []
  for path in sorted((ROOT / "pimax").rglob("*.py")):
    rel = str(path.relative_to(ROOT))
    if rel in OWNERS:
      continue
    hits += [f"{rel}:{i}" for i, line in enumerate(path.read_text().splitlines(), 1) if NAMED.search(line)]
  # The one left: the config's check that impl (an MJX choice) is not set with simulator="mujoco".
  assert len(hits) <= 1 and all(h.startswith("pimax/config/checks.py") for h in hits), hits
