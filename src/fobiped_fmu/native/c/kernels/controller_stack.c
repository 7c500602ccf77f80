/* fob-deps: */
/* controller_stack.c -- the composite kernel of controller_stack.h: child kernels stepped as one block
 * in the order and wiring of a generated table (fob_stack_spec). See the header for the semantics. */
#include "controller_stack.h"

#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define STACK_TAG "fob:stack"
#define STACK_VERSION 1

typedef struct child_inst {
    void *k;
    double *ureal, *yreal;
    int *uint_, *yint;
    int wire_begin, wire_end;   /* its input wires: spec->wires[wire_begin .. wire_end) */
} child_inst;

typedef struct stack {
    const fob_stack_spec *spec;
    int n_sampled;
    child_inst *c;
    double *yreal;   /* the composite's outputs */
    int *yint;
} stack;

static void *alloc0(size_t n, size_t size) { return calloc(n ? n : 1, size); }

static void free_stack(stack *S)
{
    if (!S) return;
    if (S->c) {
        for (int i = 0; i < S->spec->n_children; i++) {
            child_inst *c = &S->c[i];
            if (c->k) S->spec->children[i].kernel->destroy(c->k);
            free(c->ureal);
            free(c->yreal);
            free(c->uint_);
            free(c->yint);
        }
    }
    free(S->c);
    free(S->yreal);
    free(S->yint);
    free(S);
}

static void load_input_starts(const fob_stack_child *ch, child_inst *c)
{
    if (ch->n_ureal) memcpy(c->ureal, ch->ureal_start, sizeof(double) * (size_t)ch->n_ureal);
    if (ch->n_uint) memcpy(c->uint_, ch->uint_start, sizeof(int) * (size_t)ch->n_uint);
}

static void read_child_outputs(const stack *S, int i)
{
    S->spec->children[i].kernel->outputs(S->c[i].k, S->c[i].yreal, S->c[i].yint);
}

/* 1 when the wire is well formed for this spec (checked once at create) */
static int wire_ok(const fob_stack_spec *sp, const fob_stack_wire *w)
{
    const fob_stack_child *src = (w->src_child >= 0 && w->src_child < sp->n_children) ? &sp->children[w->src_child] : NULL;
    int src_int;
    switch (w->src_kind) {
    case FOB_W_UREAL: src_int = 0; if (w->src_index < 0 || w->src_index >= sp->n_ureal) return 0; break;
    case FOB_W_UINT: src_int = 1; if (w->src_index < 0 || w->src_index >= sp->n_uint) return 0; break;
    case FOB_W_YREAL: src_int = 0; if (!src || w->src_index < 0 || w->src_index >= src->n_yreal) return 0; break;
    case FOB_W_YINT: src_int = 1; if (!src || w->src_index < 0 || w->src_index >= src->n_yint) return 0; break;
    case FOB_W_CUREAL: src_int = 0; if (!src || w->src_index < 0 || w->src_index >= src->n_ureal) return 0; break;
    default: return 0;
    }
    if (src_int != (w->dst_int != 0)) return 0;
    if (w->dst_child < 0) return w->dst_index >= 0 && w->dst_index < (w->dst_int ? sp->n_yint : sp->n_yreal);
    if (w->dst_child >= sp->n_children) return 0;
    const fob_stack_child *dst = &sp->children[w->dst_child];
    return w->dst_index >= 0 && w->dst_index < (w->dst_int ? dst->n_uint : dst->n_ureal);
}

static double real_of(const stack *S, const fob_stack_wire *w, const double *ureal)
{
    switch (w->src_kind) {
    case FOB_W_UREAL: return ureal[w->src_index];
    case FOB_W_YREAL: return S->c[w->src_child].yreal[w->src_index];
    default: return S->c[w->src_child].ureal[w->src_index];   /* FOB_W_CUREAL */
    }
}

static int int_of(const stack *S, const fob_stack_wire *w, const int *uint_)
{
    return w->src_kind == FOB_W_UINT ? uint_[w->src_index] : S->c[w->src_child].yint[w->src_index];
}

static void gather(stack *S, int i, const double *ureal, const int *uint_)
{
    child_inst *c = &S->c[i];
    for (int j = c->wire_begin; j < c->wire_end; j++) {
        const fob_stack_wire *w = &S->spec->wires[j];
        if (w->dst_int)
            c->uint_[w->dst_index] = int_of(S, w, uint_);
        else
            c->ureal[w->dst_index] = real_of(S, w, ureal);
    }
}

int fob_stack_create(const fob_stack_spec *sp, void **self, const fob_dims *dims, fob_msg *msg)
{
    *self = NULL;
    if (dims->n_preal != 0 || dims->n_pint != 0 || dims->n_pstr != 0 || dims->n_ureal != sp->n_ureal ||
        dims->n_uint != sp->n_uint || dims->n_yreal != sp->n_yreal || dims->n_yint != sp->n_yint)
        return fob_fail(msg, FOB_ERROR,
                        "%s: table mismatch (n_preal %d, n_pint %d, n_pstr %d, n_ureal %d, n_uint %d, n_yreal %d, "
                        "n_yint %d; expected 0, 0, 0, %d, %d, %d, %d: the scenario is bound inside)",
                        sp->name, dims->n_preal, dims->n_pint, dims->n_pstr, dims->n_ureal, dims->n_uint,
                        dims->n_yreal, dims->n_yint, sp->n_ureal, sp->n_uint, sp->n_yreal, sp->n_yint);
    stack *S = calloc(1, sizeof *S);
    if (!S) return fob_fail(msg, FOB_ERROR, "%s: out of memory", sp->name);
    S->spec = sp;
    S->c = calloc((size_t)(sp->n_children ? sp->n_children : 1), sizeof *S->c);
    S->yreal = alloc0((size_t)sp->n_yreal, sizeof(double));
    S->yint = alloc0((size_t)sp->n_yint, sizeof(int));
    if (!S->c || !S->yreal || !S->yint) {
        free_stack(S);
        return fob_fail(msg, FOB_ERROR, "%s: out of memory", sp->name);
    }
    /* sampled children first; wires grouped by destination in child order */
    int integrating_seen = 0, next = 0;
    for (int i = 0; i < sp->n_children; i++) {
        const fob_stack_child *ch = &sp->children[i];
        if (ch->kernel->sampled) {
            if (integrating_seen) {
                free_stack(S);
                return fob_fail(msg, FOB_ERROR, "%s: child %s is sampled but follows an integrating child",
                                sp->name, ch->instance);
            }
            S->n_sampled++;
        } else {
            integrating_seen = 1;
        }
        child_inst *c = &S->c[i];
        c->wire_begin = next;
        while (next < sp->n_wires && sp->wires[next].dst_child == i) next++;
        c->wire_end = next;
    }
    if (next != sp->n_wires) {
        free_stack(S);
        return fob_fail(msg, FOB_ERROR, "%s: wire %d is out of child order", sp->name, next);
    }
    for (int j = 0; j < sp->n_wires; j++)
        if (!wire_ok(sp, &sp->wires[j])) {
            free_stack(S);
            return fob_fail(msg, FOB_ERROR, "%s: input wire %d is malformed", sp->name, j);
        }
    for (int j = 0; j < sp->n_outs; j++)
        if (sp->outs[j].dst_child != -1 || !wire_ok(sp, &sp->outs[j])) {
            free_stack(S);
            return fob_fail(msg, FOB_ERROR, "%s: output wire %d is malformed", sp->name, j);
        }
    for (int i = 0; i < sp->n_children; i++) {
        const fob_stack_child *ch = &sp->children[i];
        child_inst *c = &S->c[i];
        c->ureal = alloc0((size_t)ch->n_ureal, sizeof(double));
        c->uint_ = alloc0((size_t)ch->n_uint, sizeof(int));
        c->yreal = alloc0((size_t)ch->n_yreal, sizeof(double));
        c->yint = alloc0((size_t)ch->n_yint, sizeof(int));
        if (!c->ureal || !c->uint_ || !c->yreal || !c->yint) {
            free_stack(S);
            return fob_fail(msg, FOB_ERROR, "%s: out of memory", sp->name);
        }
        fob_dims d;
        d.robot = ch->robot;
        d.n_preal = ch->n_preal;
        d.n_pint = ch->n_pint;
        d.n_pstr = ch->n_pstr;
        d.n_ureal = ch->n_ureal;
        d.n_uint = ch->n_uint;
        d.n_yreal = ch->n_yreal;
        d.n_yint = ch->n_yint;
        fob_msg cm;
        cm.text[0] = '\0';
        int st = ch->kernel->create(&c->k, &d, ch->preal, ch->pint, ch->pstr, &cm);
        if (st != FOB_OK || !c->k) {
            if (st == FOB_OK) st = FOB_ERROR;
            if (c->k) ch->kernel->destroy(c->k);
            c->k = NULL;
            free_stack(S);
            return fob_fail(msg, st, "%s: %s", ch->instance, cm.text);
        }
        load_input_starts(ch, c);
        read_child_outputs(S, i);
    }
    *self = S;
    return FOB_OK;
}

void fob_stack_destroy(void *self) { free_stack(self); }

int fob_stack_tune(void *self, const double *preal, const int *pint, fob_msg *msg)
{
    (void)self;
    (void)preal;
    (void)pint;
    (void)msg;
    return FOB_OK;   /* no FMI parameters: the scenario is bound inside */
}

void fob_stack_reset(void *self)
{
    stack *S = self;
    const fob_stack_spec *sp = S->spec;
    for (int i = 0; i < sp->n_children; i++) {
        sp->children[i].kernel->reset(S->c[i].k);
        load_input_starts(&sp->children[i], &S->c[i]);
        read_child_outputs(S, i);
    }
    memset(S->yreal, 0, sizeof(double) * (size_t)sp->n_yreal);
    memset(S->yint, 0, sizeof(int) * (size_t)sp->n_yint);
}

static int child_failed(const stack *S, int i, int st, int stepped, const fob_msg *cm, fob_msg *msg)
{
    const char *who = S->spec->children[i].instance;
    if (st == FOB_DISCARD && !stepped) return fob_fail(msg, FOB_DISCARD, "%s: %s", who, cm->text);
    if (st == FOB_DISCARD)
        return fob_fail(msg, FOB_ERROR, "%s: %s (after the blocks before it stepped: the controller's state "
                        "has moved; reset it or restore an FMU state)", who, cm->text);
    return fob_fail(msg, FOB_ERROR, "%s: %s", who, cm->text);
}

int fob_stack_step(void *self, double t, double h, const double *ureal, const int *uint_, fob_msg *msg)
{
    stack *S = self;
    const fob_stack_spec *sp = S->spec;
    fob_msg cm;
    int stepped = 0;
    for (int i = 0; i < S->n_sampled; i++) {
        gather(S, i, ureal, uint_);
        cm.text[0] = '\0';
        int st = sp->children[i].kernel->step(S->c[i].k, t, h, S->c[i].ureal, S->c[i].uint_, &cm);
        if (st != FOB_OK) return child_failed(S, i, st, stepped, &cm, msg);
        read_child_outputs(S, i);
        stepped = 1;
    }
    for (int i = S->n_sampled; i < sp->n_children; i++) gather(S, i, ureal, uint_);
    for (int i = S->n_sampled; i < sp->n_children; i++) {
        cm.text[0] = '\0';
        int st = sp->children[i].kernel->step(S->c[i].k, t, h, S->c[i].ureal, S->c[i].uint_, &cm);
        if (st != FOB_OK) return child_failed(S, i, st, stepped, &cm, msg);
        stepped = 1;
    }
    /* the composite's outputs (a child input source reads what it read at t_k) before the
       integrating children's outputs move to t_(k+1) */
    for (int j = 0; j < sp->n_outs; j++) {
        const fob_stack_wire *w = &sp->outs[j];
        if (w->dst_int)
            S->yint[w->dst_index] = int_of(S, w, uint_);
        else
            S->yreal[w->dst_index] = real_of(S, w, ureal);
    }
    for (int i = S->n_sampled; i < sp->n_children; i++) read_child_outputs(S, i);
    return FOB_OK;
}

void fob_stack_outputs(const void *self, double *yreal, int *yint)
{
    const stack *S = self;
    memcpy(yreal, S->yreal, sizeof(double) * (size_t)S->spec->n_yreal);
    memcpy(yint, S->yint, sizeof(int) * (size_t)S->spec->n_yint);
}

static void write_state(const stack *S, fob_writer *w)
{
    const fob_stack_spec *sp = S->spec;
    char tag[16] = STACK_TAG;
    int32_t head[4] = {STACK_VERSION, sp->n_children, sp->n_yreal, sp->n_yint};
    fob_put(w, tag, sizeof tag);
    fob_put(w, head, sizeof head);
    fob_put(w, S->yreal, sizeof(double) * (size_t)sp->n_yreal);
    fob_put(w, S->yint, sizeof(int) * (size_t)sp->n_yint);
    for (int i = 0; i < sp->n_children; i++) {
        const fob_kernel *K = sp->children[i].kernel;
        uint32_t nlen = (uint32_t)strlen(sp->children[i].instance);
        uint64_t kn = K->state_size(S->c[i].k);
        FOB_PUT(w, nlen);
        fob_put(w, sp->children[i].instance, nlen);
        FOB_PUT(w, kn);
        if (w->p) K->save(S->c[i].k, w->p);
        if (w->p) w->p += kn;
        w->n += (size_t)kn;
    }
}

size_t fob_stack_state_size(const void *self)
{
    fob_writer w = {NULL, 0};
    write_state(self, &w);
    return w.n;
}

void fob_stack_save(const void *self, unsigned char *buf)
{
    fob_writer w = {buf, 0};
    write_state(self, &w);
}

/* restore without the roll-back (restore_all wraps it) */
static int restore_children(stack *S, const unsigned char *buf, size_t len, fob_msg *msg)
{
    const fob_stack_spec *sp = S->spec;
    fob_reader r = {buf, len, 0};
    char tag[16];
    int32_t head[4] = {0, 0, 0, 0};
    fob_get(&r, tag, sizeof tag);
    fob_get(&r, head, sizeof head);
    if (r.bad || memcmp(tag, STACK_TAG, sizeof STACK_TAG) != 0)
        return fob_fail(msg, FOB_ERROR, "%s state: not a controller-stack state blob (%zu bytes)", sp->name, len);
    if (head[0] != STACK_VERSION)
        return fob_fail(msg, FOB_ERROR, "%s state: version %d, expected %d", sp->name, (int)head[0], STACK_VERSION);
    if (head[1] != sp->n_children || head[2] != sp->n_yreal || head[3] != sp->n_yint)
        return fob_fail(msg, FOB_ERROR, "%s state: %d children, %d + %d outputs; expected %d, %d + %d", sp->name,
                        (int)head[1], (int)head[2], (int)head[3], sp->n_children, sp->n_yreal, sp->n_yint);
    const unsigned char *yr = r.p;
    size_t nyr = sizeof(double) * (size_t)sp->n_yreal, nyi = sizeof(int) * (size_t)sp->n_yint;
    if (r.left < nyr + nyi) return fob_fail(msg, FOB_ERROR, "%s state: truncated (%zu bytes)", sp->name, len);
    r.p += nyr + nyi;
    r.left -= nyr + nyi;
    for (int i = 0; i < sp->n_children; i++) {
        const char *name = sp->children[i].instance;
        uint32_t nlen = 0;
        uint64_t kn = 0;
        if (!FOB_GET(&r, nlen) || nlen != strlen(name) || r.left < nlen || memcmp(r.p, name, nlen) != 0)
            return fob_fail(msg, FOB_ERROR, "%s state: child %d is not %s", sp->name, i, name);
        r.p += nlen;
        r.left -= nlen;
        if (!FOB_GET(&r, kn) || kn > r.left)
            return fob_fail(msg, FOB_ERROR, "%s state: the blob of %s is truncated", sp->name, name);
        fob_msg cm;
        cm.text[0] = '\0';
        if (sp->children[i].kernel->restore(S->c[i].k, r.p, (size_t)kn, &cm) != FOB_OK)
            return fob_fail(msg, FOB_ERROR, "%s: %s", name, cm.text);
        r.p += kn;
        r.left -= (size_t)kn;
    }
    if (r.left != 0)
        return fob_fail(msg, FOB_ERROR, "%s state: %zu bytes left over", sp->name, r.left);
    memcpy(S->yreal, yr, nyr);
    memcpy(S->yint, yr + nyr, nyi);
    for (int i = 0; i < sp->n_children; i++) read_child_outputs(S, i);
    return FOB_OK;
}

int fob_stack_restore(void *self, const unsigned char *buf, size_t len, fob_msg *msg)
{
    stack *S = self;
    /* a blob refused half-way must leave the old state: keep it, put it back on failure */
    size_t n = fob_stack_state_size(S);
    unsigned char *old = malloc(n ? n : 1);
    if (!old) return fob_fail(msg, FOB_ERROR, "%s state: out of memory", S->spec->name);
    fob_stack_save(S, old);
    int st = restore_children(S, buf, len, msg);
    if (st != FOB_OK) {
        fob_msg ignored;
        restore_children(S, old, n, &ignored);
    }
    free(old);
    return st;
}
