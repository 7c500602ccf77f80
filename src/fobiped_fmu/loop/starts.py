"""The values every input of the loop has at its start, from the connection table (no FMI).

    loop_starts(blocks, links, t0)   -> {instance: {FMI scalar name: value}}   (any cores, any table)
    scenario_starts(scenario, alg)   -> the same for a closed-loop Scenario (its cores, its table)
    controller_starts(scenario)      -> {"q[1]": ..., "p[1]": ..., ...} the exported controller's inputs
    default_starts()                 -> {model identifier: {...}} the FMUs built for the block defaults

The values are the ones our master's initial-value propagation gives (docs/architecture.md,
"Initialisation"): every integrating block's initial outputs (the plant's q0, p0, ...; the
estimators' d_hat = 0), the sampled blocks' step-0 evaluations in Gauss-Seidel order (``gait`` from
the plant, ``fopid`` from plant and gait, ``fsmc`` from plant, fopid and estimator; nothing
committed) and the external inputs at t0 (``plant.d_ext``). An FMU whose inputs start at these
values answers a host that sets nothing in Initialization Mode exactly as it answers our master
after the propagation, so a plain Jacobi loop (read every output, set every input, step) runs the
same system (tests/interop/test_no_propagation.py). Inputs no link feeds (``fsmc.d_hat`` and
``fsmc.segment_e`` without an estimator) are left out: they keep their port's start value.

Names are the FMI scalar names (``q[1]``, ``impact_count``); values Python floats, ints or bools of
the port's kind. ``h`` is the step the sampled blocks are evaluated with: the FMUs' Initialization
Mode step, :data:`INIT_STEP` (fobiped_fmu.fmi.base.CoreSlave.INIT_STEP, a test checks they agree).
"""

from __future__ import annotations

from fobiped_fmu.algorithm import Algorithm
from fobiped_fmu.loop.table import SAMPLED, CoreLoop, loop_instances, loop_links

#: step of the step-0 evaluations (s): the FMUs' Initialization Mode step (CoreSlave.INIT_STEP)
INIT_STEP = 1e-3

_CAST = {"Real": float, "Integer": int, "Boolean": bool}


def port_scalars(port, value) -> dict:
    """{FMI scalar name: value} of one port's value (scalar or vector), cast to the port's kind."""
    import numpy as np

    cast = _CAST.get(port.kind, float)
    if port.size == 0:
        v = np.asarray(value).reshape(()).item() if np.ndim(value) else value
        return {port.name: cast(v)}
    flat = np.asarray(value).ravel().tolist()
    if len(flat) != port.size:
        raise ValueError(f"port {port.name}: {len(flat)} values, expected {port.size}")
    return {n: cast(v) for n, v in zip(port.element_names(), flat)}


def loop_starts(blocks: dict, links, t0: float, external: dict | None = None,
                h: float = INIT_STEP) -> dict[str, dict]:
    """{instance: {input scalar name: value}} at t0 of the loop of ``blocks`` (instance -> freshly
    built core, None: absent) over the connection table ``links``; ``external``: input port
    ("plant.d_ext") -> callable t -> value. Only inputs a link or an external input feeds."""
    loop = CoreLoop(blocks, links, external, Algorithm.JACOBI)
    view = loop.initial_outputs(t0, h)
    fed: dict[str, set] = {}
    for ln in links:
        fed.setdefault(ln.dst_instance, set()).add(ln.dst_port)
    for key in (external or {}):
        inst, port = key.split(".", 1)
        fed.setdefault(inst, set()).add(port)
    out: dict[str, dict] = {}
    for inst, core in loop.blocks.items():
        values = loop.inputs(inst, t0, view)
        starts: dict = {}
        for port in core.input_ports():
            if port.name in fed.get(inst, ()):
                starts.update(port_scalars(port, values[port.name]))
        out[inst] = starts
    return out


def scenario_starts(scenario, algorithm: Algorithm | None = None) -> dict[str, dict]:
    """:func:`loop_starts` of a closed-loop Scenario: its cores (reference.build_blocks, the
    parameters the FMU system sets; ``algorithm`` sets the FSMC's horizon) over its table, with
    ``plant.d_ext`` the scenario's disturbances, from the scenario's start time."""
    from fobiped_fmu.loop.reference import build_blocks, core_loop
    from fobiped_fmu.scenario.file import require_closed_loop

    sc = require_closed_loop(scenario, "start values")
    blocks = build_blocks(sc, algorithm)
    loop = core_loop(sc, blocks, Algorithm.JACOBI)
    return loop_starts(blocks, loop_links(sc.robot, sc.estimator, sc.latency), sc.start, loop.external)


def controller_starts(scenario) -> dict:
    """The exported controller's input starts (loop.controller.ControllerStack's input ports q, p,
    qdot, impact_count, last_impact_time): the plant's initial outputs of the Scenario."""
    from fobiped_fmu.loop.controller import ControllerStack
    from fobiped_fmu.loop.reference import build_blocks

    stack = ControllerStack(scenario)
    plant = build_blocks(stack.scenario, Algorithm.GAUSS_SEIDEL)["plant"]
    out: dict = {}
    for port in stack.input_ports():
        out.update(port_scalars(port, plant.outputs[port.name]))
    return out


#: the loops the FMUs built for the block defaults belong to, in order: a block's starts come from
#: the first loop that holds it (the default loop, estimator none and no latency; then the loops
#: that add an estimator kind or the actuator delay)
DEFAULT_LOOPS = (("none", 0), ("fractional", 0), ("adaptive", 0), ("none", 1))


def default_starts() -> dict[str, dict]:
    """{model identifier: {input scalar name: value}} of every co-simulation FMU of the catalogue
    that sits in a robot's default loop: the loop of the blocks built with their default
    parameters (BlockSpec.build(robot, {}): what an FMU builds when no parameter is set), from the
    plant's default t0. A block with an alternative FMU in the same place (``Pid2`` for
    ``Fopid2``) gets the inputs of that place. FMUs outside a loop (the disturbance sources, the
    FMI 3.0 ME plants) have none."""
    from fobiped_fmu.blocks.catalogue import ROBOTS, all_fmus, block_for, fmu_spec

    out: dict[str, dict] = {}
    places: dict[tuple[str, str], dict] = {}   # (robot, role) -> the starts of that place
    for robot in ROBOTS:
        for estimator, latency in DEFAULT_LOOPS:
            insts = loop_instances(estimator, latency)
            blocks = {inst: block_for(inst, robot, estimator).build(robot, {}) for inst in insts}
            starts = loop_starts(blocks, loop_links(robot, estimator, latency), float(blocks["plant"].params.t0))
            for inst in insts:
                name = block_for(inst, robot, estimator).fmu(robot)
                if name not in out:
                    out[name] = starts[inst]
                    places.setdefault((robot, inst), starts[inst])
    for name, spec, robot, interface in ((n, *fmu_spec(n)) for n, *_ in all_fmus("cs")):
        if name in out or spec.role is None or (robot, spec.role) not in places:
            continue
        inputs = {n for p in spec.build(robot, {}).input_ports() for n in p.element_names()}
        out[name] = {k: v for k, v in places[(robot, spec.role)].items() if k in inputs}
    return {k: out[k] for k in sorted(out)}


__all__ = ["INIT_STEP", "port_scalars", "loop_starts", "scenario_starts", "controller_starts",
           "default_starts", "DEFAULT_LOOPS"]
