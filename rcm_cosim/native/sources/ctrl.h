/* The paper's MPC(-fuzzy) controller of the LWR4+ under an RCM constraint: one sample's work in C.
 *
 * One implementation for every host: the Python block rcm_cosim.blocks.mpc_fuzzy.MPCFuzzyController
 * (through the ctypes binding rcm_cosim.native.controller) and, later, a native controller FMU. The split
 * follows Pinocchio's: a CtrlModel holds everything frozen (arm, tool, MPC gains computed offline in
 * Python, fuzzy memberships, IK settings, servo model, reference path, options), a CtrlData the state
 * carried from one sample to the next (virtual tool Xc, previous plane states, IK warm start, fuzzy
 * weights). The arm's kinematics and dynamics are the plants' (dynamics.h, nominal parameter table).
 *
 * Conventions are those of the Python modules each part ports (named at each function in ctrl.c):
 * SI units, base frame, row-major matrices, plane states (x, y|z, theta). Plain C99 and libm.
 */
#ifndef RCM_CTRL_H
#define RCM_CTRL_H

#include "dynamics.h"

#ifndef CTRL_API
#if defined(_WIN32)
#define CTRL_API __declspec(dllexport)
#else
#define CTRL_API __attribute__((visibility("default")))
#endif
#endif

#define CTRL_MAX_P 60         /* prediction horizon, samples */
#define CTRL_MAX_M 12         /* control horizon, moves */
#define CTRL_MAX_U (3 * CTRL_MAX_M)
#define CTRL_MAX_SETS 9       /* fuzzy sets per input */
#define CTRL_MAX_RULES 6561   /* CTRL_MAX_SETS^4 */
#define CTRL_NY 32            /* outputs: q_ref 7, qd_ref 7, p_cmd 3, u_cmd 3, u_xy, u_xz, uf_xy, uf_xz 3 each */
#define CTRL_MSG 512

/* control laws */
enum { CTRL_MPC = 0, CTRL_DECOUPLED = 1 };

/* trajectory kinds (rcm_cosim.model.trajectory.KINDS) */
enum { CTRL_ZIGZAG = 0, CTRL_SINE = 1, CTRL_HOLD = 2 };

/* status of every call */
enum { CTRL_OK = 0, CTRL_BAD_INPUT = 1, CTRL_GEOMETRY = 2, CTRL_IK = 3, CTRL_BAD_MODEL = 4, CTRL_TIME = 5,
       CTRL_BAD_OUTPUT = 6 };

/* Frozen parameters, filled by the host (the Python binding mirrors this struct field by field). */
typedef struct {
    int traj_kind, p, M, fuzzy, n_sets, servo;
    int moving, disturbed, feedforward, pivot, pose_from_q, has_q_start, bounded;
    int law;          /* CTRL_MPC (the MPC(-fuzzy) block) or CTRL_DECOUPLED (the decoupled baseline) */
    int limit_speed;  /* decoupled: scale qd to the joint speed limits */
    /* reference path (rcm_cosim.model.trajectory.Trajectory) and the RCM point at rest, m, s */
    double origin[3], length, amplitude, cycles, duration, hold;
    double rcm[3];
    double ux_min;                                  /* plane projection bound on u_x (-) */
    double tool_length, q_min[7], q_max[7], qd_max[7];
    double dt;                                      /* sample time, s */
    /* MPC gains (rcm_cosim.laws.mpc.gains): K_w 3 x 3p, K_x 3 x 3, K_v 3 x 3M, row-major, compact */
    double K_w[9 * CTRL_MAX_P], K_x[9], K_v[9 * CTRL_MAX_M];
    /* bounded MPC (laws.mpc.solve_qp; used when `bounded`): Hessian H (3M x 3M), G^T Qbar (3M x 3p),
     * F (3p x 3), the diagonal of Rbar (3M) and the box lb, ub (3M, +-inf where unbounded) */
    double H[CTRL_MAX_U * CTRL_MAX_U], GtQ[CTRL_MAX_U * 3 * CTRL_MAX_P], F[9 * CTRL_MAX_P], R_diag[CTRL_MAX_U];
    double lb[CTRL_MAX_U], ub[CTRL_MAX_U];
    /* fuzzy (rcm_cosim.laws.fuzzy.FuzzyParams): centres[axis][input][set], 0.5/sigma^2, dt gamma,
     * M_theta, (P_e, P_de), gain_cap, per-step loop-gain factor dt P_e + 2 P_de */
    double centres[3][4][CTRL_MAX_SETS], inv_2s2[3][4], gamma_dt[3], M_theta[3], P[2], gain_cap, loop_gain;
    /* IK (rcm_cosim.model.ik.IKParams; axis_scale already resolved to the tool length if None) */
    double damping, sigma_min, k_null, axis_scale, grad_cap;
    /* servo feedforward (rcm_cosim.laws.feedforward.ServoModel) */
    double servo_K[7], viscous[7];
    double q_start[7];
    /* decoupled baseline (rcm_cosim.laws.decoupled.DecoupledGains); the servo feedforward then uses the
     * IK fields above with ik.DEFAULT's values */
    double k_tip, k_rcm, dec_k_null, dec_damping, dec_sigma_min;
} CtrlParams;

typedef struct {
    CtrlParams par;
    LwrLinks links;   /* the nominal links (servo feedforward) */
    int n_u;          /* number of inputs */
} CtrlModel;

typedef struct {
    int started, has_t_prev;
    double t_prev;
    double xc[2][3], x_prev[2][3], q_ref[7];
    double theta[2][3][CTRL_MAX_RULES];
    long guard_count[2];
    double xi[CTRL_MAX_RULES]; /* scratch of the fuzzy step (not state) */
    char msg[CTRL_MSG];
} CtrlData;

CTRL_API int ctrl_model_size(void);
CTRL_API int ctrl_data_size(void);
CTRL_API int ctrl_params_size(void);
/* Checks the parameters and fills the model; msg (CTRL_MSG chars) names what is wrong. */
CTRL_API int ctrl_model_init(CtrlModel *m, const CtrlParams *par, char *msg);
CTRL_API int ctrl_n_inputs(const CtrlModel *m);
CTRL_API int ctrl_n_outputs(const CtrlModel *m);
CTRL_API void ctrl_reset(const CtrlModel *m, CtrlData *d);
/* One sample at t (s): inputs u (ctrl_n_inputs values, the block's input order), outputs y (ctrl_n_outputs:
 * CTRL_NY for the MPC, q_ref and qd_ref for the decoupled baseline). */
CTRL_API int ctrl_step(const CtrlModel *m, CtrlData *d, double t, const double *u, double *y);
CTRL_API const char *ctrl_message(const CtrlData *d);
CTRL_API long ctrl_guard_count(const CtrlData *d, int plane);
CTRL_API void ctrl_theta(const CtrlData *d, int plane, double *out);

/* ---- the parts, exported for the tests against the numpy implementation ---- */
CTRL_API void ctrl_path(const CtrlModel *m, double t, double p[3], double v[3]);
CTRL_API void ctrl_path_of(const CtrlParams *par, double t, double p[3], double v[3]);
CTRL_API int ctrl_plane_states(const double p_tip[3], const double u[3], double ux_min, double X[6], char *msg);
CTRL_API int ctrl_desired_plane_states(const double tip[3], const double p_rcm[3], double ux_min, double X[6],
                                       char *msg);
CTRL_API int ctrl_desired_plane_rates(const double tip[3], const double v_tip[3], const double p_rcm[3],
                                      const double v_rcm[3], double ux_min, double dX[6], char *msg);
CTRL_API int ctrl_from_plane_states(const double X[6], double ux_min, double p[3], double u[3], char *msg);
CTRL_API int ctrl_velocity_map(const double X[6], const double V[6], double l, double out[12], char *msg);
CTRL_API void ctrl_mpc_move(const CtrlModel *m, const double x[3], const double *W, const double *V,
                            double u[3]);
/* The bounded MPC's first move; nonzero if the active-set solver did not converge. */
CTRL_API int ctrl_mpc_move_qp(const CtrlModel *m, const double x[3], const double *W, const double *V,
                              double u[3], char *msg);
CTRL_API void ctrl_fuzzy_basis(const CtrlModel *m, int axis, const double z[4], double *xi);
CTRL_API void ctrl_tool(const CtrlModel *m, const double q[7], double p_tip[3], double u[3]);
CTRL_API int ctrl_ik_track(const CtrlModel *m, const double q_prev[7], const double p_w[3], const double u[3],
                           double q[7], char *msg);
CTRL_API int ctrl_differential_qd(const CtrlModel *m, const double q[7], const double v_w[3],
                                  const double omega[3], double qd[7], char *msg);
CTRL_API int ctrl_path_offset(const CtrlModel *m, const double q[7], const double tips[6], const double vels[6],
                              const double p_rcm[3], const double v_rcm[3], double off[7], char *msg);
CTRL_API int ctrl_decoupled_qd(const CtrlModel *m, const double q[7], const double p_des[3], const double v_des[3],
                               const double p_rcm[3], const double v_rcm[3], double qd[7], char *msg);

CTRL_API int ctrl_decoupled_qd(const CtrlModel *m, const double q[7], const double p_des[3], const double v_des[3],
                               const double p_rcm[3], const double v_rcm[3], double qd[7], char *msg);

#endif
