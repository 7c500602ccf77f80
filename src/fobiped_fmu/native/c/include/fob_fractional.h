/* fob_fractional.h -- the fractional operators of fobiped_fmu.fractional in C (kernels/fractional.c).
 *
 * The C twin of CaputoDerivative / RiemannLiouvilleIntegral (fractional/operators.py, the engines
 * of fractional/_engines.py, docs/equations.md section 7), same numbers in the same order:
 *
 *   kind FOB_FRAC_CAPUTO: D^alpha, L1 scheme on the piecewise-linear interpolant of the samples
 *   kind FOB_FRAC_RL:     D^-alpha, product trapezoid on the same interpolant
 *   method FOB_FRAC_SOE:  history kernel as a sum of exponentials (the nodes/weights of _soe.py,
 *                         computed here by the same construction), constant cost per step
 *   method FOB_FRAC_FULL: every sample kept (the reference), O(n) work per step
 *   alpha = 1:            exact for both methods: backward difference / trapezoid rule
 *
 * The method codes are the FMI Integer codes of the `method` parameter (0 = soe, 1 = full).
 *
 * Semantics (operators.py): the first step after create/reset is the sample at t0; its h is
 * validated but unused and the output is 0. Every later step(x, h) is the sample at t_prev + h, h
 * may change from call to call.
 *
 * Memory: create allocates everything the SOE and alpha = 1 engines need; their step never
 * allocates. The full-memory engines store every sample: their tables start at `reserve` samples
 * (create; at least 1024) and grow geometrically (doubling) inside step only when a sample does
 * not fit; a failed allocation is FOB_ERROR with the state unchanged. Pass the run's number of
 * steps (+1) as `reserve` to allocate once.
 *
 * No globals; an operator is an opaque heap object, any number per process.
 */
#ifndef FOB_FRACTIONAL_H
#define FOB_FRACTIONAL_H

#include <stddef.h>

#include "fob_kernel.h"

#ifdef __cplusplus
extern "C" {
#endif

enum { FOB_FRAC_CAPUTO = 0, FOB_FRAC_RL = 1 };     /* kind */
enum { FOB_FRAC_SOE = 0, FOB_FRAC_FULL = 1 };      /* method (FMI codes of `method`) */

/* the SOE's validity range and tolerance (_soe.py DELTA, TMAX, TOL) */
#define FOB_SOE_DELTA 1e-5
#define FOB_SOE_TMAX 1e5
#define FOB_SOE_TOL 2e-10

typedef struct fob_frac fob_frac;

/* A new operator. alpha in (0, 1] (FOB_ERROR naming `name` otherwise, as the Python
   ParameterError), channels >= 1, method FOB_FRAC_SOE | FOB_FRAC_FULL (ignored at alpha = 1, as in
   Python), reserve: initial full-memory capacity in samples (0 = the default 1024).
   `name` labels the messages (e.g. "alpha", "sigma"); NULL = "alpha". *op is NULL on error. */
int fob_frac_create(fob_frac **op, int kind, double alpha, int channels, int method, size_t reserve,
                    const char *name, fob_msg *msg);
void fob_frac_destroy(fob_frac *op);            /* NULL is fine */

/* forget the history: the next step is the sample at t0 (no allocation) */
void fob_frac_reset(fob_frac *op);

/* Take the sample x[0..channels) at t_prev + h and write the operator's value into out[0..channels)
   (out may not alias x). FOB_DISCARD for a non-finite x element or h not finite > 0 (message names
   x[i] / h and the value), FOB_ERROR when a full-memory table cannot grow; the state is unchanged
   on any error. */
int fob_frac_step(fob_frac *op, const double *x, double h, double *out, fob_msg *msg);

/* The value step(x, h) would give, the state untouched (Python's peek). Never allocates (it
   writes only the operator's scratch and coefficient cache, hence the non-const op). */
int fob_frac_peek(fob_frac *op, const double *x, double h, double *out, fob_msg *msg);

/* step = prepare + commit. prepare computes the value (into out, same checks and errors as step)
   and keeps the result pending; commit makes it the state (cannot fail: prepare did any
   allocation). A kernel prepares all its operators, checks its outputs, then commits them all,
   so a non-finite output leaves every memory untouched. Any other call on the operator (step,
   peek, reset, permute, restore) drops a pending result; commit without one does nothing. */
int fob_frac_prepare(fob_frac *op, const double *x, double h, double *out, fob_msg *msg);
void fob_frac_commit(fob_frac *op);

/* New channel i takes the history of old channel perm[i] (numpy x[perm]): the "relabel" memory
   policy. perm must be a permutation of 0..channels-1 (checked: FOB_ERROR, nothing changed). */
int fob_frac_permute(fob_frac *op, const int *perm, fob_msg *msg);

/* configuration and counters */
int fob_frac_channels(const fob_frac *op);
int fob_frac_kind(const fob_frac *op);
double fob_frac_alpha(const fob_frac *op);
long fob_frac_samples(const fob_frac *op);      /* samples since create/reset (Python `samples`) */
double fob_frac_elapsed(const fob_frac *op);    /* time since t0 (Python `elapsed`) */
int fob_frac_terms(const fob_frac *op);         /* SOE modes K (0 for full / alpha = 1) */
const char *fob_frac_engine(const fob_frac *op); /* the Python engine name ("l1_soe", ...) */

/* the SOE nodes s[0..K) (ascending) and weights w[0..K) of u^-beta (_soe.soe_kernel(beta)), as the
   engines use them (beta = alpha for Caputo, 1 - alpha for RL); for tests. Returns K, 0 (and
   NULLs) for the full-memory and alpha = 1 engines. The arrays are the operator's own. */
int fob_frac_soe_kernel(const fob_frac *op, const double **s, const double **w);

/* Stand-alone: compute the SOE of u^-beta into freshly malloc'ed *s, *w (caller frees). Returns K,
   or 0 on error (beta outside (0, 1), out of memory; message in msg). */
int fob_soe_build(double beta, double **s, double **w, fob_msg *msg);

/* State as bytes inside a kernel's blob: size, write, read back. The blob records kind, method,
   alpha, channels, K and the history; restore checks them against the operator (FOB_ERROR with a
   message on a mismatch or a short/malformed blob, keeping the old state). A restored operator
   continues bit for bit. */
size_t fob_frac_state_size(const fob_frac *op);
void fob_frac_save(const fob_frac *op, fob_writer *w);
int fob_frac_restore(fob_frac *op, fob_reader *r, fob_msg *msg);

#ifdef __cplusplus
}
#endif

#endif /* FOB_FRACTIONAL_H */
