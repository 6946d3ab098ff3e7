/*
 * fmi3_layer.h: what the FMI 3.0 layer (fmi3_layer.c) gives the core (cs_core.c): the FMI 3.0
 * headers, the host's callbacks kept in an instance, and the names of states, types and calls
 * in the messages.  First in the translation unit of an FMI 3.0 build (gacpp/fmu/native.py).
 */
#ifndef GACPP_FMI3_LAYER_H
#define GACPP_FMI3_LAYER_H

#include "fmi3Functions.h"

typedef struct {
    fmi3LogMessageCallback logger;
    fmi3InstanceEnvironment environment;
} cs_host;

#define CS_MODE_NAMES {"Instantiated", "Initialization Mode", "Step Mode", "Terminated", "error"}
#define CS_TYPE_NAMES {"Float64", "Int32", "Boolean", "String", "Enumeration", "?"}
#define CS_TXT_DO_STEP "fmi3DoStep"
#define CS_TXT_SETUP "fmi3EnterInitializationMode"
#define CS_TXT_ENTER_INIT "fmi3EnterInitializationMode"
#define CS_TXT_EXIT_INIT "fmi3ExitInitializationMode"
#define CS_TXT_TERMINATE "fmi3Terminate"
#define CS_TXT_RESET "fmi3Reset"
#define CS_TXT_SET_STATE "fmi3SetFMUState"
#define CS_TXT_STATE_ARG "FMUState"
#define CS_TXT_BOOLEANS "fmi3True (1) or fmi3False (0)"

/* A model's own exported functions (cs_core.h) use the FMI 2.0 names; in an FMI 3.0 build they
 * mean the same: exported, on the instance the host holds. */
#define FMI2_Export FMI3_Export
typedef fmi3Instance fmi2Component;

#endif
