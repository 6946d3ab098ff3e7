/*
 * A small FMI 2.0 and FMI 3.0 co-simulation host in C: one FMU binary, one instance, inputs from
 * a file.  It builds for Linux (dlopen) and for Windows (LoadLibrary; MinGW-w64, run under wine
 * by tests/test_fmi_hosts.py) from this one file, with the FMI headers of fmpy.
 *
 *     host VERSION LIBRARY TOKEN H N INPUTS OUTPUTS PARAMS REPLAY
 *
 * VERSION 2 or 3; TOKEN the GUID / instantiationToken; N steps of size H from t = 0.  INPUTS is
 * a file whose first line lists the input variables (R12,B13: type letter and value reference)
 * and whose next N lines hold their values, each the 16 hex digits of the double's bits (Booleans
 * as 0 or 1), so that no libc's number conversion enters the comparison.  OUTPUTS lists the
 * outputs read after each step the same way (R Real/Float64, B Boolean, I Integer/Int32,
 * E Enumeration/Int64 (FMI 3.0 only)).  PARAMS: "-" or R3=<hex bits>,I0=2,E0=1,B13=1, set before
 * initialisation.  REPLAY: a step k (0 < k < N) after which the FMU state is taken, serialized
 * and freed; after step N it is deserialized, restored, and steps k..N-1 are made again with the
 * same inputs; "REPLAY k m" reports the number m of output values that differ from the first
 * pass (0: the restored run repeats bit for bit), or "-" for no replay.
 *
 * Lines: "INIT s..." (the statuses of the set-up calls), "STEP k s_set s_step s_get <outputs>",
 * "LOG status text", "REPLAY k m", "END s" (terminate), "DONE"; main returns 0 after freeing the
 * instance and, on Linux, with the library still loaded (as a real host exits).
 */
#include <inttypes.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#ifdef _WIN32
#include <windows.h>
#else
#include <dlfcn.h>
#endif

#include "fmi2Functions.h"
#include "fmi3Functions.h"

#define MAXV 64
#define MAXN 20000

typedef struct { char type; unsigned int vr; } Spec;

static int parse_specs(const char *text, Spec *out)
{
    int n = 0;
    const char *p = text;
    while (*p && *p != '\n' && *p != '\r') {
        char *end;
        if (n == MAXV || strchr("RBIE", p[0]) == NULL) return -1;
        out[n].type = p[0];
        out[n].vr = (unsigned int)strtoul(p + 1, &end, 10);
        if (end == p + 1) return -1;
        n++;
        p = end;
        if (*p == ',') p++;
    }
    return n;
}

static double from_bits(const char *hex)
{
    uint64_t u = (uint64_t)strtoull(hex, NULL, 16);
    double d;
    memcpy(&d, &u, sizeof d);
    return d;
}

static uint64_t bits_of(double d)
{
    uint64_t u;
    memcpy(&u, &d, sizeof u);
    return u;
}

static void *library;

static void *symbol(const char *name)
{
#ifdef _WIN32
    void *f = (void *)GetProcAddress((HMODULE)library, name);
#else
    void *f = dlsym(library, name);
#endif
    if (f == NULL) {
        fprintf(stderr, "the binary has no %s\n", name);
        exit(3);
    }
    return f;
}

static void log_fmi2(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status, fmi2String category,
                 fmi2String message, ...)
{
    char *q, text[4096];
    (void)env; (void)instance; (void)category;
    snprintf(text, sizeof text, "%s", message); /* the framework sends plain text with '%' doubled */
    for (q = text; *q; q++) if (*q == '\n' || *q == '\r') *q = ' ';
    printf("LOG %d %s\n", (int)status, text);
}

static void log_fmi3(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message)
{
    char *q, text[4096];
    (void)env; (void)category;
    snprintf(text, sizeof text, "%s", message);
    for (q = text; *q; q++) if (*q == '\n' || *q == '\r') *q = ' ';
    printf("LOG %d %s\n", (int)status, text);
}

/* the calls of both versions behind one face */
static int version;
static void *inst;
static struct {
    fmi2SetRealTYPE *SetReal; fmi2SetIntegerTYPE *SetInteger; fmi2SetBooleanTYPE *SetBoolean;
    fmi2GetRealTYPE *GetReal; fmi2GetIntegerTYPE *GetInteger; fmi2GetBooleanTYPE *GetBoolean;
    fmi2DoStepTYPE *DoStep; fmi2GetFMUstateTYPE *GetState; fmi2SetFMUstateTYPE *SetState;
    fmi2FreeFMUstateTYPE *FreeState; fmi2SerializedFMUstateSizeTYPE *StateSize;
    fmi2SerializeFMUstateTYPE *Serialize; fmi2DeSerializeFMUstateTYPE *Deserialize;
} f2;
static struct {
    fmi3SetFloat64TYPE *SetFloat64; fmi3SetInt32TYPE *SetInt32; fmi3SetInt64TYPE *SetInt64;
    fmi3SetBooleanTYPE *SetBoolean; fmi3GetFloat64TYPE *GetFloat64; fmi3GetInt32TYPE *GetInt32;
    fmi3GetInt64TYPE *GetInt64; fmi3GetBooleanTYPE *GetBoolean; fmi3DoStepTYPE *DoStep;
    fmi3GetFMUStateTYPE *GetState; fmi3SetFMUStateTYPE *SetState; fmi3FreeFMUStateTYPE *FreeState;
    fmi3SerializedFMUStateSizeTYPE *StateSize; fmi3SerializeFMUStateTYPE *Serialize;
    fmi3DeserializeFMUStateTYPE *Deserialize;
} f3;

static int set_value(char type, unsigned int vr, double value)
{
    if (version == 2) {
        fmi2Real r = value;
        fmi2Integer i = (fmi2Integer)value;
        if (type == 'R') return f2.SetReal(inst, &vr, 1, &r);
        if (type == 'B') return f2.SetBoolean(inst, &vr, 1, &i);
        return f2.SetInteger(inst, &vr, 1, &i);
    } else {
        fmi3Float64 r = value;
        fmi3Int32 i = (fmi3Int32)value;
        fmi3Int64 e = (fmi3Int64)value;
        fmi3Boolean b = value != 0.0;
        if (type == 'R') return f3.SetFloat64(inst, &vr, 1, &r, 1);
        if (type == 'B') return f3.SetBoolean(inst, &vr, 1, &b, 1);
        if (type == 'E') return f3.SetInt64(inst, &vr, 1, &e, 1);
        return f3.SetInt32(inst, &vr, 1, &i, 1);
    }
}

/* one value as its bits (Reals) or as an integer */
static int get_value(char type, unsigned int vr, uint64_t *out)
{
    int st;
    if (version == 2) {
        fmi2Real r = 0;
        fmi2Integer i = 0;
        if (type == 'R') { st = f2.GetReal(inst, &vr, 1, &r); *out = bits_of(r); return st; }
        st = type == 'B' ? f2.GetBoolean(inst, &vr, 1, &i) : f2.GetInteger(inst, &vr, 1, &i);
        *out = (uint64_t)(int64_t)i;
        return st;
    } else {
        fmi3Float64 r = 0;
        fmi3Int32 i = 0;
        fmi3Int64 e = 0;
        fmi3Boolean b = 0;
        if (type == 'R') { st = f3.GetFloat64(inst, &vr, 1, &r, 1); *out = bits_of(r); return st; }
        if (type == 'B') { st = f3.GetBoolean(inst, &vr, 1, &b, 1); *out = b ? 1u : 0u; return st; }
        if (type == 'E') { st = f3.GetInt64(inst, &vr, 1, &e, 1); *out = (uint64_t)e; return st; }
        st = f3.GetInt32(inst, &vr, 1, &i, 1);
        *out = (uint64_t)(int64_t)i;
        return st;
    }
}

static int do_step(double t, double h)
{
    fmi3Boolean event = 0, terminate = 0, early = 0;
    fmi3Float64 last = 0;
    if (version == 2) return f2.DoStep(inst, t, h, fmi2True);
    return f3.DoStep(inst, t, h, fmi3True, &event, &terminate, &early, &last);
}

/* the state after the current step, serialized; NULL on failure */
static unsigned char *take_state(size_t *size)
{
    void *state = NULL;
    unsigned char *bytes;
    int ok;
    if (version == 2) ok = f2.GetState(inst, &state) == 0 && f2.StateSize(inst, state, size) == 0;
    else ok = f3.GetState(inst, &state) == 0 && f3.StateSize(inst, state, size) == 0;
    if (!ok) return NULL;
    bytes = (unsigned char *)malloc(*size);
    if (version == 2) ok = f2.Serialize(inst, state, (fmi2Byte *)bytes, *size) == 0 && f2.FreeState(inst, &state) == 0;
    else ok = f3.Serialize(inst, state, bytes, *size) == 0 && f3.FreeState(inst, &state) == 0;
    if (!ok) { free(bytes); return NULL; }
    return bytes;
}

static int restore_state(const unsigned char *bytes, size_t size)
{
    void *state = NULL;
    int ok;
    if (version == 2)
        ok = f2.Deserialize(inst, (const fmi2Byte *)bytes, size, &state) == 0 && f2.SetState(inst, state) == 0 &&
             f2.FreeState(inst, &state) == 0;
    else
        ok = f3.Deserialize(inst, bytes, size, &state) == 0 && f3.SetState(inst, state) == 0 &&
             f3.FreeState(inst, &state) == 0;
    return ok;
}

static double in_values[MAXN][MAXV];
static uint64_t out_values[MAXN][MAXV];

int main(int argc, char **argv)
{
    Spec in[MAXV], out[MAXV];
    int nin, nout, i, k, n, replay = -1, st;
    double h;
    char line[65536], path[4096], *q;
    FILE *csv;
    unsigned char *saved = NULL;
    size_t saved_size = 0;

    if (argc != 10) {
        fprintf(stderr, "usage: host VERSION LIBRARY TOKEN H N INPUTS OUTPUTS PARAMS REPLAY\n");
        return 1;
    }
    version = atoi(argv[1]);
    h = strtod(argv[4], NULL);
    n = atoi(argv[5]);
    if (strcmp(argv[9], "-") != 0) replay = atoi(argv[9]);
    if ((version != 2 && version != 3) || n < 1 || n > MAXN) { fprintf(stderr, "bad VERSION or N\n"); return 1; }
    snprintf(path, sizeof path, "%s", argv[2]);
#ifdef _WIN32
    for (q = path; *q; q++) if (*q == '/') *q = '\\';
    library = (void *)LoadLibraryA(path);
#else
    (void)q;
    library = dlopen(path, RTLD_NOW | RTLD_LOCAL);
#endif
    if (library == NULL) { fprintf(stderr, "cannot load %s\n", path); return 2; }

    csv = fopen(argv[6], "r");
    if (!csv || !fgets(line, sizeof line, csv)) { fprintf(stderr, "cannot read %s\n", argv[6]); return 1; }
    nin = parse_specs(line, in);
    nout = parse_specs(argv[7], out);
    if (nin < 0 || nout < 0) { fprintf(stderr, "bad variable list\n"); return 1; }
    for (k = 0; k < n && nin > 0; k++) {
        char *tok;
        if (!fgets(line, sizeof line, csv)) { fprintf(stderr, "the input file has fewer than %d rows\n", n); return 1; }
        tok = strtok(line, ",\r\n");
        for (i = 0; i < nin; i++) {
            if (!tok) { fprintf(stderr, "row %d is short\n", k); return 1; }
            in_values[k][i] = in[i].type == 'R' ? from_bits(tok) : (double)atoi(tok);
            tok = strtok(NULL, ",\r\n");
        }
    }
    fclose(csv);

    if (version == 2) {
        fmi2CallbackFunctions cb = {log_fmi2, calloc, free, NULL, NULL};
        fmi2InstantiateTYPE *Instantiate = (fmi2InstantiateTYPE *)symbol("fmi2Instantiate");
        fmi2SetupExperimentTYPE *Setup = (fmi2SetupExperimentTYPE *)symbol("fmi2SetupExperiment");
        f2.SetReal = (fmi2SetRealTYPE *)symbol("fmi2SetReal");
        f2.SetInteger = (fmi2SetIntegerTYPE *)symbol("fmi2SetInteger");
        f2.SetBoolean = (fmi2SetBooleanTYPE *)symbol("fmi2SetBoolean");
        f2.GetReal = (fmi2GetRealTYPE *)symbol("fmi2GetReal");
        f2.GetInteger = (fmi2GetIntegerTYPE *)symbol("fmi2GetInteger");
        f2.GetBoolean = (fmi2GetBooleanTYPE *)symbol("fmi2GetBoolean");
        f2.DoStep = (fmi2DoStepTYPE *)symbol("fmi2DoStep");
        f2.GetState = (fmi2GetFMUstateTYPE *)symbol("fmi2GetFMUstate");
        f2.SetState = (fmi2SetFMUstateTYPE *)symbol("fmi2SetFMUstate");
        f2.FreeState = (fmi2FreeFMUstateTYPE *)symbol("fmi2FreeFMUstate");
        f2.StateSize = (fmi2SerializedFMUstateSizeTYPE *)symbol("fmi2SerializedFMUstateSize");
        f2.Serialize = (fmi2SerializeFMUstateTYPE *)symbol("fmi2SerializeFMUstate");
        f2.Deserialize = (fmi2DeSerializeFMUstateTYPE *)symbol("fmi2DeSerializeFMUstate");
        inst = Instantiate("host", fmi2CoSimulation, argv[3], NULL, &cb, fmi2False, fmi2True);
        if (!inst) { fprintf(stderr, "fmi2Instantiate returned NULL\n"); return 4; }
        printf("INIT %d", (int)Setup(inst, fmi2False, 0.0, 0.0, fmi2False, 0.0));
    } else {
        fmi3InstantiateCoSimulationTYPE *Instantiate =
            (fmi3InstantiateCoSimulationTYPE *)symbol("fmi3InstantiateCoSimulation");
        f3.SetFloat64 = (fmi3SetFloat64TYPE *)symbol("fmi3SetFloat64");
        f3.SetInt32 = (fmi3SetInt32TYPE *)symbol("fmi3SetInt32");
        f3.SetInt64 = (fmi3SetInt64TYPE *)symbol("fmi3SetInt64");
        f3.SetBoolean = (fmi3SetBooleanTYPE *)symbol("fmi3SetBoolean");
        f3.GetFloat64 = (fmi3GetFloat64TYPE *)symbol("fmi3GetFloat64");
        f3.GetInt32 = (fmi3GetInt32TYPE *)symbol("fmi3GetInt32");
        f3.GetInt64 = (fmi3GetInt64TYPE *)symbol("fmi3GetInt64");
        f3.GetBoolean = (fmi3GetBooleanTYPE *)symbol("fmi3GetBoolean");
        f3.DoStep = (fmi3DoStepTYPE *)symbol("fmi3DoStep");
        f3.GetState = (fmi3GetFMUStateTYPE *)symbol("fmi3GetFMUState");
        f3.SetState = (fmi3SetFMUStateTYPE *)symbol("fmi3SetFMUState");
        f3.FreeState = (fmi3FreeFMUStateTYPE *)symbol("fmi3FreeFMUState");
        f3.StateSize = (fmi3SerializedFMUStateSizeTYPE *)symbol("fmi3SerializedFMUStateSize");
        f3.Serialize = (fmi3SerializeFMUStateTYPE *)symbol("fmi3SerializeFMUState");
        f3.Deserialize = (fmi3DeserializeFMUStateTYPE *)symbol("fmi3DeserializeFMUState");
        inst = Instantiate("host", argv[3], NULL, fmi3False, fmi3True, fmi3False, fmi3False, NULL, 0, NULL, log_fmi3, NULL);
        if (!inst) { fprintf(stderr, "fmi3InstantiateCoSimulation returned NULL\n"); return 4; }
        printf("INIT");
    }
    if (strcmp(argv[8], "-") != 0) { /* parameters: R3=<hex bits>,I7=2,E0=1,B1=1 */
        char *spec = argv[8];
        while (*spec) {
            char type = spec[0], *end;
            unsigned int vr = (unsigned int)strtoul(spec + 1, &end, 10);
            if (*end != '=') { fprintf(stderr, "bad parameter list\n"); return 1; }
            spec = end + 1;
            end = strchr(spec, ',');
            if (end) *end = '\0';
            printf(" %d", set_value(type, vr, type == 'R' ? from_bits(spec) : (double)atol(spec)));
            spec = end ? end + 1 : spec + strlen(spec);
        }
    }
    if (version == 2) {
        printf(" %d", (int)((fmi2EnterInitializationModeTYPE *)symbol("fmi2EnterInitializationMode"))(inst));
        printf(" %d\n", (int)((fmi2ExitInitializationModeTYPE *)symbol("fmi2ExitInitializationMode"))(inst));
    } else {
        printf(" %d", (int)((fmi3EnterInitializationModeTYPE *)symbol("fmi3EnterInitializationMode"))(
            inst, fmi3False, 0.0, 0.0, fmi3False, 0.0));
        printf(" %d\n", (int)((fmi3ExitInitializationModeTYPE *)symbol("fmi3ExitInitializationMode"))(inst));
    }

    for (k = 0; k < n; k++) {
        int s_set = 0, s_step, s_get = 0;
        for (i = 0; i < nin; i++) s_set |= set_value(in[i].type, in[i].vr, in_values[k][i]);
        s_step = do_step(k * h, h);
        for (i = 0; i < nout; i++) s_get |= get_value(out[i].type, out[i].vr, &out_values[k][i]);
        printf("STEP %d %d %d %d", k, s_set, s_step, s_get);
        for (i = 0; i < nout; i++) {
            if (out[i].type == 'R') printf(" %016" PRIx64, out_values[k][i]);
            else printf(" %" PRId64, (int64_t)out_values[k][i]);
        }
        printf("\n");
        if (k + 1 == replay) {
            saved = take_state(&saved_size);
            if (saved == NULL) { fprintf(stderr, "the FMU state could not be taken\n"); return 5; }
        }
    }
    if (saved != NULL) {
        int differ = 0;
        uint64_t v;
        if (!restore_state(saved, saved_size)) { fprintf(stderr, "the FMU state could not be restored\n"); return 5; }
        for (k = replay; k < n; k++) {
            for (i = 0; i < nin; i++) set_value(in[i].type, in[i].vr, in_values[k][i]);
            st = do_step(k * h, h);
            if (st != 0) differ++;
            for (i = 0; i < nout; i++) {
                get_value(out[i].type, out[i].vr, &v);
                if (v != out_values[k][i]) differ++;
            }
        }
        printf("REPLAY %d %d\n", replay, differ);
        free(saved);
    }
    if (version == 2) {
        printf("END %d\n", (int)((fmi2TerminateTYPE *)symbol("fmi2Terminate"))(inst));
        ((fmi2FreeInstanceTYPE *)symbol("fmi2FreeInstance"))(inst);
    } else {
        printf("END %d\n", (int)((fmi3TerminateTYPE *)symbol("fmi3Terminate"))(inst));
        ((fmi3FreeInstanceTYPE *)symbol("fmi3FreeInstance"))(inst);
    }
    printf("DONE\n");
    fflush(stdout);
    return 0;
}
