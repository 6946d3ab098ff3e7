/* Minimal FMI 2.0 co-simulation host: one FMU, one instance, inputs from a CSV file. */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"

#define MAXV 64

typedef struct { char type; fmi2ValueReference vr; } Spec;

static int parse_specs(const char *text, Spec *out)
{
    int n = 0;
    const char *p = text;
    while (*p && *p != '\n' && *p != '\r') {
        char *end;
        if (n == MAXV || (p[0] != 'R' && p[0] != 'B' && p[0] != 'I')) return -1;
        out[n].type = p[0];
        out[n].vr = (fmi2ValueReference)strtoul(p + 1, &end, 10);
        if (end == p + 1) return -1;
        n++;
        p = end;
        if (*p == ',') p++;
    }
    return n;
}

static void logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    char text[4096];
    char *q;
    va_list ap;
    (void)env; (void)category;
    va_start(ap, message);
    vsnprintf(text, sizeof text, message, ap);
    va_end(ap);
    for (q = text; *q; q++) if (*q == '\n' || *q == '\r') *q = ' ';
    printf("LOG %d %s %s\n", (int)status, instance, text);
    fflush(stdout);
}

#define GET(sym) fmi2##sym##TYPE *sym = (fmi2##sym##TYPE *)dlsym(lib, "fmi2" #sym); \
    if (!sym) { fprintf(stderr, "the binary has no fmi2" #sym "\n"); return 3; }

int main(int argc, char **argv)
{
    /* so uri guid h n inputs.csv outputs params */
    Spec in[MAXV], out[MAXV];
    fmi2ValueReference rin[MAXV], bin[MAXV], rout[MAXV], bout[MAXV];
    fmi2Real rval[MAXV], rres[MAXV];
    fmi2Boolean bval[MAXV], bres[MAXV];
    int nin, nout, nri = 0, nbi = 0, nro = 0, nbo = 0, i, k, n;
    double h;
    char line[65536];
    FILE *csv;
    void *lib;
    fmi2Component c;
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};

    if (argc != 9) { fprintf(stderr, "usage: host SO URI GUID H N INPUTS.csv OUTPUTS PARAMS\n"); return 1; }
    h = strtod(argv[4], NULL);
    n = atoi(argv[5]);
    lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "dlopen: %s\n", dlerror()); return 2; }
    GET(Instantiate) GET(SetupExperiment) GET(EnterInitializationMode) GET(ExitInitializationMode)
    GET(SetReal) GET(SetInteger) GET(SetBoolean) GET(GetReal) GET(GetBoolean) GET(DoStep)
    GET(Terminate) GET(FreeInstance)

    csv = fopen(argv[6], "r");
    if (!csv || !fgets(line, sizeof line, csv)) { fprintf(stderr, "cannot read %s\n", argv[6]); return 1; }
    nin = parse_specs(line, in);
    nout = parse_specs(argv[7], out);
    if (nin < 0 || nout < 0) { fprintf(stderr, "bad variable list\n"); return 1; }
    for (i = 0; i < nin; i++) {
        if (in[i].type == 'R') rin[nri++] = in[i].vr; else bin[nbi++] = in[i].vr;
    }
    for (i = 0; i < nout; i++) {
        if (out[i].type == 'R') rout[nro++] = out[i].vr; else bout[nbo++] = out[i].vr;
    }

    c = Instantiate("chost", fmi2CoSimulation, argv[3], argv[2], &cb, fmi2False, fmi2True);
    if (!c) { fprintf(stderr, "fmi2Instantiate returned NULL\n"); return 4; }
    printf("INIT %d", (int)SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0));
    if (strcmp(argv[8], "-") != 0) {  /* parameters: R3=0.5,I7=2,B1=1 */
        char *spec = argv[8];
        while (*spec) {
            char type = spec[0], *end;
            fmi2ValueReference vr = (fmi2ValueReference)strtoul(spec + 1, &end, 10);
            if (*end != '=') { fprintf(stderr, "bad parameter list\n"); return 1; }
            spec = end + 1;
            if (type == 'R') {
                fmi2Real v = strtod(spec, &end);
                printf(" %d", (int)SetReal(c, &vr, 1, &v));
            } else {
                long v = strtol(spec, &end, 10);
                fmi2Integer iv = (fmi2Integer)v;
                fmi2Boolean bv = v ? fmi2True : fmi2False;
                printf(" %d", type == 'I' ? (int)SetInteger(c, &vr, 1, &iv) : (int)SetBoolean(c, &vr, 1, &bv));
            }
            spec = end;
            if (*spec == ',') spec++;
        }
    }
    printf(" %d", (int)EnterInitializationMode(c));
    printf(" %d\n", (int)ExitInitializationMode(c));

    for (k = 0; k < n; k++) {
        int s_set = 0, s_step, s_get = 0;
        char *tok;
        if (nin > 0) {
            int ri = 0, bi = 0;
            if (!fgets(line, sizeof line, csv)) { fprintf(stderr, "the CSV has fewer than %d rows\n", n); return 1; }
            tok = strtok(line, ",\r\n");
            for (i = 0; i < nin; i++) {
                if (!tok) { fprintf(stderr, "row %d is short\n", k); return 1; }
                if (in[i].type == 'R') rval[ri++] = strtod(tok, NULL);
                else bval[bi++] = atoi(tok) ? fmi2True : fmi2False;
                tok = strtok(NULL, ",\r\n");
            }
            if (nri) s_set |= SetReal(c, rin, (size_t)nri, rval);
            if (nbi) s_set |= SetBoolean(c, bin, (size_t)nbi, bval);
        }
        s_step = DoStep(c, k * h, h, fmi2True);
        if (nro) s_get |= GetReal(c, rout, (size_t)nro, rres);
        if (nbo) s_get |= GetBoolean(c, bout, (size_t)nbo, bres);
        printf("STEP %d %d %d %d", k, s_set, s_step, s_get);
        for (i = 0; i < nro; i++) printf(" %.17g", rres[i]);
        for (i = 0; i < nbo; i++) printf(" %d", (int)bres[i]);
        printf("\n");
    }
    fclose(csv);
    printf("END %d\n", (int)Terminate(c));
    FreeInstance(c);
    printf("DONE\n");
    fflush(stdout);
    return 0;
}
