/*
 * fmi2_layer.c: every FMI 2.0 co-simulation function, a few lines over the core (cs_core.c).
 * Last in the translation unit of an FMI 2.0 build; every exported function is named through
 * fmi2Functions.h's macros.
 */

#include <stdarg.h>
#include <stdio.h>
#include <string.h>

#include "fmi2_layer.h"
#include "cs_core.h"

/* The host's logger is printf-style: the text goes as a format with every '%' doubled and no
 * variadic arguments (a plain callback shows "%%"). */
static void emit(fmi2CallbackLogger logger, fmi2ComponentEnvironment env, const char *name, fmi2Status status,
                 const char *category, const char *text)
{
    char escaped[2 * CS_MESSAGE_SIZE];
    size_t i, j = 0;
    for (i = 0; text[i] != '\0' && j + 2 < sizeof escaped; i++) {
        if (text[i] == '%') escaped[j++] = '%';
        escaped[j++] = text[i];
    }
    escaped[j] = '\0';
    logger(env, name, status, category, escaped);
}

static void cs_host_log(const cs_instance *inst, cs_status status, const char *category, const char *text)
{
    if (inst->host.logger != NULL) emit(inst->host.logger, inst->host.environment, inst->name, (fmi2Status)status,
                                        category, text);
}

static int cs_access_type(size_t vr) { return (int)M->variables[vr].type; }

#define INSTANCE(c) cs_instance *inst = (cs_instance *)(c); if (inst == NULL) return fmi2Error
#define RET(expr) return (fmi2Status)(expr)

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    const char *name = instanceName != NULL ? instanceName : "(null)";
    char text[CS_MESSAGE_SIZE];
    cs_instance *inst;
    (void)visible;
    if (functions == NULL) return NULL; /* no way to report anything */
    text[0] = '\0';
    if (instanceName == NULL || instanceName[0] == '\0')
        snprintf(text, sizeof text, "fmi2Instantiate: the instance name is missing");
    else if (fmuType != fmi2CoSimulation)
        snprintf(text, sizeof text, "fmi2Instantiate: %s is an FMI 2.0 co-simulation FMU only (fmuType = %d refused)",
                 M->identifier, (int)fmuType);
    else if (fmuGUID == NULL || strcmp(fmuGUID, M->guid) != 0)
        snprintf(text, sizeof text, "fmi2Instantiate: the GUID %s does not match this FMU's %s",
                 fmuGUID != NULL ? fmuGUID : "(null)", M->guid);
    inst = text[0] == '\0' ? new_instance(instanceName, functions->allocateMemory, functions->freeMemory) : NULL;
    if (inst == NULL && text[0] == '\0') snprintf(text, sizeof text, "fmi2Instantiate: out of memory");
    if (inst != NULL && load_start_values(inst, fmuResourceLocation, 1, text, sizeof text) != 0) {
        free_instance(inst);
        inst = NULL;
    }
    if (inst == NULL) {
        if (functions->logger != NULL && loggingOn) emit(functions->logger, functions->componentEnvironment, name,
                                                         fmi2Error, "logStatusError", text);
        return NULL;
    }
    inst->host.logger = functions->logger;
    inst->host.environment = functions->componentEnvironment;
    inst->logging_on = loggingOn ? 1 : 0;
    return inst;
}

void fmi2FreeInstance(fmi2Component c)
{
    if (c != NULL) free_instance((cs_instance *)c);
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    INSTANCE(c);
    RET(set_debug_logging(inst, "fmi2SetDebugLogging", loggingOn, nCategories, categories));
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    INSTANCE(c);
    RET(setup_experiment(inst, "fmi2SetupExperiment", toleranceDefined, tolerance, startTime, stopTimeDefined,
                         stopTime));
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    INSTANCE(c);
    RET(enter_initialization(inst, "fmi2EnterInitializationMode"));
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    INSTANCE(c);
    RET(exit_initialization(inst, "fmi2ExitInitializationMode"));
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    INSTANCE(c);
    RET(terminate(inst, "fmi2Terminate"));
}

fmi2Status fmi2Reset(fmi2Component c)
{
    INSTANCE(c);
    RET(reset(inst));
}

/* ------------------------------------------------------------------------------- get / set */

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    INSTANCE(c);
    RET(get_reals(inst, "fmi2GetReal", vr, nvr, value));
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[])
{
    size_t i;
    cs_status st;
    INSTANCE(c);
    st = check_get(inst, "fmi2GetInteger", vr, nvr, value, CS_INTEGER);
    if (st != CS_S_OK) RET(st);
    for (i = 0; i < nvr; i++) value[i] = *int_at(inst, vr[i]);
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[])
{
    size_t i;
    cs_status st;
    INSTANCE(c);
    st = check_get(inst, "fmi2GetBoolean", vr, nvr, value, CS_BOOLEAN);
    if (st != CS_S_OK) RET(st);
    for (i = 0; i < nvr; i++) value[i] = *int_at(inst, vr[i]) ? fmi2True : fmi2False;
    return fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[])
{
    INSTANCE(c);
    RET(foreign_access(inst, "fmi2GetString", vr, nvr, value, 0, "String")); /* no String variables */
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    INSTANCE(c);
    RET(set_reals(inst, "fmi2SetReal", vr, nvr, value));
}

static double int_value(const void *values, size_t i) { return (double)((const fmi2Integer *)values)[i]; }

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[])
{
    INSTANCE(c);
    RET(set_ints(inst, "fmi2SetInteger", vr, nvr, value, CS_INTEGER, int_value));
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[])
{
    INSTANCE(c);
    RET(set_ints(inst, "fmi2SetBoolean", vr, nvr, value, CS_BOOLEAN, int_value)); /* fmi2Boolean is an int */
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[])
{
    INSTANCE(c);
    RET(foreign_access(inst, "fmi2SetString", vr, nvr, value, 1, "String")); /* no String variables */
}

/* ------------------------------------------------------------------------------ FMU state */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    INSTANCE(c);
    RET(get_state(inst, "fmi2GetFMUstate", FMUstate));
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    INSTANCE(c);
    RET(set_state(inst, "fmi2SetFMUstate", FMUstate));
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    INSTANCE(c);
    RET(free_state(inst, "fmi2FreeFMUstate", FMUstate));
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size)
{
    INSTANCE(c);
    RET(serialized_size(inst, "fmi2SerializedFMUstateSize", FMUstate, size));
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size)
{
    INSTANCE(c);
    RET(serialize(inst, "fmi2SerializeFMUstate", FMUstate, (unsigned char *)serializedState, size));
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate)
{
    INSTANCE(c);
    RET(deserialize(inst, "fmi2DeSerializeFMUstate", (const unsigned char *)serializedState, size, FMUstate));
}

/* ---------------------------------------------------------------- not provided, inquiries */

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    {
        INSTANCE(c);
        RET(fail(inst, "fmi2GetDirectionalDerivative is not supported (providesDirectionalDerivative = false)"));
    }
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    (void)vr; (void)order; (void)value;
    {
        INSTANCE(c);
        if (nvr == 0) return fmi2OK;
        RET(fail(inst, "fmi2SetRealInputDerivatives is not supported (canInterpolateInputs = false: the inputs "
                 "are held over the step)"));
    }
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    (void)vr; (void)order; (void)value;
    {
        INSTANCE(c);
        if (nvr == 0) return fmi2OK;
        RET(fail(inst, "fmi2GetRealOutputDerivatives is not supported (maxOutputDerivativeOrder = 0)"));
    }
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    (void)noSetFMUStatePriorToCurrentPoint;
    {
        INSTANCE(c);
        RET(do_step(inst, currentCommunicationPoint, communicationStepSize));
    }
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    INSTANCE(c);
    RET(fail(inst, "fmi2CancelStep: there is no asynchronous step to cancel (fmi2DoStep always completes)"));
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    (void)s; (void)value;
    {
        INSTANCE(c);
        log_msg(inst, CS_S_DISCARD, "fmi2GetStatus: no status is available (fmi2DoStep never returns fmi2Pending)");
        return fmi2Discard;
    }
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    INSTANCE(c);
    if (value == NULL) RET(fail(inst, "fmi2GetRealStatus: value is a NULL pointer"));
    if (s != fmi2LastSuccessfulTime) {
        log_msg(inst, CS_S_DISCARD, "fmi2GetRealStatus: only fmi2LastSuccessfulTime is available");
        return fmi2Discard;
    }
    *value = inst->core->t_next; /* the end of the last completed step (the start time before any) */
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
{
    (void)s; (void)value;
    {
        INSTANCE(c);
        log_msg(inst, CS_S_DISCARD, "fmi2GetIntegerStatus: no Integer status is defined");
        return fmi2Discard;
    }
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    INSTANCE(c);
    if (value == NULL) RET(fail(inst, "fmi2GetBooleanStatus: value is a NULL pointer"));
    if (s != fmi2Terminated) {
        log_msg(inst, CS_S_DISCARD, "fmi2GetBooleanStatus: only fmi2Terminated is available");
        return fmi2Discard;
    }
    *value = inst->core->step_failed ? fmi2True : fmi2False; /* a failed step ends the run */
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{
    (void)s; (void)value;
    {
        INSTANCE(c);
        log_msg(inst, CS_S_DISCARD, "fmi2GetStringStatus: no String status is defined");
        return fmi2Discard;
    }
}
