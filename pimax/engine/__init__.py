"""The engine: many learning chains in lockstep on one accelerator.

plan (static shapes) -> program (the compiled chunk, one factory) -> loop (host: chunks,
checkpoints, progress) -> pimax.results. `api` has the entry points.
"""
