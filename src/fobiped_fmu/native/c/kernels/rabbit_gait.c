/* fob-deps: generated/{robot}.c kernels/robot.c */
/* rabbit_gait.c -- the C twin of fobiped_fmu.blocks.gait.rabbit.RabbitGait (docs/rabbit_gait.md).
 *
 * Sampled block: theta = c . q + c0 (the robot's phase, c and c0 read off fob_robot_phase as
 * phase_coefficients does), s = (theta - theta_plus) / (theta_minus - theta_plus),
 * q_d = h_d(s) (degree-5 Bezier), qdot_d = h_d'(s) / dtheta * theta_dot; beyond
 * [-s_margin, 1 + s_margin] h_d is held at the clipped s and qdot_d = 0; s_phase = s clipped to
 * [0, 1]; stamps segment = impact_count, t_sample = t. Same operations in the same order as the
 * Python's plain-float path (_bernstein, sums left to right from 0), so the outputs are bit-identical.
 *
 * Parameters (RabbitGait FMU ParamSpec order, all Real; the gait is numbers, no file):
 *   preal = {s_margin, alpha[1,1] .. alpha[6,4] (row-major), theta_plus, theta_minus, q_plus[n],
 *   qdot_plus[n]}; the FMU's start values are the packaged gait (gait/data/rabbit_gait.json, the
 *   defaults of RabbitGaitParams), a scenario's gait_file is read into them by the scenario layer.
 *   Checked as RabbitGaitParams checks them (its RANGES, then theta_minus != theta_plus), with
 *   the same messages.
 * Inputs: uint = {impact_count}; ureal = {last_impact_time, q[n], qdot[n]} (last_impact_time is not
 *   used, as in the Python, but a non-finite value is refused like every input).
 * Outputs: yreal = q_d[m], qdot_d[m], theta, s_phase, t_sample; yint = {segment}.
 *
 * Blob: "fob:rabbit_gait" tag (24 bytes), version, n, m, impact_count, then the outputs.
 */
#include "fob_kernel.h"
#include "fob_rabbit_gait.h"
#include "fob_robot.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define RG_TAG "fob:rabbit_gait"
#define RG_TAG_LEN 24
#define RG_VERSION 1
#define RG_DEG FOB_RABBIT_DEGREE
#define RG_M FOB_RABBIT_M
#define RG_N FOB_RABBIT_N

typedef struct rg_out {
    double q_d[RG_M], qdot_d[RG_M], theta, s_phase, t_sample;
    int segment;
} rg_out;

typedef struct rg {
    double p[1 + (RG_DEG + 1) * RG_M + 2 + 2 * RG_N];   /* the parameters as created (rg_tune) */
    double s_margin;
    double c[RG_N], c0;
    double theta_plus, theta_minus, dtheta;
    double h_cols[RG_M][RG_DEG + 1];   /* alpha.T */
    double dh_cols[RG_M][RG_DEG];      /* (deg * diff(alpha)).T */
    double q_plus[RG_N], qdot_plus[RG_N];
    int impact_count;
    rg_out out;
} rg;

static const double BINOM5[6] = {1.0, 5.0, 10.0, 10.0, 5.0, 1.0};
static const double BINOM4[5] = {1.0, 4.0, 6.0, 4.0, 1.0};

/* x as Python's repr prints it: the shortest digits that read back to x, positional for decimal
   exponents -4 .. 15, else d.ddde+XX */
static const char *fmt_num(char *buf, size_t n, double x)
{
    if (isnan(x)) { snprintf(buf, n, "nan"); return buf; }
    if (isinf(x)) { snprintf(buf, n, x > 0 ? "inf" : "-inf"); return buf; }
    int p = 1;
    for (; p < 17; p++) {
        snprintf(buf, n, "%.*e", p - 1, x);
        if (strtod(buf, NULL) == x) break;
    }
    snprintf(buf, n, "%.*e", p - 1, x);
    int e = atoi(strchr(buf, 'e') + 1);
    if (-4 <= e && e < 16) {
        snprintf(buf, n, "%.*f", p - 1 - e > 0 ? p - 1 - e : 0, x);
        if (!strchr(buf, '.')) {
            size_t l = strlen(buf);
            if (l + 2 < n) memcpy(buf + l, ".0", 3);
        }
    } else {   /* 1e+20, 1.5e-05: drop the mantissa's trailing ".0" that %.0e does not write */
        snprintf(buf, n, "%.*e", p - 1, x);
    }
    return buf;
}

/* ---- the block ------------------------------------------------------------------------------- */
/* the parameters: the number of preal and each one's name, range text and meaning
   (RabbitGaitParams.RANGES, blocks.core.Range.check: "{name} = {x!r} is outside {text} ({why})") */
#define RG_NP (1 + (RG_DEG + 1) * RG_M + 2 + 2 * RG_N)
#define P_MARGIN 0
#define P_ALPHA 1
#define P_THETA_PLUS (P_ALPHA + (RG_DEG + 1) * RG_M)
#define P_THETA_MINUS (P_THETA_PLUS + 1)
#define P_Q_PLUS (P_THETA_MINUS + 1)
#define P_QDOT_PLUS (P_Q_PLUS + RG_N)

static void param_name(int i, char *buf, size_t n)
{
    if (i == P_MARGIN) snprintf(buf, n, "s_margin");
    else if (i < P_THETA_PLUS) snprintf(buf, n, "alpha[%d,%d]", (i - P_ALPHA) / RG_M + 1, (i - P_ALPHA) % RG_M + 1);
    else if (i == P_THETA_PLUS) snprintf(buf, n, "theta_plus");
    else if (i == P_THETA_MINUS) snprintf(buf, n, "theta_minus");
    else if (i < P_QDOT_PLUS) snprintf(buf, n, "q_plus[%d]", i - P_Q_PLUS + 1);
    else snprintf(buf, n, "qdot_plus[%d]", i - P_QDOT_PLUS + 1);
}

static int check_params(const double *p, fob_msg *msg)
{
    char name[32], b[32];
    for (int i = 0; i < RG_NP; i++) {
        double x = p[i], lim = i < P_QDOT_PLUS ? 1e3 : 1e4;
        int ok = i == P_MARGIN ? (isfinite(x) && 0.0 <= x && x <= 0.5) : (isfinite(x) && -lim <= x && x <= lim);
        if (ok) continue;
        param_name(i, name, sizeof name);
        if (i == P_MARGIN)
            return fob_fail(msg, FOB_ERROR, "s_margin = %s is outside [0, 0.5] (an extrapolation margin of the phase s)",
                            fmt_num(b, sizeof b, x));
        return fob_fail(msg, FOB_ERROR, "%s = %s is outside %s", name, fmt_num(b, sizeof b, x),
                        i < P_QDOT_PLUS ? "|x| <= 1000 (an angle (rad))" : "|x| <= 10000 (an angular velocity (rad/s))");
    }
    if (!(p[P_THETA_MINUS] != p[P_THETA_PLUS]))
        return fob_fail(msg, FOB_ERROR, "gait data: theta_plus = theta_minus = %s", fmt_num(b, sizeof b, p[P_THETA_PLUS]));
    return FOB_OK;
}

/* _bernstein(s, binom): binom[k] s^k (1 - s)^(deg - k) */
static void bernstein(double s, const double *binom, int deg, double *b)
{
    double t = 1.0 - s, sp[RG_DEG + 1], tp[RG_DEG + 1];
    sp[0] = tp[0] = 1.0;
    for (int k = 1; k <= deg; k++) {
        sp[k] = sp[k - 1] * s;
        tp[k] = tp[k - 1] * t;
    }
    for (int k = 0; k <= deg; k++) b[k] = binom[k] * sp[k] * tp[deg - k];
}

static double dotsum(const double *a, const double *b, int n)
{
    double y = 0.0;
    for (int i = 0; i < n; i++) y += a[i] * b[i];
    return y;
}

/* _evaluate(q, qdot) */
static void rg_evaluate(const rg *g, const double *q, const double *qdot, rg_out *o)
{
    double theta = dotsum(g->c, q, RG_N) + g->c0;
    double theta_dot = dotsum(g->c, qdot, RG_N);
    double s = (theta - g->theta_plus) / g->dtheta;
    double lo = -g->s_margin, hi = 1.0 + g->s_margin;
    double b[RG_DEG + 1];
    if (lo <= s && s <= hi) {
        double db[RG_DEG];
        bernstein(s, BINOM5, RG_DEG, b);
        bernstein(s, BINOM4, RG_DEG - 1, db);
        for (int j = 0; j < RG_M; j++) {
            o->q_d[j] = dotsum(b, g->h_cols[j], RG_DEG + 1);
            o->qdot_d[j] = dotsum(db, g->dh_cols[j], RG_DEG) / g->dtheta * theta_dot;
        }
    } else {
        double x = (lo > s) ? lo : s;
        x = (hi < x) ? hi : x;
        double th = g->theta_plus + x * g->dtheta;
        bernstein((th - g->theta_plus) / g->dtheta, BINOM5, RG_DEG, b);
        for (int j = 0; j < RG_M; j++) {
            o->q_d[j] = dotsum(b, g->h_cols[j], RG_DEG + 1);
            o->qdot_d[j] = 0.0;
        }
    }
    o->theta = theta;
    double sp = (0.0 > s) ? 0.0 : s;
    o->s_phase = (1.0 < sp) ? 1.0 : sp;
}

static void rg_reset(void *self)
{
    rg *g = self;
    g->impact_count = 0;
    rg_evaluate(g, g->q_plus, g->qdot_plus, &g->out);
    g->out.segment = 0;
    g->out.t_sample = 0.0;
}

static int rg_create(void **self, const fob_dims *dims, const double *preal, const int *pint,
                     const char *const *pstr, fob_msg *msg)
{
    (void)pint;
    (void)pstr;
    *self = NULL;
    if (dims->n_preal != RG_NP || dims->n_pint != 0 || dims->n_pstr != 0 || dims->n_ureal != 1 + 2 * RG_N ||
        dims->n_uint != 1 || dims->n_yreal != 2 * RG_M + 3 || dims->n_yint != 1)
        return fob_fail(msg, FOB_ERROR,
                        "rabbit_gait: table mismatch (n_preal %d, n_pint %d, n_pstr %d, n_ureal %d, n_uint %d, "
                        "n_yreal %d, n_yint %d; expected %d, 0, 0, %d, 1, %d, 1)",
                        dims->n_preal, dims->n_pint, dims->n_pstr, dims->n_ureal, dims->n_uint,
                        dims->n_yreal, dims->n_yint, RG_NP, 1 + 2 * RG_N, 2 * RG_M + 3);
    int st = check_params(preal, msg);
    if (st != FOB_OK) return st;
    const fob_robot *r = dims->robot;
    if (!r || r->n != RG_N || r->n_controlled != RG_M)
        return fob_fail(msg, FOB_ERROR, "rabbit_gait: needs a robot with %d coordinates and %d controlled ones (got %s)",
                        RG_N, RG_M, r ? r->name : "none");
    rg *g = calloc(1, sizeof *g);
    if (!g) return fob_fail(msg, FOB_ERROR, "rabbit_gait: out of memory");
    memcpy(g->p, preal, sizeof g->p);
    g->s_margin = preal[P_MARGIN];
    /* phase_coefficients(model): c0 = phase(0), c_i = phase(e_i) - c0 */
    double e[RG_N] = {0.0};
    g->c0 = fob_robot_phase(r, e);
    for (int i = 0; i < RG_N; i++) {
        e[i] = 1.0;
        g->c[i] = fob_robot_phase(r, e) - g->c0;
        e[i] = 0.0;
    }
    g->theta_plus = preal[P_THETA_PLUS];
    g->theta_minus = preal[P_THETA_MINUS];
    g->dtheta = g->theta_minus - g->theta_plus;
    const double *alpha = preal + P_ALPHA;   /* alpha[k][j] = alpha[k * RG_M + j] */
    for (int j = 0; j < RG_M; j++) {
        for (int k = 0; k <= RG_DEG; k++) g->h_cols[j][k] = alpha[k * RG_M + j];
        for (int k = 0; k < RG_DEG; k++)
            g->dh_cols[j][k] = (double)RG_DEG * (alpha[(k + 1) * RG_M + j] - alpha[k * RG_M + j]);
    }
    memcpy(g->q_plus, preal + P_Q_PLUS, sizeof g->q_plus);
    memcpy(g->qdot_plus, preal + P_QDOT_PLUS, sizeof g->qdot_plus);
    rg_reset(g);
    *self = g;
    return FOB_OK;
}

static void rg_destroy(void *self)
{
    free(self);
}

static int rg_tune(void *self, const double *preal, const int *pint, fob_msg *msg)
{
    rg *g = self;
    char b1[32], b2[32], name[32];
    (void)pint;
    int st = check_params(preal, msg);
    if (st != FOB_OK) return st;
    for (int i = 0; i < RG_NP; i++) {
        if (preal[i] == g->p[i]) continue;
        param_name(i, name, sizeof name);
        return fob_fail(msg, FOB_ERROR, "parameter %s = %s cannot be changed after initialisation (fixed; is %s)", name,
                        fmt_num(b1, sizeof b1, preal[i]), fmt_num(b2, sizeof b2, g->p[i]));
    }
    return FOB_OK;
}

/* "non-finite input: q[2] = nan, q[4] = inf" (check_vector's message), FOB_DISCARD */
static int bad_vector(const char *name, const double *x, int n, fob_msg *msg)
{
    char text[FOB_MSG_LEN], b[32];
    size_t used = (size_t)snprintf(text, sizeof text, "non-finite input: ");
    int first = 1;
    for (int i = 0; i < n && used < sizeof text; i++) {
        if (isfinite(x[i])) continue;
        used += (size_t)snprintf(text + used, sizeof text - used, "%s%s[%d] = %s", first ? "" : ", ", name, i + 1,
                                 fmt_num(b, sizeof b, x[i]));
        first = 0;
    }
    return fob_fail(msg, FOB_DISCARD, "%s", text);
}

static int rg_step(void *self, double t, double h, const double *ureal, const int *uint_, fob_msg *msg)
{
    rg *g = self;
    char b1[32];
    if (!isfinite(t)) return fob_fail(msg, FOB_DISCARD, "t = %s is not a finite number", fmt_num(b1, sizeof b1, t));
    if (!(isfinite(h) && h > 0.0))
        return fob_fail(msg, FOB_DISCARD, "h = %s must be a finite number > 0", fmt_num(b1, sizeof b1, h));
    const double *q = ureal + 1, *qdot = ureal + 1 + RG_N;
    if (!fob_all_finite(q, RG_N, NULL)) return bad_vector("q", q, RG_N, msg);
    if (!fob_all_finite(qdot, RG_N, NULL)) return bad_vector("qdot", qdot, RG_N, msg);
    if (!isfinite(ureal[0]))
        return fob_fail(msg, FOB_DISCARD, "non-finite input: last_impact_time = %s", fmt_num(b1, sizeof b1, ureal[0]));
    rg_out o;
    rg_evaluate(g, q, qdot, &o);
    o.segment = uint_[0];
    o.t_sample = t;
    for (int j = 0; j < RG_M; j++) {
        if (!isfinite(o.q_d[j]))
            return fob_fail(msg, FOB_DISCARD, "non-finite output: q_d[%d] = %s", j + 1, fmt_num(b1, sizeof b1, o.q_d[j]));
        if (!isfinite(o.qdot_d[j]))
            return fob_fail(msg, FOB_DISCARD, "non-finite output: qdot_d[%d] = %s", j + 1,
                            fmt_num(b1, sizeof b1, o.qdot_d[j]));
    }
    if (!isfinite(o.theta))
        return fob_fail(msg, FOB_DISCARD, "non-finite output: theta = %s", fmt_num(b1, sizeof b1, o.theta));
    g->impact_count = uint_[0];
    g->out = o;
    return FOB_OK;
}

static void rg_outputs(const void *self, double *yreal, int *yint)
{
    const rg *g = self;
    for (int j = 0; j < RG_M; j++) {
        yreal[j] = g->out.q_d[j];
        yreal[RG_M + j] = g->out.qdot_d[j];
    }
    yreal[2 * RG_M] = g->out.theta;
    yreal[2 * RG_M + 1] = g->out.s_phase;
    yreal[2 * RG_M + 2] = g->out.t_sample;
    yint[0] = g->out.segment;
}

static void rg_write(const rg *g, fob_writer *w)
{
    char tag[RG_TAG_LEN] = RG_TAG;
    int version = RG_VERSION, n = RG_N, m = RG_M;
    fob_put(w, tag, sizeof tag);
    FOB_PUT(w, version);
    FOB_PUT(w, n);
    FOB_PUT(w, m);
    FOB_PUT(w, g->impact_count);
    fob_put(w, g->out.q_d, sizeof g->out.q_d);
    fob_put(w, g->out.qdot_d, sizeof g->out.qdot_d);
    FOB_PUT(w, g->out.theta);
    FOB_PUT(w, g->out.s_phase);
    FOB_PUT(w, g->out.t_sample);
    FOB_PUT(w, g->out.segment);
}

static size_t rg_state_size(const void *self)
{
    fob_writer w = {NULL, 0};
    rg_write(self, &w);
    return w.n;
}

static void rg_save(const void *self, unsigned char *buf)
{
    fob_writer w = {buf, 0};
    rg_write(self, &w);
}

static int rg_restore(void *self, const unsigned char *buf, size_t len, fob_msg *msg)
{
    rg *g = self;
    fob_reader r = {buf, len, 0};
    char tag[RG_TAG_LEN];
    int version = 0, n = 0, m = 0, count = 0;
    rg_out o;
    fob_get(&r, tag, sizeof tag);
    FOB_GET(&r, version);
    if (r.bad || memcmp(tag, RG_TAG, sizeof RG_TAG) != 0)
        return fob_fail(msg, FOB_ERROR, "rabbit_gait state: not a RABBIT gait state blob (%zu bytes)", len);
    if (version != RG_VERSION)
        return fob_fail(msg, FOB_ERROR, "rabbit_gait state: version %d, expected %d", version, RG_VERSION);
    FOB_GET(&r, n);
    FOB_GET(&r, m);
    if (r.bad || n != RG_N || m != RG_M)
        return fob_fail(msg, FOB_ERROR, "rabbit_gait state: n = %d, m = %d, expected %d, %d", n, m, RG_N, RG_M);
    FOB_GET(&r, count);
    fob_get(&r, o.q_d, sizeof o.q_d);
    fob_get(&r, o.qdot_d, sizeof o.qdot_d);
    FOB_GET(&r, o.theta);
    FOB_GET(&r, o.s_phase);
    FOB_GET(&r, o.t_sample);
    FOB_GET(&r, o.segment);
    if (r.bad || r.left != 0)
        return fob_fail(msg, FOB_ERROR, "rabbit_gait state: %zu bytes, expected %zu", len, rg_state_size(g));
    g->impact_count = count;
    g->out = o;
    return FOB_OK;
}

const fob_kernel fob_kernel_rabbit_gait = {
    "gait", 1,
    rg_create, rg_destroy, rg_tune, rg_reset, rg_step, rg_outputs,
    rg_state_size, rg_save, rg_restore,
};
