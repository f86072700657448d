/*
 * scmil_layer.h -- the FMI-version-independent core shared by scmil_fmi2.c and scmil_fmi3.c.
 *
 * The core owns the instance, its state machine, get/set with type, causality, NaN and range
 * checks, lazy output updates (direct feedthrough), the finite-output check after every step,
 * the co-simulation step and the Model Exchange calls (states, derivatives, event indicators,
 * event updates). The API files only translate the FMI 2.0 / 3.0 signatures and logger. Status
 * codes are FMI's (OK 0, Warning 1, Discard 2, Error 3, Fatal 4: equal in FMI 2.0 and 3.0).
 *
 * Compiled once per FMU together with the model and its generated variables.h. The build
 * defines SCMIL_FMU_CS and/or SCMIL_FMU_ME for the interfaces the FMU provides.
 */
#ifndef SCMIL_LAYER_H
#define SCMIL_LAYER_H

#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>

#include "scmil_model.h"
#include "variables.h"

#if !defined(SCMIL_FMU_CS) && !defined(SCMIL_FMU_ME)
#define SCMIL_FMU_CS 1 /* the FMI 2.0 co-simulation build of old */
#endif
#if defined(SCMIL_FMU_ME) && SCMIL_N_STATES == 0
#error "Model Exchange needs continuous states: declare derivatives in variables.toml"
#endif

enum { SL_OK = 0, SL_WARNING = 1, SL_DISCARD = 2, SL_ERROR = 3, SL_FATAL = 4 };

typedef enum {
    ST_INSTANTIATED = 1 << 0,
    ST_INIT = 1 << 1,
    ST_STEP_COMPLETE = 1 << 2, /* FMI 2.0 stepComplete / FMI 3.0 Step Mode */
    ST_TERMINATED = 1 << 3,
    ST_ERROR = 1 << 4,
    ST_FATAL = 1 << 5,
    ST_EVENT = 1 << 6, /* Model Exchange: Event Mode */
    ST_CONT = 1 << 7   /* Model Exchange: Continuous-Time Mode */
} LayerState;

#define ALL_STATES                                                                            \
    (ST_INSTANTIATED | ST_INIT | ST_STEP_COMPLETE | ST_TERMINATED | ST_ERROR | ST_FATAL |     \
     ST_EVENT | ST_CONT)

typedef enum {
    CAT_EVENTS = 0,
    CAT_WARNING,
    CAT_DISCARD,
    CAT_ERROR,
    CAT_FATAL,
    CAT_PENDING,
    CAT_ALL,
    N_CATEGORIES
} LogCategory;

/* Same names and order as fmus.modeldesc.LOG_CATEGORIES. */
extern const char *const SCMIL_CATEGORY_NAMES[N_CATEGORIES];

struct Instance;
/* Hand one formatted message to the importer (the API file knows the logger's signature). */
typedef void (*ScmilEmit)(struct Instance *inst, int status, const char *category, const char *msg);

typedef struct Instance {
    ScmilContext ctx;
    double v[SCMIL_N_VARIABLES];
    ScmilEmit emit;
    void *logger; /* the importer's logger function, called by emit */
    void *env;
    char *name;
    int logging_on;
    int category_on[N_CATEGORIES];
    LayerState state;
    int model_exchange; /* instantiated as Model Exchange (else co-simulation) */
    double time;
    double start_time;
    double stop_time;
    int stop_time_defined;
    int outputs_dirty; /* inputs, states or time changed since the outputs were computed */
    int next_event_defined;
    double next_event_time;
    int terminate_requested;
    int time_vr; /* value reference SCMIL_N_VARIABLES reads the time (FMI 3.0 'time') */
} Instance;

/* logging */
void layer_vlog(Instance *inst, int status, LogCategory cat, const char *fmt, va_list ap);
void layer_error(Instance *inst, const char *fmt, ...);
void layer_event(Instance *inst, const char *fmt, ...);

/* life cycle */
Instance *layer_new(const char *name, int model_exchange, ScmilEmit emit, void *logger, void *env,
                    int logging_on);
void layer_free(Instance *inst);
int layer_allowed(Instance *inst, const char *fn, int states);
int layer_fail(Instance *inst);
int layer_unsupported(Instance *inst, const char *fn, const char *what);
int layer_set_debug_logging(Instance *inst, const char *fn, int on, size_t n, const char *const cats[]);
int layer_setup(Instance *inst, const char *fn, double start, int stop_defined, double stop);
int layer_enter_init(Instance *inst, const char *fn);
int layer_exit_init(Instance *inst, const char *fn, int to_event_mode);
int layer_terminate(Instance *inst, const char *fn);
int layer_reset(Instance *inst, const char *fn);

/* values: exactly one of rv / iv is non-NULL */
int layer_set(Instance *inst, const char *fn, const uint32_t vr[], size_t nvr, ScmilType type,
              const double *rv, const int32_t *iv);
int layer_get(Instance *inst, const char *fn, const uint32_t vr[], size_t nvr, ScmilType type,
              double *rv, int32_t *iv);
int layer_no_variables_of_type(Instance *inst, const char *fn, size_t nvr);

/* co-simulation */
int layer_do_step(Instance *inst, const char *fn, double t, double h);

/* Model Exchange */
int layer_enter_event_mode(Instance *inst, const char *fn);
int layer_enter_continuous_time_mode(Instance *inst, const char *fn);
int layer_update_discrete_states(Instance *inst, const char *fn, int *states_changed,
                                 int *terminate, int *next_defined, double *next_time);
int layer_completed_integrator_step(Instance *inst, const char *fn, int *enter_event_mode,
                                    int *terminate);
int layer_set_time(Instance *inst, const char *fn, double t);
int layer_set_states(Instance *inst, const char *fn, const double x[], size_t n);
int layer_get_states(Instance *inst, const char *fn, double x[], size_t n);
int layer_get_derivatives(Instance *inst, const char *fn, double dx[], size_t n);
int layer_get_event_indicators(Instance *inst, const char *fn, double z[], size_t n);
int layer_get_nominals(Instance *inst, const char *fn, double x[], size_t n);

#endif /* SCMIL_LAYER_H */
