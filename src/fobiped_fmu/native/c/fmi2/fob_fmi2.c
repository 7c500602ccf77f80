/* fob_fmi2.c -- the one FMI 2.0 co-simulation shell of every native fobiped FMU.
 *
 * The block is a kernel (fob_kernel.h); the FMU's variables come from its model.c table
 * (fob_model.h). Semantics are those of the pythonfmu FMUs (fobiped_fmu.fmi.base):
 *
 *  - modes: Instantiated -> (fmi2SetupExperiment) -> fmi2EnterInitializationMode -> Initialization
 *    Mode -> fmi2ExitInitializationMode -> Step Mode -> fmi2Terminate -> Terminated; fmi2Reset from
 *    any mode back to Instantiated. A call in the wrong mode is fmi2Error with a log naming the
 *    call and the mode; nothing changes.
 *  - parameters are held in the flat arrays of fob_kernel.h; the kernel is (re)created from them
 *    when they differ from the ones it was made with (Initialization Mode, exit), a tunable one
 *    changed in Step Mode is handed to kernel->tune before the next step (refused: fmi2Error, the
 *    previous values restored); a fixed one may only be "set" to the value it holds after
 *    initialisation; outputs are never set targets.
 *  - the Real accessors also serve Integer and Boolean scalars (an integral Real within int range
 *    for an Integer, x != 0 for a Boolean), as the pythonfmu base does.
 *  - outputs in Initialization Mode: an integrating block's kernel outputs after create; a sampled
 *    block's step at t0 with h = init_step (1 ms) from the inputs set so far, state saved and
 *    restored (core.evaluate).
 *  - ranges: every input and parameter row of the model table may carry its valid range (Port.range /
 *    ParamSpec.range, blocks.core.Range). A parameter or an Integer input set outside it is fmi2Error
 *    naming variable, value and range, the value not taken (Integer variables through either
 *    accessor; a Real parameter without a range must still be finite). A Real input is taken
 *    whatever its value, as the pythonfmu kind takes it, and a non-finite or out-of-range one is
 *    refused by the step (fmi2Discard naming it): the host may correct it and step again.
 *  - fmi2DoStep: every Real input is checked first (non-finite or outside its range, used by this
 *    step or not: fmi2Discard naming each); then the kernel's state bytes are saved (a buffer kept
 *    by the instance), kernel->step runs and every Real output is checked. A step that fails
 *    (FOB_DISCARD -> fmi2Discard, FOB_ERROR -> fmi2Error, the kernel's message logged) or gives a
 *    non-finite output (fmi2Discard naming it) is rolled back to the saved bytes: outputs and state
 *    as before the call, so the instance steps again as soon as its inputs and parameters are valid.
 *    Only a rollback that the kernel refuses (a kernel bug) leaves steps refused until fmi2Reset or
 *    fmi2SetFMUstate.
 *  - FMU state: every array, the mode and the kernel's bytes; serialised as a header (magic, format
 *    version, GUID, counts) followed by those; a malformed blob or one of another FMU is fmi2Error
 *    and the current state is kept.
 *  - every entry point looks the instance up in a process-wide registry of live instances (and FMU
 *    states) before reading it: a call on a NULL, foreign or freed instance, a second
 *    fmi2FreeInstance, a freed FMU state set or freed again, is reported on stderr (one line naming
 *    the call) and returns fmi2Error, never a crash.
 *
 * Model Exchange (FMUs whose model.c names a fob_me_kernel, fob_me.h: the plants): an instance made
 * with fmi2ModelExchange goes Instantiated -> Initialization Mode -> (fmi2ExitInitializationMode)
 * Event Mode <-> Continuous-Time Mode (fmi2EnterContinuousTimeMode, fmi2EnterEventMode) ->
 * Terminated. fmi2SetTime / fmi2SetContinuousStates give the kernel t and x (x only in
 * Continuous-Time Mode; a non-finite x is fmi2Error naming the element, x kept); fmi2GetDerivatives,
 * fmi2GetEventIndicators, fmi2GetContinuousStates, fmi2GetNominalsOfContinuousStates read it
 * (a non-finite input at fmi2GetDerivatives: fmi2Discard naming it, as fmi2DoStep does);
 * fmi2NewDiscreteStates is the kernel's event update (the plant's impact map and fall test; a fall
 * is a warning naming the reason and terminateSimulation). Outputs and der(x) variables are
 * functions of (x, inputs) read when the host asks; discrete states change only in
 * fmi2NewDiscreteStates. last_time holds the ME instance's current time. Co-simulation calls on an
 * ME instance and ME calls on a co-simulation instance are fmi2Error.
 *
 * Memory: all allocation happens in fmi2Instantiate, parameter changes, the FMU-state functions and
 * the Initialization-Mode evaluation of a sampled block; fmi2DoStep allocates only its rollback
 * buffer (at the first step, and again when the kernel's state grows: a full-memory fractional
 * operator), the get/set calls nothing. The one global is the registry of live instances and FMU
 * states (mutex-protected): many instances per process, from any threads.
 */
#include "fmi2Functions.h"
#include "fob_model.h"

#include <limits.h>
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define INST_MAGIC 0x46424932u   /* "FBI2" */
#define STATE_MAGIC 0x46425332u  /* "FBS2" */
#define BLOB_MAGIC "FOBFMU2"     /* 8 bytes with the NUL */
#define BLOB_VERSION 1u

enum { ST_INSTANTIATED = 0, ST_INIT = 1, ST_STEP = 2, ST_TERMINATED = 3, ST_EVENT = 4, ST_CONT = 5 };
static const char *const MODE_NAME[] = {"Instantiated", "Initialization Mode", "Step Mode", "Terminated",
                                        "Event Mode", "Continuous-Time Mode"};
/* initialised: Step Mode (co-simulation), Event or Continuous-Time Mode (Model Exchange) */
#define RUNNING(mode) ((mode) == ST_STEP || (mode) == ST_EVENT || (mode) == ST_CONT)

typedef struct arrays {
    double *preal;
    int *pint;
    char **pstr;
} params_t;

typedef struct inst {
    unsigned magic;
    const fob_model *m;
    char *name;
    fmi2CallbackLogger logger;
    fmi2ComponentEnvironment env;
    int logging_on;
    int mode;
    int failed;          /* a step failed inside the kernel: steps refused until reset / set state */
    int params_dirty;    /* a tunable parameter changed in Step Mode: tune before the next step */
    int init_dirty;      /* Initialization Mode: outputs to be recomputed before the next get */
    int fallen_logged;
    int me;              /* instantiated as fmi2ModelExchange */
    int y_dirty;         /* Model Exchange: x or the state changed, outputs to be read from the kernel */
    double *dx;          /* Model Exchange scratch: n_x derivatives */
    double *ytry;        /* fmi2DoStep: the step's outputs, taken only when every Real one is finite */
    int *yitry;
    unsigned char *snap; /* fmi2DoStep: the kernel's state before the step (rollback), snap_cap bytes */
    size_t snap_cap;
    double start_time;
    double last_time;    /* end of the last successful step (Model Exchange: the time set) */
    params_t p;          /* the parameters as set */
    params_t kp;         /* the parameters the kernel was created / tuned with */
    double *ureal, *yreal;
    int *uint_, *yint;
    void *k;
    fob_msg msg;
} inst;

typedef struct fstate {
    unsigned magic;
    const fob_model *m;
    int mode, failed, fallen_logged;
    double start_time, last_time;
    params_t p, kp;
    double *ureal, *yreal;
    int *uint_, *yint;
    size_t kn;
    unsigned char *kblob;
} fstate;

/* ---------------------------------------------------------------------------------- helpers -- */
static char *dup_str(const char *s)
{
    size_t n = strlen(s ? s : "");
    char *d = malloc(n + 1);
    if (d) memcpy(d, s ? s : "", n + 1);
    return d;
}

static void *alloc0(size_t n, size_t size)
{
    return calloc(n ? n : 1, size);
}

/* the shortest %g form that reads back as x (Python's repr), into buf[32] */
typedef struct num { char s[32]; } num;
static num fmt(double x)
{
    num n;
    for (int prec = 15; prec <= 17; prec++) {
        snprintf(n.s, sizeof n.s, "%.*g", prec, x);
        if (strtod(n.s, NULL) == x || x != x) break;
    }
    return n;
}

static void log_msg(const inst *I, fmi2Status status, const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 3, 4)))
#endif
    ;

static void log_msg(const inst *I, fmi2Status status, const char *fmt, ...)
{
    if (!I->logger) return;
    if (status == fmi2OK && !I->logging_on) return;
    char text[1200], esc[2400];
    int n = snprintf(text, sizeof text, "%s (%s) ", I->m->model_identifier, I->name);
    if (n < 0) n = 0;
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(text + n, sizeof text - (size_t)n, fmt, ap);
    va_end(ap);
    /* the logger takes a printf format: escape '%' */
    size_t j = 0;
    for (size_t i = 0; text[i] && j + 2 < sizeof esc; i++) {
        if (text[i] == '%') esc[j++] = '%';
        esc[j++] = text[i];
    }
    esc[j] = '\0';
    const char *cat = status == fmi2Warning ? "logStatusWarning"
                      : status == fmi2Discard ? "logStatusDiscard"
                      : status == fmi2Error ? "logStatusError"
                      : status == fmi2Fatal ? "logStatusFatal" : "logAll";
    I->logger(I->env, I->name, status, cat, esc);
}

/* ------------------------------------------------------------- the live-object registry -- */
/* Every instance made by fmi2Instantiate and every FMU state made by this library is in a
   process-wide set (a mutex-protected array of pointers) from its creation to its free; every entry
   point looks its fmi2Component (and any FMU state it is given) up there before dereferencing it.
   So a call on a NULL, foreign or freed instance, a second fmi2FreeInstance, a freed FMU state
   set or freed again is an error message on stderr naming the call (there is no logger left to
   write to) and fmi2Error, never a read of freed memory. (A freed block reused by a new instance
   at the same address is that new, live instance.) */
#if defined(_WIN32)
#include <windows.h>
static SRWLOCK reg_mu = SRWLOCK_INIT;
#define REG_LOCK() AcquireSRWLockExclusive(&reg_mu)
#define REG_UNLOCK() ReleaseSRWLockExclusive(&reg_mu)
#else
#include <pthread.h>
static pthread_mutex_t reg_mu = PTHREAD_MUTEX_INITIALIZER;
#define REG_LOCK() pthread_mutex_lock(&reg_mu)
#define REG_UNLOCK() pthread_mutex_unlock(&reg_mu)
#endif

typedef struct registry { const void **p; size_t n, cap; } registry;
static registry live_insts, live_states;

static int reg_add(registry *r, const void *x)
{
    int ok = 1;
    REG_LOCK();
    if (r->n == r->cap) {
        size_t cap = r->cap ? 2 * r->cap : 16;
        const void **p = realloc((void *)r->p, cap * sizeof *p);
        if (p) {
            r->p = p;
            r->cap = cap;
        } else
            ok = 0;
    }
    if (ok) r->p[r->n++] = x;
    REG_UNLOCK();
    return ok;
}

/* 1 if x was live (and is now removed) */
static int reg_remove(registry *r, const void *x)
{
    int found = 0;
    REG_LOCK();
    for (size_t i = r->n; i-- > 0;)
        if (r->p[i] == x) {
            r->p[i] = r->p[--r->n];
            found = 1;
            break;
        }
    if (r->n == 0) {   /* nothing live: the array goes too (no block left when the library is unloaded) */
        free((void *)r->p);
        r->p = NULL;
        r->cap = 0;
    }
    REG_UNLOCK();
    return found;
}

static int reg_has(registry *r, const void *x)
{
    int found = 0;
    if (!x) return 0;
    REG_LOCK();
    for (size_t i = r->n; i-- > 0;)
        if (r->p[i] == x) {
            found = 1;
            break;
        }
    REG_UNLOCK();
    return found;
}

static void report_dead(const char *call, const void *c)
{
    fprintf(stderr, "fobiped native FMU %s: %s called on %s (%p): fmi2Error\n", fob_model_this.model_identifier,
            call, c ? "an unknown or freed instance" : "a NULL instance", c);
    fflush(stderr);
}

static int alive(const inst *I, const char *call)
{
    if (!reg_has(&live_insts, I) || I->magic != INST_MAGIC) {
        report_dead(call, I);
        return 0;
    }
    return 1;
}

/* every entry point starts with this: the instance looked up in the registry before it is read */
#define INSTANCE(c, call, ret)            \
    inst *I = (inst *)(c);                \
    if (!alive(I, call)) return ret

static int in_mode(inst *I, const char *call, int ok_mask)
{
    if (ok_mask & (1 << I->mode)) return 1;
    const char *hint = "";
    if (I->me && ok_mask == (1 << ST_STEP)) hint = " (a Model Exchange instance: co-simulation calls are refused)";
    else if ((ok_mask & (1 << ST_INIT)) && I->mode == ST_INSTANTIATED) hint = " (call fmi2EnterInitializationMode first)";
    else if ((ok_mask & (1 << ST_STEP)) && I->mode < ST_STEP) hint = " (call fmi2ExitInitializationMode first)";
    else if (I->mode == ST_TERMINATED) hint = " (fmi2Reset or fmi2FreeInstance only)";
    log_msg(I, fmi2Error, "%s: not allowed in %s%s", call, MODE_NAME[I->mode], hint);
    return 0;
}
#define M_INST (1 << ST_INSTANTIATED)
#define M_INIT (1 << ST_INIT)
#define M_STEP (1 << ST_STEP)
#define M_TERM (1 << ST_TERMINATED)
#define M_EVENT (1 << ST_EVENT)
#define M_CONT (1 << ST_CONT)
#define M_ANY (M_INST | M_INIT | M_STEP | M_TERM | M_EVENT | M_CONT)

static void free_params(params_t *p, int n_pstr)
{
    if (p->pstr)
        for (int i = 0; i < n_pstr; i++) free(p->pstr[i]);
    free(p->preal);
    free(p->pint);
    free(p->pstr);
    p->preal = NULL;
    p->pint = NULL;
    p->pstr = NULL;
}

static int alloc_params(params_t *p, const fob_model *m)
{
    p->preal = alloc0((size_t)m->n_preal, sizeof(double));
    p->pint = alloc0((size_t)m->n_pint, sizeof(int));
    p->pstr = alloc0((size_t)m->n_pstr, sizeof(char *));
    return p->preal && p->pint && p->pstr;
}

/* dst := src (dst allocated); 0 on allocation failure (dst keeps what was copied, freeable) */
static int copy_params(params_t *dst, const params_t *src, const fob_model *m)
{
    memcpy(dst->preal, src->preal, sizeof(double) * (size_t)m->n_preal);
    memcpy(dst->pint, src->pint, sizeof(int) * (size_t)m->n_pint);
    for (int i = 0; i < m->n_pstr; i++) {
        char *s = dup_str(src->pstr[i]);
        if (!s) return 0;
        free(dst->pstr[i]);
        dst->pstr[i] = s;
    }
    return 1;
}

static int same_params(const params_t *a, const params_t *b, const fob_model *m)
{
    for (int i = 0; i < m->n_preal; i++)
        if (!(a->preal[i] == b->preal[i]) && !(a->preal[i] != a->preal[i] && b->preal[i] != b->preal[i]))
            return 0;
    if (memcmp(a->pint, b->pint, sizeof(int) * (size_t)m->n_pint) != 0) return 0;
    for (int i = 0; i < m->n_pstr; i++)
        if (strcmp(a->pstr[i], b->pstr[i]) != 0) return 0;
    return 1;
}

static fob_dims dims_of(const fob_model *m)
{
    fob_dims d;
    d.robot = m->robot;
    d.n_preal = m->n_preal;
    d.n_pint = m->n_pint;
    d.n_pstr = m->n_pstr;
    d.n_ureal = m->n_ureal;
    d.n_uint = m->n_uint;
    d.n_yreal = m->n_yreal;
    d.n_yint = m->n_yint;
    return d;
}

static int kernel_create(inst *I, const params_t *p, void **out)
{
    fob_dims d = dims_of(I->m);
    I->msg.text[0] = '\0';
    *out = NULL;
    int st = I->m->kernel->create(out, &d, p->preal, p->pint, (const char *const *)p->pstr, &I->msg);
    if (st != FOB_OK || !*out) {
        if (*out) I->m->kernel->destroy(*out);
        *out = NULL;
        return st == FOB_OK ? FOB_ERROR : st;
    }
    return FOB_OK;
}

/* the kernel for the parameters as set: re-created when they differ from the kernel's (the old
   one kept on failure, message in I->msg); with `fresh`, an unchanged kernel is reset */
static int ensure_kernel(inst *I, int fresh)
{
    if (I->k && same_params(&I->p, &I->kp, I->m)) {
        if (fresh) I->m->kernel->reset(I->k);
        return FOB_OK;
    }
    void *k;
    int st = kernel_create(I, &I->p, &k);
    if (st != FOB_OK) return st;
    if (!copy_params(&I->kp, &I->p, I->m)) {
        I->m->kernel->destroy(k);
        snprintf(I->msg.text, FOB_MSG_LEN, "out of memory");
        return FOB_ERROR;
    }
    if (I->k) I->m->kernel->destroy(I->k);
    I->k = k;
    return FOB_OK;
}

static void read_outputs(inst *I)
{
    I->m->kernel->outputs(I->k, I->yreal, I->yint);
}

/* Initialization Mode outputs (see the header). at_exit: a kernel that cannot be made is an error
   (returned), else a warning and the previous values stay. */
static int initial_outputs(inst *I, const char *call, int at_exit)
{
    I->init_dirty = 0;
    int st = ensure_kernel(I, at_exit);
    if (st != FOB_OK) {
        if (at_exit) {
            log_msg(I, fmi2Error, "%s: %s", call, I->msg.text);
            return FOB_ERROR;
        }
        log_msg(I, fmi2Warning, "%s: initial outputs not computed: %s", call, I->msg.text);
        return FOB_OK;
    }
    if (!I->m->kernel->sampled) {
        read_outputs(I);
        return FOB_OK;
    }
    const fob_kernel *K = I->m->kernel;
    size_t n = K->state_size(I->k);
    unsigned char *buf = malloc(n ? n : 1);
    if (!buf) {
        log_msg(I, fmi2Warning, "%s: initial outputs not computed: out of memory", call);
        return FOB_OK;
    }
    K->save(I->k, buf);
    st = K->step(I->k, I->start_time, I->m->init_step, I->ureal, I->uint_, &I->msg);
    if (st == FOB_OK)
        read_outputs(I);
    else
        log_msg(I, fmi2Warning, "%s: initial outputs not computed: %s", call, I->msg.text);
    if (K->restore(I->k, buf, n, &I->msg) != FOB_OK) {   /* cannot happen with a sound kernel */
        log_msg(I, fmi2Error, "%s: kernel state not restored after the initial evaluation: %s", call, I->msg.text);
        free(buf);
        return FOB_ERROR;
    }
    free(buf);
    return FOB_OK;
}

static void load_starts(inst *I)
{
    const fob_model *m = I->m;
    for (int i = 0; i < m->n_vars; i++) {
        const fob_var *v = &m->vars[i];
        switch (v->store) {
        case FOB_S_PREAL: I->p.preal[v->index] = v->start_real; break;
        case FOB_S_PINT: I->p.pint[v->index] = v->start_int; break;
        case FOB_S_UREAL: I->ureal[v->index] = v->start_real; break;
        case FOB_S_UINT: I->uint_[v->index] = v->start_int; break;
        case FOB_S_YREAL: I->yreal[v->index] = v->start_real; break;
        case FOB_S_YINT: I->yint[v->index] = v->start_int; break;
        default: break;
        }
    }
}

static int load_start_strings(inst *I)
{
    for (int i = 0; i < I->m->n_vars; i++) {
        const fob_var *v = &I->m->vars[i];
        if (v->store == FOB_S_PSTR) {
            char *s = dup_str(v->start_str);
            if (!s) return 0;
            free(I->p.pstr[v->index]);
            I->p.pstr[v->index] = s;
        }
    }
    return 1;
}

static void free_inst(inst *I)
{
    if (I->k) I->m->kernel->destroy(I->k);
    free_params(&I->p, I->m->n_pstr);
    free_params(&I->kp, I->m->n_pstr);
    free(I->ureal);
    free(I->uint_);
    free(I->yreal);
    free(I->yint);
    free(I->dx);
    free(I->ytry);
    free(I->yitry);
    free(I->snap);
    free(I->name);
    I->magic = 0;
    free(I);
}

/* ------------------------------------------------------------------------ common functions -- */
const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    INSTANCE(c, "fmi2SetDebugLogging", fmi2Error);
    static const char *const known[] = {"logStatusWarning", "logStatusDiscard", "logStatusError",
                                        "logStatusFatal", "logAll"};
    for (size_t i = 0; i < nCategories; i++) {
        int ok = 0;
        for (size_t j = 0; j < sizeof known / sizeof known[0]; j++)
            if (categories && categories[i] && strcmp(categories[i], known[j]) == 0) ok = 1;
        if (!ok) {
            log_msg(I, fmi2Error, "fmi2SetDebugLogging: unknown log category %s",
                    categories && categories[i] ? categories[i] : "(null)");
            return fmi2Error;
        }
    }
    I->logging_on = loggingOn ? 1 : 0;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    (void)fmuResourceLocation;
    (void)visible;
    const fob_model *m = &fob_model_this;
    inst tmp; /* for logging before the instance exists */
    memset(&tmp, 0, sizeof tmp);
    tmp.m = m;
    tmp.name = (char *)(instanceName ? instanceName : "?");
    tmp.logger = functions ? functions->logger : NULL;
    tmp.env = functions ? functions->componentEnvironment : NULL;
    if (fmuType != fmi2CoSimulation && !(fmuType == fmi2ModelExchange && m->me)) {
        log_msg(&tmp, fmi2Error, "fmi2Instantiate: only co-simulation (fmi2CoSimulation) is provided");
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, m->guid) != 0) {
        log_msg(&tmp, fmi2Error, "fmi2Instantiate: GUID %s does not match the FMU's %s",
                fmuGUID ? fmuGUID : "(null)", m->guid);
        return NULL;
    }
    inst *I = calloc(1, sizeof *I);
    if (!I) {
        log_msg(&tmp, fmi2Error, "fmi2Instantiate: out of memory");
        return NULL;
    }
    I->m = m;
    I->logger = tmp.logger;
    I->env = tmp.env;
    I->logging_on = loggingOn ? 1 : 0;
    I->name = dup_str(instanceName ? instanceName : "");
    I->ureal = alloc0((size_t)m->n_ureal, sizeof(double));
    I->uint_ = alloc0((size_t)m->n_uint, sizeof(int));
    I->yreal = alloc0((size_t)m->n_yreal, sizeof(double));
    I->yint = alloc0((size_t)m->n_yint, sizeof(int));
    I->me = fmuType == fmi2ModelExchange;
    I->dx = alloc0((size_t)(m->me ? m->n_x : 0), sizeof(double));
    I->ytry = alloc0((size_t)m->n_yreal, sizeof(double));
    I->yitry = alloc0((size_t)m->n_yint, sizeof(int));
    I->magic = INST_MAGIC;
    if (!I->name || !I->ureal || !I->uint_ || !I->yreal || !I->yint || !I->dx || !I->ytry || !I->yitry || !alloc_params(&I->p, m) ||
        !alloc_params(&I->kp, m) || !load_start_strings(I)) {
        log_msg(&tmp, fmi2Error, "fmi2Instantiate: out of memory");
        free_inst(I);
        return NULL;
    }
    load_starts(I);
    if (ensure_kernel(I, 0) != FOB_OK) {
        log_msg(&tmp, fmi2Error, "fmi2Instantiate: the default parameters were refused: %s", I->msg.text);
        free_inst(I);
        return NULL;
    }
    if (m->me && (m->me->n_states(I->k) != m->n_x || m->me->n_event_indicators != m->n_z)) {
        log_msg(&tmp, fmi2Error, "fmi2Instantiate: the kernel has %d states and %d event indicators, the model "
                "description %d and %d", m->me->n_states(I->k), m->me->n_event_indicators, m->n_x, m->n_z);
        free_inst(I);
        return NULL;
    }
    I->mode = ST_INSTANTIATED;
    if (!reg_add(&live_insts, I)) {
        log_msg(&tmp, fmi2Error, "fmi2Instantiate: out of memory");
        free_inst(I);
        return NULL;
    }
    log_msg(I, fmi2OK, "fmi2Instantiate: %s instantiated", m->model_identifier);
    return I;
}

void fmi2FreeInstance(fmi2Component c)
{
    /* removed from the registry first (atomically): a second fmi2FreeInstance finds nothing */
    if (!reg_remove(&live_insts, c)) {
        report_dead("fmi2FreeInstance", c);
        return;
    }
    free_inst((inst *)c);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    INSTANCE(c, "fmi2SetupExperiment", fmi2Error);
    (void)toleranceDefined;
    (void)tolerance;
    if (!in_mode(I, "fmi2SetupExperiment", M_INST)) return fmi2Error;
    if (!isfinite(startTime)) {
        log_msg(I, fmi2Error, "fmi2SetupExperiment: startTime = %g is not finite", startTime);
        return fmi2Error;
    }
    if (stopTimeDefined && !(stopTime >= startTime)) {
        log_msg(I, fmi2Error, "fmi2SetupExperiment: stopTime = %s is before startTime = %s", fmt(stopTime).s,
                fmt(startTime).s);
        return fmi2Error;
    }
    I->start_time = startTime;
    I->last_time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    INSTANCE(c, "fmi2EnterInitializationMode", fmi2Error);
    if (!in_mode(I, "fmi2EnterInitializationMode", M_INST)) return fmi2Error;
    I->mode = ST_INIT;
    I->init_dirty = 1;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    INSTANCE(c, "fmi2ExitInitializationMode", fmi2Error);
    if (!in_mode(I, "fmi2ExitInitializationMode", M_INIT)) return fmi2Error;
    if (initial_outputs(I, "fmi2ExitInitializationMode", 1) != FOB_OK) return fmi2Error;
    I->mode = I->me ? ST_EVENT : ST_STEP;
    I->y_dirty = 0;
    I->failed = 0;
    I->params_dirty = 0;
    I->fallen_logged = 0;
    I->last_time = I->start_time;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    INSTANCE(c, "fmi2Terminate", fmi2Error);
    if (!in_mode(I, "fmi2Terminate", M_STEP | M_EVENT | M_CONT)) return fmi2Error;
    I->mode = ST_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c)
{
    INSTANCE(c, "fmi2Reset", fmi2Error);
    load_starts(I);
    if (!load_start_strings(I)) {
        log_msg(I, fmi2Error, "fmi2Reset: out of memory");
        return fmi2Error;
    }
    if (ensure_kernel(I, 1) != FOB_OK) {
        log_msg(I, fmi2Error, "fmi2Reset: %s", I->msg.text);
        return fmi2Error;
    }
    I->mode = ST_INSTANTIATED;
    I->failed = I->params_dirty = I->init_dirty = I->fallen_logged = I->y_dirty = 0;
    I->start_time = I->last_time = 0.0;
    return fmi2OK;
}

/* ------------------------------------------------------------------------------ variables -- */
enum { ACC_REAL = FOB_T_REAL, ACC_INTEGER = FOB_T_INTEGER, ACC_BOOLEAN = FOB_T_BOOLEAN, ACC_STRING = FOB_T_STRING };
static const char *const TYPE_NAME[] = {"Real", "Integer", "Boolean", "String"};

static const fob_var *var_of(inst *I, const char *call, fmi2ValueReference vr, int acc)
{
    if (vr >= (fmi2ValueReference)I->m->n_vars) {
        log_msg(I, fmi2Error, "%s: unknown value reference %u (the FMU has 0..%d)", call, (unsigned)vr,
                I->m->n_vars - 1);
        return NULL;
    }
    const fob_var *v = &I->m->vars[vr];
    if (v->type != acc && !(acc == ACC_REAL && (v->type == FOB_T_INTEGER || v->type == FOB_T_BOOLEAN))) {
        log_msg(I, fmi2Error, "%s: %s (value reference %u) is %s, not %s", call, v->name, (unsigned)vr,
                TYPE_NAME[v->type], TYPE_NAME[acc]);
        return NULL;
    }
    return v;
}

/* Model Exchange: pending tunable parameters handed to the kernel (they are set in Event Mode
   only); refused: fmi2Error, the previous values restored. Then the outputs of the current x. */
static int me_sync(inst *I, const char *call)
{
    if (I->params_dirty && RUNNING(I->mode)) {
        I->params_dirty = 0;
        if (I->m->kernel->tune(I->k, I->p.preal, I->p.pint, &I->msg) != FOB_OK) {
            log_msg(I, fmi2Error, "%s: tunable parameters refused: %s; their previous values are restored", call,
                    I->msg.text);
            copy_params(&I->p, &I->kp, I->m);
            return 0;
        }
        copy_params(&I->kp, &I->p, I->m);
        I->y_dirty = 1;
    }
    if (I->y_dirty) {
        read_outputs(I);
        I->y_dirty = 0;
    }
    return 1;
}

static int get_prepare(inst *I, const char *call, const fmi2ValueReference vr[], size_t nvr, int acc)
{
    if (nvr && !vr) {
        log_msg(I, fmi2Error, "%s: vr is NULL", call);
        return 0;
    }
    for (size_t i = 0; i < nvr; i++)
        if (!var_of(I, call, vr[i], acc)) return 0;
    if (I->mode == ST_INIT && I->init_dirty) initial_outputs(I, call, 0);
    if (I->me && !me_sync(I, call)) return 0;
    return 1;
}

/* der(x) variables among vr: the derivatives at the current state and inputs into I->dx (NaN
   where the kernel cannot give them: a non-finite input, logged as a warning) */
static void der_prepare(inst *I, const char *call, const fmi2ValueReference vr[], size_t nvr)
{
    const fob_model *m = I->m;
    if (!m->me) return;
    for (size_t i = 0; i < nvr; i++)
        if (m->vars[vr[i]].store == FOB_S_DER) {
            if (m->me->derivatives(I->k, I->ureal, I->dx, &I->msg) != FOB_OK) {
                log_msg(I, fmi2Warning, "%s: derivatives not computed: %s (NaN returned)", call, I->msg.text);
                for (int k = 0; k < m->n_x; k++) I->dx[k] = NAN;
            }
            return;
        }
}

static double num_value(const inst *I, const fob_var *v)
{
    switch (v->store) {
    case FOB_S_PREAL: return I->p.preal[v->index];
    case FOB_S_PINT: return I->p.pint[v->index];
    case FOB_S_UREAL: return I->ureal[v->index];
    case FOB_S_UINT: return I->uint_[v->index];
    case FOB_S_YREAL: return I->yreal[v->index];
    case FOB_S_YINT: return I->yint[v->index];
    case FOB_S_DER: return I->dx[v->index];
    default: return 0.0;
    }
}

static int int_value(const inst *I, const fob_var *v)
{
    switch (v->store) {
    case FOB_S_PINT: return I->p.pint[v->index];
    case FOB_S_UINT: return I->uint_[v->index];
    case FOB_S_YINT: return I->yint[v->index];
    default: return 0;
    }
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    INSTANCE(c, "fmi2GetReal", fmi2Error);
    if (!get_prepare(I, "fmi2GetReal", vr, nvr, ACC_REAL)) return fmi2Error;
    der_prepare(I, "fmi2GetReal", vr, nvr);
    for (size_t i = 0; i < nvr; i++) value[i] = num_value(I, &I->m->vars[vr[i]]);
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[])
{
    INSTANCE(c, "fmi2GetInteger", fmi2Error);
    if (!get_prepare(I, "fmi2GetInteger", vr, nvr, ACC_INTEGER)) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) value[i] = int_value(I, &I->m->vars[vr[i]]);
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[])
{
    INSTANCE(c, "fmi2GetBoolean", fmi2Error);
    if (!get_prepare(I, "fmi2GetBoolean", vr, nvr, ACC_BOOLEAN)) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) value[i] = int_value(I, &I->m->vars[vr[i]]) ? fmi2True : fmi2False;
    return fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[])
{
    INSTANCE(c, "fmi2GetString", fmi2Error);
    if (!get_prepare(I, "fmi2GetString", vr, nvr, ACC_STRING)) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) value[i] = I->p.pstr[I->m->vars[vr[i]].index];
    return fmi2OK;
}

/* x inside v's range (fob_var.ranged ...): finite, and within [lo, hi] with the open ends; a Real
   parameter without a range: any finite value */
static int in_range(const fob_var *v, double x)
{
    if (!isfinite(x)) return 0;
    if (!v->ranged) return 1;
    if (x < v->lo || (v->lo_open && x == v->lo)) return 0;
    if (x > v->hi || (v->hi_open && x == v->hi)) return 0;
    return 1;
}

/* one line naming the variable and the value: "<call>: kappa = 1e+300 is outside [0, 1e+06] (a gain);
   not set" (blocks.core.Range.check's form) */
static void log_range(inst *I, fmi2Status status, const char *call, const fob_var *v, double x, const char *what)
{
    const char *kind = v->causality == FOB_C_INPUT ? "input" : "parameter";
    if (!v->ranged)
        log_msg(I, status, "%s: %s %s = %s is not finite; %s", call, kind, v->name, fmt(x).s, what);
    else if (v->range_why && v->range_why[0])
        log_msg(I, status, "%s: %s %s = %s is outside %s (%s); %s", call, kind, v->name, fmt(x).s, v->range_text,
                v->range_why, what);
    else
        log_msg(I, status, "%s: %s %s = %s is outside %s; %s", call, kind, v->name, fmt(x).s, v->range_text, what);
}

/* a set request, checked in full before anything is stored (atomic). `real` / `ints` / `strs`:
   the values of the accessor's type. */
static fmi2Status set_values(inst *I, const char *call, const fmi2ValueReference vr[], size_t nvr, int acc,
                             const fmi2Real *real, const fmi2Integer *ints, const fmi2String *strs)
{
    if (!in_mode(I, call, M_INST | M_INIT | M_STEP | M_EVENT | M_CONT)) return fmi2Error;
    if (nvr && (!vr || (!real && !ints && !strs))) {
        log_msg(I, fmi2Error, "%s: vr or value is NULL", call);
        return fmi2Error;
    }
    int initialized = RUNNING(I->mode);
    /* pass 1: check */
    for (size_t i = 0; i < nvr; i++) {
        const fob_var *v = var_of(I, call, vr[i], acc);
        if (!v) return fmi2Error;
        if (v->causality == FOB_C_OUTPUT || v->causality == FOB_C_LOCAL) {
            log_msg(I, fmi2Error, "%s: %s (value reference %u) is %s: it cannot be set", call, v->name,
                    (unsigned)vr[i], v->causality == FOB_C_OUTPUT ? "an output" : "a local variable");
            return fmi2Error;
        }
        if (I->mode == ST_CONT && v->causality == FOB_C_PARAMETER) {
            log_msg(I, fmi2Error, "%s: parameter %s (value reference %u) can be set in Event Mode only, not in "
                    "Continuous-Time Mode", call, v->name, (unsigned)vr[i]);
            return fmi2Error;
        }
        if (acc == ACC_REAL && v->type == FOB_T_INTEGER) {
            double x = real[i];
            if (!(isfinite(x) && x == floor(x) && x >= (double)INT_MIN && x <= (double)INT_MAX)) {
                log_msg(I, fmi2Error,
                        "%s: %s (value reference %u) is an Integer: a Real accessor gave %s, which is not a "
                        "whole number in the Integer range",
                        call, v->name, (unsigned)vr[i], fmt(x).s);
                return fmi2Error;
            }
        }
        if (v->type == FOB_T_REAL || v->type == FOB_T_INTEGER) {   /* the variable's range (fob_model.h) */
            double x = acc == ACC_REAL ? real[i] : (double)ints[i];
            int real_input = v->causality == FOB_C_INPUT && v->type == FOB_T_REAL;
            if (!real_input && !in_range(v, x)) {   /* a Real input is taken: fmi2Discard at fmi2DoStep */
                log_range(I, fmi2Error, call, v, x, "not set");
                return fmi2Error;
            }
        }
        if (acc == ACC_STRING && !strs[i]) {
            log_msg(I, fmi2Error, "%s: %s (value reference %u): NULL string", call, v->name, (unsigned)vr[i]);
            return fmi2Error;
        }
        if (initialized && v->causality == FOB_C_PARAMETER && v->variability == FOB_V_FIXED) {
            int same;
            if (v->type == FOB_T_STRING)
                same = strcmp(strs[i], I->p.pstr[v->index]) == 0;
            else if (v->type == FOB_T_REAL)
                same = real[i] == I->p.preal[v->index];
            else {
                int x = acc == ACC_REAL ? (v->type == FOB_T_BOOLEAN ? real[i] != 0.0 : (int)real[i])
                                        : (v->type == FOB_T_BOOLEAN ? ints[i] != 0 : ints[i]);
                same = x == I->p.pint[v->index];
            }
            if (!same) {
                if (v->type == FOB_T_REAL)
                    log_msg(I, fmi2Error, "%s: parameter %s = %s cannot be changed after initialisation (fixed)",
                            call, v->name, fmt(real[i]).s);
                else if (v->type == FOB_T_STRING)
                    log_msg(I, fmi2Error, "%s: parameter %s = \"%s\" cannot be changed after initialisation (fixed)",
                            call, v->name, strs[i]);
                else
                    log_msg(I, fmi2Error, "%s: parameter %s = %d cannot be changed after initialisation (fixed)",
                            call, v->name, acc == ACC_REAL ? (int)real[i] : ints[i]);
                return fmi2Error;
            }
        }
    }
    /* strings first (the only allocation): all or nothing */
    char **fresh = NULL;
    if (acc == ACC_STRING && nvr) {
        fresh = calloc(nvr, sizeof(char *));
        int ok = fresh != NULL;
        for (size_t i = 0; ok && i < nvr; i++) ok = (fresh[i] = dup_str(strs[i])) != NULL;
        if (!ok) {
            if (fresh)
                for (size_t i = 0; i < nvr; i++) free(fresh[i]);
            free(fresh);
            log_msg(I, fmi2Error, "%s: out of memory", call);
            return fmi2Error;
        }
    }
    /* pass 2: store */
    for (size_t i = 0; i < nvr; i++) {
        const fob_var *v = &I->m->vars[vr[i]];
        int changed_param = 0;
        switch (v->store) {
        case FOB_S_PREAL:
            changed_param = !(I->p.preal[v->index] == real[i]);
            I->p.preal[v->index] = real[i];
            break;
        case FOB_S_UREAL: I->ureal[v->index] = real[i]; break;
        case FOB_S_PINT:
        case FOB_S_UINT: {
            int x;
            if (acc == ACC_REAL)
                x = v->type == FOB_T_BOOLEAN ? real[i] != 0.0 : (int)real[i];
            else
                x = v->type == FOB_T_BOOLEAN ? ints[i] != 0 : ints[i];
            int *dst = v->store == FOB_S_PINT ? &I->p.pint[v->index] : &I->uint_[v->index];
            changed_param = v->store == FOB_S_PINT && *dst != x;
            *dst = x;
            break;
        }
        case FOB_S_PSTR:
            changed_param = strcmp(I->p.pstr[v->index], fresh[i]) != 0;
            free(I->p.pstr[v->index]);
            I->p.pstr[v->index] = fresh[i];
            fresh[i] = NULL;
            break;
        default: break;
        }
        if (changed_param && initialized) I->params_dirty = 1;
    }
    if (fresh) {
        for (size_t i = 0; i < nvr; i++) free(fresh[i]);
        free(fresh);
    }
    if (I->mode == ST_INIT) I->init_dirty = 1;
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    INSTANCE(c, "fmi2SetReal", fmi2Error);
    return set_values(I, "fmi2SetReal", vr, nvr, ACC_REAL, value, NULL, NULL);
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[])
{
    INSTANCE(c, "fmi2SetInteger", fmi2Error);
    return set_values(I, "fmi2SetInteger", vr, nvr, ACC_INTEGER, NULL, value, NULL);
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[])
{
    INSTANCE(c, "fmi2SetBoolean", fmi2Error);
    return set_values(I, "fmi2SetBoolean", vr, nvr, ACC_BOOLEAN, NULL, value, NULL);
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[])
{
    INSTANCE(c, "fmi2SetString", fmi2Error);
    return set_values(I, "fmi2SetString", vr, nvr, ACC_STRING, NULL, NULL, value);
}

/* ------------------------------------------------------------------------------- stepping -- */
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    INSTANCE(c, "fmi2DoStep", fmi2Error);
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!in_mode(I, "fmi2DoStep", M_STEP)) return fmi2Error;
    const fob_kernel *K = I->m->kernel;
    if (I->failed) {
        log_msg(I, fmi2Error, "fmi2DoStep(t = %s, h = %s): refused, a step failed earlier "
                "(fmi2Reset or fmi2SetFMUstate first)", fmt(t).s, fmt(h).s);
        return fmi2Error;
    }
    if (I->params_dirty) {
        I->params_dirty = 0;
        if (K->tune(I->k, I->p.preal, I->p.pint, &I->msg) != FOB_OK) {
            log_msg(I, fmi2Error, "fmi2DoStep(t = %s, h = %s): tunable parameters refused: %s; "
                    "their previous values are restored", fmt(t).s, fmt(h).s, I->msg.text);
            copy_params(&I->p, &I->kp, I->m);
            return fmi2Error;
        }
        copy_params(&I->kp, &I->p, I->m);
    }
    /* every Real input finite and inside its range (as the pythonfmu base checks them all, used by
       the step or not); a non-finite one can only come from the setter (which takes it, as the
       pythonfmu kind does), an out-of-range one from an FMU state */
    {
        char list[FOB_MSG_LEN] = "";
        size_t len = 0;
        int n_bad = 0;
        for (int i = 0; i < I->m->n_vars; i++) {
            const fob_var *v = &I->m->vars[i];
            if (v->store != FOB_S_UREAL || in_range(v, I->ureal[v->index])) continue;
            double x = I->ureal[v->index];
            n_bad++;
            if (len + 96 >= sizeof list) continue;
            int n;
            if (!isfinite(x))
                n = snprintf(list + len, sizeof list - len, "%s%s = %s", len ? ", " : "", v->name,
                             x != x ? "nan" : (x > 0 ? "inf" : "-inf"));
            else
                n = snprintf(list + len, sizeof list - len, "%s%s = %s is outside %s", len ? ", " : "", v->name,
                             fmt(x).s, v->range_text);
            if (n > 0) len += (size_t)n;
        }
        if (n_bad) {
            log_msg(I, fmi2Discard, "fmi2DoStep(t = %s, h = %s): %s input: %s (step not taken)", fmt(t).s, fmt(h).s,
                    strstr(list, "is outside") ? "invalid" : "non-finite", list);
            return fmi2Discard;
        }
    }
    /* the kernel's state before the step: a step that fails, or gives a non-finite output, is rolled
       back to it (the instance as before the call: fix the input or parameter and step again) */
    size_t sn = K->state_size(I->k);
    if (sn > I->snap_cap) {   /* the only allocation of fmi2DoStep: once, and when the state grows */
        unsigned char *b = realloc(I->snap, sn);
        if (!b) {
            log_msg(I, fmi2Error, "fmi2DoStep(t = %s, h = %s): out of memory (step not taken)", fmt(t).s, fmt(h).s);
            return fmi2Error;
        }
        I->snap = b;
        I->snap_cap = sn;
    }
    K->save(I->k, I->snap);
    I->msg.text[0] = '\0';   /* a kernel may explain an OK step (the plant: why it fell) */
    int st = K->step(I->k, t, h, I->ureal, I->uint_, &I->msg);
    const fob_var *bad_out = NULL;
    double bad_x = 0.0;
    if (st == FOB_OK) {   /* every Real output finite (the model table knows them) */
        K->outputs(I->k, I->ytry, I->yitry);
        for (int i = 0; i < I->m->n_vars && !bad_out; i++) {
            const fob_var *v = &I->m->vars[i];
            if (v->store == FOB_S_YREAL && !isfinite(I->ytry[v->index])) {
                bad_out = v;
                bad_x = I->ytry[v->index];
            }
        }
    }
    if (st != FOB_OK || bad_out) {
        fob_msg rmsg;
        rmsg.text[0] = '\0';
        if (K->restore(I->k, I->snap, sn, &rmsg) != FOB_OK) {   /* cannot happen with a sound kernel */
            I->failed = 1;
            log_msg(I, fmi2Error, "fmi2DoStep(t = %s, h = %s): %s; the state before the step was not restored: %s",
                    fmt(t).s, fmt(h).s, bad_out ? "non-finite output" : I->msg.text, rmsg.text);
            return fmi2Error;
        }
        if (bad_out)
            log_msg(I, fmi2Discard, "fmi2DoStep(t = %s, h = %s): non-finite output: %s = %s (step not taken, state "
                    "as before the step)", fmt(t).s, fmt(h).s, bad_out->name, bad_x != bad_x ? "nan" : (bad_x > 0 ? "inf" : "-inf"));
        else
            log_msg(I, st == FOB_DISCARD ? fmi2Discard : fmi2Error, "fmi2DoStep(t = %s, h = %s): %s (step not taken, "
                    "state as before the step)", fmt(t).s, fmt(h).s, I->msg.text);
        return st == FOB_ERROR ? fmi2Error : fmi2Discard;
    }
    memcpy(I->yreal, I->ytry, sizeof(double) * (size_t)I->m->n_yreal);
    memcpy(I->yint, I->yitry, sizeof(int) * (size_t)I->m->n_yint);
    I->last_time = t + h;
    if (I->m->fallen_yint >= 0 && I->yint[I->m->fallen_yint] && !I->fallen_logged) {
        I->fallen_logged = 1;
        log_msg(I, fmi2Warning, "the robot has fallen by t = %s: %s", fmt(t + h).s,
                I->msg.text[0] ? I->msg.text : "the plant's fallen output is true");
    }
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    INSTANCE(c, "fmi2CancelStep", fmi2Error);
    log_msg(I, fmi2Error, "fmi2CancelStep: not supported (fmi2DoStep never returns fmi2Pending)");
    return fmi2Error;
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    INSTANCE(c, "fmi2SetRealInputDerivatives", fmi2Error);
    (void)vr; (void)nvr; (void)order; (void)value;
    log_msg(I, fmi2Error, "fmi2SetRealInputDerivatives: not supported (canInterpolateInputs = false)");
    return fmi2Error;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    INSTANCE(c, "fmi2GetRealOutputDerivatives", fmi2Error);
    (void)vr; (void)nvr; (void)order; (void)value;
    log_msg(I, fmi2Error, "fmi2GetRealOutputDerivatives: not supported (maxOutputDerivativeOrder = 0)");
    return fmi2Error;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    INSTANCE(c, "fmi2GetDirectionalDerivative", fmi2Error);
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    log_msg(I, fmi2Error, "fmi2GetDirectionalDerivative: not supported (providesDirectionalDerivative = false)");
    return fmi2Error;
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    INSTANCE(c, "fmi2GetStatus", fmi2Error);
    (void)s; (void)value;
    log_msg(I, fmi2Discard, "fmi2GetStatus: no asynchronous step (fmi2DoStep never returns fmi2Pending)");
    return fmi2Discard;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    INSTANCE(c, "fmi2GetRealStatus", fmi2Error);
    if (s == fmi2LastSuccessfulTime && value) {
        *value = I->last_time;
        return fmi2OK;
    }
    log_msg(I, fmi2Discard, "fmi2GetRealStatus: only fmi2LastSuccessfulTime is provided");
    return fmi2Discard;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
{
    INSTANCE(c, "fmi2GetIntegerStatus", fmi2Error);
    (void)s; (void)value;
    log_msg(I, fmi2Discard, "fmi2GetIntegerStatus: no Integer status is provided");
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    INSTANCE(c, "fmi2GetBooleanStatus", fmi2Error);
    if (s == fmi2Terminated && value) {
        *value = fmi2False;
        return fmi2OK;
    }
    log_msg(I, fmi2Discard, "fmi2GetBooleanStatus: only fmi2Terminated is provided");
    return fmi2Discard;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{
    INSTANCE(c, "fmi2GetStringStatus", fmi2Error);
    (void)s; (void)value;
    log_msg(I, fmi2Discard, "fmi2GetStringStatus: no String status is provided");
    return fmi2Discard;
}

/* ------------------------------------------------------------------------------ FMU state -- */
static void free_fstate(fstate *S)
{
    if (!S) return;
    reg_remove(&live_states, S);
    free_params(&S->p, S->m->n_pstr);
    free_params(&S->kp, S->m->n_pstr);
    free(S->ureal);
    free(S->uint_);
    free(S->yreal);
    free(S->yint);
    free(S->kblob);
    S->magic = 0;
    free(S);
}

static fstate *new_fstate(const fob_model *m, size_t kn)
{
    fstate *S = calloc(1, sizeof *S);
    if (!S) return NULL;
    S->magic = STATE_MAGIC;
    S->m = m;
    S->ureal = alloc0((size_t)m->n_ureal, sizeof(double));
    S->uint_ = alloc0((size_t)m->n_uint, sizeof(int));
    S->yreal = alloc0((size_t)m->n_yreal, sizeof(double));
    S->yint = alloc0((size_t)m->n_yint, sizeof(int));
    S->kn = kn;
    S->kblob = malloc(kn ? kn : 1);
    int ok = S->ureal && S->uint_ && S->yreal && S->yint && S->kblob && alloc_params(&S->p, m) &&
             alloc_params(&S->kp, m);
    for (int i = 0; ok && i < m->n_pstr; i++)
        ok = (S->p.pstr[i] = dup_str("")) && (S->kp.pstr[i] = dup_str(""));
    if (!ok || !reg_add(&live_states, S)) {
        free_fstate(S);
        return NULL;
    }
    return S;
}

static int valid_fstate(inst *I, const char *call, const void *s)
{
    const fstate *S = s;
    if (!reg_has(&live_states, S) || S->magic != STATE_MAGIC) {   /* looked up before it is read */
        log_msg(I, fmi2Error, "%s: %s is not a live FMU state of this FMU (NULL, freed or foreign)", call,
                S ? "the FMU state" : "NULL");
        return 0;
    }
    if (S->m != I->m) {
        log_msg(I, fmi2Error, "%s: the FMU state belongs to another FMU", call);
        return 0;
    }
    return 1;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    INSTANCE(c, "fmi2GetFMUstate", fmi2Error);
    if (!FMUstate) {
        log_msg(I, fmi2Error, "fmi2GetFMUstate: FMUstate is NULL");
        return fmi2Error;
    }
    const fob_model *m = I->m;
    if (I->y_dirty) {   /* Model Exchange: the outputs of the current x go into the state */
        read_outputs(I);
        I->y_dirty = 0;
    }
    size_t kn = m->kernel->state_size(I->k);
    fstate *S = new_fstate(m, kn);
    if (!S || !copy_params(&S->p, &I->p, m) || !copy_params(&S->kp, &I->kp, m)) {
        free_fstate(S);
        log_msg(I, fmi2Error, "fmi2GetFMUstate: out of memory");
        return fmi2Error;
    }
    m->kernel->save(I->k, S->kblob);
    memcpy(S->ureal, I->ureal, sizeof(double) * (size_t)m->n_ureal);
    memcpy(S->uint_, I->uint_, sizeof(int) * (size_t)m->n_uint);
    memcpy(S->yreal, I->yreal, sizeof(double) * (size_t)m->n_yreal);
    memcpy(S->yint, I->yint, sizeof(int) * (size_t)m->n_yint);
    S->mode = I->mode;
    S->failed = I->failed;
    S->fallen_logged = I->fallen_logged;
    S->start_time = I->start_time;
    S->last_time = I->last_time;
    /* an existing state given back is replaced (FMI 2.0: *FMUstate != NULL is updated) */
    if (*FMUstate) {
        if (valid_fstate(I, "fmi2GetFMUstate", *FMUstate))
            free_fstate((fstate *)*FMUstate);
        else {
            free_fstate(S);
            return fmi2Error;
        }
    }
    *FMUstate = S;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    INSTANCE(c, "fmi2SetFMUstate", fmi2Error);
    if (!valid_fstate(I, "fmi2SetFMUstate", FMUstate)) return fmi2Error;
    const fstate *S = FMUstate;
    const fob_model *m = I->m;
    const fob_kernel *K = m->kernel;
    if (I->me ? S->mode == ST_STEP : (S->mode == ST_EVENT || S->mode == ST_CONT)) {
        log_msg(I, fmi2Error, "fmi2SetFMUstate: the state is of a %s instance (%s), this one is %s (state kept)",
                I->me ? "co-simulation" : "Model Exchange", MODE_NAME[S->mode],
                I->me ? "Model Exchange" : "co-simulation");
        return fmi2Error;
    }
    /* the kernel first: a refused blob leaves everything as it was */
    if (same_params(&S->kp, &I->kp, m)) {
        if (K->restore(I->k, S->kblob, S->kn, &I->msg) != FOB_OK) {
            log_msg(I, fmi2Error, "fmi2SetFMUstate: %s (state kept)", I->msg.text);
            return fmi2Error;
        }
    } else {
        void *k;
        if (kernel_create(I, &S->kp, &k) != FOB_OK) {
            log_msg(I, fmi2Error, "fmi2SetFMUstate: the state's parameters were refused: %s (state kept)",
                    I->msg.text);
            return fmi2Error;
        }
        params_t kp = {0, 0, 0};
        if (!alloc_params(&kp, m) || !copy_params(&kp, &S->kp, m)) {
            free_params(&kp, m->n_pstr);
            K->destroy(k);
            log_msg(I, fmi2Error, "fmi2SetFMUstate: out of memory (state kept)");
            return fmi2Error;
        }
        if (K->restore(k, S->kblob, S->kn, &I->msg) != FOB_OK) {
            free_params(&kp, m->n_pstr);
            K->destroy(k);
            log_msg(I, fmi2Error, "fmi2SetFMUstate: %s (state kept)", I->msg.text);
            return fmi2Error;
        }
        K->destroy(I->k);
        I->k = k;
        free_params(&I->kp, m->n_pstr);
        I->kp = kp;
    }
    if (!copy_params(&I->p, &S->p, m)) {   /* strings only: the numbers are copied */
        log_msg(I, fmi2Error, "fmi2SetFMUstate: out of memory copying String parameters");
        return fmi2Error;
    }
    memcpy(I->ureal, S->ureal, sizeof(double) * (size_t)m->n_ureal);
    memcpy(I->uint_, S->uint_, sizeof(int) * (size_t)m->n_uint);
    memcpy(I->yreal, S->yreal, sizeof(double) * (size_t)m->n_yreal);
    memcpy(I->yint, S->yint, sizeof(int) * (size_t)m->n_yint);
    I->mode = S->mode;
    I->failed = S->failed;
    I->fallen_logged = S->fallen_logged;
    I->start_time = S->start_time;
    I->last_time = S->last_time;
    I->params_dirty = RUNNING(I->mode) && !same_params(&I->p, &I->kp, m);
    I->init_dirty = I->mode == ST_INIT;
    I->y_dirty = I->me;
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    INSTANCE(c, "fmi2FreeFMUstate", fmi2Error);
    if (!FMUstate || !*FMUstate) return fmi2OK;
    if (!valid_fstate(I, "fmi2FreeFMUstate", *FMUstate)) return fmi2Error;
    free_fstate((fstate *)*FMUstate);
    *FMUstate = NULL;
    return fmi2OK;
}

/* serialised layout (native byte order and sizes): BLOB_MAGIC[8], u32 version, u32 guid length,
   guid, i32 mode, failed, fallen_logged, f64 start_time, last_time, i32 n_preal n_pint n_pstr
   n_ureal n_uint n_yreal n_yint, then preal, pint, ureal, uint, yreal, yint, kpreal, kpint,
   pstr and kpstr (u32 length + bytes each), u64 kernel bytes, the kernel bytes. */
static void put_strs(fob_writer *w, char *const *s, int n)
{
    for (int i = 0; i < n; i++) {
        uint32_t len = (uint32_t)strlen(s[i]);
        FOB_PUT(w, len);
        fob_put(w, s[i], len);
    }
}

static void write_fstate(const fstate *S, fob_writer *w)
{
    const fob_model *m = S->m;
    char magic[8] = BLOB_MAGIC;
    uint32_t version = BLOB_VERSION, glen = (uint32_t)strlen(m->guid);
    fob_put(w, magic, sizeof magic);
    FOB_PUT(w, version);
    FOB_PUT(w, glen);
    fob_put(w, m->guid, glen);
    int32_t head[3] = {S->mode, S->failed, S->fallen_logged};
    fob_put(w, head, sizeof head);
    FOB_PUT(w, S->start_time);
    FOB_PUT(w, S->last_time);
    int32_t counts[7] = {m->n_preal, m->n_pint, m->n_pstr, m->n_ureal, m->n_uint, m->n_yreal, m->n_yint};
    fob_put(w, counts, sizeof counts);
    fob_put(w, S->p.preal, sizeof(double) * (size_t)m->n_preal);
    fob_put(w, S->p.pint, sizeof(int) * (size_t)m->n_pint);
    fob_put(w, S->ureal, sizeof(double) * (size_t)m->n_ureal);
    fob_put(w, S->uint_, sizeof(int) * (size_t)m->n_uint);
    fob_put(w, S->yreal, sizeof(double) * (size_t)m->n_yreal);
    fob_put(w, S->yint, sizeof(int) * (size_t)m->n_yint);
    fob_put(w, S->kp.preal, sizeof(double) * (size_t)m->n_preal);
    fob_put(w, S->kp.pint, sizeof(int) * (size_t)m->n_pint);
    put_strs(w, S->p.pstr, m->n_pstr);
    put_strs(w, S->kp.pstr, m->n_pstr);
    uint64_t kn = S->kn;
    FOB_PUT(w, kn);
    fob_put(w, S->kblob, S->kn);
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size)
{
    INSTANCE(c, "fmi2SerializedFMUstateSize", fmi2Error);
    if (!valid_fstate(I, "fmi2SerializedFMUstateSize", FMUstate) || !size) return fmi2Error;
    fob_writer w = {NULL, 0};
    write_fstate(FMUstate, &w);
    *size = w.n;
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size)
{
    INSTANCE(c, "fmi2SerializeFMUstate", fmi2Error);
    if (!valid_fstate(I, "fmi2SerializeFMUstate", FMUstate)) return fmi2Error;
    fob_writer w = {NULL, 0};
    write_fstate(FMUstate, &w);
    if (!serializedState || size < w.n) {
        log_msg(I, fmi2Error, "fmi2SerializeFMUstate: buffer of %zu bytes, %zu needed", size, w.n);
        return fmi2Error;
    }
    w.p = (unsigned char *)serializedState;
    w.n = 0;
    write_fstate(FMUstate, &w);
    return fmi2OK;
}

static int get_strs(fob_reader *r, char **s, int n)
{
    for (int i = 0; i < n; i++) {
        uint32_t len = 0;
        if (!FOB_GET(r, len) || len > r->left) return 0;
        char *d = malloc((size_t)len + 1);
        if (!d) return 0;
        memcpy(d, r->p, len);
        d[len] = '\0';
        r->p += len;
        r->left -= len;
        free(s[i]);
        s[i] = d;
    }
    return 1;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate)
{
    INSTANCE(c, "fmi2DeSerializeFMUstate", fmi2Error);
    const fob_model *m = I->m;
    const char *why = NULL;
    fob_reader r = {(const unsigned char *)serializedState, serializedState ? size : 0, 0};
    char magic[8];
    uint32_t version = 0, glen = 0;
    fob_get(&r, magic, sizeof magic);
    FOB_GET(&r, version);
    FOB_GET(&r, glen);
    if (!FMUstate) why = "FMUstate is NULL";
    else if (r.bad || memcmp(magic, BLOB_MAGIC, sizeof magic) != 0) why = "not a serialised fobiped FMU state";
    else if (version != BLOB_VERSION) why = "unknown format version";
    else if (glen != strlen(m->guid) || r.left < glen || memcmp(r.p, m->guid, glen) != 0)
        why = "the state is of another FMU (GUID differs)";
    if (why) {
        log_msg(I, fmi2Error, "fmi2DeSerializeFMUstate: %s (%zu bytes)", why, size);
        return fmi2Error;
    }
    r.p += glen;
    r.left -= glen;
    int32_t head[3] = {0, 0, 0}, counts[7] = {0, 0, 0, 0, 0, 0, 0};
    double t0 = 0.0, tl = 0.0;
    fob_get(&r, head, sizeof head);
    FOB_GET(&r, t0);
    FOB_GET(&r, tl);
    fob_get(&r, counts, sizeof counts);
    int32_t want[7] = {m->n_preal, m->n_pint, m->n_pstr, m->n_ureal, m->n_uint, m->n_yreal, m->n_yint};
    if (r.bad || memcmp(counts, want, sizeof want) != 0 || head[0] < ST_INSTANTIATED || head[0] > ST_CONT) {
        log_msg(I, fmi2Error, "fmi2DeSerializeFMUstate: malformed state (header, %zu bytes)", size);
        return fmi2Error;
    }
    /* the kernel bytes' length is at the end of the fixed part; read it via a trial parse */
    fob_reader probe = r;
    size_t fixed = sizeof(double) * (size_t)(2 * m->n_preal + m->n_ureal + m->n_yreal) +
                   sizeof(int) * (size_t)(2 * m->n_pint + m->n_uint + m->n_yint);
    if (probe.left < fixed) {
        log_msg(I, fmi2Error, "fmi2DeSerializeFMUstate: malformed state (truncated, %zu bytes)", size);
        return fmi2Error;
    }
    probe.p += fixed;
    probe.left -= fixed;
    for (int i = 0; i < 2 * m->n_pstr && !probe.bad; i++) {
        uint32_t len = 0;
        FOB_GET(&probe, len);
        if (len > probe.left) probe.bad = 1;
        else {
            probe.p += len;
            probe.left -= len;
        }
    }
    uint64_t kn = 0;
    FOB_GET(&probe, kn);
    if (probe.bad || kn != probe.left) {
        log_msg(I, fmi2Error, "fmi2DeSerializeFMUstate: malformed state (lengths, %zu bytes)", size);
        return fmi2Error;
    }
    fstate *S = new_fstate(m, (size_t)kn);
    if (!S) {
        log_msg(I, fmi2Error, "fmi2DeSerializeFMUstate: out of memory");
        return fmi2Error;
    }
    S->mode = head[0];
    S->failed = head[1] != 0;
    S->fallen_logged = head[2] != 0;
    S->start_time = t0;
    S->last_time = tl;
    fob_get(&r, S->p.preal, sizeof(double) * (size_t)m->n_preal);
    fob_get(&r, S->p.pint, sizeof(int) * (size_t)m->n_pint);
    fob_get(&r, S->ureal, sizeof(double) * (size_t)m->n_ureal);
    fob_get(&r, S->uint_, sizeof(int) * (size_t)m->n_uint);
    fob_get(&r, S->yreal, sizeof(double) * (size_t)m->n_yreal);
    fob_get(&r, S->yint, sizeof(int) * (size_t)m->n_yint);
    fob_get(&r, S->kp.preal, sizeof(double) * (size_t)m->n_preal);
    fob_get(&r, S->kp.pint, sizeof(int) * (size_t)m->n_pint);
    int ok = !r.bad && get_strs(&r, S->p.pstr, m->n_pstr) && get_strs(&r, S->kp.pstr, m->n_pstr);
    uint64_t kn2 = 0;
    ok = ok && FOB_GET(&r, kn2) && kn2 == kn && fob_get(&r, S->kblob, (size_t)kn) && r.left == 0;
    if (!ok) {
        free_fstate(S);
        log_msg(I, fmi2Error, "fmi2DeSerializeFMUstate: malformed state (%zu bytes)", size);
        return fmi2Error;
    }
    if (reg_has(&live_states, *FMUstate) && ((fstate *)*FMUstate)->m == m)
        free_fstate((fstate *)*FMUstate);   /* a state of ours given back: replaced */
    *FMUstate = S;
    return fmi2OK;
}

/* ------------------------------------------------------------------------- Model Exchange -- */
/* the calls below serve an instance made with fmi2ModelExchange (see the header); on a
   co-simulation instance, or in another mode, they are fmi2Error naming the call */
static int me_call(inst *I, const char *call, int ok_mask)
{
    if (!I->me) {
        log_msg(I, fmi2Error, "%s: a co-simulation instance (fmi2Instantiate with fmi2ModelExchange for Model "
                "Exchange%s)", call, I->m->me ? "" : "; this FMU provides co-simulation only");
        return 0;
    }
    if (!in_mode(I, call, ok_mask)) return 0;
    if (I->mode == ST_INIT && I->init_dirty) initial_outputs(I, call, 0);
    return me_sync(I, call);
}

static int me_size(inst *I, const char *call, const void *array, size_t n, int want, const char *what)
{
    if ((size_t)want != n || (want && !array)) {
        log_msg(I, fmi2Error, "%s: %s of %zu elements%s, the FMU has %d", call, what, n, array ? "" : " (NULL)", want);
        return 0;
    }
    return 1;
}

#define M_ME_READ (M_INIT | M_EVENT | M_CONT | M_TERM)

fmi2Status fmi2EnterEventMode(fmi2Component c)
{
    INSTANCE(c, "fmi2EnterEventMode", fmi2Error);
    if (!me_call(I, "fmi2EnterEventMode", M_CONT)) return fmi2Error;
    I->mode = ST_EVENT;
    return fmi2OK;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *info)
{
    INSTANCE(c, "fmi2NewDiscreteStates", fmi2Error);
    if (!me_call(I, "fmi2NewDiscreteStates", M_EVENT)) return fmi2Error;
    if (!info) {
        log_msg(I, fmi2Error, "fmi2NewDiscreteStates: fmi2eventInfo is NULL");
        return fmi2Error;
    }
    int changed = 0, terminate = 0;
    I->msg.text[0] = '\0';
    if (I->m->me->event_update(I->k, I->last_time, &changed, &terminate, &I->msg) != FOB_OK) {
        log_msg(I, fmi2Error, "fmi2NewDiscreteStates(t = %s): %s (state kept)", fmt(I->last_time).s, I->msg.text);
        return fmi2Error;
    }
    read_outputs(I);
    I->y_dirty = 0;
    if (terminate && !I->fallen_logged) {
        I->fallen_logged = 1;
        log_msg(I, fmi2Warning, "fmi2NewDiscreteStates(t = %s): %s; terminateSimulation", fmt(I->last_time).s,
                I->msg.text);
    }
    info->newDiscreteStatesNeeded = fmi2False;
    info->terminateSimulation = terminate ? fmi2True : fmi2False;
    info->nominalsOfContinuousStatesChanged = fmi2False;
    info->valuesOfContinuousStatesChanged = changed ? fmi2True : fmi2False;
    info->nextEventTimeDefined = fmi2False;
    info->nextEventTime = 0.0;
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c)
{
    INSTANCE(c, "fmi2EnterContinuousTimeMode", fmi2Error);
    if (!me_call(I, "fmi2EnterContinuousTimeMode", M_EVENT)) return fmi2Error;
    I->mode = ST_CONT;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation)
{
    INSTANCE(c, "fmi2CompletedIntegratorStep", fmi2Error);
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!me_call(I, "fmi2CompletedIntegratorStep", M_CONT)) return fmi2Error;
    if (!enterEventMode || !terminateSimulation) {
        log_msg(I, fmi2Error, "fmi2CompletedIntegratorStep: enterEventMode or terminateSimulation is NULL");
        return fmi2Error;
    }
    int enter = 0;
    I->m->me->completed(I->k, &enter);
    *enterEventMode = enter ? fmi2True : fmi2False;
    *terminateSimulation = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time)
{
    INSTANCE(c, "fmi2SetTime", fmi2Error);
    if (!me_call(I, "fmi2SetTime", M_EVENT | M_CONT)) return fmi2Error;
    if (!isfinite(time)) {
        log_msg(I, fmi2Error, "fmi2SetTime: time = %s is not finite", fmt(time).s);
        return fmi2Error;
    }
    I->last_time = time;
    return fmi2OK;
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx)
{
    INSTANCE(c, "fmi2SetContinuousStates", fmi2Error);
    if (!me_call(I, "fmi2SetContinuousStates", M_CONT)) return fmi2Error;
    if (!me_size(I, "fmi2SetContinuousStates", x, nx, I->m->n_x, "x")) return fmi2Error;
    if (I->m->me->set_states(I->k, x, &I->msg) != FOB_OK) {
        log_msg(I, fmi2Error, "fmi2SetContinuousStates(t = %s): %s", fmt(I->last_time).s, I->msg.text);
        return fmi2Error;
    }
    I->y_dirty = 1;
    return fmi2OK;
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx)
{
    INSTANCE(c, "fmi2GetDerivatives", fmi2Error);
    if (!me_call(I, "fmi2GetDerivatives", M_ME_READ)) return fmi2Error;
    if (!me_size(I, "fmi2GetDerivatives", derivatives, nx, I->m->n_x, "derivatives")) return fmi2Error;
    int st = I->m->me->derivatives(I->k, I->ureal, derivatives, &I->msg);
    if (st != FOB_OK) {
        log_msg(I, st == FOB_DISCARD ? fmi2Discard : fmi2Error, "fmi2GetDerivatives(t = %s): %s", fmt(I->last_time).s,
                I->msg.text);
        return st == FOB_DISCARD ? fmi2Discard : fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni)
{
    INSTANCE(c, "fmi2GetEventIndicators", fmi2Error);
    if (!me_call(I, "fmi2GetEventIndicators", M_ME_READ)) return fmi2Error;
    if (!me_size(I, "fmi2GetEventIndicators", eventIndicators, ni, I->m->n_z, "event indicators")) return fmi2Error;
    I->m->me->indicators(I->k, eventIndicators);
    return fmi2OK;
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx)
{
    INSTANCE(c, "fmi2GetContinuousStates", fmi2Error);
    if (!me_call(I, "fmi2GetContinuousStates", M_ME_READ)) return fmi2Error;
    if (!me_size(I, "fmi2GetContinuousStates", x, nx, I->m->n_x, "x")) return fmi2Error;
    I->m->me->get_states(I->k, x);
    return fmi2OK;
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx)
{
    INSTANCE(c, "fmi2GetNominalsOfContinuousStates", fmi2Error);
    if (!me_call(I, "fmi2GetNominalsOfContinuousStates", M_INST | M_ME_READ)) return fmi2Error;
    if (!me_size(I, "fmi2GetNominalsOfContinuousStates", x_nominal, nx, I->m->n_x, "nominals")) return fmi2Error;
    I->m->me->nominals(I->k, x_nominal);
    return fmi2OK;
}
