/* fob-deps: kernels/fractional.c */
/* fractional_estimator.c -- the fractional-calculus disturbance estimator
 * (fobiped_fmu/estimators/fractional.py, docs/equations.md section 4) as a kernel of fob_kernel.h,
 * for the FMUs FractionalEstimator2 and FractionalEstimator4.
 *
 *   d_hat = (1/rho) [ trapezoid integral of (K_s3 s + K_s4 sig(s)^mu) + D^(1-sigma) s ]
 *
 * An integrating block: step(t_k, h, s_k) commits s_k and gives d_hat at t_k + h. The FMU's gains
 * are scalars, so the Python's diagonal fast path on plain floats is the one that runs; same
 * arithmetic in the same order (|x| ** mu is pow, as Python's float power).
 *
 * Parameters (the FMU's ParamSpec order): preal = rho, sigma, mu, Ks3, Ks4; pint = memory_policy
 * (0 keep, 1 relabel, 2 reset), method (0 soe, 1 full). None tunable.
 * Inputs: ureal = s[m]; uint = impact_count. Outputs: yreal = d_hat[m]; yint = segment.
 * channels m = n_ureal; channel_perm swaps the joints pairwise (1, 0, 3, 2, ...), both robots'.
 * Every error leaves the state unchanged (the Python may have recorded the impact count first).
 */
#include "fob_fractional.h"
#include "fob_kernel.h"

#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

enum { POL_KEEP = 0, POL_RELABEL = 1, POL_RESET = 2 };

typedef struct fest {
    int m;
    double rho, sigma, mu, k3, k4;
    int policy, method;
    int *perm;
    fob_frac *D, *J;
    int has_count, count, has_hprev, segment;
    double h_prev;
    double *d_hat;
    double *g, *Jg, *Ds, *d2;
} fest;

static const char TAG[8] = {'f', 'o', 'b', 'f', 'e', 's', 't', '1'};
#define VERSION 1

static int check_params(const double *pr, const int *pi, fob_msg *msg)
{
    if (!(isfinite(pr[0]) && pr[0] > 0.0)) return fob_fail(msg, FOB_ERROR, "rho = %.17g must be > 0", pr[0]);
    if (!(isfinite(pr[1]) && 0.0 < pr[1] && pr[1] < 1.0)) return fob_fail(msg, FOB_ERROR, "sigma = %.17g is outside (0, 1)", pr[1]);
    if (!(isfinite(pr[2]) && 0.0 < pr[2] && pr[2] < 1.0)) return fob_fail(msg, FOB_ERROR, "mu = %.17g is outside (0, 1)", pr[2]);
    static const char *const gname[] = {"Ks3", "Ks4"};
    for (int i = 0; i < 2; i++) {
        double g = pr[3 + i];
        if (!isfinite(g)) return fob_fail(msg, FOB_ERROR, "%s = %.17g is not finite", gname[i], g);
        if (!(g > 0.0)) return fob_fail(msg, FOB_ERROR, "%s = %.17g is not positive definite", gname[i], g);
    }
    if (pi[0] < 0 || pi[0] > 2)
        return fob_fail(msg, FOB_ERROR, "memory_policy = %d is not a valid code (0 = keep, 1 = relabel, 2 = reset)", pi[0]);
    if (pi[1] != 0 && pi[1] != 1)
        return fob_fail(msg, FOB_ERROR, "method = %d is not a valid code (0 = soe, 1 = full)", pi[1]);
    return FOB_OK;
}

static void fest_destroy(void *self)
{
    fest *k = self;
    if (!k) return;
    fob_frac_destroy(k->D);
    fob_frac_destroy(k->J);
    free(k->perm); free(k->d_hat); free(k->g); free(k->Jg); free(k->Ds); free(k->d2);
    free(k);
}

static void fest_reset(void *self)
{
    fest *k = self;
    fob_frac_reset(k->D);
    fob_frac_reset(k->J);
    k->has_count = k->count = k->has_hprev = k->segment = 0;
    k->h_prev = 0.0;
    for (int i = 0; i < k->m; i++) k->d_hat[i] = 0.0;
}

static int fest_create(void **self, const fob_dims *dims, const double *preal, const int *pint,
                       const char *const *pstr, fob_msg *msg)
{
    (void)pstr;
    *self = NULL;
    if (dims->n_preal != 5 || dims->n_pint != 2 || dims->n_pstr != 0)
        return fob_fail(msg, FOB_ERROR, "fractional_estimator: %d Real, %d Integer, %d String parameters given, expected 5, 2, 0",
                        dims->n_preal, dims->n_pint, dims->n_pstr);
    int m = dims->n_ureal;
    if (m < 1 || dims->n_uint != 1 || dims->n_yreal != m || dims->n_yint != 1)
        return fob_fail(msg, FOB_ERROR, "fractional_estimator: ports (%d, %d inputs; %d, %d outputs) do not fit "
                        "s / impact_count -> d_hat / segment", dims->n_ureal, dims->n_uint, dims->n_yreal, dims->n_yint);
    if (m % 2) return fob_fail(msg, FOB_ERROR, "fractional_estimator: %d channels: the pairwise channel_perm needs an even number", m);
    int st = check_params(preal, pint, msg);
    if (st != FOB_OK) return st;
    fest *k = calloc(1, sizeof(*k));
    if (!k) return fob_fail(msg, FOB_ERROR, "fractional_estimator: out of memory");
    k->m = m;
    k->rho = preal[0];
    k->sigma = preal[1];
    k->mu = preal[2];
    k->k3 = preal[3];
    k->k4 = preal[4];
    k->policy = pint[0];
    k->method = pint[1];
    size_t sm = (size_t)m;
    k->perm = malloc(sizeof(int) * sm);
    double **arr[] = {&k->d_hat, &k->g, &k->Jg, &k->Ds, &k->d2};
    int ok = k->perm != NULL;
    for (size_t i = 0; i < sizeof(arr) / sizeof(arr[0]); i++) {
        *arr[i] = calloc(sm, sizeof(double));
        ok = ok && *arr[i];
    }
    if (!ok) {
        fest_destroy(k);
        return fob_fail(msg, FOB_ERROR, "fractional_estimator: out of memory");
    }
    for (int i = 0; i < m; i++) k->perm[i] = i ^ 1;
    st = fob_frac_create(&k->D, FOB_FRAC_CAPUTO, 1.0 - k->sigma, m, k->method, 0, "1 - sigma", msg);
    if (st == FOB_OK) st = fob_frac_create(&k->J, FOB_FRAC_RL, 1.0, m, FOB_FRAC_SOE, 0, "alpha", msg);
    if (st != FOB_OK) {
        fest_destroy(k);
        return st;
    }
    fest_reset(k);
    *self = k;
    return FOB_OK;
}

static int fest_tune(void *self, const double *preal, const int *pint, fob_msg *msg)
{
    fest *k = self;
    int st = check_params(preal, pint, msg);
    if (st != FOB_OK) return st;
    static const char *const names[] = {"rho", "sigma", "mu", "Ks3", "Ks4"};
    const double cur[5] = {k->rho, k->sigma, k->mu, k->k3, k->k4};
    for (int i = 0; i < 5; i++)
        if (preal[i] != cur[i])
            return fob_fail(msg, FOB_ERROR, "%s is fixed: cannot change %.17g -> %.17g", names[i], cur[i], preal[i]);
    if (pint[0] != k->policy) return fob_fail(msg, FOB_ERROR, "memory_policy is fixed: cannot change %d -> %d", k->policy, pint[0]);
    if (pint[1] != k->method) return fob_fail(msg, FOB_ERROR, "method is fixed: cannot change %d -> %d", k->method, pint[1]);
    return FOB_OK;
}

static unsigned char *snapshot_ops(const fest *k, size_t *len)
{
    size_t n = fob_frac_state_size(k->D) + fob_frac_state_size(k->J);
    unsigned char *buf = malloc(n ? n : 1);
    if (!buf) return NULL;
    fob_writer w = {buf, 0};
    fob_frac_save(k->D, &w);
    fob_frac_save(k->J, &w);
    *len = n;
    return buf;
}

static void restore_ops(fest *k, const unsigned char *buf, size_t len)
{
    fob_reader r = {buf, len, 0};
    fob_msg ignore;
    fob_frac_restore(k->D, &r, &ignore);
    fob_frac_restore(k->J, &r, &ignore);
}

static int fest_step(void *self, double t, double h, const double *ureal, const int *uint_, fob_msg *msg)
{
    fest *k = self;
    int m = k->m, bad;
    if (!isfinite(t)) return fob_fail(msg, FOB_DISCARD, "t = %g is not a finite number", t);
    if (!(isfinite(h) && h > 0.0)) return fob_fail(msg, FOB_DISCARD, "h = %g must be a finite number > 0", h);
    const double *s = ureal;
    if (!fob_all_finite(s, m, &bad)) return fob_fail(msg, FOB_DISCARD, "non-finite input: s[%d] = %g", bad + 1, s[bad]);
    int ic = uint_[0];
    int crossed = k->has_count && ic != k->count;
    int has_hprev = k->has_hprev;
    unsigned char *snap = NULL;
    size_t snap_len = 0;
    if (crossed && k->policy != POL_KEEP) {
        snap = snapshot_ops(k, &snap_len);
        if (!snap) return fob_fail(msg, FOB_ERROR, "fractional_estimator: out of memory at an impact");
        if (k->policy == POL_RELABEL) {
            fob_frac_permute(k->D, k->perm, msg);
            fob_frac_permute(k->J, k->perm, msg);
        } else {
            fob_frac_reset(k->D);
            fob_frac_reset(k->J);
            has_hprev = 0;
        }
    }
    double hs = has_hprev ? k->h_prev : h;
    for (int i = 0; i < m; i++) {
        double x = s[i];
        k->g[i] = k->k3 * x + k->k4 * (x != 0.0 ? copysign(pow(fabs(x), k->mu), x) : 0.0);
    }
    int st = fob_frac_prepare(k->J, k->g, hs, k->Jg, msg);
    if (st == FOB_OK) st = fob_frac_prepare(k->D, s, hs, k->Ds, msg);
    if (st == FOB_OK) {
        for (int i = 0; i < m; i++) k->d2[i] = (k->Jg[i] + k->Ds[i]) / k->rho;
        if (!fob_all_finite(k->d2, m, &bad))
            st = fob_fail(msg, FOB_DISCARD, "non-finite output: d_hat[%d] = %g", bad + 1, k->d2[bad]);
    }
    if (st != FOB_OK) {
        if (snap) restore_ops(k, snap, snap_len);
        free(snap);
        return st;
    }
    free(snap);
    fob_frac_commit(k->J);
    fob_frac_commit(k->D);
    memcpy(k->d_hat, k->d2, sizeof(double) * (size_t)m);
    k->segment = ic;
    k->has_count = 1;
    k->count = ic;
    k->has_hprev = 1;
    k->h_prev = h;
    return FOB_OK;
}

static void fest_outputs(const void *self, double *yreal, int *yint)
{
    const fest *k = self;
    memcpy(yreal, k->d_hat, sizeof(double) * (size_t)k->m);
    yint[0] = k->segment;
}

/* blob: tag, version, m, policy, method, has_count, count, has_hprev, segment (int32), sigma,
   h_prev, d_hat[m] (double), then the D and J operator states */
static void write_blob(const fest *k, fob_writer *w)
{
    int32_t head[8] = {VERSION, k->m, k->policy, k->method, k->has_count, k->count, k->has_hprev, k->segment};
    fob_put(w, TAG, sizeof(TAG));
    fob_put(w, head, sizeof(head));
    FOB_PUT(w, k->sigma);
    FOB_PUT(w, k->h_prev);
    fob_put(w, k->d_hat, sizeof(double) * (size_t)k->m);
    fob_frac_save(k->D, w);
    fob_frac_save(k->J, w);
}

static size_t fest_state_size(const void *self)
{
    fob_writer w = {NULL, 0};
    write_blob(self, &w);
    return w.n;
}

static void fest_save(const void *self, unsigned char *buf)
{
    fob_writer w = {buf, 0};
    write_blob(self, &w);
}

static int fest_restore(void *self, const unsigned char *buf, size_t len, fob_msg *msg)
{
    fest *k = self;
    fob_reader r = {buf, len, 0};
    char tag[8];
    int32_t head[8];
    double sigma, h_prev;
    int m = k->m;
    fob_get(&r, tag, sizeof(tag));
    fob_get(&r, head, sizeof(head));
    FOB_GET(&r, sigma);
    FOB_GET(&r, h_prev);
    if (r.bad || memcmp(tag, TAG, sizeof(tag)) != 0)
        return fob_fail(msg, FOB_ERROR, "fractional_estimator: the state is not a fractional estimator's (short blob or wrong tag)");
    if (head[0] != VERSION || head[1] != m || head[2] != k->policy || head[3] != k->method || sigma != k->sigma)
        return fob_fail(msg, FOB_ERROR, "fractional_estimator: state of another configuration (version %d, %d channels, "
                        "policy %d, method %d, sigma %g) given to this one (%d, %d, %d, %g)", (int)head[0], (int)head[1],
                        (int)head[2], (int)head[3], sigma, m, k->policy, k->method, k->sigma);
    if ((head[4] != 0 && head[4] != 1) || (head[6] != 0 && head[6] != 1) || !(isfinite(h_prev) && (head[6] == 0 || h_prev > 0.0)))
        return fob_fail(msg, FOB_ERROR, "fractional_estimator: malformed state (flags %d %d, h_prev %g)", (int)head[4],
                        (int)head[6], h_prev);
    size_t sm = sizeof(double) * (size_t)m;
    double *vals = malloc(sm);
    if (!vals) return fob_fail(msg, FOB_ERROR, "fractional_estimator: out of memory");
    fob_get(&r, vals, sm);
    if (r.bad || !fob_all_finite(vals, m, NULL)) {
        free(vals);
        return fob_fail(msg, FOB_ERROR, "fractional_estimator: malformed state (short blob or non-finite d_hat)");
    }
    size_t snap_len = 0;
    unsigned char *snap = snapshot_ops(k, &snap_len);
    if (!snap) {
        free(vals);
        return fob_fail(msg, FOB_ERROR, "fractional_estimator: out of memory");
    }
    int st = fob_frac_restore(k->D, &r, msg);
    if (st == FOB_OK) st = fob_frac_restore(k->J, &r, msg);
    if (st == FOB_OK && r.left != 0) st = fob_fail(msg, FOB_ERROR, "fractional_estimator: %zu trailing bytes in the state", r.left);
    if (st != FOB_OK) {
        restore_ops(k, snap, snap_len);
        free(snap);
        free(vals);
        return FOB_ERROR;
    }
    free(snap);
    k->has_count = head[4];
    k->count = head[5];
    k->has_hprev = head[6];
    k->segment = head[7];
    k->h_prev = h_prev;
    memcpy(k->d_hat, vals, sm);
    free(vals);
    return FOB_OK;
}

const fob_kernel fob_kernel_fractional_estimator = {
    "fractional_estimator", 0,
    fest_create, fest_destroy, fest_tune, fest_reset, fest_step, fest_outputs,
    fest_state_size, fest_save, fest_restore,
};
