/* fob_rabbit_gait.h -- the RABBIT gait data the rabbit_gait kernel runs on (gait/rabbit.py RabbitGaitData,
 * the fields the block uses).
 *
 * fob_rabbit_gait_default is the packaged gait (src/fobiped_fmu/gait/data/rabbit_gait.json) compiled in:
 * kernels/rabbit_gait_default.c is written by `python -m fobiped_fmu.native.gen_rabbit_gait` from the JSON
 * file (every number printed with the 17 significant digits that read back to the same double, so the
 * table holds the bits json.load gives); `--check` tells whether the file is current.
 * A non-default gait_file is read at create by the kernel (kernels/rabbit_gait.c).
 */
#ifndef FOB_RABBIT_GAIT_H
#define FOB_RABBIT_GAIT_H

#define FOB_RABBIT_DEGREE 5    /* Bezier degree M (gait/rabbit.py DEGREE) */
#define FOB_RABBIT_M 4         /* actuated joints (columns of alpha) */
#define FOB_RABBIT_N 5         /* coordinates (q_plus, qdot_plus) */

typedef struct fob_rabbit_gait_data {
    const char *source;        /* the file the table was generated from (package-relative) */
    const char *sha256;        /* SHA-256 of that file's bytes */
    double alpha[FOB_RABBIT_DEGREE + 1][FOB_RABBIT_M];   /* rows alpha_0..alpha_5 (rad) */
    double theta_plus, theta_minus;                       /* phase at the start / end of a step (rad) */
    double q_plus[FOB_RABBIT_N], qdot_plus[FOB_RABBIT_N]; /* fixed point just after the impact */
} fob_rabbit_gait_data;

extern const fob_rabbit_gait_data fob_rabbit_gait_default;

#endif /* FOB_RABBIT_GAIT_H */
