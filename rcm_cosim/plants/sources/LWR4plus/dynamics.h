/* Rigid-body kinematics and dynamics of the KUKA LWR4+ (standard DH, 7 revolute joints).
 *
 * The DH geometry comes from the generated header lwr4plus_params.h, itself generated from the single
 * parameter table rcm_cosim/model/lwr4plus.py. The links' inertial parameters come either from the
 * same header (the functions without a set argument use the nominal table LWR_MASS, LWR_COM,
 * LWR_INERTIA) or from a runtime link set (LwrLinks, the *_links functions), so that one program can
 * run a plant and a controller with different links. The tool is a massless straight rod of length
 * `tool_length` along the flange z axis. Matrices are row-major. Units: SI (m, rad, s, kg, N, N m).
 */
#ifndef LWR4PLUS_DYNAMICS_H
#define LWR4PLUS_DYNAMICS_H

#define LWR_NJ 7

/* Inertial parameters of one link in its DH frame, referred to the frame's origin (precomputed once
 * from mass, centre of mass and inertia about the centre of mass, so no call repeats the parallel-axis
 * step): mass m (kg), first moment h = m c (kg m) and rotational inertia about the origin
 * J = I_c + m (|c|^2 E - c c^T) (kg m^2, order xx, yy, zz, xy, xz, yz). */
typedef struct {
    double m;
    double h[3];
    double J[6];
} LwrLink;

/* A set of the 7 links' inertial parameters, with the cosines and sines of the table's DH alphas and the
 * links' parameters in their joint frames (constants the recursions need at every call). */
typedef struct {
    LwrLink link[LWR_NJ];
    double cos_alpha[LWR_NJ];
    double sin_alpha[LWR_NJ];
    LwrLink joint[LWR_NJ]; /* the same links in their joint frames (see dynamics.c), for the forward dynamics */
} LwrLinks;

/* Fills a link set from per-link mass[7] (kg), centre of mass com[7*3] (m, row-major x, y, z) and
 * inertia about the centre of mass inertia[7*6] (kg m^2, xx, yy, zz, xy, xz, yz), in DH frames. */
void lwr_links_make(const double *mass, const double *com, const double *inertia, LwrLinks *out);

/* The nominal set of the parameter table (LWR_MASS, LWR_COM, LWR_INERTIA). */
void lwr_links_nominal(LwrLinks *out);

/* Flange pose (4x4 homogeneous, row-major) in the base frame. */
void lwr_flange_pose(const double q[LWR_NJ], double T[16]);

/* Tool tip position, tool axis unit vector (from tip towards flange, i.e. minus flange z) and
 * flange position, all in the base frame. */
void lwr_tool(const double q[LWR_NJ], double tool_length, double p_tip[3], double u_tool[3],
              double p_flange[3]);

/* Linear-velocity Jacobian of the tool tip in the base frame, 3 x 7 row-major. */
void lwr_tip_jacobian(const double q[LWR_NJ], double tool_length, double J[3 * LWR_NJ]);

/* Inverse dynamics (recursive Newton-Euler): tau = M(q) qdd + C(q, qd) qd + g(q).
 * gravity: gravity acceleration vector in the base frame, e.g. {0, 0, -9.81}. */
void lwr_rnea(const double q[LWR_NJ], const double qd[LWR_NJ], const double qdd[LWR_NJ],
              const double gravity[3], double tau[LWR_NJ]);

/* Joint-space mass matrix M(q), 7 x 7 row-major, symmetric positive definite. */
void lwr_mass_matrix(const double q[LWR_NJ], double M[LWR_NJ * LWR_NJ]);

/* Gravity torques g(q). */
void lwr_gravity(const double q[LWR_NJ], const double gravity[3], double g[LWR_NJ]);

/* Coriolis and centrifugal torques C(q, qd) qd. */
void lwr_coriolis(const double q[LWR_NJ], const double qd[LWR_NJ], double c[LWR_NJ]);

/* Forward dynamics: qdd of M(q) qdd = tau - C(q, qd) qd - g(q), by the articulated-body algorithm
 * (Featherstone; O(n), no mass matrix is built). Returns 0 on success, nonzero if a joint's articulated
 * inertia is not positive, i.e. the mass matrix is not positive definite (a bug or corrupt parameters). */
int lwr_forward_dynamics(const double q[LWR_NJ], const double qd[LWR_NJ], const double tau[LWR_NJ],
                         const double gravity[3], double qdd[LWR_NJ]);

/* ---- the same with a runtime link set (L) ---- */

void lwr_rnea_links(const LwrLinks *L, const double q[LWR_NJ], const double qd[LWR_NJ],
                    const double qdd[LWR_NJ], const double gravity[3], double tau[LWR_NJ]);
void lwr_mass_matrix_links(const LwrLinks *L, const double q[LWR_NJ], double M[LWR_NJ * LWR_NJ]);
void lwr_gravity_links(const LwrLinks *L, const double q[LWR_NJ], const double gravity[3], double g[LWR_NJ]);
int lwr_forward_dynamics_links(const LwrLinks *L, const double q[LWR_NJ], const double qd[LWR_NJ],
                               const double tau[LWR_NJ], const double gravity[3], double qdd[LWR_NJ]);

/* Forces on the tool, in the base frame, at points of the tool axis (flange z), given by their distance
 * from the flange origin along that axis: f_tip at tip_offset (the tool length), f_wall at wall_offset. */
typedef struct {
    double f_tip[3];
    double tip_offset;
    double f_wall[3];
    double wall_offset;
} LwrToolForces;

/* Forward dynamics with forces on the tool: M(q) qdd = tau - C qd - g + J_tip^T f_tip + J_wall^T f_wall
 * (as an external wrench on link 7 inside the articulated-body recursion). ext NULL: no forces. */
int lwr_forward_dynamics_tool(const LwrLinks *L, const double q[LWR_NJ], const double qd[LWR_NJ],
                              const double tau[LWR_NJ], const double gravity[3], const LwrToolForces *ext,
                              double qdd[LWR_NJ]);

/* The trig of the joint angles theta_i = q_i + theta_offset_i: what the recursions at one q share, so that
 * a caller needing several of them at the same q (gravity and forward dynamics) computes it once. */
typedef struct {
    double cos_theta[LWR_NJ];
    double sin_theta[LWR_NJ];
} LwrPose;

void lwr_pose(const double q[LWR_NJ], LwrPose *out);

/* lwr_forward_dynamics_tool and lwr_gravity_links at the pose P. */
int lwr_forward_dynamics_pose(const LwrLinks *L, const LwrPose *P, const double qd[LWR_NJ],
                              const double tau[LWR_NJ], const double gravity[3], const LwrToolForces *ext,
                              double qdd[LWR_NJ]);
void lwr_gravity_pose(const LwrLinks *L, const LwrPose *P, const double gravity[3], double g[LWR_NJ]);

/* The tool forces of the arm FMUs: f_tip at the tip, f_wall at the tool point wall_from_tip (m) from the
 * tip, towards the flange. Returns out, or NULL when both forces are zero (the dynamics then skip them). */
const LwrToolForces *lwr_tool_forces(const double f_tip[3], const double f_wall[3], double tool_length,
                                     double wall_from_tip, LwrToolForces *out);

/* ---- joint limits (LWR_Q_MIN, LWR_Q_MAX, LWR_QD_MAX of the table), shared by the arm FMUs ---- */

/* End stop of joint k (0-based) beyond its position limits: a spring-damper that pushes back and never
 * pulls, stiffness endstop_scale LWR_SERVO_K[k], damping sqrt(endstop_scale) LWR_SERVO_D[k]. N m. */
double lwr_endstop_torque(int k, double q, double qd, double endstop_scale);

/* Limit flags per joint: 1 at or beyond a position limit, 2 over the velocity limit (or both, 3). */
void lwr_limit_flags(const double q[LWR_NJ], const double qd[LWR_NJ], int flags[LWR_NJ]);

/* Event indicators of the limits: z[k] = (q - q_min)(q_max - q), z[7 + k] = qd_max - |qd|. */
void lwr_limit_indicators(const double q[LWR_NJ], const double qd[LWR_NJ], double z[2 * LWR_NJ]);

/* Linear-velocity Jacobians (3 x 7 row-major, base frame) of the tool tip and of the flange origin,
 * from one evaluation of the kinematics. */
void lwr_tool_jacobians(const double q[LWR_NJ], double tool_length, double J_tip[3 * LWR_NJ],
                        double J_flange[3 * LWR_NJ]);

#endif
