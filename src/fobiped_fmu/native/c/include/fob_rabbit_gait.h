/* fob_rabbit_gait.h -- the sizes of the RABBIT gait the rabbit_gait kernel runs on (blocks/gait/rabbit.py).
 *
 * The gait itself is numbers, the FMU's Real parameters alpha[i,j], theta_plus, theta_minus, q_plus[i],
 * qdot_plus[i] (RabbitGaitParams), whose start values are the packaged gait (gait/data/rabbit_gait.json):
 * no file is read and no table is compiled in (kernels/rabbit_gait.c).
 */
#ifndef FOB_RABBIT_GAIT_H
#define FOB_RABBIT_GAIT_H

#define FOB_RABBIT_DEGREE 5    /* Bezier degree M (gait/rabbit.py DEGREE) */
#define FOB_RABBIT_M 4         /* actuated joints (columns of alpha) */
#define FOB_RABBIT_N 5         /* coordinates (q_plus, qdot_plus) */

#endif /* FOB_RABBIT_GAIT_H */
