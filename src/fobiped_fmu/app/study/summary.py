"""A study's ``DIR/summary.md``: status counts, the plotted means as tables, and for each line plot
the largest x up to which every run of a curve stayed ``ok`` (:func:`holds_up_to`).
"""

from __future__ import annotations

from pathlib import Path

from fobiped_fmu.app.study.format import Study
from fobiped_fmu.app.study.table import SweepTable, is_number, levels, mean_by


def holds_up_to(rows: list[dict], x: str, by: str | None) -> dict:
    """{level of by: the largest x such that every run at that x and at every smaller x was ok
    (None: it failed already at the smallest x)}."""
    out = {}
    for g in (levels(rows, by) if by else [None]):
        sub = [r for r in rows if by is None or r.get(by) == g]
        best = None
        for xv in levels(sub, x):
            if all(r.get("status") == "ok" for r in sub if r.get(x) == xv):
                best = xv
            else:
                break
        out[g] = best
    return out


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def write_summary(st: Study, table: SweepTable, out: Path) -> Path:
    """DIR/summary.md: status counts, the plotted means, and the 'holds up to' table of line plots."""
    rows = table.rows
    c = table.counts()
    wall = [r.get("wall_time_s") for r in rows if is_number(r.get("wall_time_s"))]
    lines = [f"# Study {st.name}", ""]
    if st.description:
        lines += [" ".join(st.description.split()), ""]
    lines += [f"{len(rows)} runs: " + ", ".join(f"{k} {v}" for k, v in c.items() if v) +
              (f"; run time in the workers {sum(wall):.1f} s in all, {max(wall):.1f} s the longest" if wall else ""),
              "", f"Table: `{table.csv.name if table.csv else 'sweep.csv'}`. Metrics are means over the runs "
              "that finished ok (fall rates over the runs that finished ok or fell).", ""]
    bad = [r for r in rows if r.get("status") not in ("ok", "fallen")]
    shown: set = set()
    for p in st.plots:
        kind, by = p["kind"], p.get("by")
        if kind in ("line", "heatmap", "bar"):
            y = p.get("value") or p["y"]
            lines.append(f"## {y} by {', '.join(k for k in (p.get('x'), p.get('y') if kind == 'heatmap' else None, by) if k)}")
            lines.append("")
            if kind == "bar":
                mean = mean_by(rows, [by], y)
                lines += [f"| {by} | {y} |", "|---|---|"] + [f"| {g} | {_fmt(mean.get((g,)))} |"
                                                           for g in levels(rows, by)]
            elif kind == "line":
                groups = levels(rows, by) if by else [None]
                xs = levels(rows, p["x"])
                means = {g: mean_by([r for r in rows if by is None or r.get(by) == g], [p["x"]], y) for g in groups}
                lines += [f"| {p['x']} | " + " | ".join(f"{by} = {g}" if by else y for g in groups) + " |",
                          "|---" * (len(groups) + 1) + "|"]
                lines += [f"| {_fmt(x)} | " + " | ".join(_fmt(means[g].get((x,))) for g in groups) + " |" for x in xs]
                if all(is_number(x) for x in xs) and (p["x"], by) not in shown:
                    shown.add((p["x"], by))
                    hu = holds_up_to(rows, p["x"], by)
                    lines += ["", f"Every run ok (over all the other axes) up to {p['x']} =", ""]
                    lines += [f"- {by + ' = ' + str(g) if by else 'all'}: {_fmt(v)}" for g, v in hu.items()]
            else:
                groups = levels(rows, by) if by else [None]
                xs, ys = levels(rows, p["x"]), levels(rows, p["y"])
                for g in groups:
                    sub = [r for r in rows if by is None or r.get(by) == g]
                    mean = mean_by(sub, [p["x"], p["y"]], p["value"])
                    lines += [f"{by} = {g}:" if by else "", "",
                              f"| {p['y']} \\ {p['x']} | " + " | ".join(_fmt(x) for x in xs) + " |",
                              "|---" * (len(xs) + 1) + "|"]
                    lines += [f"| {_fmt(yv)} | " + " | ".join(_fmt(mean.get((xv, yv))) for xv in xs) + " |"
                              for yv in ys]
                    lines.append("")
            lines.append("")
    if bad:
        lines += ["## Runs that failed", "", "| run | status | error |", "|---|---|---|"]
        lines += [f"| {r['run']} | {r.get('status')} | {str(r.get('error') or '')[:160]} |" for r in bad[:50]]
        if len(bad) > 50:
            lines.append(f"| ... | {len(bad) - 50} more | |")
        lines.append("")
    if table.plots:
        lines += ["## Figures", ""] + [f"![{p.stem}]({p.name})" for p in table.plots] + [""]
    path = out / "summary.md"
    path.write_text("\n".join(lines))
    return path
