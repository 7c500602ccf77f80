/* fob-deps: */
/* disturbance_source.c -- the C twin of fobiped_fmu.signals.DisturbanceSource (Disturbance2/5).
 *
 *   d[j](t) = sum over the terms k of joint j, in order from 0.0, of
 *             (t_start <= t < t_end) ? (cos: A cos(w t) | sin: A sin(w t) | const: A) : 0.0
 *
 * A source (no input, no feedthrough): outputs d(t0) after create; step(t_k, h) gives d(t_(k+1))
 * with t_(k+1) = t_k + h put on the grid t0 + i grid_step (i = round-half-even((t_k + h - t0) /
 * grid_step), used when within 1e-6 grid_step of t_k + h; grid_step = 0: t_k + h as given).
 *
 * Parameters (the FMU's ParamSpec order; matrices joints x terms, row-major):
 *   preal = amplitude[n*K], omega[n*K], t_start[n*K], t_end[n*K], t0, grid_step
 *   pint  = kind[n*K] (0 const, 1 cos, 2 sin)
 * joints n = n_yreal, terms K = n_pint / n. State: the outputs d (as the Python core's).
 */
#include "fob_kernel.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

#define DS_TAG "fob:disturbance"
#define DS_VERSION 1

typedef struct dsrc {
    int n, K;
    double *amp, *omega, *t_start, *t_end; /* n*K each */
    int *kind;
    double t0, grid;
    double *d;                             /* outputs */
} dsrc;

static const char *const MAT[4] = {"amplitude", "omega", "t_start", "t_end"};

static int check_params(int n, int K, const double *preal, const int *pint, fob_msg *msg)
{
    const double t0 = preal[4 * n * K], grid = preal[4 * n * K + 1];
    if (!isfinite(t0)) return fob_fail(msg, FOB_ERROR, "t0 = %g is not a finite number", t0);
    if (!(isfinite(grid) && grid >= 0.0))
        return fob_fail(msg, FOB_ERROR, "grid_step = %g must be a finite number >= 0", grid);
    for (int m = 0; m < 4; m++)
        for (int i = 0; i < n * K; i++) {
            double x = preal[m * n * K + i];
            if (!isfinite(x) && !(m == 3 && x == HUGE_VAL))
                return fob_fail(msg, FOB_ERROR, "non-finite parameter: %s[%d,%d] = %g", MAT[m], i / K + 1,
                                i % K + 1, x);
        }
    for (int i = 0; i < n * K; i++)
        if (pint[i] < 0 || pint[i] > 2)
            return fob_fail(msg, FOB_ERROR, "kind[%d,%d] = %d: codes must be 0 (const), 1 (cos), 2 (sin)",
                            i / K + 1, i % K + 1, pint[i]);
    return FOB_OK;
}

static void load(dsrc *s, const double *preal, const int *pint)
{
    size_t nk = (size_t)s->n * (size_t)s->K;
    memcpy(s->amp, preal, nk * sizeof(double));
    memcpy(s->omega, preal + nk, nk * sizeof(double));
    memcpy(s->t_start, preal + 2 * nk, nk * sizeof(double));
    memcpy(s->t_end, preal + 3 * nk, nk * sizeof(double));
    s->t0 = preal[4 * nk];
    s->grid = preal[4 * nk + 1];
    memcpy(s->kind, pint, nk * sizeof(int));
}

/* d(t) into out: joint_disturbance of each joint's terms (signals.py), same order of operations */
static void value(const dsrc *s, double t, double *out)
{
    for (int j = 0; j < s->n; j++) {
        double v = 0.0;
        for (int k = 0; k < s->K; k++) {
            int i = j * s->K + k;
            double x;
            if (!(s->t_start[i] <= t && t < s->t_end[i]))
                x = 0.0;
            else if (s->kind[i] == 1)
                x = s->amp[i] * cos(s->omega[i] * t);
            else if (s->kind[i] == 2)
                x = s->amp[i] * sin(s->omega[i] * t);
            else
                x = s->amp[i];
            v += x;
        }
        out[j] = v;
    }
}

static double grid_time(const dsrc *s, double t, double h)
{
    double t_next = t + h, g = s->grid;
    if (g == 0.0) return t_next;
    double tg = s->t0 + nearbyint((t_next - s->t0) / g) * g; /* Python round(): half to even */
    return fabs(tg - t_next) <= 1e-6 * g ? tg : t_next;
}

static void ds_destroy(void *self)
{
    dsrc *s = self;
    if (!s) return;
    free(s->amp);
    free(s->omega);
    free(s->t_start);
    free(s->t_end);
    free(s->kind);
    free(s->d);
    free(s);
}

static void ds_reset(void *self)
{
    dsrc *s = self;
    value(s, s->t0, s->d);
}

static int ds_create(void **self, const fob_dims *dims, const double *preal, const int *pint,
                     const char *const *pstr, fob_msg *msg)
{
    (void)pstr;
    *self = NULL;
    int n = dims->n_yreal, K = n > 0 ? dims->n_pint / n : 0;
    if (n < 1 || K < 1 || dims->n_pint != n * K || dims->n_preal != 4 * n * K + 2 || dims->n_pstr != 0 ||
        dims->n_ureal != 0 || dims->n_uint != 0 || dims->n_yint != 0)
        return fob_fail(msg, FOB_ERROR,
                        "disturbance_source: table mismatch (n_preal %d, n_pint %d, n_yreal %d; expected "
                        "4 n K + 2, n K, n with no inputs)", dims->n_preal, dims->n_pint, dims->n_yreal);
    int st = check_params(n, K, preal, pint, msg);
    if (st != FOB_OK) return st;
    dsrc *s = calloc(1, sizeof *s);
    if (!s) return fob_fail(msg, FOB_ERROR, "disturbance_source: out of memory");
    size_t nk = (size_t)n * (size_t)K;
    s->n = n;
    s->K = K;
    s->amp = malloc(nk * sizeof(double));
    s->omega = malloc(nk * sizeof(double));
    s->t_start = malloc(nk * sizeof(double));
    s->t_end = malloc(nk * sizeof(double));
    s->kind = malloc(nk * sizeof(int));
    s->d = malloc((size_t)n * sizeof(double));
    if (!s->amp || !s->omega || !s->t_start || !s->t_end || !s->kind || !s->d) {
        ds_destroy(s);
        return fob_fail(msg, FOB_ERROR, "disturbance_source: out of memory");
    }
    load(s, preal, pint);
    ds_reset(s);
    *self = s;
    return FOB_OK;
}

static int ds_tune(void *self, const double *preal, const int *pint, fob_msg *msg)
{
    dsrc *s = self;
    int st = check_params(s->n, s->K, preal, pint, msg);
    if (st != FOB_OK) return st;
    size_t nk = (size_t)s->n * (size_t)s->K;
    if (memcmp(preal, s->amp, nk * sizeof(double)) || memcmp(preal + nk, s->omega, nk * sizeof(double)) ||
        memcmp(preal + 2 * nk, s->t_start, nk * sizeof(double)) ||
        memcmp(preal + 3 * nk, s->t_end, nk * sizeof(double)) || preal[4 * nk] != s->t0 ||
        preal[4 * nk + 1] != s->grid || memcmp(pint, s->kind, nk * sizeof(int)))
        return fob_fail(msg, FOB_ERROR, "disturbance_source: its parameters are fixed after initialisation");
    return FOB_OK;
}

static int ds_step(void *self, double t, double h, const double *ureal, const int *uint_, fob_msg *msg)
{
    dsrc *s = self;
    (void)ureal;
    (void)uint_;
    if (!isfinite(t)) return fob_fail(msg, FOB_DISCARD, "t = %g is not a finite number", t);
    if (!(isfinite(h) && h > 0.0)) return fob_fail(msg, FOB_DISCARD, "h = %g must be a finite number > 0", h);
    value(s, grid_time(s, t, h), s->d);
    return FOB_OK;
}

static void ds_outputs(const void *self, double *yreal, int *yint)
{
    const dsrc *s = self;
    (void)yint;
    memcpy(yreal, s->d, (size_t)s->n * sizeof(double));
}

static void ds_write(const dsrc *s, fob_writer *w)
{
    char tag[16] = DS_TAG;
    int version = DS_VERSION;
    fob_put(w, tag, sizeof tag);
    FOB_PUT(w, version);
    FOB_PUT(w, s->n);
    fob_put(w, s->d, (size_t)s->n * sizeof(double));
}

static size_t ds_state_size(const void *self)
{
    fob_writer w = {NULL, 0};
    ds_write(self, &w);
    return w.n;
}

static void ds_save(const void *self, unsigned char *buf)
{
    fob_writer w = {buf, 0};
    ds_write(self, &w);
}

static int ds_restore(void *self, const unsigned char *buf, size_t len, fob_msg *msg)
{
    dsrc *s = self;
    fob_reader r = {buf, len, 0};
    char tag[16];
    int version = 0, n = 0;
    fob_get(&r, tag, sizeof tag);
    FOB_GET(&r, version);
    FOB_GET(&r, n);
    if (r.bad || memcmp(tag, DS_TAG, sizeof DS_TAG) != 0)
        return fob_fail(msg, FOB_ERROR, "disturbance state: not a disturbance state blob (%zu bytes)", len);
    if (version != DS_VERSION)
        return fob_fail(msg, FOB_ERROR, "disturbance state: version %d, expected %d", version, DS_VERSION);
    if (n != s->n || r.left != (size_t)n * sizeof(double))
        return fob_fail(msg, FOB_ERROR, "disturbance state has %d outputs (%zu bytes), expected (%d,)", n, r.left, s->n);
    memcpy(s->d, r.p, r.left);
    return FOB_OK;
}

const fob_kernel fob_kernel_disturbance_source = {
    "disturbance", 0,
    ds_create, ds_destroy, ds_tune, ds_reset, ds_step, ds_outputs,
    ds_state_size, ds_save, ds_restore,
};
