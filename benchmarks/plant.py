"""Timing of the robot models and the hybrid plant (plain numpy, no FMI).

    python3 benchmarks/plant.py

Prints µs per evaluation of M, grad_qH, rhs (checked and unchecked) and µs per 1 ms plant step
with tau from a PD law holding the initial posture (gravity-compensated on the actuated coordinates).
"""

from __future__ import annotations

import math
import time

import numpy as np

from fobiped_fmu.plant import HybridPlant
from fobiped_fmu.robots import rabbit, two_link


def per_call(fn, number):
    fn()
    t = time.perf_counter()
    for _ in range(number):
        fn()
    return (time.perf_counter() - t) / number * 1e6


def pd_tau(model, q_ref, kp=200.0, kd=20.0):
    Bp = np.linalg.pinv(model.B)

    def law(o):
        gen = kp * (q_ref - o["q"]) - kd * o["qdot"] + model.G(o["q"])
        return Bp @ gen

    return law


def bench(name, model, q0, qdot0, steps=1000):
    rng = np.random.default_rng(0)
    q = q0 + 0.05 * rng.normal(size=model.n)
    p = model.M(q) @ rng.normal(size=model.n)
    x = np.concatenate([q, p])
    tau, d = np.zeros(model.m), np.zeros(model.n)
    xl, fl = x.tolist(), [0.0] * model.n
    rows = {
        "M": per_call(lambda: model.M(q), 20000),
        "grad_qH": per_call(lambda: model.grad_qH(q, p), 20000),
        "rhs": per_call(lambda: model.rhs(x, tau, d), 20000),
        "rhs_fast": per_call(lambda: model.rhs_fast(xl, fl), 20000),
    }
    plant = HybridPlant(model, q0=q0, qdot0=qdot0)
    law = pd_tau(model, np.asarray(q0, dtype=float))
    o = plant.outputs
    h = 1e-3
    t0 = time.perf_counter()
    for k in range(steps):
        o = plant.step(k * h, h, {"tau": law(o), "d_ext": d})
    total = time.perf_counter() - t0
    t_law = per_call(lambda: law(o), 2000)
    rows["plant step (1 ms, incl. PD law)"] = total / steps * 1e6
    rows["  of which PD law"] = t_law
    print(f"\n{name}: {steps} steps, fallen = {o['fallen']} {plant.fall_reason}")
    for k, v in rows.items():
        print(f"  {k:34s} {v:8.1f} µs")


def main():
    bench("two_link", two_link(), [0.05, -0.1], [0.0, 0.0])
    bench("rabbit", rabbit(), [math.pi, math.pi - 0.1, 0.0, -0.3, 0.0], np.zeros(5))


if __name__ == "__main__":
    main()
