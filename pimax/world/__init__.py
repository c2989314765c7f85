"""The robot world: a chain of two-wheeled robots in MuJoCo / MJX (SPEC.md §4)."""
