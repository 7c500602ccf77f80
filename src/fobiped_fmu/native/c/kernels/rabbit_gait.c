/* fob-deps: generated/{robot}.c kernels/robot.c kernels/rabbit_gait_default.c */
/* rabbit_gait.c -- the C twin of fobiped_fmu.gait.rabbit.RabbitGait (docs/rabbit_gait.md).
 *
 * Sampled block: theta = c . q + c0 (the robot's phase, c and c0 read off fob_robot_phase as
 * phase_coefficients does), s = (theta - theta_plus) / (theta_minus - theta_plus),
 * q_d = h_d(s) (degree-5 Bezier), qdot_d = h_d'(s) / dtheta * theta_dot; beyond
 * [-s_margin, 1 + s_margin] h_d is held at the clipped s and qdot_d = 0; s_phase = s clipped to
 * [0, 1]; stamps segment = impact_count, t_sample = t. Same operations in the same order as the
 * Python's plain-float path (_bernstein, sums left to right from 0), so the outputs are bit-identical.
 *
 * Parameters (RabbitGait FMU ParamSpec order): pstr = {gait_file}, preal = {s_margin}.
 *   gait_file "" (or NULL): the packaged gait, compiled in (fob_rabbit_gait.h, kernels/rabbit_gait_default.c
 *   generated from gait/data/rabbit_gait.json). Otherwise the path of a gait JSON file (the format
 *   scripts/optimize_rabbit_gait.py writes, relative paths from the host's working directory as in
 *   the Python), read once at create with the checks of RabbitGaitData.from_dict: the keys it reads
 *   (alpha, theta_plus, theta_minus, period, speed, step_length, eigenvalue, fixed_point.{q_plus,
 *   qdot_plus, q_minus, qdot_minus}), alpha 6 x 4, theta_minus != theta_plus. Stricter than the
 *   Python: the numbers used must be finite JSON numbers, q_plus and qdot_plus n numbers.
 * Inputs: uint = {impact_count}; ureal = {last_impact_time, q[n], qdot[n]} (last_impact_time is not
 *   used, as in the Python, but a non-finite value is refused like every input).
 * Outputs: yreal = q_d[m], qdot_d[m], theta, s_phase, t_sample; yint = {segment}.
 *
 * Blob: "fob:rabbit_gait" tag (24 bytes), version, n, m, impact_count, then the outputs.
 */
#include "fob_kernel.h"
#include "fob_rabbit_gait.h"
#include "fob_robot.h"

#include <ctype.h>
#include <errno.h>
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
#define RG_MAX_FILE (64L * 1024L * 1024L)

typedef struct rg_out {
    double q_d[RG_M], qdot_d[RG_M], theta, s_phase, t_sample;
    int segment;
} rg_out;

typedef struct rg {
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

/* x as Python's repr would print it (shortest round-trip digits) */
static const char *fmt_num(char *buf, size_t n, double x)
{
    if (isnan(x)) { snprintf(buf, n, "nan"); return buf; }
    if (isinf(x)) { snprintf(buf, n, x > 0 ? "inf" : "-inf"); return buf; }
    for (int p = 1; p <= 17; p++) {
        snprintf(buf, n, "%.*g", p, x);
        if (strtod(buf, NULL) == x) break;
    }
    if (!strpbrk(buf, ".en")) {
        size_t l = strlen(buf);
        if (l + 2 < n) memcpy(buf + l, ".0", 3);
    }
    return buf;
}

/* ---- a small JSON reader (RFC 8259, plus Python's NaN / Infinity / -Infinity) ---------------- */
enum { J_NULL, J_BOOL, J_NUM, J_STR, J_ARR, J_OBJ };

typedef struct jparse { const char *p, *start; const char *err; int depth; } jparse;

static void jws(jparse *j)
{
    while (*j->p == ' ' || *j->p == '\t' || *j->p == '\n' || *j->p == '\r') j->p++;
}

static int jfail(jparse *j, const char *what)
{
    if (!j->err) j->err = what;
    return -1;
}

static int jskip(jparse *j);

/* a string at j->p: skipped; if key != NULL, *match = whether it equals key (escapes decoded
   for the ASCII ones, \\uXXXX compared as the code unit) */
static int jstring(jparse *j, const char *key, int *match)
{
    if (*j->p != '"') return jfail(j, "expected a string");
    j->p++;
    const char *k = key;
    int same = key != NULL;
    for (;;) {
        unsigned char ch = (unsigned char)*j->p;
        if (ch == '\0') return jfail(j, "unterminated string");
        if (ch < 0x20) return jfail(j, "control character in a string");
        j->p++;
        if (ch == '"') break;
        long code = ch;
        if (ch == '\\') {
            char e = *j->p++;
            switch (e) {
            case '"': code = '"'; break;
            case '\\': code = '\\'; break;
            case '/': code = '/'; break;
            case 'b': code = '\b'; break;
            case 'f': code = '\f'; break;
            case 'n': code = '\n'; break;
            case 'r': code = '\r'; break;
            case 't': code = '\t'; break;
            case 'u':
                code = 0;
                for (int i = 0; i < 4; i++) {
                    char hx = *j->p++;
                    if (!isxdigit((unsigned char)hx)) return jfail(j, "bad \\u escape");
                    code = code * 16 + (isdigit((unsigned char)hx) ? hx - '0' : (tolower((unsigned char)hx) - 'a' + 10));
                }
                break;
            default: return jfail(j, "bad escape");
            }
        }
        if (same) {
            if (*k != '\0' && (unsigned char)*k == code) k++;
            else same = 0;
        }
    }
    if (match) *match = same && *k == '\0';
    return J_STR;
}

static int jnumber(jparse *j, double *out)
{
    const char *s = j->p;
    if (strncmp(s, "NaN", 3) == 0) { j->p += 3; if (out) *out = NAN; return J_NUM; }
    if (strncmp(s, "Infinity", 8) == 0) { j->p += 8; if (out) *out = INFINITY; return J_NUM; }
    if (strncmp(s, "-Infinity", 9) == 0) { j->p += 9; if (out) *out = -INFINITY; return J_NUM; }
    const char *p = s;
    if (*p == '-') p++;
    if (*p == '0') p++;
    else if (*p >= '1' && *p <= '9') while (isdigit((unsigned char)*p)) p++;
    else return jfail(j, "expected a value");
    if (*p == '.') {
        p++;
        if (!isdigit((unsigned char)*p)) return jfail(j, "bad number");
        while (isdigit((unsigned char)*p)) p++;
    }
    if (*p == 'e' || *p == 'E') {
        p++;
        if (*p == '+' || *p == '-') p++;
        if (!isdigit((unsigned char)*p)) return jfail(j, "bad number");
        while (isdigit((unsigned char)*p)) p++;
    }
    if (out) {
        /* strtod on a copy of exactly the token (correctly rounded, as Python's float()) */
        size_t len = (size_t)(p - s);
        char small[64], *buf = len < sizeof small ? small : malloc(len + 1);
        if (!buf) return jfail(j, "out of memory");
        memcpy(buf, s, len);
        buf[len] = '\0';
        *out = strtod(buf, NULL);
        if (buf != small) free(buf);
        /* an integer literal is a Python int: float(-0) is 0.0 */
        if (*out == 0.0 && !memchr(s, '.', len) && !memchr(s, 'e', len) && !memchr(s, 'E', len)) *out = 0.0;
    }
    j->p = p;
    return J_NUM;
}

/* skip one value, returning its type (or -1) */
static int jskip(jparse *j)
{
    jws(j);
    char ch = *j->p;
    if (ch == '"') return jstring(j, NULL, NULL);
    if (ch == '{' || ch == '[') {
        if (++j->depth > 200) return jfail(j, "nested too deeply");
        char close = ch == '{' ? '}' : ']';
        j->p++;
        jws(j);
        if (*j->p == close) { j->p++; j->depth--; return ch == '{' ? J_OBJ : J_ARR; }
        for (;;) {
            if (ch == '{') {
                jws(j);
                if (jstring(j, NULL, NULL) < 0) return -1;
                jws(j);
                if (*j->p != ':') return jfail(j, "expected ':'");
                j->p++;
            }
            if (jskip(j) < 0) return -1;
            jws(j);
            if (*j->p == ',') { j->p++; continue; }
            if (*j->p == close) { j->p++; break; }
            return jfail(j, ch == '{' ? "expected ',' or '}'" : "expected ',' or ']'");
        }
        j->depth--;
        return ch == '{' ? J_OBJ : J_ARR;
    }
    if (strncmp(j->p, "true", 4) == 0) { j->p += 4; return J_BOOL; }
    if (strncmp(j->p, "false", 5) == 0) { j->p += 5; return J_BOOL; }
    if (strncmp(j->p, "null", 4) == 0) { j->p += 4; return J_NULL; }
    return jnumber(j, NULL);
}

/* the value of member `key` of the object at obj (a syntactically valid document): a pointer to
   its first character, the last one when the key repeats (json.load keeps the last); NULL if absent */
static const char *jmember(const char *obj, const char *key)
{
    jparse j = {obj, obj, NULL, 0};
    const char *found = NULL;
    jws(&j);
    if (*j.p != '{') return NULL;
    j.p++;
    jws(&j);
    if (*j.p == '}') return NULL;
    for (;;) {
        int match = 0;
        jws(&j);
        if (jstring(&j, key, &match) < 0) return found;
        jws(&j);
        j.p++; /* ':' */
        jws(&j);
        if (match) found = j.p;
        if (jskip(&j) < 0) return found;
        jws(&j);
        if (*j.p == ',') { j.p++; continue; }
        break;
    }
    return found;
}

static int jtype(const char *v)
{
    jparse j = {v, v, NULL, 0};
    return jskip(&j);
}

/* a JSON number at v into *x: 0, or -1 when v is not a number */
static int jnum_at(const char *v, double *x)
{
    jparse j = {v, v, NULL, 0};
    jws(&j);
    char ch = *j.p;
    if (!(ch == '-' || ch == 'N' || ch == 'I' || isdigit((unsigned char)ch))) return -1;
    return jnumber(&j, x) == J_NUM ? 0 : -1;
}

/* an array of numbers at v into x[0..cap): its length (may exceed cap: only cap are stored), or -1
   when v is not an array of numbers */
static int jnum_array(const char *v, double *x, int cap)
{
    jparse j = {v, v, NULL, 0};
    jws(&j);
    if (*j.p != '[') return -1;
    j.p++;
    jws(&j);
    int n = 0;
    if (*j.p == ']') return 0;
    for (;;) {
        jws(&j);
        double d;
        if (jnum_at(j.p, &d) < 0) return -1;
        if (n < cap) x[n] = d;
        n++;
        jskip(&j);
        jws(&j);
        if (*j.p == ',') { j.p++; continue; }
        return n;
    }
}

/* alpha: an array of 6 arrays of 4 numbers. 0, or -1 with the shape found in shape[] (-1: ragged / not numbers) */
static int jalpha(const char *v, double a[RG_DEG + 1][RG_M], int shape[2])
{
    jparse j = {v, v, NULL, 0};
    shape[0] = shape[1] = -1;
    jws(&j);
    if (*j.p != '[') return -1;
    j.p++;
    jws(&j);
    int r = 0, cols = -1, ok = 1;
    if (*j.p != ']') {
        for (;;) {
            jws(&j);
            double row[RG_M];
            int nc = jnum_array(j.p, row, RG_M);
            if (nc < 0) ok = 0;
            else if (cols < 0) cols = nc;
            else if (nc != cols) ok = 0;
            if (ok && r <= RG_DEG && nc == RG_M) memcpy(a[r], row, sizeof row);
            r++;
            jskip(&j);
            jws(&j);
            if (*j.p == ',') { j.p++; continue; }
            break;
        }
    }
    if (!ok) return -1;
    shape[0] = r;
    shape[1] = cols < 0 ? 0 : cols;
    return (r == RG_DEG + 1 && cols == RG_M) ? 0 : -1;
}

/* ---- the gait file --------------------------------------------------------------------------- */
typedef struct rg_data {
    double alpha[RG_DEG + 1][RG_M], theta_plus, theta_minus, q_plus[RG_N], qdot_plus[RG_N];
} rg_data;

static int read_file(const char *path, char **text, fob_msg *msg)
{
    errno = 0;
    FILE *f = fopen(path, "rb");
    if (!f) {
        int e = errno;
        return fob_fail(msg, FOB_ERROR, "gait_file = '%s' cannot be read: [Errno %d] %s: '%s'", path, e,
                        strerror(e), path);
    }
    size_t cap = 65536, len = 0;
    char *buf = malloc(cap + 1);
    if (!buf) {
        fclose(f);
        return fob_fail(msg, FOB_ERROR, "gait_file = '%s': out of memory", path);
    }
    for (;;) {
        size_t got = fread(buf + len, 1, cap - len, f);
        len += got;
        if (len < cap) break;
        if ((long)cap >= RG_MAX_FILE) {
            free(buf);
            fclose(f);
            return fob_fail(msg, FOB_ERROR, "gait_file = '%s' is larger than %ld bytes", path, RG_MAX_FILE);
        }
        char *nb = realloc(buf, cap * 2 + 1);
        if (!nb) {
            free(buf);
            fclose(f);
            return fob_fail(msg, FOB_ERROR, "gait_file = '%s': out of memory", path);
        }
        buf = nb;
        cap *= 2;
    }
    int err = ferror(f);
    fclose(f);
    if (err) {
        free(buf);
        return fob_fail(msg, FOB_ERROR, "gait_file = '%s' cannot be read: read error", path);
    }
    if (memchr(buf, '\0', len)) {
        free(buf);
        return fob_fail(msg, FOB_ERROR, "gait_file = '%s' is not a JSON text (NUL byte)", path);
    }
    buf[len] = '\0';
    *text = buf;
    return FOB_OK;
}

/* RabbitGaitData.from_dict on the parsed file (the keys in its order) */
static int parse_gait(const char *path, const char *text, rg_data *d, fob_msg *msg)
{
    jparse j = {text, text, NULL, 0};
    int top = jskip(&j);
    if (top >= 0) {
        jws(&j);
        if (*j.p != '\0') top = jfail(&j, "extra data");
    }
    if (top < 0)
        return fob_fail(msg, FOB_ERROR, "gait_file = '%s' is not valid JSON: %s (char %ld)", path, j.err,
                        (long)(j.p - text));
    if (top != J_OBJ)
        return fob_fail(msg, FOB_ERROR, "gait_file = '%s': the JSON text is not an object", path);
    static const char *const scalars[] = {"theta_plus", "theta_minus", "period", "speed", "step_length",
                                          "eigenvalue"};
    static const char *const fp_keys[] = {"q_plus", "qdot_plus", "q_minus", "qdot_minus"};
    const char *fp = jmember(text, "fixed_point");
    if (!fp) return fob_fail(msg, FOB_ERROR, "gait data: missing key 'fixed_point'");
    const char *alpha = jmember(text, "alpha");
    if (!alpha) return fob_fail(msg, FOB_ERROR, "gait data: missing key 'alpha'");
    double sv[6];
    const char *sval[6];
    for (int i = 0; i < 6; i++) {
        sval[i] = jmember(text, scalars[i]);
        if (!sval[i]) return fob_fail(msg, FOB_ERROR, "gait data: missing key '%s'", scalars[i]);
    }
    if (jtype(fp) != J_OBJ) return fob_fail(msg, FOB_ERROR, "gait data: fixed_point is not an object");
    const char *fv[4];
    for (int i = 0; i < 4; i++) {
        fv[i] = jmember(fp, fp_keys[i]);
        if (!fv[i]) return fob_fail(msg, FOB_ERROR, "gait data: missing key '%s'", fp_keys[i]);
    }
    /* values: alpha first (as from_dict converts it), then the scalars, then the fixed point */
    int shape[2];
    double a[RG_DEG + 1][RG_M];
    if (jalpha(alpha, a, shape) < 0) {
        if (shape[0] < 0)
            return fob_fail(msg, FOB_ERROR, "gait data: alpha is not an array of rows of numbers");
        return fob_fail(msg, FOB_ERROR, "gait data: alpha has shape (%d, %d), expected (%d, %d)", shape[0], shape[1],
                        RG_DEG + 1, RG_M);
    }
    for (int i = 0; i < 6; i++)
        if (jnum_at(sval[i], &sv[i]) < 0)
            return fob_fail(msg, FOB_ERROR, "gait data: %s is not a number", scalars[i]);
    double qp[RG_N], qdp[RG_N], tmp[1];
    int nq = jnum_array(fv[0], qp, RG_N), nqd = jnum_array(fv[1], qdp, RG_N);
    if (nq != RG_N) return fob_fail(msg, FOB_ERROR, "gait data: q_plus is not an array of %d numbers", RG_N);
    if (nqd != RG_N) return fob_fail(msg, FOB_ERROR, "gait data: qdot_plus is not an array of %d numbers", RG_N);
    for (int i = 2; i < 4; i++)
        if (jnum_array(fv[i], tmp, 0) < 0)
            return fob_fail(msg, FOB_ERROR, "gait data: %s is not an array of numbers", fp_keys[i]);
    if (!(sv[1] != sv[0])) {
        char b[32];
        return fob_fail(msg, FOB_ERROR, "gait data: theta_plus = theta_minus = %s", fmt_num(b, sizeof b, sv[0]));
    }
    /* stricter than the Python: the numbers the block uses are finite */
    for (int r = 0; r <= RG_DEG; r++)
        for (int c = 0; c < RG_M; c++)
            if (!isfinite(a[r][c]))
                return fob_fail(msg, FOB_ERROR, "gait data: alpha[%d][%d] = %g is not finite", r, c, a[r][c]);
    for (int i = 0; i < 2; i++)
        if (!isfinite(sv[i])) return fob_fail(msg, FOB_ERROR, "gait data: %s = %g is not finite", scalars[i], sv[i]);
    for (int i = 0; i < RG_N; i++)
        if (!isfinite(qp[i]) || !isfinite(qdp[i]))
            return fob_fail(msg, FOB_ERROR, "gait data: fixed_point q_plus / qdot_plus [%d] is not finite", i);
    memcpy(d->alpha, a, sizeof a);
    d->theta_plus = sv[0];
    d->theta_minus = sv[1];
    memcpy(d->q_plus, qp, sizeof qp);
    memcpy(d->qdot_plus, qdp, sizeof qdp);
    return FOB_OK;
}

static int load_gait(const char *path, rg_data *d, fob_msg *msg)
{
    if (!path || !*path) {
        const fob_rabbit_gait_data *g = &fob_rabbit_gait_default;
        memcpy(d->alpha, g->alpha, sizeof d->alpha);
        d->theta_plus = g->theta_plus;
        d->theta_minus = g->theta_minus;
        memcpy(d->q_plus, g->q_plus, sizeof d->q_plus);
        memcpy(d->qdot_plus, g->qdot_plus, sizeof d->qdot_plus);
        return FOB_OK;
    }
    char *text = NULL;
    int st = read_file(path, &text, msg);
    if (st != FOB_OK) return st;
    st = parse_gait(path, text, d, msg);
    free(text);
    return st;
}

/* ---- the block ------------------------------------------------------------------------------- */
static int check_margin(double s_margin, fob_msg *msg)
{
    char b[32];
    if (!(isfinite(s_margin) && 0.0 <= s_margin && s_margin <= 0.5))
        return fob_fail(msg, FOB_ERROR, "s_margin = %s is outside [0, 0.5]", fmt_num(b, sizeof b, s_margin));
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
    *self = NULL;
    if (dims->n_preal != 1 || dims->n_pint != 0 || dims->n_pstr != 1 || dims->n_ureal != 1 + 2 * RG_N ||
        dims->n_uint != 1 || dims->n_yreal != 2 * RG_M + 3 || dims->n_yint != 1)
        return fob_fail(msg, FOB_ERROR,
                        "rabbit_gait: table mismatch (n_preal %d, n_pint %d, n_pstr %d, n_ureal %d, n_uint %d, "
                        "n_yreal %d, n_yint %d; expected 1, 0, 1, %d, 1, %d, 1)",
                        dims->n_preal, dims->n_pint, dims->n_pstr, dims->n_ureal, dims->n_uint,
                        dims->n_yreal, dims->n_yint, 1 + 2 * RG_N, 2 * RG_M + 3);
    int st = check_margin(preal[0], msg);
    if (st != FOB_OK) return st;
    const fob_robot *r = dims->robot;
    if (!r || r->n != RG_N || r->n_controlled != RG_M)
        return fob_fail(msg, FOB_ERROR, "rabbit_gait: needs a robot with %d coordinates and %d controlled ones (got %s)",
                        RG_N, RG_M, r ? r->name : "none");
    rg_data d;
    memset(&d, 0, sizeof d);
    st = load_gait(pstr ? pstr[0] : NULL, &d, msg);
    if (st != FOB_OK) return st;
    rg *g = calloc(1, sizeof *g);
    if (!g) return fob_fail(msg, FOB_ERROR, "rabbit_gait: out of memory");
    g->s_margin = preal[0];
    /* phase_coefficients(model): c0 = phase(0), c_i = phase(e_i) - c0 */
    double e[RG_N] = {0.0};
    g->c0 = fob_robot_phase(r, e);
    for (int i = 0; i < RG_N; i++) {
        e[i] = 1.0;
        g->c[i] = fob_robot_phase(r, e) - g->c0;
        e[i] = 0.0;
    }
    g->theta_plus = d.theta_plus;
    g->theta_minus = d.theta_minus;
    g->dtheta = d.theta_minus - d.theta_plus;
    for (int j = 0; j < RG_M; j++) {
        for (int k = 0; k <= RG_DEG; k++) g->h_cols[j][k] = d.alpha[k][j];
        for (int k = 0; k < RG_DEG; k++) g->dh_cols[j][k] = (double)RG_DEG * (d.alpha[k + 1][j] - d.alpha[k][j]);
    }
    memcpy(g->q_plus, d.q_plus, sizeof g->q_plus);
    memcpy(g->qdot_plus, d.qdot_plus, sizeof g->qdot_plus);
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
    char b1[32], b2[32];
    (void)pint;
    int st = check_margin(preal[0], msg);
    if (st != FOB_OK) return st;
    if (!(preal[0] == g->s_margin))
        return fob_fail(msg, FOB_ERROR, "parameter s_margin = %s cannot be changed after initialisation (fixed; is %s)",
                        fmt_num(b1, sizeof b1, preal[0]), fmt_num(b2, sizeof b2, g->s_margin));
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
