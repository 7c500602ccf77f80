/* controller_stack.h -- a composite kernel: several block kernels (fob_kernel.h) stepped as one, in
 * a fixed order and wiring given as data (the exported controller, fobiped export-controller --native).
 *
 * The table (fob_stack_spec) is generated per FMU by fobiped_fmu.native.controller from the loop's
 * connection table (fobiped_fmu.loop.table.loop_links) and the scenario's block parameters; this
 * file and controller_stack.c know no robot, block or port name. Plain C99, no globals: an
 * instance holds its children's instances.
 *
 * Step (docs/architecture.md, "Discrete-time semantics", Gauss-Seidel):
 *   the sampled children in table order, each gathering its inputs right before its step (so it
 *   reads the outputs of the children stepped before it at this sample); then the integrating
 *   children, all gathering their inputs first (the values at t_k), then stepping. Then the
 *   composite's outputs are gathered from the children's outputs (or from what a child read at t_k).
 *   A child input no wire feeds keeps its start value.
 * Errors: a child's FOB_DISCARD before any child has stepped is FOB_DISCARD (state unchanged); once
 *   a child has stepped, a later child's failure is FOB_ERROR (the state has moved: the host resets
 *   or restores a state), as the pythonfmu controller FMU marks itself failed. Messages name the
 *   child instance ("fsmc: ...").
 * State blob: "fob:stack" tag, version, number of children, the composite's outputs, then per child
 *   its instance name's length and bytes, its blob length (u64) and blob (the child's own format).
 */
#ifndef FOB_CONTROLLER_STACK_H
#define FOB_CONTROLLER_STACK_H

#include "fob_kernel.h"

/* where a wired value comes from */
enum {
    FOB_W_UREAL = 0, /* the composite's Real input  [index] */
    FOB_W_UINT = 1,  /* the composite's Integer/Boolean input [index] */
    FOB_W_YREAL = 2, /* child[child]'s Real output [index] */
    FOB_W_YINT = 3,  /* child[child]'s Integer/Boolean output [index] */
    FOB_W_CUREAL = 4 /* child[child]'s Real input [index] as it read it at t_k (e.g. fsmc.d_hat) */
};

/* one scalar connection: destination (a child's input, or the composite's output) <- source */
typedef struct fob_stack_wire {
    int dst_child;   /* child index; -1: the composite's output */
    int dst_int;     /* 0: Real store (ureal / yreal), 1: Integer store (uint / yint) */
    int dst_index;
    int src_kind;    /* FOB_W_* */
    int src_child;   /* for FOB_W_YREAL / FOB_W_YINT / FOB_W_CUREAL */
    int src_index;
} fob_stack_wire;

typedef struct fob_stack_child {
    const char *instance;              /* "gait", "fopid", ... */
    const fob_kernel *kernel;
    const struct fob_robot *robot;     /* passed in its fob_dims */
    int n_preal, n_pint, n_pstr, n_ureal, n_uint, n_yreal, n_yint;
    const double *preal;               /* the bound parameters (flattened as its FMU's ParamSpecs) */
    const int *pint;
    const char *const *pstr;
    const double *ureal_start;         /* start values of its inputs (kept by unwired ones) */
    const int *uint_start;
} fob_stack_child;

typedef struct fob_stack_spec {
    const char *name;                  /* model identifier, for messages */
    int n_children;
    const fob_stack_child *children;   /* sampled ones first, in step order */
    int n_wires;
    const fob_stack_wire *wires;       /* child inputs, grouped by destination child, in child order */
    int n_outs;
    const fob_stack_wire *outs;        /* the composite's outputs (dst_child = -1) */
    int n_ureal, n_uint, n_yreal, n_yint;  /* the composite's counts (checked at create) */
} fob_stack_spec;

/* the fob_kernel functions of a stack; create takes its table (the generated file's kernel wraps it) */
int fob_stack_create(const fob_stack_spec *spec, void **self, const fob_dims *dims, fob_msg *msg);
void fob_stack_destroy(void *self);
int fob_stack_tune(void *self, const double *preal, const int *pint, fob_msg *msg);
void fob_stack_reset(void *self);
int fob_stack_step(void *self, double t, double h, const double *ureal, const int *uint_, fob_msg *msg);
void fob_stack_outputs(const void *self, double *yreal, int *yint);
size_t fob_stack_state_size(const void *self);
void fob_stack_save(const void *self, unsigned char *buf);
int fob_stack_restore(void *self, const unsigned char *buf, size_t len, fob_msg *msg);

#endif /* FOB_CONTROLLER_STACK_H */
