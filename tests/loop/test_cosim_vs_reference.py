"""Co-simulation of the project's FMUs (fmpy master) against the monolithic reference loop.

Gauss-Seidel runs exactly the reference loop's semantics and order, so it must agree to round-off
(measured: bit-identical). Jacobi and event-synchronised runs differ by design; their measured
differences are recorded as upper bounds (measured value in the comment).

Every co-simulation runs in this process (several masters one after the other, FMU libraries
loaded and unloaded each time: the pythonfmu 0.7.0 crashes are compensated in fobiped_fmu.fmi).
"""

from __future__ import annotations

import gc

import numpy as np
import pytest

from fobiped_fmu.cosim import Master
from fobiped_fmu.loop.reference import build_blocks, run_reference
from fobiped_fmu.scenario.file import load_scenario
from fobiped_fmu.loop.fmu_system import system_from_scenario

SCENARIO = "two_link_fractional"
MEASURED_ES = 2e-4   # event-sync vs reference, max |dq| over [0, 1.5] s: measured 9.385e-5 rad


def _master(fmu_dir, sc, algorithm, **kwargs):
    return Master(system_from_scenario(sc, fmu_dir, algorithm), step=sc.step, t0=sc.start, algorithm=algorithm,
                  **kwargs)


def _cosim(fmu_dir, sc, algorithm, **kwargs):
    with _master(fmu_dir, sc, algorithm, **kwargs) as m:
        res = m.run(sc.stop)
        events = list(m.event_times)
    gc.collect()  # a full collection after the FMUs are freed and unloaded must not crash
    return res, events


def _max_dq(a, b, rows=None):
    rows = slice(None) if rows is None else rows
    return max(float(np.max(np.abs(np.asarray(a.columns[f"plant.q[{j}]"])[rows]
                                   - np.asarray(b.columns[f"plant.q[{j}]"])[rows]))) for j in (1, 2))


@pytest.fixture(scope="module")
def ref3():
    return run_reference(load_scenario(SCENARIO, {"time.stop": 3.0}))


def _check_gauss_seidel(fmu_dir, stop, ref=None):
    sc = load_scenario(SCENARIO, {"time.stop": stop})
    ref = ref if ref is not None else run_reference(sc)
    res, _ = _cosim(fmu_dir, sc, "gauss-seidel")
    assert list(res.columns) == list(ref.columns)       # same names, same order
    assert np.array_equal(res.time, ref.time)
    assert _max_dq(res, ref) <= 1e-9                     # measured 0.0 (3 s and 10 s)
    worst = max(float(np.max(np.abs(np.asarray(res.columns[k], float) - np.asarray(ref.columns[k], float))))
                for k in ref.columns)
    assert worst <= 1e-9                                 # every signal; measured 0.0
    assert ref.summary["n_impacts"] == int(stop)   # one impact per second, each at ~k - 1e-5 s


def test_gauss_seidel_equals_reference_3s(fmu_dir, ref3):
    _check_gauss_seidel(fmu_dir, 3.0, ref3)


@pytest.mark.slow
def test_gauss_seidel_equals_reference_10s(fmu_dir):
    _check_gauss_seidel(fmu_dir, 10.0)


def test_jacobi_walks_and_differs(fmu_dir, ref3):
    """Jacobi: each sampled block sees the previous one's output one step late (gait -> fopid ->
    fsmc: tau lags the state by up to 3 steps). With the loop of docs/equations.md §8 the walker
    still walks the paper's case (before it, it fell at t = 1.586 s); the trajectory differs from
    the Gauss-Seidel reference by the latency's effect (equality with the reference loop's Jacobi
    emulation is tests/loop/test_latency.py)."""
    sc = load_scenario(SCENARIO, {"time.stop": 3.0})
    from fobiped_fmu.results.metrics import summarize
    res, _ = _cosim(fmu_dir, sc, "jacobi")
    s = summarize(res, sc)
    assert not s["fallen"] and s["n_impacts"] >= 2   # one a second (Gauss-Seidel: the third lands at 2.99999 s)
    assert max(s["rmse"].values()) < 1e-3
    before = res.time <= 0.5
    dq = _max_dq(res, ref3, np.nonzero(before)[0])
    print(f"jacobi: max |dq| on [0, 0.5] s = {dq:.3e} rad")
    assert 1e-7 <= dq <= 1e-2


def test_event_sync_differs_by_the_impact_timing(fmu_dir):
    """Event-sync: the step holding an impact is split at t*, so the controllers restart at t*
    instead of t_(k+1); the loops part after the first impact (t* = 0.99999333 s)."""
    sc = load_scenario(SCENARIO, {"time.stop": 1.5})
    ref = run_reference(sc)
    res, events = _cosim(fmu_dir, sc, "event-sync")
    t_imp = ref.summary["impacts"][0]
    assert events[0] == pytest.approx(t_imp, abs=1e-15)      # same state, same located event
    pre = np.nonzero(res.time < 0.999)[0]
    assert _max_dq(res, ref, pre) == 0.0                     # identical before the impact step
    dq = _max_dq(res, ref)
    print(f"event-sync: max |dq| on [0, 1.5] s = {dq:.3e} rad")
    assert 1e-7 <= dq <= MEASURED_ES


def test_event_sync_rollback_restores_every_fmu_exactly(fmu_dir):
    sc = load_scenario(SCENARIO, {"time.stop": 1.1})
    with _master(fmu_dir, sc, "event-sync") as m:
        m.advance(985)
        snap = m.snapshot()
        m.advance(25)                     # crosses the impact at 0.99999 s: one rollback + split
        assert len(m.event_times) == 1, m.event_times
        first = {t: s.copy() for t, s in m._store.items()}
        m.restore(snap)
        assert m.k == 985
        m.advance(25)
        for t, s in m._store.items():      # every output of every FMU, bit for bit
            assert np.array_equal(s, first[t]), t
        m.free_snapshot(snap)


@pytest.mark.slow
def test_event_sync_checkpoints_give_the_same_run_as_saving_every_step(fmu_dir):
    """The rollback replays from a checkpoint up to checkpoint_every steps old: the same run, bit
    for bit, as saving every FMU's state before every step (checkpoint_every=1)."""
    sc = load_scenario(SCENARIO, {"time.stop": 1.2})
    every, ev1 = _cosim(fmu_dir, sc, "event-sync", checkpoint_every=1)
    sparse, ev2 = _cosim(fmu_dir, sc, "event-sync", checkpoint_every=37)
    assert ev1 == ev2 and len(ev1) == 1
    assert list(every.columns) == list(sparse.columns)
    for k in every.columns:
        assert np.array_equal(every.columns[k], sparse.columns[k]), k


def test_plant_applies_the_impact_when_a_step_ends_on_the_guard():
    """Event-sync needs: stepping the plant from t_k to the located t* applies the impact."""
    sc = load_scenario(SCENARIO, {"time.stop": 2.1})
    ref = run_reference(sc)
    plant = build_blocks(sc)["plant"]
    c = ref.columns
    k_imp = list(np.nonzero(np.diff(c["plant.impact_count"]) > 0)[0])
    missed = []
    k = 0
    for ki in k_imp:
        def inputs(j):
            return {"tau": np.array([c["fsmc.tau[1]"][j], c["fsmc.tau[2]"][j]]),
                    "d_ext": np.array([c["plant.d_ext[1]"][j], c["plant.d_ext[2]"][j]])}
        while k < ki:
            plant.step(ref.time[k], sc.step, inputs(k))
            k += 1
        state = plant.get_state()
        count0 = plant.outputs["impact_count"]
        plant.step(ref.time[ki], sc.step, inputs(ki))
        t_star = plant.outputs["last_impact_time"]
        plant.set_state(state)
        plant.step(ref.time[ki], t_star - ref.time[ki], inputs(ki))
        if plant.outputs["impact_count"] == count0:
            missed.append((t_star, plant.outputs["guard"]))
        plant.set_state(state)
    assert len(k_imp) == 2
    # before plant.GUARD_TOL the impact at t* = 1.99998692 s was missed (the step ended at guard
    # +2.8e-17 m); now every step that ends on t* applies it
    assert missed == []
