/*
 * fmi3_layer.c: every FMI 3.0 function, a few lines over the core (cs_core.c), for a
 * co-simulation FMU without event mode, clocks, intermediate update or output derivatives
 * (README.md here says why).  Last in the translation unit of an FMI 3.0 build; every exported
 * function is named through fmi3Functions.h's macros.
 *
 * The variables of the model keep their types: Real is Float64, Integer is Int32, Boolean is
 * Boolean, and an Integer whose values are named choices is an Enumeration (read and written
 * with fmi3GetInt64/fmi3SetInt64), as fmi3_types.h, generated with the model description, says.
 * Every variable is a scalar, so nValues must equal nValueReferences.  The independent variable
 * FMI 3.0 asks for, `time` (value reference CS_TIME_VR, after the model's), reads as the
 * current communication point and cannot be set.
 */

#include <stdio.h>
#include <string.h>

#include "fmi3_layer.h"
#include "cs_core.h"
#include "fmi3_types.h"

typedef char cs_fmi3_boolean_is_a_byte[sizeof(fmi3Boolean) == 1 ? 1 : -1]; /* read as bytes when set */

static void cs_host_log(const cs_instance *inst, cs_status status, const char *category, const char *text)
{
    if (inst->host.logger != NULL) inst->host.logger(inst->host.environment, (fmi3Status)status, category, text);
}

static int cs_access_type(size_t vr)
{
    if (M->variables[vr].type == CS_INTEGER && vr < CS_N_TYPE_FLAGS && CS_ENUMERATION[vr]) return CS_T_ENUMERATION;
    return (int)M->variables[vr].type;
}

#define INSTANCE(c) cs_instance *inst = (cs_instance *)(c); if (inst == NULL) return fmi3Error
#define RET(expr) return (fmi3Status)(expr)

/* A function of a feature this FMU does not have: refused, the error state begins. */
#define NOT_PROVIDED(c, ...) do { INSTANCE(c); RET(fail(inst, __VA_ARGS__)); } while (0)
#define NOT_MODEL_EXCHANGE(c, call) \
    NOT_PROVIDED(c, "%s: %s is a co-simulation FMU (no model exchange)", call, M->identifier)

const char *fmi3GetVersion(void) { return fmi3Version; }

static void log_refusal(fmi3LogMessageCallback logger, fmi3InstanceEnvironment env, fmi3Boolean logging_on,
                        const char *text)
{
    if (logger != NULL && logging_on) logger(env, fmi3Error, "logStatusError", text);
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment, fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate)
{
    char text[CS_MESSAGE_SIZE];
    cs_instance *inst;
    (void)visible;
    (void)earlyReturnAllowed;       /* a step always completes: it never returns early */
    (void)requiredIntermediateVariables;
    (void)intermediateUpdate;       /* never called: providesIntermediateUpdate = false */
    text[0] = '\0';
    if (instanceName == NULL || instanceName[0] == '\0')
        snprintf(text, sizeof text, "fmi3InstantiateCoSimulation: the instance name is missing");
    else if (instantiationToken == NULL || strcmp(instantiationToken, M->guid) != 0)
        snprintf(text, sizeof text, "fmi3InstantiateCoSimulation: the instantiation token %s does not match this "
                 "FMU's %s", instantiationToken != NULL ? instantiationToken : "(null)", M->guid);
    else if (eventModeUsed)
        snprintf(text, sizeof text, "fmi3InstantiateCoSimulation: %s has no event mode (hasEventMode = false): "
                 "eventModeUsed = true refused", M->identifier);
    else if (nRequiredIntermediateVariables > 0)
        snprintf(text, sizeof text, "fmi3InstantiateCoSimulation: %s provides no intermediate update "
                 "(providesIntermediateUpdate = false): %lu required intermediate variables refused", M->identifier,
                 (unsigned long)nRequiredIntermediateVariables);
    else if (CS_N_TYPE_FLAGS != M->n_variables)
        snprintf(text, sizeof text, "fmi3InstantiateCoSimulation: the FMI 3.0 type table has %lu entries, the model "
                 "%lu variables (a build error)", (unsigned long)CS_N_TYPE_FLAGS, (unsigned long)M->n_variables);
    inst = text[0] == '\0' ? new_instance(instanceName, NULL, NULL) : NULL;
    if (inst == NULL && text[0] == '\0') snprintf(text, sizeof text, "fmi3InstantiateCoSimulation: out of memory");
    if (inst != NULL && load_start_values(inst, resourcePath, 0, text, sizeof text) != 0) {
        free_instance(inst);
        inst = NULL;
    }
    if (inst == NULL) {
        log_refusal(logMessage, instanceEnvironment, loggingOn, text);
        return NULL;
    }
    inst->host.logger = logMessage;
    inst->host.environment = instanceEnvironment;
    inst->logging_on = loggingOn ? 1 : 0;
    return inst;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage)
{
    char text[CS_MESSAGE_SIZE];
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible;
    snprintf(text, sizeof text, "fmi3InstantiateModelExchange: %s is an FMI 3.0 co-simulation FMU only",
             M->identifier);
    log_refusal(logMessage, instanceEnvironment, loggingOn, text);
    return NULL;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption)
{
    char text[CS_MESSAGE_SIZE];
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible;
    (void)clockUpdate; (void)lockPreemption; (void)unlockPreemption;
    snprintf(text, sizeof text, "fmi3InstantiateScheduledExecution: %s is an FMI 3.0 co-simulation FMU only",
             M->identifier);
    log_refusal(logMessage, instanceEnvironment, loggingOn, text);
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance)
{
    if (instance != NULL) free_instance((cs_instance *)instance);
}

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[])
{
    INSTANCE(instance);
    RET(set_debug_logging(inst, "fmi3SetDebugLogging", loggingOn, nCategories, categories));
}

/* ----------------------------------------------------------------------------- mode calls */

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime)
{
    const char *call = "fmi3EnterInitializationMode";
    cs_status st;
    INSTANCE(instance);
    st = setup_experiment(inst, call, toleranceDefined, tolerance, startTime, stopTimeDefined, stopTime);
    if (st != CS_S_OK) RET(st);
    RET(enter_initialization(inst, call));
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance)
{
    INSTANCE(instance);
    RET(exit_initialization(inst, "fmi3ExitInitializationMode"));
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance)
{
    NOT_PROVIDED(instance, "fmi3EnterEventMode: %s has no event mode (hasEventMode = false)", M->identifier);
}

fmi3Status fmi3EnterStepMode(fmi3Instance instance)
{
    NOT_PROVIDED(instance, "fmi3EnterStepMode: %s has no event mode to leave (hasEventMode = false)", M->identifier);
}

fmi3Status fmi3Terminate(fmi3Instance instance)
{
    INSTANCE(instance);
    RET(terminate(inst, "fmi3Terminate"));
}

fmi3Status fmi3Reset(fmi3Instance instance)
{
    INSTANCE(instance);
    RET(reset(inst));
}

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance)
{
    NOT_PROVIDED(instance, "fmi3EnterConfigurationMode: %s has no structural parameters", M->identifier);
}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance)
{
    NOT_PROVIDED(instance, "fmi3ExitConfigurationMode: %s has no structural parameters", M->identifier);
}

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance)
{
    NOT_PROVIDED(instance, "fmi3EvaluateDiscreteStates: %s has no event mode and no clocks", M->identifier);
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation, fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged, fmi3Boolean *nextEventTimeDefined,
                                    fmi3Float64 *nextEventTime)
{
    (void)discreteStatesNeedUpdate; (void)terminateSimulation; (void)nominalsOfContinuousStatesChanged;
    (void)valuesOfContinuousStatesChanged; (void)nextEventTimeDefined; (void)nextEventTime;
    NOT_PROVIDED(instance, "fmi3UpdateDiscreteStates: %s has no event mode (hasEventMode = false)", M->identifier);
}

/* ------------------------------------------------------------------------------- get / set */

/* Every variable is a scalar: one value per value reference. */
static cs_status check_count(cs_instance *inst, const char *call, size_t nvr, size_t n_values)
{
    if (n_values == nvr) return CS_S_OK;
    return fail(inst, "%s: nValues = %lu but nValueReferences = %lu (every variable of this FMU is a scalar)", call,
                (unsigned long)n_values, (unsigned long)nvr);
}

#define COUNTED(call) cs_status st; INSTANCE(instance); \
    st = check_count(inst, call, nValueReferences, nValues); if (st != CS_S_OK) RET(st)

/* Whether the value references name the independent variable (not one of the model's). */
static int names_time(const fmi3ValueReference vr[], size_t nvr)
{
    size_t i;
    if (vr == NULL) return 0;
    for (i = 0; i < nvr; i++)
        if (vr[i] == CS_TIME_VR) return 1;
    return 0;
}

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          fmi3Float64 values[], size_t nValues)
{
    const char *call = "fmi3GetFloat64";
    size_t i;
    COUNTED("fmi3GetFloat64");
    if (!names_time(valueReferences, nValueReferences) || values == NULL)
        RET(get_reals(inst, call, valueReferences, nValueReferences, values));
    for (i = 0; i < nValueReferences; i++) { /* time among them: one at a time */
        if (valueReferences[i] == CS_TIME_VR) values[i] = inst->core->t_next; /* the current communication point */
        else if ((st = get_reals(inst, call, valueReferences + i, 1, values + i)) != CS_S_OK) RET(st);
    }
    return fmi3OK;
}

fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        fmi3Int32 values[], size_t nValues)
{
    size_t i;
    COUNTED("fmi3GetInt32");
    st = check_get(inst, "fmi3GetInt32", valueReferences, nValueReferences, values, CS_INTEGER);
    if (st != CS_S_OK) RET(st);
    for (i = 0; i < nValueReferences; i++) values[i] = (fmi3Int32)*int_at(inst, valueReferences[i]);
    return fmi3OK;
}

fmi3Status fmi3GetInt64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        fmi3Int64 values[], size_t nValues)
{
    size_t i;
    COUNTED("fmi3GetInt64");
    st = check_get(inst, "fmi3GetInt64", valueReferences, nValueReferences, values, CS_T_ENUMERATION);
    if (st != CS_S_OK) RET(st);
    for (i = 0; i < nValueReferences; i++) values[i] = (fmi3Int64)*int_at(inst, valueReferences[i]);
    return fmi3OK;
}

fmi3Status fmi3GetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          fmi3Boolean values[], size_t nValues)
{
    size_t i;
    COUNTED("fmi3GetBoolean");
    st = check_get(inst, "fmi3GetBoolean", valueReferences, nValueReferences, values, CS_BOOLEAN);
    if (st != CS_S_OK) RET(st);
    for (i = 0; i < nValueReferences; i++) values[i] = *int_at(inst, valueReferences[i]) ? fmi3True : fmi3False;
    return fmi3OK;
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          const fmi3Float64 values[], size_t nValues)
{
    COUNTED("fmi3SetFloat64");
    if (names_time(valueReferences, nValueReferences)) {
        if (inst->core->mode == M_ERROR) RET(refuse_in_error(inst, "fmi3SetFloat64"));
        RET(fail(inst, "fmi3SetFloat64: value reference %u is the independent variable 'time', which cannot be set",
                 CS_TIME_VR));
    }
    RET(set_reals(inst, "fmi3SetFloat64", valueReferences, nValueReferences, values));
}

static double int32_value(const void *values, size_t i) { return (double)((const fmi3Int32 *)values)[i]; }
static double int64_value(const void *values, size_t i) { return (double)((const fmi3Int64 *)values)[i]; }
/* the byte itself: a Boolean other than 0 or 1 is refused, as in FMI 2.0 */
static double boolean_value(const void *values, size_t i) { return (double)((const unsigned char *)values)[i]; }

fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        const fmi3Int32 values[], size_t nValues)
{
    COUNTED("fmi3SetInt32");
    RET(set_ints(inst, "fmi3SetInt32", valueReferences, nValueReferences, values, CS_INTEGER, int32_value));
}

fmi3Status fmi3SetInt64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        const fmi3Int64 values[], size_t nValues)
{
    COUNTED("fmi3SetInt64");
    RET(set_ints(inst, "fmi3SetInt64", valueReferences, nValueReferences, values, CS_T_ENUMERATION, int64_value));
}

fmi3Status fmi3SetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          const fmi3Boolean values[], size_t nValues)
{
    COUNTED("fmi3SetBoolean");
    RET(set_ints(inst, "fmi3SetBoolean", valueReferences, nValueReferences, values, CS_BOOLEAN, boolean_value));
}

/* The types no variable has: the checks only (an unknown reference, a variable of another type). */
#define FOREIGN(name, type_name, is_set, ctype)                                                               \
    fmi3Status name(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, \
                    ctype values[], size_t nValues)                                                             \
    {                                                                                                           \
        COUNTED(#name);                                                                                         \
        RET(foreign_access(inst, #name, valueReferences, nValueReferences, values, is_set, type_name));        \
    }

FOREIGN(fmi3GetFloat32, "Float32", 0, fmi3Float32)
FOREIGN(fmi3GetInt8, "Int8", 0, fmi3Int8)
FOREIGN(fmi3GetUInt8, "UInt8", 0, fmi3UInt8)
FOREIGN(fmi3GetInt16, "Int16", 0, fmi3Int16)
FOREIGN(fmi3GetUInt16, "UInt16", 0, fmi3UInt16)
FOREIGN(fmi3GetUInt32, "UInt32", 0, fmi3UInt32)
FOREIGN(fmi3GetUInt64, "UInt64", 0, fmi3UInt64)
FOREIGN(fmi3GetString, "String", 0, fmi3String)
FOREIGN(fmi3SetFloat32, "Float32", 1, const fmi3Float32)
FOREIGN(fmi3SetInt8, "Int8", 1, const fmi3Int8)
FOREIGN(fmi3SetUInt8, "UInt8", 1, const fmi3UInt8)
FOREIGN(fmi3SetInt16, "Int16", 1, const fmi3Int16)
FOREIGN(fmi3SetUInt16, "UInt16", 1, const fmi3UInt16)
FOREIGN(fmi3SetUInt32, "UInt32", 1, const fmi3UInt32)
FOREIGN(fmi3SetUInt64, "UInt64", 1, const fmi3UInt64)
FOREIGN(fmi3SetString, "String", 1, const fmi3String)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         size_t valueSizes[], fmi3Binary values[], size_t nValues)
{
    (void)valueSizes;
    {
        COUNTED("fmi3GetBinary");
        RET(foreign_access(inst, "fmi3GetBinary", valueReferences, nValueReferences, values, 0, "Binary"));
    }
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         const size_t valueSizes[], const fmi3Binary values[], size_t nValues)
{
    (void)valueSizes;
    {
        COUNTED("fmi3SetBinary");
        RET(foreign_access(inst, "fmi3SetBinary", valueReferences, nValueReferences, values, 1, "Binary"));
    }
}

/* --------------------------------------------------------------------- clocks (none) */

#define NO_CLOCK(name, is_set, array)                                                                         \
    do {                                                                                                      \
        INSTANCE(instance);                                                                                   \
        RET(foreign_access(inst, name, valueReferences, nValueReferences, array, is_set, "Clock"));          \
    } while (0)

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        fmi3Clock values[])
{
    NO_CLOCK("fmi3GetClock", 0, values);
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        const fmi3Clock values[])
{
    NO_CLOCK("fmi3SetClock", 1, values);
}

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[])
{
    (void)qualifiers;
    NO_CLOCK("fmi3GetIntervalDecimal", 0, intervals);
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[],
                                   fmi3IntervalQualifier qualifiers[])
{
    (void)resolutions; (void)qualifiers;
    NO_CLOCK("fmi3GetIntervalFraction", 0, counters);
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, fmi3Float64 shifts[])
{
    NO_CLOCK("fmi3GetShiftDecimal", 0, shifts);
}

fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[])
{
    (void)resolutions;
    NO_CLOCK("fmi3GetShiftFraction", 0, counters);
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, const fmi3Float64 intervals[])
{
    NO_CLOCK("fmi3SetIntervalDecimal", 1, intervals);
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, const fmi3UInt64 counters[], const fmi3UInt64 resolutions[])
{
    (void)resolutions;
    NO_CLOCK("fmi3SetIntervalFraction", 1, counters);
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, const fmi3Float64 shifts[])
{
    NO_CLOCK("fmi3SetShiftDecimal", 1, shifts);
}

fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, const fmi3UInt64 counters[], const fmi3UInt64 resolutions[])
{
    (void)resolutions;
    NO_CLOCK("fmi3SetShiftFraction", 1, counters);
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime)
{
    (void)clockReference; (void)activationTime;
    NOT_PROVIDED(instance, "fmi3ActivateModelPartition: %s is a co-simulation FMU (no scheduled execution)",
                 M->identifier);
}

/* ---------------------------------------------------------------------------- dependencies */

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference,
                                               size_t *nDependencies)
{
    (void)valueReference; (void)nDependencies;
    NOT_PROVIDED(instance, "fmi3GetNumberOfVariableDependencies is not supported (the dependencies are those of "
                 "the model description's ModelStructure)");
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[], fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[], fmi3DependencyKind dependencyKinds[],
                                       size_t nDependencies)
{
    (void)dependent; (void)elementIndicesOfDependent; (void)independents; (void)elementIndicesOfIndependents;
    (void)dependencyKinds; (void)nDependencies;
    NOT_PROVIDED(instance, "fmi3GetVariableDependencies is not supported (the dependencies are those of the model "
                 "description's ModelStructure)");
}

/* ------------------------------------------------------------------------------ FMU state */

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    INSTANCE(instance);
    RET(get_state(inst, "fmi3GetFMUState", FMUState));
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState)
{
    INSTANCE(instance);
    RET(set_state(inst, "fmi3SetFMUState", FMUState));
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    INSTANCE(instance);
    RET(free_state(inst, "fmi3FreeFMUState", FMUState));
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size)
{
    INSTANCE(instance);
    RET(serialized_size(inst, "fmi3SerializedFMUStateSize", FMUState, size));
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[],
                                 size_t size)
{
    INSTANCE(instance);
    RET(serialize(inst, "fmi3SerializeFMUState", FMUState, serializedState, size));
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size,
                                   fmi3FMUState *FMUState)
{
    INSTANCE(instance);
    RET(deserialize(inst, "fmi3DeserializeFMUState", serializedState, size, FMUState));
}

/* ------------------------------------------------------------------------ derivatives (none) */

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                        const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                        size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity)
{
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed; (void)sensitivity;
    (void)nSensitivity;
    NOT_PROVIDED(instance, "fmi3GetDirectionalDerivative is not supported (providesDirectionalDerivatives = false)");
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                    const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                    size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity)
{
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed; (void)sensitivity;
    (void)nSensitivity;
    NOT_PROVIDED(instance, "fmi3GetAdjointDerivative is not supported (providesAdjointDerivatives = false)");
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Int32 orders[], fmi3Float64 values[],
                                    size_t nValues)
{
    (void)valueReferences; (void)orders; (void)values; (void)nValues;
    {
        INSTANCE(instance);
        if (nValueReferences == 0) return fmi3OK;
        RET(fail(inst, "fmi3GetOutputDerivatives is not supported (maxOutputDerivativeOrder = 0)"));
    }
}

/* -------------------------------------------------------------------------------- stepping */

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint, fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *eventHandlingNeeded,
                      fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime)
{
    cs_status st;
    INSTANCE(instance);
    (void)noSetFMUStatePriorToCurrentPoint;
    if (eventHandlingNeeded == NULL || terminateSimulation == NULL || earlyReturn == NULL || lastSuccessfulTime == NULL)
        RET(fail(inst, "fmi3DoStep: eventHandlingNeeded, terminateSimulation, earlyReturn and lastSuccessfulTime "
                 "must not be NULL pointers"));
    st = do_step(inst, currentCommunicationPoint, communicationStepSize);
    *eventHandlingNeeded = fmi3False;
    *earlyReturn = fmi3False;
    *terminateSimulation = inst->core->step_failed ? fmi3True : fmi3False; /* a failed step ends the run */
    *lastSuccessfulTime = inst->core->t_next; /* the end of the last completed step (the start time before any) */
    RET(st);
}

/* --------------------------------------------------------------------- model exchange (none) */

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance)
{
    NOT_MODEL_EXCHANGE(instance, "fmi3EnterContinuousTimeMode");
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation)
{
    (void)noSetFMUStatePriorToCurrentPoint; (void)enterEventMode; (void)terminateSimulation;
    NOT_MODEL_EXCHANGE(instance, "fmi3CompletedIntegratorStep");
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time)
{
    (void)time;
    NOT_MODEL_EXCHANGE(instance, "fmi3SetTime");
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates)
{
    (void)continuousStates; (void)nContinuousStates;
    NOT_MODEL_EXCHANGE(instance, "fmi3SetContinuousStates");
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                             size_t nContinuousStates)
{
    (void)derivatives; (void)nContinuousStates;
    NOT_MODEL_EXCHANGE(instance, "fmi3GetContinuousStateDerivatives");
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t nEventIndicators)
{
    (void)eventIndicators; (void)nEventIndicators;
    NOT_MODEL_EXCHANGE(instance, "fmi3GetEventIndicators");
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[], size_t nContinuousStates)
{
    (void)continuousStates; (void)nContinuousStates;
    NOT_MODEL_EXCHANGE(instance, "fmi3GetContinuousStates");
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[], size_t nContinuousStates)
{
    (void)nominals; (void)nContinuousStates;
    NOT_MODEL_EXCHANGE(instance, "fmi3GetNominalsOfContinuousStates");
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators)
{
    (void)nEventIndicators;
    NOT_MODEL_EXCHANGE(instance, "fmi3GetNumberOfEventIndicators");
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates)
{
    (void)nContinuousStates;
    NOT_MODEL_EXCHANGE(instance, "fmi3GetNumberOfContinuousStates");
}
