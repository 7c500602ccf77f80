"""Physics of the robot models (docs/equations.md §1): M, V, G, grad_qH, guard, phase, impact map."""

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fobiped_fmu.errors import ParameterError
from fobiped_fmu.blocks.robots import get_robot, rabbit, two_link
from fobiped_fmu.blocks.robots.description import description_hash

RNG = np.random.default_rng(12345)
ROOT = Path(__file__).resolve().parents[2]


def random_q(model, rng):
    if model.name == "rabbit":
        return np.array([math.pi, math.pi, 0.0, 0.0, 0.0]) + rng.uniform(-0.6, 0.6, 5)
    return rng.uniform(-0.6, 0.6, model.n)


MODELS = [two_link(a=0.6, b=0.4, slope=0.05), rabbit()]
IDS = ["two_link", "rabbit"]


# ---- generated code ------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["two_link", "rabbit"])
def test_generated_module_matches_description(name):
    """Regenerating from the description gives the committed module, byte for byte."""
    from fobiped_fmu.design.derive import generate
    from fobiped_fmu.blocks.robots.descriptions import DESCRIPTIONS
    import importlib

    desc = DESCRIPTIONS[name][0]
    gen = importlib.import_module(f"fobiped_fmu.blocks.robots._generated.{name}")
    assert gen.DESCRIPTION_HASH == description_hash(desc)
    assert Path(gen.__file__).read_text() == generate(desc)


def test_build_in_fresh_process_is_sympy_free():
    # the generated modules are plain Python: building both robots never imports sympy (the
    # derivation is offline, scripts/derive_robots.py). No wall-time assertion here: on a shared
    # machine a timing says nothing about the code (the build time is a benchmark figure).
    code = ("import sys; from fobiped_fmu.blocks.robots import two_link, rabbit; "
            "w, r = two_link(), rabbit(); print(w.n, r.n, 'sympy' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["2", "5", "False"]


# ---- two-link closed forms (§1a, with a != b so the a/b labels matter) -------------------------
def test_two_link_matches_closed_forms():
    a, b, m, mH, g, phi = 0.6, 0.4, 5.0, 10.0, 9.81, 0.05
    w = two_link(a=a, b=b, slope=phi)
    l = a + b
    for _ in range(5):
        q1, q2 = RNG.uniform(-0.6, 0.6, 2)
        c = math.cos(q1 - q2)
        M = [[(mH + m) * l**2 + m * a**2, -m * l * b * c], [-m * l * b * c, m * b**2]]
        np.testing.assert_allclose(w.M([q1, q2]), M, rtol=1e-14, atol=1e-13)  # rounding only
        V = g * ((m * a + mH * l + m * l) * math.cos(q1) - m * b * math.cos(q2))
        assert w.V([q1, q2]) == pytest.approx(V, rel=1e-14, abs=1e-12)
        G = [-(m * a + mH * l + m * l) * g * math.sin(q1), m * b * g * math.sin(q2)]
        np.testing.assert_allclose(w.G([q1, q2]), G, rtol=1e-13, atol=1e-12)
        h = l * math.cos(q1) - l * math.cos(q2) + (l * math.sin(q2) - l * math.sin(q1)) * math.tan(phi)
        assert w.guard([q1, q2]) == pytest.approx(h, abs=1e-14)
    np.testing.assert_array_equal(w.B, [[1, -1], [0, 1]])
    np.testing.assert_array_equal(w.Delta_n, [[0, 1], [1, 0]])
    assert w.controlled == [0, 1] and w.channel_perm == [1, 0]
    np.testing.assert_array_equal(w.S, np.eye(2))


def test_rabbit_structure():
    r = rabbit()
    assert (r.n, r.m) == (5, 4)
    np.testing.assert_array_equal(r.B, np.vstack([np.eye(4), np.zeros((1, 4))]))
    np.testing.assert_array_equal(r.S, r.B.T)
    assert r.controlled == [0, 1, 2, 3] and r.channel_perm == [1, 0, 3, 2]
    np.testing.assert_array_equal(r.relabel([1, 2, 3, 4, 5]), [2, 1, 4, 3, 5])
    assert r.params.I_rotor == 0.83 and r.params.L_torso == 0.625 and r.params.mu == 0.7
    # standing straight: hip at femur + tibia, torso top 0.625 m above the hip
    pts = dict(zip(r.point_names, r.named_points([math.pi, math.pi, 0, 0, 0])))
    np.testing.assert_allclose(pts["hip"], [0, 0.8], atol=1e-15)
    np.testing.assert_allclose(pts["torso_top"], [0, 1.425], atol=1e-15)
    np.testing.assert_allclose(pts["swing_foot"], [0, 0], atol=1e-15)


def test_rotor_inertia_enters_mass_matrix():
    """M(I_rotor) - M(0) = I_rotor * B B^T: each actuated relative joint adds 1/2 I_r qdot_j^2."""
    q = random_q(MODELS[1], RNG)
    dM = rabbit().M(q) - rabbit(I_rotor=0.0).M(q)
    np.testing.assert_allclose(dM, 0.83 * np.diag([1, 1, 1, 1, 0]), atol=1e-13)


def test_overrides_and_bad_parameters():
    assert two_link(a=0.6, b=0.4).params.a == 0.6
    assert get_robot("rabbit", m_torso=20.0).params.m_torso == 20.0
    with pytest.raises(ParameterError, match=r"a = -0.5 must be > 0"):
        two_link(a=-0.5)
    with pytest.raises(ParameterError, match=r"a = 0.0 must be > 0"):
        two_link(a=0.0)
    with pytest.raises(ParameterError, match=r"m = -5.0 must be > 0"):
        two_link(m=-5.0)
    with pytest.raises(ParameterError, match=r"m_tibia = nan is not finite"):
        rabbit(m_tibia=float("nan"))
    with pytest.raises(ParameterError, match=r"unknown parameter\(s\) \['length'\]"):
        two_link(length=1.0)
    with pytest.raises(ParameterError, match=r"robot = 'hexapod'"):
        get_robot("hexapod")


# ---- identities at random states --------------------------------------------------------------
@pytest.mark.parametrize("model", MODELS, ids=IDS)
def test_hot_path_functions_agree_with_the_array_forms(model):
    """The generated plain-float hot path (hoisted constants, LDL^T solve, fused rhs and state terms)
    against the array forms built from the generated M, dM, grad_qH, V and points and
    numpy.linalg.solve: rounding only (M is well conditioned at these states, cond < 1e3, so
    relative differences stay below 1e-12)."""
    gen, K, n = model.generated, model.constants, model.n
    for _ in range(4):
        q = random_q(model, RNG)
        p = RNG.normal(0.0, 2.0, n)
        f = RNG.normal(0.0, 5.0, n)
        ql, pl = q.tolist(), p.tolist()
        M = model.M(q)
        assert np.linalg.cond(M) < 1e3
        qd = np.linalg.solve(M, p)
        gH = model.grad_qH_qdot(ql, qd.tolist())
        np.testing.assert_allclose(gen.mass_solve(ql, pl, K), qd, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(gen.mass_rows(ql, K), M, rtol=1e-13, atol=1e-13)
        for gs in (1.0, 0.9):
            np.testing.assert_allclose(gen.rhs(ql + pl, f.tolist(), K, gs), np.concatenate([qd, f - gs * gH]),
                                       rtol=1e-12, atol=1e-11)
        terms = gen.state_terms(ql + pl, K)
        np.testing.assert_allclose(terms[:2 * n], np.concatenate([qd, gH]), rtol=1e-12, atol=1e-11)
        assert terms[2 * n] == pytest.approx(model.V(q), rel=1e-13, abs=1e-12)
        np.testing.assert_allclose(terms[2 * n + 1:], model.named_points(q).ravel(), atol=1e-14)
        np.testing.assert_allclose(gen.points_flat(ql, K), model.named_points(q).ravel(), atol=1e-14)
        np.testing.assert_allclose(gen.mdot_qd(ql, qd.tolist(), K), np.einsum("kij,k,j->i", model.dM(q), qd, qd),
                                   rtol=1e-12, atol=1e-11)
        np.testing.assert_allclose(model.project_fast(ql, f.tolist()), model.sliding_projection(q) @ f,
                                   rtol=1e-12, atol=1e-12)
        # the controller's one-pass terms: the same numbers as the separate functions and numpy
        nqd, ngrad, nrows, nmdq, nw = gen.nominal_terms(ql, pl, f.tolist(), K)
        np.testing.assert_allclose(nqd, qd, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(ngrad, gH, rtol=1e-12, atol=1e-11)
        np.testing.assert_allclose(nrows, M, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(nmdq, np.einsum("kij,k,j->i", model.dM(q), qd, qd), rtol=1e-12, atol=1e-11)
        np.testing.assert_allclose(nw, np.linalg.solve(M, f), rtol=1e-12, atol=1e-12)
        qd2, g2, rows2, _, w_u = model.nominal_terms_fast(ql, pl)
        assert len(w_u) == n - len(model.controlled)   # the rows of M^-1 of the uncontrolled coordinates
        np.testing.assert_allclose(model.project_terms(rows2, w_u, f.tolist()), model.sliding_projection(q) @ f,
                                   rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("model", MODELS, ids=IDS)
def test_derivatives_against_finite_differences(model):
    """dM, G, swing-foot Jacobian vs central differences (eps 1e-6: truncation ~1e-12, rounding ~1e-9)."""
    eps = 1e-6
    for _ in range(3):
        q = random_q(model, RNG)
        dM, G, J = model.dM(q), model.G(q), model.swing_foot_jacobian(q)
        for k in range(model.n):
            e = np.zeros(model.n)
            e[k] = eps
            np.testing.assert_allclose(dM[k], (model.M(q + e) - model.M(q - e)) / (2 * eps), atol=1e-7)
            assert G[k] == pytest.approx((model.V(q + e) - model.V(q - e)) / (2 * eps), abs=1e-6)
            np.testing.assert_allclose(J[:, k], (model.swing_foot(q + e) - model.swing_foot(q - e)) / (2 * eps),
                                       atol=1e-8)


@pytest.mark.parametrize("model", MODELS, ids=IDS)
def test_port_hamiltonian_identity(model):
    """-grad_q H = Mdot qdot - C qdot - G with C from the Christoffel symbols of dM (exact algebra)."""
    for _ in range(5):
        q = random_q(model, RNG)
        qd = RNG.normal(size=model.n)
        M, dM = model.M(q), model.dM(q)
        p = M @ qd
        Mdot = np.einsum("kij,k->ij", dM, qd)
        # Gamma[i, j, k] = 1/2 (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i)
        Gam = 0.5 * (np.einsum("kij->ijk", dM) + np.einsum("jik->ijk", dM) - dM)
        C = np.einsum("ijk,k->ij", Gam, qd)
        rhs = Mdot @ qd - C @ qd - model.G(q)
        np.testing.assert_allclose(-model.grad_qH(q, p), rhs, rtol=1e-11, atol=1e-10)  # rounding only
        np.testing.assert_allclose(model.qdot(q, p), qd, rtol=1e-12, atol=1e-12)
        assert model.H(q, p) == pytest.approx(0.5 * qd @ M @ qd + model.V(q), rel=1e-13)
        assert np.all(np.linalg.eigvalsh(M) > 0) and np.allclose(M, M.T, atol=0)


def test_rabbit_phase_is_hip_to_toe_angle():
    """theta = pi - q1 - q31 - q41/2 equals the clockwise angle of the line stance toe -> hip."""
    r = rabbit()
    for _ in range(10):
        q = random_q(r, RNG)
        hx, hy = r.hip(q)
        assert r.phase(q) == pytest.approx(math.atan2(hx, hy), abs=1e-13)
    np.testing.assert_array_equal(r.phase_gradient(), [-1, 0, -0.5, 0, -1])
    assert two_link().phase([0.3, -0.1]) == 0.3


def test_guard_sign_on_either_side_of_contact():
    w = two_link(slope=0.05)
    q1 = -0.25
    q_contact = np.array([q1, -q1 - 0.1])  # q1 + q2 + 2 phi = 0: both feet on the slope
    assert abs(w.guard(q_contact)) < 1e-15
    # fixed-length legs: the swing foot rises as its leg swings further from the vertical
    assert w.guard(q_contact + [0, +0.05]) > 0  # swing leg further forward: foot in the air
    assert w.guard(q_contact + [0, -0.05]) < 0  # less spread: foot through the ground (scuff region)
    r = rabbit()
    q = np.array([math.pi, math.pi + 0.4, -0.2, -0.2, -0.1])  # symmetric stance, both toes down
    assert abs(r.guard(q)) < 1e-15
    assert r.guard(q + [0, 0.1, 0, 0, 0]) > 0  # swing leg further forward: toe in the air
    assert r.guard(q + [0, -0.1, 0, 0, 0]) < 0  # swing leg closer to the vertical: toe through the ground


# ---- impact map ---------------------------------------------------------------------------------
def _body_data(model):
    import sympy as sp

    desc = model.description
    vals = {k: getattr(model.params, k) for k in desc.params}
    ev = lambda s: float(sp.sympify(s).subs(vals))  # noqa: E731
    links = [(ev(L.mass), ev(L.inertia), np.array(L.angle)) for L in desc.links]
    pms = [(ev(pm.mass), model.point_names.index(pm.point)) for pm in desc.point_masses]
    return links, pms


def angular_momentum(model, q, qd, r0):
    """Sum of m (r - r0) x v + I omega over the bodies, velocities by central differences."""
    links, pms = _body_data(model)
    eps = 1e-6
    coms = model.coms(q)
    vc = (model.coms(q + eps * qd) - model.coms(q - eps * qd)) / (2 * eps)
    pts = model.named_points(q)
    vp = (model.named_points(q + eps * qd) - model.named_points(q - eps * qd)) / (2 * eps)
    cross = lambda r, v: r[0] * v[1] - r[1] * v[0]  # noqa: E731
    L = sum(m * cross(coms[i] - r0, vc[i]) + I * (c @ qd) for i, (m, I, c) in enumerate(links))
    L += sum(m * cross(pts[k] - r0, vp[k]) for m, k in pms)
    return L


def pre_impact_states():
    w = two_link(a=0.6, b=0.4, slope=0.05)
    q1 = -0.25
    yield w, np.array([q1, -q1 - 0.1]), np.array([-1.2, 0.4])
    r = rabbit()
    yield r, np.array([math.pi, math.pi + 0.4, -0.2, -0.2, -0.1]), np.array([-1.0, -1.0, 0.0, 0.3, 0.0])


@pytest.mark.parametrize("model,q,qd", list(pre_impact_states()), ids=IDS)
def test_impact_map_physics(model, q, qd):
    assert abs(model.guard(q)) < 1e-14 and model.guard_rate(q, qd) < 0  # a real contact
    res = model.impact(q, qd)
    n = model.n
    np.testing.assert_array_equal(res.q_plus, model.Delta_n @ q)
    # angular momentum about the impact point (finite-difference velocities: rel. error ~1e-9)
    L_minus = angular_momentum(model, q, qd, model.swing_foot(q))
    L_plus = angular_momentum(model, res.q_plus, res.qdot_plus, np.zeros(2))
    assert L_plus == pytest.approx(L_minus, rel=1e-8)
    # new stance foot at rest after impact (floating-base velocity): J_sw qdot_e[:n] + (xdot, ydot) = 0
    v_new_stance = model.swing_foot_jacobian(q) @ res.qe_dot_plus[:n] + res.qe_dot_plus[n:]
    np.testing.assert_allclose(v_new_stance, 0.0, atol=1e-12)
    # old stance foot lifts off (velocity along the ground normal >= 0)
    nvec = np.array([math.sin(model.slope), math.cos(model.slope)])
    assert res.qe_dot_plus[n:] @ nvec >= 0.0
    # kinetic energy not increased (inelastic impact); p+ = M(q+) qdot+
    assert model.kinetic_energy(res.q_plus, res.qdot_plus) <= model.kinetic_energy(q, qd)
    np.testing.assert_allclose(res.p_plus, model.M(res.q_plus) @ res.qdot_plus, rtol=1e-14)
    assert res.impulse[1] > 0 and res.in_friction_cone
    # momentum balance of the floating base: M_e (qdot_e+ - qdot_e-) = J^T F
    Me = np.zeros((n + 2, n + 2))
    model.generated.mass_ext(list(q), model._P, Me)
    J = np.hstack([model.swing_foot_jacobian(q), np.eye(2)])
    dqe = res.qe_dot_plus - np.concatenate([qd, [0, 0]])
    np.testing.assert_allclose(Me @ dqe, J.T @ res.impulse_xy, atol=1e-10)


def test_two_link_impact_equals_goswami_closed_form():
    """Goswami (1998): Q+(alpha) qdot+ = Q-(alpha) qdot-, ordering (non-support, support), a != b."""
    a, b, m, mH, phi = 0.6, 0.4, 5.0, 10.0, 0.05
    l = a + b
    w = two_link(a=a, b=b, m=m, m_H=mH, slope=phi)
    P = np.array([[0, 1], [1, 0]])
    for q1, qd in [(-0.25, [-1.2, 0.4]), (-0.4, [-0.8, -0.3]), (-0.15, [-1.5, 1.0])]:
        q = np.array([q1, -q1 - 2 * phi])
        c = math.cos(q[0] - q[1])  # cos(2 alpha), alpha = half the inter-leg angle
        Qm = np.array([[-m * a * b, -m * a * b + (mH * l**2 + 2 * m * a * l) * c], [0, -m * a * b]])
        Qp = np.array([[m * b * (b - l * c), m * l * (l - b * c) + m * a**2 + mH * l**2],
                       [m * b**2, -m * b * l * c]])
        expected = P @ np.linalg.solve(Qp, Qm @ (P @ np.array(qd)))  # back to (stance, swing)
        np.testing.assert_allclose(w.impact(q, qd).qdot_plus, expected, rtol=1e-12)


def test_friction_cone_reported_not_hidden():
    w = two_link(slope=0.05, mu=0.0)
    res = w.impact([-0.25, 0.15], [-1.2, 0.4])
    assert abs(res.impulse[0]) > 0 and not res.in_friction_cone
