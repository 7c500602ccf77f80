"""FMI 3.0 Model Exchange plants (fobiped_fmu.fmi.fmi3) and the master's ME driver (cosim.me).

The FMUs come from build_fmus.py (conftest.fmu_dir). Physics is checked through the FMI interface:
fmpy's own ME simulation of the passive walker, energy and impact checks of tests/blocks/test_plant.py,
and the paper's two-link closed loop with the ME plant against the same loop with the CS plant.
"""

from __future__ import annotations

import math
import subprocess
import sys
import textwrap
import zipfile

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi3 import FMU3Model

from fobiped_fmu.fmi.fmi3.build import validate_me
from fobiped_fmu.blocks.plant import HybridPlant
from fobiped_fmu.blocks.robots import get_robot

FATAL = 4
# Passive gait of the two-link walker (paper parameters) on a 0.0504 rad slope: a fixed point of the
# step map (post-impact q1, qdot1, qdot2; q2 = -q1 - 2 slope), found with scipy's fsolve on
# HybridPlant.dynamics/reset_map integrated by DOP853 at rtol = atol = 1e-12 (residual 6e-16).
SLOPE = 0.0504
Q1, QD1, QD2 = 0.21714329367205334, -1.0854128896102242, -0.3945852632439673
PERIOD = 0.7327432898233871  # its step period (s), same computation
PASSIVE = {"slope": SLOPE, "q0[1]": Q1, "q0[2]": -Q1 - 2 * SLOPE, "qdot0[1]": QD1, "qdot0[2]": QD2}


_KEPT_CALLBACKS: list = []   # FMI callbacks kept for the process (fmpy's logger proxy)

def passive_cs_impacts(stop: float, h: float = 1e-3) -> np.ndarray:
    """Impact times of the CS plant core (RK4, 1 ms substeps, Brent location) from the same start."""
    plant = HybridPlant(get_robot("two_link", slope=SLOPE), q0=[Q1, -Q1 - 2 * SLOPE], qdot0=[QD1, QD2])
    times = []
    for k in range(round(stop / h)):
        before = plant.outputs["impact_count"]
        out = plant.step(k * h, h, {"tau": np.zeros(2), "d_ext": np.zeros(2)})
        if out["impact_count"] != before:
            times.append(out["last_impact_time"])
    return np.array(times)


@pytest.fixture(scope="module")
def me_paths(fmu_dir):
    return {name: fmu_dir / f"{name}.fmu" for name in ("TwoLinkWalkerME", "RabbitME")}


def test_me_fmus_validate(me_paths):
    for name, path in me_paths.items():
        assert validate_me(path) == [], name
        md = read_model_description(str(path))
        assert md.fmiVersion == "3.0" and md.modelExchange is not None and md.coSimulation is None
        names = {v.name for v in md.modelVariables}
        n = 2 if name == "TwoLinkWalkerME" else 5
        assert md.numberOfContinuousStates == 2 * n and md.numberOfEventIndicators == 2
        for out in ("impact_count", "stance_leg", "last_impact_time", "fallen", "H", "guard", "hip_x",
                    "hip_y", "q[1]", f"qdot[{n}]", f"p[{n}]", "kappa", "q0[1]", "qdot0[1]", "t0"):
            assert out in names, (name, out)
        assert "substep" not in names


def test_me_fmus_bundle_no_pythonfmu(me_paths):
    """The ME plants carry pythonfmu3 (their binary's Python side) and no copy of pythonfmu 0.7.0,
    and loading the wrapper imports no pythonfmu."""
    for name, path in me_paths.items():
        files = zipfile.ZipFile(path).namelist()
        assert not [f for f in files if f.startswith("resources/pythonfmu/")], name
        assert "resources/pythonfmu3/__init__.py" in files and "resources/fobiped_fmu/fmi/params.py" in files
    code = "import sys, fobiped_fmu.fmi.fmi3.model; print('pythonfmu' in sys.modules)"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.stdout.split() == ["False"], proc.stdout + proc.stderr


def test_build_after_loading_me_and_cs_fmus_in_process(fmu_dir, tmp_path):
    """A fresh Python instantiates an ME and a CS FMU (each puts its resources, with a copy of its
    pythonfmu(3) lacking the builder's binaries, in front of sys.path), then builds a CS and an ME
    FMU: both must carry their binary, validate, and run."""
    code = textwrap.dedent(f"""
        import sys
        from pathlib import Path
        from fmpy import extract, read_model_description, simulate_fmu
        from fmpy.fmi2 import FMU2Slave
        from fmpy.fmi3 import FMU3Model
        from fobiped_fmu.fmi.build import build_fmu, validate  # this checkout's package, as any host
        from fobiped_fmu.fmi.fmi3.build import build_me_fmu, validate_me
        assert "pythonfmu" not in sys.modules and "pythonfmu3" not in sys.modules
        fmus, out = Path(r"{fmu_dir}"), Path(r"{tmp_path}")
        me_md = read_model_description(str(fmus / "TwoLinkWalkerME.fmu"))
        me = FMU3Model(guid=me_md.guid, unzipDirectory=extract(str(fmus / "TwoLinkWalkerME.fmu")),
                       modelIdentifier="TwoLinkWalkerME", instanceName="me")
        me.instantiate(); me.enterInitializationMode(); me.exitInitializationMode()
        cs_md = read_model_description(str(fmus / "TwoLinkGait.fmu"))
        cs = FMU2Slave(guid=cs_md.guid, unzipDirectory=extract(str(fmus / "TwoLinkGait.fmu")),
                       modelIdentifier="TwoLinkGait", instanceName="cs")
        cs.instantiate(); cs.setupExperiment(startTime=0.0); cs.enterInitializationMode()
        cs.exitInitializationMode(); cs.doStep(0.0, 1e-3)
        import pythonfmu, pythonfmu3
        print("copies:", "resources" in Path(pythonfmu.__file__).parts, "resources" in Path(pythonfmu3.__file__).parts)
        cs_new, me_new = build_fmu("TwoLinkGait", out), build_me_fmu("TwoLinkWalkerME", out)
        print("problems:", validate(cs_new), validate_me(me_new))
        res = simulate_fmu(str(cs_new), stop_time=0.01, output_interval=1e-3)
        res_me = simulate_fmu(str(me_new), fmi_type="ModelExchange", stop_time=0.01, output=["q[1]"])
        print("runs:", len(res) >= 10, len(res_me) >= 2)
        cs.terminate(); cs.freeInstance(); me.terminate(); me.freeInstance()
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    lines = [line for line in proc.stdout.splitlines() if line.startswith(("copies:", "problems:", "runs:"))]
    # the situation under test did arise: this process imports both pythonfmus from FMU resources
    assert lines == ["copies: True True", "problems: [] []", "runs: True True"], proc.stdout + proc.stderr


def test_fmpy_simulate_passive_gait(me_paths):
    """fmpy's simulate_fmu (Model Exchange, CVode at its default tolerance) walks the passive gait."""
    from fmpy import simulate_fmu

    r = simulate_fmu(str(me_paths["TwoLinkWalkerME"]), fmi_type="ModelExchange", start_values=PASSIVE,
                     stop_time=3.0, output=["impact_count", "last_impact_time", "H", "fallen"])
    assert int(r["impact_count"][-1]) == 4 and not r["fallen"].any()
    t_me = np.unique(r["last_impact_time"])[1:]
    t_cs = passive_cs_impacts(3.0)
    assert len(t_me) == len(t_cs) == 4
    p_me, p_cs = np.diff(np.r_[0.0, t_me]), np.diff(np.r_[0.0, t_cs])
    print(f"\nperiods fmpy ME (CVode rtol 1e-5): {p_me}\nperiods CS plant (RK4 1 ms): {p_cs}\n"
          f"fixed point: {PERIOD}")
    assert np.abs(p_cs - PERIOD).max() < 1e-8       # RK4 + Brent on the fixed point
    assert np.abs(p_me - p_cs).max() < 2e-5         # CVode at rtol = 1e-5
    assert np.ptp(p_me) < 2e-5                      # a steady sequence of impacts


# ---- the driver on its own: energy and impact checks through the FMI interface ------------------
class Driven:
    """An ME plant behind cosim.me.MeDriver, stepped by hand."""

    def __init__(self, path, params: dict, **options):
        from fobiped_fmu.cosim.me import MeDriver, read_me_info

        self.info = read_me_info(path)
        md = self.info.model_description
        self.dir = extract(str(path))
        self.drv = MeDriver(md.guid, self.dir, md.coSimulation.modelIdentifier, "plant", log=[], **options)
        self.drv.instantiate()
        self.drv.setupExperiment(startTime=0.0)
        self.drv.enterInitializationMode()
        for k, v in params.items():
            self.drv.setReal([self.info.variables[k].vr], [v])
        self.drv.exitInitializationMode()

    def real(self, *names):
        return np.array(self.drv.getReal([self.info.variables[n].vr for n in names]))

    def integer(self, name):
        import ctypes

        buf = (ctypes.c_int * 1)()
        vrs = (ctypes.c_uint * 1)(self.info.variables[name].vr)
        assert self.drv.dll.fmi2GetInteger(None, vrs, 1, buf) == 0
        return int(buf[0])

    def close(self):
        self.drv.terminate()
        self.drv.freeInstance()


def test_me_energy_and_impacts(me_paths):
    """tau = 0: H constant between events (driver rtol 1e-10); post-impact swing-foot velocity zero;
    impact_count up by exactly one per impact (events where the FMU applied the impact map)."""
    d = Driven(me_paths["TwoLinkWalkerME"], PASSIVE)
    model = get_robot("two_link", slope=SLOPE)
    h = 0.01
    H_seg, drifts, counts = [], [], [d.integer("impact_count")]
    for k in range(200):
        d.drv.integrate(k * h, (k + 1) * h)
        H = float(d.real("H")[0])
        c = d.integer("impact_count")
        if c != counts[-1]:
            assert c == counts[-1] + 1
            drifts.append(np.ptp(H_seg))
            H_seg = []
        counts.append(c)
        H_seg.append(H)
    impacts = [t for t, changed in d.drv.event_log if changed]
    assert counts[-1] == len(impacts) == 2  # 2 s of a 0.733 s gait
    np.testing.assert_allclose(np.diff(np.r_[0.0, impacts]), PERIOD, atol=1e-9)
    assert max(drifts) < 1e-7 * 153.0  # H ~ 153 J
    # at the first impact, through the FMU: the state just before (10 ns) is on the guard, the state
    # just after is the impact map of it, whose new stance foot is at rest (floating-base velocity)
    d2 = Driven(me_paths["TwoLinkWalkerME"], PASSIVE)
    eps = 1e-8
    d2.drv.integrate(0.0, impacts[0] - eps)
    qm, qdm = d2.real("q[1]", "q[2]"), d2.real("qdot[1]", "qdot[2]")
    assert d2.integer("impact_count") == 0 and 0.0 < d2.real("guard")[0] < 1e-7
    d2.drv.integrate(impacts[0] - eps, impacts[0] + eps)
    assert d2.integer("impact_count") == 1
    qp, qdp = d2.real("q[1]", "q[2]"), d2.real("qdot[1]", "qdot[2]")
    res = model.impact(qm, qdm)
    np.testing.assert_allclose(qp, res.q_plus, atol=1e-7)
    np.testing.assert_allclose(qdp, res.qdot_plus, atol=1e-6)
    v_new_stance = model.swing_foot_jacobian(qm) @ res.qe_dot_plus[:2] + res.qe_dot_plus[2:]
    assert np.abs(v_new_stance).max() < 1e-12
    assert model.guard_rate(qp, qdp) > 0.0  # the old stance foot lifts off
    assert d2.integer("stance_leg") == 2
    d.close()
    d2.close()


def test_me_fmu_state_rollback(me_paths):
    d = Driven(me_paths["TwoLinkWalkerME"], PASSIVE)
    d.drv.integrate(0.0, 0.5)
    s = d.drv.getFMUstate()
    d.drv.integrate(0.5, 1.1)  # across the first impact
    first = d.real("q[1]", "q[2]", "p[1]", "p[2]")
    c1 = d.integer("impact_count")
    d.drv.setFMUstate(s)
    assert d.integer("impact_count") == 0
    d.drv.integrate(0.5, 1.1)
    assert c1 == d.integer("impact_count") == 1
    np.testing.assert_array_equal(first, d.real("q[1]", "q[2]", "p[1]", "p[2]"))
    d.drv.freeFMUstate(s)
    d.close()


def test_rabbit_me_derivatives_are_the_core(me_paths):
    """RabbitME evaluates HybridPlant.dynamics itself (same code, same floats)."""
    import ctypes

    d = Driven(me_paths["RabbitME"], {"kappa": 0.1, "tau[1]": 3.0, "d_ext[5]": -2.0})
    core = HybridPlant(get_robot("rabbit"), kappa=0.1)
    x = np.concatenate([core.outputs["q"], core.outputs["p"]])
    dx = np.zeros(10)
    d.drv._fmu.fmi3GetContinuousStateDerivatives(d.drv._c, dx.ctypes.data_as(ctypes.POINTER(ctypes.c_double)), 10)
    f = core.model.B @ np.array([3.0, 0, 0, 0]) + np.array([0, 0, 0, 0, -2.0])
    np.testing.assert_array_equal(dx, core.dynamics(x, f))
    d.close()


# ---- errors: status and message --------------------------------------------------------------
def _instance(path, messages):
    md = read_model_description(str(path))
    fmu = FMU3Model(guid=md.guid, unzipDirectory=extract(str(path)), modelIdentifier=md.modelExchange.modelIdentifier,
                    instanceName="bad")

    def log(env, status, category, message):
        messages.append((int(status), message.decode()))

    fmu.instantiate(logMessage=log)
    return fmu, {v.name: v.valueReference for v in md.modelVariables}


def test_me_bad_parameter_and_input(me_paths):
    from fmpy.fmi1 import FMICallException

    msgs: list = []
    fmu, vr = _instance(me_paths["TwoLinkWalkerME"], msgs)
    fmu.enterInitializationMode()
    with pytest.raises(FMICallException) as exc:   # outside its range (docs/ranges.md): refused by the setter
        fmu.setFloat64([vr["a"]], [-0.5])
    assert exc.value.status == FATAL
    assert any(st == 3 and "parameter a = -0.5 is outside (0, 100] (a length (m))" in m for st, m in msgs), msgs
    assert fmu.getFloat64([vr["a"]]) == [0.5]      # not taken: initialisation succeeds
    fmu.exitInitializationMode()
    with pytest.raises(FMICallException) as exc:   # an input outside its port's range: refused, not taken
        fmu.setFloat64([vr["tau[1]"]], [1e300])
    assert exc.value.status == FATAL
    assert any(st == 3 and "input tau[1] = 1e+300 is outside |x| <= 1e+06 (a torque (N.m))" in m for st, m in msgs), msgs
    assert fmu.getFloat64([vr["tau[1]"]]) == [0.0]
    fmu.freeInstance()

    msgs.clear()
    fmu, vr = _instance(me_paths["TwoLinkWalkerME"], msgs)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    with pytest.raises(FMICallException) as exc:
        fmu.setFloat64([vr["tau[2]"]], [math.nan])
    assert exc.value.status == FATAL
    assert any(st == 3 and "non-finite input: tau[2] = nan" in m for st, m in msgs), msgs
    assert fmu.getFloat64([vr["tau[2]"]]) == [0.0]  # the bad value was not taken
    fmu.freeInstance()
    # the host survived both (pythonfmu3's double release compensated): a fresh instance works
    fmu, vr = _instance(me_paths["TwoLinkWalkerME"], msgs)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    assert fmu.getInt32([vr["impact_count"]]) == [0]
    fmu.freeInstance()


def _cs_instance(path, messages):
    """A CS FMU through fmpy's FMU2Slave, its log messages into ``messages`` as (status, text)."""
    import ctypes

    from fmpy.fmi1 import calloc, free
    from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                           fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
    from fmpy.logging import addLoggerProxy

    md = read_model_description(str(path))
    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(lambda env, inst, st, cat, msg: messages.append((int(st), (msg or b"").decode())))
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    addLoggerProxy(ctypes.byref(cb))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path)), modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName="bad")
    fmu.instantiate(callbacks=cb, loggingOn=True)
    _KEPT_CALLBACKS.append(cb)  # fmpy's logger proxy may call the last registered logger at any time
    return fmu, {v.name: v for v in md.modelVariables}


def test_cs_and_me_plants_share_parameter_table_and_state_document(fmu_dir, me_paths):
    """fmi.params.ParameterTable and state_document behind both wrappers: the co-simulation plant
    (values in a list by value reference) and the Model Exchange plant (a dict by name) report the
    same changed parameters (the serialised state's core_overrides, from which each builds its
    core) and refuse a changed fixed parameter with the same message, keeping the value."""
    import json

    from fmpy.fmi1 import FMICallException

    changed = {"slope": SLOPE, "q0[1]": Q1, "stance_leg0": 2}  # a Real, a vector element, an Integer
    docs, refusals = {}, {}
    for form in ("cs", "me"):
        msgs: list = []
        if form == "cs":
            fmu, var = _cs_instance(fmu_dir / "TwoLinkWalker.fmu", msgs)
            set_real, set_int, get_real = fmu.setReal, fmu.setInteger, fmu.getReal
            fmu.setupExperiment(startTime=0.0)
            fmu.enterInitializationMode()
        else:
            fmu, vrs = _instance(me_paths["TwoLinkWalkerME"], msgs)
            var = {v.name: v for v in read_model_description(str(me_paths["TwoLinkWalkerME"])).modelVariables}
            set_real, set_int, get_real = fmu.setFloat64, fmu.setInt32, fmu.getFloat64
            fmu.enterInitializationMode()
        for name, value in changed.items():
            (set_int if isinstance(value, int) else set_real)([var[name].valueReference], [value])
        fmu.exitInitializationMode()
        state = fmu.getFMUstate() if form == "cs" else fmu.getFMUState()
        blob = fmu.serializeFMUstate(state) if form == "cs" else fmu.serializeFMUState(state)
        docs[form] = json.loads(bytes(blob).decode())
        a = [var["a"].valueReference]
        with pytest.raises(FMICallException) as exc:
            set_real(a, [0.6])
        assert exc.value.status == FATAL
        refusals[form] = [m for st, m in msgs if st == 3]
        assert get_real(a) == [0.5]  # refused: unchanged
        set_real(a, [0.5])  # the value it holds: accepted (OK) after initialisation
        (fmu.freeFMUstate if form == "cs" else fmu.freeFMUState)(state)
        fmu.terminate()
        fmu.freeInstance()
    q0_2 = float(var["q0[2]"].start)  # the untouched element keeps its default
    want = {"slope": SLOPE, "q0": [Q1, q0_2], "stance_leg": 2}  # stance_leg0: field stance_leg
    assert docs["cs"]["core_overrides"] == docs["me"]["core_overrides"] == want, docs
    assert docs["cs"]["format"] == docs["me"]["format"] == 1
    assert set(docs["me"]) - set(docs["cs"]) == {"time", "x"} and set(docs["cs"]) <= set(docs["me"])
    text = "parameter a = 0.6 cannot be changed after initialisation (fixed)"
    assert refusals["cs"] == [f"TwoLinkWalker (bad): {text}"], refusals  # CS: after its label, once
    # ME: after its label (then once more by its Float64 accessor, fmi.params.real_accessors)
    assert refusals["me"][0] == f"TwoLinkWalkerME (bad): {text}" and all(text in m for m in refusals["me"]), refusals


# ---- closed loop: the paper's two-link scenario with the ME plant against the CS plant --------
def _loop(fmu_dir, stop: float, form: str, algorithm: str = "gauss-seidel"):
    from fobiped_fmu.cosim import Master
    from fobiped_fmu.scenario.file import load_scenario
    from fobiped_fmu.loop.fmu_system import system_from_scenario

    sc = load_scenario("two_link_fractional", {"time.stop": stop, "plant_form": form})
    system = system_from_scenario(sc, fmu_dir)
    with Master(system, step=sc.step, t0=sc.start, algorithm=algorithm) as master:
        return master.run(sc.stop)


def _compare(fmu_dir, stop, algorithm="gauss-seidel"):
    cs, me = _loop(fmu_dir, stop, "cs", algorithm), _loop(fmu_dir, stop, "me", algorithm)
    t_cs = np.unique(cs.columns["plant.last_impact_time"])
    t_me = np.unique(me.columns["plant.last_impact_time"])
    assert len(t_cs) == len(t_me) >= round(stop)  # one impact a second (plus t0)
    dt = np.abs(t_cs - t_me).max()
    dq = max(np.abs(cs.columns[f"plant.q[{i}]"] - me.columns[f"plant.q[{i}]"]).max() for i in (1, 2))
    print(f"\n{stop} s {algorithm}: impacts {t_me[1:]}; max |dt_impact| = {dt:.3g} s, max |dq| = {dq:.3g} rad")
    np.testing.assert_array_equal(cs.columns["plant.impact_count"], me.columns["plant.impact_count"])
    # with the scenarios' loop (Tf, Phi) max |dq| measured 3.9e-6 rad over 10 s (Gauss-Seidel) and
    # 3.3e-6 over 3 s (event-sync), impact times within 1.4e-9 s: the RK4 plant's and DOP853's
    # integration errors carried through the impacts; 3 s Gauss-Seidel stays under 1e-6
    assert dt < 1e-6 and dq < (1e-6 if stop <= 3.0 and algorithm == "gauss-seidel" else 1e-5)


@pytest.mark.slow
def test_closed_loop_me_matches_cs(fmu_dir):
    _compare(fmu_dir, 3.0)


@pytest.mark.slow
def test_closed_loop_me_matches_cs_10s(fmu_dir):
    _compare(fmu_dir, 10.0)
    _compare(fmu_dir, 3.0, "event-sync")


def test_cs_and_me_plants_carry_the_same_min_max(fmu_dir, me_paths):
    """The ranges (docs/ranges.md) as FMI min/max, the same in both kinds: closed finite bounds
    only (a length's (0, 100] has a max and no min), start values inside."""
    for cs, me in (("TwoLinkWalker", "TwoLinkWalkerME"), ("Rabbit", "RabbitME")):
        got = {}
        for form, path in (("cs", fmu_dir / f"{cs}.fmu"), ("me", me_paths[me])):
            md = read_model_description(str(path))
            got[form] = {v.name: (v.min, v.max) for v in md.modelVariables
                         if v.causality in ("input", "parameter") and v.name != "substep"}
            for v in md.modelVariables:
                if v.min is not None and v.start is not None:
                    assert float(v.min) <= float(v.start) <= float(v.max if v.max is not None else "inf"), v.name
        assert got["cs"] == got["me"]
        assert got["cs"]["tau[1]"] == ("-1000000.0", "1000000.0") and got["cs"]["kappa"] == ("-10.0", "10.0")
        assert got["cs"]["g"] == (None, "100.0") and got["cs"]["stance_leg0"] == ("1", "2")
