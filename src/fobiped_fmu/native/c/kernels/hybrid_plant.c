/* fob-deps: generated/{robot}.c kernels/robot.c */
/* hybrid_plant.c -- the C twin of plant.HybridPlant (an integrating block, docs/equations.md §1).
 *
 * Flow: x = (q, p), qdot = M^-1 p, pdot = f - (1 - kappa) grad_q H with f = B tau + d_ext held over
 * the step; classical RK4 in N = max(1, ceil(h / substep - 1e-9)) equal substeps (times
 * t + h j / N), the same element-wise operations as the Python _rk4 (k1 from state_terms, k2..k4
 * from rhs). Guard h(q) checked at each substep end; a crossing (g_old > GUARD_TOL >= g_new) is
 * located by scipy's brentq (its C algorithm, re-implemented here: xtol 1e-13, rtol 4 eps, 200
 * iterations) on the guard along RK4 re-integrations of length s from the substep start; an
 * impact (swing foot ahead by more than min_swing_ahead and moving down) applies the impact map
 * (fob_robot_impact), moves the stance foot, relabels, and the rest of the substep is integrated
 * (recursively, any number of impacts). Falls (non-finite state, hip below fall_height, a body
 * point below the ground) set fallen; the plant then keeps its state and ignores steps.
 *
 * Parameters (the TwoLinkWalker / Rabbit FMU ParamSpec order): preal = robot physical parameters
 * (fob_robot phys order), kappa, substep, fall_height, min_swing_ahead, t0, foot0[2], q0[n],
 * qdot0[n]; pint = stance_leg0. Inputs: tau[m], d_ext[n]. Outputs (core.output_ports order):
 * yreal = q[n], qdot[n], p[n], H, guard, last_impact_time, hip_x, hip_y, foot_x, foot_y,
 * d_model[n], impulse_n, impulse_t; yint = impact_count, stance_leg, fallen, friction_violation.
 *
 * Departures: the impact map's linear solves (fob_robot_impact, LU) and the matrix-vector products
 * M(q0) qdot0 / M(q+) qdot+ are not numpy's OpenBLAS kernels (a few ulps); an error inside a step
 * (non-finite guard during location, brentq not converging, a singular impact map) is FOB_DISCARD
 * with the state as before the step (the Python raises and may have counted an earlier impact).
 */
#include "fob_hybrid_plant.h"
#include "fob_me.h"

#include <float.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define GUARD_TOL 1e-12
#define BRENT_XTOL 1e-13
#define BRENT_RTOL (4.0 * DBL_EPSILON)
#define BRENT_ITER 200
#define REASON_LEN 160
#define NMAX FOB_ROBOT_MAX_N
#define XMAX (2 * FOB_ROBOT_MAX_N)
#define TMAX (2 * FOB_ROBOT_MAX_N + 1 + 2 * FOB_ROBOT_MAX_POINTS)

typedef struct plant_state {
    double x[XMAX];
    double foot[2];
    double impulse[2];
    double last_impact;
    long long count;
    int stance, fallen, friction_violation;
    char reason[REASON_LEN];
} plant_state;

typedef struct plant {
    const fob_robot *r;
    int n, m, n_preal;
    double *K;
    double *preal;                 /* the parameters as given (tune compares) */
    int stance0;
    fob_ground gr;
    double kappa, gs, substep, fall_height, min_ahead, t0, foot0[2], q0[NMAX], qdot0[NMAX];
    int i_hip, i_swing;            /* indices into the state terms */
    plant_state s;
    double terms[TMAX];            /* state_terms of s.x (outputs) */
    int err;                       /* an error inside a step (brent, impact): FOB_DISCARD */
    fob_msg *msg;
} plant;

static const char MAGIC[8] = "fobHPlnt";
static const int VERSION = 1;

/* ---- the pieces of the Python plant ------------------------------------------------------------ */
static double guard_of(const plant *P, const double *t)
{
    return t[P->i_swing + 1] + t[P->i_swing] * P->gr.tan_s;
}

static double hip_height(const plant *P, const double *t)
{
    return t[P->i_hip + 1] + t[P->i_hip] * P->gr.tan_s;
}

static void rk4(const plant *P, const double *x, double dt, const double *f, double *out)
{
    const fob_robot *r = P->r;
    const int n = P->n, nx = 2 * P->n;
    double t[TMAX], k1[XMAX], k2[XMAX], k3[XMAX], k4[XMAX], y[XMAX];
    double hd = 0.5 * dt, gs = P->gs;
    r->state_terms(x, P->K, t);
    for (int i = 0; i < n; i++) {
        k1[i] = t[i];
        k1[n + i] = f[i] - gs * t[n + i];
    }
    for (int i = 0; i < nx; i++) y[i] = x[i] + hd * k1[i];
    r->rhs(y, f, P->K, gs, k2);
    for (int i = 0; i < nx; i++) y[i] = x[i] + hd * k2[i];
    r->rhs(y, f, P->K, gs, k3);
    for (int i = 0; i < nx; i++) y[i] = x[i] + dt * k3[i];
    r->rhs(y, f, P->K, gs, k4);
    double d6 = dt / 6.0;
    for (int i = 0; i < nx; i++) out[i] = x[i] + d6 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i]);
}

static double guard_at(const plant *P, const double *x)
{
    double t[TMAX];
    P->r->state_terms(x, P->K, t);
    return guard_of(P, t);
}

static int all_finite(const double *x, int k)
{
    for (int i = 0; i < k; i++)
        if (!isfinite(x[i])) return 0;
    return 1;
}

static void fall(plant *P, const double *x, const char *reason)
{
    P->s.fallen = 1;
    snprintf(P->s.reason, REASON_LEN, "%s", reason);
    memcpy(P->s.x, x, sizeof(double) * 2 * P->n);
}

/* _check_fall: 1 (and fallen set) when x is non-finite, the hip too low or a body point under ground */
static int check_fall(plant *P, const double *x)
{
    const fob_robot *r = P->r;
    double t[TMAX];
    char why[REASON_LEN];
    if (P->s.fallen) return 1;
    if (!all_finite(x, 2 * P->n)) {
        double keep[XMAX];
        memcpy(keep, P->s.x, sizeof keep);
        fall(P, keep, "non-finite state");
        return 1;
    }
    r->state_terms(x, P->K, t);
    double fh = P->fall_height, hip_h = hip_height(P, t);
    if (hip_h < fh) {
        snprintf(why, sizeof why, "hip height %.9g m below fall_height = %.9g m (by %.3g m)", hip_h, fh, fh - hip_h);
        fall(P, x, why);
        return 1;
    }
    int base = 2 * P->n + 1, kmin = -1;
    double hmin = 0.0;
    for (int k = 0; k < r->n_body; k++) {
        int i = base + 2 * r->body_points[k];
        double hk = t[i + 1] + t[i] * P->gr.tan_s;
        if (kmin < 0 || hk < hmin) { hmin = hk; kmin = k; }
    }
    if (kmin >= 0 && hmin < 0.0) {
        snprintf(why, sizeof why, "%s below the ground (%.4g m)", r->point_names[r->body_points[kmin]], hmin);
        fall(P, x, why);
        return 1;
    }
    return 0;
}

/* is_impact: the swing foot ahead by more than min_swing_ahead and moving down */
static int is_impact(const plant *P, const double *x)
{
    const fob_robot *r = P->r;
    const int n = P->n;
    double ahead, qd[NMAX], J[2 * NMAX];
    fob_robot_contact(r, P->K, &P->gr, x, NULL, &ahead);
    if (ahead <= P->min_ahead) return 0;
    r->mass_solve(x, x + n, P->K, qd);
    r->swing_jacobian(x, P->K, J);
    double rate = 0.0;
    for (int i = 0; i < n; i++) rate += (J[n + i] + P->gr.tan_s * J[i]) * qd[i];
    return rate < 0.0;
}

/* _apply_impact: the jump at t_ev from x_ev into x_plus, with the bookkeeping; 0 on error */
static int apply_impact(plant *P, const double *x_ev, double t_ev, double *x_plus)
{
    const fob_robot *r = P->r;
    const int n = P->n;
    double sw[2], qd[NMAX];
    fob_impact res;
    r->swing_foot(x_ev, P->K, sw);
    r->mass_solve(x_ev, x_ev + n, P->K, qd);
    if (fob_robot_impact(r, P->K, &P->gr, x_ev, qd, &res, P->msg) != FOB_OK) {
        P->err = 1;
        return 0;
    }
    for (int i = 0; i < n; i++) {
        x_plus[i] = res.q_plus[i];
        x_plus[n + i] = res.p_plus[i];
    }
    P->s.foot[0] = P->s.foot[0] + sw[0];
    P->s.foot[1] = P->s.foot[1] + sw[1];
    P->s.count += 1;
    P->s.last_impact = t_ev;
    P->s.stance = 3 - P->s.stance;
    P->s.impulse[0] = res.impulse[0];
    P->s.impulse[1] = res.impulse[1];
    if (!res.in_friction_cone) P->s.friction_violation = 1;
    return 1;
}

/* scipy.optimize.brentq (scipy/optimize/Zeros/brentq.c, Charles Harris's algorithm) on
   s -> guard(rk4(x, s, f)) over [xa, xb]; the Python wrapper raises on a NaN value (here: err) */
static double brent_guard(plant *P, const double *x, const double *f, double xa, double xb)
{
    double y[XMAX];
    double xpre = xa, xcur = xb, xblk = 0., fpre, fcur, fblk = 0., spre = 0., scur = 0., sbis;
    double delta, stry, dpre, dblk;
#define GUARD_F(s, out)                                         \
    do {                                                        \
        rk4(P, x, (s), f, y);                                   \
        (out) = guard_at(P, y);                                 \
        if (isnan(out)) {                                       \
            P->err = 1;                                         \
            fob_fail(P->msg, FOB_DISCARD, "event location: the guard is NaN at s = %.17g s", (s)); \
            return 0.0;                                         \
        }                                                       \
    } while (0)
    GUARD_F(xpre, fpre);
    GUARD_F(xcur, fcur);
    if (fpre * fcur > 0) {
        P->err = 1;
        fob_fail(P->msg, FOB_DISCARD, "event location: f(a) and f(b) must have different signs");
        return 0.0;
    }
    if (fpre == 0) return xpre;
    if (fcur == 0) return xcur;
    for (int i = 0; i < BRENT_ITER; i++) {
        if (fpre != 0 && fcur != 0 && (signbit(fpre) != signbit(fcur))) {
            xblk = xpre;
            fblk = fpre;
            spre = scur = xcur - xpre;
        }
        if (fabs(fblk) < fabs(fcur)) {
            xpre = xcur; xcur = xblk; xblk = xpre;
            fpre = fcur; fcur = fblk; fblk = fpre;
        }
        delta = (BRENT_XTOL + BRENT_RTOL * fabs(xcur)) / 2;
        sbis = (xblk - xcur) / 2;
        if (fcur == 0 || fabs(sbis) < delta) return xcur;
        if (fabs(spre) > delta && fabs(fcur) < fabs(fpre)) {
            if (xpre == xblk) {
                stry = -fcur * (xcur - xpre) / (fcur - fpre);          /* interpolate */
            } else {
                dpre = (fpre - fcur) / (xpre - xcur);                  /* extrapolate */
                dblk = (fblk - fcur) / (xblk - xcur);
                stry = -fcur * (fblk * dblk - fpre * dpre) / (dblk * dpre * (fblk - fpre));
            }
            double lim = fabs(spre) < 3 * fabs(sbis) - delta ? fabs(spre) : 3 * fabs(sbis) - delta;
            if (2 * fabs(stry) < lim) {
                spre = scur;
                scur = stry;
            } else {
                spre = sbis;
                scur = sbis;
            }
        } else {
            spre = sbis;
            scur = sbis;
        }
        xpre = xcur;
        fpre = fcur;
        if (fabs(scur) > delta) xcur += scur;
        else xcur += (sbis > 0 ? delta : -delta);
        GUARD_F(xcur, fcur);
    }
#undef GUARD_F
    P->err = 1;
    fob_fail(P->msg, FOB_DISCARD, "event location: brentq did not converge in %d iterations", BRENT_ITER);
    return xcur;
}

/* _advance: one substep [ta, tb] from x (guard g_old there); x_out, *g_out */
static void advance(plant *P, const double *x, double g_old, double ta, double tb, const double *f,
                    double *x_out, double *g_out)
{
    const int nx = 2 * P->n;
    double dt = tb - ta, x_new[XMAX], t[TMAX];
    rk4(P, x, dt, f, x_new);
    if (!all_finite(x_new, nx)) {
        fall(P, x, "non-finite state");
        memcpy(x_out, x, sizeof(double) * nx);
        *g_out = g_old;
        return;
    }
    P->r->state_terms(x_new, P->K, t);
    double g_new = guard_of(P, t);
    if (g_old > GUARD_TOL && g_new <= GUARD_TOL) {
        double s = g_new >= 0.0 ? dt : brent_guard(P, x, f, 0.0, dt);
        double x_ev[XMAX], x_plus[XMAX];
        if (P->err) return;
        rk4(P, x, s, f, x_ev);
        if (is_impact(P, x_ev)) {
            double t_ev = ta + s;
            if (!apply_impact(P, x_ev, t_ev, x_plus)) return;
            if (check_fall(P, x_plus)) {
                memcpy(x_out, x_plus, sizeof(double) * nx);
                *g_out = 0.0;
                return;
            }
            if (s < dt) {
                advance(P, x_plus, guard_at(P, x_plus), t_ev, tb, f, x_out, g_out);
                return;
            }
            memcpy(x_out, x_plus, sizeof(double) * nx);
            *g_out = guard_at(P, x_plus);
            return;
        }
    }
    check_fall(P, x_new);
    memcpy(x_out, x_new, sizeof(double) * nx);
    *g_out = g_new;
}

static void refresh(plant *P)
{
    P->r->state_terms(P->s.x, P->K, P->terms);
}

/* the index of the first non-finite Real output (its name into name[], its value into *value), or -1:
   the plant never reports fmi2OK with one (create and restore refuse, a step is discarded) */
static void plant_outputs(const void *self, double *y, int *yi);
static int bad_output(const plant *P, char *name, size_t len, double *value)
{
    static const char *const mid[] = {"H", "guard", "last_impact_time", "hip_x", "hip_y", "foot_x", "foot_y"};
    const int n = P->n;
    double y[4 * NMAX + 9];
    int yi[4];
    plant_outputs(P, y, yi);
    for (int i = 0; i < 4 * n + 9; i++) {
        if (isfinite(y[i])) continue;
        if (i < 3 * n) snprintf(name, len, "%s[%d]", i < n ? "q" : i < 2 * n ? "qdot" : "p", i % n + 1);
        else if (i < 3 * n + 7) snprintf(name, len, "%s", mid[i - 3 * n]);
        else if (i < 4 * n + 7) snprintf(name, len, "d_model[%d]", i - 3 * n - 6);
        else snprintf(name, len, "%s", i == 4 * n + 7 ? "impulse_n" : "impulse_t");
        *value = y[i];
        return i;
    }
    return -1;
}

static void plant_reset(void *self)
{
    plant *P = self;
    const int n = P->n;
    double M[NMAX * NMAX];
    memset(&P->s, 0, sizeof P->s);
    P->r->mass(P->q0, P->K, M);
    for (int i = 0; i < n; i++) {
        double acc = 0.0;
        for (int j = 0; j < n; j++) acc += M[i * n + j] * P->qdot0[j];
        P->s.x[i] = P->q0[i];
        P->s.x[n + i] = acc;
    }
    P->s.foot[0] = P->foot0[0];
    P->s.foot[1] = P->foot0[1];
    P->s.last_impact = P->t0;
    P->s.stance = P->stance0;
    check_fall(P, P->s.x);
    refresh(P);
}

/* ---- parameters ------------------------------------------------------------------------------ */
static void repr_d(double v, char *buf, size_t len)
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

static int expected_dims(const fob_dims *d, fob_msg *msg)
{
    const fob_robot *r = d->robot;
    if (!r) return fob_fail(msg, FOB_ERROR, "hybrid_plant: no robot model given");
    if (r->n > NMAX || r->n_points > FOB_ROBOT_MAX_POINTS)
        return fob_fail(msg, FOB_ERROR, "hybrid_plant: robot %s too large (n = %d)", r->name, r->n);
    int n = r->n, m = r->m;
    if (d->n_preal != r->n_phys + 7 + 2 * n || d->n_pint != 1 || d->n_pstr != 0 || d->n_ureal != m + n ||
        d->n_uint != 0 || d->n_yreal != 4 * n + 9 || d->n_yint != 4)
        return fob_fail(msg, FOB_ERROR,
                        "hybrid_plant (%s): dims preal %d pint %d pstr %d ureal %d uint %d yreal %d yint %d, "
                        "expected %d 1 0 %d 0 %d 4", r->name, d->n_preal, d->n_pint, d->n_pstr, d->n_ureal,
                        d->n_uint, d->n_yreal, d->n_yint, r->n_phys + 7 + 2 * n, m + n, 4 * n + 9);
    return FOB_OK;
}

/* the Python constructor's checks, in its order, into P (K built) */
static int read_params(plant *P, const double *preal, const int *pint, fob_msg *msg)
{
    const fob_robot *r = P->r;
    const int n = r->n, np = r->n_phys;
    char v[40];
    if (fob_robot_check(r, preal, msg)) return FOB_ERROR;
    const double *pp = preal + np;
    double kappa = pp[0], substep = pp[1], fh = pp[2], ahead = pp[3], t0 = pp[4];
    if (!isfinite(kappa)) { repr_d(kappa, v, sizeof v); return fob_fail(msg, FOB_ERROR, "kappa = %s is not finite", v); }
    if (!(isfinite(substep) && substep > 0.0)) {
        repr_d(substep, v, sizeof v);
        return fob_fail(msg, FOB_ERROR, "substep = %s must be > 0", v);
    }
    if (pint[0] != 1 && pint[0] != 2) return fob_fail(msg, FOB_ERROR, "stance_leg = %d is not 1 or 2", pint[0]);
    const double *q0 = pp + 7, *qd0 = pp + 7 + n;
    for (int k = 0; k < 2; k++) {
        const double *vec = k ? qd0 : q0;
        for (int i = 0; i < n; i++)
            if (!isfinite(vec[i])) {
                repr_d(vec[i], v, sizeof v);
                return fob_fail(msg, FOB_ERROR, "non-finite input: %s[%d] = %s", k ? "qdot0" : "q0", i + 1, v);
            }
    }
    if (!(isfinite(fh) && fh >= 0.0)) {
        repr_d(fh, v, sizeof v);
        return fob_fail(msg, FOB_ERROR, "fall_height = %s must be >= 0", v);
    }
    if (!isfinite(ahead)) {
        repr_d(ahead, v, sizeof v);
        return fob_fail(msg, FOB_ERROR, "min_swing_ahead = %s is not finite", v);
    }
    for (int i = 0; i < 2; i++)
        if (!isfinite(pp[5 + i])) {
            repr_d(pp[5 + i], v, sizeof v);
            return fob_fail(msg, FOB_ERROR, "non-finite input: foot0[%d] = %s", i + 1, v);
        }
    r->constants(preal, P->K);
    fob_robot_ground(r, preal, &P->gr);
    P->kappa = kappa;
    P->gs = 1.0 - kappa;
    P->substep = substep;
    P->fall_height = fh;
    P->min_ahead = ahead;
    P->t0 = t0;
    P->foot0[0] = pp[5];
    P->foot0[1] = pp[6];
    memcpy(P->q0, q0, sizeof(double) * n);
    memcpy(P->qdot0, qd0, sizeof(double) * n);
    P->stance0 = pint[0];
    return FOB_OK;
}

static void plant_destroy(void *self)
{
    plant *P = self;
    if (!P) return;
    free(P->K);
    free(P->preal);
    free(P);
}

static int plant_create(void **self, const fob_dims *dims, const double *preal, const int *pint,
                        const char *const *pstr, fob_msg *msg)
{
    (void)pstr;
    *self = NULL;
    if (expected_dims(dims, msg)) return FOB_ERROR;
    const fob_robot *r = dims->robot;
    plant *P = calloc(1, sizeof *P);
    if (!P) return fob_fail(msg, FOB_ERROR, "hybrid_plant: out of memory");
    P->r = r;
    P->n = r->n;
    P->m = r->m;
    P->n_preal = dims->n_preal;
    P->K = malloc(sizeof(double) * (size_t)r->n_K);
    P->preal = malloc(sizeof(double) * (size_t)dims->n_preal);
    if (!P->K || !P->preal) {
        plant_destroy(P);
        return fob_fail(msg, FOB_ERROR, "hybrid_plant: out of memory");
    }
    memcpy(P->preal, preal, sizeof(double) * (size_t)dims->n_preal);
    if (read_params(P, preal, pint, msg)) {
        plant_destroy(P);
        return FOB_ERROR;
    }
    int base = 2 * P->n + 1;
    P->i_hip = base + 2 * r->hip_point;
    P->i_swing = base + 2 * r->swing_point;
    plant_reset(P);
    char nm[24], v[40];
    double bad;
    if (bad_output(P, nm, sizeof nm, &bad) >= 0) {   /* e.g. a length of 1e300: M(q0) overflows */
        repr_d(bad, v, sizeof v);
        plant_destroy(P);
        return fob_fail(msg, FOB_ERROR, "hybrid_plant: the parameters give a non-finite initial output %s = %s",
                        nm, v);
    }
    *self = P;
    return FOB_OK;
}

static int plant_tune(void *self, const double *preal, const int *pint, fob_msg *msg)
{
    plant *P = self;
    for (int i = 0; i < P->n_preal; i++)
        if (memcmp(&preal[i], &P->preal[i], sizeof(double)) != 0)
            return fob_fail(msg, FOB_ERROR, "hybrid_plant: parameter %d (%s) is not tunable", i,
                            i < P->r->n_phys ? P->r->phys_names[i] : "plant parameter");
    if (pint[0] != P->stance0) return fob_fail(msg, FOB_ERROR, "hybrid_plant: stance_leg0 is not tunable");
    return FOB_OK;
}

static int plant_step(void *self, double t, double h, const double *ureal, const int *uint_, fob_msg *msg)
{
    plant *P = self;
    const fob_robot *r = P->r;
    const int n = P->n, m = P->m, nx = 2 * n;
    char v[40];
    (void)uint_;
    if (!isfinite(t)) { repr_d(t, v, sizeof v); return fob_fail(msg, FOB_DISCARD, "t = %s is not a finite number", v); }
    if (!(isfinite(h) && h > 0)) {
        repr_d(h, v, sizeof v);
        return fob_fail(msg, FOB_DISCARD, "h = %s must be a finite number > 0", v);
    }
    for (int k = 0; k < 2; k++) {
        const double *u = k ? ureal + m : ureal;
        int len = k ? n : m, bad;
        if (!fob_all_finite(u, len, &bad)) {
            char txt[FOB_MSG_LEN];
            int w = snprintf(txt, sizeof txt, "non-finite input: ");
            for (int i = bad, first = 1; i < len && w > 0 && (size_t)w < sizeof txt; i++)
                if (!isfinite(u[i])) {
                    repr_d(u[i], v, sizeof v);
                    w += snprintf(txt + w, sizeof txt - (size_t)w, "%s%s[%d] = %s", first ? "" : ", ",
                                  k ? "d_ext" : "tau", i + 1, v);
                    first = 0;
                }
            return fob_fail(msg, FOB_DISCARD, "%s", txt);
        }
    }
    if (P->s.fallen) return FOB_OK;
    /* the relative bound of the substep (the plant core's step checks the same): at most 1000 RK4
       substeps per communication step, so no h / substep pair can make one step run for ever */
    if (!(P->substep >= h / 1000.0)) {
        char sv[40], hv[40];
        repr_d(P->substep, sv, sizeof sv);
        repr_d(h / 1000.0, hv, sizeof hv);
        return fob_fail(msg, FOB_DISCARD, "substep = %s is below h / 1000 = %s s (at most 1000 RK4 substeps per "
                        "communication step: a larger substep or a shorter step)", sv, hv);
    }
    double ratio = h / P->substep - 1e-9;
    long long N = (long long)ceil(ratio);
    if (N < 1) N = 1;
    double f[NMAX], x[XMAX], xn[XMAX], g_old;
    for (int i = 0; i < n; i++) {                 /* B tau + d_ext, in the order of the sums */
        double acc = 0.0;
        for (int j = 0; j < m; j++) acc += r->B[i * m + j] * ureal[j];
        f[i] = acc + ureal[m + i];
    }
    plant_state saved = P->s;
    P->err = 0;
    P->msg = msg;
    memcpy(x, P->s.x, sizeof(double) * nx);
    g_old = guard_at(P, x);
    for (long long j = 0; j < N; j++) {
        double ta = t + h * (double)j / (double)N;
        double tb = t + h * (double)(j + 1) / (double)N;
        advance(P, x, g_old, ta, tb, f, xn, &g_old);
        if (P->err) {
            P->s = saved;
            refresh(P);
            return FOB_DISCARD;
        }
        memcpy(x, xn, sizeof(double) * nx);
        if (P->s.fallen) break;
    }
    if (!P->s.fallen) memcpy(P->s.x, x, sizeof(double) * nx);
    refresh(P);
    double bad;
    if (bad_output(P, v, sizeof v, &bad) >= 0) {   /* e.g. H = inf from a huge but finite state */
        char val[40];
        repr_d(bad, val, sizeof val);
        P->s = saved;
        refresh(P);
        return fob_fail(msg, FOB_DISCARD, "non-finite output: %s = %s", v, val);
    }
    if (P->s.fallen) return fob_fail(msg, FOB_OK, "%s", P->s.reason);   /* why, for the shell's fall log */
    return FOB_OK;
}

static void plant_outputs(const void *self, double *y, int *yi)
{
    const plant *P = self;
    const int n = P->n;
    const double *t = P->terms, *x = P->s.x;
    int k = 0;
    for (int i = 0; i < n; i++) y[k++] = x[i];
    for (int i = 0; i < n; i++) y[k++] = t[i];
    for (int i = 0; i < n; i++) y[k++] = x[n + i];
    double H = 0.0;                               /* 0.5 * sum(p_i qdot_i) + V, summed in order */
    for (int i = 0; i < n; i++) H += x[n + i] * t[i];
    y[k++] = 0.5 * H + t[2 * n];
    y[k++] = guard_of(P, t);
    y[k++] = P->s.last_impact;
    y[k++] = P->s.foot[0] + t[P->i_hip];
    y[k++] = P->s.foot[1] + t[P->i_hip + 1];
    y[k++] = P->s.foot[0];
    y[k++] = P->s.foot[1];
    for (int i = 0; i < n; i++) y[k++] = P->kappa != 0.0 ? P->kappa * t[n + i] : 0.0;
    y[k++] = P->s.impulse[1];
    y[k++] = P->s.impulse[0];
    yi[0] = (int)P->s.count;
    yi[1] = P->s.stance;
    yi[2] = P->s.fallen;
    yi[3] = P->s.friction_violation;
}

/* ---- state ----------------------------------------------------------------------------------- */
static void write_state(const plant *P, fob_writer *w)
{
    int n = P->n;
    fob_put(w, MAGIC, sizeof MAGIC);
    FOB_PUT(w, VERSION);
    FOB_PUT(w, n);
    fob_put(w, P->s.x, sizeof(double) * 2 * (size_t)n);
    FOB_PUT(w, P->s.foot);
    FOB_PUT(w, P->s.impulse);
    FOB_PUT(w, P->s.last_impact);
    FOB_PUT(w, P->s.count);
    FOB_PUT(w, P->s.stance);
    FOB_PUT(w, P->s.fallen);
    FOB_PUT(w, P->s.friction_violation);
    FOB_PUT(w, P->s.reason);
}

static size_t plant_state_size(const void *self)
{
    fob_writer w = {NULL, 0};
    write_state(self, &w);
    return w.n;
}

static void plant_save(const void *self, unsigned char *buf)
{
    fob_writer w = {buf, 0};
    write_state(self, &w);
}

static int plant_restore(void *self, const unsigned char *buf, size_t len, fob_msg *msg)
{
    plant *P = self;
    fob_reader rd = {buf, len, 0};
    char magic[sizeof MAGIC];
    int version = 0, n = 0;
    plant_state s;
    memset(&s, 0, sizeof s);
    fob_get(&rd, magic, sizeof magic);
    FOB_GET(&rd, version);
    FOB_GET(&rd, n);
    if (rd.bad || memcmp(magic, MAGIC, sizeof MAGIC) != 0 || version != VERSION || n != P->n)
        return fob_fail(msg, FOB_ERROR, "hybrid_plant: the state blob is not a %s plant state (version %d)",
                        P->r->name, VERSION);
    fob_get(&rd, s.x, sizeof(double) * 2 * (size_t)n);
    FOB_GET(&rd, s.foot);
    FOB_GET(&rd, s.impulse);
    FOB_GET(&rd, s.last_impact);
    FOB_GET(&rd, s.count);
    FOB_GET(&rd, s.stance);
    FOB_GET(&rd, s.fallen);
    FOB_GET(&rd, s.friction_violation);
    FOB_GET(&rd, s.reason);
    if (rd.bad || rd.left != 0)
        return fob_fail(msg, FOB_ERROR, "hybrid_plant: state blob of %zu bytes, expected %zu", len,
                        plant_state_size(P));
    if (s.stance != 1 && s.stance != 2)
        return fob_fail(msg, FOB_ERROR, "stance_leg = %d is not 1 or 2", s.stance);
    if ((s.fallen != 0 && s.fallen != 1) || (s.friction_violation != 0 && s.friction_violation != 1) || s.count < 0)
        return fob_fail(msg, FOB_ERROR, "hybrid_plant: malformed state blob (flags or impact count)");
    s.reason[REASON_LEN - 1] = '\0';
    plant_state old = P->s;
    P->s = s;
    refresh(P);
    char nm[24];
    double bad;
    if (bad_output(P, nm, sizeof nm, &bad) >= 0) {
        P->s = old;
        refresh(P);
        return fob_fail(msg, FOB_ERROR, "hybrid_plant: malformed state blob (non-finite output %s)", nm);
    }
    return FOB_OK;
}

/* ---- extra API (fob_hybrid_plant.h) ------------------------------------------------------------ */
double fob_hybrid_plant_hip_margin(const void *self, const double *x)
{
    const plant *P = self;
    double t[TMAX];
    P->r->state_terms(x, P->K, t);
    return hip_height(P, t) - P->fall_height;
}

const char *fob_hybrid_plant_fall_reason(const void *self)
{
    return ((const plant *)self)->s.reason;
}

const fob_kernel fob_kernel_hybrid_plant = {
    "plant", 0, plant_create, plant_destroy, plant_tune, plant_reset, plant_step, plant_outputs,
    plant_state_size, plant_save, plant_restore,
};

/* ---- Model Exchange (fob_me.h): the pythonfmu3 ME plant's semantics (fmi/fmi3/model.py) ---------
 *
 * x = (q, p) is s.x; set_states takes it without the fall check (outputs as pure functions of x,
 * a fallen plant keeps its state and ignores x), derivatives = rhs(x, B tau + d_ext, 1 - kappa)
 * (zero once fallen), indicators
 *
 *     impact_indicator = max(h(q), min_swing_ahead - ahead(q))     fall_indicator = hip_margin(x)
 *
 * and event_update does what update_discrete_states does: the fall check of x (latches fallen), then
 * the impact map iff the event is on the guard branch of impact_indicator (h >= min_swing_ahead -
 * ahead, indicator <= ME_EVENT_TOL) and is_impact(x) holds, then the fall check of x+. */
#define ME_EVENT_TOL 1e-9   /* fmi3.model.EVENT_TOLERANCE (m) */

static int me_n_states(const void *self)
{
    return 2 * ((const plant *)self)->n;
}

static void me_get_states(const void *self, double *x)
{
    const plant *P = self;
    memcpy(x, P->s.x, sizeof(double) * 2 * (size_t)P->n);
}

static void me_state_name(const plant *P, int i, char *buf, size_t len)
{
    snprintf(buf, len, "%s[%d]", i < P->n ? "q" : "p", (i < P->n ? i : i - P->n) + 1);
}

static int me_set_states(void *self, const double *x, fob_msg *msg)
{
    plant *P = self;
    const int nx = 2 * P->n;
    for (int i = 0; i < nx; i++)
        if (!isfinite(x[i])) {
            char nm[16], v[40];
            me_state_name(P, i, nm, sizeof nm);
            repr_d(x[i], v, sizeof v);
            return fob_fail(msg, FOB_ERROR, "non-finite continuous state: %s = %s (x[%d]; state not taken)", nm,
                            v, i + 1);
        }
    if (!P->s.fallen) {
        memcpy(P->s.x, x, sizeof(double) * (size_t)nx);
        refresh(P);
    }
    return FOB_OK;
}

static void me_nominals(const void *self, double *nom)
{
    const plant *P = self;
    for (int i = 0; i < 2 * P->n; i++) nom[i] = 1.0;   /* as the pythonfmu3 ME plant */
}

static int me_derivatives(const void *self, const double *ureal, double *dx, fob_msg *msg)
{
    const plant *P = self;
    const fob_robot *r = P->r;
    const int n = P->n, m = P->m, nx = 2 * n;
    double f[NMAX];
    char v[40];
    for (int i = 0; i < m + n; i++)
        if (!isfinite(ureal[i])) {
            repr_d(ureal[i], v, sizeof v);
            return fob_fail(msg, FOB_DISCARD, "non-finite input: %s[%d] = %s", i < m ? "tau" : "d_ext",
                            (i < m ? i : i - m) + 1, v);
        }
    if (P->s.fallen) {
        for (int i = 0; i < nx; i++) dx[i] = 0.0;
        return FOB_OK;
    }
    for (int i = 0; i < n; i++) {                 /* B tau + d_ext, in the order of the sums */
        double acc = 0.0;
        for (int j = 0; j < m; j++) acc += r->B[i * m + j] * ureal[j];
        f[i] = acc + ureal[m + i];
    }
    r->rhs(P->s.x, f, P->K, P->gs, dx);
    for (int i = 0; i < nx; i++)
        if (!isfinite(dx[i])) {
            char nm[16];
            me_state_name(P, i, nm, sizeof nm);
            repr_d(dx[i], v, sizeof v);
            return fob_fail(msg, FOB_DISCARD, "non-finite derivative: der(%s) = %s", nm, v);
        }
    return FOB_OK;
}

static void me_indicators(const void *self, double *z)
{
    const plant *P = self;
    double h, ahead;
    fob_robot_contact(P->r, P->K, &P->gr, P->s.x, &h, &ahead);
    double c = P->min_ahead - ahead;
    z[0] = h >= c ? h : c;                         /* Python's max(h, c): the first when equal */
    z[1] = fob_hybrid_plant_hip_margin(P, P->s.x);
}

static void me_completed(void *self, int *enter_event)
{
    plant *P = self;
    *enter_event = 0;
    if (P->s.fallen) return;
    plant_state saved = P->s;                      /* the fall test only asks: nothing latched */
    if (check_fall(P, P->s.x)) *enter_event = 1;
    P->s = saved;
}

static int me_event_update(void *self, double t, int *x_changed, int *terminate, fob_msg *msg)
{
    plant *P = self;
    const int nx = 2 * P->n;
    *x_changed = 0;
    *terminate = 0;
    plant_state saved = P->s;
    if (!check_fall(P, P->s.x)) {
        double h, ahead;
        fob_robot_contact(P->r, P->K, &P->gr, P->s.x, &h, &ahead);
        double c = P->min_ahead - ahead;
        int on_guard = h >= c && (h >= c ? h : c) <= ME_EVENT_TOL;
        if (on_guard && is_impact(P, P->s.x)) {
            double x_plus[XMAX];
            P->err = 0;
            P->msg = msg;
            if (!apply_impact(P, P->s.x, t, x_plus)) {
                P->s = saved;
                refresh(P);
                return FOB_ERROR;
            }
            if (!check_fall(P, x_plus)) memcpy(P->s.x, x_plus, sizeof(double) * (size_t)nx);
            *x_changed = 1;
        }
    }
    refresh(P);
    if (P->s.fallen) {
        *terminate = 1;
        fob_fail(msg, FOB_OK, "the robot has fallen: %s", P->s.reason);
    }
    return FOB_OK;
}

const fob_me_kernel fob_me_kernel_hybrid_plant = {
    "plant", 2, me_n_states, me_get_states, me_set_states, me_nominals, me_derivatives, me_indicators,
    me_completed, me_event_update,
};
