/* fob-deps: */
/* delay.c -- the C twin of fobiped_fmu.delay.Delay: y(t_(k+1)) = u(t_(k+1-L)), 0 before L samples.
 *
 * Integrating block (no feedthrough). Parameters: pint = {samples} (L, 1..50); the width m is the
 * FMU's (n_ureal = n_yreal = m, 1..50). State: a ring of L samples, the oldest at `head` (the
 * Python list _buf: append u, drop the first, output the new first).
 * Blob: "fob:delay" (16 bytes), version, L, m, head, then the L*m samples oldest first.
 */
#include "fob_kernel.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

#define DELAY_TAG "fob:delay"
#define DELAY_VERSION 1

typedef struct delay {
    int L, m, head;
    double *buf; /* L x m, ring: row head is the oldest (= the output) */
} delay;

static int check_params(const int *pint, int m, fob_msg *msg)
{
    if (pint[0] < 1 || pint[0] > 50)
        return fob_fail(msg, FOB_ERROR, "samples = %d must be an integer in [1, 50]", pint[0]);
    if (m < 1 || m > 50)
        return fob_fail(msg, FOB_ERROR, "channels = %d must be an integer in [1, 50]", m);
    return FOB_OK;
}

static void delay_reset(void *self)
{
    delay *d = self;
    memset(d->buf, 0, sizeof(double) * (size_t)d->L * (size_t)d->m);
    d->head = 0;
}

static int delay_create(void **self, const fob_dims *dims, const double *preal, const int *pint,
                        const char *const *pstr, fob_msg *msg)
{
    (void)preal;
    (void)pstr;
    *self = NULL;
    if (dims->n_preal != 0 || dims->n_pint != 1 || dims->n_pstr != 0 || dims->n_uint != 0 ||
        dims->n_yint != 0 || dims->n_ureal != dims->n_yreal)
        return fob_fail(msg, FOB_ERROR,
                        "delay: table mismatch (n_preal %d, n_pint %d, n_pstr %d, n_ureal %d, n_uint %d, "
                        "n_yreal %d, n_yint %d; expected 0, 1, 0, m, 0, m, 0)",
                        dims->n_preal, dims->n_pint, dims->n_pstr, dims->n_ureal, dims->n_uint,
                        dims->n_yreal, dims->n_yint);
    int st = check_params(pint, dims->n_ureal, msg);
    if (st != FOB_OK) return st;
    delay *d = calloc(1, sizeof *d);
    if (!d) return fob_fail(msg, FOB_ERROR, "delay: out of memory");
    d->L = pint[0];
    d->m = dims->n_ureal;
    d->buf = calloc((size_t)d->L * (size_t)d->m, sizeof(double));
    if (!d->buf) {
        free(d);
        return fob_fail(msg, FOB_ERROR, "delay: out of memory (%d x %d samples)", pint[0], dims->n_ureal);
    }
    delay_reset(d);
    *self = d;
    return FOB_OK;
}

static void delay_destroy(void *self)
{
    delay *d = self;
    if (!d) return;
    free(d->buf);
    free(d);
}

static int delay_tune(void *self, const double *preal, const int *pint, fob_msg *msg)
{
    delay *d = self;
    (void)preal;
    int st = check_params(pint, d->m, msg);
    if (st != FOB_OK) return st;
    if (pint[0] != d->L)
        return fob_fail(msg, FOB_ERROR, "samples = %d cannot be changed after initialisation (fixed; is %d)",
                        pint[0], d->L);
    return FOB_OK;
}

static int delay_step(void *self, double t, double h, const double *ureal, const int *uint_, fob_msg *msg)
{
    delay *d = self;
    (void)uint_;
    if (!isfinite(t)) return fob_fail(msg, FOB_DISCARD, "t = %.17g is not a finite number", t);
    if (!(isfinite(h) && h > 0.0)) return fob_fail(msg, FOB_DISCARD, "h = %.17g must be a finite number > 0", h);
    int bad;
    if (!fob_all_finite(ureal, d->m, &bad))
        return fob_fail(msg, FOB_DISCARD, "non-finite input: u[%d] = %g", bad + 1, ureal[bad]);
    memcpy(d->buf + (size_t)d->head * (size_t)d->m, ureal, sizeof(double) * (size_t)d->m);
    d->head = (d->head + 1) % d->L;
    return FOB_OK;
}

static void delay_outputs(const void *self, double *yreal, int *yint)
{
    const delay *d = self;
    (void)yint;
    memcpy(yreal, d->buf + (size_t)d->head * (size_t)d->m, sizeof(double) * (size_t)d->m);
}

static void delay_write(const delay *d, fob_writer *w)
{
    char tag[16] = DELAY_TAG;
    int version = DELAY_VERSION;
    fob_put(w, tag, sizeof tag);
    FOB_PUT(w, version);
    FOB_PUT(w, d->L);
    FOB_PUT(w, d->m);
    int zero = 0;
    FOB_PUT(w, zero); /* head of the written ring: the samples are written oldest first */
    for (int k = 0; k < d->L; k++)
        fob_put(w, d->buf + (size_t)((d->head + k) % d->L) * (size_t)d->m, sizeof(double) * (size_t)d->m);
}

static size_t delay_state_size(const void *self)
{
    fob_writer w = {NULL, 0};
    delay_write(self, &w);
    return w.n;
}

static void delay_save(const void *self, unsigned char *buf)
{
    fob_writer w = {buf, 0};
    delay_write(self, &w);
}

static int delay_restore(void *self, const unsigned char *buf, size_t len, fob_msg *msg)
{
    delay *d = self;
    fob_reader r = {buf, len, 0};
    char tag[16];
    int version = 0, L = 0, m = 0, head = -1;
    fob_get(&r, tag, sizeof tag);
    FOB_GET(&r, version);
    FOB_GET(&r, L);
    FOB_GET(&r, m);
    FOB_GET(&r, head);
    if (r.bad || memcmp(tag, DELAY_TAG, sizeof DELAY_TAG) != 0)
        return fob_fail(msg, FOB_ERROR, "delay state: not a delay state blob (%zu bytes)", len);
    if (version != DELAY_VERSION)
        return fob_fail(msg, FOB_ERROR, "delay state: version %d, expected %d", version, DELAY_VERSION);
    if (L != d->L || m != d->m || head != 0)
        return fob_fail(msg, FOB_ERROR, "delay state has %d samples of %d, expected %d of %d", L, m, d->L, d->m);
    size_t need = sizeof(double) * (size_t)L * (size_t)m;
    if (r.left != need)
        return fob_fail(msg, FOB_ERROR, "delay state: %zu bytes of samples, expected %zu", r.left, need);
    memcpy(d->buf, r.p, need);
    d->head = 0;
    return FOB_OK;
}

const fob_kernel fob_kernel_delay = {
    "delay", 0,
    delay_create, delay_destroy, delay_tune, delay_reset, delay_step, delay_outputs,
    delay_state_size, delay_save, delay_restore,
};
