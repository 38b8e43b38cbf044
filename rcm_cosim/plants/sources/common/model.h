/* The interface between a plant's equations and the FMI wrappers.
 *
 * A plant supplies, in its own folder:
 *   - variables.json   its variables (one source for the generated model_vars.h/.c and for
 *                      model descriptions; see rcm_cosim/plants/spec.py),
 *   - description.json name, description text, default experiment, assumptions,
 *   - model.c          the functions declared at the end of this file.
 * The shared instance layer (instance.h/.c, used by the FMI 2.0 and 3.0 adapters fmi2.c and
 * fmi3.c) owns the instance state machine, the get/set checks, logging and the co-simulation step
 * (with the integrator below). The model code never sees an FMI type.
 *
 * Storage: every variable lives in one flat array per type, indexed by its storage index (r[] for
 * Real = Float64, i[] for Integer = Int32, b[] for Boolean; f32[], i8[], u8[], i16[], u16[], u32[],
 * i64[], u64[] and e[] for the types only FMI 3.0 has a call of their own: Float32, Int8, UInt8,
 * Int16, UInt16, UInt32, Int64, UInt64 and Enumeration). The generated model_vars.h names the first
 * index of each variable (R_q for q[1]; q[k] is r[R_q + k - 1]; F32_x, I8_x, U8_x, I16_x, U16_x,
 * U32_x, I64_x, U64_x, E_x for the others). Continuous states are Real variables too (their indices
 * are listed in MODEL_STATE_INDEX); the integrator works on copies.
 *
 * Events (optional, MODEL_EVENT_UPDATE set from description.json "event_update": true): the plant
 * then implements model_event_update, the discrete update at an event. It may change discrete
 * variables and continuous states, request the next time event and ask to terminate. Model
 * Exchange calls it in fmiXNewDiscreteStates / fmi3UpdateDiscreteStates; Co-Simulation calls it
 * once after initialisation and at every requested time event inside a step (the step is split
 * there), and a termination request ends the step at that time.
 */
#ifndef RCM_MODEL_H
#define RCM_MODEL_H

#include <stddef.h>
#include <stdint.h>

#include "model_vars.h"

#ifndef MODEL_EVENT_UPDATE
#define MODEL_EVENT_UPDATE 0
#endif

typedef enum {
    CAUS_PARAMETER,
    CAUS_CALCULATED_PARAMETER,
    CAUS_INPUT,
    CAUS_OUTPUT,
    CAUS_LOCAL,
    CAUS_INDEPENDENT
} Causality;

typedef enum { VAR_CONSTANT, VAR_FIXED, VAR_TUNABLE, VAR_DISCRETE, VAR_CONTINUOUS } Variability;

/* Storage array of a variable; V_NONE for FMI types this FMU has no variables of. */
typedef enum {
    V_REAL,    /* r[]   double    FMI 2.0 Real, FMI 3.0 Float64 */
    V_INTEGER, /* i[]   int       FMI 2.0 Integer, FMI 3.0 Int32 */
    V_BOOLEAN, /* b[]   int 0/1   Boolean */
    V_FLOAT32, /* f32[] float     FMI 3.0 only */
    V_INT8,    /* i8[]  int8_t    FMI 3.0 only */
    V_UINT8,   /* u8[]  uint8_t   FMI 3.0 only */
    V_INT16,   /* i16[] int16_t   FMI 3.0 only */
    V_UINT16,  /* u16[] uint16_t  FMI 3.0 only */
    V_UINT32,  /* u32[] uint32_t  FMI 3.0 only */
    V_INT64,   /* i64[] int64_t   FMI 3.0 only */
    V_UINT64,  /* u64[] uint64_t  FMI 3.0 only */
    V_ENUM,    /* e[]   int64_t   FMI 3.0 Enumeration (through the Int64 calls) */
    V_NONE
} Storage;

#define N_STORAGES V_NONE

/* One scalar variable (generated table). Starts and bounds are stored as doubles: the build
 * refuses 64-bit integer starts and bounds beyond 2^53, so they are exact, and so is a comparison
 * of any 64-bit value with them. */
typedef struct {
    const char *name;
    Causality causality;
    Variability variability;
    int has_start;
    double start;
    int has_min;
    double min;
    int has_max;
    double max;
} VarInfo;

extern const VarInfo MODEL_REAL_VARS[N_REAL_ALLOC];
extern const VarInfo MODEL_INTEGER_VARS[N_INTEGER_ALLOC];
extern const VarInfo MODEL_BOOLEAN_VARS[N_BOOLEAN_ALLOC];
extern const VarInfo *const MODEL_VARS[N_STORAGES]; /* the table of each storage */
extern const int MODEL_COUNTS[N_STORAGES];          /* number of variables of each storage */
extern const int MODEL_STATE_INDEX[N_STATES_ALLOC];      /* Real index of each continuous state */
extern const int MODEL_DERIVATIVE_INDEX[N_STATES_ALLOC]; /* Real index of its derivative */

enum { MODEL_LOG_INFO = 0, MODEL_LOG_WARNING = 1, MODEL_LOG_ERROR = 2 };

typedef struct Model {
    double time;                 /* s */
    double r[N_REAL_ALLOC];
    int i[N_INTEGER_ALLOC];
    int b[N_BOOLEAN_ALLOC];      /* 0 or 1 */
    float f32[N_FLOAT32_ALLOC];
    int8_t i8[N_INT8_ALLOC];
    uint8_t u8[N_UINT8_ALLOC];
    int16_t i16[N_INT16_ALLOC];
    uint16_t u16[N_UINT16_ALLOC];
    uint32_t u32[N_UINT32_ALLOC];
    int64_t i64[N_INT64_ALLOC];
    uint64_t u64[N_UINT64_ALLOC];
    int64_t e[N_ENUM_ALLOC];     /* Enumeration values */
    int update_discrete;         /* nonzero when discrete outputs may change (init, CS step, event) */
    void *user;                  /* the plant's private data (model_setup allocates it) */
    const char *call;            /* name of the API call in progress, prefixed to messages */
    /* host services, filled in by the wrapper */
    void *host;
    void (*log)(void *host, int level, const char *message);
    void *(*alloc)(void *host, size_t count, size_t size); /* zero-initialised, NULL on failure */
    void (*release)(void *host, void *p);
} Model;

/* ---- services of the common code (model_common.c) for plants and wrappers ---- */

/* Formats a message, prefixes the current call name and passes it to the host's logger. */
void model_log(Model *m, int level, const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 3, 4)))
#endif
    ;

/* A value of any storage: f for Real and Float32, i for the signed integers, Boolean (0/1) and
 * Enumeration, u for the unsigned integers (see model_kind). */
typedef union {
    double f;
    int64_t i;
    uint64_t u;
} ModelValue;

/* 'f', 'i' or 'u': which member of ModelValue a storage uses. */
char model_kind(Storage storage);

/* Variable `index` of `storage`, and its assignment (converted to the storage's C type). */
ModelValue model_load(const Model *m, Storage storage, int index);
void model_store(Model *m, Storage storage, int index, ModelValue x);

/* A value of `storage` as a double, for messages and comparisons with VarInfo bounds. */
double model_as_double(Storage storage, ModelValue x);

/* Sets every variable to its start value (zero when it has none), time to 0. */
void model_reset_values(Model *m);

/* Copies the continuous states out of / into r[]. */
void model_get_states(const Model *m, double *x);
void model_set_states(Model *m, const double *x);

/* Recomputes the outputs (model_outputs) and the derivative variables at the current time and
 * states, and checks that every output, state and derivative is finite. 0 on success. */
int model_refresh(Model *m);

/* 0 if every derivative dx[N_STATES] is finite; else logs "'der(...)' is not finite at t = ..." naming the
 * first one that is not, and returns -1 (for model_derivatives). */
int model_check_derivatives(Model *m, double t, const double *dx);

/* Fixed-step classical Runge-Kutta from m->time to t_end with step h; the last step is shortened so
 * the end point is met exactly; sub-step k starts at t0 + k h. Checks the states stay finite. */
int model_integrate_rk4(Model *m, double t_end, double h);

/* One fixed step of a one-step method: x (N_STATES) from t to t + h in place. 0 on success. */
typedef int (*ModelStep)(Model *m, double t, double h, double *x);

/* As model_integrate_rk4 with the one-step method `step` (for a plant's own cs_step "model"). */
int model_integrate_fixed(Model *m, double t_end, double h, ModelStep step);

/* ---- functions each plant implements (model.c) ---- */

/* Called once after the instance is created; may allocate m->user with m->alloc. 0 on success. */
int model_setup(Model *m);

/* Frees what model_setup allocated. */
void model_teardown(Model *m);

/* Plant-specific validity of a value about to be set (the wrapper has already checked the type,
 * value reference, causality, finiteness and min/max). Logs an error naming the variable and
 * returns nonzero when the value is invalid. */
int model_check_real(Model *m, int index, double value);
int model_check_integer(Model *m, int index, int value);

/* Checks the parameters as a whole and sets the initial states from them. 0 on success. */
int model_initialise(Model *m);

/* dx = f(t, x) using the parameters and inputs in m. 0 on success. */
int model_derivatives(Model *m, double t, const double *x, double *dx);

/* Computes the outputs in r[] (and in i[]/b[] when m->update_discrete) from m->time, the states
 * in r[] and the inputs. 0 on success. */
int model_outputs(Model *m);

/* Event indicators z[N_EVENT_INDICATORS] at the current time and states. 0 on success. */
int model_event_indicators(Model *m, double *z);

/* What an event update reports (model_event_update fills it; everything starts at 0). */
typedef struct {
    int update_again;      /* discrete variables need another update at the same time */
    int terminate;         /* the model asks to end the simulation now */
    int values_changed;    /* continuous states were changed */
    int next_time_defined; /* a time event is due at next_time */
    double next_time;      /* s */
} ModelEvent;

#if MODEL_EVENT_UPDATE
/* Discrete update at an event at m->time with the current states and inputs. 0 on success. */
int model_event_update(Model *m, ModelEvent *event);
#endif

#if MODEL_CS_STEP_CUSTOM
/* Optional own co-simulation step from m->time to t_end (selected in description.json). The
 * instance has already split the step at the requested time events; the model locates its own
 * state events inside the step and runs its event update there. Returns 0 on success, 1 when the
 * model asks to terminate (m->time is then the time it stopped at, <= t_end), -1 on failure. */
int model_do_step(Model *m, double t_end);
#endif

#endif
