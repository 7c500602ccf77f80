/* fob_me.h -- the Model Exchange extension of a kernel (beside fob_kernel.h, which stays the
 * co-simulation contract). A kernel that can also be integrated by the importer's solver (the
 * hybrid plant) exports one fob_me_kernel next to its fob_kernel; the one FMI 2.0 shell
 * (fmi2/fob_fmi2.c) serves fmi2ModelExchange instances through it. Plain C99; knows nothing of FMI.
 *
 * The instance is the kernel's own (created, reset, saved and restored by fob_kernel); the
 * extension only reads and writes its continuous state and asks for derivatives, event indicators
 * and the event update. Semantics (docs/model-exchange.md, the pythonfmu3 ME plant's):
 *
 *   x            the continuous states (n_states(self) doubles), in the order the model description
 *                lists them (the plant: q[1..n], p[1..n])
 *   set_states   takes x as the current state: the outputs become functions of it; no discrete
 *                state changes (no fall latched, no impact): that happens only in event_update.
 *                A non-finite x: FOB_ERROR naming the element, state unchanged.
 *   derivatives  dx/dt at the current state with the inputs ureal (fob_kernel.h order). A non-finite
 *                input or result: FOB_DISCARD naming it.
 *   indicators   the n_event_indicators event indicators at the current state (a state event where
 *                one changes sign)
 *   completed    after an accepted integrator step: *enter_event = 1 when the current state needs
 *                an event although no indicator changed sign (the plant: a body point under the
 *                ground); changes nothing
 *   event_update Event Mode at time t: the discrete update (the plant: the impact map when the
 *                event is on the guard, the fall test). *x_changed: x was re-initialised (the
 *                importer must read it back); *terminate: the simulation cannot go on (the plant
 *                has fallen; msg says why). FOB_ERROR (msg): the update failed, state unchanged.
 */
#ifndef FOB_ME_H
#define FOB_ME_H

#include "fob_kernel.h"

#ifdef __cplusplus
extern "C" {
#endif

typedef struct fob_me_kernel {
    const char *block;            /* as the fob_kernel's block */
    int n_event_indicators;
    int (*n_states)(const void *self);
    void (*get_states)(const void *self, double *x);
    int (*set_states)(void *self, const double *x, fob_msg *msg);
    void (*nominals)(const void *self, double *x_nominal);
    int (*derivatives)(const void *self, const double *ureal, double *dx, fob_msg *msg);
    void (*indicators)(const void *self, double *z);
    void (*completed)(void *self, int *enter_event);
    int (*event_update)(void *self, double t, int *x_changed, int *terminate, fob_msg *msg);
} fob_me_kernel;

/* kernels/hybrid_plant.c: x = (q, p); indicators (impact_indicator, fall_indicator) */
extern const fob_me_kernel fob_me_kernel_hybrid_plant;

#ifdef __cplusplus
}
#endif

#endif /* FOB_ME_H */
