"""The closed loop, described once: which block output feeds which block input, and with what values.

Everything that runs the loop reads it from here, so the yardstick cannot drift from what it checks:

* :func:`fobiped_fmu.loop.fmu_system.system_from_scenario` expands the table into FMI connections
  (``plant.q[3] -> fopid.q[2]``) between the project's FMUs;
* :func:`fobiped_fmu.loop.reference.run_reference` runs the cores in process over the same table
  (:class:`CoreLoop`, the same step order as the master's Gauss-Seidel and Jacobi algorithms);
* :class:`fobiped_fmu.loop.controller.ControllerStack` runs the controller part of the table, the plant
  outputs being its inputs.

The table (:func:`loop_links`) for a robot, an estimator kind and an actuator latency::

    plant.impact_count         -> gait, fopid, fsmc, estimator   (every block with memory)
    plant.last_impact_time     -> gait
    plant.q, plant.qdot        -> gait                (RABBIT: phase-based gait; gait_inputs)
    plant.q[c_i]               -> fopid.q[i]          (c_i: the i-th controlled coordinate)
    gait.q_d, gait.qdot_d      -> fopid
    gait.segment, t_sample     -> fopid.segment_d, fopid.t_d   (stamps, docs/equations.md §8)
    plant.q, plant.p           -> fsmc, adaptive estimator
    fopid.qdot_r, segment      -> fsmc.qdot_r, fsmc.segment_r
    fsmc.s                     -> estimator
    fsmc.tau (or delay.y)      -> adaptive estimator  (the torque the plant applies)
    estimator.d_hat, segment   -> fsmc.d_hat, fsmc.segment_e
    fsmc.tau                   -> plant.tau (or fsmc.tau -> delay.u, delay.y -> plant.tau)

and the external input ``plant.d_ext`` (the scenario's disturbances). Without an estimator
``fsmc.d_hat`` and ``fsmc.segment_e`` are not connected: they keep their start values (0, -1) and
``fsmc.use_estimate`` is false. Block parameters (:func:`block_parameters`) are the scenario's
sections with the completions both sides need, written once.

Step order (docs/architecture.md, "Discrete-time semantics"): the sampled blocks (direct
feedthrough) ``gait -> fopid -> fsmc``, then the integrating ones ``estimator, delay, plant``, which
all read the values at t_k. This module knows nothing of FMI.
"""

from __future__ import annotations

from dataclasses import dataclass

from fobiped_fmu.algorithm import Algorithm

import numpy as np

#: every instance of the loop, in the column order of a recorded Result
INSTANCES = ("plant", "gait", "fopid", "fsmc", "estimator", "delay")

#: blocks with direct feedthrough, in their Gauss-Seidel order
SAMPLED = ("gait", "fopid", "fsmc")

#: blocks whose outputs at t_(k+1) come from their inputs at t_k (no feedthrough)
INTEGRATING = ("estimator", "delay", "plant")

def gait_inputs(robot: str) -> tuple[str, ...]:
    """The plant outputs the gait of ``robot`` reads (same names on both sides; the catalogue's
    ``plant_inputs`` of the robot's gait, after impact_count)."""
    from fobiped_fmu.blocks.catalogue import block_for
    return ("impact_count",) + block_for("gait", robot).plant_inputs

#: inputs that come from outside the loop (the scenario's disturbances)
EXTERNAL = ("plant.d_ext",)


@dataclass(frozen=True)
class RobotLayout:
    """Dimensions of a robot as the wiring needs them (from the robot description, no model built)."""

    name: str
    n: int                      # plant coordinates
    m: int                      # controlled channels
    controlled: tuple[int, ...]  # 0-based plant coordinates of the channels


def robot_layout(robot: str) -> RobotLayout:
    from fobiped_fmu.blocks.catalogue import robot_entry

    r = robot_entry(robot)
    return RobotLayout(robot, r.n, r.m, r.controlled)


@dataclass(frozen=True)
class Link:
    """One connection of the loop: output port ``src`` ("instance.port") feeds input port ``dst``.

    size: elements of the destination port (0: a scalar).
    index: the 0-based elements of the source vector that make the destination vector, in order
    (``plant.q[c_i] -> fopid.q[i]``); None: the whole port, element by element.
    """

    src: str
    dst: str
    size: int = 0
    index: tuple[int, ...] | None = None

    src_instance = property(lambda self: self.src.split(".", 1)[0], doc="instance of the source")
    src_port = property(lambda self: self.src.split(".", 1)[1], doc="output port of the source")
    dst_instance = property(lambda self: self.dst.split(".", 1)[0], doc="instance of the destination")
    dst_port = property(lambda self: self.dst.split(".", 1)[1], doc="input port of the destination")

    def elements(self) -> list[tuple[str, str]]:
        """The FMI scalar connections of the link: [("plant.q[3]", "fopid.q[2]"), ...]."""
        if self.size == 0:
            return [(self.src, self.dst)]
        idx = self.index if self.index is not None else tuple(range(self.size))
        return [(f"{self.src}[{i + 1}]", f"{self.dst}[{j + 1}]") for j, i in enumerate(idx)]


def loop_instances(estimator: str, latency: int) -> tuple[str, ...]:
    """The instances present for an estimator kind ("none" | "fractional" | "adaptive") and latency."""
    return tuple(i for i in INSTANCES if not (i == "estimator" and estimator == "none")
                 and not (i == "delay" and not latency))


def loop_links(robot: str, estimator: str, latency: int = 0) -> tuple[Link, ...]:
    """The connection table of the closed loop (module docstring) for one robot, estimator kind and
    actuator latency (samples; 0: fsmc.tau drives the plant directly)."""
    from fobiped_fmu.blocks.catalogue import ESTIMATOR_KINDS, ROBOTS, block_for
    if robot not in ROBOTS:
        raise ValueError(f"robot = {robot!r} has no loop (known: {tuple(ROBOTS)})")
    if estimator not in ESTIMATOR_KINDS:
        raise ValueError(f"estimator = {estimator!r} is not one of {tuple(ESTIMATOR_KINDS)}")
    lay = robot_layout(robot)
    n, m = lay.n, lay.m
    vec = {"q": n, "qdot": n, "p": n}
    L = [Link(f"plant.{s}", f"gait.{s}", vec.get(s, 0)) for s in gait_inputs(robot)]
    L += [Link("plant.q", "fopid.q", m, lay.controlled), Link("gait.q_d", "fopid.q_d", m),
          Link("gait.qdot_d", "fopid.qdot_d", m), Link("plant.impact_count", "fopid.impact_count"),
          Link("gait.segment", "fopid.segment_d"), Link("gait.t_sample", "fopid.t_d")]
    L += [Link("plant.q", "fsmc.q", n), Link("plant.p", "fsmc.p", n), Link("fopid.qdot_r", "fsmc.qdot_r", m),
          Link("plant.impact_count", "fsmc.impact_count"), Link("fopid.segment", "fsmc.segment_r")]
    applied = "delay.y" if latency else "fsmc.tau"        # the torque the plant applies
    if estimator != "none":
        est = block_for("estimator", robot, estimator)
        L.append(Link("fsmc.s", "estimator.s", m))
        L += [Link(f"plant.{s}", f"estimator.{s}", n) for s in est.plant_inputs]
        if est.reads_torque:
            L.append(Link(applied, "estimator.tau", m))
        L += [Link("plant.impact_count", "estimator.impact_count"),
              Link("estimator.d_hat", "fsmc.d_hat", m), Link("estimator.segment", "fsmc.segment_e")]
    if latency:
        L.append(Link("fsmc.tau", "delay.u", m))
    L.append(Link(applied, "plant.tau", m))
    return tuple(L)


def block_parameters(sc, algorithm: Algorithm | None = None) -> dict[str, dict]:
    """Instance -> parameters ({core field: value}) of a closed-loop scenario: the scenario layer's
    :meth:`fobiped_fmu.scenario.Scenario.block_parameters` (the completions of its sections that the
    FMU system, the in-process loop and the scenario validation share)."""
    return sc.block_parameters(algorithm)


class _Source:
    """A stand-in block whose outputs are given (the plant's outputs fed to a controller stack)."""

    __slots__ = ("outputs",)

    def __init__(self, outputs: dict | None = None):
        self.outputs = outputs if outputs is not None else {}


class CoreLoop:
    """The loop of a connection table run on cores in process: one ``step(t, h)`` is one macro step
    of the master's Gauss-Seidel (or Jacobi) algorithm.

    blocks: instance -> core (plant, gait, ...; absent or None: not in the loop). An instance that
        a link reads but that is not a block (e.g. "plant" for a controller stack) reads from
        :attr:`sources` (``loop.sources["plant"].outputs = {...}``).
    links: the connection table (:func:`loop_links`); inputs no link feeds keep the start value of
        their port; ``external``: input port -> callable t -> value (``plant.d_ext``).
    algorithm: Algorithm.GAUSS_SEIDEL - each sampled block reads the ones before it at the same
        sample; Algorithm.JACOBI - every block reads what the others output at the previous communication point
        (the initial outputs: the step-0 evaluations of the sampled blocks in Gauss-Seidel order,
        nothing committed, as a master that propagates initial values sees them; :meth:`start`).

    Cores return their outputs as a dict of fresh values each step (they never write into an
    output array they have handed out), so holding the previous outputs is holding the dicts.
    """

    def __init__(self, blocks: dict, links, external: dict | None = None,
                 algorithm: Algorithm = Algorithm.GAUSS_SEIDEL):
        if algorithm not in (Algorithm.GAUSS_SEIDEL, Algorithm.JACOBI):
            raise ValueError(f"algorithm = {str(algorithm)!r} is not 'gauss-seidel' or 'jacobi'")
        self.blocks = {k: v for k, v in blocks.items() if v is not None}
        self.algorithm = Algorithm(algorithm)
        self.sources: dict[str, _Source] = {}
        links = tuple(links)
        for ln in links:
            if ln.src_instance not in self.blocks and ln.src_instance not in self.sources:
                self.sources[ln.src_instance] = _Source()
        self.sampled = tuple(i for i in SAMPLED if i in self.blocks)
        self.integrating = tuple(i for i in INTEGRATING if i in self.blocks)
        self.external = dict(external or {})
        # per destination block: [(port, source instance, source port, index or None)], + defaults
        self._plan: dict[str, list] = {}
        self._ext: dict[str, list] = {}
        self._defaults: dict[str, dict] = {}
        for inst, core in self.blocks.items():
            ports = {p.name: p for p in core.input_ports()}
            plan = []
            fed = set()
            for ln in links:
                if ln.dst_instance != inst:
                    continue
                if ln.dst_port not in ports:
                    raise ValueError(f"link {ln.src} -> {ln.dst}: {inst} has no input {ln.dst_port!r} "
                                     f"(inputs: {sorted(ports)})")
                if ports[ln.dst_port].size != ln.size:
                    raise ValueError(f"link {ln.src} -> {ln.dst}: size {ln.size}, the input has "
                                     f"{ports[ln.dst_port].size}")
                idx = None
                if ln.index is not None:
                    idx = np.asarray(ln.index, dtype=int)
                    if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
                        idx = slice(int(idx[0]), int(idx[0]) + len(idx))
                src = self.blocks.get(ln.src_instance) or self.sources[ln.src_instance]
                plan.append((ln.dst_port, ln.src_instance, src, ln.src_port, idx))
                fed.add(ln.dst_port)
            ext = []
            for key, fn in self.external.items():
                i, port = key.split(".", 1)
                if i == inst:
                    if port not in ports:
                        raise ValueError(f"external input {key}: {inst} has no input {port!r}")
                    ext.append((port, fn))
                    fed.add(port)
            self._plan[inst] = plan
            self._ext[inst] = ext
            self._defaults[inst] = {name: _start(p) for name, p in ports.items() if name not in fed}
        self._prev: dict[str, dict] | None = None   # Jacobi: outputs at the previous point

    # -- inputs --------------------------------------------------------------------------------
    def inputs(self, inst: str, t: float, view: dict | None = None) -> dict:
        """The input dict of ``inst`` from the current outputs (``view``: instance -> outputs to read
        instead, e.g. the previous communication point's under Jacobi)."""
        ins = dict(self._defaults[inst])
        if view:
            for port, si, src, sport, idx in self._plan[inst]:
                out = view[si] if si in view else src.outputs
                ins[port] = out[sport] if idx is None else out[sport][idx]
        else:
            for port, si, src, sport, idx in self._plan[inst]:
                ins[port] = src.outputs[sport] if idx is None else src.outputs[sport][idx]
        for port, fn in self._ext[inst]:
            ins[port] = fn(t)
        return ins

    # -- stepping ------------------------------------------------------------------------------
    def initial_outputs(self, t0: float, h: float) -> dict:
        """The sampled blocks' step-0 evaluations at t0 in Gauss-Seidel order (instance -> outputs;
        nothing committed): what a master's initial-value propagation gives them. With the
        integrating blocks' initial outputs they make every input's value at t0
        (``inputs(inst, t0, view)``; fobiped_fmu.loop.starts)."""
        from fobiped_fmu.blocks.core import evaluate
        view: dict = {}
        for inst in self.sampled:
            view[inst] = evaluate(self.blocks[inst], t0, h, self.inputs(inst, t0, view))
        return view

    def start(self, t0: float, h: float) -> None:
        """Initial outputs of the sampled blocks for Jacobi (no-op under Gauss-Seidel)."""
        if self.algorithm != Algorithm.JACOBI:
            return
        self._prev = self.initial_outputs(t0, h)

    def step_sampled(self, t: float, h: float) -> dict:
        """Step the sampled blocks at t; returns the view the integrating blocks read (instance ->
        outputs at t_k under Gauss-Seidel; the previous point's sampled outputs under Jacobi)."""
        if self.algorithm == Algorithm.JACOBI:
            prev = self._prev if self._prev is not None else {i: self.blocks[i].outputs for i in self.sampled}
            new = {inst: self.blocks[inst].step(t, h, self.inputs(inst, t, prev)) for inst in self.sampled}
            self._prev = new
            return prev
        for inst in self.sampled:
            self.blocks[inst].step(t, h, self.inputs(inst, t))
        return {}

    def step_integrating(self, t: float, h: float, view: dict) -> None:
        """Step the integrating blocks over [t, t + h], all reading the values at t (``view``)."""
        ins = {inst: self.inputs(inst, t, view) for inst in self.integrating}
        for inst in self.integrating:
            self.blocks[inst].step(t, h, ins[inst])

    def step(self, t: float, h: float) -> None:
        self.step_integrating(t, h, self.step_sampled(t, h))


def _start(port):
    """The start value of an unconnected input port, in the type a core reads."""
    if port.kind == "Real":
        return np.full(port.size, float(port.start)) if port.size else float(port.start)
    conv = bool if port.kind == "Boolean" else int
    return np.full(port.size, conv(port.start)) if port.size else conv(port.start)


__all__ = ["INSTANCES", "SAMPLED", "INTEGRATING", "gait_inputs", "EXTERNAL",
           "RobotLayout", "robot_layout", "Link", "loop_links", "loop_instances", "block_parameters", "CoreLoop"]
