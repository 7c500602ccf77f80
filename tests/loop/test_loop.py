"""The connection table of fobiped_fmu.loop.table: complete, consistent with the cores, and the one both
the FMU system and the in-process loop are built from (the bit-for-bit agreement of the two is in
tests/loop/test_cosim_vs_reference.py and tests/loop/test_latency.py)."""

import numpy as np
import pytest

from fobiped_fmu.loop.table import CoreLoop, Link, loop_instances, loop_links, robot_layout
from fobiped_fmu.loop.reference import build_blocks, core_loop
from fobiped_fmu.scenario.file import load_scenario

CASES = ["two_link_fractional", "two_link_adaptive", "two_link_no_estimate", "rabbit_adaptive",
         "rabbit_fractional", "rabbit_no_estimate"]


@pytest.mark.parametrize("latency", [0, 2])
@pytest.mark.parametrize("name", CASES)
def test_every_input_is_fed(name, latency):
    """Every input port of every core is fed by a link or the disturbance, except the estimate
    inputs of the FSMC when there is no estimator (they keep their start values, use_estimate off)."""
    sc = load_scenario(name, {"cosim.latency": latency})
    loop = core_loop(sc)
    unfed = {inst: sorted(d) for inst, d in loop._defaults.items() if d}
    expected = {"fsmc": ["d_hat", "segment_e"]} if sc.estimator == "none" else {}
    assert unfed == expected
    assert set(loop.blocks) == set(loop_instances(sc.estimator, latency))
    # every link reads an output the source core has, with the size the link states
    for ln in loop_links(sc.robot, sc.estimator, latency):
        src = loop.blocks[ln.src_instance]
        ports = {p.name: p for p in src.output_ports()}
        assert ln.src_port in ports, ln
        size = ports[ln.src_port].size
        assert (len(ln.index) if ln.index is not None else size) == ln.size, ln


def test_controlled_coordinates_feed_the_fopid():
    """RABBIT's FOPID reads the controlled coordinates plant.q[c_i] (not the torso angle)."""
    sc = load_scenario("rabbit_fractional", {"time.stop": 0.1})
    lay = robot_layout("rabbit")
    assert lay.n == 5 and lay.m == 4 and len(set(lay.controlled)) == 4
    loop = core_loop(sc)
    q = loop.blocks["plant"].outputs["q"]
    ins = loop.inputs("fopid", 0.0)
    assert np.array_equal(ins["q"], q[list(lay.controlled)])
    (ln,) = [ln for ln in loop_links("rabbit", "fractional") if ln.dst == "fopid.q"]
    assert ln.elements() == [(f"plant.q[{c + 1}]", f"fopid.q[{i + 1}]") for i, c in enumerate(lay.controlled)]


def test_a_wrong_link_is_refused_with_its_names():
    sc = load_scenario("two_link_fractional")
    blocks = build_blocks(sc)
    with pytest.raises(ValueError, match="fsmc has no input 'qdot_d'"):
        CoreLoop(blocks, [Link("gait.qdot_d", "fsmc.qdot_d", 2)])
    with pytest.raises(ValueError, match="size 3, the input has 2"):
        CoreLoop(blocks, [Link("gait.q_d", "fopid.q_d", 3)])


def test_system_connections_are_the_table(fmu_dir):
    """The FMU system's connections are the table's links element by element, nothing else."""
    from fobiped_fmu.loop.fmu_system import system_from_scenario
    sc = load_scenario("rabbit_adaptive", {"cosim.latency": 1})
    system = system_from_scenario(sc, fmu_dir)
    got = {(c.source, c.target) for c in system.connections}
    want = {e for ln in loop_links("rabbit", "adaptive", 1) for e in ln.elements()}
    assert got == want
    assert ("delay.y[1]", "estimator.tau[1]") in got and ("delay.y[4]", "plant.tau[4]") in got
