/* fob_common.c -- the helpers every kernel shares (fob_kernel.h): messages, state blobs, checks. */
#include "fob_kernel.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

int fob_fail(fob_msg *msg, int status, const char *fmt, ...)
{
    if (msg) {
        va_list ap;
        va_start(ap, fmt);
        vsnprintf(msg->text, FOB_MSG_LEN, fmt, ap);
        va_end(ap);
    }
    return status;
}

void fob_put(fob_writer *w, const void *src, size_t n)
{
    if (w->p) {
        memcpy(w->p, src, n);
        w->p += n;
    }
    w->n += n;
}

int fob_get(fob_reader *r, void *dst, size_t n)
{
    if (r->bad || r->left < n) {
        r->bad = 1;
        return 0;
    }
    memcpy(dst, r->p, n);
    r->p += n;
    r->left -= n;
    return 1;
}

int fob_all_finite(const double *x, int n, int *bad)
{
    for (int i = 0; i < n; i++) {
        if (!isfinite(x[i])) {
            if (bad) *bad = i;
            return 0;
        }
    }
    return 1;
}
