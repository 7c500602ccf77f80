"""PNG plots of a closed-loop run, mirroring the paper's figures (Farid & Ruggiero, §4).

Every function takes a result-like object with ``time`` (ndarray) and ``columns`` (dict keyed
``<instance>.<variable>``, the names the FMUs and the reference loop record) and writes one PNG.
Missing columns are skipped, so the same code serves the reference loop and every co-simulation.

Figures: joint angles desired vs measured, phase portraits q-qdot, position errors, torques,
lumped disturbance S*d vs its estimate d_hat (disturbance windows shaded), sliding variables, a
stick-figure strobe of the walk, and the walk animated (walk.gif, :func:`animate_walk`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _vector(columns: dict, base: str) -> list[np.ndarray]:
    """All elements ``base[1]``, ``base[2]``, ... present in ``columns``, in order."""
    out = []
    i = 1
    while f"{base}[{i}]" in columns:
        out.append(np.asarray(columns[f"{base}[{i}]"], dtype=float))
        i += 1
    return out


def _shade(ax, windows: Sequence[tuple[float, float]]):
    for a, b in windows:
        ax.axvspan(a, b, color="0.85", zorder=0, lw=0)


def _impact_lines(ax, impacts: Iterable[float]):
    for ti in impacts:
        ax.axvline(ti, color="0.6", ls=":", lw=0.6, zorder=0)


def _grid_of(plt, k: int, title: str, ylabel: str):
    fig, axes = plt.subplots(k, 1, figsize=(8, 1.9 * k + 0.8), sharex=True, squeeze=False)
    fig.suptitle(title)
    for i, ax in enumerate(axes[:, 0]):
        ax.set_ylabel(ylabel.format(i=i + 1))
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time [s]")
    return fig, axes[:, 0]


def plot_all(result, out_dir: str | Path, *, controlled: Sequence[int], selection=None,
             windows: Sequence[tuple[float, float]] = (), impacts: Sequence[float] = (),
             robot=None, title: str = "", animation: bool = True) -> list[Path]:
    """Write every figure for ``result`` into ``out_dir``; return the written paths.

    controlled: 0-based indices of the plant coordinates that the controllers track (their order
      is the order of gait.q_d[i]).
    selection: (m, n) matrix S mapping plant momenta coordinates to the controlled channels, used
      for the lumped disturbance S*(d_ext + d_model); default: rows of the identity at ``controlled``.
    windows: disturbance windows (t_start, t_end) to shade.
    robot: a RobotModel with ``points(q)``, for the stick-figure strobe (skipped when None).
    animation: also write the animated walk ``walk.gif`` (:func:`animate_walk`; needs ``robot``).
    """
    plt = _plt()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t = np.asarray(result.time, dtype=float)
    c = result.columns
    q = _vector(c, "plant.q")
    qdot = _vector(c, "plant.qdot")
    qd = _vector(c, "gait.q_d")
    qdd = _vector(c, "gait.qdot_d")
    written: list[Path] = []
    pre = f"{title}: " if title else ""

    def save(fig, name):
        path = out / name
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)

    m = len(controlled)
    if q and qd:
        fig, axes = _grid_of(plt, m, pre + "joint angles: desired (dashed) and measured", "q{i} [rad]")
        for i, j in enumerate(controlled):
            _shade(axes[i], windows)
            axes[i].plot(t, qd[i], "r--", lw=1.0, label="desired")
            axes[i].plot(t, q[j], "b", lw=0.9, label="measured")
        axes[0].legend(loc="upper right", fontsize=8)
        save(fig, "joint_angles.png")

        fig, axes = _grid_of(plt, m, pre + "position tracking error e = q - q_d", "e{i} [rad]")
        for i, j in enumerate(controlled):
            _shade(axes[i], windows)
            _impact_lines(axes[i], impacts)
            axes[i].plot(t, q[j] - qd[i], "k", lw=0.8)
        save(fig, "position_errors.png")

    if q and qdot:
        cols = min(m, 2)
        rows = int(np.ceil(m / cols))
        fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.6 * rows), squeeze=False)
        fig.suptitle(pre + "phase portraits (red: desired, blue: measured, *: t0)")
        for i, j in enumerate(controlled):
            ax = axes[i // cols, i % cols]
            if qd and qdd:
                ax.plot(qd[i], qdd[i], "r", lw=0.8)
            ax.plot(q[j], qdot[j], "b", lw=0.6)
            ax.plot(q[j][0], qdot[j][0], "k*", ms=9)
            ax.set_xlabel(f"q{j + 1} [rad]")
            ax.set_ylabel(f"q{j + 1}dot [rad/s]")
            ax.grid(alpha=0.3)
        for k in range(m, rows * cols):
            axes[k // cols, k % cols].axis("off")
        save(fig, "phase_portraits.png")

    tau = _vector(c, "fsmc.tau")
    if tau:
        fig, axes = _grid_of(plt, len(tau), pre + "control torques", "tau{i} [N m]")
        for i, v in enumerate(tau):
            _shade(axes[i], windows)
            axes[i].plot(t, v, "k", lw=0.7)
        save(fig, "torques.png")

    fopid_ref = _vector(c, "fopid.qdot_r")
    if fopid_ref and qdot:
        fig, axes = _grid_of(plt, m, pre + "joint velocities: reference qdot_r (red) and measured (blue)", "q{i}dot [rad/s]")
        for i, j in enumerate(controlled):
            _shade(axes[i], windows)
            axes[i].plot(t, fopid_ref[i], "r", lw=0.9)
            axes[i].plot(t, qdot[j], "b", lw=0.7)
        save(fig, "velocities.png")

    d_ext = _vector(c, "plant.d_ext")
    d_model = _vector(c, "plant.d_model")
    d_hat = _vector(c, "estimator.d_hat")
    if d_ext:
        n = len(d_ext)
        d = np.array(d_ext) + (np.array(d_model) if len(d_model) == n else 0.0)
        S = np.asarray(selection) if selection is not None else np.eye(n)[list(controlled)]
        sd = S @ d
        target = None
        if robot is not None and len(q) == n:   # the estimators' target P(q) d (docs/equations.md §4a)
            from fobiped_fmu.results.metrics import estimator_target
            target = estimator_target(robot, np.array(q).T, d.T).T
        what = "P d, the disturbance in the sliding dynamics (black), S d (grey)" if target is not None \
            else "lumped disturbance S d (black)"
        fig, axes = _grid_of(plt, sd.shape[0], pre + what + " and estimate d_hat (red)", "d{i} [N m]")
        for i in range(sd.shape[0]):
            _shade(axes[i], windows)
            if target is not None:
                axes[i].plot(t, sd[i], color="0.6", lw=0.8, label="S d")
                axes[i].plot(t, target[i], "k", lw=0.9, label="P d (target)")
            else:
                axes[i].plot(t, sd[i], "k", lw=0.9, label="S d")
            if d_hat:
                axes[i].plot(t, d_hat[i], "r--", lw=0.8, label="d_hat")
        axes[0].legend(loc="upper right", fontsize=8)
        save(fig, "disturbance_estimate.png")

    s = _vector(c, "fsmc.s")
    if s:
        fig, axes = _grid_of(plt, len(s), pre + "sliding variables", "s{i}")
        for i, v in enumerate(s):
            _shade(axes[i], windows)
            _impact_lines(axes[i], impacts)
            axes[i].plot(t, v, "k", lw=0.7)
        save(fig, "sliding_variables.png")

    if robot is not None and q:
        path = plot_strobe(result, out / "strobe.png", robot=robot, title=pre + "stick-figure strobe")
        if path is not None:
            written.append(path)
        if animation:
            path = animate_walk(result, out / "walk.gif", robot=robot, windows=windows, title=title)
            if path is not None:
                written.append(path)
    return written


#: walk.gif: frames per second of the GIF (one frame per 1/FPS s of simulated time: real time)
WALK_FPS = 20
#: walk.gif: at most this many frames (a longer run is shown faster, with the same frame count)
WALK_MAX_FRAMES = 300


def animate_walk(result, path: str | Path, *, robot, windows: Sequence[tuple[float, float]] = (),
                 title: str = "", fps: int = WALK_FPS, max_frames: int = WALK_MAX_FRAMES) -> Path | None:
    """Animated stick figure of the walk over the ground (``walk.gif``, matplotlib's PillowWriter).

    One frame per 1/fps s of simulated time (decimated from the recorded steps; at most
    ``max_frames``, else spread evenly), real-time playback. The camera follows the hip; the ground
    is the slope line through the stance foot; the time stamp is in the corner, and while a
    disturbance window is active the frame says so in red, with a time bar at the bottom marking
    every window. Needs ``plant.q[i]`` and ``plant.foot_x`` (None otherwise). Small by design:
    a 10 s run is about 1 MB (README).
    """
    plt = _plt()
    from matplotlib.animation import PillowWriter

    c = result.columns
    t = np.asarray(result.time, dtype=float)
    q = _vector(c, "plant.q")
    if not q or "plant.foot_x" not in c or len(t) < 2:
        return None
    q = np.array(q)
    foot_x = np.asarray(c["plant.foot_x"], dtype=float)
    foot_y = np.asarray(c.get("plant.foot_y", np.zeros_like(foot_x)), dtype=float)
    n_frames = int(min(max_frames, max(2, math.floor((t[-1] - t[0]) * fps) + 1)))
    picks = np.unique(np.clip(np.searchsorted(t, np.linspace(t[0], t[-1], n_frames)), 0, len(t) - 1))
    pts = [np.asarray(robot.points(q[:, i]), dtype=float) + (foot_x[i], foot_y[i]) for i in picks]
    size = max(float(np.ptp(np.concatenate(pts)[:, 1])), 0.5)
    tan = math.tan(float(getattr(robot, "slope", 0.0)))

    fig = plt.figure(figsize=(4.8, 3.0))
    ax = fig.add_axes((0.02, 0.2, 0.96, 0.72))
    bar = fig.add_axes((0.06, 0.05, 0.88, 0.07))
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    for a, b in windows:
        bar.axvspan(a, b, color="tab:red", alpha=0.35, lw=0)
    bar.set_xlim(t[0], t[-1])
    bar.set_yticks([])
    bar.tick_params(labelsize=6, length=2, pad=1)
    marker = bar.axvline(t[0], color="k", lw=1.5)
    ground, = ax.plot([], [], color="0.35", lw=1.5)
    body, = ax.plot([], [], "-o", color="tab:blue", lw=2.0, ms=3)
    stamp = ax.text(0.02, 0.95, "", transform=ax.transAxes, va="top", fontsize=8)
    alert = ax.text(0.98, 0.95, "", transform=ax.transAxes, va="top", ha="right", fontsize=8, color="tab:red")
    ax.set_title(title or "walk", fontsize=8)
    half = 0.9 * size + 0.3
    path = Path(path)
    writer = PillowWriter(fps=fps)
    with writer.saving(fig, str(path), dpi=80):
        for k, idx in enumerate(picks):
            p = pts[k]
            cx = float(np.mean(p[:, 0]))
            x0, x1 = cx - half, cx + half
            gx = np.array([x0, x1])
            ground.set_data(gx, foot_y[idx] - (gx - foot_x[idx]) * tan)
            body.set_data(p[:, 0], p[:, 1])
            ax.set_xlim(x0, x1)
            base = foot_y[idx] - (cx - foot_x[idx]) * tan
            ax.set_ylim(base - 0.15 * size, base + 1.25 * size)
            ti = float(t[idx])
            stamp.set_text(f"t = {ti:5.2f} s")
            alert.set_text("disturbance" if any(a <= ti < b for a, b in windows) else "")
            marker.set_xdata([ti, ti])
            writer.grab_frame()
    plt.close(fig)
    return path


def plot_strobe(result, path: str | Path, *, robot, every: float = 0.1, title: str = "") -> Path | None:
    """Stick figure of the robot every ``every`` seconds, placed in the world by the stance foot.

    Uses ``robot.points(q)`` (joint positions with the stance foot at the origin, in the robot's
    frame) and the recorded stance-foot position ``plant.foot_x`` (and ``plant.foot_y`` if present).
    """
    plt = _plt()
    c = result.columns
    t = np.asarray(result.time, dtype=float)
    q = _vector(c, "plant.q")
    if not q or "plant.foot_x" not in c:
        return None
    q = np.array(q)
    foot_x = np.asarray(c["plant.foot_x"], dtype=float)
    foot_y = np.asarray(c.get("plant.foot_y", np.zeros_like(foot_x)), dtype=float)
    fig, ax = plt.subplots(figsize=(11, 3.6))
    picks = np.unique(np.searchsorted(t, np.arange(t[0], t[-1] + 1e-12, every)))
    picks = picks[picks < len(t)]
    cmap = plt.get_cmap("viridis")
    for k, idx in enumerate(picks):
        pts = np.asarray(robot.points(q[:, idx]), dtype=float)
        pts = pts + np.array([foot_x[idx], foot_y[idx]])
        ax.plot(pts[:, 0], pts[:, 1], "-o", color=cmap(k / max(len(picks) - 1, 1)), lw=1.0, ms=2)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title or "stick-figure strobe")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)
