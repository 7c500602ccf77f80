/* fob_robot.h -- a planar biped's model in C: the functions generated from the sympy derivation
 * (scripts/derive_robots.py writes generated/<robot>.c beside robots/_generated/<robot>.py, the same
 * cse'd expressions printed by sympy's C99 printer) and the robot's constant data.
 *
 * Every generated function is the C twin of the function of the same name in the generated Python
 * module (robots/_generated/<robot>.py) and gives the same bits on the same inputs (same expressions,
 * same order of operations, libm sin/cos as Python's math). Arrays are flat, row-major doubles;
 * every output element is written (the structural zeros too), unlike the Python functions that fill
 * a zeroed array.
 *
 * Parameters. A robot has n_phys physical parameters, the fields of its Python parameter dataclass
 * (robots/descriptions.py TwoLinkParams / RabbitParams) in their order = the order of the robot part
 * of the plant FMU's ParamSpec list (mu included). The derivation keeps n_P of them as symbols
 * (RobotDescription.params, P[i] = phys[P_index[i]]); constants(phys, K) builds
 *
 *     K = (P, parameter-only subexpressions)         (n_K doubles, Python: generated.constants(P))
 *
 * once per parameter set, and every other function takes K (the Python functions taking P read
 * K[0..n_P), which is P). kappa, the plant's model error, is not a robot parameter: rhs takes the
 * gradient scale gs = 1 - kappa like the Python rhs.
 *
 * Use (a kernel binding the FMU's robot, dims->robot in fob_kernel.h):
 *
 *     const fob_robot *r = dims->robot;
 *     if (fob_robot_check(r, phys, msg)) return FOB_ERROR;   // ParamSpec-style bounds, message
 *     double *K = malloc(r->n_K * sizeof *K);  r->constants(phys, K);
 *     r->rhs(x, f, K, 1.0 - kappa, dx);                       // x = (q, p), f = B tau + d
 *
 * and list "generated/{robot}.c kernels/robot.c" in the kernel's fob-deps line (robot.c holds the
 * non-generated helpers below: fob_robot_check, fob_robot_impact, fob_robot_contact).
 */
#ifndef FOB_ROBOT_H
#define FOB_ROBOT_H

#include "fob_kernel.h"

#ifdef __cplusplus
extern "C" {
#endif

/* largest sizes of any robot here (fixed-size scratch arrays in kernels) */
#define FOB_ROBOT_MAX_N 8          /* coordinates n (m <= n) */
#define FOB_ROBOT_MAX_POINTS 16    /* named points */

/* bounds of a physical parameter (robots/descriptions.py validate_params) */
enum { FOB_BOUND_POSITIVE = 0,     /* finite and > 0 */
       FOB_BOUND_NONNEG = 1,       /* finite and >= 0 */
       FOB_BOUND_SLOPE = 2 };      /* finite and |x| < pi/2 */

typedef struct fob_robot {
    const char *name;              /* "two_link", "rabbit" (RobotDescription.name) */
    const char *description_hash;  /* description_hash(desc), as the Python module's DESCRIPTION_HASH */
    int n, m;                      /* coordinates, actuated joints */

    /* physical parameters, ParamSpec order (the parameter dataclass fields) */
    int n_phys;
    const char *const *phys_names;
    const double *phys_defaults;
    const int *phys_bounds;        /* FOB_BOUND_* */
    const char *const *phys_docs;  /* the field's doc (validation messages) */
    int i_g, i_slope, i_mu;        /* indices of gravity, slope, friction coefficient in phys */
    int n_P;                       /* derivation symbols: P[i] = phys[P_index[i]] = K[i] */
    const int *P_index;
    int n_K;                       /* length of K */

    /* structure (robots/model.py RobotModel attributes) */
    const double *B;               /* (n, m) input matrix, row-major */
    const double *S;               /* (m, n) selection of the controlled coordinates, row-major */
    int n_controlled;              /* = m here */
    const int *controlled;         /* controlled coordinate indices (n_controlled) */
    int n_uncontrolled;
    const int *uncontrolled;       /* the others in order (RABBIT: {4}, the torso; two-link: none) */
    const int *channel_perm;       /* (m) channel relabelling at an impact */
    const int *perm;               /* (n) Delta_n as a permutation: (Delta_n v)[i] = v[perm[i]] */
    const double *phase;           /* (n) theta = phase . q + phase_offset */
    double phase_offset;
    int n_points;                  /* named points (POINTS of the Python module) */
    const char *const *point_names;
    int hip_point, swing_point;    /* indices into the points */
    int n_body;                    /* points other than the two feet (fall test) */
    const int *body_points;
    int n_links;                   /* rows of coms */
    int n_state_terms;             /* length of state_terms' output: 2n + 1 + 2 n_points */

    /* ---- generated functions (q: n, qd/v/p/f: n, x = (q, p): 2n) ---- */
    void (*constants)(const double *phys, double *K);              /* K (n_K) */
    void (*mass)(const double *q, const double *K, double *M);     /* M(q) (n, n) */
    void (*mass_ext)(const double *q, const double *K, double *Me);/* floating base (n+2, n+2) */
    void (*dmass)(const double *q, const double *K, double *dM);   /* dM/dq_k (n, n, n), [k][i][j] */
    double (*potential)(const double *q, const double *K);         /* V(q) */
    void (*gravity)(const double *q, const double *K, double *G);  /* G = dV/dq (n) */
    void (*points)(const double *q, const double *K, double *pts); /* (n_points, 2), stance foot at 0 */
    void (*coms)(const double *q, const double *K, double *c);     /* (n_links, 2) */
    void (*swing_foot)(const double *q, const double *K, double *xy);        /* (2) */
    void (*swing_jacobian)(const double *q, const double *K, double *J);     /* (2, n) */
    void (*grad_qH)(const double *q, const double *qd, const double *K, double *g); /* (n) */
    /* hot path */
    void (*mass_solve)(const double *q, const double *v, const double *K, double *x); /* M^-1 v (LDL^T) */
    /* (qdot = M^-1 p (n), grad_qH (n), V (1), points_flat (2 n_points)) at x */
    void (*state_terms)(const double *x, const double *K, double *terms);
    /* dx/dt = (M^-1 p, f - gs grad_qH) (2n) */
    void (*rhs)(const double *x, const double *f, const double *K, double gs, double *dx);
    void (*mass_rows)(const double *q, const double *K, double *M);          /* M(q) (n, n) */
    void (*points_flat)(const double *q, const double *K, double *pts);      /* (2 n_points) */
    void (*mdot_qd)(const double *q, const double *qd, const double *K, double *out);  /* (n) */
    /* a controller's model terms in one pass: qd = M^-1 p, grad_qH, M rows (n, n), Mdot qd,
       w = M^-1 v (n each except rows) */
    void (*nominal_terms)(const double *q, const double *p, const double *v, const double *K,
                          double *qd, double *grad, double *rows, double *mdq, double *w);
} fob_robot;

extern const fob_robot fob_robot_two_link, fob_robot_rabbit;

/* ---- helpers (kernels/robot.c) ------------------------------------------------------------- */

/* the Python validate_params: FOB_OK, or FOB_ERROR with "<name> = <value> must be > 0 (<doc>)" */
int fob_robot_check(const fob_robot *r, const double *phys, fob_msg *msg);

/* theta = phase . q + phase_offset, summed in coordinate order (the Python numpy dot on these
   coefficients, exact products) */
double fob_robot_phase(const fob_robot *r, const double *q);

/* the ground line through the stance foot at the robot's slope (RobotModel: slope_tan, _t_dir, _n_dir) */
typedef struct fob_ground { double tan_s, tdx, tdy, ndx, ndy, mu; } fob_ground;
void fob_robot_ground(const fob_robot *r, const double *phys, fob_ground *gr);

/* RobotModel.contact_fast: guard h = y_sw + x_sw tan(slope), ahead = swing foot along the ground */
void fob_robot_contact(const fob_robot *r, const double *K, const fob_ground *gr, const double *q,
                       double *guard, double *ahead);

/* RobotModel.impact (rigid, non-slipping impact of the swing foot, floating-base map), LU with
   partial pivoting where the Python calls np.linalg.solve (a few ulps apart, not bit for bit):
   q_plus, qdot_plus, p_plus (n), impulse[2] = (tangential, normal), impulse_xy[2],
   qe_dot_plus (n + 2), in_friction_cone. Returns FOB_OK, or FOB_DISCARD (msg) when the map is
   singular / not finite (the Python raises InputError). */
typedef struct fob_impact {
    double q_plus[FOB_ROBOT_MAX_N], qdot_plus[FOB_ROBOT_MAX_N], p_plus[FOB_ROBOT_MAX_N];
    double impulse[2], impulse_xy[2], qe_dot_plus[FOB_ROBOT_MAX_N + 2];
    int in_friction_cone;
} fob_impact;
int fob_robot_impact(const fob_robot *r, const double *K, const fob_ground *gr, const double *q_minus,
                     const double *qdot_minus, fob_impact *res, fob_msg *msg);

#ifdef __cplusplus
}
#endif

#endif /* FOB_ROBOT_H */
