/* fob_kernel.h -- the contract between a block kernel and its hosts (the one FMI 2.0 shell, the
 * Python ctypes harness, the C test host). Plain C99; knows nothing of FMI.
 *
 * A kernel is the C twin of one Python core (fobiped_fmu cores, docs/architecture.md "The Core
 * protocol"): same parameters, same ports in the same order, same discrete-time semantics
 * (sampled or integrating), same numbers. Its data is flat and positional:
 *
 *   parameters  in the order of the Python FMU's ParamSpec list (fmi.factories ... parameters(core)):
 *               every Real scalar / element (row-major for matrices) -> preal[]
 *               every Integer and Boolean scalar / element (Boolean as 0/1, enumerations as their
 *               Integer code)                                        -> pint[]
 *               every String                                         -> pstr[]
 *   inputs      in the order of core.input_ports(), vector elements in order:
 *               Real -> ureal[], Integer and Boolean -> uint[]
 *   outputs     in the order of core.output_ports(): Real -> yreal[], Integer and Boolean -> yint[]
 *
 * The kernel is told the counts at create (fob_dims) and checks them against what it expects for
 * its parameters, so a table / kernel mismatch is an error at instantiation, never a wrong read.
 *
 * No globals: all state lives in the instance the kernel allocates (many instances per process).
 */
#ifndef FOB_KERNEL_H
#define FOB_KERNEL_H

#include <stddef.h>

#ifdef __cplusplus
extern "C" {
#endif

/* statuses (mapped 1:1 to fmi2OK / fmi2Discard / fmi2Error by the shell) */
enum { FOB_OK = 0, FOB_DISCARD = 1, FOB_ERROR = 2 };

/* a message for the host's logger: the kernel writes one line naming the variable and its value */
#define FOB_MSG_LEN 512
typedef struct fob_msg { char text[FOB_MSG_LEN]; } fob_msg;

/* formats into msg->text (printf-style) and returns status (fob_common.c) */
int fob_fail(fob_msg *msg, int status, const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 3, 4)))
#endif
    ;

struct fob_robot;                   /* the generated robot model (fob_robot.h), for kernels that bind one */

typedef struct fob_dims {
    const struct fob_robot *robot;  /* the FMU's robot (plant, FSMC, adaptive estimator, gaits), else NULL */
    int n_preal, n_pint, n_pstr;    /* parameter counts */
    int n_ureal, n_uint;             /* input counts */
    int n_yreal, n_yint;             /* output counts */
} fob_dims;

typedef struct fob_kernel {
    const char *block;     /* "plant", "gait", "fopid", "fsmc", ... as in the Python catalogue */
    int sampled;           /* 1: sampled block (outputs at t_k from inputs at t_k, feedthrough);
                              0: integrating block (outputs at t_k + h; initial outputs after create) */

    /* validate the parameters (FOB_ERROR + message naming the parameter and value), allocate and
       reset the instance; *self is NULL on error */
    int (*create)(void **self, const fob_dims *dims, const double *preal, const int *pint,
                  const char *const *pstr, fob_msg *msg);
    void (*destroy)(void *self);
    /* tunable parameters changed between steps: the full parameter vectors again (validated) */
    int (*tune)(void *self, const double *preal, const int *pint, fob_msg *msg);
    /* back to the state right after create */
    void (*reset)(void *self);
    /* one communication step (docs/architecture.md, discrete-time semantics). Non-finite input:
       FOB_DISCARD naming it, state unchanged. Non-finite result: FOB_DISCARD naming the output,
       state unchanged. */
    int (*step)(void *self, double t, double h, const double *ureal, const int *uint_,
                fob_msg *msg);
    /* the current outputs (valid after create: an integrating block's initial outputs) */
    void (*outputs)(const void *self, double *yreal, int *yint);

    /* state as bytes (fractional memories included): size, write, read back. restore validates
       (block, dims, lengths) and gives FOB_ERROR on a malformed blob, keeping the old state. */
    size_t (*state_size)(const void *self);
    void (*save)(const void *self, unsigned char *buf);
    int (*restore)(void *self, const unsigned char *buf, size_t len, fob_msg *msg);
} fob_kernel;

#ifdef __cplusplus
}
#endif
/* state blobs: a little writer/reader over a byte buffer (fob_common.c). Every blob starts with
   fob_blob_header(block, version) so restore can refuse a blob of another block. */
typedef struct fob_writer { unsigned char *p; size_t n; } fob_writer;
typedef struct fob_reader { const unsigned char *p; size_t left; int bad; } fob_reader;
void fob_put(fob_writer *w, const void *src, size_t n);        /* w->p == NULL: only counts n */
int fob_get(fob_reader *r, void *dst, size_t n);               /* 0 and r->bad = 1 when short */
#define FOB_PUT(w, x) fob_put((w), &(x), sizeof(x))
#define FOB_GET(r, x) fob_get((r), &(x), sizeof(x))

/* 1 when every x[0..n) is finite; else 0 and *bad = the first non-finite index */
int fob_all_finite(const double *x, int n, int *bad);

#endif /* FOB_KERNEL_H */
