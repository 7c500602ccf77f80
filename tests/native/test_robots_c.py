"""The robot models in C (native/c/generated/<robot>.c, fob_robot.h) against the generated Python.

* regeneration: scripts/derive_robots.py --out-dir writes the .py and .c files byte for byte as
  committed (the .py check is tests/test_robots.py's; this one covers the C twin from the same run);
* every generated C function, compiled, against the generated Python function of the same name on
  random states and parameters: bit for bit (the same cse'd expressions in the same order; libm
  sin/cos/pow are what Python's math calls, x**2 goes through py_pow so the compiler cannot turn it
  into x*x; -std=c99 keeps a*b + c from contracting into an FMA);
* the structure data (B, S, perm, channel_perm, points, defaults) against RobotModel;
* fob_robot_check's messages against validate_params; fob_robot_impact against RobotModel.impact
  (LU with partial pivoting against numpy's LAPACK: a few ulps, the measured figure asserted).
"""

from __future__ import annotations

import ctypes
import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fobiped_fmu.errors import ParameterError
from fobiped_fmu.native import toolchain
from fobiped_fmu.blocks.robots import DESCRIPTIONS, get_robot

ROOT = Path(__file__).resolve().parents[2]
C_DIR = toolchain.C_DIR
ROBOTS = ["two_link", "rabbit"]
D = ctypes.POINTER(ctypes.c_double)
I = ctypes.POINTER(ctypes.c_int)
S = ctypes.POINTER(ctypes.c_char_p)
V = None


def _fn(*args, res=None):
    return ctypes.CFUNCTYPE(res, *args)


class Robot(ctypes.Structure):
    """ctypes mirror of struct fob_robot (fob_robot.h), member for member."""

    _fields_ = [
        ("name", ctypes.c_char_p), ("description_hash", ctypes.c_char_p), ("n", ctypes.c_int), ("m", ctypes.c_int),
        ("n_phys", ctypes.c_int), ("phys_names", S), ("phys_defaults", D), ("phys_bounds", I), ("phys_docs", S),
        ("i_g", ctypes.c_int), ("i_slope", ctypes.c_int), ("i_mu", ctypes.c_int),
        ("n_P", ctypes.c_int), ("P_index", I), ("n_K", ctypes.c_int),
        ("B", D), ("S", D), ("n_controlled", ctypes.c_int), ("controlled", I),
        ("n_uncontrolled", ctypes.c_int), ("uncontrolled", I), ("channel_perm", I), ("perm", I),
        ("phase", D), ("phase_offset", ctypes.c_double), ("n_points", ctypes.c_int), ("point_names", S),
        ("hip_point", ctypes.c_int), ("swing_point", ctypes.c_int), ("n_body", ctypes.c_int), ("body_points", I),
        ("n_links", ctypes.c_int), ("n_state_terms", ctypes.c_int),
        ("constants", _fn(D, D)), ("mass", _fn(D, D, D)), ("mass_ext", _fn(D, D, D)), ("dmass", _fn(D, D, D)),
        ("potential", _fn(D, D, res=ctypes.c_double)), ("gravity", _fn(D, D, D)), ("points", _fn(D, D, D)),
        ("coms", _fn(D, D, D)), ("swing_foot", _fn(D, D, D)), ("swing_jacobian", _fn(D, D, D)),
        ("grad_qH", _fn(D, D, D, D)), ("mass_solve", _fn(D, D, D, D)), ("state_terms", _fn(D, D, D)),
        ("rhs", _fn(D, D, D, ctypes.c_double, D)), ("mass_rows", _fn(D, D, D)), ("points_flat", _fn(D, D, D)),
        ("mdot_qd", _fn(D, D, D, D)), ("nominal_terms", _fn(D, D, D, D, D, D, D, D, D)),
    ]


class Ground(ctypes.Structure):
    _fields_ = [(k, ctypes.c_double) for k in ("tan_s", "tdx", "tdy", "ndx", "ndy", "mu")]


MAXN = 8


class Impact(ctypes.Structure):
    _fields_ = [("q_plus", ctypes.c_double * MAXN), ("qdot_plus", ctypes.c_double * MAXN),
                ("p_plus", ctypes.c_double * MAXN), ("impulse", ctypes.c_double * 2),
                ("impulse_xy", ctypes.c_double * 2), ("qe_dot_plus", ctypes.c_double * (MAXN + 2)),
                ("in_friction_cone", ctypes.c_int)]


class Msg(ctypes.Structure):
    _fields_ = [("text", ctypes.c_char * 512)]


@pytest.fixture(scope="module")
def libs(tmp_path_factory):
    out = {}
    d = tmp_path_factory.mktemp("robots_c")
    for name in ROBOTS:
        src = [C_DIR / "common" / "fob_common.c", C_DIR / "kernels" / "robot.c", C_DIR / "generated" / f"{name}.c"]
        path = d / f"{name}.so"
        warnings = toolchain.compile_shared(src, path, toolchain.BASE_FLAGS + toolchain.WARN_FLAGS + ("-pedantic",))
        assert warnings.strip() == "", warnings   # -std=c99 -Wall -Wextra -pedantic clean
        lib = ctypes.CDLL(str(path))
        lib.fob_robot_check.argtypes = [ctypes.POINTER(Robot), D, ctypes.POINTER(Msg)]
        lib.fob_robot_phase.argtypes = [ctypes.POINTER(Robot), D]
        lib.fob_robot_phase.restype = ctypes.c_double
        lib.fob_robot_ground.argtypes = [ctypes.POINTER(Robot), D, ctypes.POINTER(Ground)]
        lib.fob_robot_contact.argtypes = [ctypes.POINTER(Robot), D, ctypes.POINTER(Ground), D, D, D]
        lib.fob_robot_impact.argtypes = [ctypes.POINTER(Robot), D, ctypes.POINTER(Ground), D, D,
                                         ctypes.POINTER(Impact), ctypes.POINTER(Msg)]
        out[name] = (lib, Robot.in_dll(lib, f"fob_robot_{name}"))
    return out


def arr(vals):
    a = (ctypes.c_double * max(1, len(vals)))(*vals)
    return a


def buf(k):
    return (ctypes.c_double * max(1, k))()


def random_q(name, rng):
    if name == "rabbit":
        return (np.array([math.pi, math.pi, 0.0, 0.0, 0.0]) + rng.uniform(-0.6, 0.6, 5)).tolist()
    return rng.uniform(-0.6, 0.6, 2).tolist()


def phys_of(model):
    return [float(getattr(model.params, f.name)) for f in dataclasses.fields(model.params)]


def same_bits(a, b):
    """Equal as IEEE doubles (0.0 == -0.0 counted equal: the Python functions leave structural zeros
    as the zeroed array's +0.0 where C writes +0.0 too, but a computed -0.0 may print either)."""
    return list(map(float, a)) == list(map(float, b))


# ---- regeneration --------------------------------------------------------------------------------
@pytest.mark.slow
def test_regeneration_is_byte_identical(tmp_path):
    """scripts/derive_robots.py (about 10 s of sympy, under the 20 s of a slow mark) writes the committed .py and .c files."""
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "derive_robots.py"), "--out-dir", str(tmp_path)],
                          capture_output=True, text=True, env={**__import__("os").environ,
                                                               "PYTHONPATH": str(ROOT / "src")})
    assert proc.returncode == 0, proc.stderr
    for name in ROBOTS:
        assert (tmp_path / f"{name}.py").read_bytes() == (ROOT / "src/fobiped_fmu/blocks/robots/_generated" / f"{name}.py").read_bytes()
        assert (tmp_path / f"{name}.c").read_bytes() == (C_DIR / "generated" / f"{name}.c").read_bytes()


def test_generated_c_header_says_do_not_edit():
    for name in ROBOTS:
        head = (C_DIR / "generated" / f"{name}.c").read_text().splitlines()[:2]
        assert "Generated by scripts/derive_robots.py" in head[0] and "Do not edit" in head[1]


# ---- structure ------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ROBOTS)
def test_structure_matches_robot_model(libs, name):
    _, r = libs[name]
    model = get_robot(name)
    desc, cls = DESCRIPTIONS[name]
    n, m = model.n, model.m
    assert (r.name.decode(), r.description_hash.decode(), r.n, r.m) == (name, model.generated.DESCRIPTION_HASH, n, m)
    fields = dataclasses.fields(cls)
    assert [r.phys_names[i].decode() for i in range(r.n_phys)] == [f.name for f in fields]
    assert [r.phys_defaults[i] for i in range(r.n_phys)] == [f.default for f in fields]
    assert r.n_P == len(desc.params) and [r.P_index[i] for i in range(r.n_P)] == [
        [f.name for f in fields].index(p) for p in desc.params]
    assert r.n_K == len(model.constants)
    np.testing.assert_array_equal(np.ctypeslib.as_array(r.B, (n, m)), model.B)
    np.testing.assert_array_equal(np.ctypeslib.as_array(r.S, model.S.shape), model.S)
    assert [r.controlled[i] for i in range(r.n_controlled)] == model.controlled
    assert [r.uncontrolled[i] for i in range(r.n_uncontrolled)] == model._uncontrolled
    assert [r.channel_perm[i] for i in range(m)] == model.channel_perm
    assert [r.perm[i] for i in range(n)] == model._perm
    assert [r.phase[i] for i in range(n)] == model._phase.tolist() and r.phase_offset == model._phase_offset
    assert [r.point_names[i].decode() for i in range(r.n_points)] == model.point_names
    assert r.hip_point == model.hip_index
    assert r.swing_point == model.point_names.index(desc.swing_foot)
    assert [r.body_points[i] for i in range(r.n_body)] == model.body_points
    assert r.n_links == len(desc.links) and r.n_state_terms == 2 * n + 1 + 2 * len(model.point_names)
    assert (r.phys_names[r.i_g], r.phys_names[r.i_slope], r.phys_names[r.i_mu]) == (b"g", b"slope", b"mu")


# ---- every generated function, bit for bit ------------------------------------------------------
def _overrides(name, rng):
    """Random physical parameters near the defaults (the hoisted constants K depend on them)."""
    cls = DESCRIPTIONS[name][1]
    out = {}
    for f in dataclasses.fields(cls):
        if f.name in ("slope",):
            out[f.name] = float(rng.uniform(-0.2, 0.2))
        elif f.name != "mu":
            out[f.name] = float(f.default) * float(rng.uniform(0.7, 1.3)) if f.default else float(rng.uniform(0.0, 0.5))
    return out


@pytest.mark.parametrize("name", ROBOTS)
def test_every_function_bit_identical(libs, name):
    lib, r = libs[name]
    rng = np.random.default_rng(2024)
    mismatches = []
    for trial in range(40):
        model = get_robot(name, **(_overrides(name, rng) if trial % 2 else {}))
        gen, P, K = model.generated, model._P, model.constants
        n, npts, nl = model.n, len(model.point_names), len(model.description.links)
        cK = buf(r.n_K)
        r.constants(arr(phys_of(model)), cK)
        if list(cK[:r.n_K]) != list(K):
            mismatches.append(("constants", trial))
        q = random_q(name, rng)
        qd = rng.normal(0, 2, n).tolist()
        p = rng.normal(0, 3, n).tolist()
        v = rng.normal(0, 1, n).tolist()
        f = rng.normal(0, 5, n).tolist()
        gs = float(rng.uniform(0.5, 1.5))
        cq = arr(q)

        def py_fill(fn, shape, *args):
            out = np.zeros(shape)
            fn(*args, out)
            return out.ravel().tolist()

        def c_call(fn, size, *args):
            out = buf(size)
            fn(*args, out)
            return list(out[:size])

        checks = {
            "mass": (py_fill(gen.mass, (n, n), q, P), c_call(r.mass, n * n, cq, cK)),
            "mass_ext": (py_fill(gen.mass_ext, (n + 2, n + 2), q, P), c_call(r.mass_ext, (n + 2) ** 2, cq, cK)),
            "dmass": (py_fill(gen.dmass, (n, n, n), q, P), c_call(r.dmass, n ** 3, cq, cK)),
            "potential": ([gen.potential(q, P)], [r.potential(cq, cK)]),
            "gravity": (py_fill(gen.gravity, (n,), q, P), c_call(r.gravity, n, cq, cK)),
            "points": (py_fill(gen.points, (npts, 2), q, P), c_call(r.points, 2 * npts, cq, cK)),
            "coms": (py_fill(gen.coms, (nl, 2), q, P), c_call(r.coms, 2 * nl, cq, cK)),
            "swing_foot": (py_fill(gen.swing_foot, (2,), q, P), c_call(r.swing_foot, 2, cq, cK)),
            "swing_jacobian": (py_fill(gen.swing_jacobian, (2, n), q, P), c_call(r.swing_jacobian, 2 * n, cq, cK)),
            "grad_qH": (py_fill(gen.grad_qH, (n,), q, qd, P), c_call(r.grad_qH, n, cq, arr(qd), cK)),
            "mass_solve": (list(gen.mass_solve(q, v, K)), c_call(r.mass_solve, n, cq, arr(v), cK)),
            "state_terms": (list(gen.state_terms(q + p, K)), c_call(r.state_terms, r.n_state_terms, arr(q + p), cK)),
            "rhs": (list(gen.rhs(q + p, f, K, gs)), None),
            "mass_rows": ([x for row in gen.mass_rows(q, K) for x in row], c_call(r.mass_rows, n * n, cq, cK)),
            "points_flat": (list(gen.points_flat(q, K)), c_call(r.points_flat, 2 * npts, cq, cK)),
            "mdot_qd": (list(gen.mdot_qd(q, qd, K)), c_call(r.mdot_qd, n, cq, arr(qd), cK)),
        }
        dx = buf(2 * n)
        r.rhs(arr(q + p), arr(f), cK, gs, dx)
        checks["rhs"] = (checks["rhs"][0], list(dx[:2 * n]))
        o = [buf(n), buf(n), buf(n * n), buf(n), buf(n)]
        r.nominal_terms(cq, arr(p), arr(v), cK, *o)
        qd_, g_, rows_, mdq_, w_ = gen.nominal_terms(q, p, v, K)
        checks["nominal_terms"] = (list(qd_) + list(g_) + [x for row in rows_ for x in row] + list(mdq_) + list(w_),
                                   list(o[0][:n]) + list(o[1][:n]) + list(o[2][:n * n]) + list(o[3][:n]) + list(o[4][:n]))
        for fname, (a, b) in checks.items():
            if not same_bits(a, b):
                mismatches.append((fname, trial, max(abs(x - y) for x, y in zip(a, b))))
    assert mismatches == []


# ---- helpers of kernels/robot.c -------------------------------------------------------------------
@pytest.mark.parametrize("name", ROBOTS)
def test_check_messages_match_validate_params(libs, name):
    lib, r = libs[name]
    cls = DESCRIPTIONS[name][1]
    defaults = [f.default for f in dataclasses.fields(cls)]
    msg = Msg()
    assert lib.fob_robot_check(ctypes.byref(r), arr(defaults), ctypes.byref(msg)) == 0
    for i, f in enumerate(dataclasses.fields(cls)):
        for bad in (-1.5, 0.0, float("nan"), float("inf"), 2.0):
            vals = list(defaults)
            vals[i] = bad
            try:
                cls(**{f.name: bad})
                expected = None
            except ParameterError as exc:
                expected = str(exc)
            status = lib.fob_robot_check(ctypes.byref(r), arr(vals), ctypes.byref(msg))
            assert (status, msg.text.decode() if status else None) == ((2, expected) if expected else (0, None))


@pytest.mark.parametrize("name", ROBOTS)
def test_phase_and_contact(libs, name):
    lib, r = libs[name]
    rng = np.random.default_rng(7)
    model = get_robot(name, slope=0.05)
    phys = arr(phys_of(model))
    K = buf(r.n_K)
    r.constants(phys, K)
    gr = Ground()
    lib.fob_robot_ground(ctypes.byref(r), phys, ctypes.byref(gr))
    for _ in range(20):
        q = random_q(name, rng)
        assert lib.fob_robot_phase(ctypes.byref(r), arr(q)) == model.phase(q)
        g, a = ctypes.c_double(), ctypes.c_double()
        lib.fob_robot_contact(ctypes.byref(r), K, ctypes.byref(gr), arr(q), ctypes.byref(g), ctypes.byref(a))
        assert (g.value, a.value) == model.contact_fast(q)


@pytest.mark.parametrize("name", ROBOTS)
def test_impact_map_against_numpy(libs, name):
    """fob_robot_impact vs RobotModel.impact: LU with partial pivoting in C, LAPACK (OpenBLAS) in
    numpy: the same algorithm up to the kernels' rounding order (OpenBLAS's blocked getrf/getrs and
    FMA gemv). Measured: 4.4e-15 (two-link), 7.2e-15 (RABBIT) relative to the largest entry of each
    result; asserted 1e-13."""
    lib, r = libs[name]
    rng = np.random.default_rng(11)
    model = get_robot(name, slope=0.05)
    phys = arr(phys_of(model))
    K = buf(r.n_K)
    r.constants(phys, K)
    gr = Ground()
    lib.fob_robot_ground(ctypes.byref(r), phys, ctypes.byref(gr))
    n, worst = model.n, 0.0
    for _ in range(50):
        q = random_q(name, rng)
        qd = rng.normal(0, 1.5, n).tolist()
        res = Impact()
        msg = Msg()
        assert lib.fob_robot_impact(ctypes.byref(r), K, ctypes.byref(gr), arr(q), arr(qd), ctypes.byref(res),
                                    ctypes.byref(msg)) == 0, msg.text
        ref = model.impact(np.array(q), np.array(qd))
        assert list(res.q_plus[:n]) == ref.q_plus.tolist()
        for got, want in ((res.qdot_plus[:n], ref.qdot_plus), (res.p_plus[:n], ref.p_plus),
                          (res.impulse[:2], ref.impulse), (res.impulse_xy[:2], ref.impulse_xy),
                          (res.qe_dot_plus[:n + 2], ref.qe_dot_plus)):
            want = np.asarray(want)
            worst = max(worst, float(np.max(np.abs(np.array(got) - want)) / max(1.0, np.max(np.abs(want)))))
        assert bool(res.in_friction_cone) == ref.in_friction_cone
    print(f"{name}: impact map max relative difference {worst:.2e}")
    assert worst <= 1e-13
