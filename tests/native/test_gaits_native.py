"""The gait kernels (kernels/two_link_gait.c, kernels/rabbit_gait.c) against the Python cores.

RABBIT: the kernel does the Python's plain-float operations in the same order, so every output is
compared with == (bit-identical). Two-link: the run-time evaluation is the Python's too, but two
numbers of the construction come from other algorithms than numpy's: qdot_start (the impact map of
kernels/robot.c, LU in C instead of LAPACK: 1.3e-15 relative on the default end state) and the
leg-passing time t_p (bisection instead of np.roots' companion-matrix eigenvalues: 1 ulp here).
The outputs then differ by ~1e-15 relative; the paper-case test allows 1e-13 relative (the
measured figure is ~2e-15) and a separate test shows that a Python core given the kernel's
qdot_start and t_p gives the kernel's outputs bit for bit.
"""

import json
import math

import numpy as np
import pytest

from fobiped_fmu.errors import InputError, ParameterError, StateError
from fobiped_fmu.blocks.gait.two_link import TwoLinkGait
from fobiped_fmu.native.harness import NativeCore, python_core
from tests.native.recording import max_difference, record_block, replay

CASES = ["two_link_fractional", "two_link_adaptive", "two_link_no_estimate",
         "rabbit_fractional", "rabbit_adaptive", "rabbit_no_estimate"]
TWO_LINK_REL = 1e-13   # see the module docstring (measured ~2e-15)


def _exact(a: dict, b: dict) -> bool:
    return set(a) == set(b) and all(np.array_equal(np.asarray(a[k]), np.asarray(b[k])) for k in a)


# ---- the paper cases -------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("case", CASES)
def test_paper_case_replay(case):
    rec = record_block(case, "gait", 10.0)
    assert rec.impacts >= 9 and not rec.fallen         # through the impacts of a 10 s walk
    nat, ref = NativeCore(rec.model, **rec.params), python_core(rec.model, **rec.params)
    a, b = [dict(nat.outputs)], [dict(ref.outputs)]  # the initial outputs (tau = 0 / the fixed point)
    a += replay(nat, rec.steps)
    b += replay(ref, rec.steps)
    assert all(_exact(x, y) for x, y in zip(b[1:], rec.outputs))   # the fresh core repeats the run
    assert len(a) == len(rec.steps) + 1 == 10002
    for x, y in zip(a, b):                                     # stamps and phase: exact
        assert x["segment"] == y["segment"] and x["t_sample"] == y["t_sample"]
    if case.startswith("rabbit"):
        assert all(_exact(x, y) for x, y in zip(a, b))
    else:
        diff = max_difference(b, a)
        assert diff["phase"][0] == 0.0
        for port in ("q_d", "qdot_d"):
            assert diff[port][2] <= TWO_LINK_REL, (port, diff[port])


def _python_twin(nat_lib):
    """A Python TwoLinkGait on the kernel's qdot_start (fob_robot_impact of the kernel's library)
    and t_p (the kernel's bisection, the same float operations in Python)."""
    import ctypes

    class Impact(ctypes.Structure):
        _fields_ = [("q_plus", ctypes.c_double * 8), ("qdot_plus", ctypes.c_double * 8),
                    ("p_plus", ctypes.c_double * 8), ("impulse", ctypes.c_double * 2),
                    ("impulse_xy", ctypes.c_double * 2), ("qe_dot_plus", ctypes.c_double * 10),
                    ("in_friction_cone", ctypes.c_int)]

    class Ground(ctypes.Structure):
        _fields_ = [(k, ctypes.c_double) for k in ("tan_s", "tdx", "tdy", "ndx", "ndy", "mu")]

    from fobiped_fmu.blocks.robots import get_robot
    model = get_robot("two_link")
    robot = ctypes.c_void_p(ctypes.addressof(ctypes.c_ubyte.in_dll(nat_lib, "fob_robot_two_link")))
    # K = constants(default parameters): the Python model's K (the generated C constants give the same
    # doubles, tests/native/test_robots_c.py)
    K = np.array(model.constants, dtype=float)
    gr = Ground()
    pd = ctypes.POINTER(ctypes.c_double)
    defaults = np.array([float(getattr(model.params, f)) for f in model.params.__dataclass_fields__])
    nat_lib.fob_robot_ground(robot, defaults.ctypes.data_as(pd), ctypes.byref(gr))
    q_end, v_end = np.array(TwoLinkGait().params.q_end), np.array(TwoLinkGait().params.qdot_end)
    imp, msg = Impact(), ctypes.create_string_buffer(512)
    st = nat_lib.fob_robot_impact(robot, K.ctypes.data_as(pd), ctypes.byref(gr), q_end.ctypes.data_as(pd),
                                  v_end.ctypes.data_as(pd), ctypes.byref(imp), msg)
    assert st == 0, msg.value
    vs = (imp.qdot_plus[0], imp.qdot_plus[1])
    g = TwoLinkGait(qdot_start=vs)
    u = g._u

    def horner(x):
        y = 0.0
        for c in u:
            y = y * x + c
        return y

    lo, hi = 0.0, g._T
    while True:
        mid = 0.5 * (lo + hi)
        if not (lo < mid < hi):
            break
        f = horner(mid)
        if f > 0.0:
            lo = mid
        elif f < 0.0:
            hi = mid
        else:
            lo = hi = mid
            break
    t_p = lo if abs(horner(lo)) <= abs(horner(hi)) else hi
    T = g._T
    ve = g.params.qdot_end
    a = -(vs[0] + vs[1]) / (t_p * T)
    b = (-(ve[0] + ve[1]) / (T * (T - t_p)) - a) / T
    tt = np.poly1d([1.0, 0.0])
    sigma = tt * (tt - t_p) * (T - tt) * (a + b * tt) + float(g.params.clearance) * tt ** 2 * (T - tt) ** 2 * (tt - t_p)
    g._s = [float(c) for c in sigma.coeffs]
    g._ds = [float(c) for c in np.polyder(sigma).coeffs]
    g._end = g._eval(T)
    g.reset()
    return g, vs, t_p


def test_two_link_differences_are_only_qdot_start_and_t_p():
    nat = NativeCore("TwoLinkGait")
    ref = python_core("TwoLinkGait")
    twin, vs, t_p = _python_twin(nat._lib)
    # the two numbers, measured: qdot_start within 2e-15 relative, t_p within 4 ulp of np.roots
    assert np.max(np.abs(np.subtract(vs, ref.qdot_start))) <= 2e-15 * np.max(np.abs(ref.qdot_start))
    assert abs(t_p - ref.t_p) <= 4 * np.spacing(ref.t_p)
    assert _exact(nat.outputs, twin.outputs)
    for tau in np.linspace(-0.05, 1.5, 3101).tolist():
        u = {"impact_count": 4, "last_impact_time": 7.0 - tau}
        assert _exact(nat.step(7.0, 1e-3, u), twin.step(7.0, 1e-3, u)), tau


# ---- two-link: other parameter sets, the whole phase range -----------------------------------
TWO_LINK_SETS = [
    {},
    {"step_time": 0.8, "clearance": 0.0},
    {"step_time": 1.3, "clearance": 2.5, "qdot_end": (-1.0, 0.2)},
    {"slope": 0.05, "q_start": (0.3, -0.4), "q_end": (-0.4, 0.3), "qdot_end": (-0.6, 0.25)},
]


@pytest.mark.parametrize("kw", TWO_LINK_SETS)
def test_two_link_phase_sweep(kw):
    nat, ref = NativeCore("TwoLinkGait", **kw), python_core("TwoLinkGait", **kw)
    T = ref._T
    outs_n, outs_p = [nat.outputs], [ref.outputs]
    for k, tau in enumerate(np.linspace(-0.1, 1.6 * T, 4001).tolist()):
        u = {"impact_count": k % 7, "last_impact_time": 3.0 - tau}
        outs_n.append(dict(nat.step(3.0, 1e-3, u)))
        outs_p.append(dict(ref.step(3.0, 1e-3, u)))
    diff = max_difference(outs_p, outs_n)
    for port in ("phase", "segment", "t_sample"):
        assert diff[port][0] == 0.0, port
    for port in ("q_d", "qdot_d"):
        assert diff[port][2] <= TWO_LINK_REL, (port, diff[port])


# ---- RABBIT: every branch of h_d -------------------------------------------------------------
@pytest.mark.parametrize("s_margin", [0.0, 0.1, 0.5])
def test_rabbit_phase_sweep_and_margins(s_margin):
    nat, ref = NativeCore("RabbitGait", s_margin=s_margin), python_core("RabbitGait", s_margin=s_margin)
    assert _exact(nat.outputs, ref.outputs)
    rng = np.random.default_rng(7)
    g = ref.gait
    for k, s in enumerate(np.linspace(-0.8, 1.8, 2601).tolist()):
        q = g.q_plus + (g.q_minus - g.q_plus) * s + rng.normal(scale=0.05, size=5)
        qdot = g.qdot_plus + rng.normal(scale=0.5, size=5)
        u = {"impact_count": k // 100, "last_impact_time": 0.25, "q": q, "qdot": qdot}
        a, b = nat.step(0.001 * k, 1e-3, u), ref.step(0.001 * k, 1e-3, u)
        assert _exact(a, b), (k, s)
    assert nat.get_state() != NativeCore("RabbitGait", s_margin=s_margin).get_state()


# ---- parameters ------------------------------------------------------------------------------
@pytest.mark.parametrize("kw", [
    {"step_time": 0.0}, {"step_time": -1.0}, {"step_time": math.inf},
    {"qdot_end": (0.3, 0.3)}, {"qdot_end": (math.nan, 0.3)},
    {"q_start": (0.2, -0.3)}, {"q_end": (0.2, -0.3)}, {"q_start": (-0.4799655442984406, 0.2181661564992912)},
    {"clearance": -1.0}, {"clearance": math.nan}, {"slope": 2.0}, {"slope": -1.6},
    {"qdot_end": (-3.0, 2.9)},            # the leg separation is not monotone
])
def test_two_link_bad_parameters_same_message(kw):
    with pytest.raises(ParameterError) as py_err:
        python_core("TwoLinkGait", **kw)
    with pytest.raises(ParameterError) as c_err:
        NativeCore("TwoLinkGait", **kw)
    if "qdot_start" in str(py_err.value):
        # names the computed qdot_start: its digits come from the C impact map
        assert str(c_err.value).split(" = ")[0] == str(py_err.value).split(" = ")[0]
        assert str(c_err.value).split(": ", 1)[1] == str(py_err.value).split(": ", 1)[1]
    else:
        assert str(c_err.value) == str(py_err.value)


@pytest.mark.parametrize("s_margin", [-0.01, 0.51, math.nan, math.inf])
def test_rabbit_bad_s_margin_same_message(s_margin):
    with pytest.raises(ParameterError) as py_err:
        python_core("RabbitGait", s_margin=s_margin)
    with pytest.raises(ParameterError) as c_err:
        NativeCore("RabbitGait", s_margin=s_margin)
    assert str(c_err.value) == str(py_err.value)


def test_tune_keeps_fixed_parameters():
    nat = NativeCore("TwoLinkGait")
    nat.tune()                                            # same values: accepted
    with pytest.raises(ParameterError, match="clearance = 4.0 cannot be changed"):
        nat.tune(clearance=4.0)
    with pytest.raises(ParameterError, match=r"step_time = 0.0 must be > 0"):
        nat.tune(step_time=0.0)
    rab = NativeCore("RabbitGait")
    rab.tune()
    with pytest.raises(ParameterError, match="s_margin = 0.2 cannot be changed"):
        rab.tune(s_margin=0.2)


# ---- the gait as numbers (no gait_file in the FMUs: the scenario layer reads a file into them) ----
def _packaged():
    from importlib.resources import files
    from fobiped_fmu.blocks.gait import rabbit
    return json.loads((files(rabbit.__package__) / "data" / rabbit.DEFAULT_GAIT_FILE).read_text("utf-8"))


def _rabbit_inputs(n=400):
    rec = []
    rng = np.random.default_rng(3)
    g = python_core("RabbitGait").gait
    for k in range(n):
        s = -0.3 + 1.6 * k / n
        rec.append((0.001 * k, 1e-3, {"impact_count": k // 50, "last_impact_time": 0.0,
                                      "q": g.q_plus + (g.q_minus - g.q_plus) * s + rng.normal(scale=0.02, size=5),
                                      "qdot": g.qdot_plus + rng.normal(scale=0.2, size=5)}))
    return rec


def test_default_gait_numbers_are_the_packaged_file():
    """The FMU's gait parameters default to the packaged file's doubles, bit for bit (json.load)."""
    from fobiped_fmu.native.modeldesc import interface
    d = _packaged()
    specs = {s.name: s for s in interface("RabbitGait").specs}
    assert [x for row in specs["alpha"].default for x in row] == [x for row in d["alpha"] for x in row]
    assert (specs["theta_plus"].default, specs["theta_minus"].default) == (d["theta_plus"], d["theta_minus"])
    assert list(specs["q_plus"].default) == d["fixed_point"]["q_plus"]
    assert list(specs["qdot_plus"].default) == d["fixed_point"]["qdot_plus"]
    assert "gait_file" not in specs and all(s.kind == "Real" for s in specs.values())


@pytest.mark.parametrize("edit", ["same", "scaled"])
def test_gait_numbers_same_as_gait_file(tmp_path, edit):
    """A gait given as numbers to the kernel = the Python core reading the same gait from a file
    (what the scenario layer does for gait_file: blocks.gait.rabbit.resolve_gait_file)."""
    from fobiped_fmu.blocks.gait.rabbit import resolve_gait_file
    d = _packaged()
    if edit == "scaled":       # another gait: alpha and the fixed point moved, other phase range
        d["alpha"] = (np.asarray(d["alpha"]) * 0.97 + 0.01).tolist()
        d["theta_minus"] = d["theta_minus"] * 1.1
        d["fixed_point"]["qdot_plus"] = [v * 1.05 for v in d["fixed_point"]["qdot_plus"]]
    path = tmp_path / "gait.json"
    path.write_text(json.dumps(d, indent=1), "utf-8")
    numbers = resolve_gait_file({"gait_file": str(path)})
    assert set(numbers) == {"alpha", "theta_plus", "theta_minus", "q_plus", "qdot_plus"}
    nat, ref = NativeCore("RabbitGait", **numbers), python_core("RabbitGait", gait_file=str(path))
    assert _exact(nat.outputs, ref.outputs)
    steps = _rabbit_inputs()
    a, b = replay(nat, steps), replay(ref, steps)
    assert all(_exact(x, y) for x, y in zip(a, b))
    same_as_default = all(_exact(x, y) for x, y in zip(a, replay(NativeCore("RabbitGait"), steps)))
    assert same_as_default == (edit == "same")


@pytest.mark.parametrize("kw", [
    {"theta_minus": -0.24509736666668092},                          # = theta_plus
    {"alpha": [[math.nan] * 4] + [[0.1] * 4] * 5},
    {"alpha": [[0.1] * 4] * 3 + [[0.1, 0.1, 2e3, 0.1]] + [[0.1] * 4] * 2},
    {"theta_plus": math.inf}, {"q_plus": [0.0, 0.0, 0.0, 0.0, 1e4]}, {"qdot_plus": [0.0, -2e4, 0.0, 0.0, 0.0]},
])
def test_rabbit_bad_gait_numbers_same_message(kw):
    with pytest.raises(ParameterError) as py_err:
        python_core("RabbitGait", **kw)
    with pytest.raises(ParameterError) as c_err:
        NativeCore("RabbitGait", **kw)
    assert str(c_err.value) == str(py_err.value)


def test_gait_file_errors_are_the_scenario_layers(tmp_path):
    """A bad gait file is refused where it is read (RabbitGaitParams / resolve_gait_file), naming it."""
    from fobiped_fmu.blocks.gait.rabbit import resolve_gait_file
    missing = tmp_path / "nope.json"
    with pytest.raises(ParameterError, match="gait_file = .*nope.json.* cannot be read"):
        resolve_gait_file({"gait_file": str(missing)})
    d = _packaged()
    d["alpha"] = d["alpha"][:5]
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(d), "utf-8")
    with pytest.raises(ParameterError, match=r"gait data: alpha has shape \(5, 4\), expected \(6, 4\)"):
        python_core("RabbitGait", gait_file=str(bad))


# ---- state, reset, non-finite inputs ---------------------------------------------------------
@pytest.mark.parametrize("model,inputs", [
    ("TwoLinkGait", lambda k: {"impact_count": k // 300, "last_impact_time": 0.3 * (k // 300)}),
    ("RabbitGait", None),
])
def test_state_round_trip_and_reset(model, inputs):
    steps = _rabbit_inputs(600) if inputs is None else [(0.001 * k, 1e-3, inputs(k)) for k in range(600)]
    nat, ref = NativeCore(model), python_core(model)
    fresh = NativeCore(model).get_state()
    replay(nat, steps[:300])
    replay(ref, steps[:300])
    blob, pstate = nat.get_state(), ref.get_state()
    after = replay(nat, steps[300:])
    nat.set_state(blob)
    assert nat.get_state() == blob
    assert all(_exact(x, y) for x, y in zip(after, replay(nat, steps[300:])))
    other = NativeCore(model)
    other.set_state(blob)                                 # a fresh instance takes the blob
    assert other.get_state() == blob
    ref.set_state(pstate)                                 # and holds what the Python core holds
    diff = max_difference([ref.outputs], [other.outputs])
    assert all(d[0] == 0.0 for d in diff.values()) if model == "RabbitGait" else \
        all(d[2] <= TWO_LINK_REL for d in diff.values())
    nat.reset()
    assert nat.get_state() == fresh and _exact(nat.outputs, NativeCore(model).outputs)
    # malformed blobs: Error, the state kept
    for bad in (b"", blob[:-1], blob + b"\0", b"x" * len(blob), NativeCore("RabbitGait" if model == "TwoLinkGait"
                                                                            else "TwoLinkGait").get_state()):
        with pytest.raises(StateError):
            other.set_state(bad)
        assert other.get_state() == blob


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_inputs_discard_naming_the_input(bad):
    nat = NativeCore("TwoLinkGait")
    nat.step(0.5, 1e-3, {"impact_count": 0, "last_impact_time": 0.0})
    blob = nat.get_state()
    with pytest.raises(InputError, match=f"non-finite input: last_impact_time = {bad}"):
        nat.step(0.501, 1e-3, {"impact_count": 0, "last_impact_time": bad})
    assert nat.get_state() == blob
    with pytest.raises(InputError, match=r"t = nan is not a finite number"):
        nat.step(math.nan, 1e-3, {"impact_count": 0, "last_impact_time": 0.0})
    with pytest.raises(InputError, match=r"h = 0.0 must be a finite number > 0"):
        nat.step(0.5, 0.0, {"impact_count": 0, "last_impact_time": 0.0})
    assert nat.get_state() == blob

    rab, ref = NativeCore("RabbitGait"), python_core("RabbitGait")
    t, h, u = _rabbit_inputs(1)[0]
    rab.step(t, h, u)
    blob = rab.get_state()
    for port in ("q", "qdot"):
        v = u[port].copy()
        v[2] = bad
        v[4] = bad
        with pytest.raises(InputError) as py_err:
            ref.step(t, h, {**u, port: v})
        with pytest.raises(InputError) as c_err:
            rab.step(t, h, {**u, port: v})
        assert str(c_err.value) == str(py_err.value) == f"non-finite input: {port}[3] = {bad}, {port}[5] = {bad}"
        assert rab.get_state() == blob
    # last_impact_time is not used by the RABBIT gait (the Python ignores it); the kernel refuses it
    with pytest.raises(InputError, match=f"non-finite input: last_impact_time = {bad}"):
        rab.step(t, h, {**u, "last_impact_time": bad})
    assert rab.get_state() == blob


def test_non_finite_output_discard():
    nat = NativeCore("TwoLinkGait")
    blob = nat.get_state()
    with pytest.raises(InputError, match=r"non-finite output: q_d\[1\] = -?inf"):
        nat.step(1e308, 1e-3, {"impact_count": 0, "last_impact_time": -1e308})
    assert nat.get_state() == blob
    rab = NativeCore("RabbitGait")
    t, h, u = _rabbit_inputs(400)[200]                   # s = 0.5: inside the Bezier range
    blob = rab.get_state()
    with pytest.raises(InputError, match=r"non-finite output: qdot_d\[1\] = -?inf"):
        rab.step(t, h, {**u, "qdot": np.full(5, 1e308)})     # theta_dot overflows
    assert rab.get_state() == blob


def test_interfaces_match_python():
    for model in ("TwoLinkGait", "RabbitGait"):
        nat, ref = NativeCore(model), python_core(model)
        assert [(p.name, p.size, p.kind) for p in nat.input_ports()] == \
               [(p.name, p.size, p.kind) for p in ref.input_ports()]
        assert [(p.name, p.size, p.kind) for p in nat.output_ports()] == \
               [(p.name, p.size, p.kind) for p in ref.output_ports()]
        assert nat.sampled and nat.block == "gait"
        assert {k: tuple(v) for k, v in nat.feedthrough.items()} == {k: tuple(v) for k, v in ref.feedthrough.items()}
