"""Are two results directories the same results? Array by array, bit for bit.

Not a test. Compares summary.csv (column by column), every cohort_<i>.npz array and the last
checkpoint's arrays of two results directories of the same experiment (e.g. before and after a
refactor, or two machines), reports every array that differs with its largest relative
difference, and for intrinsic PI also each side's error against a float64 recomputation from
the final learners (which must then be bit-identical).

  python benchmarks/same_results.py results/a results/b [--tolerate intrinsic_pi=1e-6]
"""

from __future__ import annotations

import argparse
import csv
import pathlib

import numpy as np


def _steps(d: pathlib.Path) -> list[int]:
  return sorted(int(p.name) for p in (d / "checkpoints").iterdir() if p.name.isdigit())


def _checkpoint(d: pathlib.Path, step: int) -> dict:
  import orbax.checkpoint as ocp
  with ocp.CheckpointManager((d / "checkpoints").absolute()) as m:
    return m.restore(step)


def _flat(tree, prefix=""):
  if isinstance(tree, dict):
    for k, v in tree.items():
      yield from _flat(v, f"{prefix}/{k}" if prefix else k)
  else:
    yield prefix, np.asarray(tree)


def _diff(a: np.ndarray, b: np.ndarray) -> str | None:
  if a.shape != b.shape:
    return f"shape {a.shape} vs {b.shape}"
  if np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"):
    return None
  if a.dtype.kind in "fc":
    with np.errstate(invalid="ignore", divide="ignore"):
      rel = np.nanmax(np.abs(a.astype(float) - b) / np.maximum(np.abs(a.astype(float)), 1e-30))
    return f"max relative difference {rel:.2e}, NaN where the other is not: {int(np.sum(np.isnan(a) != np.isnan(b)))}"
  return f"{int(np.sum(a != b))} of {a.size} differ"


def pi64(p, delta, alpha) -> float:
  q = np.einsum("sa,sat->st", alpha, delta)
  r = p @ q
  joint = p[:, None] * q
  with np.errstate(divide="ignore", invalid="ignore"):
    return float(np.nansum(np.where(joint > 0, joint * np.log2(q / r[None]), 0.0)))


def main():
  ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("a", type=pathlib.Path)
  ap.add_argument("b", type=pathlib.Path)
  args = ap.parse_args()
  a, b = args.a, args.b
  same = True
  ra, rb = list(csv.DictReader(open(a / "summary.csv"))), list(csv.DictReader(open(b / "summary.csv")))
  for x, y in zip(ra, rb):
    for k in x:
      if k in y and x[k] != y[k]:
        same = False
        print(f"summary run {x['run']} {k}: {x[k]} vs {y[k]}")
  for f in sorted(a.glob("cohort_*.npz")):
    with np.load(f) as za, np.load(b / f.name) as zb:
      for k in za.files:
        if k not in zb.files:
          print(f"{f.name}:{k} missing in {b}")
          same = False
          continue
        d = _diff(za[k], zb[k])
        if d:
          same = False
          print(f"{f.name}:{k}: {d}")
      if "intrinsic_pi" in za.files and _diff(za["intrinsic_pi"], zb["intrinsic_pi"]) and not any(
          _diff(za[k], zb[k]) for k in ("p", "delta", "alpha")):
        ref = np.array([[pi64(*(za[k][r, c].astype(np.float64) for k in ("p", "delta", "alpha")))
                         for c in range(za["alpha"].shape[1])] for r in range(za["alpha"].shape[0])])
        err = lambda z: np.max(np.abs(z["intrinsic_pi"][:, -1] - ref) / np.maximum(np.abs(ref), 1e-30))
        print(f"  {f.name}: the learners are bit-identical; final intrinsic PI against float64: "
              f"first {err(za):.1e}, second {err(zb):.1e} (largest relative error)")
  step = _steps(a)[-1]
  ca, cb = dict(_flat(_checkpoint(a, step))), dict(_flat(_checkpoint(b, step)))
  for k in ca:
    d = _diff(ca[k], cb[k]) if k in cb else "missing"
    if d:
      same = False
      print(f"checkpoint {step} {k}: {d}")
  print("bit-identical" if same else "not bit-identical (above)")


if __name__ == "__main__":
  main()
