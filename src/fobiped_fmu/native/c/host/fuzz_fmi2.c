/* fuzz_fmi2.c -- a fuzz target of a native FMU's FMI 2.0 shell and kernel (tests/native/test_fuzz.py).
 *
 * Compiled together with one FMU's own sources (its sources/ folder: fob_fmi2.c, the kernel, model.c),
 * so the GUID and the variable table come from fob_model_this:
 *
 *   libFuzzer:  clang -g -O1 -fsanitize=fuzzer,address,undefined -Isources sources/(*).c fuzz_fmi2.c -lm
 *               ./fuzz_fmi2 -runs=20000 -seed=1
 *   stand-alone (any C99 compiler, e.g. gcc -fsanitize=address,undefined; -DFOB_FUZZ_MAIN):
 *               ./fuzz_fmi2 -gen N SEED      N generated cases (xorshift64 from SEED)
 *               ./fuzz_fmi2 FILE...          each file is one case (a libFuzzer corpus / crash file)
 *
 * One case (the input bytes):
 *   byte 0  how the state blob is made: bits 0-1 kind, bit 2 base blob (0: taken in Step Mode after
 *           5 steps, 1: taken in Instantiated), bits 3-7 unused
 *             kind 0: the input's bytes after the first 3 are the blob, as they are
 *             kind 1: the base blob truncated to (bytes 1-2, u16) mod its length
 *             kind 2: the base blob with bytes overwritten: (offset u16, value u8) triples
 *             kind 3: the base blob with 8-byte words overwritten: (offset u16, double) records,
 *                     the double from the input or a special value (NaN, inf, 1e300, ...)
 *   bytes 1-2  kind 1: the length; else the number of overwrite records (kind 2/3)
 *   then the records (kind 2/3); the rest: (vr u8, value double, selector u8) triples for
 *   fmi2SetReal on any variable (vr mod n_vars + 1: the last one unknown; the value special for
 *   selector mod 8 < 4) then fmi2DoStep (h = 1e-3, or special when the selector's top 3 bits are set).
 * Calls: one instance (made once, 5 steps into Step Mode) set back to that state with
 * fmi2SetFMUstate at the start of every case (which must succeed), fmi2DeSerializeFMUstate; when it is accepted
 * fmi2SetFMUstate and fmi2FreeFMUstate; then the set/step triples. Checks (abort(), which libFuzzer
 * and the test report as a crash): every status in fmi2OK..fmi2Fatal and never fmi2Fatal, a
 * truncated blob never accepted, every Real output finite after an fmi2OK fmi2DoStep.
 */
#include "fmi2Functions.h"
#include "fob_model.h"

#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static unsigned char *base_blob[2];
static size_t base_len[2];
static fmi2Component inst;        /* one instance for every case, set back to base_state first */
static fmi2FMUstate base_state;
static long n_cases, n_accepted, n_set_ok, n_steps_ok, n_steps_other;

static void quiet_logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                         fmi2String message, ...)
{
    (void)env; (void)name; (void)status; (void)category; (void)message;
}

static const fmi2CallbackFunctions CB = {quiet_logger, calloc, free, NULL, NULL};

static void check_status(fmi2Status st, const char *call)
{
    if ((int)st < (int)fmi2OK || (int)st > (int)fmi2Fatal || st == fmi2Fatal) {
        fprintf(stderr, "fuzz_fmi2: %s returned status %d\n", call, (int)st);
        abort();
    }
}

static fmi2Component fresh(int to_step)
{
    fmi2Component c = fmi2Instantiate("fuzz", fmi2CoSimulation, fob_model_this.guid, "", &CB, fmi2False, fmi2False);
    if (!c) {
        fprintf(stderr, "fuzz_fmi2: fmi2Instantiate failed\n");
        abort();
    }
    if (to_step) {
        check_status(fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0), "fmi2SetupExperiment");
        check_status(fmi2EnterInitializationMode(c), "fmi2EnterInitializationMode");
        check_status(fmi2ExitInitializationMode(c), "fmi2ExitInitializationMode");
    }
    return c;
}

static void take_blob(fmi2Component c, int which)
{
    fmi2FMUstate s = NULL;
    size_t n = 0;
    if (fmi2GetFMUstate(c, &s) != fmi2OK || fmi2SerializedFMUstateSize(c, s, &n) != fmi2OK) abort();
    base_blob[which] = malloc(n);
    if (!base_blob[which] || fmi2SerializeFMUstate(c, s, (fmi2Byte *)base_blob[which], n) != fmi2OK) abort();
    base_len[which] = n;
    fmi2FreeFMUstate(c, &s);
}

static void setup_once(void)
{
    if (base_blob[0]) return;
    fmi2Component c = fresh(0);
    take_blob(c, 1);
    fmi2FreeInstance(c);
    inst = fresh(1);
    for (int k = 0; k < 5; k++)
        check_status(fmi2DoStep(inst, k * 1e-3, 1e-3, fmi2True), "fmi2DoStep (setup)");
    take_blob(inst, 0);
    if (fmi2GetFMUstate(inst, &base_state) != fmi2OK) abort();
}

static double special(unsigned char sel, double raw)
{
    static const double S[] = {0.0, -0.0, 1.0, -1.0, 1e300, -1e300, 1e-300, 5e-324, 1e154, 0.5, 2147483648.0};
    switch (sel % 8) {
    case 0: return NAN;
    case 1: return INFINITY;
    case 2: return -INFINITY;
    case 3: return S[(sel / 8) % (sizeof S / sizeof S[0])];
    default: return raw;
    }
}

static double read_double(const uint8_t *p)
{
    double x;
    memcpy(&x, p, sizeof x);
    return x;
}

static void outputs_finite_or_abort(fmi2Component c, double t, double h)
{
    const fob_model *m = &fob_model_this;
    for (int i = 0; i < m->n_vars; i++) {
        const fob_var *v = &m->vars[i];
        if (v->causality != FOB_C_OUTPUT || v->type != FOB_T_REAL) continue;
        fmi2ValueReference vr = (fmi2ValueReference)i;
        double y = 0.0;
        check_status(fmi2GetReal(c, &vr, 1, &y), "fmi2GetReal");
        if (!isfinite(y)) {
            fprintf(stderr, "fuzz_fmi2: fmi2DoStep(t = %.17g, h = %.17g) returned fmi2OK with %s = %g\n", t, h,
                    v->name, y);
            abort();
        }
    }
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    setup_once();
    n_cases++;
    if (size < 3) return 0;
    const int kind = data[0] & 3, which = (data[0] >> 2) & 1;
    const unsigned arg = (unsigned)data[1] | ((unsigned)data[2] << 8);
    size_t pos = 3;
    const unsigned char *base = base_blob[which];
    const size_t blen = base_len[which];
    unsigned char *blob = NULL;
    size_t len = 0;
    int truncated = 0;
    if (kind == 0) {
        len = size - pos;
        blob = malloc(len ? len : 1);
        if (!blob) abort();
        memcpy(blob, data + pos, len);
        pos = size;
    } else if (kind == 1) {
        len = arg % blen;
        truncated = 1;
        blob = malloc(len ? len : 1);
        if (!blob) abort();
        memcpy(blob, base, len);
    } else {
        len = blen;
        blob = malloc(len);
        if (!blob) abort();
        memcpy(blob, base, len);
        const size_t rec = kind == 2 ? 3 : 11;
        for (unsigned r = 0; r < arg && pos + rec <= size; r++, pos += rec) {
            size_t off = ((size_t)data[pos] | ((size_t)data[pos + 1] << 8)) % len;
            if (kind == 2) {
                blob[off] = data[pos + 2];
            } else {
                double x = special(data[pos + 2], read_double(data + pos + 3));
                size_t n = len - off < sizeof x ? len - off : sizeof x;
                memcpy(blob + off, &x, n);
            }
        }
    }
    fmi2Component c = inst;
    if (fmi2SetFMUstate(c, base_state) != fmi2OK) {   /* a state of its own is always taken back */
        fprintf(stderr, "fuzz_fmi2: the base FMU state was refused\n");
        abort();
    }
    fmi2FMUstate s = NULL;
    fmi2Status st = fmi2DeSerializeFMUstate(c, (const fmi2Byte *)blob, len, &s);
    check_status(st, "fmi2DeSerializeFMUstate");
    if (st == fmi2OK) {
        if (truncated) {
            fprintf(stderr, "fuzz_fmi2: a blob truncated to %zu of %zu bytes was accepted\n", len, blen);
            abort();
        }
        n_accepted++;
        st = fmi2SetFMUstate(c, s);
        check_status(st, "fmi2SetFMUstate");
        if (st == fmi2OK) n_set_ok++;
        check_status(fmi2FreeFMUstate(c, &s), "fmi2FreeFMUstate");
    }
    free(blob);
    double t = 5e-3;
    const fob_model *m = &fob_model_this;
    for (int k = 0; k < 64 && pos + 10 <= size; k++, pos += 10) {
        fmi2ValueReference vr = (fmi2ValueReference)(data[pos] % (m->n_vars + 1));   /* n_vars: unknown */
        double x = special(data[pos + 9], read_double(data + pos + 1));
        check_status(fmi2SetReal(c, &vr, 1, &x), "fmi2SetReal");
        /* another step size in 1 of 8 steps (a fractional kernel rebuilds its SOE for each new h: slow) */
        double h = (data[pos + 9] & 0xE0) == 0xE0 ? special(data[pos + 9] >> 1, 1e-3) : 1e-3;
        st = fmi2DoStep(c, t, h, fmi2True);
        check_status(st, "fmi2DoStep");
        if (st == fmi2OK) {
            n_steps_ok++;
            outputs_finite_or_abort(c, t, h);
            if (isfinite(t + h)) t += h;
        } else {
            n_steps_other++;
        }
    }
    for (int k = 0; k < 3; k++) {   /* and a few plain steps from wherever the case left it */
        st = fmi2DoStep(c, t, 1e-3, fmi2True);
        check_status(st, "fmi2DoStep");
        if (st == fmi2OK) {
            n_steps_ok++;
            outputs_finite_or_abort(c, t, 1e-3);
            t += 1e-3;
        }
    }
    return 0;
}

#ifdef FOB_FUZZ_MAIN
static uint64_t rng_state;
static uint64_t xorshift(void)
{
    uint64_t x = rng_state;
    x ^= x << 13;
    x ^= x >> 7;
    x ^= x << 17;
    return rng_state = x;
}

/* a generated case: mostly overwrite records on a valid blob (deep), some raw and truncated blobs */
static size_t generate(uint8_t *buf, size_t cap)
{
    size_t n = 3 + (size_t)(xorshift() % (cap - 3));
    for (size_t i = 0; i < n; i++) buf[i] = (uint8_t)xorshift();
    unsigned kind = (unsigned)(xorshift() % 8);
    kind = kind < 1 ? 0 : kind < 2 ? 1 : kind < 5 ? 2 : 3;
    buf[0] = (uint8_t)((buf[0] & ~3u) | kind);
    if (kind >= 2) {   /* a few records, so most of the blob stays valid */
        unsigned r = 1 + (unsigned)(xorshift() % 4);
        buf[1] = (uint8_t)r;
        buf[2] = 0;
    }
    return n;
}

int main(int argc, char **argv)
{
    if (argc >= 4 && strcmp(argv[1], "-gen") == 0) {
        long count = strtol(argv[2], NULL, 10);
        rng_state = strtoull(argv[3], NULL, 10) * 2654435761u + 88172645463325252ull;
        static uint8_t buf[2048];
        for (long i = 0; i < count; i++) {
            size_t n = generate(buf, sizeof buf);
            LLVMFuzzerTestOneInput(buf, n);
        }
    } else if (argc >= 2) {
        for (int i = 1; i < argc; i++) {
            FILE *f = fopen(argv[i], "rb");
            if (!f) {
                fprintf(stderr, "fuzz_fmi2: cannot open %s\n", argv[i]);
                return 2;
            }
            static uint8_t buf[1 << 20];
            size_t n = fread(buf, 1, sizeof buf, f);
            fclose(f);
            LLVMFuzzerTestOneInput(buf, n);
        }
    } else {
        fprintf(stderr, "usage: fuzz_fmi2 -gen N SEED | fuzz_fmi2 FILE...\n");
        return 2;
    }
    printf("FUZZ_CASES %ld accepted %ld set_ok %ld steps_ok %ld steps_other %ld\n", n_cases, n_accepted, n_set_ok,
           n_steps_ok, n_steps_other);
    fmi2FreeFMUstate(inst, &base_state);
    fmi2FreeInstance(inst);
    free(base_blob[0]);
    free(base_blob[1]);
    return 0;
}
#endif
