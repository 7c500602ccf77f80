"""Co-simulation master (fobiped_fmu.cosim) on tiny test-only FMUs (tests/cosim/fmus_for_master/).

The FMUs: MasterTestIntegrator (integrating: x' = u + c*u2, threshold event with jump),
MasterTestGain (sampled: acc += x, u = -k*x - k2*x2 - ki*acc, direct feedthrough declared) and
MasterTestFaulty (fails its step when w > limit; input w without start value). The plain Python
loops below implement the same discrete-time systems with the same floating-point operations.
"""

from __future__ import annotations

import csv
import re
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fobiped_fmu.cosim import Component, Connection, ExternalInput, Master, Result, System
from fobiped_fmu.cosim.master import FmuStepError
from fobiped_fmu.errors import ParameterError, SystemError_

HERE = Path(__file__).parent / "fmus_for_master"
SCRIPTS = {"integrator": "master_test_integrator.py", "gain": "master_test_gain.py",
           "faulty": "master_test_faulty.py"}


@pytest.fixture(scope="session")
def fmus(tmp_path_factory):
    """Built in a fresh interpreter: this process may have loaded an FMU already, whose bundled
    copy of pythonfmu (no binaries) would then be the builder (see fobiped_fmu.fmi.build)."""
    dest = tmp_path_factory.mktemp("master_fmus")
    code = ("import sys\nfrom pythonfmu.builder import FmuBuilder\n"
            "for script in sys.argv[2:]:\n"
            "    print(FmuBuilder.build_FMU(script, dest=sys.argv[1], canGetAndSetFMUstate=True,"
            " canSerializeFMUstate=True))\n")
    proc = subprocess.run([sys.executable, "-c", code, str(dest), *(str(HERE / s) for s in SCRIPTS.values())],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    paths = proc.stdout.strip().splitlines()[-len(SCRIPTS):]
    return dict(zip(SCRIPTS, paths))


# ---------------------------------------------------------------- the closed loop under test
THR, JUMP = 1.0, 0.8
K, K2, KI, W = -0.5, -1.0, 1e-4, 1.0


def loop_system(fmus, threshold=THR):
    return System(
        [Component("ctrl", fmus["gain"], {"k": K, "k2": K2, "ki": KI}),
         Component("plant", fmus["integrator"], {"x0": 0.0, "threshold": threshold, "jump": JUMP})],
        [Connection("plant.x", "ctrl.x"), Connection("ctrl.u", "plant.u"),
         Connection("plant.impact_count", "ctrl.impact_count")],
        [ExternalInput("ctrl.x2", W), ExternalInput("plant.u2", lambda t: 0.0)])


def integrate(x, cnt, tl, rate, t, h, thr):
    """MasterTestIntegrator.do_step, same operations."""
    rate = rate + 0.0 * 0.0
    x_new = x + h * rate
    if x < thr - 1e-9 <= x_new and rate > 0.0:
        t_star = t + (thr - x) / rate
        cnt += 1
        tl = t_star
        x_new = thr - JUMP + rate * (t + h - t_star)
    return x_new, cnt, tl


def python_loop(n, h, mode, thr=THR):
    """Rows (t_k, plant.x, ctrl.u, plant.impact_count) with the master's recording convention."""
    x, cnt, tl, acc, u = 0.0, 0, -1.0, 0.0, 0.0
    rows, events = [], []
    for k in range(n):
        t_a, t_b = k * h, (k + 1) * h
        if mode == "jacobi":
            u_in = u
            acc += x
            u = -K * x - K2 * W - KI * acc
            rows.append((t_a, x, u, cnt))
            x, cnt, tl = integrate(x, cnt, tl, u_in, t_a, h, thr)
            continue
        h_a, first = h, True
        while True:
            saved = (x, cnt, tl, acc, u)
            acc += x
            u = -K * x - K2 * W - KI * acc
            if first:
                rows.append((t_a, x, u, cnt))
            x, cnt, tl = integrate(x, cnt, tl, u, t_a, h_a, thr)
            if mode == "event" and cnt != saved[1] and t_a + 1e-12 < tl < t_b - 1e-12:
                t_star = tl
                x, cnt, tl, acc, u = saved
                acc += x
                u = -K * x - K2 * W - KI * acc
                if first:
                    rows[-1] = (t_a, x, u, cnt)
                x, cnt, tl = integrate(x, cnt, tl, u, t_a, t_star - t_a, thr)
                events.append(t_star)
                t_a, h_a, first = t_star, t_b - t_star, False
                continue
            if mode == "event" and cnt != saved[1] and not (events and abs(events[-1] - tl) <= 1e-12):
                events.append(tl)
            break
    # last row (t_N): the sampled block evaluated at t_N, the integrator not stepped
    rows.append((n * h, x, -K * x - K2 * W - KI * (acc + x), cnt))
    return np.array(rows), events


def as_rows(res: Result):
    return np.column_stack([res.time, res.column("plant.x"), res.column("ctrl.u"),
                            res.column("plant.impact_count")])


# ---------------------------------------------------------------- validation
def test_validation_reports_every_problem_at_once(fmus):
    system = System(
        [Component("ctrl", fmus["gain"], {"kk": 1.0, "k": "abc"}),
         Component("plant", fmus["integrator"]),
         Component("faulty", fmus["faulty"]),
         Component("faulty2", fmus["faulty"])],
        [Connection("ghost.x", "ctrl.x2"),             # unknown component
         Connection("plant.y", "plant.u2"),            # unknown variable
         Connection("plant.x", "ctrl.x"),              # + external below: two sources
         Connection("plant.x", "ctrl.u"),              # into an output
         Connection("ctrl.x2", "plant.u"),             # from an input
         Connection("plant.impact_count", "faulty.w")],  # Integer -> Real
        [ExternalInput("ctrl.x", 1.0)])
    with pytest.raises(SystemError_) as err:
        system.validate()
    msg = str(err.value)
    expected = [
        r"unknown parameter ctrl\.kk \(did you mean 'k'",
        r"parameter ctrl\.k = 'abc' does not fit type Real",
        r"unknown component 'ghost' in 'ghost\.x'",
        r"unknown variable 'plant\.y'",
        r"input 'ctrl\.x' has 2 sources: plant\.x, <external input>",
        r"'ctrl\.u' has causality 'output', expected 'input'",
        r"'ctrl\.x2' has causality 'input', expected 'output'",
        r"plant\.impact_count -> faulty\.w: type mismatch Integer -> Real",
        r"input 'faulty2\.w' is unconnected and has no start value",
    ]
    for pattern in expected:
        assert re.search(pattern, msg), f"{pattern!r} not in:\n{msg}"
    assert msg.startswith(f"{len(expected)} problem(s)")
    # each kind alone, through pytest.raises(match=...)
    with pytest.raises(SystemError_, match=r"(?s)1 problem\(s\).*unknown variable 'plant\.xx'.*did you mean 'x'"):
        System([Component("plant", fmus["integrator"])], [Connection("plant.xx", "plant.u")]).validate()
    with pytest.raises(SystemError_, match=r"type mismatch Integer -> Real"):
        System([Component("plant", fmus["integrator"])],
               [Connection("plant.impact_count", "plant.u")]).validate()
    with pytest.raises(SystemError_, match=r"'faulty\.w' is unconnected and has no start value"):
        System([Component("faulty", fmus["faulty"])]).validate()
    with pytest.raises(SystemError_, match=r"FMU file 'nowhere\.fmu' does not exist"):
        System([Component("plant", "nowhere.fmu")]).validate()


def test_valid_system_warns_about_unconnected_inputs_and_prints_table(fmus):
    system = loop_system(fmus)
    warnings = system.validate()
    assert "input 'ctrl.impact_count' is unconnected" not in " ".join(warnings)
    system.connections.pop()  # drop plant.impact_count -> ctrl.impact_count
    warnings = system.validate()
    assert any("input 'ctrl.impact_count' is unconnected (start value 0 used)" in w for w in warnings)
    table = system.connection_table().splitlines()
    assert table[0].split() == ["from", "to", "type", "unit"]
    assert table[2].split() == ["plant.x", "ctrl.x", "Real", "m"]
    assert table[3].split() == ["ctrl.u", "plant.u", "Real", "m/s"]
    assert table[4].split() == ["<external=1.0>", "ctrl.x2", "Real"]
    assert table[5].split() == ["<external:f(t)>", "plant.u2", "Real"]


def test_from_dict_equals_dataclasses_and_rejects_malformed(fmus):
    data = {"components": [{"name": "ctrl", "fmu": Path(fmus["gain"]).name, "parameters": {"k": K}},
                           {"name": "plant", "fmu": Path(fmus["integrator"]).name}],
            "connections": ["plant.x -> ctrl.x", {"from": "ctrl.u", "to": "plant.u"}],
            "inputs": [{"to": "ctrl.x2", "value": 1.0}]}
    system = System.from_dict(data, base_dir=Path(fmus["gain"]).parent)
    assert [c.name for c in system.components] == ["ctrl", "plant"]
    assert system.connections == [Connection("plant.x", "ctrl.x"), Connection("ctrl.u", "plant.u")]
    system.validate()
    with pytest.raises(SystemError_, match=r"(?s)unknown system keys.*components\[0\].*connections\[0\]"):
        System.from_dict({"components": [{"fmu": "a.fmu"}], "connections": [42], "wires": []})


# ---------------------------------------------------------------- ordering
def architecture_like(fmus, scrambled=True):
    comps = {"plant": Component("plant", fmus["integrator"], {"x0": 0.1}),
             "estimator": Component("estimator", fmus["integrator"], {"c": 0.5}),
             "fsmc": Component("fsmc", fmus["gain"], {"k": 2.0, "k2": 0.3}),
             "fopid": Component("fopid", fmus["gain"], {"k": -1.0}),
             "gait": Component("gait", fmus["gain"], {"k": -1.0})}
    names = ["plant", "fsmc", "estimator", "fopid", "gait"] if scrambled else list(comps)
    cons = ["fsmc.u -> plant.u", "estimator.x -> fsmc.x2", "fopid.u -> fsmc.x", "plant.x -> gait.x",
            "gait.u -> fopid.x", "fsmc.u -> estimator.u", "plant.x -> estimator.u2",
            "plant.impact_count -> fsmc.impact_count"]
    return System.from_dict({"components": [{"name": n, "fmu": comps[n].fmu, "parameters": comps[n].parameters}
                                            for n in names], "connections": cons})


def test_gauss_seidel_order_from_graph_and_dependencies(fmus):
    system = architecture_like(fmus)
    assert system.sampled_components() == ["fsmc", "fopid", "gait"]
    assert system.step_order() == ["gait", "fopid", "fsmc", "estimator", "plant"]
    with Master(system, 1e-3) as master:
        assert master.order == ["gait", "fopid", "fsmc", "estimator", "plant"]


def test_algebraic_loop_is_reported_with_its_blocks(fmus):
    system = System([Component("plant", fmus["integrator"]), Component("g1", fmus["gain"]),
                     Component("g2", fmus["gain"])],
                    [Connection("plant.x", "g1.x2"), Connection("g1.u", "g2.x"), Connection("g2.u", "g1.x"),
                     Connection("g2.u", "plant.u")])
    system.validate()
    with pytest.raises(SystemError_, match=r"algebraic loop through direct feedthrough: g1 -> g2 -> g1"):
        system.step_order()
    with pytest.raises(SystemError_, match="algebraic loop"):
        Master(system, 1e-3)


# ---------------------------------------------------------------- algorithms vs plain loops
H, N = 0.01, 300


def run(fmus, algorithm, **kw):
    with Master(loop_system(fmus, kw.pop("threshold", THR)), H, algorithm=algorithm, **kw) as master:
        return master.run(N * H)


def test_gauss_seidel_equals_python_loop(fmus):
    res = run(fmus, "gauss-seidel", threshold=1e9)
    ref, _ = python_loop(N, H, "gs", thr=1e9)
    assert res.algorithm == "gauss-seidel" and res.steps == N and len(res) == N + 1
    np.testing.assert_allclose(as_rows(res), ref, rtol=0, atol=1e-12)
    assert res.column("plant.x")[-1] > 1.0  # the loop actually moved
    # with events (no splitting): still the plain loop
    res = run(fmus, "gauss-seidel")
    ref, _ = python_loop(N, H, "gs")
    np.testing.assert_allclose(as_rows(res), ref, rtol=0, atol=1e-12)
    assert res.column("plant.impact_count")[-1] >= 2
    np.testing.assert_array_equal(res.time, np.arange(N + 1) * H)  # integer grid, not accumulated


def test_jacobi_is_the_one_step_delayed_loop(fmus):
    res = run(fmus, "jacobi", threshold=1e9)
    ref, _ = python_loop(N, H, "jacobi", thr=1e9)
    np.testing.assert_allclose(as_rows(res), ref, rtol=0, atol=1e-12)
    gs, _ = python_loop(N, H, "gs", thr=1e9)
    assert np.max(np.abs(ref[:, 1] - gs[:, 1])) > 1e-3  # the delay is visible


def test_event_sync_splits_at_event_and_matches_split_loop(fmus):
    res = run(fmus, "event-sync")
    ref, events = python_loop(N, H, "event")
    assert len(events) >= 2
    np.testing.assert_allclose(res.summary["event_times"], events, rtol=0, atol=1e-12)
    for t_star in events:  # events fall strictly inside steps: a real split happened
        frac = t_star / H - math.floor(t_star / H)
        assert 1e-6 < frac < 1 - 1e-6
    np.testing.assert_allclose(as_rows(res), ref, rtol=0, atol=1e-12)
    gs = run(fmus, "gauss-seidel")
    assert np.max(np.abs(gs.column("plant.x") - res.column("plant.x"))) > 1e-4


def test_rollback_restores_every_fmu_exactly(fmus):
    with Master(loop_system(fmus), H, algorithm="event-sync") as master:
        master.advance(20)
        snap = master.snapshot()
        x_snap, u_snap = master.value("plant.x"), master.value("ctrl.u")
        master.advance(100)
        straight = (master.value("plant.x"), master.value("ctrl.u"), master.value("plant.impact_count"))
        master.restore(snap)
        assert master.k == 20
        assert (master.value("plant.x"), master.value("ctrl.u")) == (x_snap, u_snap)
        master.advance(100)
        again = (master.value("plant.x"), master.value("ctrl.u"), master.value("plant.impact_count"))
        master.free_snapshot(snap)
    assert again == straight  # bit-exact, including the gain's internal accumulator
    assert straight[2] >= 1 and straight[0] != x_snap


# ---------------------------------------------------------------- recorder, CSV, errors
def test_recorder_decimation_and_selection(fmus):
    full = run(fmus, "gauss-seidel")
    with Master(loop_system(fmus), H) as master:
        dec = master.run(N * H, record_every=7)
    rows = np.r_[np.arange(0, N + 1, 7), N]  # every 7th point plus the last
    assert len(dec) == 44
    np.testing.assert_array_equal(dec.time, full.time[rows])
    for name in full.columns:
        np.testing.assert_array_equal(dec.column(name), full.column(name)[rows])
    assert list(full.columns) == ["ctrl.u", "ctrl.n_impacts_seen", "plant.x", "plant.impact_count",
                                  "plant.last_impact_time", "ctrl.x2", "plant.u2"]
    assert full.column("ctrl.x2").tolist() == [W] * (N + 1)
    assert full.column("plant.impact_count").dtype.kind == "i"
    with Master(loop_system(fmus), H) as master:
        sel = master.run(1.0, record=["plant.x", "ctrl.x"])  # an input records its source
    np.testing.assert_array_equal(sel.column("ctrl.x"), sel.column("plant.x"))
    with pytest.raises(KeyError, match=r"did you mean plant\.x"):
        sel.column("plant.xx")
    with Master(loop_system(fmus), H) as master:
        with pytest.raises(SystemError_, match=r"cannot record 'plant\.q\[1\]'"):
            master.run(1.0, record=["plant.q[1]"])
        with pytest.raises(ParameterError, match="stop_time = 1.005"):
            master.run(1.005)


def test_stop_on_ends_the_run_after_recording_that_row(fmus):
    with Master(loop_system(fmus), H) as master:
        res = master.run(N * H, stop_on=["plant.impact_count"])
        k_stop = master.k
    ref, _ = python_loop(N, H, "gs")
    k_event = int(np.argmax(ref[:, 3] > 0))  # first row with the counter raised
    assert k_stop == k_event and 10 < k_stop < N
    assert res.summary["stopped_on"] == "plant.impact_count"
    assert res.summary["stop_time"] == pytest.approx(k_event * H, abs=1e-15)
    np.testing.assert_allclose(as_rows(res)[:-1], ref[:k_event], rtol=0, atol=1e-12)
    np.testing.assert_allclose(as_rows(res)[-1, :2], ref[k_event, :2], rtol=0, atol=1e-12)
    assert res.steps == k_stop


def test_csv_has_time_first_and_round_trips(fmus, tmp_path):
    res = run(fmus, "gauss-seidel")
    path = res.to_csv(tmp_path / "run.csv")
    with open(path) as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["time"] + list(res.columns)
    assert len(rows) == N + 2
    data = np.array(rows[1:], dtype=float)
    np.testing.assert_array_equal(data[:, 0], res.time)
    np.testing.assert_array_equal(data[:, rows[0].index("plant.x")], res.column("plant.x"))


def test_fmu_step_error_names_component_time_and_log(fmus):
    system = System([Component("faulty", fmus["faulty"], {"limit": 1.0})], [],
                    [ExternalInput("faulty.w", lambda t: 2.0 if t >= 0.05 else 0.0)])
    with Master(system, 1e-3) as master:
        with pytest.raises(FmuStepError, match=r"faulty: fmi2DoStep returned fmi2Discard at t = 0\.05.*"
                                               r"w = 2\.0 exceeds limit = 1\.0"):
            master.run(1.0)
        assert master.k == 50


def test_fmpy_logger_proxy_outlives_a_master():
    """fmpy's logger proxy keeps one process-wide pointer to the last logger registered with it; a
    Master's logger freed with the Master turned the next message of ANY FMU instantiated with
    fmpy's default callbacks into a call into freed memory (a segfault in the full test run). The
    Master keeps its callbacks for the process; here a message through the proxy after the
    Master is gone must not crash (a subprocess: a crash fails this test, not the session)."""
    import subprocess
    import sys
    code = (
        "import gc, collections\n"
        "from fobiped_fmu.cosim.master import Master\n"
        "for _ in range(3):\n"
        "    m = Master.__new__(Master)\n"
        "    m.log = collections.deque(maxlen=8)\n"
        "    m._make_callbacks()\n"
        "    del m\n"
        "gc.collect()\n"
        "junk = [bytearray(64) for _ in range(200000)]   # reuse the freed memory\n"
        "from fmpy.fmi2 import defaultCallbacks\n"
        "defaultCallbacks.logger(None, b'probe', 3, b'logStatusError', b'after the master')\n"
        "print('ok')\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and proc.stdout.strip().endswith("ok"), (proc.returncode, proc.stderr[-2000:])
