"""A study's ``[[plot]]`` figures as PNGs (matplotlib, Agg): ``DIR/<kind>_<y>_vs_<x>[_by_<by>].png``.

Plotted values are means over the runs that finished ``ok`` (over every other axis); ``fallen`` is
the fall rate over the runs that finished ``ok`` or ``fallen``, ``failed`` the share of runs whose
status is not ``ok``.
"""

from __future__ import annotations

from pathlib import Path

from fobiped_fmu.errors import StudyError

from fobiped_fmu.app.study.format import Study
from fobiped_fmu.app.study.table import SweepTable, is_number, levels, mean_by, plotted_value


def _label(col: str) -> str:
    units = {"rmse": "rad", "est_err": "N m", "peak_tau": "N m", "chat_rms_dtau": "N m/sample", "wall_time_s": "s",
             "sim_time_s": "s", "stop_time": "s", "settling_time": "s", "plant.kappa": "-",
             "disturbance_scale": "x", "disturbance_phase": "rad"}
    for k, u in units.items():
        if col == k or col.startswith(k + "_"):
            return f"{col} [{u}]"
    if col in ("fallen", "failed"):
        return f"{col} (fraction of runs)"
    return col


def _plot_name(p: dict) -> str:
    y = p.get("value") or p.get("y")
    x = p.get("x") or p.get("by")
    safe = lambda s: "".join(ch if ch.isalnum() else "_" for ch in str(s))  # noqa: E731
    return f"{p['kind']}_{safe(y)}_vs_{safe(x)}" + (f"_by_{safe(p['by'])}" if p.get("by") and p.get("x") else "")


def draw_plots(st: Study, table: SweepTable, out: Path) -> list[Path]:
    """The study's [[plot]] figures as PNGs in out (matplotlib, Agg)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    rows = table.rows
    paths = []
    for p in st.plots:
        kind, by = p["kind"], p.get("by")
        for c in (p.get("x"), p.get("y"), p.get("value"), by):
            if c and c not in table.columns and c != "failed":
                raise StudyError(f"plot {p}: no column {c!r} in the table (columns: {', '.join(table.columns)})")
        groups = levels(rows, by) if by else [None]
        title = p.get("title") or f"{st.name}"
        if kind == "heatmap":
            fig, axs = plt.subplots(1, len(groups), figsize=(4.2 * len(groups) + 0.8, 3.8), squeeze=False)
            xs, ys = levels(rows, p["x"]), levels(rows, p["y"])
            vmin, vmax = (0.0, 1.0) if p["value"] in ("fallen", "failed") else (None, None)
            im = None
            for ax, g in zip(axs[0], groups):
                sub = [r for r in rows if by is None or r.get(by) == g]
                mean = mean_by(sub, [p["x"], p["y"]], p["value"])
                z = np.full((len(ys), len(xs)), np.nan)
                for (xv, yv), v in mean.items():
                    z[ys.index(yv), xs.index(xv)] = v
                im = ax.imshow(z, origin="lower", aspect="auto", cmap="RdYlGn_r" if vmin == 0.0 else "viridis",
                               vmin=vmin, vmax=vmax)
                ax.set_xticks(range(len(xs)), [f"{v:g}" if is_number(v) else str(v) for v in xs], fontsize=7)
                ax.set_yticks(range(len(ys)), [f"{v:g}" if is_number(v) else str(v) for v in ys], fontsize=7)
                ax.set_xlabel(_label(p["x"]))
                if ax is axs[0][0]:
                    ax.set_ylabel(_label(p["y"]))
                ax.set_title(f"{by} = {g}" if by else _label(p["value"]), fontsize=9)
            fig.colorbar(im, ax=list(axs[0]), label=_label(p["value"]))
            fig.suptitle(title, fontsize=10)
        else:
            fig, ax = plt.subplots(figsize=(6.4, 4.2))
            if kind == "line":
                for g in groups:
                    sub = [r for r in rows if by is None or r.get(by) == g]
                    mean = mean_by(sub, [p["x"]], p["y"])
                    xs = [x for x in levels(sub, p["x"]) if (x,) in mean]
                    ax.plot(xs, [mean[(x,)] for x in xs], "o-", label=f"{by} = {g}" if by else None)
                if p.get("logy"):
                    ax.set_yscale("log")
                ax.set_xlabel(_label(p["x"]))
                ax.set_ylabel(_label(p["y"]) + " (mean over the other axes, runs ok)")
            elif kind == "bar":
                mean = mean_by(rows, [by], p["y"])
                ax.bar([str(g) for g in groups], [mean.get((g,), np.nan) for g in groups])
                ax.set_xlabel(by)
                ax.set_ylabel(_label(p["y"]))
            else:  # scatter
                for g in groups:
                    sub = [r for r in rows if (by is None or r.get(by) == g)]
                    pts = [(plotted_value(r, p["x"], table.params), plotted_value(r, p["y"], table.params))
                           for r in sub]
                    pts = [(a, b) for a, b in pts if is_number(a) and is_number(b)]
                    if pts:
                        ax.scatter(*zip(*pts), s=14, label=f"{by} = {g}" if by else None)
                ax.set_xlabel(_label(p["x"]))
                ax.set_ylabel(_label(p["y"]))
            if by and kind != "bar":
                ax.legend(fontsize=8)
            ax.grid(alpha=0.3)
            ax.set_title(title, fontsize=10)
        path = out / f"{_plot_name(p)}.png"
        fig.savefig(path, dpi=110, bbox_inches="tight")
        plt.close(fig)
        paths.append(path)
    return paths
