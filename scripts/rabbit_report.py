#!/usr/bin/env python3
"""RABBIT closed-loop report: run the rabbit_* scenarios through the reference loop and tabulate.

For each case (and its variants): RMSE of joints 1 and 4 (rad, over the scenario's metrics window)
beside the paper's robustness figures (adaptive 0.0106 / 0.0139, fractional 0.0461 / 0.0395),
estimator error RMS (N m, all channels), peak |tau| (N m), number of steps, step times (s), worst
friction ratio |impulse_t| / impulse_n over the impacts (with the smallest normal impulse and the
plant's friction_violation flag), and whether the robot fell.

Two estimator errors are printed. ``est.err`` is metrics.summarize's estimator_error_rms (RMS over the
channels of S d - d_hat, d = d_ext + kappa grad_q H). ``est.err loop`` compares d_hat with the
disturbance the sliding dynamics actually see on a robot with unactuated coordinates u (RABBIT's torso):
with the FSMC's implicit uncontrolled acceleration, e_v' + D^(1-sigma) f = -Ks3 s - Ks4 sig(s)^mu
+ P d - d_hat with P = S - S M[:,u] (M^-1)[u,:] (P = S when every coordinate is controlled).

    python3 scripts/rabbit_report.py                      # every case, Markdown table on stdout
    python3 scripts/rabbit_report.py --cases rabbit_adaptive --json report.json
    python3 scripts/rabbit_report.py --jobs 2             # cases in parallel processes
    python3 scripts/rabbit_report.py --breakdown          # + where the torque peaks come from

``--breakdown`` replays the FSMC (a fresh core from the scenario, ``record_terms = True``) on the
recorded inputs, checks that it reproduces the recorded tau, and prints, for the sample of peak |tau|
and for the peak more than 50 ms after an impact, the torque contribution of every term of the law;
plus the fraction of samples at which sign(e_v) flips (chattering of the K_s2 sign term).
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor

import numpy as np

CASES = ("rabbit_no_disturbance", "rabbit_adaptive", "rabbit_no_estimate", "rabbit_fractional",
         "rabbit_robustness_adaptive", "rabbit_robustness_fractional")
PAPER = {"rabbit_robustness_adaptive": (0.0106, 0.0139), "rabbit_robustness_fractional": (0.0461, 0.0395)}


def _peak(v) -> float:
    vals = list(v.values()) if isinstance(v, dict) else np.atleast_1d(v)
    vals = [float(x) for x in vals if x is not None]
    return max(vals) if vals else float("nan")


def _cols(c, name, k):
    return np.stack([np.asarray(c[f"{name}[{i}]"], dtype=float) for i in range(1, k + 1)], axis=1)


def loop_disturbance(res, model) -> np.ndarray:
    """P d per row, P = S - S M[:,u] (M^-1)[u,:]: the disturbance in the FSMC's sliding dynamics."""
    c = res.columns
    n = model.n
    S = np.asarray(model.S, dtype=float)
    u = [i for i in range(n) if i not in set(int(x) for x in model.controlled)]
    q = _cols(c, "plant.q", n)
    d = _cols(c, "plant.d_ext", n) + _cols(c, "plant.d_model", n)
    if not u:
        return d @ S.T
    out = np.empty((len(q), S.shape[0]))
    for k in range(len(q)):
        Mq = model.M(q[k])
        out[k] = S @ d[k] - S @ Mq[:, u] @ np.linalg.solve(Mq, d[k])[u]
    return out


def run_case(name: str, variant: str | None = None, breakdown: bool = False) -> dict:
    from fobiped_fmu.loop.reference import run_reference
    from fobiped_fmu.blocks.robots import get_robot
    from fobiped_fmu.scenario.file import load_scenario

    sc = load_scenario(name)
    if variant is not None:
        sc = sc.variant(variant)
    res = run_reference(sc)
    col = res.columns
    summ = res.summary
    lt = np.asarray(col["plant.last_impact_time"], dtype=float)
    idx = np.nonzero(np.diff(lt) != 0.0)[0] + 1
    impacts = lt[idx]
    fn = np.asarray(col["plant.impulse_n"], dtype=float)[idx]
    ft = np.asarray(col["plant.impulse_t"], dtype=float)[idx]
    ratio = np.abs(ft) / np.where(fn > 0, fn, np.nan)
    steps = np.diff(np.concatenate([[sc.start], impacts]))
    est = summ.get("estimator_error_rms")
    est_all = est_loop = None
    if est is not None:
        vals = np.array(list(est.values()) if isinstance(est, dict) else np.atleast_1d(est), dtype=float)
        est_all = float(np.sqrt(np.mean(vals ** 2)))
        # same samples as metrics.summarize: window, 'exclude_after_impact' s after each impact dropped
        model = get_robot(sc.robot, **sc.robot_params())
        t = np.asarray(res.time, dtype=float)
        w0, w1 = sc.metrics["window"]
        excl = float(sc.metrics["exclude_after_impact"])
        keep = (t >= w0 - 1e-12) & (t <= w1 + 1e-12)
        for ti in impacts:
            keep &= ~((t >= ti) & (t < ti + excl))
        err = loop_disturbance(res, model) - _cols(col, "estimator.d_hat", model.m)
        est_loop = float(np.sqrt(np.mean(err[keep] ** 2)))
    rmse = summ["rmse"]
    row = {
        "case": name + (f"[{variant}]" if variant else ""),
        "rmse_1": float(rmse["1"]), "rmse_4": float(rmse["4"]),
        "paper_1": PAPER.get(name, (None, None))[0], "paper_4": PAPER.get(name, (None, None))[1],
        "estimator_error_rms": est_all, "estimator_error_rms_channels": est,
        "estimator_error_loop_rms": est_loop,
        "peak_tau": _peak(summ["peak_tau"]), "peak_tau_channels": summ["peak_tau"], "steps": int(len(impacts)),
        "step_time_mean": float(steps.mean()) if len(steps) else None,
        "step_time_min": float(steps.min()) if len(steps) else None,
        "step_time_max": float(steps.max()) if len(steps) else None,
        "step_times": steps.tolist(),
        "worst_friction_ratio": float(np.nanmax(ratio)) if len(ratio) else None,
        "min_impulse_n": float(fn.min()) if len(fn) else None,
        "friction_violation": bool(np.any(np.asarray(col["plant.friction_violation"], dtype=bool))),
        "fallen": bool(summ.get("fallen", False)), "fall_reason": summ.get("fall_reason", ""),
        "t_end": float(res.time[-1]), "t_stop": float(sc.stop),
        "wall_time_s": float(summ.get("wall_time_s", float("nan"))),
    }
    if breakdown:
        row["breakdown"] = torque_breakdown(sc, res)
    return row


def torque_breakdown(sc, res) -> dict:
    """Replay the FSMC on the recorded inputs with record_terms and decompose the torque peaks."""
    from fobiped_fmu.loop.reference import build_blocks
    c, t = res.columns, np.asarray(res.time, dtype=float)
    if int(sc.cosim.get("record_every", 1)) != 1:
        raise SystemExit("--breakdown needs record_every = 1")
    fs = build_blocks(sc)["fsmc"]
    fs.record_terms = True
    n, m = fs.n, fs.m
    q, p, qr = _cols(c, "plant.q", n), _cols(c, "plant.p", n), _cols(c, "fopid.qdot_r", m)
    dh = _cols(c, "estimator.d_hat", m) if "estimator.d_hat[1]" in c else np.zeros((len(t), m))
    ic = np.asarray(c["plant.impact_count"])
    tau = _cols(c, "fsmc.tau", m)
    names, terms, replay_err = None, [], 0.0
    for k in range(len(t)):
        o = fs.step(float(t[k]), sc.step, {"q": q[k], "p": p[k], "qdot_r": qr[k], "d_hat": dh[k],
                                            "impact_count": int(ic[k])})
        replay_err = max(replay_err, float(np.max(np.abs(o["tau"] - tau[k]))))
        names = names or list(fs.terms)
        terms.append(np.stack([fs.terms[nm] for nm in names]))
    T = np.array(terms)                                   # rows, terms, channels
    since = t - np.asarray(c["plant.last_impact_time"], dtype=float)
    w0, w1 = sc.metrics["window"]
    win = (t >= w0 - 1e-12) & (t <= w1 + 1e-12)

    def at(mask):
        a = np.abs(tau) * mask[:, None]
        k, j = np.unravel_index(int(np.argmax(a)), a.shape)
        return {"t": float(t[k]), "ms_after_impact": float(since[k] * 1e3), "channel": int(j + 1),
                "tau": float(tau[k, j]), "terms": {nm: float(T[k, i, j]) for i, nm in enumerate(names)}}

    ev = _cols(c, "fsmc.e_v", m)
    flips = np.mean(np.sign(ev[1:]) != np.sign(ev[:-1]), axis=0)
    near = since <= 0.02
    return {"replay_max_abs_error": replay_err, "peak": at(win), "peak_after_50ms": at(win & (since > 0.05)),
            "term_max_near_impact": {nm: float(np.abs(T[win & near, i]).max()) for i, nm in enumerate(names)},
            "term_max_after_50ms": {nm: float(np.abs(T[win & (since > 0.05), i]).max())
                                    for i, nm in enumerate(names)},
            "sign_flip_fraction": flips.tolist()}


def _fmt(v, spec):
    return "-" if v is None else format(v, spec)


def table(rows: list[dict]) -> str:
    head = ("| case | RMSE q1 (rad) | RMSE q4 (rad) | paper q1 / q4 | est. err RMS (N m) | est. err loop (N m) "
            "| peak \|τ\| (N m) | steps | step time mean [min, max] (s) | worst \|J_t\|/J_n | min J_n (N s) "
            "| end |")
    lines = [head, "|" + "---|" * 12]
    for r in rows:
        paper = "-" if r["paper_1"] is None else f"{r['paper_1']:.4f} / {r['paper_4']:.4f}"
        ts = (f"{_fmt(r['step_time_mean'], '.3f')} [{_fmt(r['step_time_min'], '.3f')}, "
              f"{_fmt(r['step_time_max'], '.3f')}]")
        end = (f"FELL at {r['t_end']:.3f} s ({r['fall_reason']})" if r["fallen"]
               else f"{r['t_end']:.1f} s, no fall")
        if r["friction_violation"]:
            end += ", FRICTION VIOLATION"
        lines.append(f"| {r['case']} | {r['rmse_1']:.2e} | {r['rmse_4']:.2e} | {paper} "
                     f"| {_fmt(r['estimator_error_rms'], '.2f')} | {_fmt(r['estimator_error_loop_rms'], '.2f')} "
                     f"| {r['peak_tau']:.1f} | {r['steps']} | {ts} | {_fmt(r['worst_friction_ratio'], '.3f')} "
                     f"| {_fmt(r['min_impulse_n'], '.2f')} | {end} |")
    return "\n".join(lines)


def breakdown_text(rows: list[dict]) -> str:
    out = []
    for r in rows:
        b = r.get("breakdown")
        if not b:
            continue
        out.append(f"\n### {r['case']}  (replay max |tau - recorded| = {b['replay_max_abs_error']:.1e} N m)")
        for key, label in (("peak", "peak |tau|"), ("peak_after_50ms", "peak |tau| > 50 ms after an impact")):
            pk = b[key]
            parts = ", ".join(f"{nm} {v:+.1f}" for nm, v in pk["terms"].items())
            out.append(f"- {label}: {pk['tau']:+.1f} N m, joint {pk['channel']}, t = {pk['t']:.3f} s, "
                       f"{pk['ms_after_impact']:.2f} ms after the impact: {parts}")
        out.append("- max |term| within 20 ms of an impact: "
                   + ", ".join(f"{nm} {v:.1f}" for nm, v in b["term_max_near_impact"].items()))
        out.append("- max |term| more than 50 ms after an impact: "
                   + ", ".join(f"{nm} {v:.1f}" for nm, v in b["term_max_after_50ms"].items()))
        out.append("- fraction of samples where sign(e_v) flips: "
                   + " / ".join(f"{v:.2f}" for v in b["sign_flip_fraction"]))
    return "\n".join(out)


def verdict(rows: list[dict]) -> str:
    by = {r["case"]: r for r in rows}
    a, f = by.get("rabbit_robustness_adaptive"), by.get("rabbit_robustness_fractional")
    if not (a and f):
        return "adaptive vs fractional: robustness cases not run"
    if a["fallen"] or f["fallen"]:
        return "adaptive vs fractional: not comparable (a robustness run fell)"
    holds = a["rmse_1"] < f["rmse_1"] and a["rmse_4"] < f["rmse_4"]
    return (f"adaptive < fractional (RMSE joints 1 and 4, robustness cases): {'holds' if holds else 'does NOT hold'} "
            f"(joint 1: {a['rmse_1']:.2e} vs {f['rmse_1']:.2e}; joint 4: {a['rmse_4']:.2e} vs {f['rmse_4']:.2e} rad)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="*", default=list(CASES))
    ap.add_argument("--no-variants", action="store_true", help="skip the scenarios' [[variants]]")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--json", default="", help="write the rows to this JSON file")
    ap.add_argument("--breakdown", action="store_true", help="decompose the torque peaks (FSMC replay)")
    args = ap.parse_args(argv)
    from fobiped_fmu.scenario.file import load_scenario
    jobs = []
    for name in args.cases:
        jobs.append((name, None, args.breakdown))
        if not args.no_variants:
            jobs += [(name, v.name, args.breakdown) for v in load_scenario(name).variants]
    if args.jobs > 1:
        with ProcessPoolExecutor(args.jobs) as ex:
            rows = list(ex.map(run_case, *zip(*jobs)))
    else:
        rows = [run_case(*j) for j in jobs]
    print(table(rows))
    print()
    print(verdict(rows))
    if args.breakdown:
        print(breakdown_text(rows))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(rows, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
