/* fob-deps: generated/{robot}.c */
/* adaptive_estimator.c -- the adaptive disturbance estimator (estimators/adaptive.py,
 * docs/equations.md §4, §4a), the C twin of AdaptiveEstimator.step on the FMU's nominal robot
 * (dims->robot, default parameters). An integrating block, measurement one sample old:
 *
 *   r_k = (p_k - p_(k-1)) / h_(k-1) + (∇_qH_(k-1) + ∇_qH_k)/2 - B τ_(k-1)      (≈ mean d)
 *   y_k = P(q_k) r_k  (target "sliding", P = S - S M[:,u] M⁻¹[u,:])   or   S r_k  (target "Sd",
 *         and always on a fully actuated robot, where P = S)
 *   d̂_(k+1) = d̂_k + h [ K_e1 (y_k - d̂_k) + K_e2 sign(s_k) ]        (no y at a segment's first sample)
 *
 * Impacts: keep (d̂ stays), relabel (d̂[channel_perm]), reset (d̂ = 0); p is never differenced
 * across an impact. Output `segment`: the impact count of the sample d̂ was computed from.
 *
 * Same operations in the same order as the Python on lists (sum(map(mul, ..)) = left-to-right
 * from 0; S and B are selections / 0, ±1 matrices, so numpy's products are exact).
 *
 * Parameters (FMU ParamSpec order, fmus/AdaptiveEstimator*.py): preal Ke1, Ke2 (scalars, K·I);
 * pint memory_policy (0 keep, 1 relabel, 2 reset), target (0 sliding, 1 Sd).
 * Inputs: ureal q (n), p (n), tau (m), s (m); uint impact_count. Outputs: yreal d_hat (m);
 * yint segment.
 */
#include "fob_kernel.h"
#include "fob_robot.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define MAXN FOB_ROBOT_MAX_N
#define BLOB_MAGIC 0x54534541u         /* "AEST" */
#define BLOB_VERSION 1u

enum { KEEP = 0, RELABEL = 1, RESET = 2 };
enum { SLIDING = 0, SD = 1 };

typedef struct aest {
    const fob_robot *robot;
    double *K;
    int n, m, nu, project;
    int S_pick[MAXN], perm[MAXN], unc[MAXN];
    double B[MAXN * MAXN], unit_u[MAXN], zero_n[MAXN];
    double Ke1, Ke2;
    int policy, target;
    /* memory */
    int has_prev, has_count, has_hprev, count;
    double p0[MAXN], g0[MAXN], Bt0[MAXN], h_prev;
    /* outputs */
    double d_hat[MAXN];
    int segment;
} aest;

typedef struct aest_mem {
    int has_prev, has_count, has_hprev, count, segment;
    double p0[MAXN], g0[MAXN], Bt0[MAXN], h_prev, d_hat[MAXN];
} aest_mem;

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

static int check_params(const double *pr, const int *pi, fob_msg *msg)
{
    static const char *const gains[] = {"Ke1", "Ke2"};
    int i;
    for (i = 0; i < 2; i++) {
        if (!isfinite(pr[i])) return fob_fail(msg, FOB_ERROR, "%s = %s is not finite", gains[i], G(pr[i]));
        if (!(pr[i] > 0.0)) return fob_fail(msg, FOB_ERROR, "%s = %s is not positive definite", gains[i], G(pr[i]));
    }
    if (pi[0] < 0 || pi[0] > 2)
        return fob_fail(msg, FOB_ERROR, "memory_policy = %d is not a valid code (0 = keep, 1 = relabel, 2 = reset)", pi[0]);
    if (pi[1] < 0 || pi[1] > 1)
        return fob_fail(msg, FOB_ERROR, "target = %d is not a valid code (0 = sliding, 1 = Sd)", pi[1]);
    return FOB_OK;
}

static int pick_of(const double *v, int len)
{
    int i, at = -1;
    for (i = 0; i < len; i++) {
        if (v[i] == 1.0 && at < 0) at = i;
        else if (v[i] != 0.0) return -1;
    }
    return at;
}

static void aest_reset(void *self)
{
    aest *e = self;
    e->has_prev = e->has_count = e->has_hprev = 0;
    e->count = 0;
    e->h_prev = 0.0;
    memset(e->p0, 0, sizeof e->p0);
    memset(e->g0, 0, sizeof e->g0);
    memset(e->Bt0, 0, sizeof e->Bt0);
    memset(e->d_hat, 0, sizeof e->d_hat);
    e->segment = 0;
}

static void aest_destroy(void *self)
{
    aest *e = self;
    if (!e) return;
    free(e->K);
    free(e);
}

static int aest_create(void **self, const fob_dims *dims, const double *preal, const int *pint,
                       const char *const *pstr, fob_msg *msg)
{
    const fob_robot *r = dims ? dims->robot : NULL;
    aest *e;
    int i, n, m, rc;
    (void)pstr;
    *self = NULL;
    if (!r) return fob_fail(msg, FOB_ERROR, "adaptive_estimator: no robot model bound (dims->robot is NULL)");
    n = r->n;
    m = r->m;
    if (n < 1 || n > MAXN || m < 1 || m > n)
        return fob_fail(msg, FOB_ERROR, "adaptive_estimator: robot %s has n = %d, m = %d (supported: 1 <= m <= n <= %d)",
                        r->name, n, m, MAXN);
    if (dims->n_preal != 2 || dims->n_pint != 2 || dims->n_pstr != 0)
        return fob_fail(msg, FOB_ERROR, "adaptive_estimator: %d Real / %d Integer / %d String parameters given, "
                        "expected 2 / 2 / 0", dims->n_preal, dims->n_pint, dims->n_pstr);
    if (dims->n_ureal != 2 * n + 2 * m || dims->n_uint != 1 || dims->n_yreal != m || dims->n_yint != 1)
        return fob_fail(msg, FOB_ERROR, "adaptive_estimator: port counts (inputs %d Real + %d Integer, outputs %d Real + "
                        "%d Integer) do not fit robot %s (expected %d + 1, %d + 1)", dims->n_ureal, dims->n_uint,
                        dims->n_yreal, dims->n_yint, r->name, 2 * n + 2 * m, m);
    if ((rc = check_params(preal, pint, msg)) != FOB_OK) return rc;
    e = calloc(1, sizeof *e);
    if (!e) return fob_fail(msg, FOB_ERROR, "adaptive_estimator: out of memory");
    e->robot = r;
    e->n = n;
    e->m = m;
    e->nu = r->n_uncontrolled;
    e->K = malloc(sizeof(double) * (size_t)r->n_K);
    if (!e->K) { aest_destroy(e); return fob_fail(msg, FOB_ERROR, "adaptive_estimator: out of memory"); }
    r->constants(r->phys_defaults, e->K);
    memcpy(e->B, r->B, sizeof(double) * (size_t)(n * m));
    for (i = 0; i < m; i++) {
        e->perm[i] = r->channel_perm[i];
        e->S_pick[i] = pick_of(r->S + i * n, n);
        if (e->S_pick[i] < 0) {
            aest_destroy(e);
            return fob_fail(msg, FOB_ERROR, "adaptive_estimator: S of robot %s is not a selection", r->name);
        }
    }
    for (i = 0; i < e->nu; i++) e->unc[i] = r->uncontrolled[i];
    for (i = 0; i < n; i++) e->unit_u[i] = (e->nu && i == e->unc[0]) ? 1.0 : 0.0;
    e->Ke1 = preal[0];
    e->Ke2 = preal[1];
    e->policy = pint[0];
    e->target = pint[1];
    e->project = e->target == SLIDING && r->n_controlled != n;
    aest_reset(e);
    *self = e;
    return FOB_OK;
}

static int aest_tune(void *self, const double *preal, const int *pint, fob_msg *msg)
{
    aest *e = self;
    int rc;
    if ((rc = check_params(preal, pint, msg)) != FOB_OK) return rc;   /* nothing is tunable */
    if (memcmp(&preal[0], &e->Ke1, sizeof(double)) != 0)
        return fob_fail(msg, FOB_ERROR, "Ke1 is not tunable (%s -> %s)", G(e->Ke1), G(preal[0]));
    if (memcmp(&preal[1], &e->Ke2, sizeof(double)) != 0)
        return fob_fail(msg, FOB_ERROR, "Ke2 is not tunable (%s -> %s)", G(e->Ke2), G(preal[1]));
    if (pint[0] != e->policy)
        return fob_fail(msg, FOB_ERROR, "memory_policy is not tunable (%d -> %d)", e->policy, pint[0]);
    if (pint[1] != e->target)
        return fob_fail(msg, FOB_ERROR, "target is not tunable (%d -> %d)", e->target, pint[1]);
    return FOB_OK;
}

static double dotl(const double *a, const double *b, int k)
{
    double acc = 0.0;
    int i;
    for (i = 0; i < k; i++) acc += a[i] * b[i];
    return acc;
}

static int aest_step(void *self, double t, double h, const double *u, const int *ui, fob_msg *msg)
{
    aest *e = self;
    const fob_robot *r = e->robot;
    int n = e->n, m = e->m, i, j, bad, ic, crossed, has_prev;
    const double *q = u, *p = u + n, *tau = u + 2 * n, *s = u + 2 * n + m;
    double d_hat[MAXN], qd[MAXN], g[MAXN], rows[MAXN * MAXN], mdq[MAXN], w[MAXN], Bt[MAXN];
    double rate[MAXN], out[MAXN];
    static const char *const in_names[] = {"q", "p", "tau", "s"};
    const int in_off[] = {0, n, 2 * n, 2 * n + m}, in_len[] = {n, n, m, m};

    if (!isfinite(t)) return fob_fail(msg, FOB_DISCARD, "t = %s is not a finite number", G(t));
    if (!(isfinite(h) && h > 0.0)) return fob_fail(msg, FOB_DISCARD, "h = %s must be a finite number > 0", G(h));
    for (i = 0; i < 4; i++)
        if (!fob_all_finite(u + in_off[i], in_len[i], &bad))
            return fob_fail(msg, FOB_DISCARD, "non-finite input: %s[%d] = %s", in_names[i], bad + 1, G(u[in_off[i] + bad]));
    ic = ui[0];
    crossed = e->has_count && ic != e->count;
    has_prev = e->has_prev;
    memcpy(d_hat, e->d_hat, sizeof d_hat);
    if (crossed) {
        has_prev = 0;                  /* never difference p across the impact */
        if (e->policy == RELABEL) for (i = 0; i < m; i++) d_hat[i] = e->d_hat[e->perm[i]];
        else if (e->policy == RESET) for (i = 0; i < m; i++) d_hat[i] = 0.0;
    }
    /* ∇_qH, M's rows and the row u of M⁻¹ in one generated pass (RobotModel.nominal_terms_fast) */
    r->nominal_terms(q, p, e->nu ? e->unit_u : e->zero_n, e->K, qd, g, rows, mdq, w);
    for (i = 0; i < n; i++) {          /* B tau (numpy B @ tau; exact for 0, ±1 entries) */
        double acc = 0.0;
        for (j = 0; j < m; j++) acc += e->B[i * m + j] * tau[j];
        Bt[i] = acc;
    }
    for (i = 0; i < m; i++)            /* Ke2 sign(s) */
        rate[i] = e->Ke2 * (s[i] > 0.0 ? 1.0 : (s[i] < 0.0 ? -1.0 : 0.0));
    if (has_prev) {
        double rr[MAXN], Pr[MAXN], hp = e->h_prev;
        for (i = 0; i < n; i++) rr[i] = (p[i] - e->p0[i]) / hp + 0.5 * (e->g0[i] + g[i]) - e->Bt0[i];
        if (e->project) {              /* RobotModel.project_terms: S (r - M[:,u] (M⁻¹ r)[u]) */
            double v[MAXN];
            memcpy(v, rr, sizeof(double) * (size_t)n);
            for (j = 0; j < e->nu; j++) {   /* nu = 1 here: w is the one row of M⁻¹ */
                double c = dotl(w, rr, n);
                int uj = e->unc[j];
                for (i = 0; i < n; i++) v[i] = v[i] - rows[i * n + uj] * c;
            }
            for (i = 0; i < m; i++) Pr[i] = v[e->S_pick[i]];
        } else {
            for (i = 0; i < m; i++) Pr[i] = rr[e->S_pick[i]];
        }
        for (i = 0; i < m; i++) rate[i] = rate[i] + e->Ke1 * (Pr[i] - d_hat[i]);
    }
    for (i = 0; i < m; i++) out[i] = d_hat[i] + h * rate[i];
    if (!fob_all_finite(out, m, &bad)) {
        int k, bk = 0, bi = 0;
        for (k = 0; k < 4; k++)
            for (i = 0; i < in_len[k]; i++)
                if (fabs(u[in_off[k] + i]) > fabs(u[in_off[bk] + bi])) { bk = k; bi = i; }
        return fob_fail(msg, FOB_DISCARD, "non-finite output at t = %s: d_hat[%d] = %s (largest input: %s[%d] = %s)",
                        G(t), bad + 1, G(out[bad]), in_names[bk], bi + 1, G(u[in_off[bk] + bi]));
    }
    /* commit */
    e->has_count = 1;
    e->count = ic;
    e->has_prev = 1;
    memcpy(e->p0, p, sizeof(double) * (size_t)n);
    memcpy(e->g0, g, sizeof(double) * (size_t)n);
    memcpy(e->Bt0, Bt, sizeof(double) * (size_t)n);
    e->has_hprev = 1;
    e->h_prev = h;
    memcpy(e->d_hat, out, sizeof(double) * (size_t)m);
    e->segment = ic;
    return FOB_OK;
}

static void aest_outputs(const void *self, double *y, int *yi)
{
    const aest *e = self;
    memcpy(y, e->d_hat, sizeof(double) * (size_t)e->m);
    yi[0] = e->segment;
}

static void mem_of(const aest *e, aest_mem *mm)
{
    memset(mm, 0, sizeof *mm);
    mm->has_prev = e->has_prev; mm->has_count = e->has_count; mm->has_hprev = e->has_hprev;
    mm->count = e->count; mm->segment = e->segment; mm->h_prev = e->h_prev;
    memcpy(mm->p0, e->p0, sizeof mm->p0); memcpy(mm->g0, e->g0, sizeof mm->g0);
    memcpy(mm->Bt0, e->Bt0, sizeof mm->Bt0); memcpy(mm->d_hat, e->d_hat, sizeof mm->d_hat);
}

static void write_state(const aest *e, fob_writer *w)
{
    unsigned int magic = BLOB_MAGIC, version = BLOB_VERSION;
    int dims[2] = {e->n, e->m};
    aest_mem mm;
    mem_of(e, &mm);
    FOB_PUT(w, magic);
    FOB_PUT(w, version);
    FOB_PUT(w, dims);
    FOB_PUT(w, mm);
}

static size_t aest_state_size(const void *self)
{
    fob_writer w = {NULL, 0};
    write_state(self, &w);
    return w.n;
}

static void aest_save(const void *self, unsigned char *buf)
{
    fob_writer w = {buf, 0};
    write_state(self, &w);
}

static int aest_restore(void *self, const unsigned char *buf, size_t len, fob_msg *msg)
{
    aest *e = self;
    fob_reader rd = {buf, len, 0};
    unsigned int magic = 0, version = 0;
    int dims[2] = {0, 0};
    aest_mem mm;
    if (!FOB_GET(&rd, magic) || magic != BLOB_MAGIC)
        return fob_fail(msg, FOB_ERROR, "adaptive_estimator: the state blob is not an adaptive estimator state (%zu bytes)", len);
    if (!FOB_GET(&rd, version) || version != BLOB_VERSION)
        return fob_fail(msg, FOB_ERROR, "adaptive_estimator: state blob version %u, expected %u", version, BLOB_VERSION);
    if (!FOB_GET(&rd, dims) || dims[0] != e->n || dims[1] != e->m)
        return fob_fail(msg, FOB_ERROR, "adaptive_estimator: state of n = %d, m = %d given to an estimator of n = %d, m = %d",
                        dims[0], dims[1], e->n, e->m);
    if (!FOB_GET(&rd, mm) || rd.left != 0)
        return fob_fail(msg, FOB_ERROR, "adaptive_estimator: the state blob has %zu bytes, expected %zu", len,
                        aest_state_size(e));
    if ((mm.has_prev & ~1) || (mm.has_count & ~1) || (mm.has_hprev & ~1) || (mm.has_prev && !mm.has_hprev))
        return fob_fail(msg, FOB_ERROR, "adaptive_estimator: the state blob holds invalid flags");
    e->has_prev = mm.has_prev; e->has_count = mm.has_count; e->has_hprev = mm.has_hprev;
    e->count = mm.count; e->segment = mm.segment; e->h_prev = mm.h_prev;
    memcpy(e->p0, mm.p0, sizeof e->p0); memcpy(e->g0, mm.g0, sizeof e->g0);
    memcpy(e->Bt0, mm.Bt0, sizeof e->Bt0); memcpy(e->d_hat, mm.d_hat, sizeof e->d_hat);
    return FOB_OK;
}

const fob_kernel fob_kernel_adaptive_estimator = {
    "adaptive_estimator", 0,
    aest_create, aest_destroy, aest_tune, aest_reset, aest_step, aest_outputs,
    aest_state_size, aest_save, aest_restore,
};
