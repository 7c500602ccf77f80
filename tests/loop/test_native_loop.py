"""The closed loop with the native (C99) FMUs in our master, against the reference loop.

Gauss-Seidel: the native FMUs wired by ``loop.fmu_system.system_from_scenario(sc, <native dir>)``
and stepped by ``cosim.Master`` run the reference loop's semantics and order; the per-block
kernels differ from the numpy cores by round-off (<= 1e-14 relative, mostly at impacts: the
operations are the same, a few are ordered differently in C), so the loops agree to round-off.
Bound: max |q_native - q_reference| <= 1e-9 rad over 10 s (the issue's goal), impact times to 1e-9 s.

Jacobi (and Jacobi with ``cosim.latency = 1``, a Delay block before the plant): the reference
loop's Jacobi emulation (``run_reference(sc, algorithm="jacobi")``, which the pythonfmu Jacobi run
equals, tests/loop/test_latency.py) is the yardstick: the paper cases walk (no fall, the same
impacts), and the trajectories agree to the same 1e-9 rad.

Measured (python3 -m pytest tests/loop/test_native_loop.py -m slow -s; max |dq| over all plant
coordinates, 10 s):

    case                   Gauss-Seidel   Jacobi     Jacobi L=1   impacts (GS / Jacobi)
    two_link_fractional    2.1e-15        2.7e-15    5.2e-15      10 / 9
    two_link_adaptive      1.2e-15        4.3e-15    3.4e-15      10 / 9
    two_link_no_estimate   2.1e-15        1.2e-15    2.4e-15      10 / 9
    rabbit_fractional      6.2e-13        2.6e-13    2.7e-13      13 / 13
    rabbit_adaptive        4.4e-13        2.9e-13    2.1e-13      13 / 13
    rabbit_no_estimate     3.0e-13        2.0e-13    3.2e-13      13 / 13

Impact times agree to <= 1.9e-13 s (RABBIT), <= 1.8e-15 s (two-link). Wall time of a 10 s run:
native co-simulation 0.5-1.6 s, the reference loop 2.6-21 s (most of each test's time).

(RABBIT's larger figures: its kernels' round-off at the impacts, amplified by the closed loop
between impacts; still four orders under the bound.)
"""

from __future__ import annotations

import gc

import numpy as np
import pytest

from fobiped_fmu.cosim import Master
from fobiped_fmu.fmi.build import ensure_fmus, native_unavailable
from fobiped_fmu.loop.fmu_system import fmu_names, system_from_scenario
from fobiped_fmu.loop.reference import run_reference
from fobiped_fmu.results.metrics import summarize
from fobiped_fmu.scenario.file import load_scenario

CASES = ("two_link_fractional", "two_link_adaptive", "two_link_no_estimate",
         "rabbit_fractional", "rabbit_adaptive", "rabbit_no_estimate")
TOL_Q = 1e-9        # rad: the bound for the native loop against the reference loop
TOL_IMPACT = 1e-9   # s

pytestmark = pytest.mark.skipif(native_unavailable() is not None, reason=str(native_unavailable()))


@pytest.fixture(scope="module")
def native_base():
    """need(scenario) -> the folder of the native FMUs that scenario runs: the default FMU folder's
    native/ (fmus/native of a checkout, or $FOBIPED_FMU_DIR/native), where
    ``fmi.build.ensure_fmus(..., kind="native")`` builds what is missing or stale, as ``fobiped
    run`` does (an up-to-date folder costs no build: the default tier stays at a few seconds)."""

    def need(sc):
        return ensure_fmus(fmu_names(sc).values(), kind="native", echo=print)

    return need


def _native_run(sc, algorithm, fmu_dir):
    with Master(system_from_scenario(sc, fmu_dir, algorithm), step=sc.step, t0=sc.start,
                algorithm=algorithm) as m:
        res = m.run(sc.stop)
    gc.collect()
    return res


def _max_dq(a, b) -> float:
    names = [k for k in b.columns if k.startswith("plant.q[")]
    assert names and all(k in a.columns for k in names)
    return max(float(np.max(np.abs(np.asarray(a.columns[k]) - np.asarray(b.columns[k])))) for k in names)


def _compare(case, stop, algorithm, need, overrides=None):
    """(native summary, reference summary, max |dq|) of one case; the checks common to all."""
    sc = load_scenario(case, {"time.stop": stop, **(overrides or {})})
    ref = run_reference(sc, algorithm=algorithm)
    res = _native_run(sc, algorithm, need(sc))
    assert list(res.columns) == list(ref.columns)          # same names, same order
    assert np.array_equal(res.time, ref.time)
    s, r = summarize(res, sc), ref.summary
    dq = _max_dq(res, ref)
    t_n, t_r = np.asarray(s["impacts"]), np.asarray(r["impacts"])
    dt = float(np.max(np.abs(t_n - t_r))) if len(t_n) == len(t_r) and len(t_n) else 0.0
    print(f"{case} {algorithm}{' ' + str(overrides) if overrides else ''} {stop:g} s: max |dq| = {dq:.2e} rad, "
          f"impacts {s['n_impacts']} (reference {r['n_impacts']}), max |dt_impact| = {dt:.1e} s")
    assert not r["fallen"] and not s["fallen"]
    assert s["n_impacts"] == r["n_impacts"]
    assert dt <= TOL_IMPACT
    assert dq <= TOL_Q
    return s, r, dq


def test_native_gauss_seidel_equals_reference_2s(native_base):
    """The default tier: two_link_fractional for 2 s (two impacts); measured max |dq| 8.9e-16 rad."""
    s, _, _ = _compare("two_link_fractional", 2.0, "gauss-seidel", native_base)
    assert s["n_impacts"] == 2


@pytest.mark.slow
@pytest.mark.parametrize("case", CASES)
def test_native_gauss_seidel_equals_reference_10s(case, native_base):
    s, _, _ = _compare(case, 10.0, "gauss-seidel", native_base)
    assert s["n_impacts"] >= 10     # the two-link walker: one a second; RABBIT: 13 in 10 s


@pytest.mark.slow
@pytest.mark.parametrize("latency", [0, 1])
@pytest.mark.parametrize("case", CASES)
def test_native_jacobi_walks_as_the_reference_emulation(case, latency, native_base):
    """Jacobi (every block one step late, plus L samples of actuator latency): the paper cases
    walk with the native FMUs, with the impacts and trajectory of the reference loop's Jacobi
    emulation."""
    s, _, _ = _compare(case, 10.0, "jacobi", native_base, {"cosim.latency": latency} if latency else None)
    assert s["n_impacts"] >= 9      # two-link: 9 in 10 s under Jacobi (the 10th lands after 10 s)
