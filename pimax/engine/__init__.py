"""The engine: many learning chains in lockstep, their physics on MuJoCo C threads (the default) or
MJX, their learning on XLA (CPU devices or an accelerator).

plan (static shapes) -> program (the compiled chunk, one factory) -> loop (host: chunks,
checkpoints, progress) -> pimax.results. `api` has the entry points.
"""
