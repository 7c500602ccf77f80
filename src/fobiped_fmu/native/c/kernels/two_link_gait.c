/* fob-deps: generated/{robot}.c kernels/robot.c */
/* two_link_gait.c -- the C twin of fobiped_fmu.gait.two_link.TwoLinkGait (docs/equations.md §1a, §6, §8).
 *
 * Sampled block without memory: q_d, qdot_d at the phase tau = t - last_impact_time (clipped to 0),
 * the cubic Hermite leg separation u(tau) and the quintic sigma(tau) of the Python module, linear
 * continuation with the end velocity after T (late impact); stamps segment = impact_count,
 * t_sample = t.
 *
 * Parameters (TwoLinkGait FMU ParamSpec order): preal = q_start[2], q_end[2], step_time, slope,
 * qdot_end[2], clearance (9). qdot_start and robot_params are not FMI parameters: qdot_start is the
 * impact map of the nominal two-link robot (default physical parameters) at (q_end, qdot_end), as
 * the Python core computes it when qdot_start = None.
 * Inputs: ureal = {last_impact_time}, uint = {impact_count}.
 * Outputs: yreal = q_d[2], qdot_d[2], phase, t_sample; yint = {segment}.
 *
 * Construction, against the Python (numpy) one:
 *   - qdot_start: fob_robot_impact (kernels/robot.c, LU in C) instead of RobotModel.impact
 *     (np.linalg.solve): 1.3e-15 relative apart on the default end state;
 *   - the Hermite coefficients: np.linalg.solve (LAPACK dgesv) replaced by Gaussian elimination
 *     with partial pivoting, right-looking, no FMA (the same bits as numpy on the default gait and
 *     on 2999 of 3000 random parameter sets; the other differed by 6 ulp);
 *   - the leg-passing time t_p: np.roots (eigenvalues of the companion matrix) replaced by
 *     bisection of the Horner cubic down to adjacent doubles, the one with the smaller |u| taken
 *     (np.roots is itself a few ulp off the root: 2 ulp on the default gait);
 *   - sigma's coefficients: numpy.poly1d products (np.convolve, dot products in index order) and
 *     sums, bit-identical;
 *   - the grid test of u' < 0: np.linspace(0, T, 2001) and np.polyval (Horner), bit-identical.
 * Given the same qdot_start and t_p the outputs are the Python's bit for bit; with the kernel's
 * own they differ by ~2e-15 relative (tests/native/test_gaits_native.py). The run-time evaluation
 * (Horner, the same order) is the Python's.
 *
 * Blob: "fob:two_link_gait" tag (24 bytes), version, then the outputs.
 */
#include "fob_kernel.h"
#include "fob_robot.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define TLG_TAG "fob:two_link_gait"
#define TLG_TAG_LEN 24
#define TLG_VERSION 1
#define TLG_NPREAL 9
#define TLG_GRID 2001

typedef struct tlg_out {
    double q_d[2], qdot_d[2], phase, t_sample;
    int segment;
} tlg_out;

typedef struct tlg {
    double preal[TLG_NPREAL];  /* the parameters at create (tune refuses changes: all fixed) */
    double qdot_start[2], t_p, T, two_phi;
    double u[4], du[3];        /* highest power first */
    double s[6], ds[5];
    int ns, nds;               /* lengths of s, ds (poly1d drops leading zeros) */
    double end[4];             /* q1, q2, v1, v2 at tau = T */
    tlg_out out;
} tlg;

/* ---- messages -------------------------------------------------------------------------------- */
/* x as Python's repr would print it (shortest round-trip digits) */
static const char *fmt_num(char *buf, size_t n, double x)
{
    if (isnan(x)) { snprintf(buf, n, "nan"); return buf; }
    if (isinf(x)) { snprintf(buf, n, x > 0 ? "inf" : "-inf"); return buf; }
    for (int p = 1; p <= 17; p++) {
        snprintf(buf, n, "%.*g", p, x);
        if (strtod(buf, NULL) == x) break;
    }
    if (!strpbrk(buf, ".en")) {
        size_t l = strlen(buf);
        if (l + 2 < n) memcpy(buf + l, ".0", 3);
    }
    return buf;
}

static const char *fmt_pair(char *buf, size_t n, const double *v)
{
    char a[32], b[32];
    snprintf(buf, n, "(%s, %s)", fmt_num(a, sizeof a, v[0]), fmt_num(b, sizeof b, v[1]));
    return buf;
}

/* ---- polynomials (numpy semantics) ---------------------------------------------------------- */
static double horner(const double *c, int n, double x)
{
    double y = 0.0;
    for (int i = 0; i < n; i++) y = y * x + c[i];
    return y;
}

/* numpy.convolve(a, v) ('full'): out[k] = sum over the overlap of a[i] v[k - i], i ascending, a
   the longer one (numpy swaps), each output a dot product started from its first term */
static int convolve(const double *a, int na, const double *v, int nv, double *out)
{
    if (nv > na) {
        const double *t = a; a = v; v = t;
        int tn = na; na = nv; nv = tn;
    }
    for (int k = 0; k < na + nv - 1; k++) {
        double d = 0.0;
        int first = 1;
        for (int i = 0; i < na; i++) {
            int j = k - i;
            if (j < 0 || j >= nv) continue;
            if (first) { d = a[i] * v[j]; first = 0; }
            else d = d + a[i] * v[j];
        }
        out[k] = d;
    }
    return na + nv - 1;
}

/* poly1d: leading zeros dropped, [0.] when nothing is left */
static int trim(double *c, int n)
{
    int k = 0;
    while (k < n && c[k] == 0.0) k++;
    if (k == n) { c[0] = 0.0; return 1; }
    if (k) memmove(c, c + k, sizeof(double) * (size_t)(n - k));
    return n - k;
}

/* np.polyder of a poly1d / array: c[i] * (n - 1 - i) for the first n - 1 */
static int polyder(const double *c, int n, double *d)
{
    if (n <= 1) { d[0] = 0.0; return 1; }
    for (int i = 0; i < n - 1; i++) d[i] = c[i] * (double)(n - 1 - i);
    return n - 1;
}

/* 4x4 solve: Gaussian elimination with partial pivoting (first largest |pivot|), row operations
   a_ij -= l_ik a_kj in k order, multipliers by the reciprocal of the pivot, then L y = P b and
   U x = y by substitution (the dgetf2/dgetrs sequence without FMA) */
static void solve4(double A[4][4], double b[4])
{
    int n = 4;
    for (int k = 0; k < n; k++) {
        int p = k;
        double m = fabs(A[k][k]);
        for (int i = k + 1; i < n; i++)
            if (fabs(A[i][k]) > m) { m = fabs(A[i][k]); p = i; }
        if (p != k) {
            for (int j = 0; j < n; j++) { double t = A[k][j]; A[k][j] = A[p][j]; A[p][j] = t; }
            double t = b[k]; b[k] = b[p]; b[p] = t;
        }
        double r = 1.0 / A[k][k];
        for (int i = k + 1; i < n; i++) A[i][k] *= r;
        for (int j = k + 1; j < n; j++)
            for (int i = k + 1; i < n; i++) A[i][j] -= A[i][k] * A[k][j];
    }
    for (int i = 0; i < n; i++)
        for (int k = i + 1; k < n; k++) b[k] = b[k] - b[i] * A[k][i];
    for (int i = n - 1; i >= 0; i--) {
        b[i] /= A[i][i];
        for (int k = 0; k < i; k++) b[k] = b[k] - b[i] * A[k][i];
    }
}

/* _hermite(y0, m0, y1, m1, T): the cubic (highest power first) with y(0), y'(0), y(T), y'(T) */
static void hermite(double y0, double m0, double y1, double m1, double T, double c[4])
{
    double A[4][4] = {{0.0, 0.0, 0.0, 1.0}, {0.0, 0.0, 1.0, 0.0},
                      {pow(T, 3.0), pow(T, 2.0), T, 1.0}, {3.0 * pow(T, 2.0), 2.0 * T, 1.0, 0.0}};
    c[0] = y0; c[1] = m0; c[2] = y1; c[3] = m1;
    solve4(A, c);
}

/* the root of u in (0, T), u(0) > 0 > u(T) and u decreasing: bisection to adjacent doubles */
static double leg_passing_time(const double u[4], double T)
{
    double lo = 0.0, hi = T;
    for (int it = 0; it < 2100; it++) {
        double mid = 0.5 * (lo + hi);
        if (!(mid > lo && mid < hi)) break;
        double f = horner(u, 4, mid);
        if (f > 0.0) lo = mid;
        else if (f < 0.0) hi = mid;
        else return mid;
    }
    return fabs(horner(u, 4, lo)) <= fabs(horner(u, 4, hi)) ? lo : hi;
}

/* _eval(tau): q1, q2, v1, v2 on the polynomials */
static void tlg_eval(const tlg *g, double tau, double r[4])
{
    double u = horner(g->u, 4, tau), du = horner(g->du, 3, tau);
    double s = horner(g->s, g->ns, tau), ds = horner(g->ds, g->nds, tau);
    r[0] = (s - g->two_phi + u) * 0.5;
    r[1] = (s - g->two_phi - u) * 0.5;
    r[2] = (ds + du) * 0.5;
    r[3] = (ds - du) * 0.5;
}

/* desired(tau) */
static void tlg_desired(const tlg *g, double tau, double q[2], double v[2])
{
    tau = (0.0 > tau) ? 0.0 : tau;
    if (tau <= g->T) {
        double r[4];
        tlg_eval(g, tau, r);
        q[0] = r[0]; q[1] = r[1]; v[0] = r[2]; v[1] = r[3];
    } else {
        double dt = tau - g->T;
        q[0] = g->end[0] + g->end[2] * dt;
        q[1] = g->end[1] + g->end[3] * dt;
        v[0] = g->end[2];
        v[1] = g->end[3];
    }
}

/* ---- parameters ------------------------------------------------------------------------------ */
/* TwoLinkGaitParams.__post_init__, in its order */
static int check_params(const double *p, fob_msg *msg)
{
    static const char *const pairs[3] = {"q_start", "q_end", "qdot_end"};
    static const int at[3] = {0, 2, 6};
    char b1[80], b2[80], b3[32];
    for (int k = 0; k < 3; k++) {
        const double *v = p + at[k];
        if (!(isfinite(v[0]) && isfinite(v[1])))
            return fob_fail(msg, FOB_ERROR, "%s = %s must be 2 finite numbers", pairs[k],
                            fmt_pair(b1, sizeof b1, v));
    }
    double T = p[4], slope = p[5], c = p[8];
    if (!(isfinite(T) && T > 0.0))
        return fob_fail(msg, FOB_ERROR, "step_time = %s must be > 0", fmt_num(b3, sizeof b3, T));
    if (!(isfinite(slope) && fabs(slope) < 0.5 * 3.141592653589793))
        return fob_fail(msg, FOB_ERROR, "slope = %s rad must be inside (-pi/2, pi/2)", fmt_num(b3, sizeof b3, slope));
    if (!(isfinite(c) && c >= 0.0))
        return fob_fail(msg, FOB_ERROR, "clearance = %s must be >= 0", fmt_num(b3, sizeof b3, c));
    for (int k = 0; k < 2; k++) {
        const double *q = p + at[k];
        double sig = q[0] + q[1] + 2.0 * slope;
        if (fabs(sig) > 1e-9)
            return fob_fail(msg, FOB_ERROR,
                            "%s = %s is not on the impact surface q1 + q2 + 2*slope = 0 (q1 + q2 + 2*slope = %.3g)",
                            pairs[k], fmt_pair(b1, sizeof b1, q), sig);
    }
    if (!(p[0] > p[1] && p[2] < p[3]))
        return fob_fail(msg, FOB_ERROR, "q_start = %s, q_end = %s: the legs must pass "
                        "(q1 > q2 at the start, q1 < q2 at the end)",
                        fmt_pair(b1, sizeof b1, p), fmt_pair(b2, sizeof b2, p + 2));
    if (!((0.0 + p[6]) + p[7] < 0.0))
        return fob_fail(msg, FOB_ERROR, "qdot_end = %s: q1dot + q2dot must be < 0 (the foot comes down)",
                        fmt_pair(b1, sizeof b1, p + 6));
    return FOB_OK;
}

/* the nominal robot's impact map: qdot_start = Delta_s(q_end) qdot_end */
static int start_velocity(const fob_robot *r, const double *q_end, const double *qdot_end, double out[2],
                          fob_msg *msg)
{
    char b1[80];
    if (!r || r->n != 2)
        return fob_fail(msg, FOB_ERROR, "two_link_gait: needs the two-link robot model (got %s)",
                        r ? r->name : "none");
    double *K = malloc(sizeof(double) * (size_t)(r->n_K > 0 ? r->n_K : 1));
    if (!K) return fob_fail(msg, FOB_ERROR, "two_link_gait: out of memory");
    r->constants(r->phys_defaults, K);
    fob_ground gr;
    fob_robot_ground(r, r->phys_defaults, &gr);
    fob_impact imp;
    fob_msg m2;
    m2.text[0] = '\0';
    int st = fob_robot_impact(r, K, &gr, q_end, qdot_end, &imp, &m2);
    free(K);
    if (st != FOB_OK)
        return fob_fail(msg, FOB_ERROR, "q_end = %s: the impact map giving qdot_start failed (%s)",
                        fmt_pair(b1, sizeof b1, q_end), m2.text);
    out[0] = imp.qdot_plus[0];
    out[1] = imp.qdot_plus[1];
    return FOB_OK;
}

/* TwoLinkGait.__init__ after the parameter checks */
static int build(tlg *g, const fob_robot *r, const double *p, fob_msg *msg)
{
    char b1[80], b2[80];
    const double *qs = p, *qe = p + 2, *ve = p + 6;
    double T = p[4];
    memcpy(g->preal, p, sizeof g->preal);
    int st = start_velocity(r, qe, ve, g->qdot_start, msg);
    if (st != FOB_OK) return st;
    const double *vs = g->qdot_start;
    hermite(qs[0] - qs[1], vs[0] - vs[1], qe[0] - qe[1], ve[0] - ve[1], T, g->u);
    polyder(g->u, 4, g->du);
    /* u' < 0 on np.linspace(0, T, 2001) */
    double step = T / (double)(TLG_GRID - 1);
    for (int i = 0; i < TLG_GRID; i++) {
        double x = (i == TLG_GRID - 1) ? T : (double)i * step + 0.0;
        if (horner(g->du, 3, x) >= 0.0)
            return fob_fail(msg, FOB_ERROR, "qdot_start = %s, qdot_end = %s: the leg separation q1 - q2 "
                            "does not decrease monotonically over the step",
                            fmt_pair(b1, sizeof b1, vs), fmt_pair(b2, sizeof b2, ve));
    }
    if (!(horner(g->u, 4, 0.0) > 0.0 && horner(g->u, 4, T) < 0.0))
        return fob_fail(msg, FOB_ERROR, "q_start = %s, q_end = %s: the leg separation has no zero inside the step",
                        fmt_pair(b1, sizeof b1, qs), fmt_pair(b2, sizeof b2, qe));
    double t_p = leg_passing_time(g->u, T);
    double ds0 = vs[0] + vs[1], dsT = ve[0] + ve[1];
    if (!(ds0 < 0.0))
        return fob_fail(msg, FOB_ERROR, "qdot_start = %s: q1dot + q2dot must be < 0 (the swing foot lifts off)",
                        fmt_pair(b1, sizeof b1, vs));
    double a = -ds0 / (t_p * T);
    double b = (-dsT / (T * (T - t_p)) - a) / T;
    double c = p[8];
    /* sigma = tt (tt - t_p) (T - tt) (a + b tt) + c tt^2 (T - tt)^2 (tt - t_p), as poly1d does it */
    double tt[2] = {1.0, 0.0}, x1[2] = {1.0, -t_p}, x2[2] = {-1.0, T};
    double p1[3], p2[4], p3[2], p4[5], w[3], c2[3], q1[5], q2[6];
    int n1 = convolve(tt, 2, x1, 2, p1);
    n1 = trim(p1, n1);
    int n2 = convolve(p1, n1, x2, 2, p2);
    n2 = trim(p2, n2);
    /* a + b*tt: b*tt = poly1d(b * [1, 0]) (trimmed), then polyadd([a], that) */
    double bt[2] = {b * 1.0, b * 0.0};
    int nbt = trim(bt, 2);
    int n3;
    if (nbt == 2) { p3[0] = bt[0]; p3[1] = a + bt[1]; n3 = 2; }
    else { p3[0] = a + bt[0]; n3 = 1; }
    n3 = trim(p3, n3);
    int n4 = convolve(p2, n2, p3, n3, p4);
    n4 = trim(p4, n4);
    /* c * tt**2 (tt**2 = [1, 0] * [1, 0] * [1]): poly1d(c * [1, 0, 0]) */
    c2[0] = c * 1.0; c2[1] = c * 0.0; c2[2] = c * 0.0;
    int nc2 = trim(c2, 3);
    double one[1] = {1.0};
    int nw = convolve(x2, 2, one, 1, w);          /* (T - tt)**2 = x2 * (x2 * [1]) */
    nw = trim(w, nw);
    double w2[3];
    int nw2 = convolve(x2, 2, w, nw, w2);
    nw2 = trim(w2, nw2);
    int nq1 = convolve(c2, nc2, w2, nw2, q1);
    nq1 = trim(q1, nq1);
    int nq2 = convolve(q1, nq1, x1, 2, q2);
    nq2 = trim(q2, nq2);
    /* polyadd(p4, q2): the shorter one padded with leading zeros */
    int ns = n4 > nq2 ? n4 : nq2;
    for (int k = 0; k < ns; k++) {
        int i4 = k - (ns - n4), iq = k - (ns - nq2);
        double x = i4 >= 0 ? p4[i4] : 0.0, y = iq >= 0 ? q2[iq] : 0.0;
        /* numpy pads the shorter with zeros and adds: 0.0 + y where padded */
        g->s[k] = (i4 >= 0 && iq >= 0) ? x + y : (i4 >= 0 ? x + 0.0 : 0.0 + y);
    }
    g->ns = trim(g->s, ns);
    g->nds = polyder(g->s, g->ns, g->ds);
    g->nds = trim(g->ds, g->nds);
    g->t_p = t_p;
    g->T = T;
    g->two_phi = 2.0 * p[5];
    tlg_eval(g, T, g->end);
    return FOB_OK;
}

/* ---- the kernel ------------------------------------------------------------------------------ */
static void tlg_reset(void *self)
{
    tlg *g = self;
    tlg_desired(g, 0.0, g->out.q_d, g->out.qdot_d);
    g->out.phase = 0.0;
    g->out.segment = 0;
    g->out.t_sample = 0.0;
}

static int tlg_create(void **self, const fob_dims *dims, const double *preal, const int *pint,
                      const char *const *pstr, fob_msg *msg)
{
    (void)pint;
    (void)pstr;
    *self = NULL;
    if (dims->n_preal != TLG_NPREAL || dims->n_pint != 0 || dims->n_pstr != 0 || dims->n_ureal != 1 ||
        dims->n_uint != 1 || dims->n_yreal != 6 || dims->n_yint != 1)
        return fob_fail(msg, FOB_ERROR,
                        "two_link_gait: table mismatch (n_preal %d, n_pint %d, n_pstr %d, n_ureal %d, n_uint %d, "
                        "n_yreal %d, n_yint %d; expected 9, 0, 0, 1, 1, 6, 1)",
                        dims->n_preal, dims->n_pint, dims->n_pstr, dims->n_ureal, dims->n_uint,
                        dims->n_yreal, dims->n_yint);
    int st = check_params(preal, msg);
    if (st != FOB_OK) return st;
    tlg *g = calloc(1, sizeof *g);
    if (!g) return fob_fail(msg, FOB_ERROR, "two_link_gait: out of memory");
    st = build(g, dims->robot, preal, msg);
    if (st != FOB_OK) {
        free(g);
        return st;
    }
    tlg_reset(g);
    *self = g;
    return FOB_OK;
}

static void tlg_destroy(void *self)
{
    free(self);
}

static int tlg_tune(void *self, const double *preal, const int *pint, fob_msg *msg)
{
    static const char *const names[TLG_NPREAL] = {"q_start[1]", "q_start[2]", "q_end[1]", "q_end[2]", "step_time",
                                                  "slope", "qdot_end[1]", "qdot_end[2]", "clearance"};
    tlg *g = self;
    char b1[32], b2[32];
    (void)pint;
    int st = check_params(preal, msg);
    if (st != FOB_OK) return st;
    for (int i = 0; i < TLG_NPREAL; i++)
        if (!(preal[i] == g->preal[i]))
            return fob_fail(msg, FOB_ERROR, "parameter %s = %s cannot be changed after initialisation (fixed; is %s)",
                            names[i], fmt_num(b1, sizeof b1, preal[i]), fmt_num(b2, sizeof b2, g->preal[i]));
    return FOB_OK;
}

static int tlg_step(void *self, double t, double h, const double *ureal, const int *uint_, fob_msg *msg)
{
    tlg *g = self;
    char b1[32], b2[32];
    if (!isfinite(t)) return fob_fail(msg, FOB_DISCARD, "t = %s is not a finite number", fmt_num(b1, sizeof b1, t));
    if (!(isfinite(h) && h > 0.0))
        return fob_fail(msg, FOB_DISCARD, "h = %s must be a finite number > 0", fmt_num(b1, sizeof b1, h));
    double t_imp = ureal[0];
    if (!isfinite(t_imp))
        return fob_fail(msg, FOB_DISCARD, "non-finite input: last_impact_time = %s", fmt_num(b1, sizeof b1, t_imp));
    double tau = t - t_imp;
    tlg_out o;
    tlg_desired(g, tau, o.q_d, o.qdot_d);
    o.phase = (0.0 > tau) ? 0.0 : tau;
    o.segment = uint_[0];
    o.t_sample = t;
    static const char *const names[4] = {"q_d[1]", "q_d[2]", "qdot_d[1]", "qdot_d[2]"};
    const double y[4] = {o.q_d[0], o.q_d[1], o.qdot_d[0], o.qdot_d[1]};
    for (int i = 0; i < 4; i++)
        if (!isfinite(y[i]))
            return fob_fail(msg, FOB_DISCARD, "non-finite output: %s = %s (phase %s s)", names[i],
                            fmt_num(b1, sizeof b1, y[i]), fmt_num(b2, sizeof b2, o.phase));
    g->out = o;
    return FOB_OK;
}

static void tlg_outputs(const void *self, double *yreal, int *yint)
{
    const tlg *g = self;
    yreal[0] = g->out.q_d[0];
    yreal[1] = g->out.q_d[1];
    yreal[2] = g->out.qdot_d[0];
    yreal[3] = g->out.qdot_d[1];
    yreal[4] = g->out.phase;
    yreal[5] = g->out.t_sample;
    yint[0] = g->out.segment;
}

static void tlg_write(const tlg *g, fob_writer *w)
{
    char tag[TLG_TAG_LEN] = TLG_TAG;
    int version = TLG_VERSION;
    fob_put(w, tag, sizeof tag);
    FOB_PUT(w, version);
    fob_put(w, g->out.q_d, sizeof g->out.q_d);
    fob_put(w, g->out.qdot_d, sizeof g->out.qdot_d);
    FOB_PUT(w, g->out.phase);
    FOB_PUT(w, g->out.t_sample);
    FOB_PUT(w, g->out.segment);
}

static size_t tlg_state_size(const void *self)
{
    fob_writer w = {NULL, 0};
    tlg_write(self, &w);
    return w.n;
}

static void tlg_save(const void *self, unsigned char *buf)
{
    fob_writer w = {buf, 0};
    tlg_write(self, &w);
}

static int tlg_restore(void *self, const unsigned char *buf, size_t len, fob_msg *msg)
{
    tlg *g = self;
    fob_reader r = {buf, len, 0};
    char tag[TLG_TAG_LEN];
    int version = 0;
    tlg_out o;
    fob_get(&r, tag, sizeof tag);
    FOB_GET(&r, version);
    if (r.bad || memcmp(tag, TLG_TAG, sizeof TLG_TAG) != 0)
        return fob_fail(msg, FOB_ERROR, "two_link_gait state: not a two-link gait state blob (%zu bytes)", len);
    if (version != TLG_VERSION)
        return fob_fail(msg, FOB_ERROR, "two_link_gait state: version %d, expected %d", version, TLG_VERSION);
    fob_get(&r, o.q_d, sizeof o.q_d);
    fob_get(&r, o.qdot_d, sizeof o.qdot_d);
    FOB_GET(&r, o.phase);
    FOB_GET(&r, o.t_sample);
    FOB_GET(&r, o.segment);
    if (r.bad || r.left != 0)
        return fob_fail(msg, FOB_ERROR, "two_link_gait state: %zu bytes, expected %zu", len, tlg_state_size(g));
    g->out = o;
    return FOB_OK;
}

const fob_kernel fob_kernel_two_link_gait = {
    "gait", 1,
    tlg_create, tlg_destroy, tlg_tune, tlg_reset, tlg_step, tlg_outputs,
    tlg_state_size, tlg_save, tlg_restore,
};
