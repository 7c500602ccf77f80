"""Markdown comparison tables with the paper (Farid & Ruggiero, §4; docs/equations.md §6) from fresh runs.

    from fobiped_fmu.app.report import build_report
    text = build_report(quick=True)          # Markdown

Cases: the two-link walker (fractional estimator, no estimate, adaptive) and RABBIT (adaptive,
fractional, no estimate, and the robustness runs with both disturbances x1.5). Each row comes from
:func:`fobiped_fmu.app.api.run` (co-simulation with the scenario's algorithm, or the reference loop)
and the figures of :func:`fobiped_fmu.results.metrics.summarize`: RMSE of q_c - q_c,d per controlled joint
over the metrics window, RMS of the estimator error S d - d_hat, peak |tau|. The paper gives numbers
only for the RABBIT robustness runs (RMSE of joints 1 and 4 over [0.5, 10] s); they are printed
beside ours there, "-" elsewhere.

``quick``: every run stops at ``QUICK_STOP`` s (window [0.5, QUICK_STOP]); the figures are then
not comparable with the paper's 10 s window and the table says so.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

#: the paper's figures: scenario -> {summary key: {channel: value}}
PAPER = {
    "rabbit_robustness_adaptive": {"rmse": {"1": 0.0106, "4": 0.0139}},
    "rabbit_robustness_fractional": {"rmse": {"1": 0.0461, "4": 0.0395}},
}

QUICK_STOP = 2.0


@dataclass(frozen=True)
class Case:
    scenario: str
    label: str
    variant: str | None = None


@dataclass(frozen=True)
class Table:
    title: str
    robot: str
    cases: tuple = field(default_factory=tuple)


TABLES = (
    Table("Two-link walker (kappa = +0.1, d1 = 25 cos 2t on [2, 4) s, d2 = 25 sin 2.5t on [5, 7) s)", "two_link",
          (Case("two_link_fractional", "fractional estimator"),
           Case("two_link_no_estimate", "no estimate (tau_eq)"),
           Case("two_link_adaptive", "adaptive estimator"),
           Case("two_link_fractional", "fractional, printed law", "printed_law"))),
    Table("RABBIT (kappa = +0.1, d1 = 30 cos 1.5t on [2, 5) s, d4 = 25 sin 1.5t on [6, 9) s)", "rabbit",
          (Case("rabbit_adaptive", "adaptive estimator"),
           Case("rabbit_fractional", "fractional estimator"),
           Case("rabbit_no_estimate", "no estimate (tau_eq)"),
           Case("rabbit_robustness_adaptive", "adaptive, disturbances x1.5"),
           Case("rabbit_robustness_fractional", "fractional, disturbances x1.5"),
           Case("rabbit_robustness_adaptive", "adaptive, x1.5, printed law", "printed_law"),
           Case("rabbit_robustness_fractional", "fractional, x1.5, printed law", "printed_law"))),
)


def _fmt(x, digits: int = 4) -> str:
    if x is None:
        return "-"
    try:
        x = float(x)
    except (TypeError, ValueError):
        return str(x)
    if not math.isfinite(x):
        return "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")
    if x == 0.0:
        return "0"
    if abs(x) >= 1e4 or abs(x) < 1e-3:
        return f"{x:.{digits - 1}e}"
    return f"{x:.{digits}g}" if abs(x) >= 1 else f"{x:.{digits}f}"


def _channels(summary: dict) -> list[str]:
    return list(summary.get("rmse", {}))


def _chatter(summary: dict, key: str, chans: list[str]) -> str:
    ch = summary.get("chattering")
    return "-" if not ch else ", ".join(_fmt(ch[key].get(c), 2) for c in chans)


def table_rows(results: list[tuple[Case, dict]]) -> list[str]:
    """Markdown table (header + rows) for one robot from (case, summary) pairs."""
    if not results:
        return []
    chans = _channels(results[0][1])
    head = (["case", "scenario"] + [f"RMSE q{c} [rad]" for c in chans]
            + [f"paper RMSE q{c}" for c in chans if any(c in PAPER.get(cs.scenario, {}).get("rmse", {})
                                                        for cs, _ in results)]
            + ["estimator error vs P d [N m]", "vs S d [N m]", "reconstruction [s]"]
            + [f"peak abs(tau{c}) [N m]" for c in chans]
            + ["chattering [N m/sample]", "power > 50 Hz", "impacts", "fallen"])
    paper_chans = [c for c in chans if any(c in PAPER.get(cs.scenario, {}).get("rmse", {}) for cs, _ in results)]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    for case, s in results:
        rmse = s.get("rmse", {})
        paper = PAPER.get(case.scenario, {}).get("rmse", {}) if case.variant is None else {}
        est = s.get("estimator_error_rms")
        est_txt = "-" if not est else ", ".join(_fmt(est[c]) for c in chans if c in est)
        est_sd = s.get("estimator_error_rms_Sd")
        sd_txt = "-" if not est_sd else ", ".join(_fmt(est_sd[c]) for c in chans if c in est_sd)
        rec = s.get("reconstruction_time")
        rec_txt = "-" if not rec else ", ".join("never" if r["time"] is None else _fmt(r["time"], 3) for r in rec)
        label = case.label + (f" (no metric: {s['no_metric']})" if s.get("no_metric") else "")
        row = ([label, f"`{case.scenario}`" + (f" ({case.variant})" if case.variant else "")] + [_fmt(rmse.get(c)) for c in chans]
               + [_fmt(paper.get(c)) for c in paper_chans] + [est_txt, sd_txt, rec_txt]
               + [_fmt(s.get("peak_tau", {}).get(c), 3) for c in chans]
               + [_chatter(s, "rms_dtau", chans), _chatter(s, "hf_fraction", chans)]
               + [str(s.get("n_impacts", len(s.get("impacts", [])))),
                  ("yes" + (f" (t = {_fmt(s['stop_time'], 3)} s)" if s.get("stop_time") is not None else ""))
                  if s.get("fallen") else "no"])
        if s.get("no_metric"):   # no sample in the window (results.metrics): no figures, not "nan"
            row[2:-2] = ["-"] * (len(row) - 4)
        lines.append("| " + " | ".join(row) + " |")
    return lines


def build_report(quick: bool = False, reference: bool = False, fmu_dir=None, progress: bool = False,
                 echo=None, tables=TABLES, algorithm: str | None = None) -> str:
    """Run every case and return the Markdown report (see the module docstring); ``algorithm``
    overrides the scenarios' (e.g. "jacobi", the stepping of every other engine)."""
    from fobiped_fmu.algorithm import as_algorithm
    from fobiped_fmu.app.api import run
    from fobiped_fmu.errors import ScenarioError

    algorithm = as_algorithm(algorithm, ScenarioError) if algorithm else None   # before the first run
    overrides = {"time.stop": QUICK_STOP, "metrics.window": [0.5, QUICK_STOP]} if quick else None
    out = ["# fobiped_fmu: comparison with the paper", ""]
    how = "reference loop (monolithic)" if reference else "co-simulation of the FMUs (fmpy master)"
    if algorithm:
        how += f", algorithm {algorithm}"
    out.append(f"Fresh runs: {how}; h = 1 ms; RMSE of q_c - q_c,d over the scenario's metrics window; "
               "estimator error: RMS of P d - d_hat per channel (P d: the disturbance in the sliding dynamics, "
               "= S d on the two-link walker; docs/equations.md §4a) and of S d - d_hat, excluding 0.05 s after "
               "each impact; reconstruction: per disturbance window, the time until |P d - d_hat| stays below 10 % "
               "of the amplitude; "
               "peak torque over the window; chattering: RMS of tau_k - tau_(k-1) per joint over the window "
               "without 0.05 s after each impact, and the share of tau's power above 50 Hz.")
    if quick:
        out.append("")
        out.append(f"**Quick report**: runs stop at {QUICK_STOP} s (window [0.5, {QUICK_STOP}] s); "
                   "not comparable with the paper's [0.5, 10] s figures.")
    out.append("")
    t_all = time.perf_counter()
    for tab in tables:
        results = []
        for case in tab.cases:
            t0 = time.perf_counter()
            res = run(case.scenario, overrides=overrides, reference=reference, fmu_dir=fmu_dir, progress=progress,
                      algorithm=algorithm, variant=case.variant)
            if echo is not None:
                echo(f"{case.scenario}: {time.perf_counter() - t0:.1f} s")
            results.append((case, res.summary))
        out.append(f"## {tab.title}")
        out.append("")
        out.extend(table_rows(results))
        out.append("")
    out.append("Paper figures (§4): RABBIT with both disturbances x1.5, RMSE of joints 1 and 4 over "
               "[0.5, 10] s: adaptive 0.0106 and 0.0139, fractional 0.0461 and 0.0395. The paper gives "
               "no numbers for the other cases. The RABBIT gait here is the optimised phase-based gait "
               "(docs/rabbit_gait.md), not the paper's 2 s kinematic step.")
    out.append("")
    out.append(f"_Total run time {time.perf_counter() - t_all:.0f} s._")
    return "\n".join(out) + "\n"


__all__ = ["build_report", "table_rows", "PAPER", "TABLES", "QUICK_STOP"]
