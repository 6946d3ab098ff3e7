/*
 * fmi2_cs.c: the FMI 2.0 co-simulation functions over one shared core, for every C FMU of the
 * project (see fmi2_cs.h).  Two parts:
 *
 *   the core      the instance, logging, the error state, the variable table's get/set rules,
 *                 the FMU state (a versioned, checksummed blob), the step checks;
 *   fmi2Functions each exported FMI 2.0 function, a few lines over the core.
 *
 * Per-instance memory only (no globals besides constant tables), so two instances share
 * nothing.  Every exported function is named through fmi2Functions.h's macros.
 */

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2_cs.h"

#define CS_STATE_MAGIC 0x31534347u /* "GCS1" */
#define CS_STATE_FORMAT 1u
#define CS_COMM_RTOL 1e-9      /* t continues the last step: the Python base's COMM_POINT_RTOL */
#define CS_STEP_SIZE_RTOL 1e-6 /* the step size equals the step-size parameter: STEP_SIZE_RTOL */
#define CS_ALIGN(n) (((n) + 7u) & ~(size_t)7u)

/* ============================================================================================ */
/* the core                                                                                     */
/* ============================================================================================ */

enum { M_INSTANTIATED = 0, M_INITIALIZATION, M_STEP, M_TERMINATED, M_ERROR, N_MODES };
static const char *const MODE_NAMES[N_MODES] = {
    "instantiated", "initializationMode", "stepComplete", "terminated", "error"};

enum { CAT_WARNING = 0, CAT_DISCARD, CAT_ERROR, CAT_FATAL, CAT_ALL, N_CATEGORIES };
static const char *const CATEGORY_NAMES[N_CATEGORIES] = {
    "logStatusWarning", "logStatusDiscard", "logStatusError", "logStatusFatal", "logAll"};

static const char *const TYPE_NAMES[] = {"Real", "Integer", "Boolean", "String"};
#define CS_STRING ((cs_type)3) /* no variable has it: a get/set of Strings names the variable's type */
static const char *const KIND_NAMES[] = {"parameter", "input", "output", "local"};
static const char *const VARIABILITY_NAMES[] = {"fixed", "tunable", "discrete", "continuous"};

/* The core's part of the FMU state (plain data; doubles first, no inner padding). */
typedef struct {
    double start_time, stop_time, tolerance;
    double t_next; /* the communication point the next doStep must start at */
    double last_h, steps;
    int mode, step_failed, stop_defined, tolerance_defined, experiment_set, setup_done, init_dirty, spare;
    char reason[CS_REASON_SIZE]; /* the first reason of the error state */
} cs_core;

/* Header of an FMU state; its serialized form is header + payload, native byte order. */
typedef struct {
    unsigned int magic, format, version, size;
    unsigned int checksum; /* FNV-1a of the payload */
    unsigned int spare;
    char model[40];        /* modelIdentifier: a state of another model is refused */
} cs_header;

struct cs_instance {
    fmi2CallbackLogger logger;
    fmi2CallbackAllocateMemory allocate;
    fmi2CallbackFreeMemory release;
    fmi2ComponentEnvironment environment;
    char *name;
    int logging_on;
    int category_on[N_CATEGORIES];
    /* the payload of the FMU state: core | written flags | variables | memory */
    unsigned char *payload;
    size_t payload_size;
    cs_core *core;
    unsigned char *written;
    unsigned char *vars;
    unsigned char *memory;
    void *derived;
    size_t n_real_outputs;
    size_t *real_outputs; /* value references of the Real outputs: checked after every step */
};

static const cs_model *const M = &CS_MODEL;

static size_t off_written(void) { return CS_ALIGN(sizeof(cs_core)); }
static size_t off_vars(void) { return CS_ALIGN(off_written() + M->n_variables); }
static size_t off_memory(void) { return CS_ALIGN(off_vars() + M->vars_size); }
static size_t payload_size(void) { return CS_ALIGN(off_memory() + M->memory_size); }

void *cs_vars(const cs_instance *inst) { return inst->vars; }
void *cs_memory(const cs_instance *inst) { return inst->memory; }
void *cs_derived(const cs_instance *inst) { return inst->derived; }
double cs_start_time(const cs_instance *inst) { return inst->core->start_time; }
int cs_was_set(const cs_instance *inst, size_t vr) { return vr < M->n_variables && inst->written[vr]; }

const char *cs_positive(double value) { return value > 0 ? NULL : "must be > 0"; }
const char *cs_nonnegative(double value) { return value >= 0 ? NULL : "must be >= 0"; }

const char *cs_num(double v, char buf[CS_NUM_SIZE])
{
    char tmp[CS_NUM_SIZE];
    int prec, e;
    if (isnan(v)) return "nan";
    if (isinf(v)) return v > 0 ? "inf" : "-inf";
    if (v == 0.0) return signbit(v) ? "-0.0" : "0.0";
    for (prec = 0; prec < 17; prec++) {
        snprintf(tmp, sizeof tmp, "%.*e", prec, v);
        if (strtod(tmp, NULL) == v) break;
    }
    e = atoi(strchr(tmp, 'e') + 1);
    if (e < -4 || e >= 16) {
        memcpy(buf, tmp, sizeof tmp);
    } else {
        snprintf(buf, CS_NUM_SIZE, "%.*f", prec > e ? prec - e : 0, v);
        if (strchr(buf, '.') == NULL) strcat(buf, ".0");
    }
    return buf;
}

static double *real_at(const cs_instance *inst, size_t vr) { return (double *)(inst->vars + M->variables[vr].offset); }
static int *int_at(const cs_instance *inst, size_t vr) { return (int *)(inst->vars + M->variables[vr].offset); }

/* ---------------------------------------------------------------------------------- logging */

static int category_of(fmi2Status status)
{
    switch (status) {
    case fmi2Warning: return CAT_WARNING;
    case fmi2Discard: return CAT_DISCARD;
    case fmi2Error: return CAT_ERROR;
    case fmi2Fatal: return CAT_FATAL;
    default: return CAT_ALL;
    }
}

/* The host's logger is printf-style: the text goes as a format with every '%' doubled and no
 * variadic arguments (a plain callback shows "%%"). */
static void emit(fmi2CallbackLogger logger, fmi2ComponentEnvironment env, const char *name, fmi2Status status,
                 const char *text)
{
    char escaped[2 * CS_MESSAGE_SIZE];
    size_t i, j = 0;
    for (i = 0; text[i] != '\0' && j + 2 < sizeof escaped; i++) {
        if (text[i] == '%') escaped[j++] = '%';
        escaped[j++] = text[i];
    }
    escaped[j] = '\0';
    logger(env, name, status, CATEGORY_NAMES[category_of(status)], escaped);
}

static void log_text(cs_instance *inst, fmi2Status status, const char *text)
{
    int cat = category_of(status);
    if (inst->logger == NULL || !inst->logging_on) return;
    if (!inst->category_on[cat] && !inst->category_on[CAT_ALL]) return;
    emit(inst->logger, inst->environment, inst->name, status, text);
}

static void log_msg(cs_instance *inst, fmi2Status status, const char *fmt, ...)
{
    char text[CS_MESSAGE_SIZE];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(text, sizeof text, fmt, ap);
    va_end(ap);
    log_text(inst, status, text);
}

/* ---------------------------------------------------------------------------- error state */

static void apply_safe_outputs(cs_instance *inst)
{
    size_t i;
    for (i = 0; i < M->n_variables; i++)
        if (M->variables[i].has_safe) *real_at(inst, i) = M->variables[i].safe;
}

static void enter_error(cs_instance *inst, const char *text, int step_failed)
{
    cs_core *c = inst->core;
    if (c->mode != M_ERROR) {
        size_t len = strlen(text);
        if (len >= CS_REASON_SIZE) len = CS_REASON_SIZE - 1;
        memcpy(c->reason, text, len);
        c->reason[len] = '\0';
        c->mode = M_ERROR;
        c->step_failed = step_failed;
        apply_safe_outputs(inst);
    }
}

/* An illegal call or refused value: logged, the error state begins, fmi2Error. */
static fmi2Status fail(cs_instance *inst, const char *fmt, ...)
{
    char text[CS_MESSAGE_SIZE];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(text, sizeof text, fmt, ap);
    va_end(ap);
    enter_error(inst, text, 0);
    log_text(inst, fmi2Error, text);
    return fmi2Error;
}

/* A step that could not be computed: fmi2Discard (FMI "stepFailed": fmi2Terminate is legal). */
static fmi2Status fail_step(cs_instance *inst, const char *text)
{
    enter_error(inst, text, 1);
    log_text(inst, fmi2Discard, text);
    return fmi2Discard;
}

/* A call that changes something, in the error state: refused, repeating the first reason. */
static fmi2Status refuse_in_error(cs_instance *inst, const char *what)
{
    if (inst->core->step_failed)
        log_msg(inst, fmi2Error, "%s refused: the last step failed (%s); call fmi2SetFMUstate, fmi2Terminate or "
                "fmi2Reset", what, inst->core->reason);
    else
        log_msg(inst, fmi2Error, "%s refused: the instance is in the error state (%s); call fmi2Reset or "
                "fmi2SetFMUstate", what, inst->core->reason);
    return fmi2Error;
}

/* A mode call in the wrong state. */
static fmi2Status illegal_mode(cs_instance *inst, const char *call, const char *allowed)
{
    if (inst->core->mode == M_ERROR) return refuse_in_error(inst, call);
    return fail(inst, "%s is not allowed in the state %s (allowed: %s)", call, MODE_NAMES[inst->core->mode], allowed);
}

/* ------------------------------------------------------------------------------- instance */

static void set_defaults(cs_instance *inst)
{
    size_t i;
    memset(inst->payload, 0, inst->payload_size);
    if (M->derived_size) memset(inst->derived, 0, M->derived_size);
    for (i = 0; i < M->n_variables; i++) {
        const cs_variable *v = &M->variables[i];
        double value = v->has_start ? v->start : (v->has_safe ? v->safe : 0.0);
        if (v->type == CS_REAL) *real_at(inst, i) = value;
        else *int_at(inst, i) = (int)value;
    }
    inst->core->mode = M_INSTANTIATED;
}

static cs_instance *new_instance(const char *name, const fmi2CallbackFunctions *f)
{
    fmi2CallbackAllocateMemory allocate = calloc;
    fmi2CallbackFreeMemory release = free;
    cs_instance *inst;
    int i;
    if (f->allocateMemory != NULL && f->freeMemory != NULL) {
        allocate = f->allocateMemory;
        release = f->freeMemory;
    }
    inst = (cs_instance *)allocate(1, sizeof(cs_instance));
    if (inst == NULL) return NULL;
    inst->allocate = allocate;
    inst->release = release;
    inst->payload_size = payload_size();
    inst->name = (char *)allocate(strlen(name) + 1, 1);
    inst->payload = (unsigned char *)allocate(1, inst->payload_size);
    inst->derived = allocate(1, M->derived_size ? M->derived_size : 1);
    inst->real_outputs = (size_t *)allocate(M->n_variables + 1, sizeof(size_t));
    if (inst->name == NULL || inst->payload == NULL || inst->derived == NULL || inst->real_outputs == NULL) {
        if (inst->name) release(inst->name);
        if (inst->payload) release(inst->payload);
        if (inst->derived) release(inst->derived);
        if (inst->real_outputs) release(inst->real_outputs);
        release(inst);
        return NULL;
    }
    for (i = 0; i < (int)M->n_variables; i++)
        if (M->variables[i].causality == CS_OUTPUT && M->variables[i].type == CS_REAL)
            inst->real_outputs[inst->n_real_outputs++] = (size_t)i;
    strcpy(inst->name, name);
    inst->core = (cs_core *)inst->payload;
    inst->written = inst->payload + off_written();
    inst->vars = inst->payload + off_vars();
    inst->memory = inst->payload + off_memory();
    inst->logger = f->logger;
    inst->environment = f->componentEnvironment;
    for (i = 0; i < N_CATEGORIES; i++) inst->category_on[i] = 1;
    set_defaults(inst);
    return inst;
}

static void free_instance(cs_instance *inst)
{
    fmi2CallbackFreeMemory release = inst->release;
    release(inst->name);
    release(inst->payload);
    release(inst->derived);
    release(inst->real_outputs);
    release(inst);
}

/* ------------------------------------------------------------------------- variable rules */

static int readable(const cs_instance *inst, const cs_variable *v)
{
    int mode = inst->core->mode;
    if (mode != M_INSTANTIATED) return 1;
    return v->has_start && (v->causality == CS_PARAMETER || v->causality == CS_INPUT);
}

static int settable_in(const cs_variable *v, int mode)
{
    if (v->causality == CS_INPUT || (v->causality == CS_PARAMETER && v->variability == CS_TUNABLE))
        return mode == M_INSTANTIATED || mode == M_INITIALIZATION || mode == M_STEP;
    if (v->causality == CS_PARAMETER) return mode == M_INSTANTIATED || mode == M_INITIALIZATION;
    return 0;
}

/* NULL if value may be stored in variable v, else why not (the Python base's refusal). */
static const char *value_problem(const cs_variable *v, double value, char *buf, size_t size)
{
    char a[CS_NUM_SIZE];
    if (v->type == CS_BOOLEAN)
        return (value == 0.0 || value == 1.0) ? NULL : "expected fmi2True (1) or fmi2False (0)";
    if (!isfinite(value)) return "the value is not finite";
    if (v->has_min && value < v->min) {
        if (v->type == CS_REAL) snprintf(buf, size, "below the minimum %s", cs_num(v->min, a));
        else snprintf(buf, size, "below the minimum %d", (int)v->min);
        return buf;
    }
    if (v->has_max && value > v->max) {
        if (v->type == CS_REAL) snprintf(buf, size, "above the maximum %s", cs_num(v->max, a));
        else snprintf(buf, size, "above the maximum %d", (int)v->max);
        return buf;
    }
    return v->check != NULL ? v->check(value) : NULL;
}

static const char *value_text(const cs_variable *v, double value, char buf[CS_NUM_SIZE])
{
    if (v->type == CS_REAL) return cs_num(value, buf);
    if (v->type == CS_BOOLEAN && (value == 0.0 || value == 1.0)) return value != 0.0 ? "True" : "False";
    snprintf(buf, CS_NUM_SIZE, "%d", (int)value);
    return buf;
}

/* Checks shared by every get and set: arrays, value references, types. */
static fmi2Status check_access(cs_instance *inst, const char *call, const fmi2ValueReference vr[], size_t nvr,
                               const void *values, cs_type type)
{
    size_t i;
    if (nvr > 0 && (vr == NULL || values == NULL))
        return fail(inst, "%s: nvr = %lu but a NULL array was passed", call, (unsigned long)nvr);
    for (i = 0; i < nvr; i++) {
        if (vr[i] >= M->n_variables) return fail(inst, "%s: unknown value reference %u", call, vr[i]);
        if (M->variables[vr[i]].type != type)
            return fail(inst, "%s: value reference %u is the %s '%s', not a %s", call, vr[i],
                        TYPE_NAMES[M->variables[vr[i]].type], M->variables[vr[i]].name, TYPE_NAMES[type]);
    }
    return fmi2OK;
}

static fmi2Status check_get(cs_instance *inst, const char *call, const fmi2ValueReference vr[], size_t nvr,
                            const void *values, cs_type type)
{
    size_t i;
    fmi2Status st = check_access(inst, call, vr, nvr, values, type);
    if (st != fmi2OK) return st;
    for (i = 0; i < nvr; i++) {
        const cs_variable *v = &M->variables[vr[i]];
        if (!readable(inst, v))
            return fail(inst, "%s: %s '%s' has no value in the state %s (outputs are defined from "
                        "fmi2EnterInitializationMode on)", call, KIND_NAMES[v->causality], v->name,
                        MODE_NAMES[inst->core->mode]);
    }
    if (inst->core->mode == M_INITIALIZATION && inst->core->init_dirty) {
        inst->core->init_dirty = 0;
        if (M->initial_outputs != NULL) M->initial_outputs(inst);
    }
    return fmi2OK;
}

/* Every value is checked before any is stored: a refused call changes nothing. */
static fmi2Status check_set(cs_instance *inst, const char *call, const fmi2ValueReference vr[], size_t nvr,
                            const void *values, cs_type type, const double *value)
{
    char what[CS_MESSAGE_SIZE], a[CS_NUM_SIZE], why[128];
    size_t i;
    fmi2Status st = check_access(inst, call, vr, nvr, values, type);
    if (st != fmi2OK) return st;
    for (i = 0; i < nvr; i++) {
        const cs_variable *v = &M->variables[vr[i]];
        int mode = inst->core->mode;
        const char *problem;
        if (mode == M_ERROR) {
            snprintf(what, sizeof what, "%s of '%s'", call, v->name);
            return refuse_in_error(inst, what);
        }
        if (!settable_in(v, mode)) {
            int m, n = 0;
            if (v->causality == CS_OUTPUT || v->causality == CS_LOCAL)
                return fail(inst, "%s: %s '%s' cannot be set (value %s refused)", call, KIND_NAMES[v->causality],
                            v->name, value_text(v, value[i], a));
            what[0] = '\0';
            for (m = 0; m < N_MODES; m++)
                if (settable_in(v, m)) n += snprintf(what + n, sizeof what - n, "%s%s", n ? ", " : "", MODE_NAMES[m]);
            return fail(inst, "%s: %s %s '%s' cannot be set in the state %s (value %s refused; allowed in: %s)", call,
                        VARIABILITY_NAMES[v->variability], KIND_NAMES[v->causality], v->name, MODE_NAMES[mode],
                        value_text(v, value[i], a), what);
        }
        problem = value_problem(v, value[i], why, sizeof why);
        if (problem != NULL)
            return fail(inst, "%s: %s '%s' = %s refused: %s", call, KIND_NAMES[v->causality], v->name,
                        value_text(v, value[i], a), problem);
    }
    return fmi2OK;
}

static void stored(cs_instance *inst, fmi2ValueReference vr)
{
    inst->written[vr] = 1;
    inst->core->init_dirty = 1;
}

/* "name=value, ..." of the Real outputs that are not finite (empty: all are). */
static void nonfinite_outputs(const cs_instance *inst, char *buf, size_t size)
{
    size_t i, n = 0;
    double zero = 0.0;
    char a[CS_NUM_SIZE];
    buf[0] = '\0';
    for (i = 0; i < inst->n_real_outputs; i++) zero += *real_at(inst, inst->real_outputs[i]) * 0.0;
    if (zero == 0.0) return; /* the common case: x * 0 is NaN only for a NaN or an infinity */
    for (i = 0; i < inst->n_real_outputs; i++) {
        size_t vr = inst->real_outputs[i];
        if (!isfinite(*real_at(inst, vr)) && n < size)
            n += snprintf(buf + n, size - n, "%s%s=%s", n ? ", " : "", M->variables[vr].name,
                          cs_num(*real_at(inst, vr), a));
    }
}

/* ------------------------------------------------------------------------------ stepping */

static int is_close(double a, double b, double h)
{
    double scale = fabs(a) > fabs(b) ? fabs(a) : fabs(b);
    double tol = CS_COMM_RTOL * scale;
    if (CS_COMM_RTOL * h > tol) tol = CS_COMM_RTOL * h;
    return a == b || fabs(a - b) <= tol;
}

/* Why doStep(t, h) is illegal, or NULL (the Python base's _step_refusal). */
static const char *step_problem(const cs_instance *inst, double t, double h, char *buf, size_t size)
{
    const cs_core *c = inst->core;
    char a[CS_NUM_SIZE], b[CS_NUM_SIZE];
    if (!isfinite(t) || !isfinite(h)) return "t and h must be finite";
    if (!(h > 0.0)) {
        snprintf(buf, size, "the step size h = %s must be > 0", cs_num(h, a));
        return buf;
    }
    if (!is_close(t, c->t_next, h)) {
        snprintf(buf, size, "the communication point t = %s does not continue the last one (expected t = %s)",
                 cs_num(t, a), cs_num(c->t_next, b));
        return buf;
    }
    if (c->stop_defined && t + h > c->stop_time && !is_close(t + h, c->stop_time, h)) {
        snprintf(buf, size, "t + h is past the stop time %s given to fmi2SetupExperiment (t + h = %s)",
                 cs_num(c->stop_time, a), cs_num(t + h, b));
        return buf;
    }
    if (M->step_size_vr >= 0) {
        double ts = *real_at(inst, (size_t)M->step_size_vr);
        double scale = fabs(h) > fabs(ts) ? fabs(h) : fabs(ts);
        if (!(fabs(h - ts) <= CS_STEP_SIZE_RTOL * scale)) {
            snprintf(buf, size, "the step size h = %s differs from the sampling period %s = %s", cs_num(h, a),
                     M->variables[M->step_size_vr].name, cs_num(ts, b));
            return buf;
        }
    }
    return NULL;
}

static fmi2Status do_step(cs_instance *inst, double t, double h)
{
    cs_core *c = inst->core;
    char a[CS_NUM_SIZE], b[CS_NUM_SIZE], why[CS_MESSAGE_SIZE], text[CS_MESSAGE_SIZE];
    const char *problem;
    cs_result r;
    if (c->mode == M_ERROR) return refuse_in_error(inst, "fmi2DoStep");
    if (c->mode != M_STEP)
        return illegal_mode(inst, "fmi2DoStep", "stepComplete, i.e. after fmi2ExitInitializationMode and before "
                            "fmi2Terminate");
    problem = step_problem(inst, t, h, why, sizeof why);
    if (problem != NULL) return fail(inst, "fmi2DoStep(t=%s, h=%s): %s", cs_num(t, a), cs_num(h, b), problem);
    why[0] = '\0';
    r = M->step(inst, t, h, why, sizeof why);
    if (r == CS_ERROR) return fail(inst, "fmi2DoStep(t=%s, h=%s): %s", cs_num(t, a), cs_num(h, b), why);
    if (r == CS_DISCARD) {
        snprintf(text, sizeof text, "fmi2DoStep(t=%s, h=%s) failed: %s", cs_num(t, a), cs_num(h, b), why);
        return fail_step(inst, text);
    }
    nonfinite_outputs(inst, why, sizeof why);
    if (why[0] != '\0') {
        snprintf(text, sizeof text, "fmi2DoStep(t=%s, h=%s): the step produced non-finite outputs: %s",
                 cs_num(t, a), cs_num(h, b), why);
        return fail_step(inst, text);
    }
    c->t_next = t + h;
    c->last_h = h;
    c->steps += 1.0;
    return fmi2OK;
}

/* ------------------------------------------------------------------------------ FMU state */

static unsigned int checksum_of(const unsigned char *p, size_t n)
{
    unsigned int h = 2166136261u;
    size_t i;
    for (i = 0; i < n; i++) h = (h ^ p[i]) * 16777619u;
    return h;
}

static size_t state_size(void) { return sizeof(cs_header) + payload_size(); }

/* the model field of this FMU's states: the identifier, NUL-padded */
static int is_our_model(const char field[40])
{
    char ours[40];
    memset(ours, 0, sizeof ours);
    strncpy(ours, M->identifier, sizeof ours - 1);
    return memcmp(field, ours, sizeof ours) == 0;
}

static int state_is_ours(const void *s)
{
    const cs_header *hd = (const cs_header *)s;
    return s != NULL && hd->magic == CS_STATE_MAGIC && hd->format == CS_STATE_FORMAT && hd->version == M->version &&
           hd->size == state_size() && is_our_model(hd->model);
}

static void write_header(cs_header *hd, const unsigned char *payload)
{
    memset(hd, 0, sizeof *hd);
    hd->magic = CS_STATE_MAGIC;
    hd->format = CS_STATE_FORMAT;
    hd->version = M->version;
    hd->size = (unsigned int)state_size();
    strncpy(hd->model, M->identifier, sizeof hd->model - 1);
    hd->checksum = checksum_of(payload, payload_size());
}

/* NULL if a payload read from outside (a deserialized state) is consistent, else the problem
 * (written into why when the model's setup refuses it). The payload is first copied into a
 * scratch instance (the host's bytes need not be aligned), where the model's own checks and
 * its setup read it: a state that passes is one that fmi2SetFMUstate can restore. */
static const char *payload_problem(const unsigned char *payload, cs_instance *scratch, char *why, size_t size)
{
    const cs_core *c = scratch->core;
    const char *problem;
    size_t i;
    memcpy(scratch->payload, payload, scratch->payload_size);
    if (c->mode < 0 || c->mode >= N_MODES) return "the state machine's state is not one of this FMU's";
    if (!isfinite(c->start_time) || !isfinite(c->stop_time) || !isfinite(c->tolerance) || !isfinite(c->t_next) ||
        !isfinite(c->last_h) || !isfinite(c->steps))
        return "a time is not finite";
    if ((c->step_failed & ~1) || (c->stop_defined & ~1) || (c->tolerance_defined & ~1) || (c->experiment_set & ~1) ||
        (c->setup_done & ~1) || (c->init_dirty & ~1))
        return "a flag is neither 0 nor 1";
    if (memchr(c->reason, '\0', CS_REASON_SIZE) == NULL) return "the error text is not terminated";
    if ((c->mode == M_STEP || c->mode == M_TERMINATED) && !c->setup_done)
        return "the state is past initialisation but its design was never set up";
    for (i = 0; i < M->n_variables; i++) {
        const cs_variable *v = &M->variables[i];
        double value = v->type == CS_REAL ? *real_at(scratch, i) : (double)*int_at(scratch, i);
        if (scratch->written[i] & ~1) return "a flag is neither 0 nor 1";
        if (v->causality == CS_PARAMETER || v->causality == CS_INPUT || v->type != CS_REAL) {
            if (value_problem(v, value, why, size) != NULL) return "a variable has a value it would refuse";
        } else if (!isfinite(value)) {
            return "a value is not finite";
        }
    }
    problem = M->memory_problem != NULL ? M->memory_problem(scratch) : NULL;
    if (problem == NULL && c->setup_done) {
        char reason[CS_MESSAGE_SIZE];
        reason[0] = '\0';
        if (M->setup(scratch, reason, sizeof reason) != CS_OK) {
            snprintf(why, size, "its parameters are refused: %s", reason);
            return why;
        }
    }
    return problem;
}

/* Put a checked payload into the instance: like the Python base, setup runs again on the
 * restored parameters (it rebuilds the derived data), then variables and memory are restored. */
static fmi2Status restore(cs_instance *inst, const unsigned char *payload)
{
    char why[CS_MESSAGE_SIZE];
    memcpy(inst->payload, payload, inst->payload_size);
    if (inst->core->setup_done) {
        why[0] = '\0';
        if (M->setup(inst, why, sizeof why) != CS_OK) {
            inst->core->mode = M_INSTANTIATED; /* so that fail() records this reason */
            return fail(inst, "fmi2SetFMUstate: the restored parameters are refused: %s", why);
        }
        memcpy(inst->payload, payload, inst->payload_size);
    }
    return fmi2OK;
}

/* ============================================================================================ */
/* fmi2Functions                                                                                */
/* ============================================================================================ */

#define INSTANCE(c) cs_instance *inst = (cs_instance *)(c); if (inst == NULL) return fmi2Error

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    const char *name = instanceName != NULL ? instanceName : "(null)";
    char text[CS_MESSAGE_SIZE];
    cs_instance *inst;
    (void)fmuResourceLocation; /* no resources */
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
    inst = text[0] == '\0' ? new_instance(instanceName, functions) : NULL;
    if (inst == NULL && text[0] == '\0') snprintf(text, sizeof text, "fmi2Instantiate: out of memory");
    if (inst == NULL) {
        if (functions->logger != NULL && loggingOn) emit(functions->logger, functions->componentEnvironment, name,
                                                         fmi2Error, text);
        return NULL;
    }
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
    size_t i;
    int j;
    INSTANCE(c);
    if (nCategories > 0 && categories == NULL)
        return fail(inst, "fmi2SetDebugLogging: nCategories = %lu but a NULL array was passed",
                    (unsigned long)nCategories);
    for (i = 0; i < nCategories; i++) {
        for (j = 0; j < N_CATEGORIES; j++)
            if (categories[i] != NULL && strcmp(categories[i], CATEGORY_NAMES[j]) == 0) break;
        if (j == N_CATEGORIES)
            return fail(inst, "fmi2SetDebugLogging: unknown log category '%s' (known: logStatusWarning, "
                        "logStatusDiscard, logStatusError, logStatusFatal, logAll)",
                        categories[i] != NULL ? categories[i] : "(null)");
    }
    if (nCategories == 0) { /* every category */
        inst->logging_on = loggingOn ? 1 : 0;
        for (j = 0; j < N_CATEGORIES; j++) inst->category_on[j] = loggingOn ? 1 : 0;
    } else { /* the listed categories only; the others keep their setting */
        for (i = 0; i < nCategories; i++)
            for (j = 0; j < N_CATEGORIES; j++)
                if (strcmp(categories[i], CATEGORY_NAMES[j]) == 0) inst->category_on[j] = loggingOn ? 1 : 0;
        if (loggingOn) inst->logging_on = 1;
    }
    return fmi2OK;
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    char a[CS_NUM_SIZE], b[CS_NUM_SIZE];
    cs_core *core;
    INSTANCE(c);
    core = inst->core;
    if (core->mode != M_INSTANTIATED) return illegal_mode(inst, "fmi2SetupExperiment", "instantiated");
    if (!isfinite(startTime))
        return fail(inst, "fmi2SetupExperiment: startTime = %s is not finite", cs_num(startTime, a));
    if (stopTimeDefined && !(isfinite(stopTime) && stopTime >= startTime))
        return fail(inst, "fmi2SetupExperiment: stopTime = %s must be finite and >= startTime = %s",
                    cs_num(stopTime, a), cs_num(startTime, b));
    if (toleranceDefined && !(isfinite(tolerance) && tolerance >= 0.0))
        return fail(inst, "fmi2SetupExperiment: tolerance = %s must be finite and >= 0", cs_num(tolerance, a));
    core->start_time = startTime;
    core->stop_defined = stopTimeDefined ? 1 : 0;
    core->stop_time = stopTimeDefined ? stopTime : 0.0;
    core->tolerance_defined = toleranceDefined ? 1 : 0;
    core->tolerance = toleranceDefined ? tolerance : 0.0;
    core->t_next = startTime;
    core->experiment_set = 1;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    fmi2Status status = fmi2OK;
    INSTANCE(c);
    if (inst->core->mode != M_INSTANTIATED) return illegal_mode(inst, "fmi2EnterInitializationMode", "instantiated");
    if (!inst->core->experiment_set) {
        log_msg(inst, fmi2Warning, "fmi2EnterInitializationMode without fmi2SetupExperiment: startTime = 0 assumed");
        inst->core->t_next = inst->core->start_time;
        status = fmi2Warning;
    }
    inst->core->mode = M_INITIALIZATION;
    inst->core->init_dirty = 1;
    return status;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    char why[CS_MESSAGE_SIZE];
    cs_core *core;
    INSTANCE(c);
    core = inst->core;
    if (core->mode != M_INITIALIZATION) return illegal_mode(inst, "fmi2ExitInitializationMode", "initializationMode");
    why[0] = '\0';
    if (M->setup(inst, why, sizeof why) != CS_OK)
        return fail(inst, "fmi2ExitInitializationMode: parameters refused or setup failed: %s", why);
    core->setup_done = 1;
    nonfinite_outputs(inst, why, sizeof why);
    if (why[0] != '\0') return fail(inst, "fmi2ExitInitializationMode: setup left non-finite outputs: %s", why);
    core->t_next = core->start_time;
    core->last_h = 0.0;
    core->steps = 0.0;
    core->mode = M_STEP;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    INSTANCE(c);
    if (inst->core->mode == M_ERROR && inst->core->step_failed) { /* FMI 2.0: legal after a failed step */
        inst->core->mode = M_TERMINATED;
        return fmi2OK;
    }
    if (inst->core->mode != M_STEP) return illegal_mode(inst, "fmi2Terminate", "stepComplete, or after a failed step");
    inst->core->mode = M_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c)
{
    INSTANCE(c);
    set_defaults(inst); /* every variable back to its start value, as a fresh instance */
    return fmi2OK;
}

/* ------------------------------------------------------------------------------- get / set */

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    size_t i;
    fmi2Status st;
    INSTANCE(c);
    st = check_get(inst, "fmi2GetReal", vr, nvr, value, CS_REAL);
    if (st != fmi2OK) return st;
    for (i = 0; i < nvr; i++) value[i] = *real_at(inst, vr[i]);
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[])
{
    size_t i;
    fmi2Status st;
    INSTANCE(c);
    st = check_get(inst, "fmi2GetInteger", vr, nvr, value, CS_INTEGER);
    if (st != fmi2OK) return st;
    for (i = 0; i < nvr; i++) value[i] = *int_at(inst, vr[i]);
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[])
{
    size_t i;
    fmi2Status st;
    INSTANCE(c);
    st = check_get(inst, "fmi2GetBoolean", vr, nvr, value, CS_BOOLEAN);
    if (st != fmi2OK) return st;
    for (i = 0; i < nvr; i++) value[i] = *int_at(inst, vr[i]) ? fmi2True : fmi2False;
    return fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[])
{
    INSTANCE(c);
    return check_access(inst, "fmi2GetString", vr, nvr, value, CS_STRING); /* no String variables */
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    size_t i;
    fmi2Status st;
    INSTANCE(c);
    st = check_set(inst, "fmi2SetReal", vr, nvr, value, CS_REAL, value);
    if (st != fmi2OK) return st;
    for (i = 0; i < nvr; i++) {
        *real_at(inst, vr[i]) = value[i];
        stored(inst, vr[i]);
    }
    return fmi2OK;
}

#define CS_SET_INTS(call, type_code)                                                                      \
    double buf[64];                                                                                       \
    size_t i, j;                                                                                          \
    fmi2Status st;                                                                                        \
    INSTANCE(c);                                                                                          \
    if (nvr > 0 && (vr == NULL || value == NULL)) return check_access(inst, call, vr, nvr, value, type_code); \
    for (j = 0; j < nvr; j += 64) { /* check in blocks of 64, store only when all are accepted */        \
        size_t n = nvr - j < 64 ? nvr - j : 64;                                                           \
        for (i = 0; i < n; i++) buf[i] = (double)value[j + i];                                            \
        st = check_set(inst, call, vr + j, n, value + j, type_code, buf);                                 \
        if (st != fmi2OK) return st;                                                                      \
    }                                                                                                     \
    for (i = 0; i < nvr; i++) {                                                                           \
        *int_at(inst, vr[i]) = (int)value[i];                                                             \
        stored(inst, vr[i]);                                                                              \
    }                                                                                                     \
    return fmi2OK

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[])
{
    CS_SET_INTS("fmi2SetInteger", CS_INTEGER);
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[])
{
    CS_SET_INTS("fmi2SetBoolean", CS_BOOLEAN);
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[])
{
    INSTANCE(c);
    if (inst->core->mode == M_ERROR) return refuse_in_error(inst, "fmi2SetString");
    return check_access(inst, "fmi2SetString", vr, nvr, value, CS_STRING); /* no String variables */
}

/* ------------------------------------------------------------------------------ FMU state */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    unsigned char *s;
    INSTANCE(c);
    if (FMUstate == NULL) return fail(inst, "fmi2GetFMUstate: FMUstate is a NULL pointer");
    s = (unsigned char *)*FMUstate;
    if (s != NULL && !state_is_ours(s))
        return fail(inst, "fmi2GetFMUstate: *FMUstate is neither NULL nor a state of this FMU");
    if (s == NULL) {
        s = (unsigned char *)inst->allocate(1, state_size());
        if (s == NULL) return fail(inst, "fmi2GetFMUstate: out of memory");
    }
    memcpy(s + sizeof(cs_header), inst->payload, inst->payload_size);
    write_header((cs_header *)s, s + sizeof(cs_header));
    *FMUstate = s;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    INSTANCE(c);
    if (FMUstate == NULL) return fail(inst, "fmi2SetFMUstate: the FMU state is a NULL pointer");
    if (!state_is_ours(FMUstate)) return fail(inst, "fmi2SetFMUstate: not a state of this FMU");
    return restore(inst, (const unsigned char *)FMUstate + sizeof(cs_header)); /* also leaves the error state */
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    INSTANCE(c);
    if (FMUstate == NULL) return fail(inst, "fmi2FreeFMUstate: FMUstate is a NULL pointer");
    if (*FMUstate == NULL) return fmi2OK;
    if (!state_is_ours(*FMUstate)) return fail(inst, "fmi2FreeFMUstate: not a state of this FMU");
    ((cs_header *)*FMUstate)->magic = 0;
    inst->release(*FMUstate);
    *FMUstate = NULL;
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size)
{
    INSTANCE(c);
    if (size == NULL) return fail(inst, "fmi2SerializedFMUstateSize: size is a NULL pointer");
    if (!state_is_ours(FMUstate)) return fail(inst, "fmi2SerializedFMUstateSize: not a state of this FMU");
    *size = state_size();
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size)
{
    INSTANCE(c);
    if (!state_is_ours(FMUstate)) return fail(inst, "fmi2SerializeFMUstate: not a state of this FMU");
    if (serializedState == NULL) return fail(inst, "fmi2SerializeFMUstate: the byte array is a NULL pointer");
    if (size < state_size())
        return fail(inst, "fmi2SerializeFMUstate: size = %lu is too small (%lu bytes needed)", (unsigned long)size,
                    (unsigned long)state_size());
    memcpy(serializedState, FMUstate, state_size());
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate)
{
    const char *pre = "fmi2DeSerializeFMUstate";
    cs_header hd;
    cs_instance *scratch;
    const char *problem;
    char why[CS_MESSAGE_SIZE];
    unsigned char *s;
    fmi2CallbackFunctions f;
    INSTANCE(c);
    if (FMUstate == NULL) return fail(inst, "%s: FMUstate is a NULL pointer", pre);
    if (serializedState == NULL) return fail(inst, "%s: the byte array is a NULL pointer", pre);
    if (size < sizeof hd)
        return fail(inst, "%s: %lu bytes are not a serialized state of this FMU (%lu expected)", pre,
                    (unsigned long)size, (unsigned long)state_size());
    memcpy(&hd, serializedState, sizeof hd);
    if (hd.magic != CS_STATE_MAGIC)
        return fail(inst, "%s: the bytes are not a serialized state of this FMU (wrong magic number)", pre);
    if (!is_our_model(hd.model)) {
        char name[40];
        size_t i;
        for (i = 0; i < sizeof name - 1 && hd.model[i] != '\0'; i++)
            name[i] = (hd.model[i] >= 32 && hd.model[i] < 127) ? hd.model[i] : '?';
        name[i] = '\0';
        return fail(inst, "%s: the bytes are not a serialized state of this FMU: the state belongs to the model "
                    "'%s', not to '%s'", pre, name, M->identifier);
    }
    if (hd.format != CS_STATE_FORMAT || hd.version != M->version)
        return fail(inst, "%s: the state has format %u, version %u; this FMU reads format %u, version %u", pre,
                    hd.format, hd.version, CS_STATE_FORMAT, M->version);
    if (size != state_size() || hd.size != state_size())
        return fail(inst, "%s: the state has %lu bytes (its header says %u); this FMU's have %lu", pre,
                    (unsigned long)size, hd.size, (unsigned long)state_size());
    if (hd.checksum != checksum_of((const unsigned char *)serializedState + sizeof hd, payload_size()))
        return fail(inst, "%s: corrupt state: the checksum does not match", pre);
    s = (unsigned char *)*FMUstate;
    if (s != NULL && !state_is_ours(s))
        return fail(inst, "%s: *FMUstate is neither NULL nor a state of this FMU", pre);
    memset(&f, 0, sizeof f);
    f.allocateMemory = inst->allocate;
    f.freeMemory = inst->release;
    scratch = new_instance("scratch", &f);
    if (scratch == NULL) return fail(inst, "%s: out of memory", pre);
    problem = payload_problem((const unsigned char *)serializedState + sizeof hd, scratch, why, sizeof why);
    free_instance(scratch);
    if (problem != NULL) return fail(inst, "%s: corrupt state: %s", pre, problem);
    if (s == NULL) {
        s = (unsigned char *)inst->allocate(1, state_size());
        if (s == NULL) return fail(inst, "%s: out of memory", pre);
    }
    memcpy(s, serializedState, state_size());
    *FMUstate = s;
    return fmi2OK;
}

/* ---------------------------------------------------------------- not provided, inquiries */

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    {
        INSTANCE(c);
        return fail(inst, "fmi2GetDirectionalDerivative is not supported (providesDirectionalDerivative = false)");
    }
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    (void)vr; (void)order; (void)value;
    {
        INSTANCE(c);
        if (nvr == 0) return fmi2OK;
        return fail(inst, "fmi2SetRealInputDerivatives is not supported (canInterpolateInputs = false: the inputs "
                    "are held over the step)");
    }
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    (void)vr; (void)order; (void)value;
    {
        INSTANCE(c);
        if (nvr == 0) return fmi2OK;
        return fail(inst, "fmi2GetRealOutputDerivatives is not supported (maxOutputDerivativeOrder = 0)");
    }
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    (void)noSetFMUStatePriorToCurrentPoint;
    {
        INSTANCE(c);
        return do_step(inst, currentCommunicationPoint, communicationStepSize);
    }
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    INSTANCE(c);
    return fail(inst, "fmi2CancelStep: there is no asynchronous step to cancel (fmi2DoStep always completes)");
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    (void)s; (void)value;
    {
        INSTANCE(c);
        log_msg(inst, fmi2Discard, "fmi2GetStatus: no status is available (fmi2DoStep never returns fmi2Pending)");
        return fmi2Discard;
    }
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    INSTANCE(c);
    if (value == NULL) return fail(inst, "fmi2GetRealStatus: value is a NULL pointer");
    if (s != fmi2LastSuccessfulTime) {
        log_msg(inst, fmi2Discard, "fmi2GetRealStatus: only fmi2LastSuccessfulTime is available");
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
        log_msg(inst, fmi2Discard, "fmi2GetIntegerStatus: no Integer status is defined");
        return fmi2Discard;
    }
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    INSTANCE(c);
    if (value == NULL) return fail(inst, "fmi2GetBooleanStatus: value is a NULL pointer");
    if (s != fmi2Terminated) {
        log_msg(inst, fmi2Discard, "fmi2GetBooleanStatus: only fmi2Terminated is available");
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
        log_msg(inst, fmi2Discard, "fmi2GetStringStatus: no String status is defined");
        return fmi2Discard;
    }
}
