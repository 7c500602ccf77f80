"""SSP export (fobiped_fmu.interop.ssp), the disturbance source core and FMU, the integer-order PID core.

Schema: tests/interop/fixtures/ssp/ holds the SSP 1.0 XSD files of the Modelica Association (copied from
the ones FMPy ships in fmpy/ssp/schema; BSD licence in their headers).
"""

import math
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest

from fobiped_fmu.app.cli import main as cli_main
from fobiped_fmu.blocks.control.fopid import Fopid
from fobiped_fmu.blocks.control.pid import Pid
from fobiped_fmu.errors import ParameterError, ScenarioError, SystemError_
from fobiped_fmu.scenario.file import load_scenario
from fobiped_fmu.fmi.disturbance import disturbance_parameters
from fobiped_fmu.blocks.disturbance import DisturbanceSource
from fobiped_fmu.interop.ssp import NS, closed_system, export_ssp, read_ssd, swap_component, system_from_ssp, validate_ssp

SCHEMAS = Path(__file__).parent / "fixtures" / "ssp"


def q(prefix, tag):
    return f"{{{NS[prefix]}}}{tag}"


@pytest.fixture(scope="module")
def two_link_ssp(fmu_dir, tmp_path_factory):
    return export_ssp("two_link_fractional", tmp_path_factory.mktemp("ssp") / "two_link.ssp", fmu_dir=fmu_dir)


# ---- package ------------------------------------------------------------------------------------
def test_ssd_validates_against_the_ssp_1_0_schema(two_link_ssp):
    assert validate_ssp(two_link_ssp, SCHEMAS) == []


def test_schema_check_finds_problems(two_link_ssp, tmp_path):
    """The validator is not a no-op: a connector of an unknown kind and a missing version fail."""
    ssd = read_ssd(two_link_ssp).decode().replace('kind="input"', 'kind="sideways"', 1).replace(' version="1.0"', "", 1)
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "SystemStructure.ssd").write_text(ssd)
    problems = validate_ssp(bad, SCHEMAS)
    assert any("sideways" in p for p in problems) and any("version" in p for p in problems), problems


def test_package_contents(two_link_ssp, fmu_dir):
    sc = load_scenario("two_link_fractional")
    system = closed_system(sc, fmu_dir)
    root = ET.fromstring(read_ssd(two_link_ssp))
    sysel = root.find(q("ssd", "System"))
    assert sysel.find(q("ssd", "Connectors")) is None  # nothing on the system boundary
    comps = {c.get("name"): c for c in sysel.find(q("ssd", "Elements"))}
    assert list(comps) == ["plant", "gait", "fopid", "fsmc", "estimator", "disturbance"]
    names = zipfile.ZipFile(two_link_ssp).namelist()
    for c in comps.values():
        assert c.get("source") in names
        assert len(c.findall(f"{q('ssd', 'ParameterBindings')}/{q('ssd', 'ParameterBinding')}")) == 1
    assert comps["disturbance"].get("source") == "resources/Disturbance2.fmu"
    # the plant's parameters come from the .ssv file, the others inline
    assert comps["plant"].find(f".//{q('ssd', 'ParameterBinding')}").get("source") == "resources/plant.ssv"
    assert "resources/plant.ssv" in names
    assert comps["fopid"].find(f".//{q('ssv', 'ParameterSet')}") is not None
    # every connection: the scenario system's 27 (4 of them stamps) + d_ext[1], d_ext[2] from the source
    cons = [(c.get("startElement"), c.get("startConnector"), c.get("endElement"), c.get("endConnector"))
            for c in sysel.find(q("ssd", "Connections"))]
    assert len(cons) == len(system.connections) == 29
    assert ("disturbance", "d[1]", "plant", "d_ext[1]") in cons and ("fsmc", "tau[2]", "plant", "tau[2]") in cons
    assert system.inputs == []


def test_parameters_round_trip(two_link_ssp, fmu_dir, tmp_path):
    """Reading the package back gives every parameter of the closed system, values exact."""
    system = closed_system(load_scenario("two_link_fractional"), fmu_dir)
    back = system_from_ssp(two_link_ssp, tmp_path)
    assert [c.name for c in back.components] == [c.name for c in system.components]
    for a, b in zip(system.components, back.components):
        exp, problems = system.expanded_parameters(a, system.info(a.name))
        assert problems == []
        assert b.parameters == exp, a.name
    assert back.components[0].parameters["kappa"] == 0.1
    assert back.components[0].parameters["q0[1]"] == 0.21816615649929116
    assert back.components[2].parameters["method"] == 0  # "soe" as its Integer code (fmi.params.ENUMERATIONS)
    assert back.components[5].parameters["amplitude[2,1]"] == 25.0
    assert back.components[5].parameters["kind[2,1]"] == 2  # sin
    assert [str(c) for c in back.connections] == [str(c) for c in system.connections]


def test_swap_fopid_for_pid(fmu_dir):
    system = closed_system(load_scenario("two_link_fractional"), fmu_dir)
    swapped, dropped = swap_component(system, "fopid", fmu_dir / "Pid2.fmu")
    assert sorted(dropped) == ["Tf", "alpha", "method"]   # Pid2 has no fractional order, no filter
    assert swapped.component("fopid").parameters == {"Kp": 40.0, "Kd": 5.0, "Ki": 15.0}
    with pytest.raises(SystemError_, match="unknown variable"):
        swap_component(system, "fopid", fmu_dir / "Disturbance2.fmu")  # no q, qdot_r ports


def test_export_refuses_what_it_cannot_write(fmu_dir, tmp_path):
    from fobiped_fmu.interop.ssp import export_system_ssp
    from fobiped_fmu.loop.fmu_system import system_from_scenario

    with pytest.raises(SystemError_, match="system boundary"):
        export_system_ssp(system_from_scenario(load_scenario("two_link_fractional"), fmu_dir), tmp_path / "x.ssp")
    with pytest.raises(ScenarioError, match="experiment"):
        export_ssp("fopid_alpha_sweep", tmp_path / "x.ssp", fmu_dir=fmu_dir)


def test_cli_export_ssp(fmu_dir, tmp_path, capsys):
    out = tmp_path / "pid.ssp"
    rc = cli_main(["export-ssp", "two_link_fractional", str(out), "--fmu-dir", str(fmu_dir),
                   "--swap", "fopid=Pid2", "--param", "fopid.Kd=0.2", "--set", "time.stop=2.0"])
    assert rc == 0 and out.is_file()
    assert validate_ssp(out, SCHEMAS) == []
    comp = system_from_ssp(out, tmp_path / "unpacked").component("fopid")
    assert comp.fmu.name == "Pid2.fmu" and comp.parameters["Kd"] == 0.2
    assert 'stopTime="2.0"' in read_ssd(out).decode()
    assert cli_main(["export-ssp", "no_such_scenario", str(tmp_path / "y.ssp")]) == 2
    assert cli_main(["export-ssp", "two_link_fractional", str(tmp_path / "y.ssp"), "--swap", "Pid2"]) == 2
    assert "INSTANCE=FMU" in capsys.readouterr().err


# ---- the disturbance source -----------------------------------------------------------------------
def _source(sc, n, **kw):
    params = disturbance_parameters(sc.disturbances, n, **kw)
    mats = {}
    for key, v in params.items():
        if "[" in key:
            name, idx = key.split("[")
            j, k = (int(x) for x in idx.rstrip("]").split(","))
            mats.setdefault(name, np.zeros((n, 4)))[j - 1, k - 1] = v
    return DisturbanceSource(joints=n, **{k: tuple(map(tuple, v)) for k, v in mats.items()},
                             **{k: v for k, v in params.items() if "[" not in k})


def test_source_equals_the_scenario_bit_for_bit_on_the_grid():
    """Output at t_k (before step 0: d(t0); after step(t_k, h): d(t_{k+1})) = Scenario.d_ext(t_k)."""
    sc = load_scenario("two_link_fractional")
    src = _source(sc, 2, t0=sc.start, grid_step=sc.step)
    h = sc.step
    out = [src.outputs["d"].copy()]
    for k in range(sc.n_steps):
        out.append(src.step(sc.time_at(k), h, {})["d"].copy())
    ref = np.array([sc.d_ext(sc.time_at(k), 2) for k in range(sc.n_steps + 1)])
    assert np.array_equal(np.array(out), ref)
    assert ref[2000, 0] == 25.0 * math.cos(4.0) and ref[1999, 0] == 0.0 and ref[4000, 0] == 0.0
    assert ref[5000, 1] == 25.0 * math.sin(12.5)


def test_source_grid_absorbs_host_time_rounding():
    """libcosim's times: t_k = k ns / 1e9 and h = t_{k+1} - t_k in double. Snapped to the grid the
    windows switch on the same steps as the scenario; measured without the grid (t_k + h), the
    values differ from the scenario's by up to a few 1e-13 N m (never at an edge here)."""
    sc = load_scenario("two_link_fractional")
    src = _source(sc, 2, t0=0.0, grid_step=1e-3)
    raw = _source(sc, 2, t0=0.0, grid_step=0.0)
    ns = np.arange(sc.n_steps + 1, dtype=np.int64) * 1_000_000
    t = ns / 1e9
    got, got_raw = [], []
    for k in range(sc.n_steps):
        h = float(t[k + 1] - t[k])
        got.append(src.step(float(t[k]), h)["d"].copy())
        got_raw.append(raw.step(float(t[k]), h)["d"].copy())
    ref = np.array([sc.d_ext(sc.time_at(k), 2) for k in range(1, sc.n_steps + 1)])
    assert np.array_equal(np.array(got), ref)
    assert 0.0 < np.max(np.abs(np.array(got_raw) - ref)) < 1e-11


def test_source_parameters_checked():
    with pytest.raises(ParameterError, match="codes"):
        DisturbanceSource(joints=1, terms=1, kind=((3,),))
    with pytest.raises(ParameterError, match="non-finite"):
        DisturbanceSource(joints=1, terms=1, amplitude=((math.nan,),))
    with pytest.raises(ScenarioError, match="at most 4"):
        disturbance_parameters(load_scenario("two_link_fractional").disturbances * 5, 2)


# ---- the PID core ------------------------------------------------------------------------------
def test_pid_closed_form_on_a_ramp_error():
    """e = c t (q = q_d + c t): backward difference c exactly, trapezoid integral c t^2 / 2 exactly."""
    Kp, Kd, Ki = 40.0, 0.2, 15.0
    pid = Pid(Kp=Kp, Kd=Kd, Ki=Ki)
    c = np.array([0.3, -0.2])
    h = 1e-3
    for k in range(200):
        t = k * h
        qd, qdotd = np.array([0.1, -0.4]), np.array([0.5, 0.7])
        out = pid.step(t, h, {"q": qd + c * t, "q_d": qd, "qdot_d": qdotd, "impact_count": 0})
        de = c if k > 0 else 0.0 * c
        np.testing.assert_allclose(out["qdot_r"], qdotd - (Kp * c * t + Kd * de + Ki * c * t * t / 2),
                                   rtol=0, atol=1e-12)


def test_pid_is_the_fopid_at_alpha_one_and_rolls_back():
    pid, fop = Pid(Kp=30.0, Kd=0.5, Ki=10.0), Fopid(alpha=1.0, Kp=30.0, Kd=0.5, Ki=10.0)
    rng = np.random.default_rng(3)
    state = None
    for k in range(60):
        u = {"q": rng.normal(size=2), "q_d": rng.normal(size=2), "qdot_d": rng.normal(size=2),
             "impact_count": k // 20}
        a, b = pid.step(k * 1e-3, 1e-3, u), fop.step(k * 1e-3, 1e-3, u)
        assert np.array_equal(a["qdot_r"], b["qdot_r"])
        if k == 30:
            state = pid.get_state()
    assert state["block"] == "pid" and "alpha" not in {f for f in vars(pid.params)}
    again = Pid(Kp=30.0, Kd=0.5, Ki=10.0)
    again.set_state(state)
    pid.set_state(state)
    u = {"q": np.ones(2), "q_d": np.zeros(2), "qdot_d": np.zeros(2), "impact_count": 1}
    assert np.array_equal(again.step(0.031, 1e-3, u)["qdot_r"], pid.step(0.031, 1e-3, u)["qdot_r"])
    with pytest.raises(ParameterError):
        Pid(Kd=-1.0)


# ---- the ME-plant variant -------------------------------------------------------------------------
@pytest.mark.slow
def test_export_me_plant_variant(fmu_dir, tmp_path):
    """plant_form = "me": the package holds the FMI 3.0 ME plant; read back (an MeSystem), our master
    runs it and reproduces the scenario's own ME run under Jacobi (same components; the disturbance
    source is zero before t = 2 s like the external input it replaces): expected bit-identical,
    bound 1e-12 rad."""
    import subprocess
    import sys

    from fmpy import read_model_description

    from fobiped_fmu.cosim.me import MeSystem
    from fobiped_fmu.interop.engines import run_isolated

    out = tmp_path / "me.ssp"
    rc = cli_main(["export-ssp", "two_link_fractional", str(out), "--fmu-dir", str(fmu_dir),
                   "--set", "plant_form=me", "--set", "time.stop=1.5"])
    assert rc == 0
    assert validate_ssp(out, SCHEMAS) == []
    root = ET.fromstring(read_ssd(out))
    comps = {c.get("name"): c for c in root.find(q("ssd", "System")).find(q("ssd", "Elements"))}
    assert comps["plant"].get("source") == "resources/TwoLinkWalkerME.fmu"
    back = system_from_ssp(out, tmp_path / "unpacked")
    assert isinstance(back, MeSystem) and back.me == ("plant",)
    md = read_model_description(str(back.component("plant").fmu))
    assert md.fmiVersion.startswith("3.") and md.modelExchange is not None
    assert "substep" not in back.component("plant").parameters  # the CS plant's RK4 substep
    record = ["plant.q[1]", "plant.q[2]", "plant.impact_count"]
    # the package is written for a parallel engine (FSMC horizon 1): run both under Jacobi
    pkg = run_isolated("fobiped-jacobi", out, 1e-3, 1.5, record)
    # the scenario's own ME run, in a child process too (each run in a fresh process, like the package's)
    code = ("import sys, numpy as np, fobiped_fmu\n"
            "r = fobiped_fmu.run('two_link_fractional', overrides={'plant_form': 'me', 'time.stop': 1.5},\n"
            "                    algorithm='jacobi', fmu_dir=sys.argv[1])\n"
            "np.savez(sys.argv[2], q1=r.columns['plant.q[1]'], q2=r.columns['plant.q[2]'])\n")
    proc = subprocess.run([sys.executable, "-c", code, str(fmu_dir), str(tmp_path / "ref.npz")],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    ref = np.load(tmp_path / "ref.npz")
    assert pkg.columns["plant.impact_count"][-1] >= 1  # an impact inside the window
    for c, k in (("plant.q[1]", "q1"), ("plant.q[2]", "q2")):
        assert len(pkg.columns[c]) == len(ref[k])
        assert np.max(np.abs(pkg.columns[c] - ref[k])) <= 1e-12, c


def test_parameters_for_an_unknown_component_are_refused_before_any_fmu_is_built(tmp_path):
    """export_ssp(parameters={"nosuch": ...}) names the bad component and the package's components
    before any FMU is built (the FMU folder stays empty; before, about 14 s of building came first);
    with a latency the delay instances are components too."""
    fmu_dir = tmp_path / "fmus"
    fmu_dir.mkdir()
    with pytest.raises(SystemError_, match=r"unknown component\(s\) \['nosuch'\].*'fopid'.*'plant'"):
        export_ssp("two_link_fractional", tmp_path / "x.ssp", fmu_dir=fmu_dir, parameters={"nosuch": {"Kd": 1.0}})
    assert list(fmu_dir.iterdir()) == [] and not (tmp_path / "x.ssp").exists()
    from fobiped_fmu.loop.fmu_system import fmu_names
    sc = load_scenario("two_link_fractional", overrides={"cosim.latency": 1, "fsmc.horizon": 0})
    assert any(m.startswith("Delay") for m in fmu_names(sc).values())
