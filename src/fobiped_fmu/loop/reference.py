"""The monolithic reference loop: plant + gait + FOPID + FSMC + estimator in one process, no FMI.

It is the yardstick of every co-simulation: it runs exactly the discrete-time semantics and the
update order of docs/architecture.md, so a Gauss-Seidel co-simulation of the same FMUs agrees with
it to round-off. Within macro step k (t_k = t0 + k h, never accumulated):

    1. gait      (plant outputs at t_k)                       -> q_d, qdot_d      (sampled)
    2. fopid     (q_c, q_d, qdot_d at t_k)                     -> qdot_r           (sampled)
    3. fsmc      (q, p, qdot_r at t_k, d_hat_k)                -> tau_k, s_k ...   (sampled)
       record row k: every output of every block at t_k and d_ext(t_k)
    4. estimator (s_k; q, p, tau_k at t_k)                     -> d_hat_(k+1)      (integrating)
    5. plant     (tau_k, d_ext(t_k) held over [t_k, t_k + h])  -> state at t_(k+1) (integrating)

Rows are recorded at t_0 ... t_N (t_N = stop; at t_N the sampled blocks are evaluated and the
integrating blocks are not stepped), every ``cosim.record_every``-th row plus the last. Columns are
``<instance>.<variable>`` with FMI structured names (``plant.q[1]``, ``fsmc.V_s``, ...), one for each
output port of each block, plus ``plant.d_ext[j]`` (the disturbance input). If the plant reports a
fall the run stops after recording the first fallen row.

``run_fopid_sweep`` runs the outer loop alone on an ideal inner loop (paper Fig. 2,
docs/equations.md §6): ė = q̇_r = -(Kp e + Kd D^α e + Ki D^-α e) with the Fopid core (q = e, q_d = 0,
q̇_d = 0), integrated by backward Euler, e_(k+1) = e_k + h q̇_r(e_(k+1)) (the ideal inner loop has
no sample delay; the explicit sample-and-hold version diverges at α = 1 because Kd = 1.5 > 1).
"""

from __future__ import annotations

import math
import time as _time
from operator import itemgetter

import numpy as np

from fobiped_fmu.algorithm import Algorithm
from fobiped_fmu.errors import ScenarioError
from fobiped_fmu.blocks.catalogue import block_for
from fobiped_fmu.loop.table import INSTANCES, CoreLoop, block_parameters, loop_instances, loop_links
from fobiped_fmu.scenario.file import Scenario, require_closed_loop, require_scenario, resolve_scenario
from fobiped_fmu.blocks.disturbance import joint_disturbances, terms_by_joint


def build_blocks(scenario: Scenario, algorithm: Algorithm | None = None) -> dict:
    """The cores of a closed-loop Scenario (its caller's check: scenario.require_closed_loop):
    {"plant", "gait", "fopid", "fsmc", "estimator" (or None), "delay" (or None: cosim.latency = 0)},
    each built by the catalogue's one rule (:meth:`fobiped_fmu.blocks.catalogue.BlockSpec.build`)
    with the parameters of ``loop.block_parameters`` (the ones the FMU system gets); ``algorithm``
    sets the FSMC's default horizon. The controllers' nominal model is the Scenario's robot model
    (its robot parameters, kappa = 0 by construction; Scenario.robot_model, shared); the FMUs' is
    the default robot, which fmu_system.check_scenario enforces."""
    sc = require_scenario(scenario, "build_blocks")
    params = block_parameters(sc, algorithm)
    rp = sc.robot_params()
    nominal = sc.robot_model()
    blocks = {inst: None for inst in INSTANCES}
    for inst in loop_instances(sc.estimator, sc.latency):
        spec = block_for(inst, sc.robot, sc.estimator)
        blocks[inst] = spec.build(sc.robot, params[inst], model=nominal, robot_params=rp)
    return blocks


def core_loop(scenario: Scenario, blocks: dict | None = None,
              algorithm: Algorithm = Algorithm.GAUSS_SEIDEL) -> CoreLoop:
    """The in-process loop of a closed-loop Scenario over the connection table of fobiped_fmu.loop.table
    (``blocks``: from build_blocks, built when None); ``plant.d_ext`` is Scenario.d_ext."""
    sc = require_scenario(scenario, "core_loop")
    if blocks is None:
        blocks = build_blocks(sc, algorithm)
    n = blocks["plant"].model.n
    links = loop_links(sc.robot, sc.estimator, sc.latency)
    return CoreLoop(blocks, links, {"plant.d_ext": _Disturbance(sc, n)}, algorithm)


class _Disturbance:
    """plant.d_ext(t) = Scenario.d_ext(t, n) (its terms grouped by joint once), computed once per
    time (the recorder reads it too)."""

    __slots__ = ("groups", "t", "value")

    def __init__(self, sc: Scenario, n: int):
        self.groups, self.t, self.value = terms_by_joint(sc.disturbances, n), None, None

    def __call__(self, t: float) -> np.ndarray:
        if t != self.t:
            self.t, self.value = t, joint_disturbances(self.groups, t)
        return self.value


class _Recorder:
    """Every output port of the blocks and plant.d_ext, in preallocated columns (cosim.recorder).

    A row is taken by reference: ``record`` keeps each block's outputs dict of that sample (cores
    hand out a fresh dict of fresh values each step and never write into one they handed out:
    fobiped_fmu.loop.table.CoreLoop) and every ``CHUNK`` rows the pending rows are copied into the
    columns, one slice assignment per port (``flush``; ``finish`` copies the rest). Writing each
    value of a row one by one cost about 10 % of the two-link loop's step.
    """

    CHUNK = 256

    def __init__(self, blocks: dict, n: int, rows: int):
        from fobiped_fmu.results.recorder import Recorder
        self.rec = Recorder(rows)
        self.cores = []      # the recorded blocks, in column order
        self.slots = []      # (index in cores, getter of the port's value in an outputs dict, scalar?, block)
        for inst in INSTANCES:
            core = blocks.get(inst)
            if core is None:
                continue
            self.cores.append(core)
            for port in core.output_ports():
                block = self.rec.add([f"{inst}.{e}" for e in port.element_names()], port.kind)
                self.slots.append((len(self.cores) - 1, itemgetter(port.name), port.size == 0, block))
        self.d_ext = self.rec.add([f"plant.d_ext[{j}]" for j in range(1, n + 1)])
        self._first = 0      # row of the first pending entry
        self._rows: list[tuple] = []   # pending rows: (t, d_ext, outputs dict of each core)

    def record(self, row: int, t: float, d_ext: np.ndarray) -> None:
        if row != self._first + len(self._rows):
            raise ValueError(f"reference recorder: row {row} recorded out of order "
                             f"(next is {self._first + len(self._rows)})")
        self._rows.append((t, d_ext, *[c.outputs for c in self.cores]))
        if len(self._rows) >= self.CHUNK:
            self.flush()

    def flush(self) -> None:
        """Copy the pending rows into the columns."""
        rows = self._rows
        if not rows:
            return
        a, b = self._first, self._first + len(rows)
        cols = list(zip(*rows))   # (times, d_exts, outputs dicts of core 0, of core 1, ...)
        self.rec.time[a:b] = cols[0]
        self.d_ext[a:b] = np.concatenate(cols[1]).reshape(b - a, -1)
        for i, get, scalar, block in self.slots:
            values = list(map(get, cols[2 + i]))
            if scalar:
                block[a:b, 0] = values
            else:   # one flat copy of the vectors (numpy's fastest way from a list of arrays)
                block[a:b] = np.concatenate(values).reshape(b - a, -1)
        self._first, self._rows = b, []

    def finish(self, rows: int) -> None:
        """The last pending rows copied; the columns cut to the ``rows`` recorded."""
        self.flush()
        self.rec.truncate(rows)


def run_reference(scenario, progress: bool = False, overrides: dict | None = None, summarize: bool = True,
                  algorithm: str | Algorithm = Algorithm.GAUSS_SEIDEL):
    """Run a closed-loop scenario (Scenario, name, path or dict) monolithically; returns a Result.

    The entry point of the reference loop for scripts and tests: it resolves the scenario once
    (resolve_scenario, a Scenario without overrides as it is), checks it is a closed loop and the
    algorithm, and runs :func:`run_reference_loop`.

    algorithm: "gauss-seidel" (the reference semantics above) or "jacobi": the parallel stepping of
    a Jacobi master emulated on the cores (each sampled block reads the other sampled blocks'
    outputs of the previous communication point; the initial outputs are the step-0 evaluations of
    the sampled blocks in Gauss-Seidel order, as a master that propagates initial values sees them).
    It reproduces the FMU Jacobi run of the same scenario (tests/loop/test_latency.py).
    ``[cosim] latency = L`` puts a Delay of L samples between fsmc.tau and plant.tau in both.
    Both run :class:`fobiped_fmu.loop.table.CoreLoop` over the connection table the FMU system is built from.
    """
    if algorithm not in (Algorithm.GAUSS_SEIDEL, Algorithm.JACOBI):
        raise ScenarioError(f"reference loop: algorithm = {str(algorithm)!r} is not 'gauss-seidel' or 'jacobi'")
    sc = require_closed_loop(resolve_scenario(scenario, overrides), "reference loop")
    return run_reference_loop(sc, Algorithm(algorithm), progress=progress, summarize=summarize)


def run_reference_loop(sc: Scenario, algorithm: Algorithm = Algorithm.GAUSS_SEIDEL, progress: bool = False,
                       summarize: bool = True):
    """The reference loop of a resolved closed-loop Scenario (checked by the caller: run_reference,
    fobiped_fmu.run) with ``algorithm`` Algorithm.GAUSS_SEIDEL or Algorithm.JACOBI; see run_reference."""
    from fobiped_fmu.results.result import Result
    sc = require_scenario(sc, "run_reference_loop")
    blocks = build_blocks(sc, algorithm)
    plant = blocks["plant"]
    n = plant.model.n
    loop = core_loop(sc, blocks, algorithm)
    N = sc.n_steps
    every = int(sc.cosim.get("record_every", 1))
    rows = N // every + (1 if N % every else 0) + 1
    rec = _Recorder(blocks, n, rows)
    t0, h = sc.start, sc.step
    loop.start(t0, h)
    bar = None
    if progress:
        try:
            from tqdm import tqdm
            bar = tqdm(total=N, desc=sc.name, unit="step", mininterval=0.5)
        except ImportError:          # pragma: no cover
            bar = None
    row = 0
    steps = 0
    fallen_stop = False
    wall0 = _time.perf_counter()
    for k in range(N + 1):
        t = t0 + k * h
        view = loop.step_sampled(t, h)
        d_ext = loop.external["plant.d_ext"](t)
        if k % every == 0 or k == N or fallen_stop:
            rec.record(row, t, d_ext)
            row += 1
        if k == N or fallen_stop:
            break
        loop.step_integrating(t, h, view)
        steps += 1
        if bar is not None:
            bar.update(1)
        if plant.outputs["fallen"]:
            fallen_stop = True
    rec.finish(row)
    wall = _time.perf_counter() - wall0   # (the recorder's last copy included)
    if bar is not None:
        bar.close()
    # a fall ends the run: said as the master says it (stopped_on, stop_time), with the plant's reason
    fall = {"stopped_on": "fallen", "stop_time": t, "fall_reason": getattr(plant, "fall_reason", "")} \
        if fallen_stop else {}
    res = Result(time=rec.rec.time, columns=rec.rec.columns, summary=dict(fall), scenario=sc, wall_time_s=wall,
                 algorithm="reference" if algorithm == Algorithm.GAUSS_SEIDEL else "reference-jacobi", steps=steps)
    if summarize:
        from fobiped_fmu.results.metrics import summarize as _summarize
        res.summary = {**_summarize(res, sc), **fall}
        res.summary["wall_time_s"] = wall
    return res


def run_fopid_sweep(scenario="fopid_alpha_sweep", alphas=None, overrides: dict | None = None) -> dict:
    """Outer loop alone on an ideal inner loop, for each α of the scenario's [sweep] (or ``alphas``).

    Returns {"rows": [{"alpha", "settling_time", "undershoot", "steady_error", "final_error"}],
             "time": (N+1,), "traces": {alpha: e (N+1,)}}.
    settling_time: first time after which |e| stays within settle_band |e0| (s; inf if never);
    undershoot: max(0, -min e / e0) (fraction of e0); steady_error: mean |e| over the last 10 %
    of the run; final_error: e at the stop time.
    """
    from fobiped_fmu.blocks.control import Fopid
    sc = resolve_scenario(scenario, overrides)   # the entry point: resolved once (a Scenario as it is)
    if sc.experiment != "fopid_sweep":
        raise ScenarioError(f"scenario {sc.name!r} is not a fopid_sweep experiment")
    sw = sc.sweep
    alist = list(alphas) if alphas is not None else list(sw["alpha"])
    N, h, t0 = sc.n_steps, sc.step, sc.start
    time_grid = t0 + h * np.arange(N + 1)
    e0 = float(sw["e0"])
    band = float(sw["settle_band"]) * abs(e0)
    rows, traces = [], {}
    for a in alist:
        core = Fopid(alpha=float(a), Kp=sw["Kp"], Kd=sw["Kd"], Ki=sw["Ki"], method=sw["method"],
                     channels=1, channel_perm=(0,))
        e = np.empty(N + 1)
        x = e0
        zero = np.zeros(1)
        for k in range(N + 1):
            e[k] = x
            if k == N:
                break
            # implicit (backward) Euler: e_(k+1) = e_k + h qdot_r(e_(k+1)). The explicit
            # sample-and-hold loop is unstable here (e_(k+1) - e_k = -Kd (e_k - e_(k-1)) + ... at
            # alpha = 1 with Kd > 1): the ideal inner loop has no delay. qdot_r is affine in the
            # newest sample, so two probes from the saved state give the solution exactly.
            t_next = t0 + (k + 1) * h
            st = core.get_state()
            r0 = float(core.step(t_next, h, {"q": zero, "q_d": zero, "qdot_d": zero})["qdot_r"][0])
            core.set_state(st)
            r1 = float(core.step(t_next, h, {"q": np.ones(1), "q_d": zero, "qdot_d": zero})["qdot_r"][0])
            core.set_state(st)
            x = (x + h * r0) / (1.0 - h * (r1 - r0))
            core.step(t_next, h, {"q": np.array([x]), "q_d": zero, "qdot_d": zero})
        outside = np.nonzero(np.abs(e) > band)[0]
        if len(outside) == 0:
            ts = 0.0
        elif outside[-1] == N:
            ts = math.inf
        else:
            ts = float(time_grid[outside[-1] + 1] - t0)
        tail = e[int(0.9 * N):]
        rows.append({"alpha": float(a), "settling_time": ts, "undershoot": max(0.0, -float(e.min()) / e0),
                     "steady_error": float(np.mean(np.abs(tail))), "final_error": float(e[-1])})
        traces[float(a)] = e
    return {"rows": rows, "time": time_grid, "traces": traces}


__all__ = ["run_reference", "run_reference_loop", "run_fopid_sweep", "build_blocks", "core_loop", "INSTANCES"]
