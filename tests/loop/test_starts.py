"""The loop's start values (fobiped_fmu.loop.starts) and where they go: the generated FMU scripts
(fmi/default_starts.json), FMU copies (fobiped_fmu.fmi.starts), SSP packages, the exported controller.

The end-to-end check, a host that propagates nothing, is tests/interop/test_no_propagation.py.
"""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

from fobiped_fmu.errors import ParameterError
from fobiped_fmu.loop.starts import INIT_STEP, controller_starts, default_starts, scenario_starts
from fobiped_fmu.scenario.file import load_scenario


def test_default_starts_file_is_current():
    """fmi/default_starts.json (read by the FMU scripts' generator, fmi.scripts) is what
    loop.starts.default_starts computes now: rerun ``python3 scripts/write_fmu_scripts.py`` when not."""
    from fobiped_fmu.fmi.scripts import DEFAULT_STARTS

    committed = json.loads(DEFAULT_STARTS.read_text(encoding="utf-8"))
    assert committed == json.loads(json.dumps(default_starts())), \
        "fmi/default_starts.json is stale: run python3 scripts/write_fmu_scripts.py"


def test_init_step_is_the_fmus():
    from fobiped_fmu.fmi.base import CoreSlave

    assert INIT_STEP == CoreSlave.INIT_STEP


@pytest.mark.parametrize("scenario", ["two_link_fractional", "rabbit_fractional", "two_link_no_estimate"])
def test_starts_are_the_reference_loops_first_sample(scenario):
    """Each input's start is the value the reference loop (Gauss-Seidel, step 1 ms = INIT_STEP)
    feeds it at t0: the gait's q_d, the FOPID's qdot_r and the FSMC's tau of its first row, bit
    for bit; the plant's initial outputs for the plant signals."""
    from fobiped_fmu.loop.reference import build_blocks, run_reference

    sc = load_scenario(scenario, {"time.stop": 0.1})
    assert sc.step == INIT_STEP
    st = scenario_starts(sc, "gauss-seidel")
    ref = run_reference(sc)
    m = len([k for k in st["plant"] if k.startswith("tau[")])
    for i in range(1, m + 1):
        assert st["plant"][f"tau[{i}]"] == ref.columns[f"fsmc.tau[{i}]"][0]
        assert st["fsmc"][f"qdot_r[{i}]"] == ref.columns[f"fopid.qdot_r[{i}]"][0]
        assert st["fopid"][f"q_d[{i}]"] == ref.columns[f"gait.q_d[{i}]"][0]
    plant = build_blocks(sc)["plant"]
    n = plant.model.n
    assert [st["fsmc"][f"p[{j}]"] for j in range(1, n + 1)] == plant.outputs["p"].tolist()
    if sc.estimator == "none":   # fsmc.d_hat / segment_e: no link, the port's start value stays
        assert not {"d_hat[1]", "segment_e"} & set(st["fsmc"])
    else:
        assert st["fsmc"]["segment_e"] == 0 and st["estimator"]["impact_count"] == 0


def test_the_issues_first_torque():
    """two_link_fractional: the first torque is -48.48 N m (issue 25), not the 0 of zero inputs."""
    st = scenario_starts(load_scenario("two_link_fractional"), "jacobi")
    assert st["plant"]["tau[1]"] == pytest.approx(-48.48, abs=0.01)
    assert st["plant"]["d_ext[1]"] == 0.0


def test_controller_starts_are_the_plants_initial_outputs():
    from fobiped_fmu.loop.reference import build_blocks

    sc = load_scenario("two_link_fractional")
    st = controller_starts(sc)
    y = build_blocks(sc)["plant"].outputs
    assert set(st) == {"q[1]", "q[2]", "p[1]", "p[2]", "impact_count", "last_impact_time"}
    assert [st["q[1]"], st["q[2]"], st["p[1]"], st["p[2]"]] == y["q"].tolist() + y["p"].tolist()
    assert isinstance(st["impact_count"], int)


def test_fmu_scripts_carry_the_default_starts():
    """The generated scripts' classes register the default loop's t0 values (CoreSlave.starts), so
    the FMU's internal values and its description say them; the unfed FSMC inputs keep theirs."""
    from fobiped_fmu.fmi.scripts import default_starts as committed
    from fobiped_fmu.native.modeldesc import interface

    itf = interface("FsmcTwoLink")
    start = {v.name: v.start for v in itf.variables if v.causality == "input"}
    want = committed()["FsmcTwoLink"]
    assert {k: start[k] for k in want} == want
    assert start["segment_e"] == -1 and start["d_hat[1]"] == 0.0
    assert start["q[1]"] == pytest.approx(0.2181661564992912) and start["qdot_r[1]"] != 0.0


def test_starts_json_resource_and_refusals(tmp_path):
    """CoreSlave reads ``resources/starts.json`` at instantiation (inputs and parameters); a name
    that is no input or parameter is refused naming it."""
    from fobiped_fmu.native.modeldesc import load_slave_class

    cls = load_slave_class("Fopid2")
    (tmp_path / "starts.json").write_text(json.dumps({"q[1]": 0.5, "Kp": 7.0}))
    slave = cls(instance_name="x", resources=str(tmp_path))
    assert slave._v[slave._vr["q[1]"]] == 0.5 and slave._v[slave._vr["Kp"]] == 7.0
    assert slave._table.changed(slave._v)["Kp"] == 7.0          # the core is built with it
    (tmp_path / "starts.json").write_text(json.dumps({"qdot_r[1]": 1.0}))
    with pytest.raises(ParameterError, match=r"qdot_r\[1\]"):
        cls(instance_name="y", resources=str(tmp_path))


def test_with_starts_copy_and_refusals(tmp_path, fmu_dir):
    """fmi.starts.with_starts: a pythonfmu copy carries resources/starts.json and the description
    says the same values (Real round-trip exact); outputs and unknown names are refused."""
    from fobiped_fmu.fmi.starts import read_starts, with_starts

    src = fmu_dir / "Fopid2.fmu"
    out = with_starts(src, tmp_path / "Fopid2.fmu", {"q[1]": 0.1 + 0.2, "Kp": 3.0})
    assert read_starts(out)["q[1]"] == 0.1 + 0.2 and read_starts(out)["Kp"] == 3.0
    with zipfile.ZipFile(out) as z:
        assert json.loads(z.read("resources/starts.json")) == {"q[1]": 0.1 + 0.2, "Kp": 3.0}
    with pytest.raises(ParameterError, match=r"qdot_r\[1\].*causality output"):
        with_starts(src, tmp_path / "bad.fmu", {"qdot_r[1]": 1.0})
    with pytest.raises(ParameterError, match="nope"):
        with_starts(src, tmp_path / "bad.fmu", {"nope": 1.0})
    with pytest.raises(ParameterError, match="impact_count = 1.5"):
        with_starts(src, tmp_path / "bad.fmu", {"impact_count": 1.5})


def test_package_starts_leave_out_what_a_swap_feeds(fmu_dir):
    """export-ssp --swap fopid=Pid2: the FSMC's qdot_r/segment_r come from Pid2, whose t0 outputs
    are not the FOPID's: they keep the FMU's own starts; everything else is the scenario's."""
    from fobiped_fmu.interop.ssp import closed_system, package_starts, swap_component

    sc = load_scenario("two_link_fractional")
    system = closed_system(sc, fmu_dir, fmus="python")
    system, _ = swap_component(system, "fopid", fmu_dir / "Pid2.fmu")
    st = package_starts(system, sc, swapped=("fopid",), inline_parameters=True)
    assert "qdot_r[1]" not in st["fsmc"] and "segment_r" not in st["fsmc"]
    assert st["fsmc"]["p[1]"] == scenario_starts(sc, "jacobi")["fsmc"]["p[1]"]
    assert st["fopid"]["q_d[1]"] == scenario_starts(sc, "jacobi")["fopid"]["q_d[1]"]
    assert "Kd" in st["fopid"] and "kappa" in st["plant"]        # the bound parameters, inline
    assert np.isfinite(st["plant"]["tau[1]"])
