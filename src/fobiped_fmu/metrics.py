"""Result -> summary figures of a closed-loop run (the JSON summary of DESIGN.md).

``summarize(result, scenario)`` returns (channels keyed "1".."m", the controlled coordinates):

* ``rmse``: RMS of q_c - q_c,d (``plant.q[c]`` - ``gait.q_d[i]``) over the window [t_from, t_to] (rad);
* ``impacts``: times at which ``plant.last_impact_time`` changes (its new values, s);
* ``fallen``: whether ``plant.fallen`` was ever true;
* ``estimator_error_rms``: RMS of S d - d_hat with d = d_ext + d_model (``plant.d_ext``,
  ``plant.d_model``, ``estimator.d_hat``) on the window samples, excluding ``exclude_after_impact``
  seconds after each impact (None without an estimator);
* ``disturbance_rms``: RMS of S d on the same samples (the scale of the estimator error);
* ``velocity_error_rms_in_windows`` / ``velocity_error_rms_outside``: RMS of the joint velocity
  error q̇_c - q̇_c,d (rad/s) on the window samples inside / outside the disturbance windows
  [t_start, t_end), with the same post-impact exclusion;
* ``peak_tau``: max |tau| over the window (N m); ``steps``: macro steps of the run;
* ``window``, ``exclude_after_impact``: the settings used; the window is clipped to the run
  (``window_requested`` then holds the scenario's); ``window_empty`` when no sample is in it.
"""

from __future__ import annotations

import math

import numpy as np


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x * x))) if len(x) else float("nan")


def impact_times(result) -> list[float]:
    lt = np.asarray(result.columns["plant.last_impact_time"], dtype=float)
    idx = np.nonzero(np.diff(lt) != 0.0)[0] + 1
    return [float(lt[i]) for i in idx]


def _controlled(scenario):
    from .robots import get_robot
    model = get_robot(scenario.robot, **scenario.robot_params())
    return model, [int(c) for c in model.controlled]


def summarize(result, scenario=None) -> dict:
    sc = scenario if scenario is not None else result.scenario
    model, ctrl = _controlled(sc)
    n, m = model.n, model.m
    S = np.asarray(model.S, dtype=float)
    t = np.asarray(result.time, dtype=float)
    cols = result.columns
    w0, w1 = requested = [float(w) for w in sc.metrics["window"]]
    if len(t):  # the window clipped to the run (a shorter --stop, a stop on a fall)
        w0, w1 = max(w0, float(t[0])), min(w1, float(t[-1]))
    excl = float(sc.metrics["exclude_after_impact"])
    in_win = (t >= w0 - 1e-12) & (t <= w1 + 1e-12)
    impacts = impact_times(result)
    keep = in_win.copy()
    for ti in impacts:
        keep &= ~((t >= ti) & (t < ti + excl))

    def q(name, i):
        return np.asarray(cols[f"{name}[{i}]"], dtype=float)

    out: dict = {"window": [w0, w1], "exclude_after_impact": excl, "steps": int(result.steps)}
    if [w0, w1] != requested:
        out["window_requested"] = requested  # the scenario's; "window" is what the run covers
    out["window_empty"] = not bool(np.any(in_win))
    out["rmse"] = {str(i + 1): _rms((q("plant.q", c + 1) - q("gait.q_d", i + 1))[in_win])
                   for i, c in enumerate(ctrl)}
    out["impacts"] = impacts
    out["n_impacts"] = len(impacts)
    out["fallen"] = bool(np.any(np.asarray(cols["plant.fallen"], dtype=bool)))
    d = np.stack([q("plant.d_ext", j + 1) + q("plant.d_model", j + 1) for j in range(n)], axis=1)
    Sd = d @ S.T
    out["disturbance_rms"] = {str(i + 1): _rms(Sd[keep, i]) for i in range(m)}
    if "estimator.d_hat[1]" in cols:
        dh = np.stack([q("estimator.d_hat", i + 1) for i in range(m)], axis=1)
        out["estimator_error_rms"] = {str(i + 1): _rms((Sd - dh)[keep, i]) for i in range(m)}
    else:
        out["estimator_error_rms"] = None
    inside = np.zeros_like(keep)
    for a, b in sc.disturbance_windows():
        inside |= (t >= a) & (t < b)
    ve = np.stack([q("plant.qdot", c + 1) - q("gait.qdot_d", i + 1) for i, c in enumerate(ctrl)], axis=1)
    out["velocity_error_rms_in_windows"] = {str(i + 1): _rms(ve[keep & inside, i]) for i in range(m)}
    out["velocity_error_rms_outside"] = {str(i + 1): _rms(ve[keep & ~inside, i]) for i in range(m)}
    tau = np.stack([q("fsmc.tau", i + 1) for i in range(m)], axis=1)
    out["peak_tau"] = {str(i + 1): float(np.max(np.abs(tau[in_win, i]))) if np.any(in_win) else math.nan
                       for i in range(m)}
    finite = all(np.all(np.isfinite(np.asarray(v, dtype=float))) for v in cols.values())
    out["finite"] = bool(finite)
    return out


__all__ = ["summarize", "impact_times"]
