"""The schedules' names, in the order `schedules.eta` indexes them (a run's config names its
schedule; the program gets its index). No JAX here: the config imports it."""

SCHEDULES = ("harmonic", "floored", "warm", "warm_floored", "constant")
