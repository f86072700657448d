/*
 * scmil_model.h -- the contract between the shared FMI layer (scmil_layer.c with the
 * FMI 2.0 / 3.0 API files scmil_fmi2.c, scmil_fmi3.c) and one model
 * (models/<name>/model.c, or the controller's model.c).
 *
 * Every model is a flat array of double values indexed by value reference
 * (Integer variables are stored as doubles too and cast at the FMI boundary).
 * The build generates "variables.h" from the model's variables.toml: it
 * defines VR_<name> for every variable, SCMIL_N_VARIABLES, SCMIL_MODEL_NAME,
 * and the table SCMIL_VARIABLES[] below (start, min, max, causality, type).
 *
 * The layer owns everything FMI: instantiate/free/reset, get/set with range and
 * NaN checks (a non-finite or out-of-range value is refused with fmi2Error and a
 * logged message naming the variable), state handling, and checking after every
 * step that all outputs are finite. A model only does physics/control.
 */
#ifndef SCMIL_MODEL_H
#define SCMIL_MODEL_H

#include <stddef.h>

typedef enum { SCMIL_REAL = 0, SCMIL_INTEGER = 1 } ScmilType;
typedef enum {
    SCMIL_PARAMETER = 0, /* fixed: settable before exitInitializationMode only */
    SCMIL_TUNABLE = 1,   /* tunable parameter: settable at any time */
    SCMIL_INPUT = 2,
    SCMIL_OUTPUT = 3,
    SCMIL_LOCAL = 4
} ScmilCausality;

typedef struct {
    const char *name;
    ScmilType type;
    ScmilCausality causality;
    double start;
    double min; /* -INFINITY / INFINITY when unbounded */
    double max;
} ScmilVariable;

/* Handed to every model call. */
typedef struct ScmilContext {
    double *v;        /* all variables, indexed by VR_<name> */
    void *state;      /* model-private memory of scmil_model_state_size bytes, zeroed on instantiate/reset */
    void *layer;      /* private to the FMI layer */
} ScmilContext;

/* Provided by the layer: log through the importer's fmi2CallbackLogger. */
void scmil_log_error(ScmilContext *ctx, const char *fmt, ...);
void scmil_log_info(ScmilContext *ctx, const char *fmt, ...);

/* ---- Provided by each model ---- */

/* Size of the model-private state struct (sizeof(YourState)). */
extern const size_t scmil_model_state_size;

/* Called at fmi2ExitInitializationMode, after parameters and start values are
 * set: derive internal states from parameters and compute outputs at t0.
 * Return 0 on success; otherwise log with scmil_log_error and return non-zero. */
int scmil_model_initialize(ScmilContext *ctx, double t0);

/* Recompute the outputs from the current states and inputs without advancing
 * time (direct feedthrough). Called by the layer after inputs changed, lazily
 * before the next get. Return 0 on success. */
int scmil_model_update_outputs(ScmilContext *ctx);

/* Advance the model from t to t + h with the inputs held constant, integrating
 * with the model's own fixed internal step, then update the outputs.
 * Return 0 on success; non-zero (after logging why) makes fmi2DoStep return fmi2Error. */
int scmil_model_do_step(ScmilContext *ctx, double t, double h);

/* ---- Optional: Model Exchange ----
 *
 * A model whose variables.toml declares derivatives (`derivative = "<state>"` on a local
 * variable) has SCMIL_N_STATES > 0 in variables.h and can also be built as a Model Exchange
 * FMU (FMI 2.0 and 3.0). It then provides the three functions below; the state vector is
 * ordered as the derivatives are declared in variables.toml. Co-simulation builds never call
 * them (the model integrates itself in scmil_model_do_step). Return 0 on success. */

/* Copy the continuous states out of / into the model (after set, outputs are recomputed
 * lazily through scmil_model_update_outputs). */
int scmil_model_get_states(ScmilContext *ctx, double *x);
int scmil_model_set_states(ScmilContext *ctx, const double *x);

/* Time derivatives of the states at time t with the current inputs. */
int scmil_model_derivatives(ScmilContext *ctx, double t, double *dx);

/* ---- Optional: events (Model Exchange only) ----
 *
 * A model with `[model] event_indicators = N` (N > 0) or `time_events = true` in
 * variables.toml (SCMIL_N_EVENT_INDICATORS, SCMIL_HAS_EVENTS in variables.h) provides these.
 * The layer calls scmil_model_event_update in Event Mode: at the end of initialization, after
 * a state event (an indicator changed sign), at a time event (t reached next_time) and when
 * the importer enters Event Mode for any other reason. */
typedef struct {
    int states_changed;    /* set to 1 when the update changed continuous states (e.g. a bounce) */
    int terminate;         /* set to 1 to ask the importer to end the simulation */
    int next_time_defined; /* set to 1 with next_time = the next time event (> t) */
    double next_time;
} ScmilEvent;

int scmil_model_event_indicators(ScmilContext *ctx, double t, double *z);
int scmil_model_event_update(ScmilContext *ctx, double t, ScmilEvent *ev);

#endif /* SCMIL_MODEL_H */
