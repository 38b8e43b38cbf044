/* AbdominalWall: the patient's abdominal wall at the trocar. A lateral spring-damper pushes the tool
 * back towards the (breathing) trocar point when the tool line leaves it, and the trocar seal rubs
 * along the tool. The force acts at the tool point nearest the trocar, s_wall from the tip.
 *
 * No continuous states: every output is a pure function of the inputs and parameters, so
 * Co-Simulation and Model Exchange give identical values. Equations, sources and assumptions are in
 * description.json.
 */
#include <math.h>

#include "model.h"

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
    if (index == R_v_seal && !(value > 0.0)) {
        model_log(m, MODEL_LOG_ERROR, "v_seal = %g m/s: the seal friction's smoothing speed must be > 0", value);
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
    /* the start values were not checked by model_check_real when they were never set */
    if (model_check_real(m, R_tool_length, m->r[R_tool_length]) != 0 ||
        model_check_real(m, R_v_seal, m->r[R_v_seal]) != 0) {
        return -1;
    }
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

static double dot3(const double *a, const double *b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

/* Unit tool axis u, the tool point nearest the trocar s (m from the tip) and the lateral offset e of
 * the tool line from the trocar (tool point minus trocar). Fails when u is zero or the trocar point
 * is not between the tool's ends (see description.json: an error, not a clamp). */
static int geometry(Model *m, double u[3], double *s, double e[3])
{
    const double *r = m->r;
    const double len = sqrt(dot3(&r[R_u_tool], &r[R_u_tool]));
    const double tool = r[R_tool_length];
    double w[3];
    int k;
    if (!(len > 1e-12)) {
        model_log(m, MODEL_LOG_ERROR, "u_tool = (%g, %g, %g) has zero length at t = %.17g s", r[R_u_tool],
                  r[R_u_tool + 1], r[R_u_tool + 2], m->time);
        return -1;
    }
    for (k = 0; k < 3; ++k) {
        u[k] = r[R_u_tool + k] / len;
        w[k] = r[R_trocar_point + k] + r[R_d_trocar + k] - r[R_p_tip + k]; /* tip to trocar */
    }
    *s = dot3(u, w);
    for (k = 0; k < 3; ++k) {
        e[k] = *s * u[k] - w[k];
    }
    if (*s < 0.0) {
        model_log(m, MODEL_LOG_ERROR, "the trocar point is beyond the tool tip (s_wall = %.6g m < 0) at t = %.17g s: "
                  "the tool has left the abdominal wall", *s, m->time);
        return -1;
    }
    if (*s > tool) {
        model_log(m, MODEL_LOG_ERROR, "the trocar point is beyond the flange (s_wall = %.6g m > tool_length = %.6g m) "
                  "at t = %.17g s: the flange would be inside the patient", *s, tool, m->time);
        return -1;
    }
    return 0;
}

int model_outputs(Model *m)
{
    double *r = m->r;
    double u[3], e[3], s, a, v_rel[3], v_ax, f_ax, force = 0.0;
    int k;
    if (geometry(m, u, &s, e) != 0) {
        return -1;
    }
    /* velocity of the tool point s from the tip: a rigid body's velocity field is affine in position
     * (v(p) = v_o + omega x (p - o)) and p_s = (1 - a) p_tip + a p_flange, so interpolating the two end
     * velocities is exact for a rigid tool */
    a = s / r[R_tool_length];
    for (k = 0; k < 3; ++k) {
        v_rel[k] = (1.0 - a) * r[R_v_tip + k] + a * r[R_v_flange + k] - r[R_v_trocar + k];
    }
    v_ax = dot3(u, v_rel);
    f_ax = r[R_f_seal] * tanh(v_ax / r[R_v_seal]) + r[R_c_seal] * v_ax;
    for (k = 0; k < 3; ++k) {
        const double v_lat = v_rel[k] - v_ax * u[k];
        const double f = m->b[B_wall_on] ? -r[R_k_wall] * e[k] - r[R_c_wall] * v_lat - f_ax * u[k] : 0.0;
        r[R_f_wall + k] = f;
        r[R_e_wall + k] = e[k];
        force += f * f;
    }
    r[R_s_wall] = s;
    r[R_wall_force] = sqrt(force);
    return 0;
}
