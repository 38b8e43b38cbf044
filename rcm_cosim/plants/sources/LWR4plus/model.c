/* LWR4plus: the KUKA LWR4+ arm with its joint servo and a straight tool, on the model interface of
 * model.h. The rigid-body terms come from dynamics.c; every number about the arm comes from the
 * generated lwr4plus_params.h (rcm_cosim/model/lwr4plus.py). Equations and choices: description.json.
 *
 * States x = (q[7], qd[7]); dx = (qd, qdd) with
 *   M(q) qdd + C(q, qd) qd + g(q) = tau_motor + tau_friction + tau_stop + J_tip^T f_tip + J_wall^T f_wall,
 * J_wall = (1 - s_wall/L) J_tip + (s_wall/L) J_flange the Jacobian of the tool point s_wall from the tip.
 * qdd comes from the articulated-body algorithm, the tool forces entering it as a wrench on link 7 (the same
 * generalised forces as the Jacobian transposes); one evaluation of the joint trig serves it and g(q).
 */
#include <math.h>

#include "dynamics.h"
#include "lwr4plus_params.h"
#include "model.h"

static double clamp(double x, double lo, double hi) { return x < lo ? lo : (x > hi ? hi : x); }

/* The nominal link set, made once per instance (its parallel-axis step is not repeated per call). */
int model_setup(Model *m)
{
    LwrLinks *L = (LwrLinks *)m->alloc(m->host, 1, sizeof(LwrLinks));
    if (L == NULL) {
        model_log(m, MODEL_LOG_ERROR, "out of memory");
        return -1;
    }
    lwr_links_nominal(L);
    m->user = L;
    return 0;
}

void model_teardown(Model *m)
{
    if (m->user != NULL) {
        m->release(m->host, m->user);
        m->user = NULL;
    }
}

int model_check_real(Model *m, int index, double value)
{
    if (index == R_tool_length && !(value > 0.0)) {
        model_log(m, MODEL_LOG_ERROR, "tool_length = %g m: the tool length must be > 0", value);
        return -1;
    }
    return 0;
}

int model_check_integer(Model *m, int index, int value)
{
    (void)m;
    (void)index;
    (void)value;
    return 0;
}

int model_initialise(Model *m)
{
    int k;
    if (!(m->r[R_tool_length] > 0.0)) {
        model_log(m, MODEL_LOG_ERROR, "tool_length = %g m: the tool length must be > 0", m->r[R_tool_length]);
        return -1;
    }
    for (k = 0; k < LWR_NJ; ++k) {
        m->r[R_q + k] = m->r[R_q0 + k];
        m->r[R_qd + k] = m->r[R_qd0 + k];
    }
    return 0;
}

/* Motor torque of the servo (zero when off), with g = g(q): tau = sat(K (q_c - q) + D (qd_c - qd) + g). */
static void motor_torque(const Model *m, const double q[LWR_NJ], const double qd[LWR_NJ], const double g[LWR_NJ],
                         double tau[LWR_NJ])
{
    const double *r = m->r;
    int k;
    for (k = 0; k < LWR_NJ; ++k) {
        const double q_c = clamp(r[R_q_ref + k], LWR_Q_MIN[k], LWR_Q_MAX[k]);
        const double qd_c = clamp(r[R_qd_ref + k], -LWR_QD_MAX[k], LWR_QD_MAX[k]);
        const double t = r[R_K + k] * (q_c - q[k]) + r[R_D + k] * (qd_c - qd[k]) + g[k];
        tau[k] = m->b[B_servo_on] ? clamp(t, -LWR_TAU_MAX[k], LWR_TAU_MAX[k]) : 0.0;
    }
}

/* The tool forces as a wrench for the dynamics (NULL when zero): J_wall = (1 - s/L) J_tip + (s/L) J_flange
 * is the Jacobian of the tool point s from the tip, at L - s from the flange origin (the tool is rigid, so
 * its velocity field is affine in position), so J_wall^T f_wall is that of f_wall applied at that point. */
static const LwrToolForces *tool_forces(const Model *m, LwrToolForces *ext)
{
    const double *r = m->r;
    return lwr_tool_forces(&r[R_f_tip], &r[R_f_wall], r[R_tool_length], r[R_s_wall], ext);
}

int model_derivatives(Model *m, double t, const double *x, double *dx)
{
    const LwrLinks *L = (const LwrLinks *)m->user;
    const double *q = x;
    const double *qd = x + LWR_NJ;
    const double *r = m->r;
    double tau[LWR_NJ], g[LWR_NJ] = {0.0};
    LwrPose P;
    LwrToolForces ext;
    int k;
    lwr_pose(q, &P);
    if (m->b[B_servo_on]) {
        lwr_gravity_pose(L, &P, &r[R_gravity], g);
    }
    motor_torque(m, q, qd, g, tau);
    for (k = 0; k < LWR_NJ; ++k) {
        tau[k] += -r[R_friction_scale] * LWR_FRICTION_VISCOUS[k] * qd[k] +
                  lwr_endstop_torque(k, q[k], qd[k], r[R_endstop_scale]);
        dx[k] = qd[k];
    }
    if (lwr_forward_dynamics_pose(L, &P, qd, tau, &r[R_gravity], tool_forces(m, &ext), dx + LWR_NJ) != 0) {
        model_log(m, MODEL_LOG_ERROR, "forward dynamics failed at t = %.17g s: mass matrix not positive definite", t);
        return -1;
    }
    return model_check_derivatives(m, t, dx);
}

int model_outputs(Model *m)
{
    double *r = m->r;
    const double *q = &r[R_q];
    const double *qd = &r[R_qd];
    double tau[LWR_NJ], g[LWR_NJ] = {0.0}, J[3 * LWR_NJ], Jf[3 * LWR_NJ];
    int k, j;
    if (m->b[B_servo_on]) {
        lwr_gravity_links((const LwrLinks *)m->user, q, &r[R_gravity], g);
    }
    motor_torque(m, q, qd, g, tau);
    lwr_tool(q, r[R_tool_length], &r[R_p_tip], &r[R_u_tool], &r[R_p_flange]);
    lwr_tool_jacobians(q, r[R_tool_length], J, Jf);
    for (j = 0; j < 3; ++j) {
        double v = 0.0, vf = 0.0;
        for (k = 0; k < LWR_NJ; ++k) {
            v += J[j * LWR_NJ + k] * qd[k];
            vf += Jf[j * LWR_NJ + k] * qd[k];
        }
        r[R_v_tip + j] = v;
        r[R_v_flange + j] = vf;
    }
    for (k = 0; k < LWR_NJ; ++k) {
        r[R_tau + k] = tau[k];
    }
    if (m->update_discrete) {
        lwr_limit_flags(q, qd, &m->i[I_limit]);
    }
    return 0;
}

int model_event_indicators(Model *m, double *z)
{
    lwr_limit_indicators(&m->r[R_q], &m->r[R_qd], z);
    return 0;
}
