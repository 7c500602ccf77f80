/* fob_hybrid_plant.h -- the hybrid plant kernel (kernels/hybrid_plant.c) beyond fob_kernel.h:
 * what an FMI Model Exchange interface of the plant needs besides the co-simulation step. */
#ifndef FOB_HYBRID_PLANT_H
#define FOB_HYBRID_PLANT_H

#include "fob_kernel.h"
#include "fob_robot.h"

#ifdef __cplusplus
extern "C" {
#endif

extern const fob_kernel fob_kernel_hybrid_plant;

/* HybridPlant.hip_margin: hip height above the ground line minus fall_height (m) at x = (q, p)
   (the ME plant's fall indicator; negative: fallen) */
double fob_hybrid_plant_hip_margin(const void *self, const double *x);

/* HybridPlant.fall_reason: "" while standing, else why the plant fell */
const char *fob_hybrid_plant_fall_reason(const void *self);

#ifdef __cplusplus
}
#endif

#endif /* FOB_HYBRID_PLANT_H */
