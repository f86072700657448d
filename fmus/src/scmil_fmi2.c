/*
 * scmil_fmi2.c -- the FMI 2.0 co-simulation layer shared by every scmil FMU.
 *
 * Compiled together with one model (models/<name>/model.c, see scmil_model.h)
 * and the variables.h generated from that model's variables.toml. The layer
 * owns everything FMI: the instance and its state machine, get/set with type,
 * causality, NaN and range checks, lazy output updates (direct feedthrough),
 * the finite-output check after every step, and logging through the importer.
 * It keeps no global mutable state, so any number of instances can live in one
 * process. Unsupported optional features (FMU state, directional derivatives,
 * input interpolation, asynchronous steps) return fmi2Error with a message,
 * consistent with the capability flags in modelDescription.xml.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "scmil_model.h"
#include "variables.h"

typedef enum {
    ST_INSTANTIATED = 1 << 0,
    ST_INIT = 1 << 1,
    ST_STEP_COMPLETE = 1 << 2,
    ST_TERMINATED = 1 << 3,
    ST_ERROR = 1 << 4,
    ST_FATAL = 1 << 5
} LayerState;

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
static const char *const CATEGORY_NAMES[N_CATEGORIES] = {
    "logEvents", "logStatusWarning", "logStatusDiscard", "logStatusError",
    "logStatusFatal", "logStatusPending", "logAll"};

typedef struct {
    ScmilContext ctx;
    double v[SCMIL_N_VARIABLES];
    fmi2CallbackLogger logger;
    fmi2ComponentEnvironment env;
    char *name;
    int logging_on;
    int category_on[N_CATEGORIES];
    LayerState state;
    double time;
    double start_time;
    double stop_time;
    int stop_time_defined;
    int outputs_dirty; /* inputs changed since the outputs were computed */
} Instance;

#define ALL_STATES (ST_INSTANTIATED | ST_INIT | ST_STEP_COMPLETE | ST_TERMINATED | ST_ERROR | ST_FATAL)

/* ------------------------------------------------------------------ logging */

static void vlog(Instance *inst, fmi2Status status, LogCategory cat, const char *fmt, va_list ap) {
    char buf[1024];
    if (!inst || !inst->logger) return;
    /* Errors always reach the importer; everything else only when enabled. */
    if (status < fmi2Error && !(inst->logging_on && (inst->category_on[cat] || inst->category_on[CAT_ALL])))
        return;
    char msg[2 * sizeof buf];
    vsnprintf(buf, sizeof buf, fmt, ap);
    /* The importer treats the message as a printf format: double every '%' so it prints as is
     * (also for importers that do not format it at all, it then reads like the text). */
    size_t j = 0;
    for (size_t i = 0; buf[i] && j + 2 < sizeof msg; i++) {
        if (buf[i] == '%') msg[j++] = '%';
        msg[j++] = buf[i];
    }
    msg[j] = '\0';
    inst->logger(inst->env, inst->name ? inst->name : "?", status, CATEGORY_NAMES[cat], msg);
}

static void log_error(Instance *inst, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    vlog(inst, fmi2Error, CAT_ERROR, fmt, ap);
    va_end(ap);
}

static void log_event(Instance *inst, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    vlog(inst, fmi2OK, CAT_EVENTS, fmt, ap);
    va_end(ap);
}

void scmil_log_error(ScmilContext *ctx, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    vlog(ctx ? (Instance *)ctx->layer : NULL, fmi2Error, CAT_ERROR, fmt, ap);
    va_end(ap);
}

void scmil_log_info(ScmilContext *ctx, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    vlog(ctx ? (Instance *)ctx->layer : NULL, fmi2OK, CAT_EVENTS, fmt, ap);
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
static int allowed(Instance *inst, const char *fn, int states) {
    if (!inst) return 0;
    if (inst->state & states) return 1;
    log_error(inst, "%s: not allowed in state %s", fn, state_name(inst->state));
    if (inst->state != ST_FATAL) inst->state = ST_ERROR;
    return 0;
}

static fmi2Status fail(Instance *inst) {
    if (inst && inst->state != ST_FATAL) inst->state = ST_ERROR;
    return fmi2Error;
}

static void load_start_values(Instance *inst) {
    for (size_t i = 0; i < SCMIL_N_VARIABLES; i++) inst->v[i] = SCMIL_VARIABLES[i].start;
    if (scmil_model_state_size) memset(inst->ctx.state, 0, scmil_model_state_size);
    inst->time = 0.0;
    inst->start_time = 0.0;
    inst->stop_time = 0.0;
    inst->stop_time_defined = 0;
    inst->outputs_dirty = 1;
}

/* Outputs must be finite after initialization and every step. */
static int check_outputs(Instance *inst, const char *fn) {
    for (size_t i = 0; i < SCMIL_N_VARIABLES; i++) {
        if (SCMIL_VARIABLES[i].causality == SCMIL_OUTPUT && !isfinite(inst->v[i])) {
            log_error(inst, "%s: output %s is not finite (%g) at t = %.9g", fn,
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
            log_error(inst, "%s: model initialization failed", fn);
            return 0;
        }
    } else if (inst->state == ST_STEP_COMPLETE) {
        if (scmil_model_update_outputs(&inst->ctx) != 0) {
            log_error(inst, "%s: model output update failed", fn);
            return 0;
        }
    } else {
        return 1; /* terminated/error: report the last values */
    }
    inst->outputs_dirty = 0;
    return check_outputs(inst, fn);
}

/* Validate one set: value reference, type, causality vs. state, finiteness, range. */
static int check_set(Instance *inst, const char *fn, fmi2ValueReference vr, ScmilType type, double value) {
    if (vr >= SCMIL_N_VARIABLES) {
        log_error(inst, "%s: unknown value reference %u (model has %d variables)", fn, (unsigned)vr,
                  SCMIL_N_VARIABLES);
        return 0;
    }
    const ScmilVariable *var = &SCMIL_VARIABLES[vr];
    if (var->type != type) {
        log_error(inst, "%s: variable %s (vr %u) is not of this type", fn, var->name, (unsigned)vr);
        return 0;
    }
    int ok_states;
    switch (var->causality) {
    case SCMIL_PARAMETER: ok_states = ST_INSTANTIATED | ST_INIT; break;
    case SCMIL_TUNABLE:
    case SCMIL_INPUT: ok_states = ST_INSTANTIATED | ST_INIT | ST_STEP_COMPLETE; break;
    default: ok_states = 0; break;
    }
    if (!(inst->state & ok_states)) {
        log_error(inst, "%s: %s %s cannot be set in state %s", fn, causality_name(var->causality),
                  var->name, state_name(inst->state));
        return 0;
    }
    if (!isfinite(value)) {
        log_error(inst, "%s: %s = %g refused: value must be finite (allowed range [%g, %g])", fn,
                  var->name, value, var->min, var->max);
        return 0;
    }
    if (value < var->min || value > var->max) {
        log_error(inst, "%s: %s = %.17g refused: outside the allowed range [%g, %g]", fn, var->name,
                  value, var->min, var->max);
        return 0;
    }
    return 1;
}

static fmi2Status set_values(Instance *inst, const char *fn, const fmi2ValueReference vr[], size_t nvr,
                             ScmilType type, const fmi2Real *rv, const fmi2Integer *iv) {
    if (!allowed(inst, fn, ST_INSTANTIATED | ST_INIT | ST_STEP_COMPLETE)) return fmi2Error;
    if (nvr > 0 && (!vr || (!rv && !iv))) {
        log_error(inst, "%s: NULL argument", fn);
        return fail(inst);
    }
    /* Check all values first so that a refused call changes nothing. */
    for (size_t i = 0; i < nvr; i++) {
        double value = rv ? rv[i] : (double)iv[i];
        if (!check_set(inst, fn, vr[i], type, value)) return fmi2Error; /* instance stays usable */
    }
    for (size_t i = 0; i < nvr; i++) inst->v[vr[i]] = rv ? rv[i] : (double)iv[i];
    if (nvr > 0) inst->outputs_dirty = 1;
    return fmi2OK;
}

static fmi2Status get_values(Instance *inst, const char *fn, const fmi2ValueReference vr[], size_t nvr,
                             ScmilType type, fmi2Real *rv, fmi2Integer *iv) {
    if (!allowed(inst, fn, ST_INIT | ST_STEP_COMPLETE | ST_TERMINATED | ST_ERROR)) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    if (!vr || (!rv && !iv)) {
        log_error(inst, "%s: NULL argument", fn);
        return fail(inst);
    }
    if (!refresh_outputs(inst, fn)) return fail(inst);
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] >= SCMIL_N_VARIABLES) {
            log_error(inst, "%s: unknown value reference %u", fn, (unsigned)vr[i]);
            return fmi2Error;
        }
        if (SCMIL_VARIABLES[vr[i]].type != type) {
            log_error(inst, "%s: variable %s (vr %u) is not of this type", fn,
                      SCMIL_VARIABLES[vr[i]].name, (unsigned)vr[i]);
            return fmi2Error;
        }
        if (rv) rv[i] = inst->v[vr[i]];
        else iv[i] = (fmi2Integer)lround(inst->v[vr[i]]);
    }
    return fmi2OK;
}

static fmi2Status no_variables_of_type(Instance *inst, const char *fn, size_t nvr) {
    if (!allowed(inst, fn, ALL_STATES & ~ST_FATAL)) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    log_error(inst, "%s: model %s has no variables of this type", fn, SCMIL_MODEL_NAME);
    return fmi2Error;
}

static fmi2Status unsupported(fmi2Component c, const char *fn, const char *what) {
    log_error((Instance *)c, "%s: %s is not supported by %s", fn, what, SCMIL_MODEL_NAME);
    return fmi2Error;
}

/* ------------------------------------------------------------- common API */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    Instance *inst = (Instance *)c;
    if (!allowed(inst, "fmi2SetDebugLogging", ALL_STATES & ~ST_FATAL)) return fmi2Error;
    if (nCategories > 0 && !categories) {
        log_error(inst, "fmi2SetDebugLogging: categories is NULL but nCategories = %lu",
                  (unsigned long)nCategories);
        return fmi2Error;
    }
    /* Check every name first so that a refused call changes nothing. */
    int listed[N_CATEGORIES] = {0};
    for (size_t i = 0; i < nCategories; i++) {
        int found = 0;
        for (int k = 0; k < N_CATEGORIES; k++) {
            if (categories[i] && strcmp(categories[i], CATEGORY_NAMES[k]) == 0) {
                listed[k] = 1;
                found = 1;
            }
        }
        if (!found) {
            log_error(inst, "fmi2SetDebugLogging: unknown log category '%s'",
                      categories[i] ? categories[i] : "(null)");
            return fmi2Error;
        }
    }
    /* FMI 2.0: loggingOn with nCategories = 0 logs everything, with nCategories > 0 ONLY the
     * listed categories (the others are switched off); loggingOn = false switches debug logging
     * off whatever is listed. Errors reach the importer in any case (vlog). */
    inst->logging_on = loggingOn ? 1 : 0;
    for (int k = 0; k < N_CATEGORIES; k++)
        inst->category_on[k] = inst->logging_on && (nCategories == 0 || listed[k]);
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    (void)fmuResourceLocation;
    (void)visible;
    fmi2CallbackLogger logger = functions ? functions->logger : NULL;
    fmi2ComponentEnvironment env = functions ? functions->componentEnvironment : NULL;
    const char *name = instanceName ? instanceName : "?";
    if (!instanceName || !instanceName[0]) {
        if (logger) logger(env, name, fmi2Error, "logStatusError", "fmi2Instantiate: missing instance name");
        return NULL;
    }
    if (fmuType != fmi2CoSimulation) {
        if (logger)
            logger(env, name, fmi2Error, "logStatusError",
                   "fmi2Instantiate: %s supports only fmuType fmi2CoSimulation", SCMIL_MODEL_NAME);
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, SCMIL_GUID) != 0) {
        if (logger)
            logger(env, name, fmi2Error, "logStatusError",
                   "fmi2Instantiate: GUID mismatch: got %s, this binary of %s has %s",
                   fmuGUID ? fmuGUID : "(null)", SCMIL_MODEL_NAME, SCMIL_GUID);
        return NULL;
    }
    Instance *inst = (Instance *)calloc(1, sizeof(Instance));
    if (!inst) return NULL;
    inst->name = (char *)malloc(strlen(instanceName) + 1);
    inst->ctx.state = scmil_model_state_size ? calloc(1, scmil_model_state_size) : NULL;
    if (!inst->name || (scmil_model_state_size && !inst->ctx.state)) {
        free(inst->name);
        free(inst->ctx.state);
        free(inst);
        if (logger) logger(env, name, fmi2Error, "logStatusError", "fmi2Instantiate: out of memory");
        return NULL;
    }
    strcpy(inst->name, instanceName);
    inst->ctx.v = inst->v;
    inst->ctx.layer = inst;
    inst->logger = logger;
    inst->env = env;
    inst->logging_on = loggingOn ? 1 : 0;
    for (int k = 0; k < N_CATEGORIES; k++) inst->category_on[k] = inst->logging_on;
    load_start_values(inst);
    inst->state = ST_INSTANTIATED;
    log_event(inst, "fmi2Instantiate: %s (GUID %s)", SCMIL_MODEL_NAME, SCMIL_GUID);
    return inst;
}

void fmi2FreeInstance(fmi2Component c) {
    Instance *inst = (Instance *)c;
    if (!inst) return;
    free(inst->ctx.state);
    free(inst->name);
    free(inst);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    Instance *inst = (Instance *)c;
    (void)toleranceDefined;
    (void)tolerance; /* fixed-step model: the tolerance has no meaning */
    if (!allowed(inst, "fmi2SetupExperiment", ST_INSTANTIATED)) return fmi2Error;
    if (!isfinite(startTime) || (stopTimeDefined && (!isfinite(stopTime) || stopTime < startTime))) {
        log_error(inst, "fmi2SetupExperiment: invalid start/stop time %g / %g", startTime, stopTime);
        return fmi2Error;
    }
    inst->start_time = startTime;
    inst->time = startTime;
    inst->stop_time_defined = stopTimeDefined ? 1 : 0;
    inst->stop_time = stopTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    Instance *inst = (Instance *)c;
    if (!allowed(inst, "fmi2EnterInitializationMode", ST_INSTANTIATED)) return fmi2Error;
    inst->state = ST_INIT;
    inst->outputs_dirty = 1;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Instance *inst = (Instance *)c;
    if (!allowed(inst, "fmi2ExitInitializationMode", ST_INIT)) return fmi2Error;
    inst->time = inst->start_time;
    if (scmil_model_initialize(&inst->ctx, inst->start_time) != 0) {
        log_error(inst, "fmi2ExitInitializationMode: model initialization failed");
        return fail(inst);
    }
    if (!check_outputs(inst, "fmi2ExitInitializationMode")) return fail(inst);
    inst->outputs_dirty = 0;
    inst->state = ST_STEP_COMPLETE;
    log_event(inst, "fmi2ExitInitializationMode: initialized at t = %g", inst->start_time);
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    Instance *inst = (Instance *)c;
    if (!allowed(inst, "fmi2Terminate", ST_STEP_COMPLETE | ST_ERROR)) return fmi2Error;
    inst->state = ST_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    Instance *inst = (Instance *)c;
    if (!allowed(inst, "fmi2Reset", ALL_STATES & ~ST_FATAL)) return fmi2Error;
    load_start_values(inst);
    inst->state = ST_INSTANTIATED;
    log_event(inst, "fmi2Reset: start values restored");
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    return get_values((Instance *)c, "fmi2GetReal", vr, nvr, SCMIL_REAL, value, NULL);
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    return get_values((Instance *)c, "fmi2GetInteger", vr, nvr, SCMIL_INTEGER, NULL, value);
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    (void)vr;
    (void)value;
    return no_variables_of_type((Instance *)c, "fmi2GetBoolean", nvr);
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    (void)vr;
    (void)value;
    return no_variables_of_type((Instance *)c, "fmi2GetString", nvr);
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    return set_values((Instance *)c, "fmi2SetReal", vr, nvr, SCMIL_REAL, value, NULL);
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[]) {
    return set_values((Instance *)c, "fmi2SetInteger", vr, nvr, SCMIL_INTEGER, NULL, value);
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[]) {
    (void)vr;
    (void)value;
    return no_variables_of_type((Instance *)c, "fmi2SetBoolean", nvr);
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    (void)vr;
    (void)value;
    return no_variables_of_type((Instance *)c, "fmi2SetString", nvr);
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    (void)FMUstate;
    return unsupported(c, "fmi2GetFMUstate", "getting the FMU state (canGetAndSetFMUstate=false)");
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    (void)FMUstate;
    return unsupported(c, "fmi2SetFMUstate", "setting the FMU state (canGetAndSetFMUstate=false)");
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    (void)FMUstate;
    return unsupported(c, "fmi2FreeFMUstate", "FMU state handling (canGetAndSetFMUstate=false)");
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    (void)FMUstate;
    (void)size;
    return unsupported(c, "fmi2SerializedFMUstateSize", "serialization (canSerializeFMUstate=false)");
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[],
                                 size_t size) {
    (void)FMUstate;
    (void)serializedState;
    (void)size;
    return unsupported(c, "fmi2SerializeFMUstate", "serialization (canSerializeFMUstate=false)");
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    (void)serializedState;
    (void)size;
    (void)FMUstate;
    return unsupported(c, "fmi2DeSerializeFMUstate", "serialization (canSerializeFMUstate=false)");
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                        size_t nKnown, const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    (void)vUnknown_ref;
    (void)nUnknown;
    (void)vKnown_ref;
    (void)nKnown;
    (void)dvKnown;
    (void)dvUnknown;
    return unsupported(c, "fmi2GetDirectionalDerivative",
                       "directional derivatives (providesDirectionalDerivative=false)");
}

/* --------------------------------------------------------- co-simulation */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr;
    (void)order;
    (void)value;
    if (nvr == 0) return fmi2OK;
    return unsupported(c, "fmi2SetRealInputDerivatives", "input interpolation (canInterpolateInputs=false)");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr;
    (void)order;
    (void)value;
    if (nvr == 0) return fmi2OK;
    return unsupported(c, "fmi2GetRealOutputDerivatives", "output derivatives (maxOutputDerivativeOrder=0)");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    Instance *inst = (Instance *)c;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!allowed(inst, "fmi2DoStep", ST_STEP_COMPLETE)) return fmi2Error;
    double t = currentCommunicationPoint, h = communicationStepSize;
    if (!(h > 0.0) || !isfinite(h)) {
        log_error(inst, "fmi2DoStep: communication step size must be > 0 and finite, got %g", h);
        return fmi2Error;
    }
    /* The importer must step from where the FMU is; allow round-off of accumulated times. */
    double tol = 1e-9 * (1.0 + fabs(inst->time)) + 1e-6 * h;
    if (!isfinite(t) || fabs(t - inst->time) > tol) {
        log_error(inst, "fmi2DoStep: currentCommunicationPoint %.12g does not match the FMU time %.12g", t,
                  inst->time);
        return fmi2Error;
    }
    if (inst->stop_time_defined && t + h > inst->stop_time + tol) {
        log_error(inst, "fmi2DoStep: step to %.12g would pass the stop time %.12g", t + h, inst->stop_time);
        return fmi2Error;
    }
    if (scmil_model_do_step(&inst->ctx, inst->time, h) != 0) {
        log_error(inst, "fmi2DoStep: model step from t = %.9g (h = %g) failed", inst->time, h);
        return fail(inst);
    }
    inst->time = t + h;
    inst->outputs_dirty = 0;
    if (!check_outputs(inst, "fmi2DoStep")) return fail(inst);
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    return unsupported(c, "fmi2CancelStep", "asynchronous stepping (canRunAsynchronuously=false)");
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)s;
    (void)value;
    return unsupported(c, "fmi2GetStatus", "asynchronous status (fmi2DoStep never returns fmi2Pending)");
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    Instance *inst = (Instance *)c;
    if (!allowed(inst, "fmi2GetRealStatus", ALL_STATES & ~ST_FATAL)) return fmi2Error;
    if (s == fmi2LastSuccessfulTime && value) {
        *value = inst->time;
        return fmi2OK;
    }
    return unsupported(c, "fmi2GetRealStatus", "this status kind");
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s;
    (void)value;
    return unsupported(c, "fmi2GetIntegerStatus", "integer status");
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    Instance *inst = (Instance *)c;
    if (!allowed(inst, "fmi2GetBooleanStatus", ALL_STATES & ~ST_FATAL)) return fmi2Error;
    if (s == fmi2Terminated && value) {
        *value = fmi2False; /* the FMU never asks to end the simulation */
        return fmi2OK;
    }
    return unsupported(c, "fmi2GetBooleanStatus", "this status kind");
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)s;
    (void)value;
    return unsupported(c, "fmi2GetStringStatus", "string status");
}
