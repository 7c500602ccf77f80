"""A small, real demonstration of the fractional operators (docs/equations.md §7).

Solves the fractional relaxation D^a y = -y, y(0) = 1 with the streaming Caputo derivative for
several orders a (implicit L1 step, sum-of-exponentials memory) and plots it against the exact
Mittag-Leffler solution E_a(-t^a) when pymittagleffler is installed. Writes ``relaxation.png`` and
prints the maximum error per order.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fobiped_fmu.files import atomic_path


def relaxation(alpha: float, h: float, stop: float, method: str = "soe") -> tuple[np.ndarray, np.ndarray]:
    """y(t_k) of D^alpha y = -y, y(0) = 1, on t_k = k h, by a fixed-point-free implicit L1 step.

    The Caputo operator is linear in its newest sample: D^a y(t_k) = c0 * y_k + r_k, where c0 is
    found by probing the operator with two trial values on saved states; then y_k solves
    c0 y_k + r_k = -y_k exactly.
    """
    from fobiped_fmu.blocks.fractional import CaputoDerivative

    op = CaputoDerivative(alpha, channels=1, method=method)
    n = int(round(stop / h))
    t = h * np.arange(n + 1)
    y = np.empty(n + 1)
    y[0] = 1.0
    op.step(np.array([1.0]), h)
    for k in range(1, n + 1):
        saved = op.get_state()
        r0 = op.step(np.array([0.0]), h)[0]
        op.set_state(saved)
        r1 = op.step(np.array([1.0]), h)[0]
        op.set_state(saved)
        c0 = r1 - r0
        y[k] = -r0 / (c0 + 1.0)
        op.step(np.array([y[k]]), h)
    return t, y


def main(out_dir: str | Path = "results/demo", alphas=(0.25, 0.5, 0.75, 0.9), h: float = 1e-3,
         stop: float = 5.0) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    try:
        from pymittagleffler import mittag_leffler
    except ImportError:  # test-only reference
        mittag_leffler = None
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(7, 4))
    for a in alphas:
        t, y = relaxation(a, h, stop)
        ax.plot(t, y, lw=1.2, label=f"alpha = {a}")
        if mittag_leffler is not None:
            exact = np.real(np.asarray(mittag_leffler(-(t ** a), a, 1.0)))
            ax.plot(t, exact, "k:", lw=0.8)
            print(f"alpha = {a:4.2f}: max |y - E_a(-t^a)| = {np.max(np.abs(y - exact)):.2e}")
        else:
            print(f"alpha = {a:4.2f}: y(T) = {y[-1]:.6f}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("y")
    ax.set_title("fractional relaxation D^a y = -y (dotted: Mittag-Leffler)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path = out / "relaxation.png"
    with atomic_path(path) as tmp:   # the previous plot or the new one, never a partial PNG
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    print(f"plot written to {path}")
    return path
