"""Symbolic derivation of a planar biped from its description, and plain-numpy code generation.

Used only offline (``scripts/derive_robots.py``) and by the regeneration test: the run-time model
imports the generated modules in ``blocks/robots/_generated``, never sympy.

Derivation (docs/equations.md §1), with the physical parameters kept as symbols:
every point and COM is r = sum_k s_k e(theta_k) (s_k signed offsets, theta_k link angles), so with
e'(theta) = (-cos theta, -sin theta) the velocities are v = sum_k s_k e'(theta_k) dtheta_k and

    T = 1/2 sum_links [m |v_com|^2 + I omega^2] + 1/2 sum_point-masses m |v|^2
        + 1/2 sum_joints I_rotor (d joint/dt)^2,            M = d^2 T / dqdot^2
    V = g sum m y_com,   G = dV/dq,   dM[k] = dM/dq_k,
    grad_qH = -1/2 qdot^T dM[k] qdot + G_k  (at fixed p, with qdot = M^-1 p)

The extended (floating-base) mass matrix M_e adds the stance-foot position (x, y) as two more
coordinates; the swing-foot Jacobian J_e = [d r_swing/dq, I_2] gives the impact map.
"""

from __future__ import annotations

import math
import re

import sympy as sp
from sympy.printing.c import C99CodePrinter
from sympy.printing.pycode import PythonCodePrinter

from fobiped_fmu.blocks.robots.description import RobotDescription, description_hash


class _Printer(PythonCodePrinter):
    def __init__(self):
        super().__init__({"fully_qualified_modules": False, "standard": "python3"})


class _CPrinter(C99CodePrinter):
    """sympy's C99 printer, but x**k (integer k >= 2) as py_pow(x, k): Python's x**2 is libm's
    pow(x, 2.0), which rounds differently from x*x in about one case in a thousand, and a C
    compiler folds pow(x, 2) into x*x; py_pow (in the generated file) passes the exponent through a
    volatile so the library pow runs, as in Python."""

    def _print_Pow(self, expr):
        if expr.exp.is_Integer and expr.exp >= 2:
            return f"py_pow({self._print(expr.base)}, {self._print(expr.exp)})"
        return super()._print_Pow(expr)


class _CSpec:
    """The C99 twin of one generated function: the same cse'd expressions printed by sympy's C99
    printer (derive.generate_c collects them).

    sig: the C parameter list; unpack: [(local name, C initialiser)] (declared only when used);
    targets: C lvalue(s) per assigned expression (``_emit``); ret: printed second expressions ->
    C statements (``_emit_split``; for ``_emit`` a "return" of a double when ret is True);
    zero: statements run first (zero-filling an output array)."""

    def __init__(self, name, sig, unpack, targets=None, ret=None, zero=(), rtype="void"):
        self.name = name
        self.sig, self.unpack, self.targets, self.ret = sig, list(unpack), targets, ret
        self.zero, self.rtype = list(zero), rtype
        self.text = None


_IDENT = re.compile(r"[A-Za-z_][A-Za-z_0-9]*")


def _c_function(name, spec, body):
    """Assemble a static C function: spec.unpack entries used by ``body`` (a list of statements,
    ``double x = e;`` declarations included) become const locals in front of it."""
    used = set()
    for line in body:
        used.update(_IDENT.findall(line))
    decl = [f"    const double {v} = {init};" for v, init in spec.unpack if v in used]
    lines = [f"static {spec.rtype} {name}({spec.sig})", "{"] + decl + ["    " + ln for ln in spec.zero]
    lines += ["    " + ln for ln in body]
    return "\n".join(lines + ["}"]) + "\n"


def _c_assign(line, declared):
    """A Python straight-line assignment ``name = expr`` (the LDL^T lines) as a C statement."""
    target, expr = (part.strip() for part in line.split("=", 1))
    if target in declared:
        return f"{target} = {expr};"
    declared.add(target)
    return f"double {target} = {expr};"


def _vec_terms(desc, params_syms, qs):
    """Positions of all points and COMs as lists of (offset, angle) terms."""
    ns = dict(params_syms)
    ns["pi"] = sp.pi

    def expr(s):
        return sp.sympify(s, locals=ns)

    points = {"stance_foot": []}
    coms = []
    angles = []
    for link in desc.links:
        th = sum((sp.nsimplify(c) * q for c, q in zip(link.angle, qs)), sp.Integer(0)) + sp.nsimplify(link.angle_offset)
        angles.append(th)
        base = points[link.proximal]
        points[link.distal_point] = base + [(expr(link.distal), th)]
        coms.append((expr(link.mass), expr(link.inertia), base + [(expr(link.com), th)], th))
    pms = [(expr(pm.mass), points[pm.point]) for pm in desc.point_masses]
    rotors = [(expr(j.rotor), sum((sp.nsimplify(c) * q for c, q in zip(j.angle, qs)), sp.Integer(0)))
              for j in desc.joints]
    return points, coms, pms, rotors, angles


def _pos(terms):
    x = sum((-s * sp.sin(th) for s, th in terms), sp.Integer(0))
    y = sum((s * sp.cos(th) for s, th in terms), sp.Integer(0))
    return x, y


def _vel_sq_matrix(terms, qs):
    """|v|^2 = qdot^T A qdot with A_ij = sum_kl s_k s_l cos(th_k - th_l) dth_k/dq_i dth_l/dq_j."""
    n = len(qs)
    A = sp.zeros(n, n)
    for s1, t1 in terms:
        c1 = [sp.diff(t1, q) for q in qs]
        for s2, t2 in terms:
            c2 = [sp.diff(t2, q) for q in qs]
            w = s1 * s2 * sp.cos(sp.expand(t1 - t2))
            for i in range(n):
                if c1[i] == 0:
                    continue
                for j in range(n):
                    if c2[j] != 0:
                        A[i, j] += w * c1[i] * c2[j]
    return A


def _base_coupling(terms, qs):
    """d v / d(xdot, ydot) coupling: v = (xdot, ydot) + sum s e'(th) dth; returns (cx, cy) per q."""
    cx = [sp.Integer(0)] * len(qs)
    cy = [sp.Integer(0)] * len(qs)
    for s, th in terms:
        for i, q in enumerate(qs):
            c = sp.diff(th, q)
            if c != 0:
                cx[i] += -s * sp.cos(th) * c
                cy[i] += -s * sp.sin(th) * c
    return cx, cy


def derive(desc: RobotDescription) -> dict:
    """Symbolic quantities of a description: M, Me, V, G, dM, grad_qH, points, coms, swing-foot J."""
    n = desc.n
    qs = sp.symbols(f"q0:{n}", real=True)
    qds = sp.symbols(f"qd0:{n}", real=True)
    psyms = {name: sp.Symbol(name, real=True) for name in desc.params}
    points, coms, pms, rotors, angles = _vec_terms(desc, psyms, qs)
    g = psyms[desc.gravity]

    M = sp.zeros(n, n)
    Me = sp.zeros(n + 2, n + 2)
    V = sp.Integer(0)
    total_mass = sp.Integer(0)
    bodies = [(mass, terms) for mass, _, terms, _ in coms] + pms
    for mass, terms in bodies:
        M += mass * _vel_sq_matrix(terms, qs)
        cx, cy = _base_coupling(terms, qs)
        for i in range(n):
            Me[i, n] += mass * cx[i]
            Me[i, n + 1] += mass * cy[i]
        total_mass += mass
        V += g * mass * _pos(terms)[1]
    for mass, inertia, terms, th in coms:
        c = sp.Matrix([sp.diff(th, q) for q in qs])
        M += inertia * (c * c.T)
    for inertia, ang in rotors:
        c = sp.Matrix([sp.diff(ang, q) for q in qs])
        M += inertia * (c * c.T)
    M = M.applyfunc(lambda e: sp.factor_terms(sp.expand(e)))
    Me[:n, :n] = M
    for i in range(n):
        Me[n, i] = Me[i, n]
        Me[n + 1, i] = Me[i, n + 1]
    Me[n, n] = total_mass
    Me[n + 1, n + 1] = total_mass
    Me = Me.applyfunc(lambda e: sp.factor_terms(sp.expand(e)))
    G = sp.Matrix([sp.diff(V, q) for q in qs])
    dM = [M.diff(q) for q in qs]
    qd = sp.Matrix(qds)
    gradH = sp.Matrix([-sp.Rational(1, 2) * (qd.T * dM[k] * qd)[0, 0] + G[k] for k in range(n)])
    names = desc.point_names()
    pts = [_pos(points[name]) for name in names]
    com_pos = [_pos(terms) for _, _, terms, _ in coms]
    sw = sp.Matrix(_pos(points[desc.swing_foot]))
    Jsw = sw.jacobian(sp.Matrix(qs))
    return dict(qs=qs, qds=qds, psyms=psyms, M=M, Me=Me, V=V, G=G, dM=dM, gradH=gradH,
                points=pts, coms=com_pos, swing=sw, Jsw=Jsw, point_names=names)


def _emit(name, args, prologue, assigns, ret=None, header="", c=None):
    """One function body with cse over all assigned expressions (and its C twin into ``c``)."""
    printer = _Printer()
    exprs = [e for _, e in assigns] + ([ret] if ret is not None else [])
    repl, red = sp.cse(exprs, symbols=sp.numbered_symbols("x"), optimizations="basic")
    lines = [f"def {name}({args}):"]
    if header:
        lines.append(f'    """{header}"""')
    lines += ["    " + s for s in prologue]
    for sym, e in repl:
        lines.append(f"    {sym} = {printer.doprint(e)}")
    for (target, _), e in zip(assigns, red[: len(assigns)]):
        lines.append(f"    {target} = {printer.doprint(e)}")
    if ret is not None:
        lines.append(f"    return {printer.doprint(red[-1])}")
    if c is not None:
        cp = _CPrinter()
        body = [f"double {sym} = {cp.doprint(e)};" for sym, e in repl]
        for target, e in zip(c.targets or [], red[: len(assigns)]):
            body.append(f"{target} = {cp.doprint(e)};")
        if ret is not None:
            body.append(f"return {cp.doprint(red[-1])};")
        c.text = _c_function(c.name, c, body)
    return "\n".join(lines) + "\n"


def _ldl_solve(n, entry, rhs, out):
    """Straight-line LDL^T solve of M x = rhs, M symmetric positive definite (n, n), no pivoting.

    entry(i, j) (i >= j): the name of M[i, j], None for a structural zero; rhs, out: n names.
    Returns the lines; they assign every name of ``out``. Factor: t_ij = M_ij - sum_k<j t_ik l_jk
    (t_ik = l_ik d_k), d_j = t_jj, l_ij = t_ij / d_j; then L y = rhs, x = L^-T (y / d).
    """
    lines, t, l = [], {}, {}

    def expr(head, terms):
        body = " - ".join(terms)
        if head is None:
            return f"-({body})" if body else None
        return f"{head} - {body}" if body else head

    for j in range(n):
        for i in range(j, n):
            terms = [f"{t[i, k]}*{l[j, k]}" for k in range(j) if (i, k) in t and (j, k) in l]
            e = expr(entry(i, j), terms)
            if e is not None and not terms:
                t[i, j] = e          # t_ij = M_ij: no copy
            elif e is not None:
                t[i, j] = f"_t{i}_{j}"
                lines.append(f"{t[i, j]} = {e}")
        if (j, j) not in t:
            raise ValueError(f"M[{j}, {j}] is structurally zero: M is not positive definite")
        lines.append(f"_r{j} = 1.0/{t[j, j]}")
        for i in range(j + 1, n):
            if (i, j) in t:
                l[i, j] = f"_l{i}_{j}"
                lines.append(f"{l[i, j]} = {t[i, j]}*_r{j}")
    for i in range(n):
        terms = [f"{l[i, k]}*_y{k}" for k in range(i) if (i, k) in l]
        lines.append(f"_y{i} = {expr(rhs[i], terms)}")
    for i in range(n - 1, -1, -1):
        terms = [f"{l[k, i]}*{out[k]}" for k in range(i + 1, n) if (k, i) in l]
        lines.append(f"{out[i]} = {expr(f'_y{i}*_r{i}', terms)}")
    return lines


def _emit_split(name, args, prologue, first, second, middle, ret, header, late, c=None):
    """One function body with cse over ``first`` (assigned before ``middle``) and ``second`` (used in
    ``ret`` after it): replacements that depend on a symbol of ``late`` (assigned by ``middle``) are
    emitted after ``middle``. first: [(target, expr)]; second: [expr]; ret(list of printed second).
    c: a _CSpec whose ``ret`` maps the C-printed second expressions to C statements (its text set)."""
    printer = _Printer()
    exprs = [e for _, e in first] + list(second)
    repl, red = sp.cse(exprs, symbols=sp.numbered_symbols("x"), optimizations="basic")
    late = set(late)
    before, after = [], []
    cbefore, cafter = [], []
    cp = _CPrinter()
    for sym, e in repl:
        if e.free_symbols & late:
            late.add(sym)
            after.append(f"    {sym} = {printer.doprint(e)}")
            cafter.append(f"double {sym} = {cp.doprint(e)};")
        else:
            before.append(f"    {sym} = {printer.doprint(e)}")
            cbefore.append(f"double {sym} = {cp.doprint(e)};")
    lines = [f"def {name}({args}):", f'    """{header}"""'] + ["    " + s for s in prologue] + before
    cbody = list(cbefore)
    for (target, _), e in zip(first, red[: len(first)]):
        if e.free_symbols & late:
            raise ValueError(f"{name}: {target} depends on a late symbol")
        lines.append(f"    {target} = {printer.doprint(e)}")
        cbody.append(f"double {target} = {cp.doprint(e)};")
    lines += ["    " + s for s in middle] + after
    lines.append(f"    return {ret([printer.doprint(e) for e in red[len(first):]])}")
    if c is not None:
        declared = set()
        cbody += [_c_assign(ln, declared) for ln in middle] + cafter
        cbody += c.ret([cp.doprint(e) for e in red[len(first):]])
        c.text = _c_function(c.name, c, cbody)
    return "\n".join(lines) + "\n"


class _Hoist:
    """Parameter-only subexpressions of the hot functions, computed once per model by
    ``constants(P)`` instead of at every call: every maximal parameter-only term of a sum or
    factor of a product (more than a bare parameter or number) becomes a symbol _k0, _k1, ..."""

    def __init__(self, params):
        self.params = set(params)
        self.table = {}   # expr -> symbol, in order of first use

    def _const(self, e) -> bool:
        return e.free_symbols <= self.params

    def _sym(self, e):
        if e.is_Atom:
            return e
        if e not in self.table:
            self.table[e] = sp.Symbol(f"_k{len(self.table)}", real=True)
        return self.table[e]

    def __call__(self, e):
        if self._const(e):
            return self._sym(e)
        if e.is_Add:   # sum_i c_i T_i: the terms with the same non-constant part T share one constant
            groups, const = {}, []
            for a in e.args:
                if self._const(a):
                    const.append(a)
                    continue
                c, v = a.as_independent(*(a.free_symbols - self.params), as_Add=False)
                groups.setdefault(self(v), []).append(c)
            terms = [self._sym(sp.Add(*cs)) * v for v, cs in groups.items()]
            if const:
                terms.append(self._sym(sp.Add(*const)))
            return sp.Add(*terms)
        if e.is_Mul:
            const = [a for a in e.args if self._const(a)]
            var = [self(a) for a in e.args if not self._const(a)]
            if len(const) > 1 or (const and not const[0].is_Atom):
                const = [self._sym(e.func(*const))]
            return e.func(*const, *var)
        if e.args:
            return e.func(*[self(a) for a in e.args])
        return e


def _hot_functions(desc: RobotDescription, d: dict, cf: list | None = None) -> list[str]:
    """The run-time hot path: plain floats in, tuples/lists out (no numpy call, no array writes).

    K = constants(P): the parameters followed by the parameter-only subexpressions (_Hoist);
    mass_solve(q, v, K) = M(q)^-1 v; rhs(x, f, K, gs) = (M^-1 p, f - gs grad_qH) fused (one set of
    sines and cosines, generated LDL^T solve); state_terms(x, K) = (qdot, grad_qH, V, points) at x;
    mass_rows(q, K) = M(q) as row tuples;
    points_flat(q, K) = POINTS as (x0, y0, x1, y1, ...);
    mdot_qd(q, qd, K) = (sum_k dM/dq_k qd_k) qd;
    nominal_terms(q, p, v, K) = (qdot = M^-1 p, grad_qH, M rows, Mdot qdot, M^-1 v) in one pass (a
    controller's model terms: one set of sines and cosines, one LDL^T, one cse).
    cf: a list that receives the C twins (_CSpec, texts set) of these functions, in the same order.
    """
    n = desc.n
    qs, qds = d["qs"], d["qds"]
    hoist = _Hoist(d["psyms"].values())
    M = d["M"]
    upper = [(i, j) for i in range(n) for j in range(i, n) if M[i, j] != 0]
    ent = {(j, i): f"_m{i}_{j}" for i, j in upper}   # lower-triangle key (i >= j) -> name

    def entry(i, j):
        return ent.get((i, j))

    first = [(f"_m{i}_{j}", hoist(M[i, j])) for i, j in upper]
    grad = [hoist(e) for e in d["gradH"]]
    flat = [hoist(e) for pt in d["points"] for e in pt]
    qd = sp.Matrix(qds)
    Mdot = sp.zeros(n, n)
    for k in range(n):
        Mdot += d["dM"][k] * qds[k]
    mq = [hoist(sp.expand(e)) for e in Mdot * qd]
    rows = [M[i, j] if i <= j else M[j, i] for i in range(n) for j in range(n)]
    rows = [hoist(e) for e in rows]
    energy = hoist(d["V"])

    pn = ", ".join(desc.params)
    consts = list(hoist.table)
    names = [str(hoist.table[e]) for e in consts]
    kn = ", ".join(list(desc.params) + names) + ("," if len(desc.params) + len(names) == 1 else "")
    uq = f"{', '.join(str(q) for q in qs)}{',' if n == 1 else ''} = q"
    uk = f"{kn} = K"
    tup = lambda r: "(" + ", ".join(("0.0" if e == "0" else e) for e in r) + ("," if len(r) == 1 else "") + ")"
    # the C twins: locals unpacked from the argument arrays, outputs written element by element
    cname = lambda f: f"{desc.name}_{f}"
    ck = [(nm, f"K[{i}]") for i, nm in enumerate(list(desc.params) + names)]
    cq = [(str(q), f"q[{i}]") for i, q in enumerate(qs)]
    cx = [(str(q), f"x[{i}]") for i, q in enumerate(qs)] + [(f"_p{i}", f"x[{n + i}]") for i in range(n)]
    cvec = lambda arr, prefix: [(f"{prefix}{i}", f"{arr}[{i}]") for i in range(n)]
    cqd = [(str(v), f"qd[{i}]") for i, v in enumerate(qds)]
    cput = lambda arr, vals: [f"{arr}[{i}] = {'0.0' if e == '0' else e};" for i, e in enumerate(vals)]
    cadd = (lambda spec: (cf.append(spec), spec)[1]) if cf is not None else (lambda spec: None)
    out = [_emit_split("constants", "P", [f"{pn}{',' if len(desc.params) == 1 else ''} = P"], [], consts, [],
                       lambda r: "(" + ", ".join(list(desc.params) + [f"float({e})" for e in r]) + ")",
                       "K: the parameters P followed by the parameter-only subexpressions of the hot functions.",
                       [], c=cadd(_CSpec(cname("constants"), "const double *phys, double *K",
                                         [(nm, f"phys[{cname('P_index')}[{i}]]") for i, nm in enumerate(desc.params)],
                                         ret=lambda r: [f"K[{i}] = {nm};" for i, nm in enumerate(desc.params)]
                                         + [f"K[{len(desc.params) + i}] = {e};" for i, e in enumerate(r)])))]
    vn = [f"_v{i}" for i in range(n)]
    solve = _ldl_solve(n, entry, vn, [f"_x{i}" for i in range(n)])
    out.append(_emit_split("mass_solve", "q, v, K", [uq, f"{', '.join(vn)}{',' if n == 1 else ''} = v", uk],
                           first, [], solve, lambda _: tup([f"_x{i}" for i in range(n)]),
                           "M(q)^-1 v as a tuple: generated LDL^T of the symmetric positive-definite M(q), "
                           "no pivoting.", [],
                           c=cadd(_CSpec(cname("mass_solve"), "const double *q, const double *v, const double *K, double *out",
                                         cq + cvec("v", "_v") + ck,
                                         ret=lambda _: cput("out", [f"_x{i}" for i in range(n)])))))
    pnames = [f"_p{i}" for i in range(n)]
    fnames = [f"_f{i}" for i in range(n)]
    solve = _ldl_solve(n, entry, pnames, [str(v) for v in qds])

    def rhs_ret(g):
        return "[" + ", ".join([str(v) for v in qds] + [f"{f} - gs*({e})" for f, e in zip(fnames, g)]) + "]"

    out.append(_emit_split("state_terms", "x, K", [f"{', '.join(str(q) for q in qs)}, {', '.join(pnames)} = x", uk],
                           first, grad + [energy] + flat, solve,
                           lambda r: "(" + ", ".join([str(v) for v in qds] + [("0.0" if e == "0" else e) for e in r]) + ")",
                           "(qdot = M^-1 p, grad_qH, V, points_flat) at x = (q, p) as one flat tuple.", qds,
                           c=cadd(_CSpec(cname("state_terms"), "const double *x, const double *K, double *out",
                                         cx + ck, ret=lambda r: cput("out", [str(v) for v in qds] + list(r))))))
    out.append(_emit_split("rhs", "x, f, K, gs", [f"{', '.join(str(q) for q in qs)}, {', '.join(pnames)} = x",
                                                  f"{', '.join(fnames)}{',' if n == 1 else ''} = f", uk],
                           first, grad, solve, rhs_ret,
                           "dx/dt for x = (q, p) as a list: (M^-1 p, f - gs grad_qH(q, M^-1 p)).", qds,
                           c=cadd(_CSpec(cname("rhs"), "const double *x, const double *f, const double *K, double gs, "
                                         "double *out", cx + cvec("f", "_f") + ck,
                                         ret=lambda g: cput("out", [str(v) for v in qds]
                                                            + [f"{f} - gs*({e})" for f, e in zip(fnames, g)])))))

    def rows_ret(r):
        r = [("0.0" if e == "0" else e) for e in r]
        return "(" + ", ".join("(" + ", ".join(r[i * n:(i + 1) * n]) + ("," if n == 1 else "") + ")"
                               for i in range(n)) + ("," if n == 1 else "") + ")"

    out.append(_emit_split("mass_rows", "q, K", [uq, uk], [], rows, [], rows_ret,
                           "M(q) as a tuple of its rows (tuples).", [],
                           c=cadd(_CSpec(cname("mass_rows"), "const double *q, const double *K, double *out", cq + ck,
                                         ret=lambda r: cput("out", r)))))
    out.append(_emit_split("points_flat", "q, K", [uq, uk], [], flat, [], tup,
                           "Positions of POINTS flattened (x0, y0, x1, y1, ...), stance foot at the origin.", [],
                           c=cadd(_CSpec(cname("points_flat"), "const double *q, const double *K, double *out", cq + ck,
                                         ret=lambda r: cput("out", r)))))
    out.append(_emit_split("mdot_qd", "q, qd, K",
                           [uq, f"{', '.join(str(v) for v in qds)}{',' if n == 1 else ''} = qd", uk], [], mq, [], tup,
                           "Mdot qd = (sum_k dM/dq_k qd_k) qd as a tuple.", [],
                           c=cadd(_CSpec(cname("mdot_qd"), "const double *q, const double *qd, const double *K, double *out",
                                         cq + cqd + ck, ret=lambda r: cput("out", r)))))

    def nominal_ret(r):
        z = [("0.0" if e == "0" else e) for e in r]
        g, rw, mm = z[:n], r[n:n + n * n], z[n + n * n:]
        return f"({tup([str(v) for v in qds])}, {tup(g)}, {rows_ret(rw)}, {tup(mm)}, {tup([f'_x{i}' for i in range(n)])})"

    # the second solve (M^-1 v) reuses the factors of the first: only its substitution lines
    solve_v = [ln for ln in _ldl_solve(n, entry, vn, [f"_x{i}" for i in range(n)]) if ln not in set(solve)]
    out.append(_emit_split("nominal_terms", "q, p, v, K",
                           [uq, f"{', '.join(pnames)}{',' if n == 1 else ''} = p",
                            f"{', '.join(vn)}{',' if n == 1 else ''} = v", uk],
                           first, grad + rows + mq, solve + solve_v, nominal_ret,
                           "(qdot = M^-1 p, grad_qH, M(q) rows, Mdot qdot, M^-1 v) at (q, p): a controller's "
                           "model terms in one pass (one LDL^T of M).", qds,
                           c=cadd(_CSpec(cname("nominal_terms"), "const double *q, const double *p, const double *v, "
                                         "const double *K, double *o_qd, double *o_grad, double *o_rows, double *o_mdq, "
                                         "double *o_w", cq + cvec("p", "_p") + cvec("v", "_v") + ck,
                                         ret=lambda r: cput("o_qd", [str(v) for v in qds]) + cput("o_grad", r[:n])
                                         + cput("o_rows", r[n:n + n * n]) + cput("o_mdq", r[n + n * n:])
                                         + cput("o_w", [f"_x{i}" for i in range(n)])))))
    return out


def generate(desc: RobotDescription) -> str:
    """Source of the plain-Python module for a description (math.sin/cos on floats only)."""
    return _generate(desc)[0]


def _c_targets(target: str, shape: tuple) -> str:
    """``out[i, j] = out[j, i]`` (a Python target of _emit) as flat C lvalues for an array of shape."""
    def flat(m):
        idx = [int(v) for v in m.group(1).split(",")]
        k = 0
        for i, dim in zip(idx, shape):
            k = k * dim + i
        return f"out[{k}]"
    return re.sub(r"out\[([0-9, ]+)\]", flat, target)


def _generate(desc: RobotDescription, d: dict | None = None):
    """(Python module source, [_CSpec of every generated function, texts set, in module order])."""
    d = derive(desc) if d is None else d
    cf = []
    n = desc.n
    qn = ", ".join(str(q) for q in d["qs"])
    qdn = ", ".join(str(q) for q in d["qds"])
    pn = ", ".join(desc.params)
    out = []
    h = description_hash(desc)
    out.append(f'"""Generated by scripts/derive_robots.py from the "{desc.name}" description. Do not edit.\n\n'
               "Plain Python on floats (math only, no sympy, no numpy): q, qd are sequences of floats, P the\n"
               "parameter tuple in the order PARAMS, out a preallocated zeroed numpy array that is filled\n"
               "(only its non-zero entries are written). The run-time hot path (mass_solve, rhs, points_flat,\n"
               "mdot_qd) returns tuples or lists of floats instead of writing arrays.\n"
               '"""\n')
    out.append("from math import cos, sin\n")
    out.append(f'DESCRIPTION_HASH = "{h}"\nNAME = "{desc.name}"\nN = {n}\nPARAMS = {tuple(desc.params)!r}\n'
               f"POINTS = {tuple(d['point_names'])!r}\n")

    def unpack(with_qd):
        ls = [f"{qn}{',' if n == 1 else ''} = q"]
        if with_qd:
            ls.append(f"{qdn}{',' if n == 1 else ''} = qd")
        ls.append(f"{pn}, = P" if len(desc.params) == 1 else f"{pn} = P")
        return ls

    def mat_assigns(Mx, target="out", sym=False):
        res = []
        for i in range(Mx.rows):
            for j in range(Mx.cols):
                if sym and j < i:
                    continue
                e = Mx[i, j]
                if e != 0:
                    res.append((f"{target}[{i}, {j}]" + (f" = {target}[{j}, {i}]" if sym and i != j else ""), e))
        return res

    u0 = unpack(False)
    cunpack = [(str(q), f"q[{i}]") for i, q in enumerate(d["qs"])] + [(nm, f"K[{i}]") for i, nm in enumerate(desc.params)]

    def cspec(fname, assigns, shape, qd=False):
        """The C twin of an _emit function: K in place of P (K starts with P), every element written."""
        unp = cunpack[:n] + [(str(v), f"qd[{i}]") for i, v in enumerate(d["qds"])] * qd + cunpack[n:]
        size = math.prod(shape) if shape else 0
        spec = _CSpec(f"{desc.name}_{fname}",
                      "const double *q, " + ("const double *qd, " if qd else "") + "const double *K"
                      + (", double *out" if shape else ""), unp,
                      targets=[_c_targets(t, shape) for t, _ in assigns],
                      zero=[f"for (int i = 0; i < {size}; i++) out[i] = 0.0;"] if shape else [],
                      rtype="void" if shape else "double")
        cf.append(spec)
        return spec
    out.append(_emit("mass", "q, P, out", u0, mat_assigns(d["M"], sym=True), header="M(q) (n, n).",
                     c=cspec("mass", mat_assigns(d["M"], sym=True), (n, n))))
    out.append(_emit("mass_ext", "q, P, out", u0, mat_assigns(d["Me"], sym=True),
                     header="Floating-base mass matrix M_e(q) (n+2, n+2), last two coordinates the stance-foot x, y.",
                     c=cspec("mass_ext", mat_assigns(d["Me"], sym=True), (n + 2, n + 2))))
    dm_assigns = []
    for k in range(n):
        for i in range(n):
            for j in range(i, n):
                e = d["dM"][k][i, j]
                if e != 0:
                    t = f"out[{k}, {i}, {j}]" + (f" = out[{k}, {j}, {i}]" if i != j else "")
                    dm_assigns.append((t, e))
    out.append(_emit("dmass", "q, P, out", u0, dm_assigns, header="dM[k] = dM/dq_k, shape (n, n, n).",
                     c=cspec("dmass", dm_assigns, (n, n, n))))
    out.append(_emit("potential", "q, P", u0, [], ret=d["V"], header="V(q) (J).",
                     c=cspec("potential", [], None)))
    grav = [(f"out[{k}]", e) for k, e in enumerate(d["G"]) if e != 0]
    out.append(_emit("gravity", "q, P, out", u0, grav, header="G(q) = dV/dq.", c=cspec("gravity", grav, (n,))))
    pts = [(f"out[{i}, {c}]", e) for i, pt in enumerate(d["points"]) for c, e in enumerate(pt) if e != 0]
    out.append(_emit("points", "q, P, out", u0, pts, header="Positions (k, 2) of POINTS, stance foot at the origin.",
                     c=cspec("points", pts, (len(d["points"]), 2))))
    cms = [(f"out[{i}, {c}]", e) for i, pt in enumerate(d["coms"]) for c, e in enumerate(pt) if e != 0]
    out.append(_emit("coms", "q, P, out", u0, cms, header="Link centre-of-mass positions (links, 2).",
                     c=cspec("coms", cms, (len(d["coms"]), 2))))
    sw = [(f"out[{c}]", e) for c, e in enumerate(d["swing"]) if e != 0]
    out.append(_emit("swing_foot", "q, P, out", u0, sw, header="Swing-foot position (2,).",
                     c=cspec("swing_foot", sw, (2,))))
    out.append(_emit("swing_jacobian", "q, P, out", u0, mat_assigns(d["Jsw"]), header="d(swing foot)/dq (2, n).",
                     c=cspec("swing_jacobian", mat_assigns(d["Jsw"]), (2, n))))
    u1 = unpack(True)
    gh = [(f"out[{k}]", e) for k, e in enumerate(d["gradH"]) if e != 0]
    out.append(_emit("grad_qH", "q, qd, P, out", u1, gh,
                     header="dH/dq at fixed p = -1/2 qd^T dM[k] qd + G_k, with qd = M^-1 p.",
                     c=cspec("grad_qH", gh, (n,), qd=True)))
    out += _hot_functions(desc, d, cf)
    return "\n\n".join(out), cf


def _c_float(v: float) -> str:
    """A double as C source that parses back to the same bits (Python's shortest repr)."""
    r = repr(float(v))
    if not math.isfinite(float(v)):
        raise ValueError(f"non-finite constant {v!r}")
    return r


def _c_str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def generate_c(desc: RobotDescription, params_cls) -> str:
    """Source of the C99 twin of the generated module (generated/<name>.c, the fob_robot.h API).

    The same derivation and cse as :func:`generate`, printed by sympy's C99 printer; ``params_cls``
    (the robot's parameter dataclass) gives the physical parameters in ParamSpec order with their
    defaults and bounds."""
    return generate_sources(desc, params_cls)[1]


def generate_sources(desc: RobotDescription, params_cls) -> tuple[str, str]:
    """(Python module, C file) of a description from one derivation (scripts/derive_robots.py)."""
    import dataclasses

    py, cf = _generate(desc)
    n, m = desc.n, desc.m
    name = desc.name
    fields = dataclasses.fields(params_cls)
    fnames = [f.name for f in fields]
    bound = {"positive": "FOB_BOUND_POSITIVE", "nonneg": "FOB_BOUND_NONNEG", "slope": "FOB_BOUND_SLOPE"}
    defaults = [f.default for f in fields]
    p_index = [fnames.index(p) for p in desc.params]
    const = next(s for s in cf if s.name == f"{name}_constants")
    n_k = len(re.findall(r"^\s*K\[\d+\] =", const.text, re.M))
    act = [j for j in desc.joints if j.actuated]
    B = [[float(j.angle[i]) for j in act] for i in range(n)]
    if list(desc.controlled) == list(range(n)):
        S = [[1.0 if i == j else 0.0 for j in range(n)] for i in range(n)]
    else:
        S = [[B[j][i] for j in range(n)] for i in range(m)]
    perm = [max(range(n), key=lambda j, row=row: row[j]) for row in desc.delta_n]
    pts = list(desc.point_names())
    body = [i for i, k in enumerate(pts) if k not in ("stance_foot", desc.swing_foot)]
    uncontrolled = [i for i in range(n) if i not in set(desc.controlled)]

    def arr(ctype, suffix, vals, fmt):
        vals = list(vals)
        if not vals:
            return f"#define {name}_{suffix} NULL\n"
        return f"static const {ctype} {name}_{suffix}[{len(vals)}] = {{{', '.join(fmt(v) for v in vals)}}};\n"

    out = [f"/* Generated by scripts/derive_robots.py from the \"{name}\" description (the C twin of\n"
           f"   robots/_generated/{name}.py, see fob_robot.h). Do not edit. */\n"
           "#include \"fob_robot.h\"\n\n#include <math.h>\n#include <stddef.h>\n",
           "/* Python's x**k: libm pow (a compiler would fold pow(x, 2) into x*x, which rounds differently\n"
           "   from glibc's pow in about one case in a thousand) */\n"
           "static double py_pow(double x, double k)\n{\n    volatile double kk = k;\n    return pow(x, kk);\n}\n"]
    data = arr("int", "P_index", p_index, str)
    data += arr("char *const", "phys_names", fnames, _c_str)
    data += arr("double", "phys_defaults", defaults, _c_float)
    data += arr("int", "phys_bounds", [bound[f.metadata.get("bound", "positive")] for f in fields], str)
    data += arr("char *const", "phys_docs", [f.metadata.get("doc", "") for f in fields], _c_str)
    data += arr("double", "B", [v for row in B for v in row], _c_float)
    data += arr("double", "S", [v for row in S for v in row], _c_float)
    data += arr("int", "controlled", desc.controlled, str)
    data += arr("int", "uncontrolled", uncontrolled, str)
    data += arr("int", "channel_perm", desc.channel_perm, str)
    data += arr("int", "perm", perm, str)
    data += arr("double", "phase", desc.phase, _c_float)
    data += arr("char *const", "point_names", pts, _c_str)
    data += arr("int", "body_points", body, str)
    out.append(data)
    out += [s.text for s in cf]
    fn = lambda f: f"{name}_{f}"
    members = [
        ("name", _c_str(name)), ("description_hash", _c_str(description_hash(desc))), ("n", n), ("m", m),
        ("n_phys", len(fields)), ("phys_names", fn("phys_names")), ("phys_defaults", fn("phys_defaults")),
        ("phys_bounds", fn("phys_bounds")), ("phys_docs", fn("phys_docs")),
        ("i_g", fnames.index(desc.gravity)), ("i_slope", fnames.index(desc.slope)), ("i_mu", fnames.index("mu")),
        ("n_P", len(desc.params)), ("P_index", fn("P_index")), ("n_K", n_k),
        ("B", fn("B")), ("S", fn("S")), ("n_controlled", len(desc.controlled)), ("controlled", fn("controlled")),
        ("n_uncontrolled", len(uncontrolled)), ("uncontrolled", fn("uncontrolled")),
        ("channel_perm", fn("channel_perm")), ("perm", fn("perm")), ("phase", fn("phase")),
        ("phase_offset", _c_float(desc.phase_offset)), ("n_points", len(pts)), ("point_names", fn("point_names")),
        ("hip_point", pts.index(desc.hip)), ("swing_point", pts.index(desc.swing_foot)), ("n_body", len(body)),
        ("body_points", fn("body_points")), ("n_links", len(desc.links)), ("n_state_terms", 2 * n + 1 + 2 * len(pts)),
    ] + [(f, fn(f)) for f in ("constants", "mass", "mass_ext", "dmass", "potential", "gravity", "points", "coms",
                              "swing_foot", "swing_jacobian", "grad_qH", "mass_solve", "state_terms", "rhs",
                              "mass_rows", "points_flat", "mdot_qd", "nominal_terms")]
    out.append(f"const fob_robot fob_robot_{name} = {{\n" + "".join(f"    .{k} = {v},\n" for k, v in members) + "};\n")
    return py, "\n".join(out)
