/* fob-deps: */
/* fractional.c -- Caputo D^alpha and Riemann-Liouville D^-alpha (fob_fractional.h), the C twin of
 * fobiped_fmu/fractional/_engines.py, _soe.py and _weights.py (docs/equations.md section 7).
 *
 * Every formula is the Python one with the same IEEE operations in the same order (element-wise
 * numpy arithmetic is plain C arithmetic; numpy's x ** 0.5 is sqrt and x ** 2 is x * x, as numpy's
 * scalar-power fast path does). Where numpy calls BLAS (the dot products: weights times modes,
 * the full-memory sums) the sums here run in index order; BLAS blocks them differently, so those
 * results agree to round-off (a few ulp of the sum's terms), not bit for bit. Compile without FMA
 * contraction (-ffp-contract=off, the default of gcc -std=c99).
 *
 * Transactions: every step is eval (results into the *2 buffers) + commit (pointer swaps), so a
 * failed step or a peek leaves the state untouched.
 */
#include "fob_fractional.h"

#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

enum { ENG_BD = 0, ENG_TRAP, ENG_CFULL, ENG_RFULL, ENG_CSOE, ENG_RSOE };
static const char *const ENGINE_NAME[] = {"backward_difference", "trapezoid", "l1_full",
                                          "product_trapezoid_full", "l1_soe", "product_trapezoid_soe"};

#define TABLE_MIN 1024
#define TINY 1e-200
#define NSER 24
#define WIN_MIN 8

/* ------------------------------------------------------------------------------ _weights.py */
static const double FACT[NSER + 3] = {
    1.0, 1.0, 2.0, 6.0, 24.0, 120.0, 720.0, 5040.0, 40320.0, 362880.0, 3628800.0, 39916800.0,
    479001600.0, 6227020800.0, 87178291200.0, 1307674368000.0, 20922789888000.0,
    355687428096000.0, 6402373705728000.0, 121645100408832000.0, 2432902008176640000.0,
    51090942171709440000.0, 1124000727777607680000.0, 25852016738884976640000.0,
    620448401733239439360000.0, 15511210043330985984000000.0, 403291461126605635584000000.0};

/* numpy's x ** p for a Python-float exponent (its scalar fast path for 2 and 0.5) */
static double npow(double x, double p)
{
    if (p == 2.0) return x * x;
    if (p == 0.5) return sqrt(x);
    if (p == 1.0) return x;
    if (p == 0.0) return 1.0;
    if (p == -1.0) return 1.0 / x;
    return pow(x, p);
}

/* Horner of sum_m coef[m] z^m, coef[m] = sign^m * num(m) / FACT[m + off] built as _weights.py does */
static double series_g0(double z)
{
    double out = ((NSER - 1) % 2 ? -1.0 : 1.0) / FACT[NSER];
    for (int m = NSER - 2; m >= 0; m--) out = out * z + (m % 2 ? -1.0 : 1.0) / FACT[m + 1];
    return out;
}
static double series_g2(double z)
{
    double out = ((NSER - 1) % 2 ? -1.0 : 1.0) / FACT[NSER + 1];
    for (int m = NSER - 2; m >= 0; m--) out = out * z + (m % 2 ? -1.0 : 1.0) / FACT[m + 2];
    return out;
}
static double series_g1(double z)
{
    double out = ((NSER - 1) % 2 ? -1.0 : 1.0) * (double)NSER / FACT[NSER + 1];
    for (int m = NSER - 2; m >= 0; m--) out = out * z + (m % 2 ? -1.0 : 1.0) * (double)(m + 1) / FACT[m + 2];
    return out;
}
static double series_f2(double z)
{
    double out = 1.0 / FACT[NSER + 1];
    for (int m = NSER - 2; m >= 0; m--) out = out * z + 1.0 / FACT[m + 2];
    return out;
}

static double g0(double z) { return fabs(z) < 1.0 ? series_g0(z) : -expm1(-z) / z; }
static double g1(double z) { return fabs(z) < 1.0 ? series_g1(z) : (-expm1(-z) - z * exp(-z)) / (z * z); }
static double g2(double z) { return fabs(z) < 1.0 ? series_g2(z) : (z + expm1(-z)) / (z * z); }
static double f2(double x) { return fabs(x) < 1.0 ? series_f2(x) : (expm1(x) - x) / (x * x); }

/* (b + h)^p - b^p without cancellation */
static double pdiff(double b, double h, double p)
{
    if (h < b) return npow(b, p) * expm1(p * log1p(h / b));
    return npow(b + h, p) - npow(b, p);
}

/* rl_interval_weights (not divided by Gamma(a)) */
static void rl_weights(double b, double h, double a, double *ca, double *cb)
{
    double q = a + 1.0;
    double i0 = pdiff(b, h, a) / a;
    double g;
    if (h < b) {
        double lg = log1p(h / b);
        g = npow(b, q) * lg * lg * (q * f2(q * lg) - a * f2(a * lg));
    } else {
        g = pdiff(b, h, q) / q - b * pdiff(b, h, a) / a;
    }
    double coef_a = g / h;
    *ca = coef_a;
    *cb = i0 - coef_a;
}

static double flushed(double v) { return v < TINY ? 0.0 : v; }

/* ---------------------------------------------------------------------------------- _soe.py */
#define N_CHECK 4000
#define N_TRUNC 400

static void geomspace(double a, double b, int num, double *out)
{
    double ls = log10(a), le = log10(b);
    double step = (le - ls) / (double)(num - 1);
    for (int i = 0; i < num; i++) out[i] = pow(10.0, (double)i * step + ls);
    out[0] = a;
    out[num - 1] = b;
}

int fob_soe_build(double beta, double **s_out, double **w_out, fob_msg *msg)
{
    const double delta = FOB_SOE_DELTA, tmax = FOB_SOE_TMAX, tol = FOB_SOE_TOL;
    *s_out = *w_out = NULL;
    if (!(0.0 < beta && beta < 1.0)) {
        fob_fail(msg, FOB_ERROR, "SOE: beta = %.17g is outside (0, 1)", beta);
        return 0;
    }
    double co = 1.0 - 1.5 * beta;
    double c = -log(tmax) + co;
    double dx = 0.425 - 0.04 * beta;
    double lg = lgamma(beta);
    double *u_chk = malloc(sizeof(double) * (N_CHECK + N_TRUNC + N_TRUNC));
    if (!u_chk) {
        fob_fail(msg, FOB_ERROR, "SOE: out of memory");
        return 0;
    }
    double *u_tr = u_chk + N_CHECK, *u_trb = u_tr + N_TRUNC;
    geomspace(delta, tmax, N_CHECK, u_chk);
    geomspace(delta, tmax, N_TRUNC, u_tr);
    for (int i = 0; i < N_TRUNC; i++) u_trb[i] = npow(u_tr[i], beta);
    double *s = NULL, *w = NULL;
    int K = 0;
    for (int it = 0; it < 80; it++) {
        int kmin = (int)floor((-log(40.0 / beta) - 2.0) / dx);
        int kmax = (int)ceil((log(tmax / delta) + 6.0 - co) / dx);
        int n = kmax - kmin + 1;
        free(s);
        free(w);
        s = malloc(sizeof(double) * (size_t)n);
        w = malloc(sizeof(double) * (size_t)n);
        if (!s || !w) break;
        for (int k = 0; k < n; k++) {
            double x = c + dx * (double)(kmin + k);
            double e = exp(-(x - c));
            double p = x - e;
            s[k] = exp(p);
            w[k] = exp(log(dx) + beta * p + log1p(e) - lg);
        }
        int first = -1, last = -1;
        for (int k = 0; k < n; k++) {
            double mx = -INFINITY;
            for (int i = 0; i < N_TRUNC; i++) {
                double v = w[k] * exp(-(u_tr[i] * s[k])) * u_trb[i];
                if (v > mx) mx = v;
            }
            if (mx > 0.05 * tol) {
                if (first < 0) first = k;
                last = k;
            }
        }
        int m = last - first + 1;
        memmove(s, s + first, sizeof(double) * (size_t)m);
        memmove(w, w + first, sizeof(double) * (size_t)m);
        double err = 0.0;
        for (int i = 0; i < N_CHECK; i++) {
            double acc = 0.0;
            for (int k = 0; k < m; k++) acc += exp(-(u_chk[i] * s[k])) * w[k];
            double r = fabs(acc * npow(u_chk[i], beta) - 1.0);
            if (r > err || r != r) err = r;
        }
        if (err <= tol) {
            K = m;
            break;
        }
        dx -= 0.0025;
    }
    free(u_chk);
    if (K == 0) {
        free(s);
        free(w);
        fob_fail(msg, FOB_ERROR, (s && w) ? "SOE construction did not reach tol = %g for beta = %.17g"
                                          : "SOE: out of memory (tol %g, beta %.17g)", tol, beta);
        return 0;
    }
    *s_out = s;
    *w_out = w;
    return K;
}

/* ---------------------------------------------------------------------------------- engines */
struct fob_frac {
    int kind, engine, ch;
    double alpha;
    long n;
    double t;
    /* pending (eval -> commit) */
    int pend;
    long n2;
    double t2;
    double *x2;          /* pending sample / last value (ch) */

    /* a = 1: last sample, integral */
    double *xl, *acc, *acc2;

    /* full memory */
    size_t cap;          /* rows of X, D, H, B, table */
    double *X, *D, *H, *B;
    double *T1, *T2;     /* tables: W (Caputo) or TA, TB (RL) */
    size_t tab_len;
    double tab_h;
    int uniform;
    double h0;
    double h2;           /* pending step size (full memory) */
    double *d2;          /* pending slope (Caputo full) */

    /* constants */
    double p, c, ga;

    /* SOE */
    int K, aux;
    double *s, *w;       /* nodes, scaled weights */
    double *A, *A2;      /* (K + aux) x ch */
    int nw, nw2, capw;   /* window intervals */
    double *wh, *wh2;    /* window step sizes (capw) */
    double *wv, *wv2;    /* Caputo: dx of the older window intervals; RL: older window samples (capw x ch) */
    double *xp, *xp2;    /* Caputo: last sample */
    int has_x, has_x2;
    int po, po2;         /* RL: row of the older end value */
    double fast_h, fast_h2;
    /* coefficient cache (not state) */
    double ch_h;
    double *fE, *fMa, *fMb, *fw;   /* K, K, K, K + 2 */
    double *sc;          /* scratch: K (merge coefficients) x 2 */
    double *sb;          /* scratch: capw (b_k) */
    double *scw;         /* scratch: capw x ch nodes / dx */
};

static int is_soe(const fob_frac *op) { return op->engine == ENG_CSOE || op->engine == ENG_RSOE; }
static int is_full(const fob_frac *op) { return op->engine == ENG_CFULL || op->engine == ENG_RFULL; }

void fob_frac_destroy(fob_frac *op)
{
    if (!op) return;
    free(op->x2); free(op->xl); free(op->acc); free(op->acc2);
    free(op->X); free(op->D); free(op->H); free(op->B); free(op->T1); free(op->T2); free(op->d2);
    free(op->s); free(op->w); free(op->A); free(op->A2);
    free(op->wh); free(op->wh2); free(op->wv); free(op->wv2); free(op->xp); free(op->xp2);
    free(op->fE); free(op->fMa); free(op->fMb); free(op->fw); free(op->sc); free(op->sb); free(op->scw);
    free(op);
}

static int grow_full(fob_frac *op, size_t need)
{
    if (need <= op->cap) return 1;
    size_t cap = op->cap ? op->cap : TABLE_MIN;
    while (cap < need) cap *= 2;
    size_t ch = (size_t)op->ch;
    double *X = realloc(op->X, sizeof(double) * cap * ch);
    if (X) op->X = X;
    double *H = realloc(op->H, sizeof(double) * cap);
    if (H) op->H = H;
    double *B = realloc(op->B, sizeof(double) * cap);
    if (B) op->B = B;
    double *T1 = realloc(op->T1, sizeof(double) * cap);
    if (T1) op->T1 = T1;
    double *T2 = op->T2, *D = op->D;
    int ok = X && H && B && T1;
    if (op->engine == ENG_CFULL) {
        D = realloc(op->D, sizeof(double) * cap * ch);
        if (D) op->D = D;
        ok = ok && D;
    } else {
        T2 = realloc(op->T2, sizeof(double) * cap);
        if (T2) op->T2 = T2;
        ok = ok && T2;
    }
    if (!ok) return 0;   /* the arrays that did grow keep their contents; cap stays (still valid) */
    op->cap = cap;
    return 1;
}

static int grow_window(fob_frac *op, int need)
{
    if (need <= op->capw) return 1;
    int cap = op->capw ? op->capw : WIN_MIN;
    while (cap < need) cap *= 2;
    size_t ch = (size_t)op->ch, n = (size_t)cap;
    double **arr1[] = {&op->wh, &op->wh2, &op->sb};
    double **arrc[] = {&op->wv, &op->wv2, &op->scw};
    int ok = 1;
    for (int i = 0; i < 3; i++) {
        double *p = realloc(*arr1[i], sizeof(double) * n);
        if (p) *arr1[i] = p; else ok = 0;
        double *q = realloc(*arrc[i], sizeof(double) * (n + 1) * ch);
        if (q) *arrc[i] = q; else ok = 0;
    }
    if (!ok) return 0;
    op->capw = cap;
    return 1;
}

static void soe_cache(fob_frac *op, double h)
{
    int K = op->K;
    for (int j = 0; j < K; j++) {
        double z = op->s[j] * h;
        double e = flushed(exp(-z));
        op->fE[j] = e;
        if (op->engine == ENG_CSOE) {
            op->fMa[j] = flushed(e * g0(z));
        } else {
            op->fMa[j] = flushed(e * (h * g1(z)));
            op->fMb[j] = flushed(e * (h * g2(z)));
        }
    }
    if (op->engine == ENG_CSOE) {
        op->fw[K] = pdiff(0.0, h, op->p) * op->c / h;
    } else {
        double a, b;
        rl_weights(0.0, h, op->alpha, &a, &b);
        op->fw[K] = a / op->ga;       /* weight of the older end value */
        op->fw[K + 1] = b / op->ga;   /* weight of the newer one */
    }
    op->ch_h = h;
}

void fob_frac_reset(fob_frac *op)
{
    op->n = 0;
    op->t = 0.0;
    op->pend = 0;
    size_t ch = (size_t)op->ch;
    switch (op->engine) {
    case ENG_BD:
    case ENG_TRAP:
        memset(op->acc, 0, sizeof(double) * ch);
        break;
    case ENG_CFULL:
    case ENG_RFULL:
        op->uniform = 1;
        op->h0 = 0.0;
        break;
    default:
        memset(op->A, 0, sizeof(double) * (size_t)(op->K + op->aux) * ch);
        op->nw = 0;
        op->fast_h = 0.0;
        op->has_x = 0;
        op->po = op->K;
        break;
    }
}

int fob_frac_create(fob_frac **out, int kind, double alpha, int channels, int method, size_t reserve,
                    const char *name, fob_msg *msg)
{
    *out = NULL;
    if (!name) name = "alpha";
    if (kind != FOB_FRAC_CAPUTO && kind != FOB_FRAC_RL)
        return fob_fail(msg, FOB_ERROR, "fractional operator: kind = %d is not 0 (Caputo) or 1 (RL)", kind);
    if (!(isfinite(alpha) && 0.0 < alpha && alpha <= 1.0))
        return fob_fail(msg, FOB_ERROR, "%s = %.17g is outside (0, 1]", name, alpha);
    if (channels < 1) return fob_fail(msg, FOB_ERROR, "channels = %d must be an integer >= 1", channels);
    if (method != FOB_FRAC_SOE && method != FOB_FRAC_FULL)
        return fob_fail(msg, FOB_ERROR, "method = %d is not a valid code (0 = soe, 1 = full)", method);
    fob_frac *op = calloc(1, sizeof(*op));
    if (!op) return fob_fail(msg, FOB_ERROR, "fractional operator: out of memory");
    op->kind = kind;
    op->alpha = alpha;
    op->ch = channels;
    size_t ch = (size_t)channels;
    int ok = 1;
    op->x2 = malloc(sizeof(double) * ch);
    op->xl = malloc(sizeof(double) * ch);
    ok = op->x2 && op->xl;
    if (alpha == 1.0) {
        op->engine = kind == FOB_FRAC_CAPUTO ? ENG_BD : ENG_TRAP;
        op->acc = calloc(ch, sizeof(double));
        op->acc2 = calloc(ch, sizeof(double));
        ok = ok && op->acc && op->acc2;
    } else if (method == FOB_FRAC_FULL) {
        op->engine = kind == FOB_FRAC_CAPUTO ? ENG_CFULL : ENG_RFULL;
        if (kind == FOB_FRAC_CAPUTO) {
            op->p = 1.0 - alpha;
            op->c = 1.0 / tgamma(2.0 - alpha);
            op->d2 = malloc(sizeof(double) * ch);
            ok = ok && op->d2;
        } else {
            op->ga = tgamma(alpha);
        }
        op->tab_len = 0;
        op->tab_h = 0.0;
        ok = ok && grow_full(op, reserve > TABLE_MIN ? reserve : TABLE_MIN);
    } else {
        double beta, scale;
        op->engine = kind == FOB_FRAC_CAPUTO ? ENG_CSOE : ENG_RSOE;
        if (kind == FOB_FRAC_CAPUTO) {
            op->p = 1.0 - alpha;
            op->c = 1.0 / tgamma(2.0 - alpha);
            beta = alpha;
            scale = 1.0 / tgamma(1.0 - alpha);
            op->aux = 1;
        } else {
            op->ga = tgamma(alpha);
            beta = 1.0 - alpha;
            scale = 1.0 / op->ga;
            op->aux = 2;
        }
        if (ok) {
            op->K = fob_soe_build(beta, &op->s, &op->w, msg);
            if (op->K == 0) {
                fob_frac_destroy(op);
                return FOB_ERROR;
            }
            for (int j = 0; j < op->K; j++) op->w[j] = op->w[j] * scale;
            size_t rows = (size_t)(op->K + op->aux);
            op->A = calloc(rows * ch, sizeof(double));
            op->A2 = calloc(rows * ch, sizeof(double));
            op->fE = malloc(sizeof(double) * (size_t)op->K);
            op->fMa = malloc(sizeof(double) * (size_t)op->K);
            op->fMb = malloc(sizeof(double) * (size_t)op->K);
            op->fw = malloc(sizeof(double) * (size_t)(op->K + 2));
            op->sc = malloc(sizeof(double) * 2 * (size_t)op->K);
            op->xp = malloc(sizeof(double) * ch);
            op->xp2 = malloc(sizeof(double) * ch);
            ok = op->A && op->A2 && op->fE && op->fMa && op->fMb && op->fw && op->sc && op->xp && op->xp2 &&
                 grow_window(op, WIN_MIN);
            if (ok) {
                memcpy(op->fw, op->w, sizeof(double) * (size_t)op->K);
                op->ch_h = 0.0;   /* no cache yet (h > 0 always) */
            }
        }
    }
    if (!ok) {
        fob_frac_destroy(op);
        return fob_fail(msg, FOB_ERROR, "fractional operator: out of memory");
    }
    fob_frac_reset(op);
    *out = op;
    return FOB_OK;
}

/* ---- input check */
static int check_input(const fob_frac *op, const double *x, double h, fob_msg *msg)
{
    int bad;
    if (!fob_all_finite(x, op->ch, &bad))
        return fob_fail(msg, FOB_DISCARD, "non-finite sample: x[%d] = %g", bad, x[bad]);
    if (!(0.0 < h && h < INFINITY))
        return fob_fail(msg, FOB_DISCARD, "h = %g must be a finite number > 0 (the time since the previous sample, s)", h);
    return FOB_OK;
}

/* ---- a = 1 */
static void eval_exact(fob_frac *op, const double *x, double h, double *out)
{
    int ch = op->ch;
    memcpy(op->x2, x, sizeof(double) * (size_t)ch);
    if (op->n == 0) {
        for (int i = 0; i < ch; i++) out[i] = 0.0;
        if (op->engine == ENG_TRAP) memcpy(op->acc2, op->acc, sizeof(double) * (size_t)ch);
        op->n2 = 1;
        op->t2 = op->t;
        return;
    }
    if (op->engine == ENG_BD) {
        for (int i = 0; i < ch; i++) out[i] = (x[i] - op->xl[i]) / h;
    } else {
        for (int i = 0; i < ch; i++) {
            op->acc2[i] = op->acc[i] + h * (x[i] + op->xl[i]) / 2.0;
            out[i] = op->acc2[i];
        }
    }
    op->n2 = op->n + 1;
    op->t2 = op->t + h;
}

static void commit_exact(fob_frac *op)
{
    double *tmp = op->xl; op->xl = op->x2; op->x2 = tmp;
    if (op->engine == ENG_TRAP) { tmp = op->acc; op->acc = op->acc2; op->acc2 = tmp; }
}

/* ---- full memory */
static double cfull_table(const fob_frac *op, size_t i, double h)
{
    return pdiff((double)i * h, h, op->p) * op->c;
}

static void rfull_table(const fob_frac *op, size_t i, double h, double *ta, double *tb)
{
    double a, b;
    rl_weights((double)i * h, h, op->alpha, &a, &b);
    *ta = a / op->ga;
    *tb = b / op->ga;
}

static int full_uniform_path(const fob_frac *op, double h)
{
    long N = op->n;
    return op->uniform && (N == 1 || h == op->h0);
}

/* extend the weight table to N entries for step h (non-const: prepare only) */
static void full_table_extend(fob_frac *op, double h, size_t N)
{
    if (op->tab_h != h) {
        op->tab_len = 0;
        op->tab_h = h;
    }
    for (size_t i = op->tab_len; i < N; i++) {
        if (op->engine == ENG_CFULL) op->T1[i] = cfull_table(op, i, h);
        else rfull_table(op, i, h, &op->T1[i], &op->T2[i]);
    }
    if (N > op->tab_len) op->tab_len = N;
}

/* B[k] = b_k = t_N - t_{k+1} for the N intervals (the last h is the new step) */
static void full_gaps(fob_frac *op, size_t N)
{
    double acc = 0.0;
    op->B[N - 1] = 0.0;
    for (size_t k = N - 1; k >= 1; k--) {
        /* cs[k] = h_{k+1} + ... + h_N accumulated from the end; hs[k] = H[k + 1], hs[N-1] = h */
        acc = acc + (k == N - 1 ? op->H[0] : op->H[k + 1]);
        op->B[k - 1] = acc;
    }
}

static void eval_full(fob_frac *op, const double *x, double h, double *out)
{
    int ch = op->ch;
    size_t N = (size_t)op->n;
    memcpy(op->x2, x, sizeof(double) * (size_t)ch);
    if (N == 0) {
        for (int i = 0; i < ch; i++) out[i] = 0.0;
        op->n2 = 1;
        op->t2 = op->t;
        return;
    }
    int uni = full_uniform_path(op, h);
    int tab_ok = uni && op->tab_h == h;
    const double *X = op->X;
    if (!uni) {
        op->H[0] = h;   /* H[0] is unused by the state: holds the new step for full_gaps */
        full_gaps(op, N);
    }
    if (op->engine == ENG_CFULL) {
        const double *D = op->D;
        double wlast;
        if (uni) wlast = (tab_ok && op->tab_len > 0) ? op->T1[0] : cfull_table(op, 0, h);
        else wlast = pdiff(op->B[N - 1], h, op->p) * op->c;
        for (int c = 0; c < ch; c++) {
            double d = (x[c] - X[(N - 1) * (size_t)ch + (size_t)c]) / h;
            double acc = 0.0;
            for (size_t k = 1; k < N; k++) {
                double wk;
                if (uni) {
                    size_t i = N - k;
                    wk = (tab_ok && i < op->tab_len) ? op->T1[i] : cfull_table(op, i, h);
                } else {
                    wk = pdiff(op->B[k - 1], op->H[k], op->p) * op->c;
                }
                acc += wk * D[k * (size_t)ch + (size_t)c];
            }
            out[c] = acc + wlast * d;
            op->d2[c] = d;
        }
    } else {
        double alast, blast;
        if (uni) {
            if (tab_ok && op->tab_len > 0) { alast = op->T1[0]; blast = op->T2[0]; }
            else rfull_table(op, 0, h, &alast, &blast);
        } else {
            double a, b;
            rl_weights(op->B[N - 1], h, op->alpha, &a, &b);
            alast = a / op->ga;
            blast = b / op->ga;
        }
        for (int c = 0; c < ch; c++) {
            double sa = 0.0, sb = 0.0;
            for (size_t k = 1; k < N; k++) {
                double ak, bk;
                if (uni) {
                    size_t i = N - k;
                    if (tab_ok && i < op->tab_len) { ak = op->T1[i]; bk = op->T2[i]; }
                    else rfull_table(op, i, h, &ak, &bk);
                } else {
                    double a, b;
                    rl_weights(op->B[k - 1], op->H[k], op->alpha, &a, &b);
                    ak = a / op->ga;
                    bk = b / op->ga;
                }
                sa += ak * X[(k - 1) * (size_t)ch + (size_t)c];
                sb += bk * X[k * (size_t)ch + (size_t)c];
            }
            double y = sa + sb;
            y += alast * X[(N - 1) * (size_t)ch + (size_t)c] + blast * x[c];
            out[c] = y;
        }
    }
    op->n2 = (long)N + 1;
    op->t2 = op->t + h;
    op->h2 = h;
}

static void commit_full(fob_frac *op)
{
    size_t N = (size_t)op->n, ch = (size_t)op->ch;
    memcpy(op->X + N * ch, op->x2, sizeof(double) * ch);
    if (N >= 1) {
        double h = op->h2;
        op->H[N] = h;
        if (op->engine == ENG_CFULL) memcpy(op->D + N * ch, op->d2, sizeof(double) * ch);
        if (N == 1) op->h0 = h;
        else if (h != op->h0) op->uniform = 0;
    }
}

/* ---- SOE */
static void suffix_gaps(const double *hs, int m, double *b)
{
    double acc = 0.0;
    b[m - 1] = 0.0;
    for (int k = m - 2; k >= 0; k--) {
        acc = acc + hs[k + 1];
        b[k] = acc;
    }
}

/* Caputo L1, SOE history. Window: wh[0..nw) step sizes, wv[0..nw-1) the dx of the older ones
   (rows), row K of A the dx of the newest; xp the last sample. */
static void eval_csoe(fob_frac *op, const double *x, double h, double *out)
{
    int K = op->K, ch = op->ch;
    size_t sch = (size_t)ch;
    const double *A = op->A;
    double *A2 = op->A2;
    memcpy(op->xp2, x, sizeof(double) * sch);
    op->has_x2 = 1;
    if (op->n == 0) {
        for (int c = 0; c < ch; c++) out[c] = 0.0;
        memcpy(A2, A, sizeof(double) * (size_t)(K + 1) * sch);
        op->nw2 = 0; op->fast_h2 = 0.0;
        op->n2 = 1; op->t2 = op->t;
        return;
    }
    if (h == op->fast_h) {
        if (h != op->ch_h) soe_cache(op, h);
        const double *dr = A + (size_t)K * sch;
        for (int j = 0; j < K; j++) {
            double e = op->fE[j], mj = op->fMa[j];
            for (int c = 0; c < ch; c++) {
                double u = A[(size_t)j * sch + (size_t)c] * e;
                A2[(size_t)j * sch + (size_t)c] = u + mj * dr[c];
            }
        }
        for (int c = 0; c < ch; c++) A2[(size_t)K * sch + (size_t)c] = x[c] - op->xp[c];
        for (int c = 0; c < ch; c++) {
            double acc = 0.0;
            for (int j = 0; j <= K; j++) acc += op->fw[j] * A2[(size_t)j * sch + (size_t)c];
            out[c] = acc;
        }
        memcpy(op->wh2, op->wh, sizeof(double) * (size_t)op->nw);
        op->nw2 = op->nw;
        memcpy(op->wv2, op->wv, sizeof(double) * (size_t)(op->nw > 0 ? op->nw - 1 : 0) * sch);
        op->fast_h2 = op->fast_h;
        op->n2 = op->n + 1; op->t2 = op->t + h;
        return;
    }
    /* general path */
    int m = op->nw + 1;
    double *wh = op->sb;               /* reuse: new wh list, then b in wh2 */
    double *wd = op->scw;              /* m rows of dx */
    memcpy(wh, op->wh, sizeof(double) * (size_t)op->nw);
    wh[m - 1] = h;
    if (op->nw > 0) {
        memcpy(wd, op->wv, sizeof(double) * (size_t)(op->nw - 1) * sch);
        memcpy(wd + (size_t)(op->nw - 1) * sch, A + (size_t)K * sch, sizeof(double) * sch);
    }
    for (int c = 0; c < ch; c++) wd[(size_t)(m - 1) * sch + (size_t)c] = x[c] - op->xp[c];
    double *b = op->wh2;               /* b_k, then overwritten by the kept wh */
    suffix_gaps(wh, m, b);
    int cached = (h == op->ch_h);
    for (int j = 0; j < K; j++) {
        double e = cached ? op->fE[j] : flushed(exp(-(op->s[j] * h)));
        for (int c = 0; c < ch; c++) A2[(size_t)j * sch + (size_t)c] = A[(size_t)j * sch + (size_t)c] * e;
    }
    int j0 = 0;
    while (j0 < m - 1 && b[j0] >= FOB_SOE_DELTA) {
        for (int j = 0; j < K; j++) {
            double coef = flushed(exp(-(op->s[j] * b[j0])) * g0(op->s[j] * wh[j0]));
            for (int c = 0; c < ch; c++)
                A2[(size_t)j * sch + (size_t)c] += coef * wd[(size_t)j0 * sch + (size_t)c];
        }
        j0++;
    }
    for (int c = 0; c < ch; c++) {
        double acc = 0.0;
        for (int j = 0; j < K; j++) acc += op->w[j] * A2[(size_t)j * sch + (size_t)c];
        double acc2 = 0.0;
        for (int k = j0; k < m; k++) {
            double cw = pdiff(b[k], wh[k], op->p) * op->c / wh[k];
            acc2 += cw * wd[(size_t)k * sch + (size_t)c];
        }
        out[c] = acc + acc2;
    }
    memcpy(A2 + (size_t)K * sch, wd + (size_t)(m - 1) * sch, sizeof(double) * sch);
    int nk = m - j0;
    memmove(op->wv2, wd + (size_t)j0 * sch, sizeof(double) * (size_t)(nk - 1) * sch);
    memmove(op->wh2, wh + j0, sizeof(double) * (size_t)nk);
    op->nw2 = nk;
    op->fast_h2 = (nk == 1 && op->wh2[0] >= FOB_SOE_DELTA) ? op->wh2[0] : 0.0;
    op->n2 = op->n + 1; op->t2 = op->t + h;
}

/* RL product trapezoid, SOE history. Rows K, K+1 of A: the end values of the newest window
   interval (po = the older's row); wv[0..nw-1) the older window samples. */
static void eval_rsoe(fob_frac *op, const double *x, double h, double *out)
{
    int K = op->K, ch = op->ch;
    size_t sch = (size_t)ch;
    const double *A = op->A;
    double *A2 = op->A2;
    size_t rows = (size_t)(K + 2);
    if (op->n == 0) {
        for (int c = 0; c < ch; c++) out[c] = 0.0;
        memcpy(A2, A, sizeof(double) * rows * sch);
        memcpy(A2 + (size_t)(K + 1) * sch, x, sizeof(double) * sch);
        op->po2 = K;
        op->nw2 = 0; op->fast_h2 = 0.0;
        op->n2 = 1; op->t2 = op->t;
        return;
    }
    if (h == op->fast_h) {
        if (h != op->ch_h) soe_cache(op, h);
        int po = op->po, pn = 2 * K + 1 - po;
        const double *xo = A + (size_t)po * sch, *xn = A + (size_t)pn * sch;
        for (int j = 0; j < K; j++) {
            double e = op->fE[j], ma = op->fMa[j], mb = op->fMb[j];
            for (int c = 0; c < ch; c++) {
                double u = A[(size_t)j * sch + (size_t)c] * e;
                /* fM[po].dot(aux): row K of aux first */
                double inc = (po == K) ? ma * xo[c] + mb * xn[c] : mb * xn[c] + ma * xo[c];
                A2[(size_t)j * sch + (size_t)c] = u + inc;
            }
        }
        memcpy(A2 + (size_t)pn * sch, xn, sizeof(double) * sch);
        memcpy(A2 + (size_t)po * sch, x, sizeof(double) * sch);
        int npo = pn;   /* the previous newer value is now the older one */
        double wa = op->fw[K], wb = op->fw[K + 1];
        double wK = (npo == K) ? wa : wb, wK1 = (npo == K) ? wb : wa;
        for (int c = 0; c < ch; c++) {
            double acc = 0.0;
            for (int j = 0; j < K; j++) acc += op->fw[j] * A2[(size_t)j * sch + (size_t)c];
            acc += wK * A2[(size_t)K * sch + (size_t)c];
            acc += wK1 * A2[(size_t)(K + 1) * sch + (size_t)c];
            out[c] = acc;
        }
        op->po2 = npo;
        memcpy(op->wh2, op->wh, sizeof(double) * (size_t)op->nw);
        op->nw2 = op->nw;
        memcpy(op->wv2, op->wv, sizeof(double) * (size_t)(op->nw > 0 ? op->nw - 1 : 0) * sch);
        op->fast_h2 = op->fast_h;
        op->n2 = op->n + 1; op->t2 = op->t + h;
        return;
    }
    /* general path: nodes = window samples oldest first, then x */
    int po = op->po, pn = 2 * K + 1 - po;
    int nn;                            /* number of nodes incl. x */
    double *nodes = op->scw;
    if (op->nw == 0) {
        memcpy(nodes, A + (size_t)pn * sch, sizeof(double) * sch);
        nn = 1;
    } else {
        memcpy(nodes, op->wv, sizeof(double) * (size_t)(op->nw - 1) * sch);
        memcpy(nodes + (size_t)(op->nw - 1) * sch, A + (size_t)po * sch, sizeof(double) * sch);
        memcpy(nodes + (size_t)op->nw * sch, A + (size_t)pn * sch, sizeof(double) * sch);
        nn = op->nw + 1;
    }
    memcpy(nodes + (size_t)nn * sch, x, sizeof(double) * sch);
    nn++;
    int m = op->nw + 1;
    double *wh = op->sb;
    memcpy(wh, op->wh, sizeof(double) * (size_t)op->nw);
    wh[m - 1] = h;
    double *b = op->wh2;
    suffix_gaps(wh, m, b);
    int cached = (h == op->ch_h);
    for (int j = 0; j < K; j++) {
        double e = cached ? op->fE[j] : flushed(exp(-(op->s[j] * h)));
        for (int c = 0; c < ch; c++) A2[(size_t)j * sch + (size_t)c] = A[(size_t)j * sch + (size_t)c] * e;
    }
    int j0 = 0;
    while (j0 < m - 1 && b[j0] >= FOB_SOE_DELTA) {
        for (int j = 0; j < K; j++) {
            double eb = exp(-(op->s[j] * b[j0]));
            double z = op->s[j] * wh[j0];
            double c1 = flushed(eb * (wh[j0] * g1(z)));
            double c2 = flushed(eb * (wh[j0] * g2(z)));
            for (int c = 0; c < ch; c++)
                A2[(size_t)j * sch + (size_t)c] += c1 * nodes[(size_t)j0 * sch + (size_t)c] +
                                                   c2 * nodes[(size_t)(j0 + 1) * sch + (size_t)c];
        }
        j0++;
    }
    for (int c = 0; c < ch; c++) {
        double acc = 0.0;
        for (int j = 0; j < K; j++) acc += op->w[j] * A2[(size_t)j * sch + (size_t)c];
        double sa = 0.0, sbb = 0.0;
        for (int k = j0; k < m; k++) {
            double ca, cb;
            rl_weights(b[k], wh[k], op->alpha, &ca, &cb);
            sa += (ca / op->ga) * nodes[(size_t)k * sch + (size_t)c];
            sbb += (cb / op->ga) * nodes[(size_t)(k + 1) * sch + (size_t)c];
        }
        out[c] = acc + sa + sbb;
    }
    memcpy(A2 + (size_t)K * sch, nodes + (size_t)(nn - 2) * sch, sizeof(double) * sch);
    memcpy(A2 + (size_t)(K + 1) * sch, nodes + (size_t)(nn - 1) * sch, sizeof(double) * sch);
    op->po2 = K;
    int nk = m - j0;
    memmove(op->wv2, nodes + (size_t)j0 * sch, sizeof(double) * (size_t)(nk - 1) * sch);
    memmove(op->wh2, wh + j0, sizeof(double) * (size_t)nk);
    op->nw2 = nk;
    op->fast_h2 = (nk == 1 && op->wh2[0] >= FOB_SOE_DELTA) ? op->wh2[0] : 0.0;
    op->n2 = op->n + 1; op->t2 = op->t + h;
}

static void commit_soe(fob_frac *op)
{
    double *tmp;
    tmp = op->A; op->A = op->A2; op->A2 = tmp;
    tmp = op->wh; op->wh = op->wh2; op->wh2 = tmp;
    tmp = op->wv; op->wv = op->wv2; op->wv2 = tmp;
    op->nw = op->nw2;
    op->fast_h = op->fast_h2;
    if (op->engine == ENG_CSOE) {
        tmp = op->xp; op->xp = op->xp2; op->xp2 = tmp;
        op->has_x = 1;
    } else {
        op->po = op->po2;
    }
}

/* ---- the public step / peek */
static void eval_any(fob_frac *op, const double *x, double h, double *out)
{
    switch (op->engine) {
    case ENG_BD: case ENG_TRAP: eval_exact(op, x, h, out); break;
    case ENG_CFULL: case ENG_RFULL: eval_full(op, x, h, out); break;
    case ENG_CSOE: eval_csoe(op, x, h, out); break;
    default: eval_rsoe(op, x, h, out); break;
    }
}

int fob_frac_peek(fob_frac *op, const double *x, double h, double *out, fob_msg *msg)
{
    int st = check_input(op, x, h, msg);
    if (st != FOB_OK) return st;
    eval_any(op, x, h, out);
    op->pend = 0;
    return FOB_OK;
}

int fob_frac_prepare(fob_frac *op, const double *x, double h, double *out, fob_msg *msg)
{
    int st = check_input(op, x, h, msg);
    op->pend = 0;
    if (st != FOB_OK) return st;
    if (is_full(op)) {
        if (!grow_full(op, (size_t)op->n + 1))
            return fob_fail(msg, FOB_ERROR, "fractional operator (%s): out of memory for %ld samples",
                            ENGINE_NAME[op->engine], op->n + 1);
        if (op->n >= 1 && full_uniform_path(op, h)) full_table_extend(op, h, (size_t)op->n);
    } else if (is_soe(op)) {
        if (!grow_window(op, op->nw + 3))
            return fob_fail(msg, FOB_ERROR, "fractional operator (%s): out of memory for a window of %d intervals",
                            ENGINE_NAME[op->engine], op->nw + 1);
    }
    eval_any(op, x, h, out);
    op->pend = 1;
    return FOB_OK;
}

void fob_frac_commit(fob_frac *op)
{
    if (!op->pend) return;
    switch (op->engine) {
    case ENG_BD: case ENG_TRAP: commit_exact(op); break;
    case ENG_CFULL: case ENG_RFULL: commit_full(op); break;
    default: commit_soe(op); break;
    }
    op->n = op->n2;
    op->t = op->t2;
    op->pend = 0;
}

int fob_frac_step(fob_frac *op, const double *x, double h, double *out, fob_msg *msg)
{
    int st = fob_frac_prepare(op, x, h, out, msg);
    if (st == FOB_OK) fob_frac_commit(op);
    return st;
}

/* ---- permute */
static void permute_rows(double *M, size_t rows, int ch, const int *perm, double *tmp)
{
    for (size_t r = 0; r < rows; r++) {
        double *row = M + r * (size_t)ch;
        for (int i = 0; i < ch; i++) tmp[i] = row[perm[i]];
        memcpy(row, tmp, sizeof(double) * (size_t)ch);
    }
}

int fob_frac_permute(fob_frac *op, const int *perm, fob_msg *msg)
{
    int ch = op->ch;
    unsigned char seen[256];
    double tmpbuf[256];
    double *tmp = ch <= 256 ? tmpbuf : malloc(sizeof(double) * (size_t)ch);
    unsigned char *sn = ch <= 256 ? seen : calloc((size_t)ch, 1);
    if (!tmp || !sn) {
        if (tmp != tmpbuf) free(tmp);
        if (sn != seen) free(sn);
        return fob_fail(msg, FOB_ERROR, "permute: out of memory");
    }
    if (ch <= 256) memset(seen, 0, sizeof(seen));
    int ok = 1;
    for (int i = 0; i < ch; i++) {
        if (perm[i] < 0 || perm[i] >= ch || sn[perm[i]]) { ok = 0; break; }
        sn[perm[i]] = 1;
    }
    if (!ok) {
        if (tmp != tmpbuf) free(tmp);
        if (sn != seen) free(sn);
        return fob_fail(msg, FOB_ERROR, "perm is not a permutation of 0..%d", ch - 1);
    }
    op->pend = 0;
    switch (op->engine) {
    case ENG_BD: case ENG_TRAP:
        if (op->n > 0) permute_rows(op->xl, 1, ch, perm, tmp);
        if (op->engine == ENG_TRAP) permute_rows(op->acc, 1, ch, perm, tmp);
        break;
    case ENG_CFULL: case ENG_RFULL:
        permute_rows(op->X, (size_t)op->n, ch, perm, tmp);
        if (op->engine == ENG_CFULL && op->n > 1) permute_rows(op->D + (size_t)ch, (size_t)op->n - 1, ch, perm, tmp);
        break;
    default:
        permute_rows(op->A, (size_t)(op->K + op->aux), ch, perm, tmp);
        if (op->nw > 1) permute_rows(op->wv, (size_t)(op->nw - 1), ch, perm, tmp);
        if (op->engine == ENG_CSOE && op->has_x) permute_rows(op->xp, 1, ch, perm, tmp);
        break;
    }
    if (tmp != tmpbuf) free(tmp);
    if (sn != seen) free(sn);
    return FOB_OK;
}

/* ---- accessors */
int fob_frac_channels(const fob_frac *op) { return op->ch; }
int fob_frac_kind(const fob_frac *op) { return op->kind; }
double fob_frac_alpha(const fob_frac *op) { return op->alpha; }
long fob_frac_samples(const fob_frac *op) { return op->n; }
double fob_frac_elapsed(const fob_frac *op) { return op->t; }
int fob_frac_terms(const fob_frac *op) { return is_soe(op) ? op->K : 0; }
const char *fob_frac_engine(const fob_frac *op) { return ENGINE_NAME[op->engine]; }

int fob_frac_soe_kernel(const fob_frac *op, const double **s, const double **w)
{
    if (!is_soe(op)) {
        *s = *w = NULL;
        return 0;
    }
    *s = op->s;
    *w = op->w;
    return op->K;
}

/* ---- state: tag, kind, engine, channels, K, alpha, n, t, then the engine's data */
static const char FRAC_TAG[8] = {'f', 'o', 'b', 'f', 'r', 'a', 'c', '1'};

static void write_state(const fob_frac *op, fob_writer *w)
{
    int32_t head[4] = {op->kind, op->engine, op->ch, op->K};
    int64_t n = op->n;
    size_t ch = (size_t)op->ch;
    fob_put(w, FRAC_TAG, sizeof(FRAC_TAG));
    fob_put(w, head, sizeof(head));
    FOB_PUT(w, op->alpha);
    FOB_PUT(w, n);
    FOB_PUT(w, op->t);
    if (op->n == 0) return;
    switch (op->engine) {
    case ENG_BD: case ENG_TRAP:
        fob_put(w, op->xl, sizeof(double) * ch);
        if (op->engine == ENG_TRAP) fob_put(w, op->acc, sizeof(double) * ch);
        break;
    case ENG_CFULL: case ENG_RFULL:
        fob_put(w, op->X, sizeof(double) * ch * (size_t)op->n);
        fob_put(w, op->H + 1, sizeof(double) * (size_t)(op->n - 1));
        break;
    default: {
        int32_t win[2] = {op->nw, op->engine == ENG_RSOE ? op->po - op->K : 0};
        fob_put(w, win, sizeof(win));
        fob_put(w, op->A, sizeof(double) * ch * (size_t)(op->K + op->aux));
        fob_put(w, op->wh, sizeof(double) * (size_t)op->nw);
        if (op->nw > 1) fob_put(w, op->wv, sizeof(double) * ch * (size_t)(op->nw - 1));
        if (op->engine == ENG_CSOE) fob_put(w, op->xp, sizeof(double) * ch);
        break;
    }
    }
}

size_t fob_frac_state_size(const fob_frac *op)
{
    fob_writer w = {NULL, 0};
    write_state(op, &w);
    return w.n;
}

void fob_frac_save(const fob_frac *op, fob_writer *w) { write_state(op, w); }

static int all_finite_msg(const double *x, size_t n, const char *what, fob_msg *msg)
{
    for (size_t i = 0; i < n; i++)
        if (!isfinite(x[i])) return fob_fail(msg, FOB_ERROR, "fractional state: %s[%zu] = %g is not finite", what, i, x[i]);
    return FOB_OK;
}

static int all_positive_msg(const double *x, size_t n, const char *what, fob_msg *msg)
{
    for (size_t i = 0; i < n; i++)
        if (!(isfinite(x[i]) && x[i] > 0.0))
            return fob_fail(msg, FOB_ERROR, "fractional state: %s[%zu] = %g is not a step size > 0", what, i, x[i]);
    return FOB_OK;
}

int fob_frac_restore(fob_frac *op, fob_reader *r, fob_msg *msg)
{
    char tag[8];
    int32_t head[4];
    double alpha, t;
    int64_t n64;
    size_t ch = (size_t)op->ch;
    fob_get(r, tag, sizeof(tag));
    fob_get(r, head, sizeof(head));
    FOB_GET(r, alpha);
    FOB_GET(r, n64);
    FOB_GET(r, t);
    if (r->bad || memcmp(tag, FRAC_TAG, sizeof(tag)) != 0)
        return fob_fail(msg, FOB_ERROR, "fractional state: not a fractional operator's state (short blob or wrong tag)");
    if (head[0] != op->kind || head[1] != op->engine || head[2] != op->ch || head[3] != op->K || alpha != op->alpha)
        return fob_fail(msg, FOB_ERROR, "fractional state of another operator (engine %d, %d channels, %d modes, alpha %g) "
                        "given to %s (%d channels, %d modes, alpha %g)", (int)head[1], (int)head[2], (int)head[3], alpha,
                        ENGINE_NAME[op->engine], op->ch, op->K, op->alpha);
    if (n64 < 0 || n64 > (int64_t)1 << 40 || !(isfinite(t) && t >= 0.0))
        return fob_fail(msg, FOB_ERROR, "fractional state: n = %lld, t = %g out of range", (long long)n64, t);
    long n = (long)n64;
    if (n == 0) {
        fob_frac_reset(op);
        return FOB_OK;
    }
    int st = FOB_OK;
    switch (op->engine) {
    case ENG_BD: case ENG_TRAP: {
        /* read into the pending buffers, then swap */
        fob_get(r, op->x2, sizeof(double) * ch);
        if (op->engine == ENG_TRAP) fob_get(r, op->acc2, sizeof(double) * ch);
        if (r->bad) return fob_fail(msg, FOB_ERROR, "fractional state: short blob");
        if ((st = all_finite_msg(op->x2, ch, "x_last", msg)) != FOB_OK) return st;
        if (op->engine == ENG_TRAP && (st = all_finite_msg(op->acc2, ch, "integral", msg)) != FOB_OK) return st;
        fob_frac_reset(op);
        commit_exact(op);
        break;
    }
    case ENG_CFULL: case ENG_RFULL: {
        size_t nx = ch * (size_t)n, nh = (size_t)n - 1;
        if (r->left < sizeof(double) * (nx + nh)) return fob_fail(msg, FOB_ERROR, "fractional state: short blob (%ld samples)", n);
        const double *px = (const double *)(const void *)r->p;
        double *tmpx = malloc(sizeof(double) * (nx + nh + 1));
        if (!tmpx) return fob_fail(msg, FOB_ERROR, "fractional state: out of memory");
        fob_get(r, tmpx, sizeof(double) * (nx + nh));
        (void)px;
        if ((st = all_finite_msg(tmpx, nx, "x", msg)) != FOB_OK || (st = all_positive_msg(tmpx + nx, nh, "h", msg)) != FOB_OK) {
            free(tmpx);
            return st;
        }
        if (!grow_full(op, (size_t)n + 1)) {
            free(tmpx);
            return fob_fail(msg, FOB_ERROR, "fractional state: out of memory for %ld samples", n);
        }
        fob_frac_reset(op);
        memcpy(op->X, tmpx, sizeof(double) * nx);
        memcpy(op->H + 1, tmpx + nx, sizeof(double) * nh);
        free(tmpx);
        if (n >= 2) {
            op->h0 = op->H[1];
            op->uniform = 1;
            for (long k = 1; k < n; k++) if (op->H[k] != op->H[1]) op->uniform = 0;
        }
        if (op->engine == ENG_CFULL)
            for (long k = 1; k < n; k++)
                for (size_t c = 0; c < ch; c++)
                    op->D[(size_t)k * ch + c] = (op->X[(size_t)k * ch + c] - op->X[(size_t)(k - 1) * ch + c]) / op->H[k];
        break;
    }
    default: {
        int32_t win[2];
        FOB_GET(r, win);
        if (r->bad || win[0] < 0 || win[0] > (1 << 28) || (op->engine == ENG_RSOE && win[1] != 0 && win[1] != 1))
            return fob_fail(msg, FOB_ERROR, "fractional state: bad window (%d intervals)", r->bad ? -1 : (int)win[0]);
        if ((n == 1) != (win[0] == 0))
            return fob_fail(msg, FOB_ERROR, "fractional state: a window of %d intervals does not fit n = %ld", (int)win[0], n);
        int nw = win[0];
        size_t rows = (size_t)(op->K + op->aux);
        size_t nold = nw > 1 ? (size_t)(nw - 1) : 0;
        size_t need = rows * ch + (size_t)nw + nold * ch + (op->engine == ENG_CSOE ? ch : 0);
        if (r->left < sizeof(double) * need) return fob_fail(msg, FOB_ERROR, "fractional state: short blob");
        if (!grow_window(op, nw + 3)) return fob_fail(msg, FOB_ERROR, "fractional state: out of memory");
        /* into the pending buffers first (validated), then swapped in */
        fob_get(r, op->A2, sizeof(double) * rows * ch);
        fob_get(r, op->wh2, sizeof(double) * (size_t)nw);
        if (nw > 1) fob_get(r, op->wv2, sizeof(double) * ch * (size_t)(nw - 1));
        if (op->engine == ENG_CSOE) fob_get(r, op->xp2, sizeof(double) * ch);
        if ((st = all_finite_msg(op->A2, rows * ch, "modes", msg)) != FOB_OK ||
            (st = all_positive_msg(op->wh2, (size_t)nw, "window_h", msg)) != FOB_OK ||
            (st = all_finite_msg(op->wv2, ch * nold, "window", msg)) != FOB_OK ||
            (op->engine == ENG_CSOE && (st = all_finite_msg(op->xp2, ch, "x_last", msg)) != FOB_OK))
            return st;
        fob_frac_reset(op);
        op->nw2 = nw;
        op->fast_h2 = (nw == 1 && op->wh2[0] >= FOB_SOE_DELTA) ? op->wh2[0] : 0.0;
        op->po2 = op->K + (op->engine == ENG_RSOE ? win[1] : 0);
        commit_soe(op);
        break;
    }
    }
    op->n = n;
    op->t = t;
    return FOB_OK;
}
