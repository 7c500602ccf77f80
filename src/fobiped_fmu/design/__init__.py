"""Offline design tools (never in the loop, may import sympy): the symbolic derivation of the robot
dynamics (derive.py, run by scripts/derive_robots.py), the HZD gait design tools and the ideal walk
(hzd.py), and the HZD output-zeroing controller the RABBIT gait was designed with
(output_zeroing.py)."""
