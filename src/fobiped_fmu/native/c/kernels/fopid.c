/* fob-deps: kernels/fractional.c */
/* fopid.c -- the FOPID outer loop (fobiped_fmu/control/fopid.py, docs/equations.md section 2) as a
 * kernel of fob_kernel.h, for the FMUs Fopid2 and Fopid4.
 *
 *   e_x = q - q_d,  v = Kp e_x + Kd D^a e_x + Ki D^-a e_x,  qdot_r = qdot_d - v
 *
 * with the derivative filter T_f (backward Euler on the samples), the stamps segment_d / t_d (a
 * q_d older than the impact is not used: outputs held, nothing committed; q_d corrected by its
 * age), the memory policy at an impact (keep / relabel / reset), the output stamp `segment`.
 * The FMU's gains are scalars (times I), so the Python's diagonal fast path on plain floats is
 * the one that runs; this is the same arithmetic in the same order.
 *
 * Parameters (the FMU's ParamSpec order): preal = alpha, Kp, Kd, Ki, Tf; pint = method
 * (0 soe, 1 full), memory_policy (0 keep, 1 relabel, 2 reset). Kp, Kd, Ki are tunable.
 * Inputs: ureal = q[m], q_d[m], qdot_d[m], t_d; uint = impact_count, segment_d.
 * Outputs: yreal = qdot_r[m], e_x[m]; yint = segment.
 * channels m = (n_ureal - 1) / 3; channel_perm swaps the joints pairwise (1, 0, 3, 2, ...), the
 * channel_perm of both robots (fmi.factories.channels_of), checked by the tests.
 *
 * Departures from the Python core (documented in the tests): a non-finite t_d with segment_d >= 0
 * is FOB_DISCARD naming t_d (Python: an InputError from the operators after the impact count was
 * recorded); every error leaves the whole state unchanged (Python may have recorded the impact
 * count and applied the memory policy before raising).
 */
#include "fob_fractional.h"
#include "fob_kernel.h"

#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

enum { POL_KEEP = 0, POL_RELABEL = 1, POL_RESET = 2 };
static const char *const POLICY[] = {"keep", "relabel", "reset"};

typedef struct fopid {
    int m;
    double alpha, kp, kd, ki, Tf;
    int method, policy;
    int *perm;
    fob_frac *D, *I;
    /* state */
    int has_count, count;
    int has_hprev;
    double h_prev;
    int has_y;
    double *y;
    double *qdot_r, *e_x;
    int segment;
    /* scratch */
    double *e, *De, *Ie, *qr2, *y2, *tmp;
} fopid;

static const char TAG[8] = {'f', 'o', 'b', 'f', 'o', 'p', 'i', 'd'};
#define VERSION 1

static int check_params(const double *pr, const int *pi, fob_msg *msg)
{
    double alpha = pr[0], Tf = pr[4];
    static const char *const gname[] = {"Kp", "Kd", "Ki"};
    if (!(isfinite(alpha) && 0.0 < alpha && alpha <= 1.0))
        return fob_fail(msg, FOB_ERROR, "alpha = %.17g is outside (0, 1]", alpha);
    for (int i = 0; i < 3; i++) {
        double g = pr[1 + i];
        if (!isfinite(g)) return fob_fail(msg, FOB_ERROR, "%s = %.17g is not finite", gname[i], g);
        if (!(g > 0.0)) return fob_fail(msg, FOB_ERROR, "%s = %.17g is not positive definite", gname[i], g);
    }
    if (!(isfinite(Tf) && 0.0 <= Tf && Tf <= 10.0))
        return fob_fail(msg, FOB_ERROR, "Tf = %.17g is outside [0, 10] s", Tf);
    if (pi[0] != 0 && pi[0] != 1)
        return fob_fail(msg, FOB_ERROR, "method = %d is not a valid code (0 = soe, 1 = full)", pi[0]);
    if (pi[1] < 0 || pi[1] > 2)
        return fob_fail(msg, FOB_ERROR, "memory_policy = %d is not a valid code (0 = keep, 1 = relabel, 2 = reset)", pi[1]);
    return FOB_OK;
}

static void fopid_destroy(void *self)
{
    fopid *k = self;
    if (!k) return;
    fob_frac_destroy(k->D);
    fob_frac_destroy(k->I);
    free(k->perm); free(k->y); free(k->qdot_r); free(k->e_x);
    free(k->e); free(k->De); free(k->Ie); free(k->qr2); free(k->y2); free(k->tmp);
    free(k);
}

static void fopid_reset(void *self)
{
    fopid *k = self;
    fob_frac_reset(k->D);
    fob_frac_reset(k->I);
    k->has_count = 0;
    k->count = 0;
    k->has_hprev = 0;
    k->h_prev = 0.0;
    k->has_y = 0;
    for (int i = 0; i < k->m; i++) k->y[i] = k->qdot_r[i] = k->e_x[i] = 0.0;
    k->segment = 0;
}

static int fopid_create(void **self, const fob_dims *dims, const double *preal, const int *pint,
                        const char *const *pstr, fob_msg *msg)
{
    (void)pstr;
    *self = NULL;
    if (dims->n_preal != 5 || dims->n_pint != 2 || dims->n_pstr != 0)
        return fob_fail(msg, FOB_ERROR, "fopid: %d Real, %d Integer, %d String parameters given, expected 5, 2, 0",
                        dims->n_preal, dims->n_pint, dims->n_pstr);
    int m = (dims->n_ureal - 1) / 3;
    if (m < 1 || dims->n_ureal != 3 * m + 1 || dims->n_uint != 2 || dims->n_yreal != 2 * m || dims->n_yint != 1)
        return fob_fail(msg, FOB_ERROR, "fopid: ports (%d, %d inputs; %d, %d outputs) do not fit q, q_d, qdot_d, t_d / "
                        "impact_count, segment_d -> qdot_r, e_x / segment", dims->n_ureal, dims->n_uint,
                        dims->n_yreal, dims->n_yint);
    if (m % 2) return fob_fail(msg, FOB_ERROR, "fopid: %d channels: the pairwise channel_perm needs an even number", m);
    int st = check_params(preal, pint, msg);
    if (st != FOB_OK) return st;
    fopid *k = calloc(1, sizeof(*k));
    if (!k) return fob_fail(msg, FOB_ERROR, "fopid: out of memory");
    k->m = m;
    k->alpha = preal[0];
    k->kp = preal[1];
    k->kd = preal[2];
    k->ki = preal[3];
    k->Tf = preal[4];
    k->method = pint[0];
    k->policy = pint[1];
    size_t sm = (size_t)m;
    k->perm = malloc(sizeof(int) * sm);
    double **arr[] = {&k->y, &k->qdot_r, &k->e_x, &k->e, &k->De, &k->Ie, &k->qr2, &k->y2, &k->tmp};
    int ok = k->perm != NULL;
    for (size_t i = 0; i < sizeof(arr) / sizeof(arr[0]); i++) {
        *arr[i] = calloc(sm, sizeof(double));
        ok = ok && *arr[i];
    }
    if (!ok) {
        fopid_destroy(k);
        return fob_fail(msg, FOB_ERROR, "fopid: out of memory");
    }
    for (int i = 0; i < m; i++) k->perm[i] = i ^ 1;
    st = fob_frac_create(&k->D, FOB_FRAC_CAPUTO, k->alpha, m, k->method, 0, "alpha", msg);
    if (st == FOB_OK) st = fob_frac_create(&k->I, FOB_FRAC_RL, k->alpha, m, k->method, 0, "alpha", msg);
    if (st != FOB_OK) {
        fopid_destroy(k);
        return st;
    }
    fopid_reset(k);
    *self = k;
    return FOB_OK;
}

static int fopid_tune(void *self, const double *preal, const int *pint, fob_msg *msg)
{
    fopid *k = self;
    int st = check_params(preal, pint, msg);
    if (st != FOB_OK) return st;
    if (preal[0] != k->alpha) return fob_fail(msg, FOB_ERROR, "alpha is fixed: cannot change %.17g -> %.17g", k->alpha, preal[0]);
    if (preal[4] != k->Tf) return fob_fail(msg, FOB_ERROR, "Tf is fixed: cannot change %.17g -> %.17g", k->Tf, preal[4]);
    if (pint[0] != k->method) return fob_fail(msg, FOB_ERROR, "method is fixed: cannot change %d -> %d", k->method, pint[0]);
    if (pint[1] != k->policy) return fob_fail(msg, FOB_ERROR, "memory_policy is fixed: cannot change %d -> %d", k->policy, pint[1]);
    k->kp = preal[1];
    k->kd = preal[2];
    k->ki = preal[3];
    return FOB_OK;
}

/* a snapshot of both operators (only taken at an impact, where the policy changes them) */
static unsigned char *snapshot_ops(const fopid *k, size_t *len)
{
    size_t n = fob_frac_state_size(k->D) + fob_frac_state_size(k->I);
    unsigned char *buf = malloc(n ? n : 1);
    if (!buf) return NULL;
    fob_writer w = {buf, 0};
    fob_frac_save(k->D, &w);
    fob_frac_save(k->I, &w);
    *len = n;
    return buf;
}

static void restore_ops(fopid *k, const unsigned char *buf, size_t len)
{
    fob_reader r = {buf, len, 0};
    fob_msg ignore;
    fob_frac_restore(k->D, &r, &ignore);
    fob_frac_restore(k->I, &r, &ignore);
}

static int fopid_step(void *self, double t, double h, const double *ureal, const int *uint_, fob_msg *msg)
{
    fopid *k = self;
    int m = k->m, bad;
    if (!isfinite(t)) return fob_fail(msg, FOB_DISCARD, "t = %g is not a finite number", t);
    if (!(isfinite(h) && h > 0.0)) return fob_fail(msg, FOB_DISCARD, "h = %g must be a finite number > 0", h);
    const double *q = ureal, *q_d = ureal + m, *qdot_d = ureal + 2 * m;
    static const char *const names[] = {"q", "q_d", "qdot_d"};
    for (int p = 0; p < 3; p++)
        if (!fob_all_finite(ureal + p * m, m, &bad))
            return fob_fail(msg, FOB_DISCARD, "non-finite input: %s[%d] = %g", names[p], bad + 1, ureal[p * m + bad]);
    int ic = uint_[0];
    int seg_d = uint_[1];
    double *e = k->e;
    for (int i = 0; i < m; i++) e[i] = q_d[i];
    if (seg_d >= 0) {
        if (seg_d != ic) {           /* q_d is older than the impact: hold, commit nothing */
            if (k->has_hprev) k->h_prev += h;
            return FOB_OK;
        }
        double t_d = ureal[3 * m];
        if (!isfinite(t_d)) return fob_fail(msg, FOB_DISCARD, "non-finite input: t_d = %g", t_d);
        double age = t - t_d;
        if (age != 0.0)
            for (int i = 0; i < m; i++) e[i] = q_d[i] + age * qdot_d[i];
    }
    for (int i = 0; i < m; i++) e[i] = q[i] - e[i];

    int crossed = k->has_count && ic != k->count;
    unsigned char *snap = NULL;
    size_t snap_len = 0;
    int has_hprev = k->has_hprev, has_y = k->has_y;
    const double *y_old = k->y;
    if (crossed) {
        if (k->policy != POL_KEEP) {
            snap = snapshot_ops(k, &snap_len);
            if (!snap) return fob_fail(msg, FOB_ERROR, "fopid: out of memory at an impact");
        }
        if (k->policy == POL_RELABEL) {
            fob_frac_permute(k->D, k->perm, msg);
            fob_frac_permute(k->I, k->perm, msg);
            if (has_y) {
                for (int i = 0; i < m; i++) k->tmp[i] = k->y[k->perm[i]];
                y_old = k->tmp;
            }
        } else if (k->policy == POL_RESET) {
            fob_frac_reset(k->D);
            fob_frac_reset(k->I);
            has_hprev = 0;
            has_y = 0;
        }
    }
    double hs = has_hprev ? k->h_prev : h;
    int st = fob_frac_prepare(k->D, e, hs, k->De, msg);
    if (st == FOB_OK) st = fob_frac_prepare(k->I, e, hs, k->Ie, msg);
    if (st == FOB_OK) {
        double *d = k->y2;
        for (int i = 0; i < m; i++) d[i] = k->kd * k->De[i];
        if (k->Tf > 0.0 && has_y)
            for (int i = 0; i < m; i++) d[i] = (k->Tf * y_old[i] + hs * d[i]) / (k->Tf + hs);
        for (int i = 0; i < m; i++) k->qr2[i] = qdot_d[i] - (k->kp * e[i] + d[i] + k->ki * k->Ie[i]);
        if (!fob_all_finite(k->qr2, m, &bad))
            st = fob_fail(msg, FOB_DISCARD, "non-finite output: qdot_r[%d] = %g", bad + 1, k->qr2[bad]);
        else if (!fob_all_finite(e, m, &bad))
            st = fob_fail(msg, FOB_DISCARD, "non-finite output: e_x[%d] = %g", bad + 1, e[bad]);
    }
    if (st != FOB_OK) {
        if (snap) restore_ops(k, snap, snap_len);
        free(snap);
        return st;
    }
    free(snap);
    fob_frac_commit(k->D);
    fob_frac_commit(k->I);
    if (k->Tf > 0.0) {
        memcpy(k->y, k->y2, sizeof(double) * (size_t)m);
        k->has_y = 1;
    } else {
        k->has_y = has_y;   /* only a reset clears it; no filter: never set */
    }
    memcpy(k->qdot_r, k->qr2, sizeof(double) * (size_t)m);
    memcpy(k->e_x, e, sizeof(double) * (size_t)m);
    k->segment = ic;
    k->has_count = 1;
    k->count = ic;
    k->has_hprev = 1;
    k->h_prev = h;
    return FOB_OK;
}

static void fopid_outputs(const void *self, double *yreal, int *yint)
{
    const fopid *k = self;
    memcpy(yreal, k->qdot_r, sizeof(double) * (size_t)k->m);
    memcpy(yreal + k->m, k->e_x, sizeof(double) * (size_t)k->m);
    yint[0] = k->segment;
}

/* blob: tag, version, m, policy, method, has_count, count, has_hprev, has_y, segment (int32),
   alpha, h_prev, y[m], qdot_r[m], e_x[m] (double), then the D and I operator states */
static void write_blob(const fopid *k, fob_writer *w)
{
    int32_t head[9] = {VERSION, k->m, k->policy, k->method, k->has_count, k->count, k->has_hprev, k->has_y, k->segment};
    size_t sm = sizeof(double) * (size_t)k->m;
    fob_put(w, TAG, sizeof(TAG));
    fob_put(w, head, sizeof(head));
    FOB_PUT(w, k->alpha);
    FOB_PUT(w, k->h_prev);
    fob_put(w, k->y, sm);
    fob_put(w, k->qdot_r, sm);
    fob_put(w, k->e_x, sm);
    fob_frac_save(k->D, w);
    fob_frac_save(k->I, w);
}

static size_t fopid_state_size(const void *self)
{
    fob_writer w = {NULL, 0};
    write_blob(self, &w);
    return w.n;
}

static void fopid_save(const void *self, unsigned char *buf)
{
    fob_writer w = {buf, 0};
    write_blob(self, &w);
}

static int fopid_restore(void *self, const unsigned char *buf, size_t len, fob_msg *msg)
{
    fopid *k = self;
    fob_reader r = {buf, len, 0};
    char tag[8];
    int32_t head[9];
    double alpha, h_prev;
    int m = k->m;
    fob_get(&r, tag, sizeof(tag));
    fob_get(&r, head, sizeof(head));
    FOB_GET(&r, alpha);
    FOB_GET(&r, h_prev);
    if (r.bad || memcmp(tag, TAG, sizeof(tag)) != 0)
        return fob_fail(msg, FOB_ERROR, "fopid: the state is not a fopid state (short blob or wrong tag)");
    if (head[0] != VERSION || head[1] != m || head[2] != k->policy || head[3] != k->method || alpha != k->alpha)
        return fob_fail(msg, FOB_ERROR, "fopid: state of another configuration (version %d, %d channels, policy %d, method %d, "
                        "alpha %g) given to this one (%d channels, policy %s, method %d, alpha %g)", (int)head[0],
                        (int)head[1], (int)head[2], (int)head[3], alpha, m, POLICY[k->policy], k->method, k->alpha);
    if ((head[4] != 0 && head[4] != 1) || (head[6] != 0 && head[6] != 1) || (head[7] != 0 && head[7] != 1) ||
        !(isfinite(h_prev) && (head[6] == 0 || h_prev > 0.0)))
        return fob_fail(msg, FOB_ERROR, "fopid: malformed state (flags %d %d %d, h_prev %g)", (int)head[4], (int)head[6],
                        (int)head[7], h_prev);
    size_t sm = sizeof(double) * (size_t)m;
    double *vals = malloc(3 * sm);
    if (!vals) return fob_fail(msg, FOB_ERROR, "fopid: out of memory");
    fob_get(&r, vals, 3 * sm);
    if (r.bad || !fob_all_finite(vals, 3 * m, NULL)) {
        free(vals);
        return fob_fail(msg, FOB_ERROR, "fopid: malformed state (short blob or non-finite outputs/filter)");
    }
    size_t snap_len = 0;
    unsigned char *snap = snapshot_ops(k, &snap_len);
    if (!snap) {
        free(vals);
        return fob_fail(msg, FOB_ERROR, "fopid: out of memory");
    }
    int st = fob_frac_restore(k->D, &r, msg);
    if (st == FOB_OK) st = fob_frac_restore(k->I, &r, msg);
    if (st == FOB_OK && r.left != 0) st = fob_fail(msg, FOB_ERROR, "fopid: %zu trailing bytes in the state", r.left);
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
    k->h_prev = h_prev;
    k->has_y = head[7];
    k->segment = head[8];
    memcpy(k->y, vals, sm);
    memcpy(k->qdot_r, vals + m, sm);
    memcpy(k->e_x, vals + 2 * m, sm);
    free(vals);
    return FOB_OK;
}

const fob_kernel fob_kernel_fopid = {
    "fopid", 1,
    fopid_create, fopid_destroy, fopid_tune, fopid_reset, fopid_step, fopid_outputs,
    fopid_state_size, fopid_save, fopid_restore,
};
