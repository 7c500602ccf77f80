/* fob-deps: */
/* robot.c -- the non-generated helpers of fob_robot.h: parameter validation, phase, ground line,
 * contact (guard) and the impact map (RobotModel.validate/phase/contact_fast/impact of
 * robots/model.py). Kernels binding a robot list "generated/{robot}.c kernels/robot.c".
 *
 * The impact map solves with LU and partial pivoting where the Python calls np.linalg.solve
 * (LAPACK dgesv of the linked OpenBLAS, whose blocked kernels round in another order): the
 * post-impact state agrees to a few ulps, not bit for bit (tests/native/test_robots_c.py measures it).
 */
#include "fob_robot.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define FOB_PI 3.141592653589793

/* Python's repr of a float: the shortest %.{15,16,17}g that reads back, with ".0" for integers */
static void repr_double(double v, char *buf, size_t len)
{
    for (int prec = 15; prec <= 17; prec++) {
        snprintf(buf, len, "%.*g", prec, v);
        if (!isfinite(v) || strtod(buf, NULL) == v) break;
    }
    if (isfinite(v) && !strpbrk(buf, ".en")) {
        size_t k = strlen(buf);
        if (k + 2 < len) memcpy(buf + k, ".0", 3);
    }
}

int fob_robot_check(const fob_robot *r, const double *phys, fob_msg *msg)
{
    char v[40];
    for (int i = 0; i < r->n_phys; i++) {
        double x = phys[i];
        const char *nm = r->phys_names[i];
        repr_double(x, v, sizeof v);
        if (!isfinite(x)) return fob_fail(msg, FOB_ERROR, "%s = %s is not finite", nm, v);
        switch (r->phys_bounds[i]) {
        case FOB_BOUND_POSITIVE:
            if (!(x > 0.0)) return fob_fail(msg, FOB_ERROR, "%s = %s must be > 0 (%s)", nm, v, r->phys_docs[i]);
            break;
        case FOB_BOUND_NONNEG:
            if (!(x >= 0.0)) return fob_fail(msg, FOB_ERROR, "%s = %s must be >= 0 (%s)", nm, v, r->phys_docs[i]);
            break;
        default: /* FOB_BOUND_SLOPE */
            if (!(fabs(x) < 0.5 * FOB_PI))
                return fob_fail(msg, FOB_ERROR, "%s = %s rad must be inside (-pi/2, pi/2)", nm, v);
            break;
        }
    }
    return FOB_OK;
}

double fob_robot_phase(const fob_robot *r, const double *q)
{
    double s = 0.0;
    for (int i = 0; i < r->n; i++) s += r->phase[i] * q[i];
    return s + r->phase_offset;
}

void fob_robot_ground(const fob_robot *r, const double *phys, fob_ground *gr)
{
    double s = phys[r->i_slope];
    gr->tan_s = tan(s);
    gr->tdx = cos(s);
    gr->tdy = -sin(s);
    gr->ndx = sin(s);
    gr->ndy = cos(s);
    gr->mu = phys[r->i_mu];
}

void fob_robot_contact(const fob_robot *r, const double *K, const fob_ground *gr, const double *q,
                       double *guard, double *ahead)
{
    double sw[2];
    r->swing_foot(q, K, sw);
    if (guard) *guard = sw[1] + sw[0] * gr->tan_s;
    if (ahead) *ahead = sw[0] * gr->tdx + sw[1] * gr->tdy;
}

/* solve A X = B in place (A: k x k row-major, destroyed; B: k x c row-major, overwritten by X) by LU
   with partial pivoting (the first largest |pivot|, as LAPACK's idamax); 0 when a pivot is zero */
static int lu_solve(double *A, int k, double *B, int c)
{
    for (int j = 0; j < k; j++) {
        int p = j;
        for (int i = j + 1; i < k; i++)
            if (fabs(A[i * k + j]) > fabs(A[p * k + j])) p = i;
        if (A[p * k + j] == 0.0) return 0;
        if (p != j) {
            for (int t = 0; t < k; t++) { double s = A[j * k + t]; A[j * k + t] = A[p * k + t]; A[p * k + t] = s; }
            for (int t = 0; t < c; t++) { double s = B[j * c + t]; B[j * c + t] = B[p * c + t]; B[p * c + t] = s; }
        }
        double rp = 1.0 / A[j * k + j];
        for (int i = j + 1; i < k; i++) {
            double l = A[i * k + j] * rp;
            A[i * k + j] = l;
            for (int t = j + 1; t < k; t++) A[i * k + t] -= l * A[j * k + t];
        }
    }
    for (int t = 0; t < c; t++) {
        for (int i = 1; i < k; i++) {          /* L y = b (unit lower) */
            double s = B[i * c + t];
            for (int j = 0; j < i; j++) s -= A[i * k + j] * B[j * c + t];
            B[i * c + t] = s;
        }
        for (int i = k - 1; i >= 0; i--) {     /* U x = y */
            double s = B[i * c + t];
            for (int j = i + 1; j < k; j++) s -= A[i * k + j] * B[j * c + t];
            B[i * c + t] = s / A[i * k + i];
        }
    }
    return 1;
}

int fob_robot_impact(const fob_robot *r, const double *K, const fob_ground *gr, const double *q_minus,
                     const double *qdot_minus, fob_impact *res, fob_msg *msg)
{
    enum { NE = FOB_ROBOT_MAX_N + 2 };
    const int n = r->n, ne = n + 2;
    double Me[NE * NE], J[2 * NE], Js[2 * FOB_ROBOT_MAX_N], X[NE * 2], qe[NE], A[4], F[2];
    r->mass_ext(q_minus, K, Me);
    r->swing_jacobian(q_minus, K, Js);
    for (int i = 0; i < 2; i++)
        for (int j = 0; j < ne; j++) J[i * ne + j] = j < n ? Js[i * n + j] : (j - n == i ? 1.0 : 0.0);
    for (int j = 0; j < ne; j++) {
        qe[j] = j < n ? qdot_minus[j] : 0.0;
        X[j * 2] = J[j];            /* J^T */
        X[j * 2 + 1] = J[ne + j];
    }
    int ok = lu_solve(Me, ne, X, 2);                 /* X = Me^-1 J^T */
    for (int i = 0; i < 2; i++)
        for (int c = 0; c < 2; c++) {
            double s = 0.0;
            for (int k = 0; k < ne; k++) s += J[i * ne + k] * X[k * 2 + c];
            A[i * 2 + c] = s;
        }
    for (int i = 0; i < 2; i++) {
        double s = 0.0;
        for (int k = 0; k < ne; k++) s += J[i * ne + k] * qe[k];
        F[i] = s;
    }
    ok = ok && lu_solve(A, 2, F, 1);
    F[0] = -F[0];
    F[1] = -F[1];
    double qep[NE];
    int finite = ok;
    for (int j = 0; j < ne; j++) {
        qep[j] = qe[j] + (X[j * 2] * F[0] + X[j * 2 + 1] * F[1]);
        if (!isfinite(qep[j])) finite = 0;
    }
    if (!finite) {
        char b[512];
        int k = snprintf(b, sizeof b, "impact map singular at q_minus = [");
        for (int i = 0; i < n && k > 0 && (size_t)k < sizeof b; i++)
            k += snprintf(b + k, sizeof b - (size_t)k, "%s%.17g", i ? ", " : "", q_minus[i]);
        return fob_fail(msg, FOB_DISCARD, "%s]", b);
    }
    double qp[FOB_ROBOT_MAX_N], qdp[FOB_ROBOT_MAX_N], M[FOB_ROBOT_MAX_N * FOB_ROBOT_MAX_N];
    for (int i = 0; i < n; i++) {
        qp[i] = q_minus[r->perm[i]];
        qdp[i] = qep[r->perm[i]];
    }
    r->mass(qp, K, M);
    for (int i = 0; i < n; i++) {
        double s = 0.0;
        for (int j = 0; j < n; j++) s += M[i * n + j] * qdp[j];
        res->q_plus[i] = qp[i];
        res->qdot_plus[i] = qdp[i];
        res->p_plus[i] = s;
    }
    for (int j = 0; j < ne; j++) res->qe_dot_plus[j] = qep[j];
    double ft = F[0] * gr->tdx + F[1] * gr->tdy, fn = F[0] * gr->ndx + F[1] * gr->ndy;
    res->impulse[0] = ft;
    res->impulse[1] = fn;
    res->impulse_xy[0] = F[0];
    res->impulse_xy[1] = F[1];
    res->in_friction_cone = fn > 0.0 && fabs(ft) <= gr->mu * fn;
    return FOB_OK;
}
