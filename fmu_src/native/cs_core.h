/*
 * cs_core.h: the model API of the project's small co-simulation framework for FMUs written in C,
 * free of any FMI version.
 *
 * Layout as in the Modelica Association's Reference-FMUs: one shared co-simulation core
 * (cs_core.c: state machine, variable table, get/set, FMU state, logging, step checks) under a
 * thin layer of FMI functions per FMI version (fmi2_layer.c over fmi2_layer.h, fmi3_layer.c over
 * fmi3_layer.h); each model is one file of its own that defines
 *
 *     const cs_model CS_MODEL = { ... };
 *
 * with its declarative variable table and its hooks, and is built unchanged into an FMI 2.0 and
 * an FMI 3.0 FMU.  The values of the variables live in one struct of the model (``vars_size``
 * bytes; a cs_variable gives the offset of each value: a double for Real, an int for Integer and
 * Boolean), the model's memory in another (``memory_size`` bytes, plain data only); both, with
 * the core's state machine, form the FMU state.  ``derived_size`` bytes hold what ``setup``
 * computes from the parameters (a design, caches): not part of the FMU state, rebuilt by
 * ``setup`` when a state is restored. That ``setup`` runs in a scratch instance, on a copy of the
 * instance's derived bytes, which the instance takes only when it succeeds: a pointer kept in the
 * derived data must be one that ``setup`` itself sets.
 *
 * The rules are those of the project's Python slave base (fmu_src/base/slave.py): an illegal
 * call or refused value returns an error status (fmi2Error, fmi3Error) with the reason logged and
 * starts the error state, which only Reset and SetFMUState leave; a step that cannot be computed
 * returns a discard (Terminate stays legal); a fatal status is never returned.  A state that
 * SetFMUState refuses (its checksum, its contents, its parameters refused by ``setup``) returns
 * an error status with the reason and leaves the instance as it was.  See README.md here.
 *
 * The build (gacpp/fmu/native.py) compiles one layer, the core and one model as a single
 * translation unit, which is also what a source FMU ships (sources/<model>.c): the layer's
 * header (and, for FMI 3.0, the generated fmi3_types.h), the generated cs_facts.h, this file,
 * the model's generated table (if any), the model file, cs_core.c and the layer.  A model's own
 * exported functions use the names FMI2_Export and fmi2Component, which fmi3_layer.h gives in an
 * FMI 3.0 build too.
 */
#ifndef GACPP_CS_CORE_H
#define GACPP_CS_CORE_H

#include <stddef.h>

/* generated at build time: the step tolerances and the paper's numbers (gacpp/fmu/native.py) */
#include "cs_facts.h"

#define CS_REASON_SIZE 512  /* the first reason of the error state, kept in the FMU state */
#define CS_MESSAGE_SIZE 1024
#define CS_NUM_SIZE 48      /* buffer of cs_num */

typedef enum { CS_REAL = 0, CS_INTEGER, CS_BOOLEAN } cs_type;
typedef enum { CS_PARAMETER = 0, CS_INPUT, CS_OUTPUT, CS_LOCAL } cs_causality;
typedef enum { CS_FIXED = 0, CS_TUNABLE, CS_DISCRETE, CS_CONTINUOUS } cs_variability;

/* A further refusal of a Real or Integer value: NULL if acceptable, else the reason. */
typedef const char *(*cs_check)(double value);
const char *cs_positive(double value);    /* "must be > 0" (the Python base's `positive`) */
const char *cs_nonnegative(double value); /* "must be >= 0" */

/* One variable; its value reference is its index in the table. */
typedef struct {
    const char *name;
    cs_type type;
    cs_causality causality;
    cs_variability variability;
    size_t offset;  /* of its value in the model's variable struct */
    int has_start;  /* parameters, inputs and outputs with initial="exact" */
    double start;
    int has_min, has_max;
    double min, max;
    cs_check check;
    int has_safe;   /* outputs: the value taken when the error state begins */
    double safe;
} cs_variable;

typedef struct cs_instance cs_instance;

typedef enum {
    CS_OK = 0,  /* done */
    CS_DISCARD, /* a step that could not be computed (fmi2Discard / fmi3Discard) */
    CS_ERROR    /* refused (fmi2Error / fmi3Error, the error state) */
} cs_result;

typedef struct {
    const char *identifier;         /* modelIdentifier */
    const char *guid;
    unsigned int version;           /* of the model's part of the FMU state */
    const cs_variable *variables;
    size_t n_variables;
    size_t vars_size, memory_size, derived_size;
    int step_size_vr;               /* a Real parameter every step size must equal (rel. 1e-6), or -1 */
    /* optional: outputs read in initialization mode (after a set since the last call) */
    void (*initial_outputs)(cs_instance *inst);
    /* at ExitInitializationMode and when a state is restored: compute the derived data
     * (and, at initialisation, memory and outputs) from the parameters; CS_ERROR with the
     * reason in `why` refuses the parameters */
    cs_result (*setup)(cs_instance *inst, char *why, size_t size);
    /* advance from t to t + h: inputs -> memory -> outputs */
    cs_result (*step)(cs_instance *inst, double t, double h, char *why, size_t size);
    /* optional: NULL if the memory of a deserialized state is consistent, else the problem */
    const char *(*memory_problem)(const cs_instance *inst);
} cs_model;

extern const cs_model CS_MODEL; /* defined by the model file */

void *cs_vars(const cs_instance *inst);
void *cs_memory(const cs_instance *inst);
void *cs_derived(const cs_instance *inst);
double cs_start_time(const cs_instance *inst);
/* whether the host set variable vr since instantiation or reset (e.g. an input it connected) */
int cs_was_set(const cs_instance *inst, size_t vr);
/* the shortest text that reads back as the same double, laid out as Python's repr */
const char *cs_num(double value, char buf[CS_NUM_SIZE]);

#endif
