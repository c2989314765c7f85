"""A world's integration state and each chain's own (docs/method.md §4), and the indices of
a world's chains: what both simulators need, without MJX (the C path never imports it).

`state_map` maps between a world's integration state and each chain's own, so that a
checkpoint holds one state per run whatever world the run was stepped in.
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np

from pimax.chain import model as chain_model
from pimax.chain.params import ChainParams

STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION


def chain_indices(model: mujoco.MjModel, chains: Sequence[int]) -> list[chain_model.Indices]:
  return [chain_model.indices(model, n, k, len(chains)) for k, n in enumerate(chains)]


def state_size(model: mujoco.MjModel) -> int:
  return mujoco.mj_stateSize(model, STATE_SPEC)


def state_map(world: mujoco.MjModel, chains: Sequence[int], k: int, params: ChainParams) -> np.ndarray:
  """Indices into the world's integration state of chain k's own state, laid out as the
  integration state of a world holding that chain alone: ``chain_state = world_state[map]``.

  Every component of the state is a per-element array (time; qpos by joint; qvel, the
  warm start and applied forces by dof; ctrl by actuator; applied body wrenches by body), so
  each element of the lone chain's state has exactly one counterpart in the world's, found
  by name. A world of one chain maps onto itself.
  """
  chains = tuple(chains)
  alone = chain_model.build(chains[k], params)
  pre = chain_model.prefix(k, len(chains))
  return _layout(alone, world, pre)


def _layout(alone: mujoco.MjModel, world: mujoco.MjModel, pre: str) -> np.ndarray:
  obj = mujoco.mjtObj
  name = lambda m, kind, i: mujoco.mj_id2name(m, kind, i)
  wid = lambda kind, n: mujoco.mj_name2id(world, kind, pre + n if n != "world" else n)
  qpos, dofs = [], []
  for j in range(alone.njnt):
    wj = wid(obj.mjOBJ_JOINT, name(alone, obj.mjOBJ_JOINT, j))
    width = {0: 7, 1: 4}.get(int(alone.jnt_type[j]), 1)
    qpos += list(range(world.jnt_qposadr[wj], world.jnt_qposadr[wj] + width))
    dwidth = {0: 6, 1: 3}.get(int(alone.jnt_type[j]), 1)
    dofs += list(range(world.jnt_dofadr[wj], world.jnt_dofadr[wj] + dwidth))
  acts = [wid(obj.mjOBJ_ACTUATOR, name(alone, obj.mjOBJ_ACTUATOR, a)) for a in range(alone.nu)]
  bodies = [0] + [wid(obj.mjOBJ_BODY, name(alone, obj.mjOBJ_BODY, b)) for b in range(1, alone.nbody)]
  if alone.na or alone.neq or alone.nmocap or alone.nuserdata or alone.nplugin:
    raise ValueError("state_map: activations, equalities, mocap bodies, user data and plugins "
                     "are not part of a chain")
  # mjSTATE_INTEGRATION in MuJoCo's order: time, qpos, qvel, act, warm start, ctrl,
  # qfrc_applied, xfrc_applied (and the empty components above).
  size = {"qpos": world.nq, "qvel": world.nv, "act": world.na, "warm": world.nv, "ctrl": world.nu,
          "qfrc": world.nv, "xfrc": 6 * world.nbody}
  offset, flat = 1, [0]
  for comp, idx in (("qpos", qpos), ("qvel", dofs), ("act", []), ("warm", dofs), ("ctrl", acts),
                    ("qfrc", dofs), ("xfrc", [6 * b + e for b in bodies for e in range(6)])):
    flat += [offset + i for i in idx]
    offset += size[comp]
  out = np.asarray(flat, np.int64)
  if offset != state_size(world) or len(out) != state_size(alone):
    raise ValueError("state_map: the integration state has components this map does not know")
  return out
