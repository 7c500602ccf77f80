/* fob-deps: kernels/fractional.c generated/{robot}.c */
/* fsmc.c -- the fractional sliding-mode inner loop (control/fsmc.py, docs/equations.md §3, §3a, §8),
 * the C twin of Fsmc.step on the nominal robot of the FMU (dims->robot, default parameters):
 *
 *   q̇ = M⁻¹p, q̇_r* = q̇ with the controlled entries replaced by q̇_r, p_r = M q̇_r*, e_v = S (p - p_r)
 *   f   = K_s1 sig(e_v)^ζ + K_s2 sign(e_v)          (boundary layer Φ: control.sig_layer/sign_layer)
 *   s   = D^-(1-σ)[e_v - e_v(t0)] + ∫ f dt
 *   B_a τ = S∇_qH - D_RL^(1-σ) f + S ṗ_r - K_s3 s - K_s4 sig(s)^μ - d̂ (use_estimate)
 *
 * with the same discretisation, stamps (segment_r: hold; segment_e: memory policy applied to a
 * pre-impact d̂), prediction over `horizon` samples (RK4 of the nominal model under the issued
 * torques), memory policies at impacts and, with an uncontrolled coordinate (RABBIT's torso), the
 * implicit torso acceleration solved by Sherman-Morrison on the constant B_a⁻¹.
 *
 * Same numbers as the Python core: the Python hot path runs on lists of floats (sum(map(mul, ..))
 * = a left-to-right sum from 0), and that is the order here. math.gamma is CPython's own Lanczos
 * routine (not libm's tgamma), ported below for Γ(1+σ). np.dot(s, s) of OpenBLAS on 2 or 4
 * elements is the sequential sum (checked bit for bit on random data).
 *
 * Parameters (FMU ParamSpec order, fmus/FsmcTwoLink.py, FsmcRabbit.py):
 *   preal: sigma, beta, zeta, mu, Ks1, Ks2, Ks3, Ks4, Phi           (gains: scalars, K·I)
 *   pint:  use_estimate, memory_policy (0 keep, 1 relabel, 2 reset), method (0 soe, 1 full),
 *          horizon, estimate_policy
 * Inputs:  ureal q (n), p (n), qdot_r (m), d_hat (m); uint impact_count, segment_r, segment_e
 * Outputs: yreal tau (m), s (m), e_v (m), V_s
 * Tunable: Ks1..Ks4, use_estimate.
 *
 * Scope (checked at create, FOB_ERROR otherwise): S a selection matrix and at most one uncontrolled
 * coordinate (both robots). Where the Python falls back to np.linalg.solve (Sherman-Morrison
 * denominator |1 - bᵀB_a⁻¹a| <= 1e-9, never reached on the paper cases) this kernel solves by its
 * own LU with partial pivoting: same algorithm as LAPACK's, rounding order not guaranteed equal.
 *
 * Discard safety: the inputs are checked first; the fractional operators are prepared
 * (fob_frac_prepare), every output is checked finite, and only then is anything committed (an
 * impact crossing's change of the operators, which must come before the prepare, is undone from a
 * saved copy on a Discard).
 */
#include "fob_kernel.h"
#include "fob_fractional.h"
#include "fob_robot.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define MAXN FOB_ROBOT_MAX_N
#define MAXH 50                        /* horizon <= 50 samples (FsmcParams) */
#define N_PREAL 9
#define N_PINT 5
#define BLOB_MAGIC 0x434d5346u         /* "FSMC" */
#define BLOB_VERSION 1u

enum { KEEP = 0, RELABEL = 1, RESET = 2 };

/* the shortest of %.15g, %.16g, %.17g that reads back as x (Python's repr for messages) */
static const char *num(double x, char *buf, size_t len)
{
    int prec;
    for (prec = 15; prec < 17; prec++) {
        snprintf(buf, len, "%.*g", prec, x);
        if (strtod(buf, NULL) == x) return buf;
    }
    snprintf(buf, len, "%.17g", x);
    return buf;
}
#define G(x) num((x), (char[32]){0}, 32)   /* a fresh buffer per use (C99 compound literal) */

/* ------------------------------------------------------------------ CPython's math.gamma */
/* Lanczos approximation as in CPython's Modules/mathmodule.c (m_tgamma), for the arguments used
   here: 1 < x < 2 (Γ(1+σ), σ in (0, 1)); bit for bit math.gamma (checked on 2000 values). */
#define LANCZOS_N 13
static const double lanczos_g = 6.024680040776729583740234375;
static const double lanczos_g_minus_half = 5.524680040776729583740234375;
static const double lanczos_num[LANCZOS_N] = {
    23531376880.410759688572007674451636754734846804940,
    42919803642.649098768957899047001988850926355848959,
    35711959237.355668049440185451547166705960488635843,
    17921034426.037209699919755754458931112671403265390,
    6039542586.3520280050642916443072979210699388420708,
    1439720407.3117216736632230727949123939715485786772,
    248874557.86205415651146038641322942321632125127801,
    31426415.585400194380614231628318205362874684987640,
    2876370.6289353724412254090516208496135991145378768,
    186056.26539522349504029498971604569928220784236328,
    8071.6720023658162106380029022722506138218516325024,
    210.82427775157934587250973392071336271166969580291,
    2.5066282746310002701649081771338373386264310793408};
static const double lanczos_den[LANCZOS_N] = {
    0.0, 39916800.0, 120543840.0, 150917976.0, 105258076.0, 45995730.0,
    13339535.0, 2637558.0, 357423.0, 32670.0, 1925.0, 66.0, 1.0};

static double lanczos_sum(double x)
{
    double num = 0.0, den = 0.0;
    int i;
    if (x < 5.0) {
        for (i = LANCZOS_N; --i >= 0;) {
            num = num * x + lanczos_num[i];
            den = den * x + lanczos_den[i];
        }
    } else {
        for (i = 0; i < LANCZOS_N; i++) {
            num = num / x + lanczos_num[i];
            den = den / x + lanczos_den[i];
        }
    }
    return num / den;
}

/* Γ(x) for positive non-integer x in (1e-20, 140) (m_tgamma's branch for those) */
static double py_gamma(double x)
{
    double y = x + lanczos_g_minus_half, z, r;
    if (x > lanczos_g_minus_half) {
        double q = y - x;
        z = q - lanczos_g_minus_half;
    } else {
        double q = y - lanczos_g_minus_half;
        z = q - x;
    }
    z = z * lanczos_g / y;
    r = lanczos_sum(x) / exp(y);
    r += z * r;
    r *= pow(y, x - 0.5);
    return r;
}

/* ------------------------------------------------------------------ the instance */
typedef struct fsmc {
    const fob_robot *robot;
    double *K;                         /* the robot's constants (n_K) */
    int n, m, nu;                      /* coordinates, channels, uncontrolled coordinates (0 or 1) */
    int all_controlled, identity_order, S_identity;
    int ctrl[MAXN], inv_ctrl[MAXN], u0;
    int S_pick[MAXN];                  /* S v = v[S_pick] */
    int B_pick[MAXN], has_B_pick;      /* wᵀB = w[B_pick] when B picks coordinates */
    int perm[MAXN];                    /* channel_perm */
    double B[MAXN * MAXN];             /* (n, m) */
    double SB[MAXN * MAXN];            /* B_a = S B (m, m) */
    double Ba_inv[MAXN * MAXN];        /* (m, m) */
    int Ba_inv_identity;
    double unit_u[MAXN], zero_n[MAXN]; /* the v of nominal_terms: e_u (RABBIT) or zeros */

    /* parameters */
    double sigma, beta, zeta, mu, Ks[4], Phi, gamma1s;
    int use_estimate, policy, method, horizon, estimate_policy;

    fob_frac *I, *D, *J;               /* D^-(1-σ)[e_v - e_v0], D^(1-σ) f (Caputo), ∫ f dt */

    /* memory (the Python attributes; has_* = not None) */
    int has_ev0, has_f0, has_tseg, has_pr_prev, has_qdu, has_count, has_hprev;
    double ev0[MAXN], f0[MAXN], t_seg, pr_prev[MAXN], qdu_prev[MAXN], h_prev;
    int count;
    int n_issued;                      /* the last `horizon` torques issued, oldest first */
    double issued[MAXH * MAXN];

    /* outputs */
    double tau[MAXN], s[MAXN], e_v[MAXN], V_s;

    /* undo copy of the operators across an impact crossing (grown when needed, rare) */
    unsigned char *undo;
    size_t undo_cap;
} fsmc;

/* ------------------------------------------------------------------ parameters */
static int check_params(const double *pr, const int *pi, fob_msg *msg)
{
    static const char *const open_unit[] = {"sigma", NULL, "zeta", "mu"};
    static const char *const gains[] = {"Ks1", "Ks2", "Ks3", "Ks4"};
    int i;
    for (i = 0; i < 4; i++) {
        if (!open_unit[i]) continue;
        if (!(isfinite(pr[i]) && pr[i] > 0.0 && pr[i] < 1.0))
            return fob_fail(msg, FOB_ERROR, "%s = %s is outside (0, 1)", open_unit[i], G(pr[i]));
    }
    if (!(isfinite(pr[1]) && pr[1] > 0.0))
        return fob_fail(msg, FOB_ERROR, "beta = %s must be > 0", G(pr[1]));
    for (i = 0; i < 4; i++) {
        double k = pr[4 + i];
        if (!isfinite(k)) return fob_fail(msg, FOB_ERROR, "%s = %s is not finite", gains[i], G(k));
        if (!(k > 0.0)) return fob_fail(msg, FOB_ERROR, "%s = %s is not positive definite", gains[i], G(k));
    }
    if (!(isfinite(pr[8]) && pr[8] >= 0.0))
        return fob_fail(msg, FOB_ERROR, "Phi = %s must be a finite number >= 0", G(pr[8]));
    if (pi[0] != 0 && pi[0] != 1)
        return fob_fail(msg, FOB_ERROR, "use_estimate = %d is not a boolean", pi[0]);
    if (pi[1] < 0 || pi[1] > 2)
        return fob_fail(msg, FOB_ERROR, "memory_policy = %d is not a valid code (0 = keep, 1 = relabel, 2 = reset)", pi[1]);
    if (pi[2] < 0 || pi[2] > 1)
        return fob_fail(msg, FOB_ERROR, "method = %d is not a valid code (0 = soe, 1 = full)", pi[2]);
    if (pi[3] < 0 || pi[3] > MAXH)
        return fob_fail(msg, FOB_ERROR, "horizon = %d must be an integer in [0, 50] (samples)", pi[3]);
    if (pi[4] != 0 && pi[4] != 1)
        return fob_fail(msg, FOB_ERROR, "estimate_policy = %d is not a boolean", pi[4]);
    return FOB_OK;
}

/* the inverse of the small matrix A (m, m) by Gauss-Jordan with partial pivoting; 0 if singular */
static int invert(const double *A, int m, double *out)
{
    double a[MAXN * MAXN];
    int i, j, k;
    memcpy(a, A, sizeof(double) * (size_t)(m * m));
    for (i = 0; i < m; i++)
        for (j = 0; j < m; j++) out[i * m + j] = i == j ? 1.0 : 0.0;
    for (k = 0; k < m; k++) {
        int piv = k;
        for (i = k + 1; i < m; i++)
            if (fabs(a[i * m + k]) > fabs(a[piv * m + k])) piv = i;
        if (a[piv * m + k] == 0.0) return 0;
        if (piv != k)
            for (j = 0; j < m; j++) {
                double t = a[k * m + j]; a[k * m + j] = a[piv * m + j]; a[piv * m + j] = t;
                t = out[k * m + j]; out[k * m + j] = out[piv * m + j]; out[piv * m + j] = t;
            }
        {
            double d = a[k * m + k];
            for (j = 0; j < m; j++) { a[k * m + j] /= d; out[k * m + j] /= d; }
        }
        for (i = 0; i < m; i++) {
            double f;
            if (i == k || a[i * m + k] == 0.0) continue;
            f = a[i * m + k];
            for (j = 0; j < m; j++) { a[i * m + j] -= f * a[k * m + j]; out[i * m + j] -= f * out[k * m + j]; }
        }
    }
    return 1;
}

/* index of the single 1.0 of a row with zeros elsewhere (stride st), else -1 */
static int pick_of(const double *v, int len, int st)
{
    int i, at = -1;
    for (i = 0; i < len; i++) {
        double x = v[i * st];
        if (x == 1.0 && at < 0) at = i;
        else if (x != 0.0) return -1;
    }
    return at;
}

static void set_params(fsmc *c, const double *pr, const int *pi)
{
    c->sigma = pr[0];
    c->beta = pr[1];
    c->zeta = pr[2];
    c->mu = pr[3];
    c->Ks[0] = pr[4];
    c->Ks[1] = pr[5];
    c->Ks[2] = pr[6];
    c->Ks[3] = pr[7];
    c->Phi = pr[8];
    c->use_estimate = pi[0];
    c->policy = pi[1];
    c->method = pi[2];
    c->horizon = pi[3];
    c->estimate_policy = pi[4];
    c->gamma1s = py_gamma(1.0 + c->sigma);
}

static void fsmc_reset(void *self)
{
    fsmc *c = self;
    fob_frac_reset(c->I);
    fob_frac_reset(c->D);
    fob_frac_reset(c->J);
    c->has_ev0 = c->has_f0 = c->has_tseg = c->has_pr_prev = c->has_qdu = c->has_count = c->has_hprev = 0;
    c->t_seg = c->h_prev = 0.0;
    c->count = 0;
    c->n_issued = 0;
    memset(c->ev0, 0, sizeof c->ev0);
    memset(c->f0, 0, sizeof c->f0);
    memset(c->pr_prev, 0, sizeof c->pr_prev);
    memset(c->qdu_prev, 0, sizeof c->qdu_prev);
    memset(c->issued, 0, sizeof c->issued);
    memset(c->tau, 0, sizeof c->tau);
    memset(c->s, 0, sizeof c->s);
    memset(c->e_v, 0, sizeof c->e_v);
    c->V_s = 0.0;
}

static void fsmc_destroy(void *self)
{
    fsmc *c = self;
    if (!c) return;
    fob_frac_destroy(c->I);
    fob_frac_destroy(c->D);
    fob_frac_destroy(c->J);
    free(c->K);
    free(c->undo);
    free(c);
}

static int fsmc_create(void **self, const fob_dims *dims, const double *preal, const int *pint,
                       const char *const *pstr, fob_msg *msg)
{
    const fob_robot *r = dims ? dims->robot : NULL;
    fsmc *c;
    int i, j, n, m, rc;
    (void)pstr;
    *self = NULL;
    if (!r) return fob_fail(msg, FOB_ERROR, "fsmc: no robot model bound (dims->robot is NULL)");
    n = r->n;
    m = r->m;
    if (n < 1 || n > MAXN || m < 1 || m > n)
        return fob_fail(msg, FOB_ERROR, "fsmc: robot %s has n = %d, m = %d (supported: 1 <= m <= n <= %d)", r->name, n, m, MAXN);
    if (dims->n_preal != N_PREAL || dims->n_pint != N_PINT || dims->n_pstr != 0)
        return fob_fail(msg, FOB_ERROR, "fsmc: %d Real / %d Integer / %d String parameters given, expected %d / %d / 0",
                        dims->n_preal, dims->n_pint, dims->n_pstr, N_PREAL, N_PINT);
    if (dims->n_ureal != 2 * n + 2 * m || dims->n_uint != 3 || dims->n_yreal != 3 * m + 1 || dims->n_yint != 0)
        return fob_fail(msg, FOB_ERROR, "fsmc: port counts (inputs %d Real + %d Integer, outputs %d Real + %d Integer) "
                        "do not fit robot %s (expected %d + 3, %d + 0)", dims->n_ureal, dims->n_uint, dims->n_yreal,
                        dims->n_yint, r->name, 2 * n + 2 * m, 3 * m + 1);
    if ((rc = check_params(preal, pint, msg)) != FOB_OK) return rc;
    if (r->n_uncontrolled > 1)
        return fob_fail(msg, FOB_ERROR, "fsmc: robot %s has %d uncontrolled coordinates; this kernel solves one "
                        "(the rank-one form of control/fsmc.py)", r->name, r->n_uncontrolled);
    c = calloc(1, sizeof *c);
    if (!c) return fob_fail(msg, FOB_ERROR, "fsmc: out of memory");
    c->robot = r;
    c->n = n;
    c->m = m;
    c->nu = r->n_uncontrolled;
    c->K = malloc(sizeof(double) * (size_t)r->n_K);
    if (!c->K) { fsmc_destroy(c); return fob_fail(msg, FOB_ERROR, "fsmc: out of memory"); }
    r->constants(r->phys_defaults, c->K);
    memcpy(c->B, r->B, sizeof(double) * (size_t)(n * m));
    for (i = 0; i < m; i++) {
        c->ctrl[i] = r->controlled[i];
        c->perm[i] = r->channel_perm[i];
    }
    c->all_controlled = r->n_controlled == n;
    for (i = 0; i < m; i++) c->inv_ctrl[i] = i;   /* argsort(controlled) */
    for (i = 1; i < m; i++)
        for (j = i; j > 0 && c->ctrl[c->inv_ctrl[j]] < c->ctrl[c->inv_ctrl[j - 1]]; j--) {
            int t = c->inv_ctrl[j]; c->inv_ctrl[j] = c->inv_ctrl[j - 1]; c->inv_ctrl[j - 1] = t;
        }
    c->identity_order = 1;
    for (i = 0; i < m; i++) if (c->inv_ctrl[i] != i) c->identity_order = 0;
    c->u0 = c->nu ? r->uncontrolled[0] : -1;
    c->S_identity = m == n;
    for (i = 0; i < m; i++) {
        c->S_pick[i] = pick_of(r->S + i * n, n, 1);
        if (c->S_pick[i] < 0) { fsmc_destroy(c); return fob_fail(msg, FOB_ERROR, "fsmc: S of robot %s is not a selection", r->name); }
        if (c->S_pick[i] != i) c->S_identity = 0;
    }
    c->has_B_pick = 1;
    for (j = 0; j < m; j++) {
        c->B_pick[j] = pick_of(r->B + j, n, m);
        if (c->B_pick[j] < 0) c->has_B_pick = 0;
    }
    for (i = 0; i < m; i++)        /* S B: rows of B picked */
        for (j = 0; j < m; j++) c->SB[i * m + j] = c->B[c->S_pick[i] * m + j];
    if (!invert(c->SB, m, c->Ba_inv)) { fsmc_destroy(c); return fob_fail(msg, FOB_ERROR, "fsmc: B_a = S B of robot %s is singular", r->name); }
    c->Ba_inv_identity = 1;
    for (i = 0; i < m; i++)
        for (j = 0; j < m; j++) if (c->Ba_inv[i * m + j] != (i == j ? 1.0 : 0.0)) c->Ba_inv_identity = 0;
    for (i = 0; i < n; i++) c->unit_u[i] = (c->nu && i == c->u0) ? 1.0 : 0.0;
    set_params(c, preal, pint);
    if ((rc = fob_frac_create(&c->I, FOB_FRAC_RL, 1.0 - c->sigma, m, c->method, 0, "sigma", msg)) != FOB_OK ||
        (rc = fob_frac_create(&c->D, FOB_FRAC_CAPUTO, 1.0 - c->sigma, m, c->method, 0, "sigma", msg)) != FOB_OK ||
        (rc = fob_frac_create(&c->J, FOB_FRAC_RL, 1.0, m, c->method, 0, "alpha", msg)) != FOB_OK) {
        fsmc_destroy(c);
        return rc;
    }
    fsmc_reset(c);
    *self = c;
    return FOB_OK;
}

static int fsmc_tune(void *self, const double *preal, const int *pint, fob_msg *msg)
{
    static const char *const rname[] = {"sigma", "beta", "zeta", "mu", "Ks1", "Ks2", "Ks3", "Ks4", "Phi"};
    static const char *const iname[] = {"use_estimate", "memory_policy", "method", "horizon", "estimate_policy"};
    fsmc *c = self;
    double cur_r[N_PREAL] = {c->sigma, c->beta, c->zeta, c->mu, c->Ks[0], c->Ks[1], c->Ks[2], c->Ks[3], c->Phi};
    int cur_i[N_PINT] = {c->use_estimate, c->policy, c->method, c->horizon, c->estimate_policy};
    int i, rc;
    if ((rc = check_params(preal, pint, msg)) != FOB_OK) return rc;
    for (i = 0; i < N_PREAL; i++)
        if ((i < 4 || i > 7) && memcmp(&preal[i], &cur_r[i], sizeof(double)) != 0)
            return fob_fail(msg, FOB_ERROR, "%s is not tunable (%s -> %s)", rname[i], G(cur_r[i]), G(preal[i]));
    for (i = 1; i < N_PINT; i++)
        if (pint[i] != cur_i[i])
            return fob_fail(msg, FOB_ERROR, "%s is not tunable (%d -> %d)", iname[i], cur_i[i], pint[i]);
    for (i = 0; i < 4; i++) c->Ks[i] = preal[4 + i];
    c->use_estimate = pint[0];
    return FOB_OK;
}

/* ------------------------------------------------------------------ pieces of the step */
/* sum(map(mul, a, b)) of Python on lists: 0 + a0 b0 + a1 b1 + ... left to right */
static double dotl(const double *a, const double *b, int k)
{
    double acc = 0.0;
    int i;
    for (i = 0; i < k; i++) acc += a[i] * b[i];
    return acc;
}

/* f = K_s1 sig(e_v)^ζ + K_s2 sign(e_v) with the boundary layer Φ (Fsmc._switching, diagonal gains) */
static void switching(const fsmc *c, const double *e_v, double *f)
{
    double zeta = c->zeta, phi = c->Phi, k1 = c->Ks[0], k2 = c->Ks[1];
    double wz = phi > 0.0 ? pow(phi, zeta - 1.0) : 0.0;
    int i;
    for (i = 0; i < c->m; i++) {
        double x = e_v[i], ax = fabs(x), a, b;
        if (phi <= 0.0) {
            a = x != 0.0 ? copysign(pow(ax, zeta), x) : 0.0;
            b = x > 0.0 ? 1.0 : (x < 0.0 ? -1.0 : 0.0);
        } else {
            double y = x / phi;
            a = ax >= phi ? copysign(pow(ax, zeta), x) : x * wz;
            b = y > 1.0 ? 1.0 : (y < -1.0 ? -1.0 : y);     /* min(max(x/Φ, -1), 1) */
            if (y != y) b = y;
        }
        f[i] = k1 * a + k2 * b;
    }
}

/* (q, p) at t + horizon h: RK4 of the nominal model under the issued, not yet applied torques
   (Fsmc._predict; the queue starts with zeros while fewer than `horizon` were issued) */
static void predict(const fsmc *c, const double *q, const double *p, double h, double *qo, double *po)
{
    const fob_robot *r = c->robot;
    int n = c->n, m = c->m, nn = 2 * n, k, i, j;
    double x[2 * MAXN], xt[2 * MAXN], k1[2 * MAXN], k2[2 * MAXN], k3[2 * MAXN], k4[2 * MAXN], f[MAXN];
    double hh = 0.5 * h, h6 = h / 6.0;
    memcpy(x, q, sizeof(double) * (size_t)n);
    memcpy(x + n, p, sizeof(double) * (size_t)n);
    for (k = 0; k < c->horizon; k++) {
        int z = c->horizon - c->n_issued;
        const double *tau = k < z ? NULL : c->issued + (size_t)(k - z) * (size_t)m;
        for (i = 0; i < n; i++) {      /* f = B tau (numpy: a row times tau; exact for 0/±1 B) */
            double acc = 0.0;
            for (j = 0; j < m; j++) acc += c->B[i * m + j] * (tau ? tau[j] : 0.0);
            f[i] = acc;
        }
        r->rhs(x, f, c->K, 1.0, k1);
        for (i = 0; i < nn; i++) xt[i] = x[i] + hh * k1[i];
        r->rhs(xt, f, c->K, 1.0, k2);
        for (i = 0; i < nn; i++) xt[i] = x[i] + hh * k2[i];
        r->rhs(xt, f, c->K, 1.0, k3);
        for (i = 0; i < nn; i++) xt[i] = x[i] + h * k3[i];
        r->rhs(xt, f, c->K, 1.0, k4);
        for (i = 0; i < nn; i++) x[i] = x[i] + h6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
    memcpy(qo, x, sizeof(double) * (size_t)n);
    memcpy(po, x + n, sizeof(double) * (size_t)n);
}

/* np.linalg.solve(A, y) for the (near-)singular Sherman-Morrison case: LU with partial pivoting
   (LAPACK's dgesv algorithm; the rounding order of its blocked code may differ) */
static int lu_solve(double *A, int m, double *y)
{
    int i, j, k;
    for (k = 0; k < m; k++) {
        int piv = k;
        for (i = k + 1; i < m; i++) if (fabs(A[i * m + k]) > fabs(A[piv * m + k])) piv = i;
        if (A[piv * m + k] == 0.0) return 0;
        if (piv != k) {
            for (j = 0; j < m; j++) { double t = A[k * m + j]; A[k * m + j] = A[piv * m + j]; A[piv * m + j] = t; }
            { double t = y[k]; y[k] = y[piv]; y[piv] = t; }
        }
        for (i = k + 1; i < m; i++) {
            double l = A[i * m + k] / A[k * m + k];
            for (j = k + 1; j < m; j++) A[i * m + j] -= l * A[k * m + j];
            y[i] -= l * y[k];
        }
    }
    for (i = m - 1; i >= 0; i--) {
        double acc = y[i];
        for (j = i + 1; j < m; j++) acc -= A[i * m + j] * y[j];
        y[i] = acc / A[i * m + i];
    }
    return 1;
}

/* tau = (B_a - a bᵀ)⁻¹ (rhs - a c) (Fsmc._rank_one_solve) */
static void rank_one_solve(const fsmc *c, const double *a, const double *b, const double *rhs, double cc, double *tau)
{
    int m = c->m, i;
    double y[MAXN], z[MAXN] = {0.0}, v[MAXN] = {0.0}, den;
    for (i = 0; i < m; i++) y[i] = rhs[i] - a[i] * cc;
    if (c->Ba_inv_identity) {
        memcpy(z, y, sizeof(double) * (size_t)m);
        memcpy(v, a, sizeof(double) * (size_t)m);
    } else {
        for (i = 0; i < m; i++) {
            z[i] = dotl(c->Ba_inv + i * m, y, m);
            v[i] = dotl(c->Ba_inv + i * m, a, m);
        }
    }
    den = 1.0 - dotl(b, v, m);
    if (fabs(den) > 1e-9) {
        double k = dotl(b, z, m) / den;
        for (i = 0; i < m; i++) tau[i] = z[i] + v[i] * k;
    } else {
        double A[MAXN * MAXN];
        int j;
        for (i = 0; i < m; i++)
            for (j = 0; j < m; j++) A[i * m + j] = c->SB[i * m + j] - a[i] * b[j];
        memcpy(tau, y, sizeof(double) * (size_t)m);
        if (!lu_solve(A, m, tau))
            for (i = 0; i < m; i++) tau[i] = NAN;   /* singular: reported as a non-finite output */
    }
}

static void issue(fsmc *c, const double *tau)
{
    int m = c->m;
    if (!c->horizon) return;
    if (c->n_issued == c->horizon) {
        memmove(c->issued, c->issued + m, sizeof(double) * (size_t)((c->horizon - 1) * m));
        c->n_issued--;
    }
    memcpy(c->issued + (size_t)c->n_issued * (size_t)m, tau, sizeof(double) * (size_t)m);
    c->n_issued++;
}

static size_t ops_size(const fsmc *c)
{
    return fob_frac_state_size(c->I) + fob_frac_state_size(c->D) + fob_frac_state_size(c->J);
}

static void ops_save(const fsmc *c, unsigned char *buf)
{
    fob_writer w = {buf, 0};
    fob_frac_save(c->I, &w);
    fob_frac_save(c->D, &w);
    fob_frac_save(c->J, &w);
}

static void ops_restore(fsmc *c, size_t len)
{
    fob_reader rd = {c->undo, len, 0};
    fob_msg ignored;
    fob_frac_restore(c->I, &rd, &ignored);
    fob_frac_restore(c->D, &rd, &ignored);
    fob_frac_restore(c->J, &rd, &ignored);
}

static const char *const OUT_NAMES[] = {"tau", "s", "e_v"};

/* "q[2] = 1e+300": the input element of largest magnitude (the likely cause of a non-finite result) */
static void largest_input(const double *u, int n, int m, char *out, size_t len)
{
    static const char *const names[] = {"q", "p", "qdot_r", "d_hat"};
    const int off[] = {0, n, 2 * n, 2 * n + m}, cnt[] = {n, n, m, m};
    int k, i, bk = 0, bi = 0;
    for (k = 0; k < 4; k++)
        for (i = 0; i < cnt[k]; i++)
            if (fabs(u[off[k] + i]) > fabs(u[off[bk] + bi])) { bk = k; bi = i; }
    snprintf(out, len, "%s[%d] = %s", names[bk], bi + 1, G(u[off[bk] + bi]));
}

/* ------------------------------------------------------------------ step */
static int fsmc_step(void *self, double t, double h, const double *u, const int *ui, fob_msg *msg)
{
    fsmc *c = self;
    const fob_robot *r = c->robot;
    int n = c->n, m = c->m, i, bad, ic, seg_r, seg_e, crossed, differenced, rc;
    const double *q_in = u, *p_in = u + n, *qdot_r = u + 2 * n, *dh_in = u + 2 * n + m;
    double q[MAXN], p[MAXN], d_hat[MAXN];
    double qd[MAXN], grad[MAXN], rows[MAXN * MAXN], mdq[MAXN], w[MAXN];
    double qstar[MAXN], p_r[MAXN], p_r_held[MAXN], qdot_u = 0.0, dp[MAXN], e_v[MAXN], S_grad[MAXN];
    double ev0[MAXN], f0[MAXN], f[MAXN], xs[MAXN], I_e[MAXN], Jv[MAXN], Dv[MAXN], s[MAXN], Df[MAXN];
    double Spdot_r[MAXN], sig_s[MAXN], rhs[MAXN], tau[MAXN], V_s, t_seg, ta, c0, hs;
    int has_ev0, has_f0, has_pr_prev, has_qdu, has_hprev;
    double h_prev;
    size_t undo_len = 0;
    static const char *const in_names[] = {"q", "p", "qdot_r", "d_hat"};
    const int in_off[] = {0, n, 2 * n, 2 * n + m}, in_len[] = {n, n, m, m};

    if (!isfinite(t)) return fob_fail(msg, FOB_DISCARD, "t = %s is not a finite number", G(t));
    if (!(isfinite(h) && h > 0.0)) return fob_fail(msg, FOB_DISCARD, "h = %s must be a finite number > 0", G(h));
    for (i = 0; i < 4; i++)
        if (!fob_all_finite(u + in_off[i], in_len[i], &bad))
            return fob_fail(msg, FOB_DISCARD, "non-finite input: %s[%d] = %s", in_names[i], bad + 1, G(u[in_off[i] + bad]));
    ic = ui[0];
    seg_r = ui[1];
    seg_e = ui[2];
    if (seg_r >= 0 && seg_r != ic) {   /* qdot_r from the other side of an impact: hold */
        if (c->has_hprev) c->h_prev += h;
        issue(c, c->tau);
        return FOB_OK;
    }
    if (c->horizon && c->n_issued) predict(c, q_in, p_in, h, q, p);
    else {
        memcpy(q, q_in, sizeof(double) * (size_t)n);
        memcpy(p, p_in, sizeof(double) * (size_t)n);
    }
    /* the memory after the impact policy (committed at the end) */
    has_ev0 = c->has_ev0; has_f0 = c->has_f0; has_pr_prev = c->has_pr_prev; has_qdu = c->has_qdu;
    has_hprev = c->has_hprev; h_prev = c->h_prev; t_seg = c->t_seg;
    memcpy(ev0, c->ev0, sizeof ev0);
    memcpy(f0, c->f0, sizeof f0);
    crossed = c->has_count && ic != c->count;
    if (crossed) {
        if (c->policy != KEEP) {       /* the operators change now: keep a copy to undo a Discard */
            undo_len = ops_size(c);
            if (undo_len > c->undo_cap) {
                unsigned char *nb = realloc(c->undo, undo_len);
                if (!nb) return fob_fail(msg, FOB_ERROR, "fsmc: out of memory (impact at t = %s)", G(t));
                c->undo = nb;
                c->undo_cap = undo_len;
            }
            ops_save(c, c->undo);
            if (c->policy == RELABEL) {
                fob_frac_permute(c->I, c->perm, msg);
                fob_frac_permute(c->D, c->perm, msg);
                fob_frac_permute(c->J, c->perm, msg);
            } else {
                fob_frac_reset(c->I);
                fob_frac_reset(c->D);
                fob_frac_reset(c->J);
            }
        }
        has_pr_prev = 0;
        has_qdu = 0;
        if (c->policy == RELABEL) {
            for (i = 0; i < m; i++) { ev0[i] = c->ev0[c->perm[i]]; f0[i] = c->f0[c->perm[i]]; }
        } else if (c->policy == RESET) {
            has_ev0 = has_f0 = 0;
            has_hprev = 0;
            /* t_seg = None: set again below with f0 */
        }
    }
    for (i = 0; i < m; i++) d_hat[i] = dh_in[i];
    if (seg_e >= 0 && seg_e != ic && c->estimate_policy) {   /* d_hat from before the impact */
        if (c->policy == RESET) for (i = 0; i < m; i++) d_hat[i] = 0.0;
        else if (c->policy == RELABEL) for (i = 0; i < m; i++) d_hat[i] = dh_in[c->perm[i]];
    }
    hs = has_hprev ? h_prev : h;

    r->nominal_terms(q, p, c->nu ? c->unit_u : c->zero_n, c->K, qd, grad, rows, mdq, w);
    if (c->all_controlled) {
        for (i = 0; i < m; i++) qstar[i] = c->identity_order ? qdot_r[i] : qdot_r[c->inv_ctrl[i]];
        for (i = 0; i < n; i++) p_r[i] = dotl(rows + i * n, qstar, n);
        memcpy(p_r_held, p_r, sizeof p_r);
    } else {
        memcpy(qstar, qd, sizeof(double) * (size_t)n);
        if (c->nu) qdot_u = qstar[c->u0];
        for (i = 0; i < m; i++) qstar[c->ctrl[i]] = qdot_r[i];
        for (i = 0; i < n; i++) p_r[i] = dotl(rows + i * n, qstar, n);
        if (has_qdu) {
            if (c->nu) qstar[c->u0] = c->qdu_prev[0];
            for (i = 0; i < n; i++) p_r_held[i] = dotl(rows + i * n, qstar, n);
        } else {
            memcpy(p_r_held, p_r, sizeof p_r);
        }
    }
    for (i = 0; i < n; i++) dp[i] = p[i] - p_r[i];
    for (i = 0; i < m; i++) {
        e_v[i] = dp[c->S_pick[i]];
        S_grad[i] = grad[c->S_pick[i]];
    }
    if (!has_ev0) memcpy(ev0, e_v, sizeof(double) * (size_t)m);
    switching(c, e_v, f);
    if (!has_f0) {
        memcpy(f0, f, sizeof(double) * (size_t)m);
        t_seg = t;
    }
    for (i = 0; i < m; i++) xs[i] = e_v[i] - ev0[i];
    if ((rc = fob_frac_prepare(c->I, xs, hs, I_e, msg)) != FOB_OK ||
        (rc = fob_frac_prepare(c->J, f, hs, Jv, msg)) != FOB_OK ||
        (rc = fob_frac_prepare(c->D, f, hs, Dv, msg)) != FOB_OK) {
        char big[96];
        if (rc == FOB_ERROR) goto undo;   /* a full-memory table that cannot grow: its message */
        largest_input(u, n, m, big, sizeof big);
        rc = fob_fail(msg, FOB_DISCARD, "non-finite result at t = %s: the sliding terms overflow (largest input: %s)",
                      G(t), big);
        goto undo;
    }
    for (i = 0; i < m; i++) s[i] = I_e[i] + Jv[i];
    ta = t - t_seg;
    c0 = (pow(ta + h, c->sigma) - pow(ta, c->sigma)) / (h * c->gamma1s);
    for (i = 0; i < m; i++) Df[i] = Dv[i] + f0[i] * c0;
    differenced = has_pr_prev;
    if (!differenced) {
        for (i = 0; i < m; i++) Spdot_r[i] = 0.0;
    } else {
        for (i = 0; i < m; i++) {
            int k = c->S_pick[i];
            Spdot_r[i] = (p_r_held[k] - c->pr_prev[k]) / hs;
        }
    }
    for (i = 0; i < m; i++) sig_s[i] = s[i] != 0.0 ? copysign(pow(fabs(s[i]), c->mu), s[i]) : 0.0;
    for (i = 0; i < m; i++)
        rhs[i] = S_grad[i] - Df[i] + Spdot_r[i] - c->Ks[2] * s[i] - c->Ks[3] * sig_s[i];
    if (c->use_estimate)
        for (i = 0; i < m; i++) rhs[i] = rhs[i] - d_hat[i];
    if (c->all_controlled || !differenced) {
        for (i = 0; i < m; i++) tau[i] = dotl(c->Ba_inv + i * m, rhs, m);
    } else {
        /* implicit uncontrolled acceleration (one uncontrolled coordinate u0, w = row u0 of M⁻¹) */
        double gm[MAXN], SMu[MAXN], wB[MAXN];
        int j;
        for (i = 0; i < n; i++) gm[i] = grad[i] + mdq[i];
        for (i = 0; i < m; i++) SMu[i] = rows[c->S_pick[i] * n + c->u0];
        if (c->has_B_pick) {
            for (j = 0; j < m; j++) wB[j] = w[c->B_pick[j]];
        } else {
            for (j = 0; j < m; j++) {
                double acc = 0.0;
                for (i = 0; i < n; i++) acc += w[i] * c->B[i * m + j];
                wB[j] = acc;
            }
        }
        rank_one_solve(c, SMu, wB, rhs, dotl(w, gm, n), tau);
    }
    V_s = pow(dotl(s, s, m), c->beta);
    {
        const double *outs[] = {tau, s, e_v};
        int k;
        char big[96];
        for (k = 0; k < 3; k++)
            if (!fob_all_finite(outs[k], m, &bad)) {
                largest_input(u, n, m, big, sizeof big);
                rc = fob_fail(msg, FOB_DISCARD, "non-finite output at t = %s: %s[%d] = %s (largest input: %s)", G(t),
                              OUT_NAMES[k], bad + 1, G(outs[k][bad]), big);
                goto undo;
            }
        if (!isfinite(V_s)) {
            largest_input(u, n, m, big, sizeof big);
            rc = fob_fail(msg, FOB_DISCARD, "non-finite output at t = %s: V_s = %s (largest input: %s)", G(t), G(V_s), big);
            goto undo;
        }
    }
    /* commit */
    fob_frac_commit(c->I);
    fob_frac_commit(c->J);
    fob_frac_commit(c->D);
    c->has_count = 1;
    c->count = ic;
    c->has_ev0 = 1;
    memcpy(c->ev0, ev0, sizeof ev0);
    c->has_f0 = 1;
    memcpy(c->f0, f0, sizeof f0);
    c->has_tseg = 1;
    c->t_seg = t_seg;
    c->has_pr_prev = 1;
    memcpy(c->pr_prev, p_r, sizeof p_r);
    if (c->all_controlled) {
        c->has_qdu = has_qdu;          /* never set without an uncontrolled coordinate */
    } else {
        c->has_qdu = 1;
        c->qdu_prev[0] = qdot_u;
    }
    c->has_hprev = 1;
    c->h_prev = h;
    memcpy(c->tau, tau, sizeof tau);
    memcpy(c->s, s, sizeof s);
    memcpy(c->e_v, e_v, sizeof e_v);
    c->V_s = V_s;
    issue(c, tau);
    return FOB_OK;

undo:
    if (undo_len) ops_restore(c, undo_len);
    return rc;
}

static void fsmc_outputs(const void *self, double *y, int *yi)
{
    const fsmc *c = self;
    int m = c->m;
    (void)yi;
    memcpy(y, c->tau, sizeof(double) * (size_t)m);
    memcpy(y + m, c->s, sizeof(double) * (size_t)m);
    memcpy(y + 2 * m, c->e_v, sizeof(double) * (size_t)m);
    y[3 * m] = c->V_s;
}

/* ------------------------------------------------------------------ state */
typedef struct fsmc_mem {              /* the plain part of the state */
    int has_ev0, has_f0, has_tseg, has_pr_prev, has_qdu, has_count, has_hprev, count, n_issued;
    double ev0[MAXN], f0[MAXN], t_seg, pr_prev[MAXN], qdu_prev[MAXN], h_prev;
    double issued[MAXH * MAXN];
    double tau[MAXN], s[MAXN], e_v[MAXN], V_s;
} fsmc_mem;

static void mem_of(const fsmc *c, fsmc_mem *mm)
{
    memset(mm, 0, sizeof *mm);
    mm->has_ev0 = c->has_ev0; mm->has_f0 = c->has_f0; mm->has_tseg = c->has_tseg;
    mm->has_pr_prev = c->has_pr_prev; mm->has_qdu = c->has_qdu; mm->has_count = c->has_count;
    mm->has_hprev = c->has_hprev; mm->count = c->count; mm->n_issued = c->n_issued;
    memcpy(mm->ev0, c->ev0, sizeof mm->ev0); memcpy(mm->f0, c->f0, sizeof mm->f0);
    mm->t_seg = c->t_seg; memcpy(mm->pr_prev, c->pr_prev, sizeof mm->pr_prev);
    memcpy(mm->qdu_prev, c->qdu_prev, sizeof mm->qdu_prev); mm->h_prev = c->h_prev;
    memcpy(mm->issued, c->issued, sizeof mm->issued);
    memcpy(mm->tau, c->tau, sizeof mm->tau); memcpy(mm->s, c->s, sizeof mm->s);
    memcpy(mm->e_v, c->e_v, sizeof mm->e_v); mm->V_s = c->V_s;
}

static void mem_to(fsmc *c, const fsmc_mem *mm)
{
    c->has_ev0 = mm->has_ev0; c->has_f0 = mm->has_f0; c->has_tseg = mm->has_tseg;
    c->has_pr_prev = mm->has_pr_prev; c->has_qdu = mm->has_qdu; c->has_count = mm->has_count;
    c->has_hprev = mm->has_hprev; c->count = mm->count; c->n_issued = mm->n_issued;
    memcpy(c->ev0, mm->ev0, sizeof c->ev0); memcpy(c->f0, mm->f0, sizeof c->f0);
    c->t_seg = mm->t_seg; memcpy(c->pr_prev, mm->pr_prev, sizeof c->pr_prev);
    memcpy(c->qdu_prev, mm->qdu_prev, sizeof c->qdu_prev); c->h_prev = mm->h_prev;
    memcpy(c->issued, mm->issued, sizeof c->issued);
    memcpy(c->tau, mm->tau, sizeof c->tau); memcpy(c->s, mm->s, sizeof c->s);
    memcpy(c->e_v, mm->e_v, sizeof c->e_v); c->V_s = mm->V_s;
}

static void write_state(const fsmc *c, fob_writer *w)
{
    unsigned int magic = BLOB_MAGIC, version = BLOB_VERSION;
    int dims[4] = {c->n, c->m, c->horizon, c->method};
    fsmc_mem mm;
    mem_of(c, &mm);
    FOB_PUT(w, magic);
    FOB_PUT(w, version);
    FOB_PUT(w, dims);
    FOB_PUT(w, mm);
    fob_frac_save(c->I, w);
    fob_frac_save(c->D, w);
    fob_frac_save(c->J, w);
}

static size_t fsmc_state_size(const void *self)
{
    fob_writer w = {NULL, 0};
    write_state(self, &w);
    return w.n;
}

static void fsmc_save(const void *self, unsigned char *buf)
{
    fob_writer w = {buf, 0};
    write_state(self, &w);
}

static int mem_valid(const fsmc *c, const fsmc_mem *mm)
{
    int flags[] = {mm->has_ev0, mm->has_f0, mm->has_tseg, mm->has_pr_prev, mm->has_qdu, mm->has_count, mm->has_hprev};
    size_t i;
    for (i = 0; i < sizeof flags / sizeof flags[0]; i++) if (flags[i] != 0 && flags[i] != 1) return 0;
    if (mm->n_issued < 0 || mm->n_issued > c->horizon) return 0;
    if (mm->has_qdu && c->all_controlled) return 0;
    return 1;
}

static int fsmc_restore(void *self, const unsigned char *buf, size_t len, fob_msg *msg)
{
    fsmc *c = self;
    fob_reader rd = {buf, len, 0};
    unsigned int magic = 0, version = 0;
    int dims[4] = {0, 0, 0, 0}, rc;
    fsmc_mem mm, old;
    unsigned char *keep;
    size_t keep_len;
    if (!FOB_GET(&rd, magic) || magic != BLOB_MAGIC)
        return fob_fail(msg, FOB_ERROR, "fsmc: the state blob is not an fsmc state (%zu bytes)", len);
    if (!FOB_GET(&rd, version) || version != BLOB_VERSION)
        return fob_fail(msg, FOB_ERROR, "fsmc: state blob version %u, expected %u", version, BLOB_VERSION);
    if (!FOB_GET(&rd, dims) || dims[0] != c->n || dims[1] != c->m || dims[2] != c->horizon || dims[3] != c->method)
        return fob_fail(msg, FOB_ERROR, "fsmc: state of n = %d, m = %d, horizon = %d, method = %d given to an fsmc of "
                        "n = %d, m = %d, horizon = %d, method = %d", dims[0], dims[1], dims[2], dims[3], c->n, c->m,
                        c->horizon, c->method);
    if (!FOB_GET(&rd, mm))
        return fob_fail(msg, FOB_ERROR, "fsmc: the state blob is truncated (%zu bytes)", len);
    if (!mem_valid(c, &mm))
        return fob_fail(msg, FOB_ERROR, "fsmc: the state blob holds invalid flags or counts");
    /* the operators: keep the current ones to put back if any of the three fails */
    keep_len = ops_size(c);
    keep = malloc(keep_len ? keep_len : 1);
    if (!keep) return fob_fail(msg, FOB_ERROR, "fsmc: out of memory restoring the state");
    ops_save(c, keep);
    mem_of(c, &old);
    if ((rc = fob_frac_restore(c->I, &rd, msg)) != FOB_OK || (rc = fob_frac_restore(c->D, &rd, msg)) != FOB_OK ||
        (rc = fob_frac_restore(c->J, &rd, msg)) != FOB_OK || rd.left != 0) {
        fob_reader back = {keep, keep_len, 0};
        fob_msg ignored;
        fob_frac_restore(c->I, &back, &ignored);
        fob_frac_restore(c->D, &back, &ignored);
        fob_frac_restore(c->J, &back, &ignored);
        free(keep);
        if (rc == FOB_OK) return fob_fail(msg, FOB_ERROR, "fsmc: %zu trailing bytes in the state blob", rd.left);
        return FOB_ERROR;
    }
    free(keep);
    mem_to(c, &mm);
    return FOB_OK;
}

const fob_kernel fob_kernel_fsmc = {
    "fsmc", 1,
    fsmc_create, fsmc_destroy, fsmc_tune, fsmc_reset, fsmc_step, fsmc_outputs,
    fsmc_state_size, fsmc_save, fsmc_restore,
};
