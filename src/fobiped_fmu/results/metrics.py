"""Result -> summary figures of a closed-loop run (the JSON summary written by every run).

``summarize(result, scenario)`` returns (channels keyed "1".."m", the controlled coordinates):

* ``rmse``: RMS of q_c - q_c,d (``plant.q[c]`` - ``gait.q_d[i]``) over the window [t_from, t_to] (rad);
* ``impacts``: times at which ``plant.last_impact_time`` changes (its new values, s);
* ``fallen``: whether ``plant.fallen`` was ever true;
* ``estimator_error_rms``: RMS of target - d_hat, the estimator's target being the disturbance as it
  enters the sliding dynamics, P(q) d (:func:`estimator_target`, docs/equations.md §4a; P = S on
  the two-link walker), with d = d_ext + d_model (``plant.d_ext``, ``plant.d_model``,
  ``estimator.d_hat``) on the window samples, excluding ``exclude_after_impact`` seconds after each
  impact (None without an estimator); ``estimator_error_rms_Sd``: the same against S d;
* ``disturbance_rms``: RMS of S d on the same samples; ``target_rms``: RMS of P d (the scales of
  the estimator errors);
* ``reconstruction_time``: per disturbance window [t_start, t_end) with amplitude A: the time from
  t_start until |target - d_hat| stays below 10 % of |A| on every channel up to t_end (kept samples
  only; s, None if never), with its joint and t_start (None without an estimator);
* ``velocity_error_rms_in_windows`` / ``velocity_error_rms_outside``: RMS of the joint velocity
  error q̇_c - q̇_c,d (rad/s) on the window samples inside / outside the disturbance windows
  [t_start, t_end), with the same post-impact exclusion;
* ``peak_tau``: max |tau| over the window (N m); ``steps``: macro steps of the run;
* ``chattering``: the chattering index of the commanded torque ``fsmc.tau`` (docs/equations.md
  §3a): ``rms_dtau`` per joint, RMS of tau_k - tau_(k-1) over the window, excluding
  ``exclude_after_impact`` after each impact (N m per sample), and ``hf_fraction`` per joint, the
  fraction of tau's power (mean removed, Hann window, over the window) above ``hf_cutoff`` = 50 Hz
  (see :func:`chattering_index`); None when the run is not recorded at every sample;
* ``window``, ``exclude_after_impact``: the settings used; the window is clipped to the run
  (``window_requested`` then holds the scenario's); ``window_empty`` when no sample is in it;
* ``fall_time`` (s) and ``fall_reason`` when the robot fell (the first recorded sample with
  ``plant.fallen``, or the master's ``stop_time``; the reason the plant gave, when the runner put it
  in ``result.summary``), and ``fall``: the one line naming the fall (:func:`fall_text`);
* ``no_metric``: None, or why the run has no metric (the window starts at or after the end of the
  run: a short stop, or a fall before it), e.g. "the window [0.5, 10] s starts after the stop
  (t = 0.2 s)"; the metrics are then NaN (null in summary.json).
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


HF_CUTOFF = 50.0   # Hz: above the gait's bandwidth (steps of 0.7-1 s, joint motion below ~10 Hz)


def chattering_index(t: np.ndarray, tau: np.ndarray, keep_diff: np.ndarray, in_win: np.ndarray,
                     cutoff: float = HF_CUTOFF) -> dict:
    """Chattering index of a torque record ``tau`` (rows = samples at times ``t``, uniform step).

    rms_dtau[j]: RMS of tau[k, j] - tau[k-1, j] over the k with keep_diff[k] (N m per sample);
    hf_fraction[j]: share of the power of tau[in_win, j] (mean removed, Hann window) at
    frequencies above ``cutoff`` (Hz); nan when fewer than 8 samples.
    """
    tau = np.asarray(tau, dtype=float)
    m = tau.shape[1]
    d = np.diff(tau, axis=0)[np.asarray(keep_diff[1:], dtype=bool)]
    rms = {str(j + 1): _rms(d[:, j]) for j in range(m)}
    seg = tau[np.asarray(in_win, dtype=bool)]
    hf = {}
    for j in range(m):
        x = seg[:, j] - seg[:, j].mean() if len(seg) else seg[:, j]
        if len(x) < 8:
            hf[str(j + 1)] = math.nan
            continue
        dt = float(np.median(np.diff(t)))
        spec = np.abs(np.fft.rfft(x * np.hanning(len(x)))) ** 2
        f = np.fft.rfftfreq(len(x), dt)
        total = float(spec[1:].sum())
        hf[str(j + 1)] = float(spec[f > cutoff].sum() / total) if total > 0 else 0.0
    return {"rms_dtau": rms, "hf_fraction": hf, "hf_cutoff_hz": cutoff, "unit": "N.m per sample"}


RECONSTRUCTION_BAND = 0.1   # fraction of the disturbance amplitude


def estimator_target(model, q: np.ndarray, d: np.ndarray) -> np.ndarray:
    """The estimator's target per row: P(q_k) d_k (rows of q (N, n) and d (N, n)) -> (N, m)."""
    if sorted(model.controlled) == list(range(model.n)):
        return d @ np.asarray(model.S, dtype=float).T
    return np.stack([model.sliding_projection(qk) @ dk for qk, dk in zip(q, d)])


def reconstruction_times(t, err, keep, windows, band: float = RECONSTRUCTION_BAND) -> list[dict]:
    """For each (joint, t_start, t_end, amplitude): time from t_start until max_i |err[:, i]| stays
    below band |amplitude| on the kept samples of [t_start, t_end) (None if it never does)."""
    out = []
    big = np.max(np.abs(err), axis=1)
    for joint, a, b, amp in windows:
        sel = np.flatnonzero(keep & (t >= a) & (t < b))
        time = None
        if len(sel):
            bad = np.flatnonzero(big[sel] >= band * abs(amp))
            if len(bad) == 0:
                time = float(t[sel[0]] - a)
            elif bad[-1] + 1 < len(sel):
                time = float(t[sel[bad[-1] + 1]] - a)
        out.append({"joint": int(joint), "t_start": float(a), "amplitude": float(amp), "time": time})
    return out


def estimator_rate(scenario) -> float:
    """The rate (1/s) of the first-order lag the scenario's estimator is (each estimator core's
    ``lag_rate``: K_e1 adaptive, 1/rho fractional; docs/equations.md §4, §4a)."""
    from fobiped_fmu.blocks.catalogue import block_for

    if scenario.estimator == "none":
        raise ValueError(f"estimator_rate: scenario {scenario.name!r} has no estimator ({scenario.estimator!r})")
    spec = block_for("estimator", scenario.robot, scenario.estimator)
    return spec.core_class().lag_rate(scenario.estimator_params)


def lag_floor(result, rate: float | None = None) -> list[float]:
    """Error RMS, as % of the target's RMS per channel, of an *ideal* first-order lag of rate ``rate``
    (1/s; default: the scenario's :func:`estimator_rate`) fed the exact target P d of ``result`` (on
    the samples the metrics use: the window, without the time after each impact). Both estimators
    are such lags, so this is the floor of their error whatever their measurement
    (docs/estimators.md). The lag is stepped as the estimators are, forward Euler at the loop's
    step: y_k = y_(k-1) + a (x_(k-1) - y_(k-1)), a = rate h, y_0 = 0."""
    from scipy.signal import lfilter

    if rate is None:
        rate = estimator_rate(result.scenario)
    if not rate > 0:
        raise ValueError(f"lag_floor: rate = {rate!r} must be > 0 (1/s)")
    sc = result.scenario
    model, _ = _controlled(sc)
    t, _, keep, _ = _samples(result, sc)
    d, q = _disturbance(result.columns, model.n)
    target = estimator_target(model, q, d)
    a = rate * float(t[1] - t[0])
    lag = lfilter([0.0, a], [1.0, a - 1.0], target, axis=0)
    return [float(100.0 * _rms((target - lag)[keep, i]) / _rms(target[keep, i])) for i in range(target.shape[1])]


def _g(x: float) -> str:
    return f"{x:g}"


def fall_text(summary: dict) -> str | None:
    """"fell at t = 0.001 s: <reason>" of a summary whose robot fell, else None."""
    if not summary.get("fallen"):
        return None
    t = summary.get("fall_time")
    why = summary.get("fall_reason")
    return ("fell" + (f" at t = {_g(t)} s" if isinstance(t, (int, float)) else "")
            + (f": {why}" if why else ""))


def _fall(result, t: np.ndarray) -> tuple[float | None, str | None]:
    """(time, reason) of the fall of ``result`` ((None, None) when the robot did not fall)."""
    fallen = np.asarray(result.columns.get("plant.fallen", ()), dtype=bool)
    if not fallen.any():
        return None, None
    given = result.summary if isinstance(getattr(result, "summary", None), dict) else {}
    st = given.get("stop_time")
    # the time the run stopped on the fall (the master's "plant.fallen", the reference loop's "fallen"):
    # the end of the step in which it fell; else the first recorded sample that has fallen
    when = float(st) if isinstance(st, (int, float)) and "fallen" in str(given.get("stopped_on", "")) \
        else float(t[int(np.argmax(fallen))])
    return when, (given.get("fall_reason") or None)


def _no_metric(t: np.ndarray, requested: list[float], fall_time: float | None) -> str | None:
    """Why the window [w0, w1] has no metric in a run recorded at ``t`` (None when it has one)."""
    w0, w1 = requested
    win = f"[{_g(w0)}, {_g(w1)}] s"
    end = float(t[-1]) if len(t) else None
    if end is None:
        return f"the run recorded no sample (window {win})"
    if w0 < end - 1e-12 and w1 > float(t[0]) + 1e-12:
        return None
    if fall_time is not None and fall_time <= w0 + 1e-12:
        return f"the robot fell at t = {_g(fall_time)} s, before the window {win}"
    if w0 >= end - 1e-12:
        return f"the window {win} starts {'at' if abs(w0 - end) <= 1e-12 else 'after'} the stop (t = {_g(end)} s)"
    return f"the window {win} ends before the run starts (t = {_g(float(t[0]))} s)"


def _samples(result, sc):
    """(t, in_win, keep, (w0, w1)): the metrics' window clipped to the run (a shorter --stop, a stop
    on a fall), and keep = the window without ``exclude_after_impact`` after each impact."""
    t = np.asarray(result.time, dtype=float)
    w0, w1 = (float(w) for w in sc.metrics["window"])
    if len(t):
        w0, w1 = max(w0, float(t[0])), min(w1, float(t[-1]))
    excl = float(sc.metrics["exclude_after_impact"])
    in_win = (t >= w0 - 1e-12) & (t <= w1 + 1e-12)
    keep = in_win.copy()
    for ti in impact_times(result):
        keep &= ~((t >= ti) & (t < ti + excl))
    return t, in_win, keep, (w0, w1)


def _disturbance(cols, n: int):
    """(d, q) per row, (N, n) each: d = d_ext + d_model (the plant's model error), q the coordinates."""
    col = lambda name, j: np.asarray(cols[f"{name}[{j}]"], dtype=float)  # noqa: E731
    d = np.stack([col("plant.d_ext", j) + col("plant.d_model", j) for j in range(1, n + 1)], axis=1)
    return d, np.stack([col("plant.q", j) for j in range(1, n + 1)], axis=1)


def _controlled(scenario):
    model = scenario.robot_model()
    return model, [int(c) for c in model.controlled]


def summarize(result, scenario=None) -> dict:
    sc = scenario if scenario is not None else result.scenario
    model, ctrl = _controlled(sc)
    n, m = model.n, model.m
    S = np.asarray(model.S, dtype=float)
    cols = result.columns
    requested = [float(w) for w in sc.metrics["window"]]
    excl = float(sc.metrics["exclude_after_impact"])
    t, in_win, keep, (w0, w1) = _samples(result, sc)
    impacts = impact_times(result)
    fall_time, fall_reason = _fall(result, t)
    no_metric = _no_metric(t, requested, fall_time)
    if no_metric:   # no sample of the window in the run: every metric NaN (null in summary.json)
        in_win = np.zeros_like(in_win)
        keep = np.zeros_like(keep)
        w0, w1 = requested

    def q(name, i):
        return np.asarray(cols[f"{name}[{i}]"], dtype=float)

    out: dict = {"window": [w0, w1], "exclude_after_impact": excl, "steps": int(result.steps)}
    if [w0, w1] != requested:
        out["window_requested"] = requested  # the scenario's; "window" is what the run covers
    out["window_empty"] = not bool(np.any(in_win))
    out["no_metric"] = no_metric
    out["rmse"] = {str(i + 1): _rms((q("plant.q", c + 1) - q("gait.q_d", i + 1))[in_win])
                   for i, c in enumerate(ctrl)}
    out["impacts"] = impacts
    out["n_impacts"] = len(impacts)
    out["fallen"] = fall_time is not None
    if fall_time is not None:
        out["fall_time"] = fall_time
        out["fall_reason"] = fall_reason
        out["fall"] = fall_text(out)
    d, qs = _disturbance(cols, n)
    Sd = d @ S.T
    out["disturbance_rms"] = {str(i + 1): _rms(Sd[keep, i]) for i in range(m)}
    if "estimator.d_hat[1]" in cols:
        target = estimator_target(model, qs, d)
        dh = np.stack([q("estimator.d_hat", i + 1) for i in range(m)], axis=1)
        out["target_rms"] = {str(i + 1): _rms(target[keep, i]) for i in range(m)}
        out["estimator_error_rms"] = {str(i + 1): _rms((target - dh)[keep, i]) for i in range(m)}
        out["estimator_error_rms_Sd"] = {str(i + 1): _rms((Sd - dh)[keep, i]) for i in range(m)}
        windows = [(dd.joint, dd.t_start, dd.t_end, dd.amplitude) for dd in sc.disturbances if dd.amplitude != 0.0]
        out["reconstruction_time"] = reconstruction_times(t, target - dh, keep, windows)
    else:
        out["estimator_error_rms"] = out["estimator_error_rms_Sd"] = out["target_rms"] = None
        out["reconstruction_time"] = None
    inside = np.zeros_like(keep)
    for a, b in sc.disturbance_windows():
        inside |= (t >= a) & (t < b)
    ve = np.stack([q("plant.qdot", c + 1) - q("gait.qdot_d", i + 1) for i, c in enumerate(ctrl)], axis=1)
    out["velocity_error_rms_in_windows"] = {str(i + 1): _rms(ve[keep & inside, i]) for i in range(m)}
    out["velocity_error_rms_outside"] = {str(i + 1): _rms(ve[keep & ~inside, i]) for i in range(m)}
    tau = np.stack([q("fsmc.tau", i + 1) for i in range(m)], axis=1)
    out["peak_tau"] = {str(i + 1): float(np.max(np.abs(tau[in_win, i]))) if np.any(in_win) else math.nan
                       for i in range(m)}
    every = int(sc.cosim.get("record_every", 1))
    out["chattering"] = chattering_index(t, tau, keep, in_win) if every == 1 else None
    finite = all(np.all(np.isfinite(np.asarray(v, dtype=float))) for v in cols.values())
    out["finite"] = bool(finite)
    return out


__all__ = ["summarize", "fall_text", "impact_times", "chattering_index", "HF_CUTOFF", "estimator_target",
           "reconstruction_times", "lag_floor", "estimator_rate"]
