"""The engine: many learning chains in lockstep (cohorts), metrics, checkpoints."""
