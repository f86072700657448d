/*
 * scmil_fmi2.c -- the FMI 2.0 API of every scmil FMU: co-simulation and Model Exchange.
 *
 * A thin translation of the FMI 2.0 signatures onto the shared core (scmil_layer.c, which
 * owns the instance, the state machine, the checks and the model calls); the FMI 3.0 API
 * (scmil_fmi3.c) sits on the same core. Compiled with SCMIL_FMU_CS and/or SCMIL_FMU_ME for
 * the interfaces the FMU provides. Unsupported optional features (FMU state, directional
 * derivatives, input interpolation, asynchronous steps) return fmi2Error with a message,
 * consistent with the capability flags in modelDescription.xml.
 */
#include <math.h>
#include <stdint.h>
#include <string.h>

#include "fmi2Functions.h"
#include "scmil_layer.h"

typedef char scmil_int_is_int32[sizeof(fmi2Integer) == sizeof(int32_t) ? 1 : -1];
typedef char scmil_vr_is_uint32[sizeof(fmi2ValueReference) == sizeof(uint32_t) ? 1 : -1];

#define I(c) ((Instance *)(c))
#define VR(vr) ((const uint32_t *)(vr))

/* The FMI 2.0 logger treats the message as a printf format: double every '%' so it prints as
 * is (also for importers that do not format it at all, it then reads like the text). */
static void emit2(Instance *inst, int status, const char *category, const char *buf) {
    char msg[2048];
    size_t j = 0;
    for (size_t i = 0; buf[i] && j + 2 < sizeof msg; i++) {
        if (buf[i] == '%') msg[j++] = '%';
        msg[j++] = buf[i];
    }
    msg[j] = '\0';
    fmi2CallbackLogger logger = (fmi2CallbackLogger)inst->logger;
    if (logger)
        logger((fmi2ComponentEnvironment)inst->env, inst->name ? inst->name : "?", (fmi2Status)status,
               category, msg);
}

/* ------------------------------------------------------------- common API */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    return (fmi2Status)layer_set_debug_logging(I(c), "fmi2SetDebugLogging", loggingOn, nCategories,
                                               categories);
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
#if defined(SCMIL_FMU_CS) && defined(SCMIL_FMU_ME)
    int type_ok = fmuType == fmi2CoSimulation || fmuType == fmi2ModelExchange;
    const char *types = "fmi2CoSimulation or fmi2ModelExchange";
#elif defined(SCMIL_FMU_ME)
    int type_ok = fmuType == fmi2ModelExchange;
    const char *types = "fmi2ModelExchange";
#else
    int type_ok = fmuType == fmi2CoSimulation;
    const char *types = "fmi2CoSimulation";
#endif
    if (!type_ok) {
        if (logger)
            logger(env, name, fmi2Error, "logStatusError",
                   "fmi2Instantiate: %s supports only fmuType %s", SCMIL_MODEL_NAME, types);
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, SCMIL_GUID) != 0) {
        if (logger)
            logger(env, name, fmi2Error, "logStatusError",
                   "fmi2Instantiate: GUID mismatch: got %s, this binary of %s has %s",
                   fmuGUID ? fmuGUID : "(null)", SCMIL_MODEL_NAME, SCMIL_GUID);
        return NULL;
    }
    Instance *inst = layer_new(instanceName, fmuType == fmi2ModelExchange, emit2, (void *)logger,
                               (void *)env, loggingOn);
    if (!inst) {
        if (logger) logger(env, name, fmi2Error, "logStatusError", "fmi2Instantiate: out of memory");
        return NULL;
    }
    layer_event(inst, "fmi2Instantiate: %s (GUID %s)", SCMIL_MODEL_NAME, SCMIL_GUID);
    return inst;
}

void fmi2FreeInstance(fmi2Component c) { layer_free(I(c)); }

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    (void)toleranceDefined;
    (void)tolerance; /* fixed-step model / the importer integrates: the tolerance has no meaning */
    return (fmi2Status)layer_setup(I(c), "fmi2SetupExperiment", startTime, stopTimeDefined, stopTime);
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    return (fmi2Status)layer_enter_init(I(c), "fmi2EnterInitializationMode");
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Instance *inst = I(c);
    return (fmi2Status)layer_exit_init(inst, "fmi2ExitInitializationMode", inst && inst->model_exchange);
}

fmi2Status fmi2Terminate(fmi2Component c) { return (fmi2Status)layer_terminate(I(c), "fmi2Terminate"); }

fmi2Status fmi2Reset(fmi2Component c) { return (fmi2Status)layer_reset(I(c), "fmi2Reset"); }

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    return (fmi2Status)layer_get(I(c), "fmi2GetReal", VR(vr), nvr, SCMIL_REAL, value, NULL);
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    return (fmi2Status)layer_get(I(c), "fmi2GetInteger", VR(vr), nvr, SCMIL_INTEGER, NULL,
                                 (int32_t *)value);
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    (void)vr;
    (void)value;
    return (fmi2Status)layer_no_variables_of_type(I(c), "fmi2GetBoolean", nvr);
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    (void)vr;
    (void)value;
    return (fmi2Status)layer_no_variables_of_type(I(c), "fmi2GetString", nvr);
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    return (fmi2Status)layer_set(I(c), "fmi2SetReal", VR(vr), nvr, SCMIL_REAL, value, NULL);
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[]) {
    return (fmi2Status)layer_set(I(c), "fmi2SetInteger", VR(vr), nvr, SCMIL_INTEGER, NULL,
                                 (const int32_t *)value);
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[]) {
    (void)vr;
    (void)value;
    return (fmi2Status)layer_no_variables_of_type(I(c), "fmi2SetBoolean", nvr);
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    (void)vr;
    (void)value;
    return (fmi2Status)layer_no_variables_of_type(I(c), "fmi2SetString", nvr);
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    (void)FMUstate;
    return (fmi2Status)layer_unsupported(I(c), "fmi2GetFMUstate",
                                         "getting the FMU state (canGetAndSetFMUstate=false)");
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    (void)FMUstate;
    return (fmi2Status)layer_unsupported(I(c), "fmi2SetFMUstate",
                                         "setting the FMU state (canGetAndSetFMUstate=false)");
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    (void)FMUstate;
    return (fmi2Status)layer_unsupported(I(c), "fmi2FreeFMUstate",
                                         "FMU state handling (canGetAndSetFMUstate=false)");
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    (void)FMUstate;
    (void)size;
    return (fmi2Status)layer_unsupported(I(c), "fmi2SerializedFMUstateSize",
                                         "serialization (canSerializeFMUstate=false)");
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[],
                                 size_t size) {
    (void)FMUstate;
    (void)serializedState;
    (void)size;
    return (fmi2Status)layer_unsupported(I(c), "fmi2SerializeFMUstate",
                                         "serialization (canSerializeFMUstate=false)");
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    (void)serializedState;
    (void)size;
    (void)FMUstate;
    return (fmi2Status)layer_unsupported(I(c), "fmi2DeSerializeFMUstate",
                                         "serialization (canSerializeFMUstate=false)");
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
    return (fmi2Status)layer_unsupported(I(c), "fmi2GetDirectionalDerivative",
                                         "directional derivatives (providesDirectionalDerivative=false)");
}

/* --------------------------------------------------------- co-simulation */
#ifdef SCMIL_FMU_CS

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr;
    (void)order;
    (void)value;
    if (nvr == 0) return fmi2OK;
    return (fmi2Status)layer_unsupported(I(c), "fmi2SetRealInputDerivatives",
                                         "input interpolation (canInterpolateInputs=false)");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr;
    (void)order;
    (void)value;
    if (nvr == 0) return fmi2OK;
    return (fmi2Status)layer_unsupported(I(c), "fmi2GetRealOutputDerivatives",
                                         "output derivatives (maxOutputDerivativeOrder=0)");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    (void)noSetFMUStatePriorToCurrentPoint;
    return (fmi2Status)layer_do_step(I(c), "fmi2DoStep", currentCommunicationPoint,
                                     communicationStepSize);
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    return (fmi2Status)layer_unsupported(I(c), "fmi2CancelStep",
                                         "asynchronous stepping (canRunAsynchronuously=false)");
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)s;
    (void)value;
    return (fmi2Status)layer_unsupported(I(c), "fmi2GetStatus",
                                         "asynchronous status (fmi2DoStep never returns fmi2Pending)");
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    Instance *inst = I(c);
    if (!layer_allowed(inst, "fmi2GetRealStatus", ALL_STATES & ~ST_FATAL)) return fmi2Error;
    if (s == fmi2LastSuccessfulTime && value) {
        *value = inst->time;
        return fmi2OK;
    }
    return (fmi2Status)layer_unsupported(inst, "fmi2GetRealStatus", "this status kind");
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s;
    (void)value;
    return (fmi2Status)layer_unsupported(I(c), "fmi2GetIntegerStatus", "integer status");
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    Instance *inst = I(c);
    if (!layer_allowed(inst, "fmi2GetBooleanStatus", ALL_STATES & ~ST_FATAL)) return fmi2Error;
    if (s == fmi2Terminated && value) {
        *value = fmi2False; /* the FMU never asks to end the simulation */
        return fmi2OK;
    }
    return (fmi2Status)layer_unsupported(inst, "fmi2GetBooleanStatus", "this status kind");
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)s;
    (void)value;
    return (fmi2Status)layer_unsupported(I(c), "fmi2GetStringStatus", "string status");
}

#endif /* SCMIL_FMU_CS */

/* --------------------------------------------------------- Model Exchange */
#ifdef SCMIL_FMU_ME

fmi2Status fmi2EnterEventMode(fmi2Component c) {
    return (fmi2Status)layer_enter_event_mode(I(c), "fmi2EnterEventMode");
}

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *info) {
    int changed = 0, terminate = 0, next_defined = 0;
    double next = 0.0;
    fmi2Status st = (fmi2Status)layer_update_discrete_states(I(c), "fmi2NewDiscreteStates", &changed,
                                                             &terminate, &next_defined, &next);
    if (st <= fmi2Warning && info) {
        info->newDiscreteStatesNeeded = fmi2False; /* one update settles every event */
        info->terminateSimulation = terminate ? fmi2True : fmi2False;
        info->nominalsOfContinuousStatesChanged = fmi2False;
        info->valuesOfContinuousStatesChanged = changed ? fmi2True : fmi2False;
        info->nextEventTimeDefined = next_defined ? fmi2True : fmi2False;
        info->nextEventTime = next;
    }
    return st;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) {
    return (fmi2Status)layer_enter_continuous_time_mode(I(c), "fmi2EnterContinuousTimeMode");
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint;
    int enter = 0, terminate = 0;
    fmi2Status st = (fmi2Status)layer_completed_integrator_step(I(c), "fmi2CompletedIntegratorStep",
                                                                &enter, &terminate);
    if (enterEventMode) *enterEventMode = enter ? fmi2True : fmi2False;
    if (terminateSimulation) *terminateSimulation = terminate ? fmi2True : fmi2False;
    return st;
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time) {
    return (fmi2Status)layer_set_time(I(c), "fmi2SetTime", time);
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    return (fmi2Status)layer_set_states(I(c), "fmi2SetContinuousStates", x, nx);
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx) {
    return (fmi2Status)layer_get_derivatives(I(c), "fmi2GetDerivatives", derivatives, nx);
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni) {
    return (fmi2Status)layer_get_event_indicators(I(c), "fmi2GetEventIndicators", eventIndicators, ni);
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    return (fmi2Status)layer_get_states(I(c), "fmi2GetContinuousStates", x, nx);
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx) {
    return (fmi2Status)layer_get_nominals(I(c), "fmi2GetNominalsOfContinuousStates", x_nominal, nx);
}

#endif /* SCMIL_FMU_ME */
