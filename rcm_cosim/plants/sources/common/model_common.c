/* Version-neutral services shared by every plant and wrapper: logging, start values, state copies,
 * output refresh with finiteness checks, and the fixed-step RK4 integrator. */
#include "model.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

#define MODEL_MESSAGE_SIZE 1024

void model_log(Model *m, int level, const char *fmt, ...)
{
    char text[MODEL_MESSAGE_SIZE];
    char line[MODEL_MESSAGE_SIZE + 64];
    char *p;
    va_list args;
    if (m == NULL || m->log == NULL) {
        return;
    }
    va_start(args, fmt);
    vsnprintf(text, sizeof text, fmt, args);
    va_end(args);
    if (m->call != NULL) {
        snprintf(line, sizeof line, "%s: %s", m->call, text);
    } else {
        snprintf(line, sizeof line, "%s", text);
    }
    /* Hosts differ on whether they treat the message as a printf format: keep it free of '%'. */
    for (p = line; *p != '\0'; ++p) {
        if (*p == '%') {
            *p = '#';
        }
    }
    m->log(m->host, level, line);
}

char model_kind(Storage storage)
{
    switch (storage) {
    case V_REAL:
    case V_FLOAT32: return 'f';
    case V_UINT8:
    case V_UINT16:
    case V_UINT32:
    case V_UINT64: return 'u';
    default: return 'i';
    }
}

ModelValue model_load(const Model *m, Storage storage, int index)
{
    ModelValue x;
    x.u = 0;
    switch (storage) {
    case V_REAL: x.f = m->r[index]; break;
    case V_FLOAT32: x.f = (double)m->f32[index]; break;
    case V_INTEGER: x.i = m->i[index]; break;
    case V_BOOLEAN: x.i = m->b[index] ? 1 : 0; break;
    case V_INT8: x.i = m->i8[index]; break;
    case V_INT16: x.i = m->i16[index]; break;
    case V_INT64: x.i = m->i64[index]; break;
    case V_ENUM: x.i = m->e[index]; break;
    case V_UINT8: x.u = m->u8[index]; break;
    case V_UINT16: x.u = m->u16[index]; break;
    case V_UINT32: x.u = m->u32[index]; break;
    case V_UINT64: x.u = m->u64[index]; break;
    case V_NONE: break;
    }
    return x;
}

void model_store(Model *m, Storage storage, int index, ModelValue x)
{
    switch (storage) {
    case V_REAL: m->r[index] = x.f; break;
    case V_FLOAT32: m->f32[index] = (float)x.f; break;
    case V_INTEGER: m->i[index] = (int)x.i; break;
    case V_BOOLEAN: m->b[index] = x.i != 0; break;
    case V_INT8: m->i8[index] = (int8_t)x.i; break;
    case V_INT16: m->i16[index] = (int16_t)x.i; break;
    case V_INT64: m->i64[index] = x.i; break;
    case V_ENUM: m->e[index] = x.i; break;
    case V_UINT8: m->u8[index] = (uint8_t)x.u; break;
    case V_UINT16: m->u16[index] = (uint16_t)x.u; break;
    case V_UINT32: m->u32[index] = (uint32_t)x.u; break;
    case V_UINT64: m->u64[index] = x.u; break;
    case V_NONE: break;
    }
}

double model_as_double(Storage storage, ModelValue x)
{
    switch (model_kind(storage)) {
    case 'f': return x.f;
    case 'u': return (double)x.u;
    default: return (double)x.i;
    }
}

/* A start value (stored as a double, exact: see VarInfo) in the storage's representation. */
static ModelValue from_double(Storage storage, double d)
{
    ModelValue x;
    switch (model_kind(storage)) {
    case 'f': x.f = d; break;
    case 'u': x.u = (uint64_t)d; break;
    default: x.i = (int64_t)d; break;
    }
    return x;
}

void model_reset_values(Model *m)
{
    int st, k;
    m->time = 0.0;
    for (st = 0; st < N_STORAGES; ++st) {
        for (k = 0; k < MODEL_COUNTS[st]; ++k) {
            const VarInfo *v = &MODEL_VARS[st][k];
            model_store(m, (Storage)st, k, from_double((Storage)st, v->has_start ? v->start : 0.0));
        }
    }
}

void model_get_states(const Model *m, double *x)
{
    int k;
    for (k = 0; k < N_STATES; ++k) {
        x[k] = m->r[MODEL_STATE_INDEX[k]];
    }
}

void model_set_states(Model *m, const double *x)
{
    int k;
    for (k = 0; k < N_STATES; ++k) {
        m->r[MODEL_STATE_INDEX[k]] = x[k];
    }
}

#if N_STATES > 0
static int check_finite(Model *m, const double *x, const int *index, int n, const char *what)
{
    int k;
    for (k = 0; k < n; ++k) {
        if (!isfinite(x[k])) {
            model_log(m, MODEL_LOG_ERROR, "%s '%s' is %s at t = %.17g s", what,
                      MODEL_REAL_VARS[index[k]].name, isnan(x[k]) ? "NaN" : "infinite", m->time);
            return -1;
        }
    }
    return 0;
}
#endif

int model_refresh(Model *m)
{
    int k;
#if MODEL_TIME_INDEX >= 0
    m->r[MODEL_TIME_INDEX] = m->time;
#endif
    if (model_outputs(m) != 0) {
        return -1;
    }
#if N_STATES > 0
    {
        double x[N_STATES], dx[N_STATES];
        model_get_states(m, x);
        if (check_finite(m, x, MODEL_STATE_INDEX, N_STATES, "state") != 0) {
            return -1;
        }
        if (model_derivatives(m, m->time, x, dx) != 0) {
            return -1;
        }
        if (check_finite(m, dx, MODEL_DERIVATIVE_INDEX, N_STATES, "derivative") != 0) {
            return -1;
        }
        for (k = 0; k < N_STATES; ++k) {
            m->r[MODEL_DERIVATIVE_INDEX[k]] = dx[k];
        }
    }
#endif
    for (k = 0; k < N_REAL; ++k) {
        if (!isfinite(m->r[k])) {
            model_log(m, MODEL_LOG_ERROR, "variable '%s' is %s at t = %.17g s", MODEL_REAL_VARS[k].name,
                      isnan(m->r[k]) ? "NaN" : "infinite", m->time);
            return -1;
        }
    }
    return 0;
}

int model_check_derivatives(Model *m, double t, const double *dx)
{
    int k;
    for (k = 0; k < N_STATES; ++k) {
        if (!isfinite(dx[k])) {
            model_log(m, MODEL_LOG_ERROR, "'%s' is not finite at t = %.17g s (inputs or state out of range)",
                      MODEL_REAL_VARS[MODEL_DERIVATIVE_INDEX[k]].name, t);
            return -1;
        }
    }
    return 0;
}

#if N_STATES > 0
static int rk4_step(Model *m, double t, double h, double *x)
{
    double k1[N_STATES], k2[N_STATES], k3[N_STATES], k4[N_STATES], y[N_STATES];
    int j;
    if (model_derivatives(m, t, x, k1) != 0) {
        return -1;
    }
    for (j = 0; j < N_STATES; ++j) {
        y[j] = x[j] + 0.5 * h * k1[j];
    }
    if (model_derivatives(m, t + 0.5 * h, y, k2) != 0) {
        return -1;
    }
    for (j = 0; j < N_STATES; ++j) {
        y[j] = x[j] + 0.5 * h * k2[j];
    }
    if (model_derivatives(m, t + 0.5 * h, y, k3) != 0) {
        return -1;
    }
    for (j = 0; j < N_STATES; ++j) {
        y[j] = x[j] + h * k3[j];
    }
    if (model_derivatives(m, t + h, y, k4) != 0) {
        return -1;
    }
    for (j = 0; j < N_STATES; ++j) {
        x[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]);
    }
    return 0;
}
#endif

int model_integrate_rk4(Model *m, double t_end, double h)
{
#if N_STATES > 0
    return model_integrate_fixed(m, t_end, h, rk4_step);
#else
    (void)h;
    m->time = t_end;
    return 0;
#endif
}

int model_integrate_fixed(Model *m, double t_end, double h, ModelStep step)
{
#if N_STATES > 0
    const double t0 = m->time;
    const double span = t_end - t0;
    double x[N_STATES];
    double n_real;
    long n, k;
    if (!(h > 0.0) || !isfinite(h)) {
        model_log(m, MODEL_LOG_ERROR, "internal step %g s must be positive and finite", h);
        return -1;
    }
    if (span <= 0.0) {
        return 0;
    }
    /* Number of sub-steps; the 1e-9 keeps rounding of span/h from adding a vanishing extra step. */
    n_real = ceil(span / h - 1e-9);
    if (n_real < 1.0) {
        n_real = 1.0;
    }
    if (n_real > 1e9) {
        model_log(m, MODEL_LOG_ERROR, "a step of %g s needs %.3g internal steps of %g s: too many", span,
                  n_real, h);
        return -1;
    }
    n = (long)n_real;
    model_get_states(m, x);
    for (k = 0; k < n; ++k) {
        const double ta = t0 + (double)k * h;
        const double tb = (k + 1 == n) ? t_end : t0 + (double)(k + 1) * h;
        m->time = ta; /* so messages name the sub-step's time */
        if (step(m, ta, tb - ta, x) != 0) {
            m->time = t0;
            return -1;
        }
        m->time = tb;
        if (check_finite(m, x, MODEL_STATE_INDEX, N_STATES, "state") != 0) {
            m->time = t0;
            return -1;
        }
    }
    model_set_states(m, x);
#else
    (void)h;
    (void)step;
#endif
    m->time = t_end;
    return 0;
}
