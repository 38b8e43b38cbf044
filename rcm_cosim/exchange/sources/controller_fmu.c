/* The native controller FMU: a thin wrapper of the compiled controller core (ctrl.c) under the plants'
 * FMI plumbing (model.h; instance.c, fmi2.c / fmi3.c).
 *
 * No law is implemented here: every sample is one ctrl_step call. This file only
 *   - builds the core's CtrlParams at initialisation: the values frozen at export (ctrl_config.c, generated
 *     by rcm_cosim.exchange.native_fmu from the scenario: path, RCM point, MPC gains computed offline,
 *     fuzzy sets, IK and servo settings) with the tunable FMU parameters applied on top, each checked and
 *     named in the error message;
 *   - samples the inputs at the sample hits and holds the results, with the timing of the PythonFMU
 *     controller (rcm_cosim/exchange/controller_fmu.py, "Timing"): fmi2DoStep(t, h) at a hit t = t_0 + n dt
 *     computes from the inputs set for t; the result becomes the output at t + h, or at t + dt with
 *     delay = true, and is held until the next one. Before the first result the outputs are q_ref = q_start,
 *     qd_ref = 0, p_cmd and u_cmd the tool pose at q_start, the plane rates 0.
 */
#include <math.h>
#include <string.h>

#include "ctrl.h"
#include "ctrl_config.h"
#include "model.h"

#define HIT_TOL 1e-9 /* relative to dt, as in rcm_cosim.cosim.block: a time this close to a hit is the hit */
#define QUEUE 4      /* results waiting to become outputs (at most 2 with delay = true) */

typedef struct {
    CtrlModel model;
    CtrlData data;
    int delay, has_origin, n_queue;
    double origin; /* s: time of the first step, sample n is at origin + n dt */
    long next;     /* next sample number to compute */
    double due[QUEUE];
    double y[QUEUE][CTRL_NY];
    double u[CTRL_CFG_N_INPUTS];
} Ctrl;

int model_setup(Model *m)
{
    m->user = m->alloc(m->host, 1, sizeof(Ctrl));
    if (m->user == NULL) {
        model_log(m, MODEL_LOG_ERROR, "out of memory for the controller (%lu bytes)", (unsigned long)sizeof(Ctrl));
        return -1;
    }
    return 0;
}

void model_teardown(Model *m)
{
    m->release(m->host, m->user);
    m->user = NULL;
}

int model_check_real(Model *m, int index, double value)
{
    (void)m;
    (void)index;
    (void)value;
    return 0; /* parameters are checked together at the end of initialisation (model_initialise) */
}

int model_check_integer(Model *m, int index, int value)
{
    (void)m;
    (void)index;
    (void)value;
    return 0;
}

/* The parameters fixed at export (their change needs Python: the MPC gains, the fuzzy sets) must keep
 * their exported value, the start value of the table. */
static int check_fixed(Model *m)
{
    int k;
    for (k = 0; k < CTRL_CFG_N_FIXED_REAL; ++k) {
        const int i = CTRL_CFG_FIXED_REAL[k];
        if (m->r[i] != MODEL_REAL_VARS[i].start) {
            model_log(m, MODEL_LOG_ERROR, "%s = %.17g: fixed at export (%.17g); its change needs the offline "
                      "computation of the MPC gains or fuzzy sets in Python: export the FMU again "
                      "(rcm-cosim export-fmu)", MODEL_REAL_VARS[i].name, m->r[i], MODEL_REAL_VARS[i].start);
            return -1;
        }
    }
    for (k = 0; k < CTRL_CFG_N_FIXED_INTEGER; ++k) {
        const int i = CTRL_CFG_FIXED_INTEGER[k];
        if (m->i[i] != (int)MODEL_INTEGER_VARS[i].start) {
            model_log(m, MODEL_LOG_ERROR, "%s = %d: fixed at export (%d); export the FMU again to change it "
                      "(rcm-cosim export-fmu)", MODEL_INTEGER_VARS[i].name, m->i[i], (int)MODEL_INTEGER_VARS[i].start);
            return -1;
        }
    }
    return 0;
}

/* The tunable Real parameters' lower bounds (the scenario schema's, generated). */
static int check_bounds(Model *m)
{
    int k;
    for (k = 0; k < CTRL_CFG_N_BOUNDS; ++k) {
        const CtrlBound *b = &CTRL_CFG_BOUNDS[k];
        const double x = m->r[b->index];
        if (!(b->strict ? x > b->bound : x >= b->bound)) {
            model_log(m, MODEL_LOG_ERROR, "%s = %.17g: must be %s %.17g", MODEL_REAL_VARS[b->index].name, x,
                      b->strict ? ">" : ">=", b->bound);
            return -1;
        }
    }
    return 0;
}

/* q_start within the joint limits of the core's arm. */
static int check_q_start(Model *m, const CtrlParams *c)
{
    int j;
    for (j = 0; j < 7; ++j) {
        const double q = m->r[R_q_start + j];
        if (!(q >= c->q_min[j] && q <= c->q_max[j])) {
            model_log(m, MODEL_LOG_ERROR, "q_start[%d] = %.17g rad: outside the joint limits [%.17g, %.17g] rad",
                      j + 1, q, c->q_min[j], c->q_max[j]);
            return -1;
        }
    }
    return 0;
}

/* The tunable parameters onto the frozen ones (the same derivations as rcm_cosim.native.controller). */
static void apply_tunables(const Model *m, CtrlParams *c)
{
    int k;
    c->has_q_start = 1;
    for (k = 0; k < 7; ++k) {
        c->q_start[k] = m->r[R_q_start + k];
    }
#ifdef B_mpc_feedforward
    c->feedforward = m->b[B_mpc_feedforward];
#endif
#ifdef R_ik_damping
    c->damping = m->r[R_ik_damping];
    c->sigma_min = m->r[R_ik_sigma_min];
    c->k_null = m->r[R_ik_k_null];
#endif
#ifdef R_fuzzy_gamma
    /* M_theta and P have elements of different units: one variable each (R_fuzzy_M_theta_1...), contiguous */
    for (k = 0; k < 3; ++k) {
        c->gamma_dt[k] = c->dt * m->r[R_fuzzy_gamma + k];
        c->M_theta[k] = m->r[R_fuzzy_M_theta_1 + k];
    }
    c->P[0] = m->r[R_fuzzy_P_1];
    c->P[1] = m->r[R_fuzzy_P_2];
    c->gain_cap = m->r[R_fuzzy_gain_cap];
    c->loop_gain = c->dt * c->P[0] + 2.0 * c->P[1];
#endif
#ifdef R_decoupled_k_tip
    c->k_tip = m->r[R_decoupled_k_tip];
    c->k_rcm = m->r[R_decoupled_k_rcm];
    c->dec_k_null = m->r[R_decoupled_k_null];
    c->dec_damping = m->r[R_decoupled_damping];
    c->dec_sigma_min = m->r[R_decoupled_sigma_min];
    c->limit_speed = m->b[B_decoupled_limit_speed];
#endif
}

/* Outputs before the first result: the start configuration, at rest. */
static void initial_outputs(Model *m, Ctrl *s)
{
    double y[CTRL_NY];
    int k;
    memset(y, 0, sizeof y);
    for (k = 0; k < 7; ++k) {
        y[k] = s->model.par.q_start[k];
    }
    if (CTRL_CFG_N_OUTPUTS > 14) { /* the MPC kinds: p_cmd, u_cmd the tool pose at q_start */
        ctrl_tool(&s->model, s->model.par.q_start, &y[14], &y[17]);
    }
    for (k = 0; k < CTRL_CFG_N_OUTPUTS; ++k) {
        m->r[R_q_ref + k] = y[k];
    }
}

int model_initialise(Model *m)
{
    Ctrl *s = (Ctrl *)m->user;
    CtrlParams *c = &s->model.par;
    char msg[CTRL_MSG];
    ctrl_config_params(c);
    if (check_fixed(m) != 0 || check_bounds(m) != 0 || check_q_start(m, c) != 0) {
        return -1;
    }
    apply_tunables(m, c);
    if (ctrl_model_init(&s->model, c, msg) != CTRL_OK) {
        model_log(m, MODEL_LOG_ERROR, "controller parameters: %s", msg);
        return -1;
    }
    if (ctrl_n_inputs(&s->model) != CTRL_CFG_N_INPUTS || ctrl_n_outputs(&s->model) != CTRL_CFG_N_OUTPUTS) {
        model_log(m, MODEL_LOG_ERROR, "the core has %d inputs and %d outputs, this FMU %d and %d",
                  ctrl_n_inputs(&s->model), ctrl_n_outputs(&s->model), CTRL_CFG_N_INPUTS, CTRL_CFG_N_OUTPUTS);
        return -1;
    }
    ctrl_reset(&s->model, &s->data);
    s->delay = m->b[B_delay];
    s->has_origin = 0;
    s->n_queue = 0;
    s->next = 0;
    initial_outputs(m, s);
    return 0;
}

int model_derivatives(Model *m, double t, const double *x, double *dx)
{
    (void)m;
    (void)t;
    (void)x;
    (void)dx;
    return 0;
}

int model_event_indicators(Model *m, double *z)
{
    (void)m;
    (void)z;
    return 0;
}

/* The outputs are the held results, written by model_do_step: nothing to compute. */
int model_outputs(Model *m)
{
    (void)m;
    return 0;
}

/* One sample at t: inputs in the core's order, result queued to become the output at `due`. */
static int sample(Model *m, Ctrl *s, double t, double due)
{
    int k, status;
    if (s->n_queue == QUEUE) {
        model_log(m, MODEL_LOG_ERROR, "t = %.17g s: %d results wait to become outputs", t, QUEUE);
        return -1;
    }
    for (k = 0; k < CTRL_CFG_N_INPUTS; ++k) {
        s->u[k] = m->r[CTRL_CFG_INPUTS[k]];
    }
    status = ctrl_step(&s->model, &s->data, t, s->u, s->y[s->n_queue]);
    if (status != CTRL_OK) {
        model_log(m, MODEL_LOG_ERROR, "the controller failed at t = %.17g s: %s", t, ctrl_message(&s->data));
        return -1;
    }
    s->due[s->n_queue++] = due;
    return 0;
}

int model_do_step(Model *m, double t_end)
{
    Ctrl *s = (Ctrl *)m->user;
    const double t = m->time, h = t_end - t, dt = s->model.par.dt;
    long n;
    int k;
    if (!s->has_origin) {
        const double ratio = floor(dt / h + 0.5);
        if (ratio < 1.0 || fabs(ratio * h - dt) > HIT_TOL * dt) {
            model_log(m, MODEL_LOG_ERROR, "sample time dt = %.17g s is not an integer multiple of the "
                      "communication step %.17g s", dt, h);
            return -1;
        }
        s->origin = t;
        s->has_origin = 1;
    }
    n = (long)floor((t - s->origin) / dt + HIT_TOL);
    if (n >= s->next) {
        if (sample(m, s, t, t + (s->delay ? dt : h)) != 0) {
            return -1;
        }
        s->next = n + 1;
    }
    while (s->n_queue > 0 && s->due[0] <= t_end + HIT_TOL * fmin(dt, h)) {
        for (k = 0; k < CTRL_CFG_N_OUTPUTS; ++k) {
            m->r[R_q_ref + k] = s->y[0][k];
        }
        memmove(&s->due[0], &s->due[1], (size_t)(s->n_queue - 1) * sizeof s->due[0]);
        memmove(&s->y[0], &s->y[1], (size_t)(s->n_queue - 1) * sizeof s->y[0]);
        s->n_queue -= 1;
    }
    m->time = t_end;
    return 0;
}
