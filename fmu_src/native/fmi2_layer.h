/*
 * fmi2_layer.h: what the FMI 2.0 layer (fmi2_layer.c) gives the core (cs_core.c): the FMI 2.0
 * headers, the host's callbacks kept in an instance, and the names of states, types and calls
 * in the messages.  First in the translation unit of an FMI 2.0 build (gacpp/fmu/native.py).
 */
#ifndef GACPP_FMI2_LAYER_H
#define GACPP_FMI2_LAYER_H

#include "fmi2Functions.h"

typedef struct {
    fmi2CallbackLogger logger;
    fmi2ComponentEnvironment environment;
} cs_host;

#define CS_MODE_NAMES {"instantiated", "initializationMode", "stepComplete", "terminated", "error"}
#define CS_TYPE_NAMES {"Real", "Integer", "Boolean", "String", "Enumeration", "?"}
#define CS_TXT_DO_STEP "fmi2DoStep"
#define CS_TXT_SETUP "fmi2SetupExperiment"
#define CS_TXT_ENTER_INIT "fmi2EnterInitializationMode"
#define CS_TXT_EXIT_INIT "fmi2ExitInitializationMode"
#define CS_TXT_TERMINATE "fmi2Terminate"
#define CS_TXT_RESET "fmi2Reset"
#define CS_TXT_SET_STATE "fmi2SetFMUstate"
#define CS_TXT_STATE_ARG "FMUstate"
#define CS_TXT_BOOLEANS "fmi2True (1) or fmi2False (0)"

#endif
