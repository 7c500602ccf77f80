"""The native hybrid plant (kernels/hybrid_plant.c) against plant.HybridPlant, through the harness.

Numbers: the flow (RK4 on the generated rhs/state_terms), the guard, brentq and the bookkeeping are
the Python operations in the Python order, bit for bit; what is not is the impact map's linear
algebra (fob_robot_impact: LU with partial pivoting where numpy calls OpenBLAS's dgesv/dgemv, a few
ulps, tests/native/test_robots_c.py) and M(q0) qdot0 at reset. Those ulps enter at each impact and
are carried (not amplified much: the gaits are stable) to the end of a run; the tolerances below
are the measured figures with a margin, each stated at its assert.

Parameters: NativeCore takes the FMU's parameters, whose fall_height default is the one computed
from the default q0 (as in the pythonfmu FMU); python_core computes it from the q0 given. The tests
pass the Python plant's fall_height to the native one so both fall at the same height.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from fobiped_fmu.errors import InputError, ParameterError, StateError
from fobiped_fmu.native.harness import NativeCore, python_core
from fobiped_fmu.blocks.plant import HybridPlant

H = 1e-3
ZERO2 = {"tau": np.zeros(2), "d_ext": np.zeros(2)}
# the passive walker of tests/test_plant.py (unactuated, 0.05 rad slope): an impact every ~0.7 s
WALK = dict(slope=0.05, q0=[0.2, -0.3], qdot0=[-1.0, 0.0])


def pair(model, **kw):
    """(Python core, native core) of FMU ``model`` with the same parameters (fall_height included)."""
    py = python_core(model, **kw)
    nat = NativeCore(model, **{"fall_height": py.params.fall_height, **kw})
    return py, nat


def params_of(plant: HybridPlant) -> dict:
    """A built HybridPlant's parameters as FMU overrides (robot fields, plant fields, q0, qdot0)."""
    kw = {f.name: getattr(plant.model.params, f.name) for f in dataclasses.fields(plant.model.params)}
    kw.update({f.name: getattr(plant.params, f.name) for f in dataclasses.fields(plant.params)})
    kw.update(q0=plant.q0.tolist(), qdot0=plant.qdot0.tolist())
    return kw


class Diff:
    """Largest difference per output, absolute and relative to the output's largest magnitude."""

    def __init__(self):
        self.abs, self.scale = {}, {}

    def add(self, a: dict, b: dict):
        assert a.keys() == b.keys()
        for k in a:
            x, y = np.asarray(a[k], float), np.asarray(b[k], float)
            self.abs[k] = max(self.abs.get(k, 0.0), float(np.max(np.abs(x - y))))
            self.scale[k] = max(self.scale.get(k, 0.0), float(np.max(np.abs(x))))

    def rel(self, k):
        return self.abs[k] / max(self.scale[k], 1.0)

    def worst_rel(self):
        return max((self.rel(k), k) for k in self.abs)


def impacts(outs):
    times, count = [], 0
    for o in outs:
        if o["impact_count"] != count:
            count = o["impact_count"]
            times.append((o["last_impact_time"], o["q"].copy(), o["qdot"].copy(), o["p"].copy()))
    return times


# ---- passive gait -----------------------------------------------------------------------------------
def test_passive_gait_two_link():
    """tau = d_ext = 0 for 5 s (six impacts): impact times equal to 1e-9 s (measured 8.4e-15 s);
    q, qdot, p at every impact and every output at every step within 1e-12 of the output's scale
    (measured 1.5e-14: p 7e-13 absolute on a scale of 47)."""
    py, nat = pair("TwoLinkWalker", **WALK)
    d = Diff()
    d.add(py.outputs, nat.outputs)
    po, no = [], []
    for k in range(5000):
        a, b = dict(py.step(k * H, H, ZERO2)), dict(nat.step(k * H, H, ZERO2))
        d.add(a, b)
        po.append(a)
        no.append(b)
    ip, inn = impacts(po), impacts(no)
    assert len(ip) == len(inn) == 6 and not po[-1]["fallen"] and not no[-1]["fallen"]
    for (tp, qp, qdp, pp), (tn, qn, qdn, pn) in zip(ip, inn):
        assert abs(tp - tn) <= 1e-9
        for x, y in ((qp, qn), (qdp, qdn), (pp, pn)):
            assert np.max(np.abs(x - y)) <= 1e-12 * max(1.0, np.max(np.abs(x)))
    worst, key = d.worst_rel()
    print(f"passive two-link: worst relative output difference {worst:.2e} ({key})")
    assert worst <= 1e-12, (key, d.abs)
    assert d.abs["impact_count"] == d.abs["stance_leg"] == d.abs["fallen"] == 0


def test_first_flow_bit_identical():
    """Before the first impact the native plant is the Python plant bit for bit (RK4, guard, terms)."""
    py, nat = pair("TwoLinkWalker", **WALK)
    for k in range(600):   # the first impact is at 0.705 s
        a, b = py.step(k * H, H, ZERO2), nat.step(k * H, H, ZERO2)
        for key in ("q", "qdot", "p", "H", "guard", "hip_x", "hip_y"):
            assert np.array_equal(np.asarray(a[key]), np.asarray(b[key])), (k, key)


def test_coarse_steps_locate_the_same_events():
    """h = 10 ms (ten 1 ms substeps per step) hits the same impact times as the Python (1e-9 s)."""
    py, nat = pair("TwoLinkWalker", **WALK)
    tp, tn = [], []
    for k in range(300):
        a, b = py.step(k * 0.01, 0.01, ZERO2), nat.step(k * 0.01, 0.01, ZERO2)
        if a["impact_count"] > len(tp):
            tp.append(a["last_impact_time"])
        if b["impact_count"] > len(tn):
            tn.append(b["last_impact_time"])
    assert len(tp) == len(tn) == 4
    np.testing.assert_allclose(tn, tp, rtol=0, atol=1e-9)


# ---- closed-loop inputs replayed ---------------------------------------------------------------------
def record_plant_inputs(scenario: str, stop: float, monkeypatch):
    """(plant overrides, [(t, h, tau, d_ext)]) of the plant in the reference loop of ``scenario``."""
    from fobiped_fmu.loop.reference import run_reference

    rec, holder = [], {}
    orig = HybridPlant.step

    def step(self, t, h, inputs):
        holder.setdefault("plant", self)
        if self is holder["plant"]:
            rec.append((t, h, np.array(inputs["tau"], float), np.array(inputs.get("d_ext", np.zeros(self.model.n)), float)))
        return orig(self, t, h, inputs)

    monkeypatch.setattr(HybridPlant, "step", step)
    run_reference(scenario, overrides={"time.stop": stop}, summarize=False)
    monkeypatch.setattr(HybridPlant, "step", orig)
    plant = holder["plant"]
    fresh = HybridPlant(plant.model, **{k: v for k, v in params_of(plant).items()
                                        if k in {f.name for f in dataclasses.fields(plant.params)} | {"q0", "qdot0"}})
    return params_of(fresh), rec


def replay(model, kw, rec):
    py, nat = pair(model, **kw)
    d = Diff()
    d.add(py.outputs, nat.outputs)
    for t, h, tau, dx in rec:
        a = py.step(t, h, {"tau": tau, "d_ext": dx})
        b = nat.step(t, h, {"tau": tau, "d_ext": dx})
        d.add(a, b)
    return d, py.outputs, nat.outputs


@pytest.mark.parametrize("scenario,model,stop,impacts_min,tol", [
    ("two_link_fractional", "TwoLinkWalker", 3.0, 2, 1e-10),   # measured 8.7e-12 (qdot)
    ("rabbit_fractional", "Rabbit", 2.0, 2, 1e-10),            # measured 3.4e-11 (qdot)
])
def test_closed_loop_inputs_replayed(scenario, model, stop, impacts_min, tol, monkeypatch):
    """The plant's recorded tau / d_ext of the reference loop, replayed into both plants (free
    running, open loop: the impact maps' ulps grow without the controller, hence 1e-10)."""
    kw, rec = record_plant_inputs(scenario, stop, monkeypatch)
    d, a, b = replay(model, kw, rec)
    worst, key = d.worst_rel()
    print(f"{scenario} {stop} s: worst relative difference {worst:.2e} ({key}); "
          + ", ".join(f"{k} {v:.1e}" for k, v in d.abs.items()))
    assert a["impact_count"] == b["impact_count"] >= impacts_min and not a["fallen"]
    assert d.abs["impact_count"] == d.abs["stance_leg"] == d.abs["fallen"] == 0
    assert worst <= tol, (key, d.abs)


def blob_of(py: HybridPlant) -> bytes:
    """The native state blob (kernels/hybrid_plant.c write_state) holding the Python plant's state."""
    import struct

    n = py.model.n
    reason = py.fall_reason.encode()[:159].ljust(160, b"\0")
    return (b"fobHPlnt" + struct.pack("=ii", 1, n) + struct.pack(f"={2 * n}d", *py._x.tolist())
            + struct.pack("=2d2dd", *py._foot.tolist(), *py._impulse.tolist(), py._last_impact)
            + struct.pack("=qiii", py._count, py._stance, int(py._fallen), int(py._friction_violation)) + reason)


@pytest.mark.slow
@pytest.mark.parametrize("scenario,model", [("two_link_fractional", "TwoLinkWalker"), ("rabbit_fractional", "Rabbit")])
def test_closed_loop_inputs_replayed_10s(scenario, model, monkeypatch):
    """The paper's 10 s, one step at a time from the Python plant's state (loaded into the native
    plant before every step): the per-step difference through every impact. A free-running open-loop
    replay over 10 s is no test of the plant: without the controller the recorded torques leave the
    ulps of the impact maps to grow (1e-11 at 3 s, O(1) by 10 s, another impact sequence)."""
    kw, rec = record_plant_inputs(scenario, 10.0, monkeypatch)
    py, nat = pair(model, **kw)
    d = Diff()
    for t, h, tau, dx in rec:
        nat.set_state(blob_of(py))
        a = py.step(t, h, {"tau": tau, "d_ext": dx})
        b = nat.step(t, h, {"tau": tau, "d_ext": dx})
        d.add(a, b)
    worst, key = d.worst_rel()
    print(f"{scenario} 10 s per step: worst relative difference {worst:.2e} ({key}); "
          + ", ".join(f"{k} {v:.1e}" for k, v in d.abs.items()))
    assert py.outputs["impact_count"] >= 5 and not py.outputs["fallen"]
    assert d.abs["impact_count"] == d.abs["stance_leg"] == d.abs["fallen"] == 0
    assert d.abs["last_impact_time"] == 0.0 and d.abs["q"] == 0.0   # measured: bit for bit
    assert worst <= 1e-12, (key, d.abs)   # measured 1.4e-15 (two-link p), 9.2e-16 (RABBIT qdot)


# ---- falls, bad inputs, state ------------------------------------------------------------------------
def test_fall_when_pushed():
    """A strong push on the stance leg: both fall at the same step with the same state."""
    py, nat = pair("TwoLinkWalker", **WALK)
    push = {"tau": np.zeros(2), "d_ext": np.array([-80.0, 0.0])}
    for k in range(2000):
        a, b = py.step(k * H, H, push), nat.step(k * H, H, push)
        assert a["fallen"] == b["fallen"], k
        if a["fallen"]:
            break
    assert a["fallen"] and b["fallen"] and py.fall_reason.startswith("hip height")
    np.testing.assert_array_equal(a["q"], b["q"])
    # a fallen plant keeps its state
    c = dict(nat.step((k + 1) * H, H, push))
    np.testing.assert_array_equal(c["q"], b["q"])


@pytest.mark.parametrize("model,n,m", [("TwoLinkWalker", 2, 2), ("Rabbit", 5, 4)])
def test_nan_input_is_discarded_state_unchanged(model, n, m):
    nat = NativeCore(model)
    for k in range(50):
        nat.step(k * H, H, {"tau": np.full(m, 0.1), "d_ext": np.zeros(n)})
    before, out0 = nat.get_state(), {k: np.copy(v) for k, v in nat.outputs.items()}
    tau = np.zeros(m)
    tau[1] = math.nan
    with pytest.raises(InputError, match=r"tau\[2\] = nan"):
        nat.step(50 * H, H, {"tau": tau, "d_ext": np.zeros(n)})
    d = np.zeros(n)
    d[0] = math.inf
    with pytest.raises(InputError, match=r"d_ext\[1\] = inf"):
        nat.step(50 * H, H, {"tau": np.zeros(m), "d_ext": d})
    assert nat.get_state() == before
    for k, v in out0.items():
        np.testing.assert_array_equal(nat.outputs[k], v)


@pytest.mark.parametrize("model,n,m", [("TwoLinkWalker", 2, 2), ("Rabbit", 5, 4)])
def test_state_round_trip(model, n, m):
    """save, step on, restore, step again: the same outputs bit for bit; a bad blob is refused."""
    kw = WALK if model == "TwoLinkWalker" else {}
    nat = NativeCore(model, **kw)
    u = {"tau": np.zeros(m), "d_ext": np.zeros(n)}
    for k in range(700):
        nat.step(k * H, H, u)
    blob = nat.get_state()
    first = [dict(nat.step(k * H, H, u)) for k in range(700, 1400)]
    nat.set_state(blob)
    again = [dict(nat.step(k * H, H, u)) for k in range(700, 1400)]
    for a, b in zip(first, again):
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])
    with pytest.raises(StateError):
        nat.set_state(blob[:-3])
    with pytest.raises(StateError):
        nat.set_state(b"x" + blob[1:])
    np.testing.assert_array_equal(nat.outputs["q"], again[-1]["q"])   # the old state kept


@pytest.mark.parametrize("override", [
    {"substep": 0.0}, {"substep": -1e-3}, {"kappa": math.nan}, {"stance_leg": 3}, {"fall_height": -0.1},
    {"min_swing_ahead": math.inf}, {"a": 0.0}, {"slope": 2.0}, {"mu": -1.0}, {"q0": [math.nan, 0.0]},
])
def test_parameter_errors_match_python(override):
    try:
        python_core("TwoLinkWalker", **override)
        expected = None
    except (ParameterError, InputError) as exc:
        expected = str(exc)
    assert expected is not None
    with pytest.raises(ParameterError) as info:
        NativeCore("TwoLinkWalker", **override)
    assert str(info.value) == expected


@pytest.mark.parametrize("model", ["TwoLinkWalker", "Rabbit"])
def test_the_fall_log_gives_the_kernels_reason(native_reports, open_native, model):
    """A native CS plant that falls (no torque: it collapses) logs one warning with the time and the
    kernel's own reason, which is the Python core's ``fall_reason`` for the same inputs, word for
    word (before, the native log only said that the fallen output is true)."""
    from .conftest import built_fmu
    f = open_native(built_fmu(native_reports, model))
    core = python_core(model)
    zero = {n: 0.0 for n in f.names("input", "Real")}
    f.fmu.setupExperiment(startTime=0.0)
    f.fmu.enterInitializationMode()
    for n, x in zero.items():
        f.set(n, x)
    f.fmu.exitInitializationMode()
    inputs = {p.name: (np.zeros(p.size) if p.size else 0.0) for p in core.input_ports()}
    t, h = 0.0, 1e-3
    for _ in range(5000):
        f.fmu.doStep(t, h)
        out = core.step(t, h, inputs)
        t += h
        if f.get(["fallen"])[0]:
            break
    assert f.get(["fallen"])[0] and out["fallen"], "the plant with no torque did not fall within 5 s"
    falls = [m for st, _, m in f.log if "has fallen" in m]
    assert len(falls) == 1, f.log
    assert core.fall_reason and falls[0].endswith(f"the robot has fallen by t = {t!r}: {core.fall_reason}"), \
        (falls[0], core.fall_reason)
