/*
 * cs_core.c: the co-simulation core shared by the FMI 2.0 and FMI 3.0 layers (see cs_core.h).
 *
 * The instance, logging, the error state, the variable table's get/set rules, the FMU state (a
 * versioned, checksummed blob), the step checks and the mode calls, each written once with the
 * name of the FMI call that asks for it.  The layer in front of it (fmi2_layer.c, fmi3_layer.c)
 * comes after this file in the translation unit; its header (fmi2_layer.h, fmi3_layer.h) comes
 * first and gives what differs between the versions:
 *
 *   cs_host                   the host's callbacks kept in the instance (logger, environment)
 *   CS_MODE_NAMES, CS_TYPE_NAMES, CS_TXT_*   the names of states, types and calls in messages
 *
 * and the layer defines the two functions declared below (cs_host_log, cs_access_type).
 *
 * Per-instance memory only (no globals besides constant tables), so two instances share
 * nothing.
 */

#include <errno.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "cs_core.h"

#define CS_STATE_MAGIC 0x31534347u /* "GCS1" */
#define CS_STATE_FORMAT 1u
#define CS_ALIGN(n) (((n) + 7u) & ~(size_t)7u)

/* The statuses of both FMI versions: fmi2OK .. fmi2Fatal and fmi3OK .. fmi3Fatal are 0 .. 4. */
typedef enum { CS_S_OK = 0, CS_S_WARNING, CS_S_DISCARD, CS_S_ERROR, CS_S_FATAL } cs_status;

/* Access types beyond the model's CS_REAL, CS_INTEGER, CS_BOOLEAN (cs_type): a get or set of
 * another type names the variable's type and the type asked for. */
enum { CS_T_STRING = 3, CS_T_ENUMERATION, CS_T_OTHER };

typedef unsigned int cs_vr; /* fmi2ValueReference and fmi3ValueReference */

enum { M_INSTANTIATED = 0, M_INITIALIZATION, M_STEP, M_TERMINATED, M_ERROR, N_MODES };
static const char *const MODE_NAMES[N_MODES] = CS_MODE_NAMES;

enum { CAT_WARNING = 0, CAT_DISCARD, CAT_ERROR, CAT_FATAL, CAT_ALL, N_CATEGORIES };
static const char *const CATEGORY_NAMES[N_CATEGORIES] = {
    "logStatusWarning", "logStatusDiscard", "logStatusError", "logStatusFatal", "logAll"};

static const char *const TYPE_NAMES[] = CS_TYPE_NAMES; /* indexed by the access type */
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

typedef void *(*cs_allocate)(size_t, size_t);
typedef void (*cs_release)(void *);

struct cs_instance {
    cs_host host; /* the layer's: the host's logger and environment */
    cs_allocate allocate;
    cs_release release;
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
    double *baked;        /* start values of resources/gacpp_start_values.txt, per variable */
    unsigned char *is_baked;
};

/* defined by the layer */
static void cs_host_log(const cs_instance *inst, cs_status status, const char *category, const char *text);
static int cs_access_type(size_t vr); /* the access type of variable vr (CS_REAL .. CS_T_ENUMERATION) */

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

static int category_of(cs_status status)
{
    switch (status) {
    case CS_S_WARNING: return CAT_WARNING;
    case CS_S_DISCARD: return CAT_DISCARD;
    case CS_S_ERROR: return CAT_ERROR;
    case CS_S_FATAL: return CAT_FATAL;
    default: return CAT_ALL;
    }
}

static void log_text(cs_instance *inst, cs_status status, const char *text)
{
    int cat = category_of(status);
    if (!inst->logging_on) return;
    if (!inst->category_on[cat] && !inst->category_on[CAT_ALL]) return;
    cs_host_log(inst, status, CATEGORY_NAMES[cat], text);
}

/* A message that did not fit its buffer (n: what snprintf returned) ends in "..." */
static void mark_cut(char *buf, size_t size, int n)
{
    if (n >= 0 && (size_t)n >= size && size >= 4) memcpy(buf + size - 4, "...", 4);
}

static void log_msg(cs_instance *inst, cs_status status, const char *fmt, ...)
{
    char text[CS_MESSAGE_SIZE];
    va_list ap;
    va_start(ap, fmt);
    mark_cut(text, sizeof text, vsnprintf(text, sizeof text, fmt, ap));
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

/* An illegal call or refused value: logged, the error state begins, the error status. */
static cs_status fail(cs_instance *inst, const char *fmt, ...)
{
    char text[CS_MESSAGE_SIZE];
    va_list ap;
    va_start(ap, fmt);
    mark_cut(text, sizeof text, vsnprintf(text, sizeof text, fmt, ap));
    va_end(ap);
    enter_error(inst, text, 0);
    log_text(inst, CS_S_ERROR, text);
    return CS_S_ERROR;
}

/* A step that could not be computed: the discard status (Terminate stays legal). */
static cs_status fail_step(cs_instance *inst, const char *text)
{
    enter_error(inst, text, 1);
    log_text(inst, CS_S_DISCARD, text);
    return CS_S_DISCARD;
}

/* A call that changes something, in the error state: refused, repeating the first reason. */
static cs_status refuse_in_error(cs_instance *inst, const char *what)
{
    if (inst->core->step_failed)
        log_msg(inst, CS_S_ERROR, "%s refused: the last step failed (%s); call " CS_TXT_SET_STATE ", " CS_TXT_TERMINATE
                " or " CS_TXT_RESET, what, inst->core->reason);
    else
        log_msg(inst, CS_S_ERROR, "%s refused: the instance is in the error state (%s); call " CS_TXT_RESET " or "
                CS_TXT_SET_STATE, what, inst->core->reason);
    return CS_S_ERROR;
}

/* A mode call in the wrong state. */
static cs_status illegal_mode(cs_instance *inst, const char *call, const char *allowed)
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
        if (inst->is_baked[i]) {
            value = inst->baked[i];
            inst->written[i] = 1; /* the system's choice, as if the host had set it */
        }
        if (v->type == CS_REAL) *real_at(inst, i) = value;
        else *int_at(inst, i) = (int)value;
    }
    inst->core->mode = M_INSTANTIATED;
}

/* A new instance in the state instantiated, its memory from allocate/release (calloc/free if
 * either is NULL); the layer fills inst->host. */
static cs_instance *new_instance(const char *name, cs_allocate allocate, cs_release release)
{
    cs_instance *inst;
    int i;
    if (allocate == NULL || release == NULL) {
        allocate = calloc;
        release = free;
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
    inst->baked = (double *)allocate(M->n_variables + 1, sizeof(double));
    inst->is_baked = (unsigned char *)allocate(M->n_variables + 1, 1);
    if (inst->name == NULL || inst->payload == NULL || inst->derived == NULL || inst->real_outputs == NULL
        || inst->baked == NULL || inst->is_baked == NULL) {
        if (inst->name) release(inst->name);
        if (inst->payload) release(inst->payload);
        if (inst->derived) release(inst->derived);
        if (inst->real_outputs) release(inst->real_outputs);
        if (inst->baked) release(inst->baked);
        if (inst->is_baked) release(inst->is_baked);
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
    for (i = 0; i < N_CATEGORIES; i++) inst->category_on[i] = 1;
    set_defaults(inst);
    return inst;
}

static void free_instance(cs_instance *inst)
{
    cs_release release = inst->release;
    release(inst->name);
    release(inst->payload);
    release(inst->derived);
    release(inst->real_outputs);
    release(inst->baked);
    release(inst->is_baked);
    release(inst);
}

/* ------------------------------------------------------------------- baked start values */

/* gacpp package bakes a system's parameters into a copy of the FMU: resources/gacpp_start_values.txt,
 * one "name = value" line each (a number, true or false; '#' starts a comment), replaces the start
 * values of those parameters, at instantiation and at every reset, as if the host had set them
 * (the pythonfmu FMUs read the same file: fmu_src/base/slave.py). No file: nothing changes. */
#define CS_START_VALUES "gacpp_start_values.txt"
#define CS_START_VALUES_MAX 65536

static const char *value_problem(const cs_variable *v, double value, char *buf, size_t size);

/* The folder of resources/ as a path. FMI 2.0 (is_uri) gives a URI: a file URI (file:///a/b,
 * file://localhost/a/b, file:/a/b) is decoded (its %XX escapes), anything else is taken as a
 * path. FMI 3.0 gives a native path, taken as it is ('%' is an ordinary character there).
 * Trailing separators are dropped. 0 if it does not fit. */
static int resource_folder(const char *location, int is_uri, char *path, size_t size)
{
    size_t n = 0;
    const char *p = location;
    int decode = 0;
    if (is_uri && strncmp(p, "file://", 7) == 0) {
        p += 7;
        if (strncmp(p, "localhost/", 10) == 0) p += 9;
        decode = 1;
    } else if (is_uri && strncmp(p, "file:", 5) == 0) {
        p += 5;
        decode = 1;
    }
#if defined(_WIN32)
    if (decode && p[0] == '/' && p[1] != '\0' && p[2] == ':') p++; /* file:///C:/... */
#endif
    for (; *p != '\0'; p++) {
        char c = *p;
        if (decode && c == '%' && p[1] != '\0' && p[2] != '\0') {
            char hex[3] = {p[1], p[2], '\0'};
            char *end;
            long code = strtol(hex, &end, 16);
            if (*end == '\0' && code > 0) {
                c = (char)code;
                p += 2;
            }
        }
        if (n + 1 >= size) return 0;
        path[n++] = c;
    }
    while (n > 0 && (path[n - 1] == '/' || path[n - 1] == '\\')) n--;
    path[n] = '\0';
    return 1;
}

static int find_parameter(const char *name)
{
    size_t i;
    for (i = 0; i < M->n_variables; i++)
        if (M->variables[i].causality == CS_PARAMETER && strcmp(M->variables[i].name, name) == 0) return (int)i;
    return -1;
}

/* Read one "name = value" line into the baked values; NULL, or the problem. */
static const char *bake_line(cs_instance *inst, char *line, char *why, size_t size)
{
    char *eq, *name, *value, *end;
    double x;
    int vr;
    char *hash = strchr(line, '#');
    if (hash != NULL) *hash = '\0';
    while (*line == ' ' || *line == '\t' || *line == '\r') line++;
    if (*line == '\0') return NULL;
    eq = strchr(line, '=');
    if (eq == NULL) return "expected name = value";
    *eq = '\0';
    name = line;
    value = eq + 1;
    for (end = eq; end > name && (end[-1] == ' ' || end[-1] == '\t'); end--) end[-1] = '\0';
    while (*value == ' ' || *value == '\t') value++;
    for (end = value + strlen(value); end > value && (end[-1] == ' ' || end[-1] == '\t' || end[-1] == '\r'); end--)
        end[-1] = '\0';
    vr = find_parameter(name);
    if (vr < 0) {
        snprintf(why, size, "no parameter '%s'", name);
        return why;
    }
    if (strcmp(value, "true") == 0) x = 1.0;
    else if (strcmp(value, "false") == 0) x = 0.0;
    else {
        x = strtod(value, &end);
        if (end == value || *end != '\0') {
            snprintf(why, size, "%s = %s is not a number", name, value);
            return why;
        }
    }
    if (M->variables[vr].type != CS_REAL && x != floor(x)) {
        snprintf(why, size, "%s = %s is not an integer", name, value);
        return why;
    }
    {
        char buf[160];
        const char *problem = value_problem(&M->variables[vr], x, buf, sizeof buf);
        if (problem != NULL) {
            snprintf(why, size, "%s = %s refused: %s", name, value, problem);
            return why;
        }
    }
    inst->baked[vr] = x;
    inst->is_baked[vr] = 1;
    return NULL;
}

/* Load resources/gacpp_start_values.txt of `location` (is_uri: an FMI 2.0 URI, else an FMI 3.0
 * path) when there is one, then apply the defaults; 0 on success, else the reason in why. No
 * location, or no file there: nothing baked. A location too long for a path, or a file that is
 * there but cannot be read, refuses the instantiation: its values must not be skipped silently. */
static int load_start_values(cs_instance *inst, const char *location, int is_uri, char *why, size_t size)
{
    char path[4096], *text, *line, *next;
    FILE *f;
    size_t n;
    int number = 0, unread;
    why[0] = '\0';
    if (location == NULL || location[0] == '\0') return 0;
    if (!resource_folder(location, is_uri, path, sizeof path - sizeof "/" CS_START_VALUES)) {
        snprintf(why, size, "the resource location (%lu characters) is longer than the %lu of a path this FMU reads, "
                 "so resources/" CS_START_VALUES " could not be looked for", (unsigned long)strlen(location),
                 (unsigned long)(sizeof path - sizeof "/" CS_START_VALUES - 1));
        return -1;
    }
    strcat(path, "/" CS_START_VALUES);
    errno = 0;
    f = fopen(path, "rb");
    if (f == NULL) {
        if (errno == ENOENT || errno == ENOTDIR) return 0; /* nothing baked */
        mark_cut(why, size, snprintf(why, size, "resources/" CS_START_VALUES " cannot be read: %s: %s", path,
                                     strerror(errno)));
        return -1;
    }
    text = (char *)inst->allocate(CS_START_VALUES_MAX + 1, 1);
    if (text == NULL) {
        fclose(f);
        snprintf(why, size, CS_START_VALUES ": out of memory");
        return -1;
    }
    errno = 0;
    n = fread(text, 1, CS_START_VALUES_MAX + 1, f);
    unread = ferror(f);
    if (unread) mark_cut(why, size, snprintf(why, size, "resources/" CS_START_VALUES " cannot be read: %s: %s", path,
                                             errno != 0 ? strerror(errno) : "read error"));
    fclose(f);
    if (unread) {
        inst->release(text);
        return -1;
    }
    if (n > CS_START_VALUES_MAX) snprintf(why, size, CS_START_VALUES ": larger than %d bytes", CS_START_VALUES_MAX);
    text[n > CS_START_VALUES_MAX ? CS_START_VALUES_MAX : n] = '\0';
    for (line = text; why[0] == '\0' && line != NULL; line = next) {
        char problem[256];
        const char *bad;
        next = strchr(line, '\n');
        if (next != NULL) *next++ = '\0';
        number++;
        bad = bake_line(inst, line, problem, sizeof problem);
        if (bad != NULL) snprintf(why, size, "resources/" CS_START_VALUES ": line %d: %s", number, bad);
    }
    inst->release(text);
    if (why[0] != '\0') return -1;
    set_defaults(inst);
    return 0;
}

/* --------------------------------------------------------------------------- mode calls */

static cs_status set_debug_logging(cs_instance *inst, const char *call, int logging_on, size_t n,
                                   const char *const categories[])
{
    size_t i;
    int j;
    if (n > 0 && categories == NULL)
        return fail(inst, "%s: nCategories = %lu but a NULL array was passed", call, (unsigned long)n);
    for (i = 0; i < n; i++) {
        for (j = 0; j < N_CATEGORIES; j++)
            if (categories[i] != NULL && strcmp(categories[i], CATEGORY_NAMES[j]) == 0) break;
        if (j == N_CATEGORIES)
            return fail(inst, "%s: unknown log category '%s' (known: logStatusWarning, logStatusDiscard, "
                        "logStatusError, logStatusFatal, logAll)", call,
                        categories[i] != NULL ? categories[i] : "(null)");
    }
    if (n == 0) { /* every category */
        inst->logging_on = logging_on ? 1 : 0;
        for (j = 0; j < N_CATEGORIES; j++) inst->category_on[j] = logging_on ? 1 : 0;
    } else { /* the listed categories only; the others keep their setting */
        for (i = 0; i < n; i++)
            for (j = 0; j < N_CATEGORIES; j++)
                if (strcmp(categories[i], CATEGORY_NAMES[j]) == 0) inst->category_on[j] = logging_on ? 1 : 0;
        if (logging_on) inst->logging_on = 1;
    }
    return CS_S_OK;
}

/* The experiment (FMI 2.0: fmi2SetupExperiment; FMI 3.0: part of fmi3EnterInitializationMode). */
static cs_status setup_experiment(cs_instance *inst, const char *call, int tolerance_defined, double tolerance,
                                  double start_time, int stop_time_defined, double stop_time)
{
    char a[CS_NUM_SIZE], b[CS_NUM_SIZE];
    cs_core *core = inst->core;
    if (core->mode != M_INSTANTIATED) return illegal_mode(inst, call, MODE_NAMES[M_INSTANTIATED]);
    if (!isfinite(start_time)) return fail(inst, "%s: startTime = %s is not finite", call, cs_num(start_time, a));
    if (stop_time_defined && !(isfinite(stop_time) && stop_time >= start_time))
        return fail(inst, "%s: stopTime = %s must be finite and >= startTime = %s", call, cs_num(stop_time, a),
                    cs_num(start_time, b));
    if (tolerance_defined && !(isfinite(tolerance) && tolerance >= 0.0))
        return fail(inst, "%s: tolerance = %s must be finite and >= 0", call, cs_num(tolerance, a));
    core->start_time = start_time;
    core->stop_defined = stop_time_defined ? 1 : 0;
    core->stop_time = stop_time_defined ? stop_time : 0.0;
    core->tolerance_defined = tolerance_defined ? 1 : 0;
    core->tolerance = tolerance_defined ? tolerance : 0.0;
    core->t_next = start_time;
    core->experiment_set = 1;
    return CS_S_OK;
}

static cs_status enter_initialization(cs_instance *inst, const char *call)
{
    cs_status status = CS_S_OK;
    if (inst->core->mode != M_INSTANTIATED) return illegal_mode(inst, call, MODE_NAMES[M_INSTANTIATED]);
    if (!inst->core->experiment_set) {
        log_msg(inst, CS_S_WARNING, "%s without " CS_TXT_SETUP ": startTime = 0 assumed", call);
        inst->core->t_next = inst->core->start_time;
        status = CS_S_WARNING;
    }
    inst->core->mode = M_INITIALIZATION;
    inst->core->init_dirty = 1;
    return status;
}

static void nonfinite_outputs(const cs_instance *inst, char *buf, size_t size);

static cs_status exit_initialization(cs_instance *inst, const char *call)
{
    char why[CS_MESSAGE_SIZE];
    cs_core *core = inst->core;
    if (core->mode != M_INITIALIZATION) return illegal_mode(inst, call, MODE_NAMES[M_INITIALIZATION]);
    why[0] = '\0';
    if (M->setup(inst, why, sizeof why) != CS_OK)
        return fail(inst, "%s: parameters refused or setup failed: %s", call, why);
    core->setup_done = 1;
    nonfinite_outputs(inst, why, sizeof why);
    if (why[0] != '\0') return fail(inst, "%s: setup left non-finite outputs: %s", call, why);
    core->t_next = core->start_time;
    core->last_h = 0.0;
    core->steps = 0.0;
    core->mode = M_STEP;
    return CS_S_OK;
}

static cs_status terminate(cs_instance *inst, const char *call)
{
    if (inst->core->mode == M_ERROR && inst->core->step_failed) { /* legal after a failed step */
        inst->core->mode = M_TERMINATED;
        return CS_S_OK;
    }
    if (inst->core->mode != M_STEP) {
        char allowed[128];
        snprintf(allowed, sizeof allowed, "%s, or after a failed step", MODE_NAMES[M_STEP]);
        return illegal_mode(inst, call, allowed);
    }
    inst->core->mode = M_TERMINATED;
    return CS_S_OK;
}

static cs_status reset(cs_instance *inst)
{
    set_defaults(inst); /* every variable back to its start value, as a fresh instance */
    return CS_S_OK;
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
    if (v->type == CS_BOOLEAN) return (value == 0.0 || value == 1.0) ? NULL : "expected " CS_TXT_BOOLEANS;
    if (!isfinite(value)) return "the value is not finite";
    if (v->type == CS_INTEGER && (value < -2147483648.0 || value > 2147483647.0))
        return "outside the range of a 32-bit integer"; /* an Int64 of FMI 3.0 */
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
    snprintf(buf, CS_NUM_SIZE, "%.0f", value);
    return buf;
}

/* Checks shared by every get and set: arrays, value references, types.  `type` is the access
 * type of the call (cs_access_type of a variable it may reach), `type_name` its name. */
static cs_status check_access(cs_instance *inst, const char *call, const cs_vr vr[], size_t nvr, const void *values,
                              int type, const char *type_name)
{
    size_t i;
    if (nvr > 0 && (vr == NULL || values == NULL))
        return fail(inst, "%s: nvr = %lu but a NULL array was passed", call, (unsigned long)nvr);
    for (i = 0; i < nvr; i++) {
        if (vr[i] >= M->n_variables) return fail(inst, "%s: unknown value reference %u", call, vr[i]);
        if (cs_access_type(vr[i]) != type)
            return fail(inst, "%s: value reference %u is the %s '%s', not a %s", call, vr[i],
                        TYPE_NAMES[cs_access_type(vr[i])], M->variables[vr[i]].name, type_name);
    }
    return CS_S_OK;
}

static cs_status check_get(cs_instance *inst, const char *call, const cs_vr vr[], size_t nvr, const void *values,
                           int type)
{
    size_t i;
    cs_status st = check_access(inst, call, vr, nvr, values, type, TYPE_NAMES[type]);
    if (st != CS_S_OK) return st;
    for (i = 0; i < nvr; i++) {
        const cs_variable *v = &M->variables[vr[i]];
        if (!readable(inst, v))
            return fail(inst, "%s: %s '%s' has no value in the state %s (outputs are defined from "
                        CS_TXT_ENTER_INIT " on)", call, KIND_NAMES[v->causality], v->name,
                        MODE_NAMES[inst->core->mode]);
    }
    if (inst->core->mode == M_INITIALIZATION && inst->core->init_dirty) {
        inst->core->init_dirty = 0;
        if (M->initial_outputs != NULL) M->initial_outputs(inst);
    }
    return CS_S_OK;
}

/* Every value is checked before any is stored: a refused call changes nothing. */
static cs_status check_set(cs_instance *inst, const char *call, const cs_vr vr[], size_t nvr, const void *values,
                           int type, const double *value)
{
    char what[CS_MESSAGE_SIZE], a[CS_NUM_SIZE], why[128];
    size_t i;
    cs_status st = check_access(inst, call, vr, nvr, values, type, TYPE_NAMES[type]);
    if (st != CS_S_OK) return st;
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
    return CS_S_OK;
}

/* A get or set of a type no variable has (Strings, Binaries, Clocks, other widths): only the
 * checks; a set in the error state is refused first. */
static cs_status foreign_access(cs_instance *inst, const char *call, const cs_vr vr[], size_t nvr, const void *values,
                                int is_set, const char *type_name)
{
    if (is_set && inst->core->mode == M_ERROR) return refuse_in_error(inst, call);
    return check_access(inst, call, vr, nvr, values, CS_T_OTHER, type_name);
}

static void stored(cs_instance *inst, cs_vr vr)
{
    inst->written[vr] = 1;
    inst->core->init_dirty = 1;
}

static cs_status get_reals(cs_instance *inst, const char *call, const cs_vr vr[], size_t nvr, double value[])
{
    size_t i;
    cs_status st = check_get(inst, call, vr, nvr, value, CS_REAL);
    if (st != CS_S_OK) return st;
    for (i = 0; i < nvr; i++) value[i] = *real_at(inst, vr[i]);
    return CS_S_OK;
}

static cs_status set_reals(cs_instance *inst, const char *call, const cs_vr vr[], size_t nvr, const double value[])
{
    size_t i;
    cs_status st = check_set(inst, call, vr, nvr, value, CS_REAL, value);
    if (st != CS_S_OK) return st;
    for (i = 0; i < nvr; i++) {
        *real_at(inst, vr[i]) = value[i];
        stored(inst, vr[i]);
    }
    return CS_S_OK;
}

/* Set of Integers, Booleans or Enumerations: value_at(values, i) reads the i-th value as a double
 * (every value the host's type can hold, so that a value out of range is refused, not wrapped);
 * checked in blocks of 64, stored only when all are accepted. */
static cs_status set_ints(cs_instance *inst, const char *call, const cs_vr vr[], size_t nvr, const void *values,
                          int type, double (*value_at)(const void *values, size_t i))
{
    double buf[64];
    size_t i, j;
    cs_status st;
    if (nvr > 0 && (vr == NULL || values == NULL)) return check_access(inst, call, vr, nvr, values, type,
                                                                       TYPE_NAMES[type]);
    for (j = 0; j < nvr; j += 64) {
        size_t n = nvr - j < 64 ? nvr - j : 64;
        for (i = 0; i < n; i++) buf[i] = value_at(values, j + i);
        st = check_set(inst, call, vr + j, n, values, type, buf);
        if (st != CS_S_OK) return st;
    }
    for (i = 0; i < nvr; i++) {
        *int_at(inst, vr[i]) = (int)value_at(values, i);
        stored(inst, vr[i]);
    }
    return CS_S_OK;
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
        snprintf(buf, size, "t + h is past the stop time %s given to " CS_TXT_SETUP " (t + h = %s)",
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

static cs_status do_step(cs_instance *inst, double t, double h)
{
    cs_core *c = inst->core;
    char a[CS_NUM_SIZE], b[CS_NUM_SIZE], why[CS_MESSAGE_SIZE], text[CS_MESSAGE_SIZE];
    const char *problem;
    cs_result r;
    if (c->mode == M_ERROR) return refuse_in_error(inst, CS_TXT_DO_STEP);
    if (c->mode != M_STEP) {
        snprintf(text, sizeof text, "%s, i.e. after " CS_TXT_EXIT_INIT " and before " CS_TXT_TERMINATE,
                 MODE_NAMES[M_STEP]);
        return illegal_mode(inst, CS_TXT_DO_STEP, text);
    }
    problem = step_problem(inst, t, h, why, sizeof why);
    if (problem != NULL) return fail(inst, CS_TXT_DO_STEP "(t=%s, h=%s): %s", cs_num(t, a), cs_num(h, b), problem);
    why[0] = '\0';
    r = M->step(inst, t, h, why, sizeof why);
    if (r == CS_ERROR) return fail(inst, CS_TXT_DO_STEP "(t=%s, h=%s): %s", cs_num(t, a), cs_num(h, b), why);
    if (r == CS_DISCARD) {
        mark_cut(text, sizeof text, snprintf(text, sizeof text, CS_TXT_DO_STEP "(t=%s, h=%s) failed: %s",
                                             cs_num(t, a), cs_num(h, b), why));
        return fail_step(inst, text);
    }
    nonfinite_outputs(inst, why, sizeof why);
    if (why[0] != '\0') {
        mark_cut(text, sizeof text,
                 snprintf(text, sizeof text, CS_TXT_DO_STEP "(t=%s, h=%s): the step produced non-finite outputs: %s",
                          cs_num(t, a), cs_num(h, b), why));
        return fail_step(inst, text);
    }
    c->t_next = t + h;
    c->last_h = h;
    c->steps += 1.0;
    return CS_S_OK;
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
 * its setup read it: a state that passes is one that SetFMUState can restore. */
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
            mark_cut(why, size, snprintf(why, size, "its parameters are refused: %s", reason));
            return why;
        }
    }
    return problem;
}

/* Restore a state's payload (SetFMUState): like the Python base, setup runs again on the restored
 * parameters (it rebuilds the derived data), and variables and memory are those of the state.
 * Everything is done on a scratch instance first (the checks of a deserialized state, then setup
 * on a copy of the instance's derived data, so that a cache there stays warm); the instance takes
 * the payload and the new derived data only when all passed. A refused state leaves the instance
 * exactly as it was, in its own state machine state: the reason is logged, the error status
 * returned, and the host can go on with it or restore another state. */
static cs_status restore(cs_instance *inst, const char *call, const unsigned char *payload)
{
    char why[CS_MESSAGE_SIZE];
    const char *problem;
    cs_instance *scratch = new_instance("scratch", inst->allocate, inst->release);
    if (scratch == NULL) {
        log_msg(inst, CS_S_ERROR, "%s: out of memory; the instance is unchanged", call);
        return CS_S_ERROR;
    }
    if (M->derived_size) memcpy(scratch->derived, inst->derived, M->derived_size);
    why[0] = '\0';
    problem = payload_problem(payload, scratch, why, sizeof why);
    if (problem != NULL) {
        log_msg(inst, CS_S_ERROR, "%s: the state is refused, the instance is unchanged: %s", call, problem);
        free_instance(scratch);
        return CS_S_ERROR;
    }
    memcpy(inst->payload, payload, inst->payload_size); /* also leaves the error state */
    if (inst->core->setup_done) { /* the derived data setup made from these parameters */
        void *derived = inst->derived;
        inst->derived = scratch->derived;
        scratch->derived = derived;
    }
    free_instance(scratch);
    return CS_S_OK;
}

static cs_status get_state(cs_instance *inst, const char *call, void **state)
{
    unsigned char *s;
    if (state == NULL) return fail(inst, "%s: " CS_TXT_STATE_ARG " is a NULL pointer", call);
    s = (unsigned char *)*state;
    if (s != NULL && !state_is_ours(s))
        return fail(inst, "%s: *" CS_TXT_STATE_ARG " is neither NULL nor a state of this FMU", call);
    if (s == NULL) {
        s = (unsigned char *)inst->allocate(1, state_size());
        if (s == NULL) return fail(inst, "%s: out of memory", call);
    }
    memcpy(s + sizeof(cs_header), inst->payload, inst->payload_size);
    write_header((cs_header *)s, s + sizeof(cs_header));
    *state = s;
    return CS_S_OK;
}

static cs_status set_state(cs_instance *inst, const char *call, const void *state)
{
    if (state == NULL) return fail(inst, "%s: the FMU state is a NULL pointer", call);
    if (!state_is_ours(state)) return fail(inst, "%s: not a state of this FMU", call);
    if (((const cs_header *)state)->checksum != checksum_of((const unsigned char *)state + sizeof(cs_header),
                                                            payload_size())) {
        log_msg(inst, CS_S_ERROR, "%s: the state is refused, the instance is unchanged: corrupt state: the checksum "
                "does not match", call);
        return CS_S_ERROR;
    }
    return restore(inst, call, (const unsigned char *)state + sizeof(cs_header));
}

static cs_status free_state(cs_instance *inst, const char *call, void **state)
{
    if (state == NULL) return fail(inst, "%s: " CS_TXT_STATE_ARG " is a NULL pointer", call);
    if (*state == NULL) return CS_S_OK;
    if (!state_is_ours(*state)) return fail(inst, "%s: not a state of this FMU", call);
    ((cs_header *)*state)->magic = 0;
    inst->release(*state);
    *state = NULL;
    return CS_S_OK;
}

static cs_status serialized_size(cs_instance *inst, const char *call, const void *state, size_t *size)
{
    if (size == NULL) return fail(inst, "%s: size is a NULL pointer", call);
    if (!state_is_ours(state)) return fail(inst, "%s: not a state of this FMU", call);
    *size = state_size();
    return CS_S_OK;
}

static cs_status serialize(cs_instance *inst, const char *call, const void *state, unsigned char *bytes, size_t size)
{
    if (!state_is_ours(state)) return fail(inst, "%s: not a state of this FMU", call);
    if (bytes == NULL) return fail(inst, "%s: the byte array is a NULL pointer", call);
    if (size < state_size())
        return fail(inst, "%s: size = %lu is too small (%lu bytes needed)", call, (unsigned long)size,
                    (unsigned long)state_size());
    memcpy(bytes, state, state_size());
    return CS_S_OK;
}

static cs_status deserialize(cs_instance *inst, const char *pre, const unsigned char *bytes, size_t size, void **state)
{
    cs_header hd;
    cs_instance *scratch;
    const char *problem;
    char why[CS_MESSAGE_SIZE];
    unsigned char *s;
    if (state == NULL) return fail(inst, "%s: " CS_TXT_STATE_ARG " is a NULL pointer", pre);
    if (bytes == NULL) return fail(inst, "%s: the byte array is a NULL pointer", pre);
    if (size < sizeof hd)
        return fail(inst, "%s: %lu bytes are not a serialized state of this FMU (%lu expected)", pre,
                    (unsigned long)size, (unsigned long)state_size());
    memcpy(&hd, bytes, sizeof hd);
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
    if (hd.checksum != checksum_of(bytes + sizeof hd, payload_size()))
        return fail(inst, "%s: corrupt state: the checksum does not match", pre);
    s = (unsigned char *)*state;
    if (s != NULL && !state_is_ours(s))
        return fail(inst, "%s: *" CS_TXT_STATE_ARG " is neither NULL nor a state of this FMU", pre);
    scratch = new_instance("scratch", inst->allocate, inst->release);
    if (scratch == NULL) return fail(inst, "%s: out of memory", pre);
    problem = payload_problem(bytes + sizeof hd, scratch, why, sizeof why);
    free_instance(scratch);
    if (problem != NULL) return fail(inst, "%s: corrupt state: %s", pre, problem);
    if (s == NULL) {
        s = (unsigned char *)inst->allocate(1, state_size());
        if (s == NULL) return fail(inst, "%s: out of memory", pre);
    }
    memcpy(s, bytes, state_size());
    *state = s;
    return CS_S_OK;
}
