"""What config.json records about the physics, and the check that a directory fits this pimax.

`physics_points(exp)`: every physics point of an experiment in full (each ChainParams field)
with the wheel lag and slip it makes (MuJoCo C step response, `pimax.chain.probe`);
`model_fingerprints(exp)`: per chain length and point, a hash of the compiled model and of its
integration-state layout; `check_same_model(meta, exp, what)` refuses, naming the difference,
a results directory whose physics or models differ from what this pimax would build. Used by
the engine (writing config.json, resume, branching); MuJoCo but no JAX.
"""

from __future__ import annotations

import dataclasses

from pimax import config as cfg
from pimax.chain import model as chain_model
from pimax.chain import probe


class ModelMismatch(ValueError):
  """A results directory made with other physics or another chain model than this pimax builds."""


def physics_points(exp: cfg.Experiment) -> list[dict]:
  out = []
  for point in exp.physics_points():
    params = cfg.resolved_params(point)
    lag, slip = probe.lag_and_slip(params)
    out.append(dict(dataclasses.asdict(params), wheel_lag=lag, slip=slip))
  return out


def _key(robots: int, point: int) -> str:
  return f"{robots}/{point}"


def model_key(exp: cfg.Experiment, run: cfg.Run) -> str:
  """The key of ``run``'s chain model in config.json's "models" (`model_fingerprints`)."""
  return _key(run.robots, exp.physics_points().index(run.physics))


def model_fingerprints(exp: cfg.Experiment) -> dict:
  """'<robots>/<point>' -> {"model": fingerprint of that chain's compiled model, "state": of its
  integration-state layout}, for every chain length and physics point (a run's saved physics
  is its chain's state)."""
  return {_key(r, i): dict(model=chain_model.fingerprint(r, cfg.resolved_params(p)),
                          state=chain_model.state_fingerprint(r, cfg.resolved_params(p)))
          for r in exp.robots for i, p in enumerate(exp.physics_points())}


def check_same_model(meta: dict, exp: cfg.Experiment, what: str) -> None:
  """Refuses, naming the difference, when the models or resolved physics differ."""
  strip = lambda points: [{k: v for k, v in p.items() if k not in ("wheel_lag", "slip")} for p in points]
  now = [dataclasses.asdict(cfg.resolved_params(p)) for p in exp.physics_points()]
  then = strip(meta["physics"])
  if now != then:
    diffs = [d for a, b in zip(then, now, strict=False) for d in cfg.diff(a, b, "physics.")]
    raise ModelMismatch(f"refusing to {what}: its physics differ from this pimax's: "
                        + ("; ".join(diffs) if diffs else "another number of physics points"))
  models = model_fingerprints(exp)
  if models != meta["models"]:
    bad = [k for k in sorted(set(models) | set(meta["models"])) if models.get(k) != meta["models"].get(k)]
    raise ModelMismatch(f"refusing to {what}: the compiled chain model differs (fingerprint of robots/point "
                        f"{', '.join(bad)}), e.g. another MuJoCo or another qpos layout")
