/* LWR4plus: the KUKA LWR4+ arm with its joint servo and a straight tool, on the model interface of
 * model.h. The rigid-body terms come from dynamics.c; every number about the arm comes from the
 * generated lwr4plus_params.h (rcm_cosim/model/lwr4plus.py). Equations and choices: description.json.
 *
 * States x = (q[7], qd[7]); dx = (qd, qdd) with
 *   M(q) qdd + C(q, qd) qd + g(q) = tau_motor + tau_friction + tau_stop + J_tip^T f_tip + J_wall^T f_wall,
 * J_wall = (1 - s_wall/L) J_tip + (s_wall/L) J_flange the Jacobian of the tool point s_wall from the tip.
 */
#include <math.h>

#include "dynamics.h"
#include "lwr4plus_params.h"
#include "model.h"

static double clamp(double x, double lo, double hi) { return x < lo ? lo : (x > hi ? hi : x); }

int model_setup(Model *m)
{
    m->user = NULL;
    return 0;
}

void model_teardown(Model *m) { (void)m; }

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

/* Motor torque of the servo (zero when off): tau = sat(K (q_c - q) + D (qd_c - qd) + g(q)). */
static void motor_torque(const Model *m, const double q[LWR_NJ], const double qd[LWR_NJ], double tau[LWR_NJ])
{
    const double *r = m->r;
    double g[LWR_NJ];
    int k;
    if (!m->b[B_servo_on]) {
        for (k = 0; k < LWR_NJ; ++k) {
            tau[k] = 0.0;
        }
        return;
    }
    lwr_gravity(q, &r[R_gravity], g);
    for (k = 0; k < LWR_NJ; ++k) {
        const double q_c = clamp(r[R_q_ref + k], LWR_Q_MIN[k], LWR_Q_MAX[k]);
        const double qd_c = clamp(r[R_qd_ref + k], -LWR_QD_MAX[k], LWR_QD_MAX[k]);
        const double t = r[R_K + k] * (q_c - q[k]) + r[R_D + k] * (qd_c - qd[k]) + g[k];
        tau[k] = clamp(t, -LWR_TAU_MAX[k], LWR_TAU_MAX[k]);
    }
}

/* End stop beyond the position limits: a spring-damper that pushes back and never pulls. */
static double endstop_torque(const Model *m, int k, double q, double qd)
{
    const double s = m->r[R_endstop_scale];
    const double ks = s * LWR_SERVO_K[k];
    const double ds = sqrt(s) * LWR_SERVO_D[k];
    double push;
    if (q > LWR_Q_MAX[k]) {
        push = ks * (q - LWR_Q_MAX[k]) + ds * qd;
        return push > 0.0 ? -push : 0.0;
    }
    if (q < LWR_Q_MIN[k]) {
        push = ks * (LWR_Q_MIN[k] - q) - ds * qd;
        return push > 0.0 ? push : 0.0;
    }
    return 0.0;
}

/* Joint torques of the external forces, J_tip^T f_tip + J_wall^T f_wall, added to tau. The tool is rigid,
 * so the velocity of its point s from the tip interpolates the tip's and the flange's linearly (a rigid
 * body's velocity field is affine in position) and so does that point's Jacobian:
 * J_wall = (1 - s/L) J_tip + (s/L) J_flange, with J_flange the tip Jacobian of a tool of length 0. */
static void external_torque(const Model *m, const double q[LWR_NJ], double tau[LWR_NJ])
{
    const double *r = m->r;
    const double a = r[R_s_wall] / r[R_tool_length];
    double J[3 * LWR_NJ], Jf[3 * LWR_NJ];
    int k, j;
    lwr_tip_jacobian(q, r[R_tool_length], J);
    lwr_tip_jacobian(q, 0.0, Jf);
    for (k = 0; k < LWR_NJ; ++k) {
        for (j = 0; j < 3; ++j) {
            const double jt = J[j * LWR_NJ + k];
            tau[k] += jt * r[R_f_tip + j] + ((1.0 - a) * jt + a * Jf[j * LWR_NJ + k]) * r[R_f_wall + j];
        }
    }
}

int model_derivatives(Model *m, double t, const double *x, double *dx)
{
    const double *q = x;
    const double *qd = x + LWR_NJ;
    const double *r = m->r;
    double tau[LWR_NJ];
    int k;
    motor_torque(m, q, qd, tau);
    for (k = 0; k < LWR_NJ; ++k) {
        tau[k] += -r[R_friction_scale] * LWR_FRICTION_VISCOUS[k] * qd[k] + endstop_torque(m, k, q[k], qd[k]);
        dx[k] = qd[k];
    }
    external_torque(m, q, tau); /* after friction: with f_wall = 0 the sums are the old ones, bit for bit */
    if (lwr_forward_dynamics(q, qd, tau, &r[R_gravity], dx + LWR_NJ) != 0) {
        model_log(m, MODEL_LOG_ERROR, "forward dynamics failed at t = %.17g s: mass matrix not positive definite", t);
        return -1;
    }
    for (k = 0; k < 2 * LWR_NJ; ++k) {
        if (!isfinite(dx[k])) {
            model_log(m, MODEL_LOG_ERROR, "'%s' is not finite at t = %.17g s (inputs or state out of range)",
                      MODEL_REAL_VARS[MODEL_DERIVATIVE_INDEX[k]].name, t);
            return -1;
        }
    }
    return 0;
}

int model_outputs(Model *m)
{
    double *r = m->r;
    const double *q = &r[R_q];
    const double *qd = &r[R_qd];
    double tau[LWR_NJ], J[3 * LWR_NJ], Jf[3 * LWR_NJ];
    int k, j;
    motor_torque(m, q, qd, tau);
    lwr_tool(q, r[R_tool_length], &r[R_p_tip], &r[R_u_tool], &r[R_p_flange]);
    lwr_tip_jacobian(q, r[R_tool_length], J);
    lwr_tip_jacobian(q, 0.0, Jf); /* the flange: a tool of length 0 */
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
        for (k = 0; k < LWR_NJ; ++k) {
            int flag = 0;
            if (q[k] <= LWR_Q_MIN[k] || q[k] >= LWR_Q_MAX[k]) {
                flag |= 1;
            }
            if (fabs(qd[k]) > LWR_QD_MAX[k]) {
                flag |= 2;
            }
            m->i[I_limit + k] = flag;
        }
    }
    return 0;
}

int model_event_indicators(Model *m, double *z)
{
    const double *q = &m->r[R_q];
    const double *qd = &m->r[R_qd];
    int k;
    for (k = 0; k < LWR_NJ; ++k) {
        z[k] = (q[k] - LWR_Q_MIN[k]) * (LWR_Q_MAX[k] - q[k]);
        z[LWR_NJ + k] = LWR_QD_MAX[k] - fabs(qd[k]);
    }
    return 0;
}
