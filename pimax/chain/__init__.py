"""The robot world: chains of two-wheeled robots in MuJoCo / MJX (docs/method.md §4).

`params` (plain Python: every constant and its checks), `model` (MJCF, MuJoCo model),
`step` (the pure MJX control step), `mjx_warp` (every MJX-Warp setting), `probe` (measurements
with MuJoCo C), `meta` (what config.json records of the physics).
"""
