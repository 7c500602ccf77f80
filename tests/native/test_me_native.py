"""The native plants as FMI 2.0 Model Exchange FMUs (the same FMU as their co-simulation interface;
c/include/fob_me.h, the ME part of kernels/hybrid_plant.c, the ME calls of fmi2/fob_fmi2.c).

Physics through fmpy's own ME simulation (CVode) of the passive walker, against the CS plant core and
the step map's fixed point with tests/fmi/test_me.py's tolerances, and (slow) against the pythonfmu3
ME plant TwoLinkWalkerME in the same fmpy run; the fall indicator and the fall latched in Event Mode
only; errors (NaN state, NaN input, wrong call order) as statuses with messages; the co-simulation
interface of the same FMU unchanged (the harness's kernel, bit for bit).
"""

from __future__ import annotations

import ctypes
import math
import subprocess
import sys

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Model, FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, calloc, free)

from fobiped_fmu.blocks.plant import HybridPlant
from fobiped_fmu.blocks.robots import get_robot
from fobiped_fmu.native.build import build_native
from fobiped_fmu.native.harness import NativeCore

from .conftest import REPO

OK, WARNING, DISCARD, ERROR = 0, 1, 2, 3
# the passive gait of tests/fmi/test_me.py: a fixed point of the step map (post-impact q1, qdot1,
# qdot2; q2 = -q1 - 2 slope) and its period
SLOPE = 0.0504
Q1, QD1, QD2 = 0.21714329367205334, -1.0854128896102242, -0.3945852632439673
PERIOD = 0.7327432898233871
# passive: the torque inputs are set to 0 explicitly, since the FMU's declared start values are the
# default loop's t0 torque (issue 25, fobiped_fmu.loop.starts; tau[1] ~ -204 N m), not 0
PASSIVE = {"slope": SLOPE, "q0[1]": Q1, "q0[2]": -Q1 - 2 * SLOPE, "qdot0[1]": QD1, "qdot0[2]": QD2,
           "tau[1]": 0.0, "tau[2]": 0.0}
FIXED_POINT = np.array([Q1, -Q1 - 2 * SLOPE, QD1, QD2])


@pytest.fixture(scope="module")
def plants(tmp_path_factory):
    """The two native plant FMUs, built from the current sources (only these two: ~15 s)."""
    dest = tmp_path_factory.mktemp("native_me")
    return {name: build_native(name, dest) for name in ("TwoLinkWalker", "Rabbit")}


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


class MeFmu:
    """A native FMU instantiated for Model Exchange (fmpy's FMU2Model), every log message kept."""

    def __init__(self, path, instance_name="me"):
        self.md = read_model_description(str(path))
        self.dir = extract(str(path))
        self.var = {v.name: v for v in self.md.modelVariables}
        self.vr = {n: v.valueReference for n, v in self.var.items()}
        self.nx, self.nz = self.md.numberOfContinuousStates, self.md.numberOfEventIndicators
        self.log = []

        def logger(env, name, status, category, message):
            self.log.append((status, (message or b"").decode()))

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(logger)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self.callbacks = cb
        self.fmu = FMU2Model(guid=self.md.guid, unzipDirectory=self.dir,
                             modelIdentifier=self.md.modelExchange.modelIdentifier, instanceName=instance_name)
        self.fmu.instantiate(callbacks=cb)

    def init(self, params=None):
        f = self.fmu
        f.setupExperiment(startTime=0.0)
        f.enterInitializationMode()
        for name, value in (params or {}).items():
            if self.var[name].type == "Integer":
                f.setInteger([self.vr[name]], [int(value)])
            else:
                f.setReal([self.vr[name]], [float(value)])
        f.exitInitializationMode()
        info = f.newDiscreteStates()
        assert info[0] is False or info[0] == 0   # newDiscreteStatesNeeded
        f.enterContinuousTimeMode()

    def x(self):
        buf = (ctypes.c_double * self.nx)()
        self.fmu.getContinuousStates(buf, self.nx)
        return np.array(buf[:])

    def set_x(self, x):
        self.fmu.setContinuousStates((ctypes.c_double * self.nx)(*x), self.nx)

    def dx(self):
        buf = (ctypes.c_double * self.nx)()
        self.fmu.getDerivatives(buf, self.nx)
        return np.array(buf[:])

    def z(self):
        buf = (ctypes.c_double * self.nz)()
        self.fmu.getEventIndicators(buf, self.nz)
        return np.array(buf[:])

    def real(self, *names):
        return np.array(self.fmu.getReal([self.vr[n] for n in names]))

    def integer(self, name):
        return self.fmu.getInteger([self.vr[name]])[0]

    def boolean(self, name):
        return bool(self.fmu.getBoolean([self.vr[name]])[0])

    def messages(self, status):
        return [m for st, m in self.log if st == status]

    def free(self):
        self.fmu.freeInstance()


def _status(exc_info):
    return exc_info.value.status


def _raw(dll, name, *argtypes):
    """An FMI function fmpy's class does not wrap, with its argument types (a bare ctypes call
    would pass the instance pointer as a C int)."""
    fn = getattr(dll, name)
    fn.argtypes, fn.restype = [ctypes.c_void_p, *argtypes], ctypes.c_int
    return fn


# ---- the model description ----------------------------------------------------------------------
@pytest.mark.parametrize("model,n", [("TwoLinkWalker", 2), ("Rabbit", 5)])
def test_model_exchange_beside_co_simulation(plants, model, n):
    """One FMU, both interfaces: <ModelExchange> and <CoSimulation> with the same modelIdentifier;
    x = (q, p) (the CS outputs), der(x) as local variables after every CS variable, two event
    indicators, ModelStructure/Derivatives; fmpy's validation (model structure included) is clean."""
    from fmpy.validation import validate_fmu
    path = plants[model]
    assert validate_fmu(str(path)) == []
    md = read_model_description(str(path))
    assert md.modelExchange.modelIdentifier == md.coSimulation.modelIdentifier == model
    assert md.modelExchange.needsCompletedIntegratorStep and md.modelExchange.canGetAndSetFMUstate
    assert md.numberOfContinuousStates == 2 * n and md.numberOfEventIndicators == 2
    states = [u.variable.derivative.name for u in md.derivatives]
    assert states == [f"q[{i}]" for i in range(1, n + 1)] + [f"p[{i}]" for i in range(1, n + 1)]
    ders = [u.variable for u in md.derivatives]
    assert [d.name for d in ders] == [f"der({s})" for s in states]
    assert all(d.causality == "local" and d.variability == "continuous" for d in ders)
    cs_vrs = [v.valueReference for v in md.modelVariables if v not in ders]
    assert sorted(d.valueReference for d in ders) == list(range(max(cs_vrs) + 1, max(cs_vrs) + 1 + 2 * n))
    assert cs_vrs == list(range(len(cs_vrs)))             # the CS variables keep 0..N-1
    assert md.defaultExperiment.tolerance == "1e-06"       # as the pythonfmu3 ME plant's


# ---- physics: the passive gait in fmpy's CVode ---------------------------------------------------
def _passive_me_run(path, stop=3.0, **kw):
    """fmpy's simulate_fmu (ModelExchange, CVode at the FMU's tolerance 1e-6) on our own instance;
    after every step (events handled) the state after each new impact is recorded."""
    f = MeFmu(path)
    after = []

    def step_finished(time, recorder):
        if f.integer("impact_count") != len(after):
            after.append((time, f.real("q[1]", "q[2]", "qdot[1]", "qdot[2]")))
        return True

    r = simulate_fmu(str(path), fmi_type="ModelExchange", start_values=PASSIVE, stop_time=stop, fmu_instance=f.fmu,
                     step_finished=step_finished, output=["impact_count", "last_impact_time", "H", "fallen"], **kw)
    f.free()
    return r, after


def test_passive_gait_in_fmpy_cvode(plants):
    """The native ME plant in fmpy's CVode walks the passive gait as the CS plant does: 4 impacts in
    3 s, periods within 2e-5 s of the CS plant's (tests/fmi/test_me.py's tolerance for CVode), the
    state after each impact on the step map's fixed point.

    Measured (rtol 1e-6): periods 0.73274381, 0.73275025, 0.73274725, 0.73274606 s (the CS plant:
    0.7327433 s each, fixed point 0.7327433); max |state after an impact - fixed point| 1.6e-5 (q in
    rad, qdot in rad/s); 0.2 s wall, against 3.7 s for the pythonfmu3 ME plant."""
    r, after = _passive_me_run(plants["TwoLinkWalker"])
    assert int(r["impact_count"][-1]) == 4 and not r["fallen"].any()
    t_me = np.unique(r["last_impact_time"])[1:]
    t_cs = passive_cs_impacts(3.0)
    assert len(t_me) == len(t_cs) == len(after) == 4
    np.testing.assert_array_equal([t for t, _ in after], t_me)   # bookkeeping at the event time
    p_me, p_cs = np.diff(np.r_[0.0, t_me]), np.diff(np.r_[0.0, t_cs])
    dev = max(np.abs(x - FIXED_POINT).max() for _, x in after)
    print(f"\nperiods native ME (CVode rtol 1e-6): {p_me}\nperiods CS plant (RK4 1 ms): {p_cs}\n"
          f"max |x+ - fixed point| = {dev:.3g}")
    assert np.abs(p_cs - PERIOD).max() < 1e-8
    assert np.abs(p_me - p_cs).max() < 2e-5
    assert np.ptp(p_me) < 2e-5
    # CVode's error at rtol 1e-6 carried through the impact map: 1.6e-5 measured; 1e-4 is a bound
    # that still fails for a wrong impact map (the fixed point's velocities are ~0.4-1.1 rad/s)
    assert dev < 1e-4
    # H is constant between impacts (no torque, kappa 0): CVode's drift only
    H = np.asarray(r["H"])
    assert np.ptp(H) / abs(H[0]) < 1e-4


@pytest.mark.slow
def test_passive_gait_equals_pythonfmu3_me_plant(plants, tmp_path):
    """The same fmpy run of the pythonfmu3 ME plant (TwoLinkWalkerME, FMI 3.0) and of the native ME
    plant (FMI 2.0): the same impact times and states but for round-off (the impact map's LU is not
    numpy's LAPACK, docs/model-exchange.md). Measured: impact times 4.8e-14 s apart, q 2.3e-13 rad,
    p 2.4e-12 kg m2/s, H 2.5e-12 J over 3 s."""
    proc = subprocess.run([sys.executable, str(REPO / "build_fmus.py"), "--dest", str(tmp_path), "--fmus", "python",
                           "TwoLinkWalkerME"], capture_output=True, text=True, cwd=REPO, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    out = ["impact_count", "last_impact_time", "H", "q[1]", "q[2]", "p[1]", "p[2]"]
    nat = simulate_fmu(str(plants["TwoLinkWalker"]), fmi_type="ModelExchange", start_values=PASSIVE,
                       stop_time=3.0, output=out)
    py = simulate_fmu(str(tmp_path / "TwoLinkWalkerME.fmu"), fmi_type="ModelExchange", start_values=PASSIVE,
                      stop_time=3.0, output=out)
    assert len(nat) == len(py) and int(nat["impact_count"][-1]) == int(py["impact_count"][-1]) == 4
    np.testing.assert_array_equal(nat["impact_count"], py["impact_count"])
    diffs = {n: float(np.abs(nat[n] - py[n]).max()) for n in out[1:]}
    print("\nnative ME - pythonfmu3 ME:", diffs)
    np.testing.assert_allclose(np.unique(nat["last_impact_time"]), np.unique(py["last_impact_time"]), rtol=0,
                               atol=1e-11)
    # round-off differences at the impact map (a few ulps) carried by CVode: 1e-9 leaves a factor of
    # ~400 above the measured 2.4e-12 and fails on any real difference in the model
    assert max(diffs.values()) < 1e-9


# ---- the fall ------------------------------------------------------------------------------------
TRIAL = [1.3, -2.6, 0.0, 0.0]   # legs splayed: the hip far below fall_height (a solver's trial point)


def test_fall_indicator_latches_only_in_event_mode(plants):
    """fall_indicator = hip height - fall_height (HybridPlant.hip_margin); a trial state past the fall
    changes no discrete state (outputs are functions of x); the fall is taken in Event Mode, with a
    warning naming the reason and terminateSimulation; afterwards x is frozen and der(x) = 0."""
    f = MeFmu(plants["TwoLinkWalker"])
    f.init()
    core = HybridPlant(get_robot("two_link"))
    x0 = f.x()
    np.testing.assert_array_equal(x0, np.r_[core.outputs["q"], core.outputs["p"]])
    z0 = f.z()
    assert z0[1] == core.hip_margin(x0.tolist())         # the same function, the same floats
    f.set_x(TRIAL)
    z = f.z()
    assert z[1] == core.hip_margin(TRIAL) and z[1] < -0.3   # -0.333 m
    assert not f.boolean("fallen")                        # reading latched nothing
    f.set_x(x0)                                           # the solver goes back
    assert np.abs(f.dx()).max() > 1e-6 and f.real("q[1]")[0] == x0[0]
    f.set_x(TRIAL)
    f.fmu.enterEventMode()
    info = f.fmu.newDiscreteStates()
    assert bool(info[1]) and not bool(info[3])            # terminateSimulation, x not re-initialised
    assert f.boolean("fallen")
    warn = f.messages(WARNING)
    assert len(warn) == 1 and "fallen" in warn[0] and "hip height" in warn[0], f.log
    f.fmu.enterContinuousTimeMode()
    f.set_x(x0)                                           # a fallen plant ignores x
    np.testing.assert_array_equal(f.x(), TRIAL)
    assert not f.dx().any()
    f.free()


def test_fall_ends_an_fmpy_run(plants):
    """No impact accepted (min_swing_ahead = 10 m): the walker tips over its stance foot, and the
    fall_indicator's zero (hip height = fall_height) ends fmpy's run (terminateSimulation) with the
    fall warning, at the instant the CS plant core falls (within its 1 ms step and CVode's error).
    Measured: t = 1.0531113 s (CVode rtol 1e-6; 1.0531121 at 1e-8), the CS core in its step ending at
    1.054 s; the hip 4e-14 m below fall_height at the located event."""
    params = {**PASSIVE, "min_swing_ahead": 10.0}
    f = MeFmu(plants["TwoLinkWalker"])
    r = simulate_fmu(str(plants["TwoLinkWalker"]), fmi_type="ModelExchange", fmu_instance=f.fmu,
                     start_values=params, stop_time=5.0, output=["impact_count", "hip_y"])
    fallen = f.boolean("fallen")
    warn = f.messages(WARNING)
    f.free()
    assert fallen and len(warn) == 1 and "below fall_height" in warn[0], warn
    assert int(r["impact_count"][-1]) == 0 and r["time"][-1] < 5.0
    fh = float(f.var["fall_height"].start)   # the FMU's default (the core's own default depends on the slope)
    plant = HybridPlant(get_robot("two_link", slope=SLOPE), q0=[Q1, -Q1 - 2 * SLOPE], qdot0=[QD1, QD2],
                        min_swing_ahead=10.0, fall_height=fh)
    k = 0
    while not plant.outputs["fallen"] and k < 5000:
        plant.step(k * 1e-3, 1e-3, {"tau": np.zeros(2), "d_ext": np.zeros(2)})
        k += 1
    assert "below fall_height" in plant.fall_reason
    t_fall = float(r["time"][-1])
    print(f"\nfall: native ME (CVode) at t = {t_fall!r} s, CS core in the step ending at {k * 1e-3:.3f} s")
    assert (k - 1) * 1e-3 - 1e-4 <= t_fall <= k * 1e-3 + 1e-4, (t_fall, k)


# ---- errors --------------------------------------------------------------------------------------
def test_nan_state_is_an_error_and_nan_input_a_discard(plants):
    """A non-finite continuous state is fmi2Error naming the element, the state kept and the
    instance usable; a non-finite input makes fmi2GetDerivatives fmi2Discard naming it."""
    f = MeFmu(plants["TwoLinkWalker"])
    f.init(PASSIVE)
    x0 = f.x()
    with pytest.raises(FMICallException) as exc:
        f.set_x([x0[0], x0[1], math.nan, x0[3]])
    assert _status(exc) == ERROR
    assert any("non-finite continuous state: p[1] = nan" in m for m in f.messages(ERROR)), f.log
    np.testing.assert_array_equal(f.x(), x0)
    dx = f.dx()
    assert np.all(np.isfinite(dx)) and dx[0] == QD1      # der(q) = qdot at the start
    f.fmu.setReal([f.vr["tau[2]"]], [math.inf])
    with pytest.raises(FMICallException) as exc:
        f.dx()
    assert _status(exc) == DISCARD
    assert any("non-finite input: tau[2] = inf" in m for m in f.messages(DISCARD)), f.log
    f.fmu.setReal([f.vr["tau[2]"]], [0.0])
    np.testing.assert_array_equal(f.dx(), dx)
    f.free()


def test_wrong_call_order_and_interface_are_errors(plants):
    """Calls outside their mode, a co-simulation call on an ME instance and an ME call on a CS
    instance: fmi2Error with a message naming the call; the instance stays usable."""
    f = MeFmu(plants["TwoLinkWalker"])
    f.fmu.setupExperiment(startTime=0.0)
    f.fmu.enterInitializationMode()
    f.fmu.exitInitializationMode()                        # -> Event Mode
    with pytest.raises(FMICallException) as exc:
        f.set_x(f.x())                                    # only in Continuous-Time Mode
    assert _status(exc) == ERROR and "fmi2SetContinuousStates: not allowed in Event Mode" in f.log[-1][1]
    with pytest.raises(FMICallException):
        f.fmu.completedIntegratorStep()
    dll = f.fmu.dll
    do_step = _raw(dll, "fmi2DoStep", ctypes.c_double, ctypes.c_double, ctypes.c_int)
    assert do_step(f.fmu.component, 0.0, 1e-3, 1) == ERROR
    assert "fmi2DoStep" in f.log[-1][1] and "Model Exchange" in f.log[-1][1]
    f.fmu.newDiscreteStates()
    f.fmu.enterContinuousTimeMode()
    with pytest.raises(FMICallException):
        f.fmu.newDiscreteStates()                         # only in Event Mode
    with pytest.raises(FMICallException):
        f.fmu.setReal([f.vr["a"]], [0.6])                 # a parameter, not in Continuous-Time Mode
    with pytest.raises(FMICallException):
        f.fmu.setReal([f.vr["der(q[1])"]], [1.0])         # a local variable
    buf = (ctypes.c_double * 3)()
    with pytest.raises(FMICallException):
        f.fmu.getContinuousStates(buf, 3)                 # wrong size
    assert "x of 3 elements" in f.log[-1][1]
    f.set_x(f.x())                                        # still works
    f.free()

    md = read_model_description(str(plants["TwoLinkWalker"]))
    cs = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(plants["TwoLinkWalker"])),
                   modelIdentifier="TwoLinkWalker", instanceName="cs")
    cs.instantiate()
    cs.setupExperiment(startTime=0.0)
    cs.enterInitializationMode()
    cs.exitInitializationMode()
    buf = (ctypes.c_double * 4)()
    get_der = _raw(cs.dll, "fmi2GetDerivatives", ctypes.POINTER(ctypes.c_double), ctypes.c_size_t)
    assert get_der(cs.component, buf, 4) == ERROR
    cs.doStep(0.0, 1e-3)
    cs.freeInstance()


def test_me_fmu_state_round_trip(plants):
    """FMU state of an ME instance (serialised and back): the same continuous state, time, impact
    bookkeeping and mode; a CS instance refuses it."""
    path = plants["TwoLinkWalker"]
    f = MeFmu(path)
    f.init(PASSIVE)
    f.fmu.setTime(0.4)
    x_mid = f.x() + 0.01
    f.set_x(x_mid)
    s = f.fmu.getFMUstate()
    blob = f.fmu.serializeFMUstate(s)
    f.fmu.freeFMUstate(s)
    f.set_x(FIXED_POINT)
    s2 = f.fmu.deSerializeFMUstate(blob)
    f.fmu.setFMUstate(s2)
    np.testing.assert_array_equal(f.x(), x_mid)
    np.testing.assert_array_equal(f.real("q[1]", "q[2]"), x_mid[:2])
    f.fmu.freeFMUstate(s2)
    md = read_model_description(str(path))
    cs = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path)), modelIdentifier="TwoLinkWalker", instanceName="cs")
    cs.instantiate()
    s3 = cs.deSerializeFMUstate(blob)
    with pytest.raises(FMICallException):
        cs.setFMUstate(s3)
    cs.freeFMUstate(s3)
    cs.freeInstance()
    f.free()


def test_rabbit_derivatives_are_the_core(plants):
    """RabbitME's derivatives at the initial state with inputs = HybridPlant.dynamics (the generated
    rhs in C and in Python: the same expressions, the same floats). tau[2..4] and d_ext[1..4] are
    not set: the core gets the start values the FMU declares for them (tau: the default loop's t0
    torque, issue 25)."""
    f = MeFmu(plants["Rabbit"])
    f.init({"kappa": 0.1})
    f.fmu.setReal([f.vr["tau[1]"], f.vr["d_ext[5]"]], [3.0, -2.0])
    core = HybridPlant(get_robot("rabbit"), kappa=0.1)
    x = np.concatenate([core.outputs["q"], core.outputs["p"]])
    np.testing.assert_array_equal(f.x(), x)
    start = {n: float(v.start or 0.0) for n, v in f.var.items() if v.causality == "input"}
    tau = np.array([3.0, *(start[f"tau[{i}]"] for i in range(2, 5))])
    d_ext = np.array([*(start[f"d_ext[{i}]"] for i in range(1, 5)), -2.0])
    assert np.abs(tau[1:]).min() > 1.0   # the declared torques are not 0: this checks their use
    force = core.model.B @ tau + d_ext
    np.testing.assert_array_equal(f.dx(), core.dynamics(x, force))
    np.testing.assert_array_equal(f.real(*[f"der({n})" for n in [f"q[{i}]" for i in range(1, 6)]
                                            + [f"p[{i}]" for i in range(1, 6)]]), f.dx())
    f.free()


# ---- the co-simulation interface of the same FMU ----------------------------------------------------
def test_co_simulation_of_the_same_fmu_is_unchanged(plants):
    """The FMU with both interfaces steps as co-simulation exactly as the kernel does in the harness
    (bit for bit, 1.5 s of the passive gait through two impacts), with the CS plant core's impact
    times (1e-9 s, issue 24's figure for the C host)."""
    path = plants["TwoLinkWalker"]
    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    cs = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path)), modelIdentifier="TwoLinkWalker", instanceName="cs")
    cs.instantiate()
    cs.setupExperiment(startTime=0.0)
    cs.enterInitializationMode()
    cs.setReal([vr[n] for n in PASSIVE], list(PASSIVE.values()))
    cs.exitInitializationMode()
    core = NativeCore("TwoLinkWalker", slope=SLOPE, q0=(Q1, -Q1 - 2 * SLOPE), qdot0=(QD1, QD2))
    names = ["q[1]", "q[2]", "p[1]", "p[2]", "H", "last_impact_time"]
    h, times = 1e-3, []
    for k in range(1500):
        cs.doStep(k * h, h)
        out = core.step(k * h, h, {"tau": np.zeros(2), "d_ext": np.zeros(2)})
        got = cs.getReal([vr[n] for n in names])
        want = [*out["q"], *out["p"], out["H"], out["last_impact_time"]]
        assert got == [float(w) for w in want], k
        if cs.getInteger([vr["impact_count"]])[0] != len(times):
            times.append(got[-1])
    cs.terminate()
    cs.freeInstance()
    np.testing.assert_allclose(times, passive_cs_impacts(1.5), rtol=0, atol=1e-9)
