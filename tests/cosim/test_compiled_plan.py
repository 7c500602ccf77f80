"""The compiled step plan (fobiped_fmu.cosim.compiled) against the Python closures it replaces.

The C runner makes the same FMI calls in the same order on the same buffers, so every recorded
column must be identical bit for bit (np.array_equal, dtype included) to a run with
FOBIPED_COMPILED_PLAN=0, for every algorithm (event-sync: rollbacks, replays, split sub-steps and
the discrete inputs sent again after a state is set), and a failing call must raise the same
FmuStepError at the same step.
"""

from __future__ import annotations

import gc
import math

import numpy as np
import pytest

from fobiped_fmu.cosim import ExternalInput, Master
from fobiped_fmu.cosim.compiled import library
from fobiped_fmu.errors import FmuStepError
from fobiped_fmu.loop.fmu_system import system_from_scenario
from fobiped_fmu.native.toolchain import NoCompilerError, find_compiler
from fobiped_fmu.scenario.file import load_scenario

try:
    find_compiler()
    HAVE_CC = True
except NoCompilerError:
    HAVE_CC = False

pytestmark = pytest.mark.skipif(not HAVE_CC, reason="no C compiler: the master runs the Python plan only")


def _run(fmu_dir, case, algorithm, stop, compiled, monkeypatch, inputs=None):
    monkeypatch.setenv("FOBIPED_COMPILED_PLAN", "1" if compiled else "0")
    sc = load_scenario(case, {"time.stop": stop})
    system = system_from_scenario(sc, fmu_dir)
    if inputs:
        system.inputs[:] = [inputs.get(e.target, e) for e in system.inputs]
    with Master(system, step=sc.step, t0=sc.start, algorithm=algorithm) as m:
        kind = m.plan_kind
        try:
            res, err = m.run(sc.stop), None
        except FmuStepError as exc:
            res, err = None, (str(exc), m.k)
        events = list(m.event_times)
    gc.collect()
    return kind, res, events, err


def _same(a, b):
    assert list(a.columns) == list(b.columns)
    assert np.array_equal(a.time, b.time)
    for name in a.columns:
        x, y = np.asarray(a.columns[name]), np.asarray(b.columns[name])
        assert x.dtype == y.dtype and np.array_equal(x, y), name


def test_library_compiles_and_is_cached():
    assert library() is not None
    assert library() is library()


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi", "event-sync"])
def test_compiled_equals_python_plan(fmu_dir, monkeypatch, algorithm):
    """1.2 s of the two-link paper case (its first impact at ~1 s), pythonfmu FMUs."""
    kind_c, res_c, ev_c, _ = _run(fmu_dir, "two_link_fractional", algorithm, 1.2, True, monkeypatch)
    kind_p, res_p, ev_p, _ = _run(fmu_dir, "two_link_fractional", algorithm, 1.2, False, monkeypatch)
    assert (kind_c, kind_p) == ("c", "python")
    _same(res_c, res_p)
    assert ev_c == ev_p
    if algorithm == "event-sync":
        assert len(ev_c) == 1   # the impact was split: rollback, replay and sub-steps were exercised


def test_failure_raises_the_same_error(fmu_dir, monkeypatch):
    """A NaN disturbance from t = 0.1 s: the plant's doStep returns Discard; both plans raise the
    same FmuStepError (component, call, time, the FMU's log) at the same step."""
    target = "plant.d_ext[1]"
    bad = {target: ExternalInput(target, lambda t: math.nan if t >= 0.1 else 0.0)}
    out = [_run(fmu_dir, "two_link_fractional", "gauss-seidel", 0.3, c, monkeypatch, bad) for c in (True, False)]
    (kc, _, _, err_c), (kp, _, _, err_p) = out
    assert (kc, kp) == ("c", "python")
    assert err_c is not None and err_c == err_p
    assert err_c[0].startswith("plant: fmi2DoStep returned fmi2Discard at t = 0.1")


@pytest.fixture(scope="module")
def native_two_link(tmp_path_factory):
    from fobiped_fmu.loop.fmu_system import fmu_names
    from fobiped_fmu.native.build import build_native

    dest = tmp_path_factory.mktemp("native_two_link")
    for name in sorted(set(fmu_names(load_scenario("two_link_fractional")).values())):
        build_native(name, dest)
    return dest


@pytest.mark.slow
@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi", "event-sync"])
def test_compiled_equals_python_plan_native(native_two_link, monkeypatch, algorithm):
    """3 s (three impacts) with the native FMUs, where the compiled plan is most of the speed-up."""
    kind_c, res_c, ev_c, _ = _run(native_two_link, "two_link_fractional", algorithm, 3.0, True, monkeypatch)
    kind_p, res_p, ev_p, _ = _run(native_two_link, "two_link_fractional", algorithm, 3.0, False, monkeypatch)
    assert (kind_c, kind_p) == ("c", "python")
    _same(res_c, res_p)
    assert ev_c == ev_p
