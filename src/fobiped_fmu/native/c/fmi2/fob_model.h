/* fob_model.h -- the table one native FMU is made of: written per FMU as model.c by
 * fobiped_fmu.native.build from the same variable list as the pythonfmu FMU's modelDescription.xml,
 * read by the one FMI 2.0 shell (fob_fmi2.c). Plain C99.
 *
 * Value reference vr = index into vars[] (0 .. n_vars-1, registration order: inputs, outputs,
 * parameters; then, in an FMU with a Model Exchange interface, the state derivatives der(x[k]),
 * causality local, store FOB_S_DER, index k). Each variable lives in one of the shell's flat arrays (fob_kernel.h order):
 * parameters in preal/pint/pstr, inputs in ureal/uint, outputs in yreal/yint.
 */
#ifndef FOB_MODEL_H
#define FOB_MODEL_H

#include "fob_kernel.h"
#include "fob_me.h"

enum { FOB_T_REAL = 0, FOB_T_INTEGER = 1, FOB_T_BOOLEAN = 2, FOB_T_STRING = 3 };
enum { FOB_C_INPUT = 0, FOB_C_OUTPUT = 1, FOB_C_PARAMETER = 2, FOB_C_LOCAL = 3 };
enum { FOB_V_CONTINUOUS = 0, FOB_V_DISCRETE = 1, FOB_V_FIXED = 2, FOB_V_TUNABLE = 3 };
enum { FOB_S_PREAL = 0, FOB_S_PINT = 1, FOB_S_PSTR = 2, FOB_S_UREAL = 3, FOB_S_UINT = 4,
       FOB_S_YREAL = 5, FOB_S_YINT = 6,
       FOB_S_DER = 7 /* Model Exchange: der(x[index]), computed when read */ };

typedef struct fob_var {
    const char *name;
    int type;        /* FOB_T_* */
    int causality;   /* FOB_C_* */
    int variability; /* FOB_V_* */
    int store;       /* FOB_S_* */
    int index;       /* index in that store */
    double start_real;      /* start of a Real */
    int start_int;          /* start of an Integer / Boolean (0/1) */
    const char *start_str;  /* start of a String */
    /* the valid values of an input or parameter (its Port.range / ParamSpec.range, blocks.core.Range),
       checked by the setters and fmi2DoStep; ranged 0: any finite value */
    int ranged;
    double lo, hi;          /* bounds; +-HUGE_VAL: none on that side */
    int lo_open, hi_open;   /* 1: the bound itself is outside */
    const char *range_text; /* Range.text(): "(0, 1]", "|x| <= 1e+06" */
    const char *range_why;  /* Range.why: the meaning, "" if none */
} fob_var;

typedef struct fob_model {
    const char *model_identifier;
    const char *guid;
    const fob_kernel *kernel;
    const struct fob_robot *robot;  /* &fob_robot_<robot> when the kernel binds one, else NULL */
    int n_vars;
    const fob_var *vars;
    int n_preal, n_pint, n_pstr, n_ureal, n_uint, n_yreal, n_yint;
    int fallen_yint;                /* index in yint of the plant's "fallen" output, -1 if none */
    double init_step;               /* h of the step-0 evaluation in Initialization Mode (1 ms) */
    /* Model Exchange (fob_me.h): the kernel's extension, NULL in a co-simulation-only FMU (a
       model.c that does not name these fields leaves them zero); the numbers of continuous states
       and event indicators the model description declares (checked against the kernel) */
    const fob_me_kernel *me;
    int n_x, n_z;
} fob_model;

/* defined by the FMU's model.c */
extern const fob_model fob_model_this;

#endif /* FOB_MODEL_H */
