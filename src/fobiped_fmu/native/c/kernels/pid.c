/* fob-deps: kernels/fopid.c */
/* pid.c -- the integer-order PID outer loop (fobiped_fmu/control/pid.py) for the FMU Pid2.
 *
 * As in Python, the PID is the FOPID at alpha = 1 (one piece of code): this kernel translates its
 * parameters into the FOPID kernel's (kernels/fopid.c) and forwards every call to it.
 *   Pid2 parameters:  preal = Kp, Kd, Ki (tunable); pint = memory_policy (0 keep, 1 relabel, 2 reset)
 *   FOPID parameters: preal = alpha = 1, Kp, Kd, Ki, Tf = 0; pint = method = 0 (soe; exact at
 *                     alpha = 1: backward difference and trapezoid), memory_policy
 * Ports, state and blobs are the FOPID's (the blob is tagged as a FOPID state).
 */
#include "fob_kernel.h"

extern const fob_kernel fob_kernel_fopid;

static void to_fopid(const double *preal, const int *pint, double fr[5], int fi[2])
{
    fr[0] = 1.0;      /* alpha */
    fr[1] = preal[0]; /* Kp */
    fr[2] = preal[1]; /* Kd */
    fr[3] = preal[2]; /* Ki */
    fr[4] = 0.0;      /* Tf: no derivative filter (PidParams has none) */
    fi[0] = 0;        /* method soe (PidParams.as_fopid keeps the FOPID's default) */
    fi[1] = pint[0];  /* memory_policy */
}

static int pid_create(void **self, const fob_dims *dims, const double *preal, const int *pint,
                      const char *const *pstr, fob_msg *msg)
{
    *self = NULL;
    if (dims->n_preal != 3 || dims->n_pint != 1 || dims->n_pstr != 0)
        return fob_fail(msg, FOB_ERROR, "pid: table mismatch (n_preal %d, n_pint %d, n_pstr %d; expected 3, 1, 0)",
                        dims->n_preal, dims->n_pint, dims->n_pstr);
    double fr[5];
    int fi[2];
    to_fopid(preal, pint, fr, fi);
    fob_dims d = *dims;
    d.n_preal = 5;
    d.n_pint = 2;
    return fob_kernel_fopid.create(self, &d, fr, fi, pstr, msg);
}

static void pid_destroy(void *self) { fob_kernel_fopid.destroy(self); }

static int pid_tune(void *self, const double *preal, const int *pint, fob_msg *msg)
{
    double fr[5];
    int fi[2];
    to_fopid(preal, pint, fr, fi);
    return fob_kernel_fopid.tune(self, fr, fi, msg);
}

static void pid_reset(void *self) { fob_kernel_fopid.reset(self); }

static int pid_step(void *self, double t, double h, const double *ureal, const int *uint_, fob_msg *msg)
{
    return fob_kernel_fopid.step(self, t, h, ureal, uint_, msg);
}

static void pid_outputs(const void *self, double *yreal, int *yint) { fob_kernel_fopid.outputs(self, yreal, yint); }

static size_t pid_state_size(const void *self) { return fob_kernel_fopid.state_size(self); }

static void pid_save(const void *self, unsigned char *buf) { fob_kernel_fopid.save(self, buf); }

static int pid_restore(void *self, const unsigned char *buf, size_t len, fob_msg *msg)
{
    return fob_kernel_fopid.restore(self, buf, len, msg);
}

const fob_kernel fob_kernel_pid = {
    "pid", 1,
    pid_create, pid_destroy, pid_tune, pid_reset, pid_step, pid_outputs,
    pid_state_size, pid_save, pid_restore,
};
