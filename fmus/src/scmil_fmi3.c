/*
 * scmil_fmi3.c -- the FMI 3.0 API of every scmil FMU: co-simulation and Model Exchange.
 *
 * The FMI 3.0 counterpart of scmil_fmi2.c on the same core (scmil_layer.c): Real variables
 * are Float64, Integer variables Int32. Every FMI 3.0 function is exported (the standard
 * requires it); the ones for features the FMU does not declare (other types than Float64 /
 * Int32, clocks, FMU state, directional / adjoint derivatives, configuration mode, scheduled
 * execution, intermediate updates) return fmi3Error with a message, consistent with the
 * capability flags in modelDescription.xml. Co-simulation: no event mode (eventModeUsed is
 * accepted and ignored: the FMU has no events to report), fmi3DoStep never returns early.
 */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "fmi3Functions.h"
#include "scmil_layer.h"

#define I(c) ((Instance *)(c))

static void emit3(Instance *inst, int status, const char *category, const char *msg) {
    fmi3LogMessageCallback logger = (fmi3LogMessageCallback)inst->logger;
    if (logger) logger((fmi3InstanceEnvironment)inst->env, (fmi3Status)status, category, msg);
}

static int n_matches(Instance *inst, const char *fn, size_t nvr, size_t nValues) {
    if (nvr == nValues) return 1;
    layer_error(inst, "%s: nValues = %lu but nValueReferences = %lu (the model has no arrays)", fn,
                (unsigned long)nValues, (unsigned long)nvr);
    return 0;
}

static fmi3Instance instantiate(const char *fn, int model_exchange, fmi3String instanceName,
                                fmi3String token, fmi3Boolean loggingOn,
                                fmi3InstanceEnvironment env, fmi3LogMessageCallback logger) {
    const char *kind = model_exchange ? "Model Exchange" : "co-simulation";
#ifdef SCMIL_FMU_ME
    int me_ok = 1;
#else
    int me_ok = 0;
#endif
#ifdef SCMIL_FMU_CS
    int cs_ok = 1;
#else
    int cs_ok = 0;
#endif
    char msg[512];
    if (!instanceName || !instanceName[0]) {
        if (logger) logger(env, fmi3Error, "logStatusError", "fmi3Instantiate: missing instance name");
        return NULL;
    }
    if (model_exchange ? !me_ok : !cs_ok) {
        snprintf(msg, sizeof msg, "%s: %s does not provide the %s interface", fn, SCMIL_MODEL_NAME, kind);
        if (logger) logger(env, fmi3Error, "logStatusError", msg);
        return NULL;
    }
    if (!token || strcmp(token, SCMIL_GUID) != 0) {
        snprintf(msg, sizeof msg, "%s: instantiation token mismatch: got %s, this binary of %s has %s",
                 fn, token ? token : "(null)", SCMIL_MODEL_NAME, SCMIL_GUID);
        if (logger) logger(env, fmi3Error, "logStatusError", msg);
        return NULL;
    }
    Instance *inst = layer_new(instanceName, model_exchange, emit3, (void *)logger, env, loggingOn);
    if (!inst) {
        if (logger) logger(env, fmi3Error, "logStatusError", "fmi3Instantiate: out of memory");
        return NULL;
    }
    inst->time_vr = 1;
    layer_event(inst, "%s: %s (instantiation token %s)", fn, SCMIL_MODEL_NAME, SCMIL_GUID);
    return inst;
}

/* ------------------------------------------------------------- common API */

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    return (fmi3Status)layer_set_debug_logging(I(c), "fmi3SetDebugLogging", loggingOn, nCategories,
                                               categories);
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible,
                                          fmi3Boolean loggingOn, fmi3InstanceEnvironment env,
                                          fmi3LogMessageCallback logMessage) {
    (void)resourcePath;
    (void)visible;
    return instantiate("fmi3InstantiateModelExchange", 1, instanceName, instantiationToken, loggingOn,
                       env, logMessage);
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible,
                                         fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
                                         fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment env, fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate) {
    (void)resourcePath;
    (void)visible;
    (void)eventModeUsed;      /* no events in co-simulation: event mode is never needed */
    (void)earlyReturnAllowed; /* never returns early */
    (void)requiredIntermediateVariables;
    (void)intermediateUpdate;
    if (nRequiredIntermediateVariables > 0) {
        if (logMessage)
            logMessage(env, fmi3Error, "logStatusError",
                       "fmi3InstantiateCoSimulation: intermediate variables are not supported");
        return NULL;
    }
    return instantiate("fmi3InstantiateCoSimulation", 0, instanceName, instantiationToken, loggingOn,
                       env, logMessage);
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible,
                                               fmi3Boolean loggingOn, fmi3InstanceEnvironment env,
                                               fmi3LogMessageCallback logMessage,
                                               fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName;
    (void)instantiationToken;
    (void)resourcePath;
    (void)visible;
    (void)loggingOn;
    (void)clockUpdate;
    (void)lockPreemption;
    (void)unlockPreemption;
    if (logMessage)
        logMessage(env, fmi3Error, "logStatusError",
                   "fmi3InstantiateScheduledExecution: scheduled execution is not supported");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance c) { layer_free(I(c)); }

fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined,
                                       fmi3Float64 stopTime) {
    (void)toleranceDefined;
    (void)tolerance;
    Instance *inst = I(c);
    int st = layer_setup(inst, "fmi3EnterInitializationMode", startTime, stopTimeDefined, stopTime);
    if (st != SL_OK) return (fmi3Status)st;
    return (fmi3Status)layer_enter_init(inst, "fmi3EnterInitializationMode");
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance c) {
    Instance *inst = I(c);
    return (fmi3Status)layer_exit_init(inst, "fmi3ExitInitializationMode", inst && inst->model_exchange);
}

fmi3Status fmi3EnterEventMode(fmi3Instance c) {
    return (fmi3Status)layer_enter_event_mode(I(c), "fmi3EnterEventMode");
}

fmi3Status fmi3Terminate(fmi3Instance c) { return (fmi3Status)layer_terminate(I(c), "fmi3Terminate"); }

fmi3Status fmi3Reset(fmi3Instance c) { return (fmi3Status)layer_reset(I(c), "fmi3Reset"); }

/* ------------------------------------------------------------- values */

fmi3Status fmi3GetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 values[],
                          size_t nValues) {
    if (!n_matches(I(c), "fmi3GetFloat64", nvr, nValues)) return fmi3Error;
    return (fmi3Status)layer_get(I(c), "fmi3GetFloat64", vr, nvr, SCMIL_REAL, values, NULL);
}

fmi3Status fmi3SetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                          const fmi3Float64 values[], size_t nValues) {
    if (!n_matches(I(c), "fmi3SetFloat64", nvr, nValues)) return fmi3Error;
    return (fmi3Status)layer_set(I(c), "fmi3SetFloat64", vr, nvr, SCMIL_REAL, values, NULL);
}

fmi3Status fmi3GetInt32(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3Int32 values[],
                        size_t nValues) {
    if (!n_matches(I(c), "fmi3GetInt32", nvr, nValues)) return fmi3Error;
    return (fmi3Status)layer_get(I(c), "fmi3GetInt32", vr, nvr, SCMIL_INTEGER, NULL, values);
}

fmi3Status fmi3SetInt32(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3Int32 values[],
                        size_t nValues) {
    if (!n_matches(I(c), "fmi3SetInt32", nvr, nValues)) return fmi3Error;
    return (fmi3Status)layer_set(I(c), "fmi3SetInt32", vr, nvr, SCMIL_INTEGER, NULL, values);
}

/* Types the model has no variables of: OK for zero value references, an error otherwise. */
#define NO_TYPE_GET(T)                                                                           \
    fmi3Status fmi3Get##T(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3##T values[], \
                          size_t nValues) {                                                      \
        (void)vr;                                                                                \
        (void)values;                                                                            \
        (void)nValues;                                                                           \
        return (fmi3Status)layer_no_variables_of_type(I(c), "fmi3Get" #T, nvr);                  \
    }
#define NO_TYPE_SET(T)                                                                           \
    fmi3Status fmi3Set##T(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,             \
                          const fmi3##T values[], size_t nValues) {                              \
        (void)vr;                                                                                \
        (void)values;                                                                            \
        (void)nValues;                                                                           \
        return (fmi3Status)layer_no_variables_of_type(I(c), "fmi3Set" #T, nvr);                  \
    }
#define NO_TYPE(T) NO_TYPE_GET(T) NO_TYPE_SET(T)

NO_TYPE(Float32)
NO_TYPE(Int8)
NO_TYPE(UInt8)
NO_TYPE(Int16)
NO_TYPE(UInt16)
NO_TYPE(UInt32)
NO_TYPE(Int64)
NO_TYPE(UInt64)
NO_TYPE(Boolean)
NO_TYPE(String)

fmi3Status fmi3GetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, size_t valueSizes[],
                         fmi3Binary values[], size_t nValues) {
    (void)vr;
    (void)valueSizes;
    (void)values;
    (void)nValues;
    return (fmi3Status)layer_no_variables_of_type(I(c), "fmi3GetBinary", nvr);
}

fmi3Status fmi3SetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const size_t valueSizes[],
                         const fmi3Binary values[], size_t nValues) {
    (void)vr;
    (void)valueSizes;
    (void)values;
    (void)nValues;
    return (fmi3Status)layer_no_variables_of_type(I(c), "fmi3SetBinary", nvr);
}

fmi3Status fmi3GetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3Clock values[]) {
    (void)vr;
    (void)values;
    return (fmi3Status)layer_no_variables_of_type(I(c), "fmi3GetClock", nvr);
}

fmi3Status fmi3SetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3Clock values[]) {
    (void)vr;
    (void)values;
    return (fmi3Status)layer_no_variables_of_type(I(c), "fmi3SetClock", nvr);
}

/* ------------------------------------------------------------- unsupported features */

#define UNSUPPORTED(fn, what) return (fmi3Status)layer_unsupported(I(c), fn, what)

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance c, fmi3ValueReference valueReference,
                                               size_t *nDependencies) {
    (void)valueReference;
    (void)nDependencies;
    UNSUPPORTED("fmi3GetNumberOfVariableDependencies", "dependency inquiry (see ModelStructure)");
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance c, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[], fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[],
                                       fmi3DependencyKind dependencyKinds[], size_t nDependencies) {
    (void)dependent;
    (void)elementIndicesOfDependent;
    (void)independents;
    (void)elementIndicesOfIndependents;
    (void)dependencyKinds;
    (void)nDependencies;
    UNSUPPORTED("fmi3GetVariableDependencies", "dependency inquiry (see ModelStructure)");
}

fmi3Status fmi3GetFMUState(fmi3Instance c, fmi3FMUState *FMUState) {
    (void)FMUState;
    UNSUPPORTED("fmi3GetFMUState", "getting the FMU state (canGetAndSetFMUState=false)");
}

fmi3Status fmi3SetFMUState(fmi3Instance c, fmi3FMUState FMUState) {
    (void)FMUState;
    UNSUPPORTED("fmi3SetFMUState", "setting the FMU state (canGetAndSetFMUState=false)");
}

fmi3Status fmi3FreeFMUState(fmi3Instance c, fmi3FMUState *FMUState) {
    (void)FMUState;
    UNSUPPORTED("fmi3FreeFMUState", "FMU state handling (canGetAndSetFMUState=false)");
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance c, fmi3FMUState FMUState, size_t *size) {
    (void)FMUState;
    (void)size;
    UNSUPPORTED("fmi3SerializedFMUStateSize", "serialization (canSerializeFMUState=false)");
}

fmi3Status fmi3SerializeFMUState(fmi3Instance c, fmi3FMUState FMUState, fmi3Byte serializedState[],
                                 size_t size) {
    (void)FMUState;
    (void)serializedState;
    (void)size;
    UNSUPPORTED("fmi3SerializeFMUState", "serialization (canSerializeFMUState=false)");
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance c, const fmi3Byte serializedState[], size_t size,
                                   fmi3FMUState *FMUState) {
    (void)serializedState;
    (void)size;
    (void)FMUState;
    UNSUPPORTED("fmi3DeserializeFMUState", "serialization (canSerializeFMUState=false)");
}

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance c, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                        const fmi3ValueReference knowns[], size_t nKnowns,
                                        const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[],
                                        size_t nSensitivity) {
    (void)unknowns;
    (void)nUnknowns;
    (void)knowns;
    (void)nKnowns;
    (void)seed;
    (void)nSeed;
    (void)sensitivity;
    (void)nSensitivity;
    UNSUPPORTED("fmi3GetDirectionalDerivative",
                "directional derivatives (providesDirectionalDerivatives=false)");
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance c, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                    const fmi3ValueReference knowns[], size_t nKnowns,
                                    const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[],
                                    size_t nSensitivity) {
    (void)unknowns;
    (void)nUnknowns;
    (void)knowns;
    (void)nKnowns;
    (void)seed;
    (void)nSeed;
    (void)sensitivity;
    (void)nSensitivity;
    UNSUPPORTED("fmi3GetAdjointDerivative", "adjoint derivatives (providesAdjointDerivatives=false)");
}

fmi3Status fmi3EnterConfigurationMode(fmi3Instance c) {
    UNSUPPORTED("fmi3EnterConfigurationMode", "configuration mode (no structural parameters)");
}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance c) {
    UNSUPPORTED("fmi3ExitConfigurationMode", "configuration mode (no structural parameters)");
}

fmi3Status fmi3GetIntervalDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                  fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[]) {
    (void)vr;
    (void)nvr;
    (void)intervals;
    (void)qualifiers;
    UNSUPPORTED("fmi3GetIntervalDecimal", "clocks");
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                   fmi3UInt64 counters[], fmi3UInt64 resolutions[],
                                   fmi3IntervalQualifier qualifiers[]) {
    (void)vr;
    (void)nvr;
    (void)counters;
    (void)resolutions;
    (void)qualifiers;
    UNSUPPORTED("fmi3GetIntervalFraction", "clocks");
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 shifts[]) {
    (void)vr;
    (void)nvr;
    (void)shifts;
    UNSUPPORTED("fmi3GetShiftDecimal", "clocks");
}

fmi3Status fmi3GetShiftFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                fmi3UInt64 counters[], fmi3UInt64 resolutions[]) {
    (void)vr;
    (void)nvr;
    (void)counters;
    (void)resolutions;
    UNSUPPORTED("fmi3GetShiftFraction", "clocks");
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                  const fmi3Float64 intervals[]) {
    (void)vr;
    (void)nvr;
    (void)intervals;
    UNSUPPORTED("fmi3SetIntervalDecimal", "clocks");
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                   const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    (void)vr;
    (void)nvr;
    (void)counters;
    (void)resolutions;
    UNSUPPORTED("fmi3SetIntervalFraction", "clocks");
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                               const fmi3Float64 shifts[]) {
    (void)vr;
    (void)nvr;
    (void)shifts;
    UNSUPPORTED("fmi3SetShiftDecimal", "clocks");
}

fmi3Status fmi3SetShiftFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    (void)vr;
    (void)nvr;
    (void)counters;
    (void)resolutions;
    UNSUPPORTED("fmi3SetShiftFraction", "clocks");
}

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance c) {
    UNSUPPORTED("fmi3EvaluateDiscreteStates", "clocked partitions");
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance c, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime) {
    (void)clockReference;
    (void)activationTime;
    UNSUPPORTED("fmi3ActivateModelPartition", "scheduled execution");
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                    const fmi3Int32 orders[], fmi3Float64 values[], size_t nValues) {
    (void)vr;
    (void)orders;
    (void)values;
    (void)nValues;
    if (nvr == 0) return fmi3OK;
    UNSUPPORTED("fmi3GetOutputDerivatives", "output derivatives (maxOutputDerivativeOrder=0)");
}

/* ------------------------------------------------------------- events (both interfaces) */

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance c, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation,
                                    fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged,
                                    fmi3Boolean *nextEventTimeDefined, fmi3Float64 *nextEventTime) {
    int changed = 0, terminate = 0, next_defined = 0;
    double next = 0.0;
    fmi3Status st = (fmi3Status)layer_update_discrete_states(I(c), "fmi3UpdateDiscreteStates", &changed,
                                                             &terminate, &next_defined, &next);
    if (st <= fmi3Warning) {
        if (discreteStatesNeedUpdate) *discreteStatesNeedUpdate = fmi3False; /* one update settles */
        if (terminateSimulation) *terminateSimulation = terminate ? fmi3True : fmi3False;
        if (nominalsOfContinuousStatesChanged) *nominalsOfContinuousStatesChanged = fmi3False;
        if (valuesOfContinuousStatesChanged) *valuesOfContinuousStatesChanged = changed ? fmi3True : fmi3False;
        if (nextEventTimeDefined) *nextEventTimeDefined = next_defined ? fmi3True : fmi3False;
        if (nextEventTime) *nextEventTime = next;
    }
    return st;
}

/* ------------------------------------------------------------- Model Exchange */

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance c) {
    return (fmi3Status)layer_enter_continuous_time_mode(I(c), "fmi3EnterContinuousTimeMode");
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance c, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint;
    int enter = 0, terminate = 0;
    fmi3Status st = (fmi3Status)layer_completed_integrator_step(I(c), "fmi3CompletedIntegratorStep",
                                                                &enter, &terminate);
    if (enterEventMode) *enterEventMode = enter ? fmi3True : fmi3False;
    if (terminateSimulation) *terminateSimulation = terminate ? fmi3True : fmi3False;
    return st;
}

fmi3Status fmi3SetTime(fmi3Instance c, fmi3Float64 time) {
    return (fmi3Status)layer_set_time(I(c), "fmi3SetTime", time);
}

fmi3Status fmi3SetContinuousStates(fmi3Instance c, const fmi3Float64 x[], size_t nx) {
    return (fmi3Status)layer_set_states(I(c), "fmi3SetContinuousStates", x, nx);
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance c, fmi3Float64 derivatives[], size_t nx) {
    return (fmi3Status)layer_get_derivatives(I(c), "fmi3GetContinuousStateDerivatives", derivatives, nx);
}

fmi3Status fmi3GetEventIndicators(fmi3Instance c, fmi3Float64 eventIndicators[], size_t ni) {
    return (fmi3Status)layer_get_event_indicators(I(c), "fmi3GetEventIndicators", eventIndicators, ni);
}

fmi3Status fmi3GetContinuousStates(fmi3Instance c, fmi3Float64 x[], size_t nx) {
    return (fmi3Status)layer_get_states(I(c), "fmi3GetContinuousStates", x, nx);
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance c, fmi3Float64 nominals[], size_t nx) {
    return (fmi3Status)layer_get_nominals(I(c), "fmi3GetNominalsOfContinuousStates", nominals, nx);
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance c, size_t *n) {
    if (!layer_allowed(I(c), "fmi3GetNumberOfEventIndicators", ALL_STATES & ~ST_FATAL)) return fmi3Error;
    if (n) *n = SCMIL_N_EVENT_INDICATORS;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance c, size_t *n) {
    if (!layer_allowed(I(c), "fmi3GetNumberOfContinuousStates", ALL_STATES & ~ST_FATAL)) return fmi3Error;
    if (n) *n = SCMIL_N_STATES;
    return fmi3OK;
}

/* ------------------------------------------------------------- co-simulation */

fmi3Status fmi3EnterStepMode(fmi3Instance c) {
    /* only reachable with eventModeUsed, and this FMU never asks for event handling */
    Instance *inst = I(c);
    if (inst && inst->model_exchange)
        return (fmi3Status)layer_unsupported(inst, "fmi3EnterStepMode", "this call on a Model Exchange instance");
    return (fmi3Status)layer_allowed(inst, "fmi3EnterStepMode", ST_STEP_COMPLETE) ? fmi3OK : fmi3Error;
}

fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 currentCommunicationPoint, fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *eventHandlingNeeded,
                      fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn,
                      fmi3Float64 *lastSuccessfulTime) {
    (void)noSetFMUStatePriorToCurrentPoint;
    Instance *inst = I(c);
    fmi3Status st = (fmi3Status)layer_do_step(inst, "fmi3DoStep", currentCommunicationPoint,
                                              communicationStepSize);
    if (eventHandlingNeeded) *eventHandlingNeeded = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    if (earlyReturn) *earlyReturn = fmi3False;
    if (lastSuccessfulTime && inst) *lastSuccessfulTime = inst->time;
    return st;
}
