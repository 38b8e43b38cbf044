/* LWR4plusElastic: the KUKA LWR4+ as a flexible-joint robot with its joint impedance controller, the
 * FRI link and its sensors, on the model interface of model.h. Equations, sources and assumptions:
 * description.json (numbers: rcm_cosim/model/lwr4plus.py, docs/realistic-plant.md).
 *
 * States x = (q, qd, theta, thetad), 28, in link units (motor angles divided by the gear ratio):
 *   M(q) qdd + C qd + g(q) = tau_J + J_tip^T f_tip + J_wall^T f_wall + tau_stop      (plant's links)
 *   B thetadd + tau_J + tau_f(thetad) = tau_m,   tau_J = K_J (theta - q) + D_J (thetad - qd).
 * tau_m is the output of a sampled controller: it changes only at the joint-control ticks (time
 * events at t_start + k / control_rate, k the Integer `tick`, so the tick times never drift) and is
 * held in between. Everything that must survive a reset, an FMU state get/set or a rerun (tick
 * counter, held torque, FRI buffers, the noise counter) lives in the model's variables; m->user only
 * caches link sets computed from parameters.
 */
#include <limits.h>
#include <math.h>
#include <string.h>

#include "dynamics.h"
#include "lwr4plus_params.h"
#include "model.h"

#define NJ LWR_NJ
#define RING 11    /* slots of each FRI buffer: latencies up to 10 samples */
#define SPEED_TOL 1e-6 /* relative: an event located at the limit crossing counts as over the limit */
#define PI 3.14159265358979323846

#if N_cmd_ring_q != RING * NJ || N_msr_ring_q != RING * NJ
#error "the FRI buffers of variables.json must have RING * 7 elements"
#endif
#if R_link_com != R_link_mass + NJ || R_link_inertia != R_link_com + 3 * NJ
#error "link_mass, link_com and link_inertia must be consecutive in variables.json"
#endif

#define N_LINK_PARAMS (NJ + 3 * NJ + 6 * NJ)

typedef struct {
    LwrLinks ctrl;                  /* the joint controller's model: the compiled LWRE_* set */
    LwrLinks plant;                 /* the plant's links, from link_mass/link_com/link_inertia */
    double plant_key[N_LINK_PARAMS]; /* the parameter values `plant` was made from */
    int plant_valid;
} Cache;

static double clamp(double x, double lo, double hi) { return x < lo ? lo : (x > hi ? hi : x); }

int model_setup(Model *m)
{
    Cache *c = (Cache *)m->alloc(m->host, 1, sizeof(Cache));
    if (c == NULL) {
        model_log(m, MODEL_LOG_ERROR, "out of memory");
        return -1;
    }
    lwr_links_make(LWRE_MASS, &LWRE_COM[0][0], &LWRE_INERTIA[0][0], &c->ctrl);
    m->user = c;
    return 0;
}

void model_teardown(Model *m)
{
    if (m->user != NULL) {
        m->release(m->host, m->user);
        m->user = NULL;
    }
}

/* The plant's link set, remade only when its parameters differ from the ones it was made from (an
 * FMU state restored from before a reset may carry other values than the last initialisation). */
static const LwrLinks *plant_links(Model *m)
{
    Cache *c = (Cache *)m->user;
    const double *p = &m->r[R_link_mass];
    if (!c->plant_valid || memcmp(c->plant_key, p, sizeof c->plant_key) != 0) {
        memcpy(c->plant_key, p, sizeof c->plant_key);
        lwr_links_make(&m->r[R_link_mass], &m->r[R_link_com], &m->r[R_link_inertia], &c->plant);
        c->plant_valid = 1;
    }
    return &c->plant;
}

/* ------------------------------------------------------------------ checks */

/* Joint k (0-based) of array variable `base` at storage index `index`, or -1. */
static int joint_of(int index, int base, int size)
{
    return (index >= base && index < base + size) ? index - base : -1;
}

static int check_positive(Model *m, int index, double value)
{
    static const struct {
        int base, size;
        const char *name, *unit;
    } rows[] = {{R_tool_length, 1, "tool_length", "m"},
                {R_joint_stiffness, NJ, "joint_stiffness", "N m/rad"},
                {R_rotor_inertia, NJ, "rotor_inertia", "kg m^2"},
                {R_link_mass, NJ, "link_mass", "kg"},
                {R_friction_smoothing, 1, "friction_smoothing", "rad/s"}};
    size_t r;
    for (r = 0; r < sizeof rows / sizeof rows[0]; ++r) {
        const int k = joint_of(index, rows[r].base, rows[r].size);
        if (k >= 0 && !(value > 0.0)) {
            if (rows[r].size == 1) {
                model_log(m, MODEL_LOG_ERROR, "%s = %g %s: must be > 0", rows[r].name, value, rows[r].unit);
            } else {
                model_log(m, MODEL_LOG_ERROR, "%s[%d] = %g %s: must be > 0 (joint %d)", rows[r].name, k + 1, value,
                          rows[r].unit, k + 1);
            }
            return -1;
        }
    }
    return 0;
}

int model_check_real(Model *m, int index, double value)
{
    int k = joint_of(index, R_K, NJ);
    if (k >= 0 && !(value >= LWRE_STIFFNESS_MIN && value <= LWRE_STIFFNESS_MAX)) {
        model_log(m, MODEL_LOG_ERROR,
                  "K[%d] = %g N m/rad: the commanded stiffness of joint %d must be in [%g, %g] N m/rad (the range of "
                  "the joint impedance mode)", k + 1, value, k + 1, LWRE_STIFFNESS_MIN, LWRE_STIFFNESS_MAX);
        return -1;
    }
    k = joint_of(index, R_damping_ratio, NJ);
    if (k >= 0 && !(value >= LWRE_DAMPING_MIN && value <= LWRE_DAMPING_MAX)) {
        model_log(m, MODEL_LOG_ERROR,
                  "damping_ratio[%d] = %g: the commanded normalized damping of joint %d must be in [%g, %g] (the range "
                  "of the joint impedance mode)", k + 1, value, k + 1, LWRE_DAMPING_MIN, LWRE_DAMPING_MAX);
        return -1;
    }
    return check_positive(m, index, value);
}

int model_check_integer(Model *m, int index, int value)
{
    (void)m;
    (void)index;
    (void)value; /* the table's min/max cover the latencies */
    return 0;
}

/* Sylvester's criterion on the inertia about the centre of mass of link k: positive definite. */
static int check_link(Model *m, int k)
{
    const double *I = &m->r[R_link_inertia + 6 * k]; /* xx, yy, zz, xy, xz, yz */
    const double m2 = I[0] * I[1] - I[3] * I[3];
    const double m3 = I[0] * (I[1] * I[2] - I[5] * I[5]) - I[3] * (I[3] * I[2] - I[5] * I[4]) +
                      I[4] * (I[3] * I[5] - I[1] * I[4]);
    if (!(I[0] > 0.0 && m2 > 0.0 && m3 > 0.0)) {
        model_log(m, MODEL_LOG_ERROR,
                  "link_inertia of link %d (elements %d..%d: %g, %g, %g, %g, %g, %g kg m^2) is not positive definite",
                  k + 1, 6 * k + 1, 6 * k + 6, I[0], I[1], I[2], I[3], I[4], I[5]);
        return -1;
    }
    return 0;
}

/* Joint-control ticks per FRI cycle (fri_period must be a whole number of them), or 0 after an error. */
static int fri_ticks(Model *m)
{
    const double ratio = m->r[R_fri_period] * m->r[R_control_rate];
    const double n = floor(ratio + 0.5);
    if (!(n >= 1.0) || fabs(ratio - n) > 1e-6 * n) {
        model_log(m, MODEL_LOG_ERROR,
                  "fri_period = %g s is not a whole number of joint-control ticks (control_rate = %g Hz gives %g)",
                  m->r[R_fri_period], m->r[R_control_rate], ratio);
        return 0;
    }
    return (int)n;
}

static int check_parameters(Model *m)
{
    int index, k;
    for (index = 0; index < N_REAL; ++index) {
        if (MODEL_REAL_VARS[index].causality == CAUS_PARAMETER && model_check_real(m, index, m->r[index]) != 0) {
            return -1;
        }
    }
    for (k = 0; k < NJ; ++k) {
        if (check_link(m, k) != 0) {
            return -1;
        }
    }
    return fri_ticks(m) > 0 ? 0 : -1;
}

/* ------------------------------------------------------------------ sensors */

/* splitmix64's finaliser (Steele, Lea, Flood 2014), a bijective 64-bit mixer. */
static uint64_t mix64(uint64_t z)
{
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    return z ^ (z >> 31);
}

/* Standard normal number `channel` of FRI sample `sample`: counter-based (a function of seed,
 * sample and channel only, so the generator's state is the FRI tick count), Box-Muller on two
 * uniforms in (0, 1]. */
static double gauss(int seed, long sample, int channel)
{
    const uint64_t golden = 0x9E3779B97F4A7C15ULL;
    const uint64_t key = mix64((uint64_t)(uint32_t)seed + golden);
    const uint64_t n = 2u * ((uint64_t)sample * (uint64_t)(2 * NJ) + (uint64_t)channel);
    const double u1 = ((double)(mix64(key + golden * (n + 1u)) >> 11) + 1.0) * (1.0 / 9007199254740992.0);
    const double u2 = ((double)(mix64(key + golden * (n + 2u)) >> 11) + 1.0) * (1.0 / 9007199254740992.0);
    return sqrt(-2.0 * log(u1)) * cos(2.0 * PI * u2);
}

static double quantise(double x, double step) { return step > 0.0 ? step * floor(x / step + 0.5) : x; }

/* The FRI measurement of sample j: link angle and joint torque, with noise and quantisation. */
static void measure(const Model *m, long j, double q_out[NJ], double tau_out[NJ])
{
    const double *r = m->r;
    int k;
    for (k = 0; k < NJ; ++k) {
        const double tau_J = r[R_joint_stiffness + k] * (r[R_theta + k] - r[R_q + k]) +
                             r[R_joint_damping + k] * (r[R_thetad + k] - r[R_qd + k]);
        q_out[k] = r[R_q + k];
        tau_out[k] = tau_J;
        if (m->b[B_noise_on]) {
            q_out[k] = quantise(q_out[k] + r[R_position_noise] * gauss(m->i[I_seed], j, k), r[R_position_quantum]);
            tau_out[k] = quantise(tau_out[k] + r[R_torque_noise + k] * gauss(m->i[I_seed], j, NJ + k),
                                  r[R_torque_quantum]);
        }
    }
}

static int ring_slot(long j) { return (int)(((j % RING) + RING) % RING); }

/* FRI tick j: latch the command, sample the sensors, and pick what the latencies release. With
 * `fill` (tick 0) every slot gets this tick's values, so the first samples repeat the initial ones. */
static void fri_tick(Model *m, long j, int fill)
{
    double *r = m->r;
    double q_s[NJ], tau_s[NJ];
    int s, k;
    measure(m, j, q_s, tau_s);
    for (s = fill ? 0 : ring_slot(j); s < (fill ? RING : ring_slot(j) + 1); ++s) {
        for (k = 0; k < NJ; ++k) {
            r[R_cmd_ring_q + NJ * s + k] = r[R_q_ref + k];
            r[R_cmd_ring_tau + NJ * s + k] = r[R_tau_ref + k];
            r[R_msr_ring_q + NJ * s + k] = q_s[k];
            r[R_msr_ring_tau + NJ * s + k] = tau_s[k];
        }
    }
    s = ring_slot(j - m->i[I_measurement_latency]);
    for (k = 0; k < NJ; ++k) {
        r[R_q_msr + k] = r[R_msr_ring_q + NJ * s + k];
        r[R_tau_msr + k] = r[R_msr_ring_tau + NJ * s + k];
    }
}

/* ------------------------------------------------------------------ joint controller */

/* The position and torque commands the controller applies at this tick, into q_cmd and tau_cmd:
 * the FRI command latched command_latency - 1 FRI ticks ago (the inputs themselves for latency 0),
 * clamped into the position limits, its rate clipped at the velocity limit when `saturate`. */
static void command(Model *m, long j)
{
    double *r = m->r;
    const int n = m->i[I_command_latency];
    const int s = ring_slot(j - n + 1);
    const double dt = 1.0 / r[R_control_rate];
    int k;
    for (k = 0; k < NJ; ++k) {
        const double q_in = n > 0 ? r[R_cmd_ring_q + NJ * s + k] : r[R_q_ref + k];
        double q_c = clamp(q_in, LWR_Q_MIN[k], LWR_Q_MAX[k]);
        if (m->b[B_saturate]) {
            const double step = LWR_QD_MAX[k] * dt;
            q_c = r[R_q_cmd + k] + clamp(q_c - r[R_q_cmd + k], -step, step);
        }
        r[R_q_cmd + k] = q_c;
        r[R_tau_cmd + k] = n > 0 ? r[R_cmd_ring_tau + NJ * s + k] : r[R_tau_ref + k];
    }
}

/* Joint impedance law with torque feedback (Albu-Schaeffer, Ott, Hirzinger 2007), on the motor side:
 *   theta_d = q_c + K_J^-1 g(q_c),  q_bar = theta - K_J^-1 g(q_bar) (two fixed-point steps),
 *   u = -k_c (theta - theta_d) - D_c thetad + g(q_bar) + tau_FRI,  D_c = 2 d_j sqrt(k_c (M_jj(q_bar) + B/s)),
 *   tau_m = s u + (1 - s) tau_J,  s = torque_loop_scale = B/B_theta,
 * with g and M from the controller's own (compiled) model; saturated at the torque limit. */
static void joint_control(Model *m)
{
    const Cache *c = (const Cache *)m->user;
    double *r = m->r;
    const double *K_J = &r[R_joint_stiffness];
    const double s = r[R_torque_loop_scale];
    double g_c[NJ], theta_d[NJ], q_bar[NJ], g_bar[NJ], M[NJ * NJ];
    int k, it;
    if (!m->b[B_servo_on]) {
        for (k = 0; k < NJ; ++k) {
            r[R_tau + k] = 0.0;
        }
        return;
    }
    lwr_gravity_links(&c->ctrl, &r[R_q_cmd], &r[R_gravity], g_c);
    for (k = 0; k < NJ; ++k) {
        theta_d[k] = r[R_q_cmd + k] + g_c[k] / K_J[k];
        q_bar[k] = r[R_theta + k];
    }
    for (it = 0; it < 2; ++it) {
        lwr_gravity_links(&c->ctrl, q_bar, &r[R_gravity], g_bar);
        for (k = 0; k < NJ; ++k) {
            q_bar[k] = r[R_theta + k] - g_bar[k] / K_J[k];
        }
    }
    lwr_gravity_links(&c->ctrl, q_bar, &r[R_gravity], g_bar);
    lwr_mass_matrix_links(&c->ctrl, q_bar, M);
    for (k = 0; k < NJ; ++k) {
        const double k_c = r[R_K + k];
        const double D_c = 2.0 * r[R_damping_ratio + k] * sqrt(k_c * (M[k * NJ + k] + r[R_rotor_inertia + k] / s));
        const double u = -k_c * (r[R_theta + k] - theta_d[k]) - D_c * r[R_thetad + k] + g_bar[k] + r[R_tau_cmd + k];
        const double tau_J = K_J[k] * (r[R_theta + k] - r[R_q + k]) +
                             r[R_joint_damping + k] * (r[R_thetad + k] - r[R_qd + k]);
        r[R_tau + k] = clamp(s * u + (1.0 - s) * tau_J, -LWR_TAU_MAX[k], LWR_TAU_MAX[k]);
    }
}

/* Joint-control tick `tick` at the current time: the FRI tick when one is due, then the control law. */
static void control_tick(Model *m, int n_fri)
{
    const long k = m->i[I_tick];
    const long j = k / n_fri;
    if (k % n_fri == 0) {
        fri_tick(m, j, k == 0);
    }
    command(m, j);
    joint_control(m);
    m->i[I_tick] = (int)(k + 1);
}

static double tick_time(const Model *m, long k) { return m->r[R_t_start] + (double)k / m->r[R_control_rate]; }

/* ------------------------------------------------------------------ initialisation and events */

/* |R(z)| of classical RK4, R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24, at z = x + i y. */
static double rk4_gain(double x, double y)
{
    /* Horner in complex arithmetic: R = 1 + z (1 + z (1/2 + z (1/6 + z/24))) */
    static const double c[4] = {1.0 / 6.0, 0.5, 1.0, 1.0};
    double re = 1.0 / 24.0, im = 0.0;
    int k;
    for (k = 0; k < 4; ++k) {
        const double t = re * x - im * y + c[k];
        im = re * y + im * x;
        re = t;
    }
    return sqrt(re * re + im * im);
}

/* The largest step h with |R(h lambda)| <= 1 for the mode lambda = lr + i li (lr < 0), by bisection. */
static double rk4_limit(double lr, double li)
{
    const double mod = sqrt(lr * lr + li * li);
    double lo = 0.0, hi = 3.0 / mod; /* RK4's stability region lies within |z| < 2.9 */
    int it;
    for (it = 0; it < 60; ++it) {
        const double h = 0.5 * (lo + hi);
        if (rk4_gain(h * lr, h * li) <= 1.0) {
            lo = h;
        } else {
            hi = h;
        }
    }
    return lo;
}

/* The stiffest link-side mode at q0 with the motors held, an estimate: the largest eigenvalue mu of
 * M(q0)^-1 K_J (power iteration; the ABA at zero rates and zero gravity gives M^-1 tau) and the joint
 * k that dominates its mode, lambda = -c/2 + i sqrt(mu - c^2/4) with c = mu D_J,k / K_J,k (the joint
 * damper over the same inertia as the spring; approximate, as D_J is not proportional to K_J). Returns
 * the joint, or -1 when the ABA fails. */
static int link_mode(Model *m, double *lr, double *li)
{
    const double *r = m->r;
    const double zero[3] = {0.0, 0.0, 0.0}, qd[NJ] = {0.0};
    double v[NJ], tau[NJ], w[NJ], mu = 0.0;
    int k, it, big = 0;
    for (k = 0; k < NJ; ++k) {
        v[k] = 1.0;
    }
    for (it = 0; it < 200; ++it) {
        double norm = 0.0;
        for (k = 0; k < NJ; ++k) {
            tau[k] = r[R_joint_stiffness + k] * v[k];
        }
        if (lwr_forward_dynamics_links(plant_links(m), &r[R_q0], qd, tau, zero, w) != 0) {
            return -1;
        }
        for (k = 0; k < NJ; ++k) {
            norm = fmax(norm, fabs(w[k]));
        }
        big = 0;
        for (k = 0; k < NJ; ++k) {
            v[k] = w[k] / norm;
            big = fabs(v[k]) > fabs(v[big]) ? k : big;
        }
        mu = norm;
    }
    {
        const double c = mu * r[R_joint_damping + big] / r[R_joint_stiffness + big];
        const double d = mu - 0.25 * c * c;
        *lr = d >= 0.0 ? -0.5 * c : -0.5 * c - sqrt(-d); /* overdamped: the faster of the two real roots */
        *li = d >= 0.0 ? sqrt(d) : 0.0;
    }
    return big;
}

/* Co-Simulation: warns when h_internal is beyond the integrator's stability limit. Both integrators
 * integrate the stiffest link-side mode (the joint springs on the links, link_mode) with RK4's
 * weights; classical RK4 also the motor-side friction near zero speed, a real mode of rate
 * (friction_scale (f_c / v_s + f_v) + D_J) / B (RK4's limit 2.785 on the negative real axis), which
 * the exponential RK4 integrates exactly (integrator = 1). From the parameters and q0 alone; the step
 * checked is h_internal or the tick interval, whichever is shorter. */
static void check_step(Model *m)
{
    const double *r = m->r;
    const double h = fmin(r[R_h_internal], 1.0 / r[R_control_rate]); /* the steps end at every tick */
    double lr, li;
    int k = link_mode(m, &lr, &li);
    if (k >= 0 && h > rk4_limit(lr, li)) {
        model_log(m, MODEL_LOG_WARNING,
                  "internal step %g s (h_internal %g s, control_rate %g Hz) is beyond the stability limit %g s of the "
                  "link-side mode of joint %d (%g %+gi 1/s at q0): Co-Simulation results will be wrong; use a smaller "
                  "h_internal", h, r[R_h_internal], r[R_control_rate], rk4_limit(lr, li), k + 1,
                  lr, li);
        return;
    }
    if (m->i[I_integrator] == 1) {
        return;
    }
    {
        double worst = 0.0;
        int joint = 0;
        for (k = 0; k < NJ; ++k) { /* the stiffest joint's friction, the one that sets the limit */
            const double rate = (r[R_friction_scale] * (r[R_friction_coulomb + k] / r[R_friction_smoothing] +
                                                        r[R_friction_viscous + k]) + r[R_joint_damping + k]) /
                                r[R_rotor_inertia + k];
            if (rate > worst) {
                worst = rate;
                joint = k;
            }
        }
        if (h * worst > 2.785) {
            model_log(m, MODEL_LOG_WARNING,
                      "internal step %g s (h_internal %g s, control_rate %g Hz) is beyond the RK4 stability limit %g s "
                      "of joint %d's motor friction (rate %g 1/s): Co-Simulation results will be wrong; use a smaller "
                      "h_internal or integrator = 1", h, r[R_h_internal], r[R_control_rate], 2.785 / worst, joint + 1,
                      worst);
        }
    }
}

int model_initialise(Model *m)
{
    double *r = m->r;
    double g[NJ];
    int k;
    if (check_parameters(m) != 0) {
        return -1;
    }
    check_step(m);
    lwr_gravity_links(plant_links(m), &r[R_q0], &r[R_gravity], g);
    for (k = 0; k < NJ; ++k) {
        /* at rest the joint spring carries the links' weight: theta = q + K_J^-1 g(q) */
        r[R_q + k] = r[R_q0 + k];
        r[R_qd + k] = r[R_qd0 + k];
        r[R_theta + k] = r[R_q0 + k] + g[k] / r[R_joint_stiffness + k];
        r[R_thetad + k] = r[R_qd0 + k];
        r[R_q_cmd + k] = r[R_q0 + k]; /* where the rate limiter of `saturate` starts */
    }
    r[R_t_start] = m->time;
    m->i[I_tick] = 0;
    m->i[I_safety_stop] = 0;
    control_tick(m, fri_ticks(m));
    return 0;
}

/* Safety stop (saturate false): the joint furthest over its velocity limit, its message, or 0. */
static int speed_check(Model *m)
{
    int k, worst = -1;
    double ratio = 1.0 - SPEED_TOL;
    for (k = 0; k < NJ; ++k) {
        const double x = fabs(m->r[R_qd + k]) / LWR_QD_MAX[k];
        if (x >= ratio) {
            ratio = x;
            worst = k;
        }
    }
    if (worst < 0) {
        return 0;
    }
    model_log(m, MODEL_LOG_ERROR,
              "safety stop: joint %d at %.6g rad/s exceeds its limit %.6g rad/s (%.0f deg/s) at t = %.9g s", worst + 1,
              m->r[R_qd + worst], LWR_QD_MAX[worst], LWR_QD_MAX[worst] * 180.0 / PI, m->time);
    m->i[I_safety_stop] = worst + 1;
    return worst + 1;
}

int model_event_update(Model *m, ModelEvent *event)
{
    const int n_fri = fri_ticks(m);
    const double tol = 2e-9 * fmax(1.0, fabs(m->time));
    if (n_fri == 0) {
        return -1;
    }
    if (m->i[I_tick] == INT_MAX) {
        model_log(m, MODEL_LOG_ERROR, "t = %.17g s: the joint-control tick counter is at its limit %d (%g s at %g Hz)",
                  m->time, INT_MAX, (double)INT_MAX / m->r[R_control_rate], m->r[R_control_rate]);
        return -1;
    }
    if (!m->b[B_saturate] && speed_check(m) != 0) {
        event->terminate = 1;
        return 0;
    }
    if (m->time >= tick_time(m, m->i[I_tick]) - tol) {
        control_tick(m, n_fri);
    }
    event->next_time_defined = 1;
    event->next_time = tick_time(m, m->i[I_tick]);
    return 0;
}

/* ------------------------------------------------------------------ continuous part */

/* The tip and wall forces for the dynamics, or NULL when both are zero (s_wall clamped into the tool). */
static const LwrToolForces *tool_forces(const Model *m, LwrToolForces *ext)
{
    const double *r = m->r;
    const double L = r[R_tool_length];
    return lwr_tool_forces(&r[R_f_tip], &r[R_f_wall], L, clamp(r[R_s_wall], 0.0, L), ext);
}

int model_derivatives(Model *m, double t, const double *x, double *dx)
{
    const double *r = m->r;
    const double *q = x, *qd = x + NJ, *th = x + 2 * NJ, *thd = x + 3 * NJ;
    const double fs = r[R_friction_scale], vs = r[R_friction_smoothing];
    double tau_link[NJ];
    LwrToolForces ext;
    int k;
    for (k = 0; k < NJ; ++k) {
        const double tau_J = r[R_joint_stiffness + k] * (th[k] - q[k]) + r[R_joint_damping + k] * (thd[k] - qd[k]);
        const double tau_f = fs * (r[R_friction_coulomb + k] * tanh(thd[k] / vs) + r[R_friction_viscous + k] * thd[k]);
        tau_link[k] = tau_J + lwr_endstop_torque(k, q[k], qd[k], r[R_endstop_scale]);
        dx[k] = qd[k];
        dx[2 * NJ + k] = thd[k];
        dx[3 * NJ + k] = (r[R_tau + k] - tau_J - tau_f) / r[R_rotor_inertia + k];
    }
    if (lwr_forward_dynamics_tool(plant_links(m), q, qd, tau_link, &r[R_gravity], tool_forces(m, &ext),
                                  dx + NJ) != 0) {
        model_log(m, MODEL_LOG_ERROR, "forward dynamics failed at t = %.17g s: mass matrix not positive definite", t);
        return -1;
    }
    return model_check_derivatives(m, t, dx);
}

int model_outputs(Model *m)
{
    double *r = m->r;
    const double *q = &r[R_q], *qd = &r[R_qd];
    double J_tip[3 * NJ], J_flange[3 * NJ];
    int k, j;
    lwr_tool(q, r[R_tool_length], &r[R_p_tip], &r[R_u_tool], &r[R_p_flange]);
    lwr_tool_jacobians(q, r[R_tool_length], J_tip, J_flange);
    for (j = 0; j < 3; ++j) {
        double vt = 0.0, vf = 0.0;
        for (k = 0; k < NJ; ++k) {
            vt += J_tip[j * NJ + k] * qd[k];
            vf += J_flange[j * NJ + k] * qd[k];
        }
        r[R_v_tip + j] = vt;
        r[R_v_flange + j] = vf;
    }
    for (k = 0; k < NJ; ++k) {
        r[R_tau_J + k] = r[R_joint_stiffness + k] * (r[R_theta + k] - q[k]) +
                         r[R_joint_damping + k] * (r[R_thetad + k] - qd[k]);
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

/* ------------------------------------------------------------------ Co-Simulation step */

/* phi_1, phi_2, phi_3 of z <= 0 (phi_k(z) = sum_j z^j / (j + k)!) and e = exp(z): the recurrence
 * phi_(k+1) = (phi_k - 1/k!) / z where it does not cancel, the series near 0 where it would. */
static void phis(double z, double *e, double p[3])
{
    int k, j;
    *e = exp(z);
    if (fabs(z) >= 0.5) {
        p[0] = (*e - 1.0) / z;
        p[1] = (p[0] - 1.0) / z;
        p[2] = (p[1] - 0.5) / z;
        return;
    }
    for (k = 0; k < 3; ++k) {
        double term = 1.0, sum = 0.0;
        for (j = 1; j <= k + 1; ++j) {
            term /= (double)j; /* 1 / (k + 1)! */
        }
        for (j = 0; j < 16; ++j) { /* |z| < 0.5: the 16th term is below 1e-17 of the first */
            sum += term;
            term *= z / (double)(j + k + 2);
        }
        p[k] = sum;
    }
}

/* The stiff part of the motor-side equations, linearised at the motor rates thd: the per-joint
 * rate -(friction_scale (f_c / v_s sech^2(thd / v_s) + f_v) + D_J) / B, 1/s. */
static void friction_rates(const Model *m, const double *thd, double L[NJ])
{
    const double *r = m->r;
    const double fs = r[R_friction_scale], vs = r[R_friction_smoothing];
    int k;
    for (k = 0; k < NJ; ++k) {
        const double th = tanh(thd[k] / vs);
        L[k] = -(fs * (r[R_friction_coulomb + k] / vs * (1.0 - th * th) + r[R_friction_viscous + k]) +
                 r[R_joint_damping + k]) / r[R_rotor_inertia + k];
    }
}

/* The non-stiff part n = f(t, y) - L y (L acting on the motor rates only). */
static int nonstiff(Model *m, double t, const double *y, const double L[NJ], double *n)
{
    int k;
    if (model_derivatives(m, t, y, n) != 0) {
        return -1;
    }
    for (k = 0; k < NJ; ++k) {
        n[3 * NJ + k] -= L[k] * y[3 * NJ + k];
    }
    return 0;
}

/* Coefficients of one ETDRK4 step of length h per state: e2 = exp(z/2), p2 = h/2 phi_1(z/2), e = exp(z),
 * f1 = h (phi_1 - 3 phi_2 + 4 phi_3), f2 = 2 h (phi_2 - 2 phi_3), f3 = h (4 phi_3 - phi_2), z = h L
 * (L = 0, RK4's weights, for every state but the motor rates). */
typedef struct {
    double e2[N_STATES], p2[N_STATES], e[N_STATES], f1[N_STATES], f2[N_STATES], f3[N_STATES];
} EtdCoefficients;

static void etd_coefficients(const double L[NJ], double h, EtdCoefficients *c)
{
    int j;
    for (j = 0; j < N_STATES; ++j) {
        double p[3], e;
        if (j < 3 * NJ) {
            c->e2[j] = 1.0, c->p2[j] = 0.5 * h, c->e[j] = 1.0;
            c->f1[j] = h / 6.0, c->f2[j] = h / 3.0, c->f3[j] = h / 6.0;
            continue;
        }
        phis(0.5 * h * L[j - 3 * NJ], &e, p);
        c->e2[j] = e;
        c->p2[j] = 0.5 * h * p[0];
        phis(h * L[j - 3 * NJ], &e, p);
        c->e[j] = e;
        c->f1[j] = h * (p[0] - 3.0 * p[1] + 4.0 * p[2]);
        c->f2[j] = 2.0 * h * (p[1] - 2.0 * p[2]);
        c->f3[j] = h * (4.0 * p[2] - p[1]);
    }
}

/* One step of Cox and Matthews' exponential RK4 (J. Comput. Phys. 176, 2002, eq. 26-29) for
 * x' = L x + n(x), L the friction rates of the motor rates frozen at the step's start and n the rest
 * of f: classical RK4 for the other states, the stiff friction mode integrated exactly (A-stable in it,
 * and a steady state of f is one of the step). */
static int etdrk4_step(Model *m, double t, double h, double *x)
{
    double L[NJ], n0[N_STATES], na[N_STATES], nb[N_STATES], nc[N_STATES];
    double a[N_STATES], b[N_STATES], c[N_STATES];
    EtdCoefficients k;
    int j;
    friction_rates(m, x + 3 * NJ, L);
    etd_coefficients(L, h, &k);
    if (nonstiff(m, t, x, L, n0) != 0) {
        return -1;
    }
    for (j = 0; j < N_STATES; ++j) {
        a[j] = k.e2[j] * x[j] + k.p2[j] * n0[j];
    }
    if (nonstiff(m, t + 0.5 * h, a, L, na) != 0) {
        return -1;
    }
    for (j = 0; j < N_STATES; ++j) {
        b[j] = k.e2[j] * x[j] + k.p2[j] * na[j];
    }
    if (nonstiff(m, t + 0.5 * h, b, L, nb) != 0) {
        return -1;
    }
    for (j = 0; j < N_STATES; ++j) {
        c[j] = k.e2[j] * a[j] + k.p2[j] * (2.0 * nb[j] - n0[j]);
    }
    if (nonstiff(m, t + h, c, L, nc) != 0) {
        return -1;
    }
    for (j = 0; j < N_STATES; ++j) {
        x[j] = k.e[j] * x[j] + k.f1[j] * n0[j] + k.f2[j] * (na[j] + nb[j]) + k.f3[j] * nc[j];
    }
    return 0;
}

int model_do_step(Model *m, double t_end)
{
    if (m->i[I_integrator] == 1) {
        return model_integrate_fixed(m, t_end, m->r[R_h_internal], etdrk4_step);
    }
    return model_integrate_rk4(m, t_end, m->r[R_h_internal]);
}
