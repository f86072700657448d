/*
 * scmil_layer.c -- the FMI-version-independent core of every scmil FMU (see scmil_layer.h).
 *
 * It keeps no global mutable state, so any number of instances can live in one process.
 * Messages name the FMI function the importer called (passed in as `fn`).
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "scmil_layer.h"

const char *const SCMIL_CATEGORY_NAMES[N_CATEGORIES] = {
    "logEvents", "logStatusWarning", "logStatusDiscard", "logStatusError",
    "logStatusFatal", "logStatusPending", "logAll"};

/* ------------------------------------------------------------------ logging */

void layer_vlog(Instance *inst, int status, LogCategory cat, const char *fmt, va_list ap) {
    char buf[1024];
    if (!inst || !inst->emit) return;
    /* Errors always reach the importer; everything else only when enabled. */
    if (status < SL_ERROR && !(inst->logging_on && (inst->category_on[cat] || inst->category_on[CAT_ALL])))
        return;
    vsnprintf(buf, sizeof buf, fmt, ap);
    inst->emit(inst, status, SCMIL_CATEGORY_NAMES[cat], buf);
}

void layer_error(Instance *inst, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    layer_vlog(inst, SL_ERROR, CAT_ERROR, fmt, ap);
    va_end(ap);
}

void layer_event(Instance *inst, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    layer_vlog(inst, SL_OK, CAT_EVENTS, fmt, ap);
    va_end(ap);
}

void scmil_log_error(ScmilContext *ctx, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    layer_vlog(ctx ? (Instance *)ctx->layer : NULL, SL_ERROR, CAT_ERROR, fmt, ap);
    va_end(ap);
}

void scmil_log_info(ScmilContext *ctx, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    layer_vlog(ctx ? (Instance *)ctx->layer : NULL, SL_OK, CAT_EVENTS, fmt, ap);
    va_end(ap);
}

/* ------------------------------------------------------------------ helpers */

static const char *state_name(LayerState s) {
    switch (s) {
    case ST_INSTANTIATED: return "instantiated";
    case ST_INIT: return "initializationMode";
    case ST_STEP_COMPLETE: return "stepComplete";
    case ST_TERMINATED: return "terminated";
    case ST_ERROR: return "error";
    case ST_FATAL: return "fatal";
    case ST_EVENT: return "eventMode";
    case ST_CONT: return "continuousTimeMode";
    }
    return "?";
}

static const char *causality_name(ScmilCausality c) {
    switch (c) {
    case SCMIL_PARAMETER: return "fixed parameter";
    case SCMIL_TUNABLE: return "tunable parameter";
    case SCMIL_INPUT: return "input";
    case SCMIL_OUTPUT: return "output";
    case SCMIL_LOCAL: return "local";
    }
    return "?";
}

/* Check that fn may be called in the current state; log and fail otherwise. */
int layer_allowed(Instance *inst, const char *fn, int states) {
    if (!inst) return 0;
    if (inst->state & states) return 1;
    layer_error(inst, "%s: not allowed in state %s", fn, state_name(inst->state));
    if (inst->state != ST_FATAL) inst->state = ST_ERROR;
    return 0;
}

int layer_fail(Instance *inst) {
    if (inst && inst->state != ST_FATAL) inst->state = ST_ERROR;
    return SL_ERROR;
}

int layer_unsupported(Instance *inst, const char *fn, const char *what) {
    layer_error(inst, "%s: %s is not supported by %s", fn, what, SCMIL_MODEL_NAME);
    return SL_ERROR;
}

static void load_start_values(Instance *inst) {
    for (size_t i = 0; i < SCMIL_N_VARIABLES; i++) inst->v[i] = SCMIL_VARIABLES[i].start;
    if (scmil_model_state_size) memset(inst->ctx.state, 0, scmil_model_state_size);
    inst->time = 0.0;
    inst->start_time = 0.0;
    inst->stop_time = 0.0;
    inst->stop_time_defined = 0;
    inst->outputs_dirty = 1;
    inst->next_event_defined = 0;
    inst->next_event_time = 0.0;
    inst->terminate_requested = 0;
}

/* Outputs must be finite after initialization and every step. */
static int check_outputs(Instance *inst, const char *fn) {
    for (size_t i = 0; i < SCMIL_N_VARIABLES; i++) {
        if (SCMIL_VARIABLES[i].causality == SCMIL_OUTPUT && !isfinite(inst->v[i])) {
            layer_error(inst, "%s: output %s is not finite (%g) at t = %.9g", fn,
                        SCMIL_VARIABLES[i].name, inst->v[i], inst->time);
            return 0;
        }
    }
    return 1;
}

/* Bring outputs up to date with the current inputs (lazy direct feedthrough). */
static int refresh_outputs(Instance *inst, const char *fn) {
    if (!inst->outputs_dirty) return 1;
    if (inst->state == ST_INIT) {
        if (scmil_model_initialize(&inst->ctx, inst->start_time) != 0) {
            layer_error(inst, "%s: model initialization failed", fn);
            return 0;
        }
    } else if (inst->state & (ST_STEP_COMPLETE | ST_EVENT | ST_CONT)) {
        if (scmil_model_update_outputs(&inst->ctx) != 0) {
            layer_error(inst, "%s: model output update failed", fn);
            return 0;
        }
    } else {
        return 1; /* terminated/error: report the last values */
    }
    inst->outputs_dirty = 0;
    return check_outputs(inst, fn);
}

/* Validate one set: value reference, type, causality vs. state, finiteness, range. */
static int check_set(Instance *inst, const char *fn, uint32_t vr, ScmilType type, double value) {
    if (vr >= SCMIL_N_VARIABLES) {
        layer_error(inst, "%s: unknown value reference %u (model has %d variables)", fn, (unsigned)vr,
                    SCMIL_N_VARIABLES);
        return 0;
    }
    const ScmilVariable *var = &SCMIL_VARIABLES[vr];
    if (var->type != type) {
        layer_error(inst, "%s: variable %s (vr %u) is not of this type", fn, var->name, (unsigned)vr);
        return 0;
    }
    int ok_states;
    switch (var->causality) {
    case SCMIL_PARAMETER: ok_states = ST_INSTANTIATED | ST_INIT; break;
    case SCMIL_TUNABLE: ok_states = ST_INSTANTIATED | ST_INIT | ST_STEP_COMPLETE | ST_EVENT; break;
    case SCMIL_INPUT: ok_states = ST_INSTANTIATED | ST_INIT | ST_STEP_COMPLETE | ST_EVENT | ST_CONT; break;
    default: ok_states = 0; break;
    }
    if (!(inst->state & ok_states)) {
        layer_error(inst, "%s: %s %s cannot be set in state %s", fn, causality_name(var->causality),
                    var->name, state_name(inst->state));
        return 0;
    }
    if (!isfinite(value)) {
        layer_error(inst, "%s: %s = %g refused: value must be finite (allowed range [%g, %g])", fn,
                    var->name, value, var->min, var->max);
        return 0;
    }
    if (value < var->min || value > var->max) {
        layer_error(inst, "%s: %s = %.17g refused: outside the allowed range [%g, %g]", fn, var->name,
                    value, var->min, var->max);
        return 0;
    }
    return 1;
}

int layer_set(Instance *inst, const char *fn, const uint32_t vr[], size_t nvr, ScmilType type,
              const double *rv, const int32_t *iv) {
    if (!layer_allowed(inst, fn, ST_INSTANTIATED | ST_INIT | ST_STEP_COMPLETE | ST_EVENT | ST_CONT))
        return SL_ERROR;
    if (nvr > 0 && (!vr || (!rv && !iv))) {
        layer_error(inst, "%s: NULL argument", fn);
        return layer_fail(inst);
    }
    /* Check all values first so that a refused call changes nothing. */
    for (size_t i = 0; i < nvr; i++) {
        double value = rv ? rv[i] : (double)iv[i];
        if (!check_set(inst, fn, vr[i], type, value)) return SL_ERROR; /* instance stays usable */
    }
    for (size_t i = 0; i < nvr; i++) inst->v[vr[i]] = rv ? rv[i] : (double)iv[i];
    if (nvr > 0) inst->outputs_dirty = 1;
    return SL_OK;
}

int layer_get(Instance *inst, const char *fn, const uint32_t vr[], size_t nvr, ScmilType type,
              double *rv, int32_t *iv) {
    if (!layer_allowed(inst, fn, ST_INIT | ST_STEP_COMPLETE | ST_TERMINATED | ST_ERROR | ST_EVENT | ST_CONT))
        return SL_ERROR;
    if (nvr == 0) return SL_OK;
    if (!vr || (!rv && !iv)) {
        layer_error(inst, "%s: NULL argument", fn);
        return layer_fail(inst);
    }
    if (!refresh_outputs(inst, fn)) return layer_fail(inst);
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] == SCMIL_N_VARIABLES && inst->time_vr && rv) {
            rv[i] = inst->time; /* FMI 3.0's independent variable */
            continue;
        }
        if (vr[i] >= SCMIL_N_VARIABLES) {
            layer_error(inst, "%s: unknown value reference %u", fn, (unsigned)vr[i]);
            return SL_ERROR;
        }
        if (SCMIL_VARIABLES[vr[i]].type != type) {
            layer_error(inst, "%s: variable %s (vr %u) is not of this type", fn,
                        SCMIL_VARIABLES[vr[i]].name, (unsigned)vr[i]);
            return SL_ERROR;
        }
        if (rv) rv[i] = inst->v[vr[i]];
        else iv[i] = (int32_t)lround(inst->v[vr[i]]);
    }
    return SL_OK;
}

int layer_no_variables_of_type(Instance *inst, const char *fn, size_t nvr) {
    if (!layer_allowed(inst, fn, ALL_STATES & ~ST_FATAL)) return SL_ERROR;
    if (nvr == 0) return SL_OK;
    layer_error(inst, "%s: model %s has no variables of this type", fn, SCMIL_MODEL_NAME);
    return SL_ERROR;
}

/* ------------------------------------------------------------- life cycle */

int layer_set_debug_logging(Instance *inst, const char *fn, int on, size_t n, const char *const cats[]) {
    if (!layer_allowed(inst, fn, ALL_STATES & ~ST_FATAL)) return SL_ERROR;
    if (n > 0 && !cats) {
        layer_error(inst, "%s: categories is NULL but nCategories = %lu", fn, (unsigned long)n);
        return SL_ERROR;
    }
    /* Check every name first so that a refused call changes nothing. */
    int listed[N_CATEGORIES] = {0};
    for (size_t i = 0; i < n; i++) {
        int found = 0;
        for (int k = 0; k < N_CATEGORIES; k++) {
            if (cats[i] && strcmp(cats[i], SCMIL_CATEGORY_NAMES[k]) == 0) {
                listed[k] = 1;
                found = 1;
            }
        }
        if (!found) {
            layer_error(inst, "%s: unknown log category '%s'", fn, cats[i] ? cats[i] : "(null)");
            return SL_ERROR;
        }
    }
    /* FMI 2.0 / 3.0: loggingOn with nCategories = 0 logs everything, with nCategories > 0 ONLY
     * the listed categories (the others are switched off); loggingOn = false switches debug
     * logging off whatever is listed. Errors reach the importer in any case (layer_vlog). */
    inst->logging_on = on ? 1 : 0;
    for (int k = 0; k < N_CATEGORIES; k++)
        inst->category_on[k] = inst->logging_on && (n == 0 || listed[k]);
    return SL_OK;
}

Instance *layer_new(const char *name, int model_exchange, ScmilEmit emit, void *logger, void *env,
                    int logging_on) {
    Instance *inst = (Instance *)calloc(1, sizeof(Instance));
    if (!inst) return NULL;
    inst->name = (char *)malloc(strlen(name) + 1);
    inst->ctx.state = scmil_model_state_size ? calloc(1, scmil_model_state_size) : NULL;
    if (!inst->name || (scmil_model_state_size && !inst->ctx.state)) {
        free(inst->name);
        free(inst->ctx.state);
        free(inst);
        return NULL;
    }
    strcpy(inst->name, name);
    inst->ctx.v = inst->v;
    inst->ctx.layer = inst;
    inst->emit = emit;
    inst->logger = logger;
    inst->env = env;
    inst->model_exchange = model_exchange;
    inst->logging_on = logging_on ? 1 : 0;
    for (int k = 0; k < N_CATEGORIES; k++) inst->category_on[k] = inst->logging_on;
    load_start_values(inst);
    inst->state = ST_INSTANTIATED;
    return inst;
}

void layer_free(Instance *inst) {
    if (!inst) return;
    free(inst->ctx.state);
    free(inst->name);
    free(inst);
}

int layer_setup(Instance *inst, const char *fn, double start, int stop_defined, double stop) {
    if (!layer_allowed(inst, fn, ST_INSTANTIATED)) return SL_ERROR;
    if (!isfinite(start) || (stop_defined && (!isfinite(stop) || stop < start))) {
        layer_error(inst, "%s: invalid start/stop time %g / %g", fn, start, stop);
        return SL_ERROR;
    }
    inst->start_time = start;
    inst->time = start;
    inst->stop_time_defined = stop_defined ? 1 : 0;
    inst->stop_time = stop;
    return SL_OK;
}

int layer_enter_init(Instance *inst, const char *fn) {
    if (!layer_allowed(inst, fn, ST_INSTANTIATED)) return SL_ERROR;
    inst->state = ST_INIT;
    inst->outputs_dirty = 1;
    return SL_OK;
}

int layer_exit_init(Instance *inst, const char *fn, int to_event_mode) {
    if (!layer_allowed(inst, fn, ST_INIT)) return SL_ERROR;
    inst->time = inst->start_time;
    if (scmil_model_initialize(&inst->ctx, inst->start_time) != 0) {
        layer_error(inst, "%s: model initialization failed", fn);
        return layer_fail(inst);
    }
    if (!check_outputs(inst, fn)) return layer_fail(inst);
    inst->outputs_dirty = 0;
    inst->state = to_event_mode ? ST_EVENT : ST_STEP_COMPLETE;
    layer_event(inst, "%s: initialized at t = %g", fn, inst->start_time);
    return SL_OK;
}

int layer_terminate(Instance *inst, const char *fn) {
    if (!layer_allowed(inst, fn, ST_STEP_COMPLETE | ST_ERROR | ST_EVENT | ST_CONT)) return SL_ERROR;
    inst->state = ST_TERMINATED;
    return SL_OK;
}

int layer_reset(Instance *inst, const char *fn) {
    if (!layer_allowed(inst, fn, ALL_STATES & ~ST_FATAL)) return SL_ERROR;
    load_start_values(inst);
    inst->state = ST_INSTANTIATED;
    layer_event(inst, "%s: start values restored", fn);
    return SL_OK;
}

/* --------------------------------------------------------- co-simulation */

int layer_do_step(Instance *inst, const char *fn, double t, double h) {
#ifdef SCMIL_FMU_CS
    if (!layer_allowed(inst, fn, ST_STEP_COMPLETE)) return SL_ERROR;
    if (!(h > 0.0) || !isfinite(h)) {
        layer_error(inst, "%s: communication step size must be > 0 and finite, got %g", fn, h);
        return SL_ERROR;
    }
    /* The importer must step from where the FMU is; allow round-off of accumulated times. */
    double tol = 1e-9 * (1.0 + fabs(inst->time)) + 1e-6 * h;
    if (!isfinite(t) || fabs(t - inst->time) > tol) {
        layer_error(inst, "%s: currentCommunicationPoint %.12g does not match the FMU time %.12g", fn, t,
                    inst->time);
        return SL_ERROR;
    }
    if (inst->stop_time_defined && t + h > inst->stop_time + tol) {
        layer_error(inst, "%s: step to %.12g would pass the stop time %.12g", fn, t + h, inst->stop_time);
        return SL_ERROR;
    }
    if (scmil_model_do_step(&inst->ctx, inst->time, h) != 0) {
        layer_error(inst, "%s: model step from t = %.9g (h = %g) failed", fn, inst->time, h);
        return layer_fail(inst);
    }
    inst->time = t + h;
    inst->outputs_dirty = 0;
    if (!check_outputs(inst, fn)) return layer_fail(inst);
    return SL_OK;
#else
    (void)t;
    (void)h;
    return layer_unsupported(inst, fn, "co-simulation (this is a Model Exchange FMU)");
#endif
}

/* --------------------------------------------------------- Model Exchange */

#ifdef SCMIL_FMU_ME
#define ME_ONLY(inst, fn)                                                                      \
    do {                                                                                       \
        if ((inst) && !(inst)->model_exchange)                                                 \
            return layer_unsupported((inst), (fn), "this call on a co-simulation instance");   \
    } while (0)
#else
#define ME_ONLY(inst, fn)                                                                      \
    do {                                                                                       \
        return layer_unsupported((inst), (fn), "Model Exchange (this is a co-simulation FMU)"); \
    } while (0)
#endif

#ifdef SCMIL_FMU_ME
static int check_n(Instance *inst, const char *fn, const void *p, size_t n, size_t expected,
                   const char *what) {
    if (n != expected) {
        layer_error(inst, "%s: %s: got n = %lu, the model has %lu", fn, what, (unsigned long)n,
                    (unsigned long)expected);
        return 0;
    }
    if (n > 0 && !p) {
        layer_error(inst, "%s: NULL argument", fn);
        return 0;
    }
    return 1;
}

/* Event update of the model, also run at exitInitializationMode's first event iteration. */
static int run_event_update(Instance *inst, const char *fn, int *states_changed) {
    *states_changed = 0;
#if SCMIL_HAS_EVENTS
    ScmilEvent ev = {0, 0, 0, 0.0};
    if (scmil_model_event_update(&inst->ctx, inst->time, &ev) != 0) {
        layer_error(inst, "%s: model event update at t = %.9g failed", fn, inst->time);
        return 0;
    }
    *states_changed = ev.states_changed;
    inst->terminate_requested = ev.terminate;
    inst->next_event_defined = ev.next_time_defined;
    inst->next_event_time = ev.next_time;
    inst->outputs_dirty = 1;
    if (ev.states_changed) layer_event(inst, "%s: event at t = %.9g changed the states", fn, inst->time);
#else
    (void)inst;
    (void)fn;
#endif
    return 1;
}
#endif

int layer_enter_event_mode(Instance *inst, const char *fn) {
    ME_ONLY(inst, fn);
#ifdef SCMIL_FMU_ME
    if (!layer_allowed(inst, fn, ST_EVENT | ST_CONT)) return SL_ERROR;
    inst->state = ST_EVENT;
    return SL_OK;
#endif
}

int layer_enter_continuous_time_mode(Instance *inst, const char *fn) {
    ME_ONLY(inst, fn);
#ifdef SCMIL_FMU_ME
    if (!layer_allowed(inst, fn, ST_EVENT)) return SL_ERROR;
    inst->state = ST_CONT;
    return SL_OK;
#endif
}

int layer_update_discrete_states(Instance *inst, const char *fn, int *states_changed,
                                 int *terminate, int *next_defined, double *next_time) {
    ME_ONLY(inst, fn);
#ifdef SCMIL_FMU_ME
    if (!layer_allowed(inst, fn, ST_EVENT)) return SL_ERROR;
    int changed = 0;
    if (!run_event_update(inst, fn, &changed)) return layer_fail(inst);
    if (!refresh_outputs(inst, fn)) return layer_fail(inst);
    if (states_changed) *states_changed = changed;
    if (terminate) *terminate = inst->terminate_requested;
    if (next_defined) *next_defined = inst->next_event_defined;
    if (next_time) *next_time = inst->next_event_defined ? inst->next_event_time : 0.0;
    return SL_OK;
#endif
}

int layer_completed_integrator_step(Instance *inst, const char *fn, int *enter_event_mode,
                                    int *terminate) {
    ME_ONLY(inst, fn);
#ifdef SCMIL_FMU_ME
    if (!layer_allowed(inst, fn, ST_CONT)) return SL_ERROR;
    if (!refresh_outputs(inst, fn)) return layer_fail(inst);
    if (enter_event_mode) *enter_event_mode = 0; /* no step events: nothing to do per step */
    if (terminate) *terminate = inst->terminate_requested;
    return SL_OK;
#endif
}

int layer_set_time(Instance *inst, const char *fn, double t) {
    ME_ONLY(inst, fn);
#ifdef SCMIL_FMU_ME
    if (!layer_allowed(inst, fn, ST_EVENT | ST_CONT)) return SL_ERROR;
    if (!isfinite(t)) {
        layer_error(inst, "%s: time %g is not finite", fn, t);
        return SL_ERROR;
    }
    inst->time = t;
    inst->outputs_dirty = 1;
    return SL_OK;
#endif
}

int layer_set_states(Instance *inst, const char *fn, const double x[], size_t n) {
    ME_ONLY(inst, fn);
#ifdef SCMIL_FMU_ME
    if (!layer_allowed(inst, fn, ST_EVENT | ST_CONT)) return SL_ERROR;
    if (!check_n(inst, fn, x, n, SCMIL_N_STATES, "continuous states")) return SL_ERROR;
    for (size_t i = 0; i < n; i++) {
        if (!isfinite(x[i])) {
            layer_error(inst, "%s: state %lu (%s) = %g refused: not finite", fn, (unsigned long)i,
                        SCMIL_VARIABLES[SCMIL_STATE_VR[i]].name, x[i]);
            return SL_ERROR;
        }
    }
    if (scmil_model_set_states(&inst->ctx, x) != 0) {
        layer_error(inst, "%s: model refused the states", fn);
        return layer_fail(inst);
    }
    inst->outputs_dirty = 1;
    return SL_OK;
#endif
}

int layer_get_states(Instance *inst, const char *fn, double x[], size_t n) {
    ME_ONLY(inst, fn);
#ifdef SCMIL_FMU_ME
    if (!layer_allowed(inst, fn, ST_INIT | ST_EVENT | ST_CONT | ST_TERMINATED | ST_ERROR)) return SL_ERROR;
    if (!check_n(inst, fn, x, n, SCMIL_N_STATES, "continuous states")) return SL_ERROR;
    if (!refresh_outputs(inst, fn)) return layer_fail(inst); /* initialization mode: states from parameters */
    if (scmil_model_get_states(&inst->ctx, x) != 0) {
        layer_error(inst, "%s: model could not report its states", fn);
        return layer_fail(inst);
    }
    return SL_OK;
#endif
}

int layer_get_derivatives(Instance *inst, const char *fn, double dx[], size_t n) {
    ME_ONLY(inst, fn);
#ifdef SCMIL_FMU_ME
    if (!layer_allowed(inst, fn, ST_INIT | ST_EVENT | ST_CONT | ST_TERMINATED | ST_ERROR)) return SL_ERROR;
    if (!check_n(inst, fn, dx, n, SCMIL_N_STATES, "derivatives")) return SL_ERROR;
    if (!refresh_outputs(inst, fn)) return layer_fail(inst);
    if (scmil_model_derivatives(&inst->ctx, inst->time, dx) != 0) {
        layer_error(inst, "%s: model derivatives failed at t = %.9g", fn, inst->time);
        return layer_fail(inst);
    }
    for (size_t i = 0; i < n; i++) {
        if (!isfinite(dx[i])) {
            layer_error(inst, "%s: derivative %s is not finite (%g) at t = %.9g", fn,
                        SCMIL_VARIABLES[SCMIL_DERIVATIVE_VR[i]].name, dx[i], inst->time);
            return layer_fail(inst);
        }
        inst->v[SCMIL_DERIVATIVE_VR[i]] = dx[i];
    }
    return SL_OK;
#endif
}

int layer_get_event_indicators(Instance *inst, const char *fn, double z[], size_t n) {
    ME_ONLY(inst, fn);
#ifdef SCMIL_FMU_ME
    if (!layer_allowed(inst, fn, ST_INIT | ST_EVENT | ST_CONT | ST_TERMINATED | ST_ERROR)) return SL_ERROR;
    if (!check_n(inst, fn, z, n, SCMIL_N_EVENT_INDICATORS, "event indicators")) return SL_ERROR;
#if SCMIL_N_EVENT_INDICATORS > 0
    if (!refresh_outputs(inst, fn)) return layer_fail(inst);
    if (scmil_model_event_indicators(&inst->ctx, inst->time, z) != 0) {
        layer_error(inst, "%s: model event indicators failed at t = %.9g", fn, inst->time);
        return layer_fail(inst);
    }
    for (size_t i = 0; i < n; i++) inst->v[SCMIL_EVENT_INDICATOR_VR[i]] = z[i];
#endif
    return SL_OK;
#endif
}

int layer_get_nominals(Instance *inst, const char *fn, double x[], size_t n) {
    ME_ONLY(inst, fn);
#ifdef SCMIL_FMU_ME
    if (!layer_allowed(inst, fn, ALL_STATES & ~ST_FATAL)) return SL_ERROR;
    if (!check_n(inst, fn, x, n, SCMIL_N_STATES, "nominals")) return SL_ERROR;
    for (size_t i = 0; i < n; i++) x[i] = 1.0;
    return SL_OK;
#endif
}
