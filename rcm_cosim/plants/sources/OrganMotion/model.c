/* OrganMotion: respiratory (and optional cardiac) motion of an organ and of the trocar, a
 * spring-damper tissue surface pushing on the tool tip (with tangential friction), or the paper's
 * sinusoidal disturbance.
 *
 * Every output is a pure function of time and of the inputs (no continuous states), so
 * Co-Simulation and Model Exchange give identical values. Equations, sources and assumptions are
 * in description.json (and the README). Cycle-to-cycle variation: cycle k's period and amplitude
 * factor come from a counter-based generator, u = splitmix64 finaliser of (seed, k, stream), so
 * each cycle's values depend only on (seed, k), not on the order of evaluation; the cycle start
 * times are their running sums, cached here and extended on demand.
 */
#include <math.h>
#include <stdint.h>
#include <string.h>

#include "model.h"

#define PI 3.14159265358979323846
#define MAX_CYCLES 10000000L /* 80 MB of cache; about 1e7 breaths (a year of breathing) */

typedef struct {
    /* parameters the cache was built for */
    int seed;
    double tau, amp_var, per_var;
    long n;    /* cycles 0..n-1 cached */
    long cap;
    double *start; /* start[k]: start of cycle k in shifted time t' (start[0] = 0), k = 0..n */
    double *scale; /* amplitude factor of cycle k */
    long last;     /* cycle found by the previous lookup */
} Cycles;

/* splitmix64 finaliser (Steele, Lea, Flood 2014): a bijective 64-bit mixer. */
static uint64_t mix64(uint64_t z)
{
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    return z ^ (z >> 31);
}

/* Uniform in [-1, 1) for cycle k, stream 0 (period) or 1 (amplitude). */
static double uniform(int seed, long k, int stream)
{
    uint64_t key = mix64((uint64_t)(uint32_t)seed + 0x9E3779B97F4A7C15ULL);
    uint64_t z = mix64(key + 0x9E3779B97F4A7C15ULL * (2u * (uint64_t)k + (uint64_t)stream + 1u));
    return 2.0 * ((double)(z >> 11) * (1.0 / 9007199254740992.0)) - 1.0;
}

int model_setup(Model *m)
{
    m->user = m->alloc(m->host, 1, sizeof(Cycles));
    if (m->user == NULL) {
        model_log(m, MODEL_LOG_ERROR, "out of memory");
        return -1;
    }
    return 0;
}

static void cycles_clear(Model *m, Cycles *c)
{
    m->release(m->host, c->start);
    m->release(m->host, c->scale);
    memset(c, 0, sizeof *c);
}

void model_teardown(Model *m)
{
    if (m->user != NULL) {
        cycles_clear(m, (Cycles *)m->user);
        m->release(m->host, m->user);
        m->user = NULL;
    }
}

int model_check_real(Model *m, int index, double value)
{
    /* the table's min/max cover the other scalar checks */
    if (index == R_v_tissue_slip && !(value > 0.0)) {
        model_log(m, MODEL_LOG_ERROR, "v_tissue_slip = %g m/s: the friction's smoothing speed must be > 0", value);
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
    const double *n = &m->r[R_surface_normal];
    if (!(sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]) > 1e-12)) {
        model_log(m, MODEL_LOG_ERROR, "surface_normal = (%g, %g, %g) has zero length", n[0], n[1], n[2]);
        return -1;
    }
    return model_check_real(m, R_v_tissue_slip, m->r[R_v_tissue_slip]);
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

static int cycles_grow(Model *m, Cycles *c, long need)
{
    long cap = c->cap ? c->cap : 256;
    double *start, *scale;
    while (cap < need + 1) {
        cap *= 2;
    }
    if (cap > MAX_CYCLES + 1) {
        cap = MAX_CYCLES + 1;
    }
    start = (double *)m->alloc(m->host, (size_t)cap, sizeof(double));
    scale = (double *)m->alloc(m->host, (size_t)cap, sizeof(double));
    if (start == NULL || scale == NULL) {
        m->release(m->host, start);
        m->release(m->host, scale);
        model_log(m, MODEL_LOG_ERROR, "out of memory for %ld breathing cycles", cap);
        return -1;
    }
    if (c->n > 0) {
        memcpy(start, c->start, (size_t)(c->n + 1) * sizeof(double));
        memcpy(scale, c->scale, (size_t)c->n * sizeof(double));
    }
    m->release(m->host, c->start);
    m->release(m->host, c->scale);
    c->start = start;
    c->scale = scale;
    c->cap = cap;
    return 0;
}

/* Cycle containing shifted time tp >= 0: its start, period and amplitude factor. */
static int find_cycle(Model *m, double tp, double *t_k, double *tau_k, double *s_k)
{
    Cycles *c = (Cycles *)m->user;
    const int seed = m->i[I_seed];
    const double tau = m->r[R_period_resp];
    const double av = m->r[R_amp_variation];
    const double pv = m->r[R_period_variation];
    long lo, hi;
    if (c->n == 0 || c->seed != seed || c->tau != tau || c->amp_var != av || c->per_var != pv) {
        cycles_clear(m, c);
        c->seed = seed;
        c->tau = tau;
        c->amp_var = av;
        c->per_var = pv;
        if (cycles_grow(m, c, 1) != 0) {
            return -1;
        }
        c->start[0] = 0.0;
        c->n = 0;
    }
    while (c->start[c->n] <= tp) { /* extend until the cache covers tp */
        const long k = c->n;
        if (k >= MAX_CYCLES) {
            model_log(m, MODEL_LOG_ERROR, "t = %.17g s needs more than %ld breathing cycles", m->time, MAX_CYCLES);
            return -1;
        }
        if (k + 1 >= c->cap && cycles_grow(m, c, k + 1) != 0) {
            return -1;
        }
        c->scale[k] = 1.0 + av * uniform(seed, k, 1);
        c->start[k + 1] = c->start[k] + tau * (1.0 + pv * uniform(seed, k, 0));
        c->n = k + 1;
    }
    /* start[lo] <= tp < start[lo + 1]; try the previous answer first (time mostly moves forward) */
    lo = c->last;
    if (!(lo < c->n && c->start[lo] <= tp && tp < c->start[lo + 1])) {
        lo = 0;
        hi = c->n; /* start[hi] > tp */
        while (hi - lo > 1) {
            const long mid = lo + (hi - lo) / 2;
            if (c->start[mid] <= tp) {
                lo = mid;
            } else {
                hi = mid;
            }
        }
    }
    c->last = lo;
    *t_k = c->start[lo];
    *tau_k = c->start[lo + 1] - c->start[lo];
    *s_k = c->scale[lo];
    return 0;
}

/* Breathing shape w = s_k sin^(2n)(pi (t' - t_k)/tau_k) in [0, s_k] and its time derivative, with
 * t' = t - (phi - pi/2) tau/pi: Lujan's cos^(2n)(pi t/tau - phi) with cycles from end-exhale (w = 0)
 * to end-exhale, so that w and dw/dt are continuous when cycles differ. */
static int breath(Model *m, double t, double *w, double *wdot)
{
    const double tau = m->r[R_period_resp];
    const int n = m->i[I_n_resp];
    const double tp = t - (m->r[R_phase_resp] - 0.5 * PI) * tau / PI;
    double t_k, tau_k, s_k, theta, sn, cs, s_pow;
    int j;
    if ((m->r[R_amp_variation] == 0.0 && m->r[R_period_variation] == 0.0) || tp < 0.0) {
        /* nominal cycles (and before the first cycle, documented) */
        t_k = floor(tp / tau) * tau;
        tau_k = tau;
        s_k = 1.0;
    } else if (find_cycle(m, tp, &t_k, &tau_k, &s_k) != 0) {
        return -1;
    }
    theta = PI * (tp - t_k) / tau_k;
    sn = sin(theta);
    cs = cos(theta);
    s_pow = 1.0; /* sin^(2n-1) */
    for (j = 0; j < 2 * n - 1; ++j) {
        s_pow *= sn;
    }
    *w = s_k * s_pow * sn;
    *wdot = s_k * 2.0 * n * s_pow * cs * PI / tau_k;
    return 0;
}

/* Adds the tangential friction -mu F_n tanh(|v_t|/v_s) v_t/|v_t| to f, v_t the tip's velocity relative to
 * the tissue, tangent to the surface. tanh(x)/x -> 1 at x = 0: the force goes smoothly through zero. */
static void tissue_friction(const double *r, const double normal[3], double f_n, double f[3])
{
    const double v_s = r[R_v_tissue_slip];
    double v_rel[3], v_n = 0.0, speed = 0.0, x, ratio;
    int k;
    for (k = 0; k < 3; ++k) {
        v_rel[k] = r[R_v_tip + k] - r[R_v_tissue + k];
        v_n += normal[k] * v_rel[k];
    }
    for (k = 0; k < 3; ++k) {
        v_rel[k] -= v_n * normal[k]; /* now the tangential part v_t */
        speed += v_rel[k] * v_rel[k];
    }
    speed = sqrt(speed);
    x = speed / v_s;
    ratio = x > 1e-8 ? tanh(x) / x : 1.0; /* tanh(x)/x = 1 - x^2/3 + ...: exact to rounding below 1e-8 */
    for (k = 0; k < 3; ++k) {
        f[k] -= r[R_mu_tissue] * f_n * ratio * v_rel[k] / v_s;
    }
}

int model_outputs(Model *m)
{
    const double t = m->time;
    double *r = m->r;
    const double *nn = &r[R_surface_normal];
    const double nlen = sqrt(nn[0] * nn[0] + nn[1] * nn[1] + nn[2] * nn[2]);
    double normal[3], delta = 0.0, ddelta = 0.0, force;
    int k;
    for (k = 0; k < 3; ++k) {
        r[R_d_tissue + k] = r[R_v_tissue + k] = 0.0;
        r[R_d_trocar + k] = r[R_v_trocar + k] = 0.0;
        r[R_d_paper + k] = r[R_v_paper + k] = 0.0;
    }
    if (m->i[I_mode] == 0) {
        double w, wdot;
        if (breath(m, t, &w, &wdot) != 0) {
            return -1;
        }
        for (k = 0; k < 3; ++k) {
            r[R_d_tissue + k] = r[R_b_resp + k] * w;
            r[R_v_tissue + k] = r[R_b_resp + k] * wdot;
            r[R_d_trocar + k] = r[R_b_trocar + k] * w;
            r[R_v_trocar + k] = r[R_b_trocar + k] * wdot;
        }
        if (m->b[B_cardiac_on]) {
            const double om = 2.0 * PI * r[R_f_cardiac];
            for (k = 0; k < 3; ++k) {
                r[R_d_tissue + k] += r[R_b_cardiac + k] * sin(om * t);
                r[R_v_tissue + k] += r[R_b_cardiac + k] * om * cos(om * t);
            }
        }
    } else {
        const double om = 2.0 * PI * r[R_paper_frequency];
        for (k = 0; k < 3; ++k) {
            r[R_d_paper + k] = r[R_paper_amplitude + k] * sin(om * t);
            r[R_v_paper + k] = r[R_paper_amplitude + k] * om * cos(om * t);
        }
    }
    if (!(nlen > 1e-12)) {
        model_log(m, MODEL_LOG_ERROR, "surface_normal has zero length");
        return -1;
    }
    for (k = 0; k < 3; ++k) {
        normal[k] = nn[k] / nlen;
        delta += normal[k] * (r[R_surface_point + k] + r[R_d_tissue + k] - r[R_p_tip + k]);
        ddelta += normal[k] * (r[R_v_tissue + k] - r[R_v_tip + k]);
    }
    force = 0.0;
    if (delta > 0.0) {
        force = r[R_k_tissue] * delta + r[R_c_tissue] * ddelta;
        if (force < 0.0) {
            force = 0.0; /* a tissue pushes, it never pulls */
        }
    }
    for (k = 0; k < 3; ++k) {
        r[R_f_contact + k] = force * normal[k];
    }
    if (force > 0.0 && r[R_mu_tissue] > 0.0) {
        tissue_friction(r, normal, force, &r[R_f_contact]);
    }
    r[R_penetration] = delta;
    return 0;
}
