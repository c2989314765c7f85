"""The robot world: chains of two-wheeled robots in MuJoCo / MJX (docs/method.md §4).

`params` (plain Python: every constant and its checks), `model` (MJCF, MuJoCo model),
`step` (the pure MJX control step), `probe` (measurements with MuJoCo C), `render`.
"""
