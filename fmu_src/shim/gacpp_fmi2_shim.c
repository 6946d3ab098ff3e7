/*
 * gacpp_fmi2_shim.c -- the front binary of the project's pythonfmu FMUs (FMI 2.0 co-simulation).
 *
 * gacpp.fmu.builder.build_fmu compiles this file into binaries/linux64/<modelIdentifier>.so and
 * keeps pythonfmu's own binary beside it as binaries/linux64/pythonfmu-export.so. Every FMI call
 * of the importer lands here and is forwarded to that inner binary.
 *
 * Why a shim (the decision, and its reason)
 * -----------------------------------------
 * pythonfmu 0.7.0 maps a normal return of the Python slave to fmi2OK and a Python exception to
 * fmi2Fatal (after which its instance holds freed objects); only doStep can say fmi2Discard. So a
 * Python slave cannot answer an illegal call (set on an output, get before initialisation,
 * doStep with h <= 0, a NaN input, ...) with fmi2Error, which the role contract
 * (docs/interface.md) requires. The slave base (fmu_src/base/) already logs every such refusal with status
 * fmi2Error. The shim gives the pythonfmu instance its own logger callback, records the worst
 * status logged during each call and returns the worse of that and the inner status. A refusal
 * logged at fmi2Error therefore reaches the importer as fmi2Error, in the same call.
 * Patching pythonfmu's C++ sources was rejected: the project would then have to build and ship a
 * fork of it. Raising exceptions from Python was rejected too: pythonfmu turns them into
 * fmi2Fatal and frees the instance. A small C file compiled at build time against the FMI
 * headers of the installed fmpy keeps pythonfmu unmodified.
 *
 * The same shim also makes the FMU loadable by non-Python importers. pythonfmu's binary leaves
 * the Py* symbols undefined, so a C host fails with "undefined symbol: _Py_NoneStruct" unless
 * libpython was loaded globally first. At the first fmi2Instantiate, if Py_IsInitialized is not
 * visible in the process, the shim loads libpython with RTLD_GLOBAL. It tries, in order:
 * $GACPP_LIBPYTHON, then the lines of resources/gacpp_libpython.txt written at build time (the
 * full path from sysconfig LIBDIR/LDLIBRARY, then the soname). Only then does it load the inner
 * binary, RTLD_LOCAL.
 *
 * What the shim does per call
 * ---------------------------
 * - Status: the result is max(inner status, worst status logged during the call). A refusal
 *   logged at fmi2Error gives fmi2Error, also when doStep returned Discard. A step failure that
 *   the slave logs at fmi2Discard stays fmi2Discard. A logged warning gives at least fmi2Warning.
 *   An inner fmi2Fatal stays fmi2Fatal.
 * - Logging: the inner instance always runs with logging on and all categories, so that the
 *   shim sees every message and can settle the status even when the host turned logging off.
 *   The shim forwards a message to the host's logger, with the host's componentEnvironment and
 *   the instance name, while the host's loggingOn is true and the message's category is enabled.
 *   fmi2SetDebugLogging is handled here, not by pythonfmu. With logging off nothing is
 *   forwarded: FMI 2.0 (and FMI 3.0 explicitly) says so. Also, fmpy 0.3.32's logger proxy
 *   delivers every proxied callback to the one registered last, which may be freed already.
 * - The host logger is printf-style. The text is therefore made a safe format that prints
 *   itself: the base already escapes '%' as "%%"; such pairs are kept and every other '%' is
 *   doubled (in the shim's own messages every '%' is doubled). No conversion reaches the host's
 *   vsnprintf. No variadic arguments are passed, so a host that does not format (a plain ctypes
 *   callback) still gets the whole text, with "%%" for '%'.
 * - Instantiate and Reset: right after them the shim makes one empty fmi2GetReal (nvr = 0). That
 *   call flushes messages the slave logged in __init__: pythonfmu sends its queue only at the end
 *   of a call, and a queue still full at fmi2FreeInstance crashes it. If an error was logged
 *   there (e.g. the slave base's issue-228 guard), fmi2Instantiate returns NULL and fmi2Reset
 *   returns fmi2Error. fmi2Instantiate also refuses a GUID that differs from the one in
 *   <resources>/../modelDescription.xml, when that file is found, and fmuType ModelExchange.
 * - FMU state: get/set/free/serialize/deserialize are forwarded. A failed get or deserialize
 *   leaves the host's pointer unchanged. A state replaced in place is freed. FreeFMUstate sets
 *   *FMUstate to NULL. Serialization passes the inner binary the exact size, so a larger host
 *   buffer is never over-read.
 * - Arguments the inner binary would dereference blindly (a NULL array with nvr > 0, a NULL
 *   state) are refused with fmi2Error instead of a crash.
 * - After an inner fmi2Fatal, pythonfmu has already released the instance's Python objects. Every
 *   later call returns fmi2Fatal without touching them. fmi2FreeInstance then frees only the
 *   wrapper and leaks the inner C++ object, because freeing it would release those objects twice.
 * - Model-exchange functions are exported as stubs that return fmi2Error, for importers that
 *   look up every FMI 2.0 symbol. fmpy's FMU2Slave looks up the 34 common and co-simulation ones.
 *
 * The value mirror
 * ----------------
 * A get or set through pythonfmu costs a few microseconds of Python; the walking loop makes six
 * per communication step besides its three doSteps. So the slave (fmu_src/base/mirror.py, _Mirror)
 * claims, while it is created (fmi2Instantiate, fmi2Reset), a block of memory from this shim
 * with gacpp_shim_claim_mirror(n): a value slot per value reference, flags saying which
 * variables may be served, and "active". While active (the slave says so only in the state
 * stepComplete), fmi2GetReal/Integer/Boolean of variables all flagged readable are answered from
 * the block, and fmi2SetReal/Integer/Boolean of inputs all flagged settable store the values
 * there and set "dirty", without calling the slave. A Real must be finite for that; Booleans are
 * stored as 0/1. Anything else (another state, an unflagged variable, a NaN, a NULL array) goes
 * to the slave as before, which refuses with a logged reason. The slave takes stored inputs at
 * the start of every call that reaches it and writes its values back at the end, so both sides
 * always agree. An FMU built without the shim, or a slave that does not claim, never uses it.
 *
 * The fast doStep
 * ---------------
 * The common doStep (step mode, the step size the slave accepted last, t where it expects it,
 * the end before stopTime, no refusal waiting) is run here once the slave armed it
 * (_Mirror.arm): the inputs the host stored in the mirror are set on the slave object, the
 * slave class's step(t, h) is called through the Python C API (looked up with dlsym; this
 * file is compiled without Python's headers), the outputs are read back in one call, written to
 * the mirror and checked finite. pythonfmu's C++ layer and the slave base's do_step, about 2 us
 * per step, are not run. The slave's step count and next communication point are kept in the
 * mirror meanwhile and handed back at the start of every call that reaches Python. Anything
 * unusual (step() raises, an output is not finite or not a number) is decided by the slave's
 * _fast_problem, with the same outcome, message and traceback as its do_step; a message the
 * slave queues during the step is sent to the host by an empty fmi2GetReal through pythonfmu
 * before the step returns. fmi2LastSuccessfulTime and fmi2Terminated are kept here, for both
 * paths, as pythonfmu keeps them. fmi2Reset and fmi2FreeInstance disarm it before the slave
 * object goes away.
 *
 * Threads: every instance has its own state. One instance per thread is safe. Several threads on
 * one instance need the host's serialisation, as FMI 2.0 says. The only globals are the library
 * handles and the inner function table, loaded once under a mutex.
 *
 * Process exit (the fix of a use-after-free in pythonfmu 0.7.0; fmu_src/README.md, "Exit")
 * ------------------------------------------------------------------------------------------
 * pythonfmu keeps its interpreter owner in a C++ global `std::shared_ptr<PyState> pyState`. Its
 * destructor is registered with the C++ exit handlers, and the library's
 * `__attribute__((destructor)) onLibraryUnload` calls `finalizePythonInterpreter()`, which does
 * `pyState = nullptr`. A host that keeps the library loaded until exit() (fmpy's container, the
 * FMU Compliance Checker's FMI Library, a C host returning from main) runs the exit handlers
 * first: the shared_ptr is destroyed, its control block freed. Then the ELF destructors run and
 * onLibraryUnload resets the destroyed shared_ptr: it decrements and releases the freed control
 * block a second time. The heap is corrupted, and glibc aborts later ("free(): corrupted
 * unsorted chunks" in libgfortran's or OpenBLAS's destructor). The fix: after the first inner
 * fmi2Instantiate (by then pythonfmu's handler is registered, whether its global is made at load
 * or at first use), the shim registers its own exit handler, which calls the inner library's
 * finalizePythonInterpreter(). Registered later, it runs earlier: pyState is released while it
 * is alive, and both of pythonfmu's later resets see an empty pointer. The handler's code must
 * still be mapped at exit, so the shim pins itself (RTLD_NODELETE) and never dlcloses the inner
 * binary: a host's dlclose then unloads nothing, and an FMU loaded again in the same process
 * reuses the same libraries (and the same interpreter; a second Py_Initialize after a
 * Py_Finalize would not work with numpy).
 *
 * Build: cc -std=c99 -O2 -fPIC -shared -fvisibility=hidden -Wall -Wextra -Werror -I<fmpy>/c-code
 * gacpp_fmi2_shim.c -ldl -pthread (done by gacpp.fmu.shim; the FMI headers are those of the installed
 * fmpy, not copied here; gacpp_shim_mirror.h is written beside this file for each compile).
 */

#define _GNU_SOURCE
#include <dlfcn.h>
#include <errno.h>
#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/types.h>

#include "fmi2Functions.h"
#include "gacpp_shim_mirror.h"

#define SHIM_INNER_BINARY "pythonfmu-export.so"
#define SHIM_LIBPYTHON_FILE "gacpp_libpython.txt"
#define SHIM_LIBPYTHON_ENV "GACPP_LIBPYTHON"

/* ------------------------------------------------------------------------------------------ */
/* the inner (pythonfmu) binary                                                                */
/* ------------------------------------------------------------------------------------------ */

/* the functions the shim forwards (the others it answers itself) */
#define SHIM_INNER_FUNCTIONS(X)                                                                \
    X(Instantiate) X(FreeInstance) X(SetupExperiment) X(EnterInitializationMode)               \
    X(ExitInitializationMode) X(Terminate) X(Reset) X(GetReal) X(GetInteger) X(GetBoolean)     \
    X(GetString) X(SetReal) X(SetInteger) X(SetBoolean) X(SetString) X(GetFMUstate)            \
    X(SetFMUstate) X(FreeFMUstate) X(SerializedFMUstateSize) X(SerializeFMUstate)              \
    X(DeSerializeFMUstate) X(DoStep) X(GetRealStatus) X(GetBooleanStatus)

typedef struct {
#define SHIM_DECLARE(name) fmi2##name##TYPE *name;
    SHIM_INNER_FUNCTIONS(SHIM_DECLARE)
#undef SHIM_DECLARE
} InnerApi;

static pthread_mutex_t g_lock = PTHREAD_MUTEX_INITIALIZER;
static int g_ready;          /* set once, under g_lock, after every handle below is valid */
static void *g_libpython;    /* NULL when the process already had the Python C API */
static void *g_inner;
static void *g_self;         /* this binary, pinned (RTLD_NODELETE) */
static void (*g_finalize)(void); /* the inner binary's finalizePythonInterpreter, or NULL */
static int g_exit_handler;   /* 1 once finalize_at_exit is registered, under g_lock */
static InnerApi g_api;
static __thread struct Shim_ *g_creating; /* the instance whose slave is being created */

/* ------------------------------------------------------------------------------------------ */
/* one instance                                                                                */
/* ------------------------------------------------------------------------------------------ */

/* The value mirror (see "The value mirror" above): ShimMirror and the MIRROR_*, DIRTY_* and PULL_*
   constants come from gacpp_shim_mirror.h, which the build (gacpp.fmu.shim.mirror_header) writes
   from the tables in fmu_src/base/mirror.py, the one definition of the layout. One allocation:
   the header, then the arrays. MIRROR_WRITTEN is written here, the other flags by the slave. */

typedef struct Shim_ {
    fmi2Component inner;
    ShimMirror *mirror;          /* NULL until the slave claims it */
    fmi2CallbackFunctions host;  /* copy of the importer's callbacks */
    fmi2CallbackFunctions own;   /* what the inner instance gets: our logger, env = this struct */
    char *name;
    int logging_on;              /* the host's wish (fmi2Instantiate / fmi2SetDebugLogging) */
    size_t n_categories;
    char **categories;
    int worst;                   /* worst status logged during the current call */
    int dead;                    /* the inner instance returned fmi2Fatal */
    /* fmi2LastSuccessfulTime and fmi2Terminated, kept here for both doStep paths (pythonfmu keeps
       them in its C++ component, which the fast doStep does not pass through) */
    double last_successful_time; /* NaN before the first doStep */
    int wants_to_terminate;      /* a doStep was discarded */
} Shim;

static int severity(fmi2Status status)
{
    /* fmi2Pending is not a severity; anything unknown counts as an error */
    if (status == fmi2Pending) return fmi2OK;
    if ((int)status < (int)fmi2OK || (int)status > (int)fmi2Fatal) return fmi2Error;
    return (int)status;
}

/* The message as a printf format that prints it: every '%' doubled, except that with
   keep_pairs a "%%" (the slave base's escape) is kept as it is. Returns buf, a malloc'ed string
   (the caller frees it), or NULL when out of memory. */
static char *safe_format(const char *text, int keep_pairs, char *buf, size_t bufsize)
{
    size_t need = 1;
    const char *p;
    char *out, *q;
    if (text == NULL) text = "";
    for (p = text; *p; p++) {
        if (*p == '%') {
            need += 2;
            if (keep_pairs && p[1] == '%') p++;
        } else {
            need += 1;
        }
    }
    out = need <= bufsize ? buf : (char *)malloc(need);
    if (out == NULL) return NULL;
    for (p = text, q = out; *p; p++) {
        if (*p == '%') {
            *q++ = '%';
            *q++ = '%';
            if (keep_pairs && p[1] == '%') p++;
        } else {
            *q++ = *p;
        }
    }
    *q = '\0';
    return out;
}

static void send_to_host(const fmi2CallbackFunctions *host, const char *name, fmi2Status status,
                         const char *category, const char *text, int keep_pairs)
{
    char stack[1024];
    char *msg;
    if (host == NULL || host->logger == NULL) return;
    msg = safe_format(text, keep_pairs, stack, sizeof stack);
    host->logger(host->componentEnvironment, name ? name : "", status, category ? category : "",
                 msg ? msg : "(gacpp shim: a log message was dropped: out of memory)");
    if (msg != NULL && msg != stack) free(msg);
}

/* The category of the shim's own messages (pythonfmu's names for the slave's). */
static const char *category_of(fmi2Status status)
{
    switch (status) {
    case fmi2Warning: return "logStatusWarning";
    case fmi2Discard: return "logStatusDiscard";
    case fmi2Error: return "logStatusError";
    case fmi2Fatal: return "logStatusFatal";
    default: return "logAll";
    }
}

/* A message of the shim itself before an instance exists, printf-formatted here; sent only if
   the host's loggingOn is true. */
static void shim_log(const fmi2CallbackFunctions *host, int on, const char *name, fmi2Status status,
                     const char *fmt, ...)
{
    char text[2048];
    va_list ap;
    if (!on) return;
    va_start(ap, fmt);
    vsnprintf(text, sizeof text, fmt, ap);
    va_end(ap);
    send_to_host(host, name, status, category_of(status), text, 0);
}

static int category_enabled(const Shim *s, const char *category)
{
    size_t i;
    if (s->n_categories == 0) return 1;
    if (category == NULL) return 0;
    for (i = 0; i < s->n_categories; i++)
        if (strcmp(s->categories[i], category) == 0) return 1;
    return 0;
}

/* The logger the inner instance calls. pythonfmu passes the message as the format and no
   arguments, so the variadic part is never read. */
static void inner_logger(fmi2ComponentEnvironment env, fmi2String instanceName, fmi2Status status,
                         fmi2String category, fmi2String message, ...)
{
    Shim *s = (Shim *)env;
    int sev = severity(status);
    (void)instanceName;
    if (s == NULL) return;
    if (sev > s->worst) s->worst = sev;
    if (s->logging_on && category_enabled(s, category))
        send_to_host(&s->host, s->name, status, category, message, 1);
}

/* The status the host gets: the worse of the inner status and what was logged meanwhile. */
static fmi2Status settle(Shim *s, fmi2Status status)
{
    int result = severity(status);
    if (status == fmi2Fatal) s->dead = 1;
    if (s->worst > result) result = s->worst;
    if (status == fmi2Pending && result == fmi2OK) return fmi2Pending;
    return (fmi2Status)result;
}

/* A message of the shim about an instance, filtered like the slave's messages. */
static void instance_log(Shim *s, fmi2Status status, const char *fmt, ...)
{
    char text[1024];
    va_list ap;
    if (!s->logging_on || !category_enabled(s, category_of(status))) return;
    va_start(ap, fmt);
    vsnprintf(text, sizeof text, fmt, ap);
    va_end(ap);
    send_to_host(&s->host, s->name, status, category_of(status), text, 0);
}

/* A call the shim refuses itself (a NULL argument, a string that is not UTF-8, fmi2CancelStep, a
   function this FMU does not provide): fmi2Error with the reason logged, and the error state of
   FMI 2.0, like every refusal of the slave. The slave holds the state machine, so it is told
   through the mirror block (DIRTY_REFUSED and the reason) and takes it at once, in an empty
   fmi2GetReal: from then on it refuses every change and serves its safe outputs, until fmi2Reset
   or fmi2SetFMUstate. A slave that claimed no block (not made with the project's slave base)
   is not told, and for it such a refusal is not sticky. */
static fmi2Status shim_refuse(Shim *s, const char *fmt, ...)
{
    char text[MIRROR_REASON_SIZE]; /* the size of the reason, which holds all of it */
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(text, sizeof text, fmt, ap);
    va_end(ap);
    if (s->logging_on && category_enabled(s, category_of(fmi2Error)))
        send_to_host(&s->host, s->name, fmi2Error, category_of(fmi2Error), text, 0);
    if (s->mirror != NULL && !s->dead) {
        s->mirror->active = 0;
        snprintf(s->mirror->reason, sizeof s->mirror->reason, "%s", text);
        s->mirror->dirty |= DIRTY_REFUSED;
        (void)g_api.GetReal(s->inner, NULL, 0, NULL);
    }
    return fmi2Error;
}

#define refuse(s, ...) shim_refuse((s), __VA_ARGS__)

/* Common entry of every forwarded call: the instance, unless it is unusable. */
#define SHIM_ENTER(c, call)                                                                    \
    Shim *s = (Shim *)(c);                                                                     \
    if (s == NULL) return fmi2Error;                                                           \
    if (s->dead) {                                                                             \
        instance_log(s, fmi2Fatal, "%s refused: this instance had a fatal error; only "        \
                     "fmi2FreeInstance is allowed", call);                                     \
        return fmi2Fatal;                                                                      \
    }                                                                                          \
    s->worst = fmi2OK

#define SHIM_NEED_ARRAYS(call, nvr, vr, value)                                                 \
    if ((nvr) > 0 && ((vr) == NULL || (value) == NULL))                                        \
        return refuse(s, "%s: nvr = %zu but a NULL array was passed", call, (size_t)(nvr))

/* ------------------------------------------------------------------------------------------ */
/* loading libpython and the inner binary                                                      */
/* ------------------------------------------------------------------------------------------ */

static const char shim_anchor = 0; /* an object of this binary, for dladdr */

static int hex_digit(char ch)
{
    if (ch >= '0' && ch <= '9') return ch - '0';
    if (ch >= 'a' && ch <= 'f') return ch - 'a' + 10;
    if (ch >= 'A' && ch <= 'F') return ch - 'A' + 10;
    return -1;
}

static char *uri_to_path(const char *uri)
{
    const char *p;
    char *out, *q;
    if (uri == NULL) return NULL;
    if (strncmp(uri, "file://localhost/", 17) == 0) p = uri + 16;
    else if (strncmp(uri, "file:///", 8) == 0) p = uri + 7;
    else if (strncmp(uri, "file:/", 6) == 0) p = uri + 5;
    else return NULL;
    out = (char *)malloc(strlen(p) + 1);
    if (out == NULL) return NULL;
    for (q = out; *p; p++) {
        int hi = *p == '%' ? hex_digit(p[1]) : -1;
        int lo = hi >= 0 ? hex_digit(p[2]) : -1;
        if (lo >= 0) {
            *q++ = (char)(hi * 16 + lo);
            p += 2;
        } else {
            *q++ = *p;
        }
    }
    while (q > out + 1 && q[-1] == '/') q--;
    *q = '\0';
    return out;
}

/* Directory of this shim binary (malloc'ed), or NULL. */
static char *shim_directory(void)
{
    Dl_info info;
    const char *slash;
    char *dir;
    size_t n;
    if (dladdr(&shim_anchor, &info) == 0 || info.dli_fname == NULL) return NULL;
    slash = strrchr(info.dli_fname, '/');
    if (slash == NULL) return strdup(".");
    n = (size_t)(slash - info.dli_fname);
    dir = (char *)malloc(n + 1);
    if (dir == NULL) return NULL;
    memcpy(dir, info.dli_fname, n);
    dir[n] = '\0';
    return dir;
}

static void append(char *buf, size_t size, const char *fmt, ...)
{
    size_t used = strlen(buf);
    va_list ap;
    if (used + 1 >= size) return;
    va_start(ap, fmt);
    vsnprintf(buf + used, size - used, fmt, ap);
    va_end(ap);
}

static int try_libpython(const char *candidate, char *why, size_t whysize)
{
    void *h = dlopen(candidate, RTLD_NOW | RTLD_GLOBAL);
    if (h != NULL && dlsym(h, "Py_IsInitialized") != NULL) {
        g_libpython = h;
        return 1;
    }
    append(why, whysize, "%s%s (%s)", why[0] ? "; " : "", candidate,
           h == NULL ? dlerror() : "no Py_IsInitialized in it");
    return 0;
}

/* Load libpython (unless present) and the inner binary; 0 on success, else a reason in err. */
static int load_libraries(const char *resources, char *err, size_t errsize)
{
    int rc = 0;
    pthread_mutex_lock(&g_lock);
    if (!g_ready) {
        char why[2048] = "";
        char *dir = NULL;
        char path[4096];
        if (dlsym(RTLD_DEFAULT, "Py_IsInitialized") == NULL && g_libpython == NULL) {
            const char *env = getenv(SHIM_LIBPYTHON_ENV);
            int ok = env != NULL && env[0] != '\0' && try_libpython(env, why, sizeof why);
            if (!ok && resources != NULL) {
                FILE *f;
                snprintf(path, sizeof path, "%s/%s", resources, SHIM_LIBPYTHON_FILE);
                f = fopen(path, "r");
                if (f == NULL) {
                    append(why, sizeof why, "%scannot read %s (%s)", why[0] ? "; " : "", path,
                           strerror(errno));
                } else {
                    char line[4096];
                    while (!ok && fgets(line, sizeof line, f) != NULL) {
                        size_t n = strcspn(line, "\r\n");
                        line[n] = '\0';
                        if (line[0] == '\0' || line[0] == '#') continue;
                        ok = try_libpython(line, why, sizeof why);
                    }
                    fclose(f);
                }
            }
            if (!ok) {
                snprintf(err, errsize, "the Python C API is not loaded in this process and libpython "
                         "could not be loaded: %s. Set %s to the path of libpython3.X.so, or "
                         "LD_PRELOAD it", why[0] ? why : "no candidate", SHIM_LIBPYTHON_ENV);
                rc = -1;
            }
        }
        if (rc == 0) {
            dir = shim_directory();
            if (dir == NULL) {
                snprintf(err, errsize, "cannot find the directory of the shim binary (dladdr failed)");
                rc = -1;
            }
        }
        if (rc == 0) {
            snprintf(path, sizeof path, "%s/%s", dir, SHIM_INNER_BINARY);
            g_inner = dlopen(path, RTLD_NOW | RTLD_LOCAL);
            if (g_inner == NULL) {
                snprintf(err, errsize, "cannot load the pythonfmu binary: %.3000s", dlerror());
                rc = -1;
            }
        }
        if (rc == 0) {
#define SHIM_LOOKUP(name)                                                                      \
            if (rc == 0) {                                                                     \
                *(void **)(&g_api.name) = dlsym(g_inner, "fmi2" #name);                        \
                if (g_api.name == NULL) {                                                      \
                    snprintf(err, errsize, "%.2000s lacks fmi2" #name, path);                  \
                    rc = -1;                                                                   \
                }                                                                              \
            }
            SHIM_INNER_FUNCTIONS(SHIM_LOOKUP)
#undef SHIM_LOOKUP
        }
        if (rc == 0) {
            Dl_info info;
            /* pin this binary, so that the exit handler below stays mapped until exit */
            if (dladdr(&shim_anchor, &info) != 0 && info.dli_fname != NULL)
                g_self = dlopen(info.dli_fname, RTLD_NOW | RTLD_NOLOAD | RTLD_NODELETE);
            *(void **)(&g_finalize) = dlsym(g_inner, "finalizePythonInterpreter");
            g_ready = 1;
        }
        free(dir);
    }
    pthread_mutex_unlock(&g_lock);
    return rc;
}

/* See "Process exit" above: release pythonfmu's PyState before its own exit handler runs. */
static void finalize_at_exit(void)
{
    if (g_finalize != NULL) g_finalize();
}

/* Called after each inner fmi2Instantiate (successful or not): registers finalize_at_exit once,
   after pythonfmu has registered the destructor of its PyState. Without the pin the handler
   could outlive this binary, so it is registered only when the pin holds. */
static void register_exit_handler(void)
{
    pthread_mutex_lock(&g_lock);
    if (!g_exit_handler && g_finalize != NULL && g_self != NULL && atexit(finalize_at_exit) == 0)
        g_exit_handler = 1;
    pthread_mutex_unlock(&g_lock);
}

/* The guid attribute of <resources>/../modelDescription.xml (malloc'ed), or NULL if unknown. */
static char *model_guid(const char *resources)
{
    char path[4096];
    char *xml = NULL, *tag, *end, *p, *guid = NULL;
    long size;
    FILE *f;
    const char *slash = resources ? strrchr(resources, '/') : NULL;
    if (slash == NULL) return NULL;
    snprintf(path, sizeof path, "%.*s/modelDescription.xml", (int)(slash - resources), resources);
    f = fopen(path, "rb");
    if (f == NULL) return NULL;
    if (fseek(f, 0, SEEK_END) == 0 && (size = ftell(f)) > 0 && size < (64L << 20) &&
        fseek(f, 0, SEEK_SET) == 0 && (xml = (char *)malloc((size_t)size + 1)) != NULL &&
        fread(xml, 1, (size_t)size, f) == (size_t)size) {
        xml[size] = '\0';
        tag = strstr(xml, "<fmiModelDescription");
        end = tag ? strchr(tag, '>') : NULL;
        for (p = tag; p != NULL && end != NULL && (p = strstr(p, "guid")) != NULL && p < end; p += 4) {
            char *q = p + 4, quote;
            if (p[-1] != ' ' && p[-1] != '\t' && p[-1] != '\n' && p[-1] != '\r') continue;
            while (*q == ' ' || *q == '\t' || *q == '\n' || *q == '\r') q++;
            if (*q != '=') continue;
            q++;
            while (*q == ' ' || *q == '\t' || *q == '\n' || *q == '\r') q++;
            quote = *q;
            if (quote != '"' && quote != '\'') continue;
            p = strchr(q + 1, quote);
            if (p == NULL) break;
            guid = strndup(q + 1, (size_t)(p - q - 1));
            break;
        }
    }
    free(xml);
    fclose(f);
    return guid;
}

/* One empty get: flushes what the slave logged in __init__; returns the settled status. */
static fmi2Status flush_init_messages(Shim *s)
{
    s->worst = fmi2OK;
    return settle(s, g_api.GetReal(s->inner, NULL, 0, NULL));
}

static void free_shim(Shim *s)
{
    size_t i;
    if (s == NULL) return;
    for (i = 0; i < s->n_categories; i++) free(s->categories[i]);
    free(s->categories);
    free(s->name);
    free(s->mirror);
    free(s);
}

/* ------------------------------------------------------------------------------------------ */
/* the value mirror                                                                            */
/* ------------------------------------------------------------------------------------------ */

/* Called by the slave (through ctypes) while fmi2Instantiate or fmi2Reset creates it: the
   instance's mirror for n value references, cleared and inactive; NULL outside those calls. */
__attribute__((visibility("default"))) void *gacpp_shim_claim_mirror(size_t n)
{
    Shim *s = g_creating;
    ShimMirror *m;
    size_t size;
    if (s == NULL || n == 0 || n > ((size_t)1 << 24)) return NULL;
    m = s->mirror;
    if (m == NULL || m->n != n) {
        size = sizeof(ShimMirror) + n * (sizeof(double) + sizeof(int) + 1);
        m = (ShimMirror *)calloc(1, size);
        if (m == NULL) return NULL;
        free(s->mirror);
        s->mirror = m;
        m->n = n;
        m->real = (double *)(m + 1);
        m->ints = (int *)(m->real + n);
        m->flags = (unsigned char *)(m->ints + n);
    }
    m->active = 0;
    m->dirty = 0;
    m->reason[0] = '\0';
    m->fast = 0;
    m->logged = 0;
    m->steps = 0;
    m->slave = m->step = m->problem = m->none = m->real_values = m->int_values = NULL;
    m->n_pull = 0;
    memset(m->flags, 0, n);
    return m;
}

/* Whether the mirror is active and every value reference is below n and has the flag (never for flag 0). */
static int mirrored(const ShimMirror *m, const fmi2ValueReference vr[], size_t nvr, unsigned char flag)
{
    size_t i;
    if (m == NULL || !m->active || nvr == 0 || flag == 0) return 0;
    for (i = 0; i < nvr; i++)
        if (vr[i] >= m->n || !(m->flags[vr[i]] & flag)) return 0;
    return 1;
}

/* Stop serving calls from the mirror until the slave says otherwise. */
static void mirror_off(Shim *s)
{
    if (s->mirror != NULL) {
        s->mirror->active = 0;
        s->mirror->fast = 0; /* before the slave object it points to goes away */
    }
}

/* ------------------------------------------------------------------------------------------ */
/* the fast doStep                                                                             */
/* ------------------------------------------------------------------------------------------ */

/* The Python C API functions the fast doStep calls, looked up in the process (libpython is
   loaded globally by then: the slave exists). This file is compiled without Python's headers,
   so the types are spelled out: PyObject * is void *, Py_ssize_t is ssize_t, PyGILState_STATE
   an int. */
typedef struct {
    int (*GILState_Ensure)(void);
    void (*GILState_Release)(int);
    void *(*Float_FromDouble)(double);
    double (*Float_AsDouble)(void *);
    void *(*Long_FromLong)(long);
    long (*Long_AsLong)(void *);
    void *(*Bool_FromLong)(long);
    void *(*Object_CallFunctionObjArgs)(void *, ...);
    int (*Object_SetAttr)(void *, void *, void *);
    int (*Object_IsTrue)(void *);
    void (*DecRef)(void *);
    void *(*Err_Occurred)(void);
    void (*Err_Fetch)(void **, void **, void **);
    void (*Err_NormalizeException)(void **, void **, void **);
    int (*Exception_SetTraceback)(void *, void *);
    void (*Err_Clear)(void);
    ssize_t (*Tuple_Size)(void *);
    void *(*Tuple_GetItem)(void *, ssize_t);
} PyApi;

static PyApi g_py;
static int g_py_state; /* 0 not looked up, 1 usable, -1 not available: no fast doStep */

static int py_api(void)
{
    int state;
    pthread_mutex_lock(&g_lock);
    if (g_py_state == 0) {
        int ok = 1;
#define PY_FIND(field, symbol)                                                                 \
        *(void **)(&g_py.field) = dlsym(RTLD_DEFAULT, symbol);                                 \
        if (g_py.field == NULL) ok = 0;
        PY_FIND(GILState_Ensure, "PyGILState_Ensure")
        PY_FIND(GILState_Release, "PyGILState_Release")
        PY_FIND(Float_FromDouble, "PyFloat_FromDouble")
        PY_FIND(Float_AsDouble, "PyFloat_AsDouble")
        PY_FIND(Long_FromLong, "PyLong_FromLong")
        PY_FIND(Long_AsLong, "PyLong_AsLong")
        PY_FIND(Bool_FromLong, "PyBool_FromLong")
        PY_FIND(Object_CallFunctionObjArgs, "PyObject_CallFunctionObjArgs")
        PY_FIND(Object_SetAttr, "PyObject_SetAttr")
        PY_FIND(Object_IsTrue, "PyObject_IsTrue")
        PY_FIND(DecRef, "Py_DecRef")
        PY_FIND(Err_Occurred, "PyErr_Occurred")
        PY_FIND(Err_Fetch, "PyErr_Fetch")
        PY_FIND(Err_NormalizeException, "PyErr_NormalizeException")
        PY_FIND(Exception_SetTraceback, "PyException_SetTraceback")
        PY_FIND(Err_Clear, "PyErr_Clear")
        PY_FIND(Tuple_Size, "PyTuple_Size")
        PY_FIND(Tuple_GetItem, "PyTuple_GetItem")
#undef PY_FIND
        g_py_state = ok ? 1 : -1;
    }
    state = g_py_state;
    pthread_mutex_unlock(&g_lock);
    return state == 1;
}

/* The values of f(slave) (a tuple of numbers) into out[0 .. n-1]; 1 when all are finite, 0 when
   one is not, -1 on a Python error (set). */
static int take_values(void *f, void *slave, size_t n, double *real, int *ints)
{
    void *tuple = g_py.Object_CallFunctionObjArgs(f, slave, NULL);
    int finite = 1;
    size_t i;
    if (tuple == NULL) return -1;
    if (g_py.Tuple_Size(tuple) != (ssize_t)n) {
        g_py.DecRef(tuple);
        if (g_py.Err_Occurred() == NULL) return 0; /* not the shape armed: let the slave check */
        return -1;
    }
    for (i = 0; i < n; i++) {
        void *item = g_py.Tuple_GetItem(tuple, (ssize_t)i);
        if (real != NULL) {
            double x = g_py.Float_AsDouble(item);
            if (x == -1.0 && g_py.Err_Occurred() != NULL) { g_py.DecRef(tuple); return -1; }
            real[i] = x;
            if (!isfinite(x)) finite = 0;
        } else {
            long v = g_py.Long_AsLong(item);
            if (v == -1 && g_py.Err_Occurred() != NULL) { g_py.DecRef(tuple); return -1; }
            ints[i] = (int)v;
        }
    }
    g_py.DecRef(tuple);
    return finite;
}

/* The inputs the host stored, set on the slave; 0 on a Python error (set). */
static int hand_over_inputs(ShimMirror *m)
{
    size_t i;
    for (i = 0; i < m->n_pull; i++) {
        size_t vr = m->pull_vr[i];
        int kind = m->pull_kind[i];
        void *v = kind == PULL_REAL ? g_py.Float_FromDouble(m->real[vr])
                  : kind == PULL_INTEGER ? g_py.Long_FromLong(m->ints[vr]) : g_py.Bool_FromLong(m->ints[vr] != 0);
        int rc;
        if (v == NULL) return 0;
        rc = g_py.Object_SetAttr(m->slave, m->pull_name[i], v);
        g_py.DecRef(v);
        if (rc != 0) return 0;
    }
    return 1;
}

/* A doStep run here, without pythonfmu and the slave base's do_step: when the slave armed the
   fast path and the step is the one expected, the stored inputs are set on the slave, its step()
   is called, the outputs are written to the mirror and checked finite. Anything unusual (an
   exception, a non-finite output, a value that is not a number) goes to the slave's
   _fast_problem, which gives the outcome do_step would have given. Returns 0 when the step is
   not one for this path (the caller forwards it), else 1 with *status set as pythonfmu's
   fmi2DoStep would return it (the caller settles it with what was logged). */
static int fast_do_step(Shim *s, double t, double h, fmi2Status *status)
{
    ShimMirror *m = s->mirror;
    int gil, finite = 1, ok = 1;
    size_t i;
    void *tf, *hf, *result;
    if (m == NULL || !m->fast || !m->active || (m->dirty & DIRTY_REFUSED)) return 0;
    /* the ranges the slave wrote index m->real and m->ints: never outside them */
    if (m->real_first > m->real_stop || m->real_stop > m->n || m->int_first > m->int_stop || m->int_stop > m->n)
        return 0;
    for (i = 0; i < m->n_pull; i++)
        if (m->pull_vr[i] >= m->n) return 0;
    if (!(h == m->h_accepted && fabs(t - m->t_expected) <= m->t_tol && t + h <= m->t_last_free)) return 0;
    if (g_py_state != 1 && !py_api()) return 0;
    m->logged = 0; /* the slave sets it when it queues a message (also in calls pythonfmu ends) */
    gil = g_py.GILState_Ensure();
    tf = g_py.Float_FromDouble(t);
    hf = g_py.Float_FromDouble(h);
    if (tf == NULL || hf == NULL) {
        finite = -1;
    } else if ((m->dirty & DIRTY_INPUTS) && (m->dirty = 0, !hand_over_inputs(m))) {
        finite = -1;
    } else if ((result = g_py.Object_CallFunctionObjArgs(m->step, m->slave, tf, hf, NULL)) == NULL) {
        finite = -1;
    } else {
        g_py.DecRef(result);
        if (m->real_values != NULL)
            finite = take_values(m->real_values, m->slave, m->real_stop - m->real_first, m->real + m->real_first, NULL);
        if (finite >= 0 && m->int_values != NULL && take_values(m->int_values, m->slave,
                                                                m->int_stop - m->int_first, NULL,
                                                                m->ints + m->int_first) < 0)
            finite = -1;
    }
    if (finite == 1) {
        m->t_expected = t + h;
        m->steps++;
    } else {
        /* the slave decides: an exception (the failed step, with its traceback) or an output
           to check one by one */
        void *type = NULL, *value = NULL, *tb = NULL, *answer;
        if (finite < 0) {
            g_py.Err_Fetch(&type, &value, &tb);
            g_py.Err_NormalizeException(&type, &value, &tb);
            if (value != NULL && tb != NULL) g_py.Exception_SetTraceback(value, tb);
        }
        answer = g_py.Object_CallFunctionObjArgs(m->problem, m->slave, tf ? tf : m->none, hf ? hf : m->none,
                                                 value != NULL ? value : m->none, NULL);
        if (answer == NULL) {
            g_py.Err_Clear(); /* the slave base never lets this happen; if it does, an error */
            ok = -1;
        } else {
            ok = g_py.Object_IsTrue(answer) == 1;
            g_py.DecRef(answer);
        }
        if (type) g_py.DecRef(type);
        if (value) g_py.DecRef(value);
        if (tb) g_py.DecRef(tb);
    }
    if (tf) g_py.DecRef(tf);
    if (hf) g_py.DecRef(hf);
    g_py.GILState_Release(gil);
    if (m->logged) { /* messages queued in pythonfmu's list: a call that reaches pythonfmu sends them */
        m->logged = 0;
        (void)g_api.GetReal(s->inner, NULL, 0, NULL);
    }
    *status = ok > 0 ? fmi2OK : ok == 0 ? fmi2Discard : fmi2Error;
    return 1;
}

/* ------------------------------------------------------------------------------------------ */
/* FMI 2.0 common functions                                                                    */
/* ------------------------------------------------------------------------------------------ */

FMI2_Export const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

FMI2_Export const char *fmi2GetVersion(void) { return fmi2Version; }

FMI2_Export fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                                          fmi2String fmuResourceLocation,
                                          const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                                          fmi2Boolean loggingOn)
{
    char err[4096];
    char *resources, *guid;
    Shim *s;
    fmi2Status st;
    const char *name = instanceName ? instanceName : "";
    const int on = loggingOn != fmi2False;

    if (functions == NULL) return NULL;
    if (instanceName == NULL || fmuGUID == NULL || fmuResourceLocation == NULL) {
        shim_log(functions, on, name, fmi2Error, "fmi2Instantiate: instanceName, fmuGUID and "
                 "fmuResourceLocation must not be NULL");
        return NULL;
    }
    if (fmuType != fmi2CoSimulation) {
        shim_log(functions, on, name, fmi2Error, "fmi2Instantiate: this FMU supports co-simulation only "
                 "(fmuType = %d)", (int)fmuType);
        return NULL;
    }
    resources = uri_to_path(fmuResourceLocation);
    if (resources == NULL) {
        shim_log(functions, on, name, fmi2Error, "fmi2Instantiate: fmuResourceLocation '%s' is not a "
                 "file: URI", fmuResourceLocation);
        return NULL;
    }
    guid = model_guid(resources);
    if (guid != NULL && strcmp(guid, fmuGUID) != 0) {
        shim_log(functions, on, name, fmi2Error, "fmi2Instantiate: GUID '%s' does not match this FMU's "
                 "'%s'", fmuGUID, guid);
        free(guid);
        free(resources);
        return NULL;
    }
    free(guid);
    if (load_libraries(resources, err, sizeof err) != 0) {
        shim_log(functions, on, name, fmi2Fatal, "fmi2Instantiate: %s", err);
        free(resources);
        return NULL;
    }
    free(resources);

    s = (Shim *)calloc(1, sizeof *s);
    if (s == NULL || (s->name = strdup(name)) == NULL) {
        free(s);
        shim_log(functions, on, name, fmi2Error, "fmi2Instantiate: out of memory");
        return NULL;
    }
    s->last_successful_time = NAN;
    s->host = *functions;
    s->own = *functions;
    s->own.logger = inner_logger;
    s->own.stepFinished = NULL;
    s->own.componentEnvironment = s;
    s->logging_on = loggingOn != fmi2False;

    g_creating = s;
    s->inner = g_api.Instantiate(instanceName, fmuType, fmuGUID, fmuResourceLocation, &s->own, visible,
                                 fmi2True);
    g_creating = NULL;
    register_exit_handler();
    if (s->inner == NULL) {
        shim_log(functions, on, name, fmi2Error, "fmi2Instantiate: the Python slave could not be "
                 "instantiated (see the messages above)");
        free_shim(s);
        return NULL;
    }
    st = flush_init_messages(s);
    if (st >= fmi2Error) {
        shim_log(functions, on, name, fmi2Error, "fmi2Instantiate: the Python slave reported an error "
                 "while it was created (see the messages above)");
        if (!s->dead) g_api.FreeInstance(s->inner);
        free_shim(s);
        return NULL;
    }
    return (fmi2Component)s;
}

FMI2_Export void fmi2FreeInstance(fmi2Component c)
{
    Shim *s = (Shim *)c;
    if (s == NULL) return;
    s->worst = fmi2OK;
    mirror_off(s);
    if (!s->dead) g_api.FreeInstance(s->inner);
    free_shim(s);
}

FMI2_Export fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                                           const fmi2String categories[])
{
    char **copy = NULL;
    size_t i;
    SHIM_ENTER(c, "fmi2SetDebugLogging");
    if (nCategories > 0 && categories == NULL)
        return refuse(s, "fmi2SetDebugLogging: nCategories = %zu but categories is NULL", nCategories);
    if (nCategories > 0) {
        copy = (char **)calloc(nCategories, sizeof *copy);
        if (copy == NULL) return refuse(s, "fmi2SetDebugLogging: out of memory");
        for (i = 0; i < nCategories; i++) {
            copy[i] = strdup(categories[i] ? categories[i] : "");
            if (copy[i] == NULL) {
                while (i > 0) free(copy[--i]);
                free(copy);
                return refuse(s, "fmi2SetDebugLogging: out of memory");
            }
        }
    }
    for (i = 0; i < s->n_categories; i++) free(s->categories[i]);
    free(s->categories);
    s->categories = copy;
    s->n_categories = nCategories;
    s->logging_on = loggingOn != fmi2False;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                                           fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    SHIM_ENTER(c, "fmi2SetupExperiment");
    return settle(s, g_api.SetupExperiment(s->inner, toleranceDefined, tolerance, startTime,
                                           stopTimeDefined, stopTime));
}

FMI2_Export fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    SHIM_ENTER(c, "fmi2EnterInitializationMode");
    return settle(s, g_api.EnterInitializationMode(s->inner));
}

FMI2_Export fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    SHIM_ENTER(c, "fmi2ExitInitializationMode");
    return settle(s, g_api.ExitInitializationMode(s->inner));
}

FMI2_Export fmi2Status fmi2Terminate(fmi2Component c)
{
    SHIM_ENTER(c, "fmi2Terminate");
    return settle(s, g_api.Terminate(s->inner));
}

FMI2_Export fmi2Status fmi2Reset(fmi2Component c)
{
    fmi2Status st, flushed;
    SHIM_ENTER(c, "fmi2Reset");
    mirror_off(s);
    s->last_successful_time = NAN; /* a reset instance is like a new one */
    s->wants_to_terminate = 0;
    g_creating = s;
    st = settle(s, g_api.Reset(s->inner));
    g_creating = NULL;
    if (s->dead) return st;
    flushed = flush_init_messages(s);
    return flushed > st ? flushed : st;
}

/* ---- get / set ---- */

/* The shared get/set code is inlined into each of the eight functions, where the value type is a
   constant: each is then the code written for its type alone (the mirrored calls take a few ns). */
#define SHIM_INLINE static inline __attribute__((always_inline))

/* The four value types of FMI 2.0, the index of the tables below. */
typedef enum { VALUE_REAL, VALUE_INTEGER, VALUE_BOOLEAN, VALUE_STRING } ValueType;

static const char *const GET_CALL[] = {"fmi2GetReal", "fmi2GetInteger", "fmi2GetBoolean", "fmi2GetString"};
static const char *const SET_CALL[] = {"fmi2SetReal", "fmi2SetInteger", "fmi2SetBoolean", "fmi2SetString"};
/* the flag with which the mirror serves the call (0: never, a String) */
static const unsigned char GET_FLAG[] = {MIRROR_GET_REAL, MIRROR_GET_INTEGER, MIRROR_GET_BOOLEAN, 0};
static const unsigned char SET_FLAG[] = {MIRROR_SET_REAL, MIRROR_SET_INTEGER, MIRROR_SET_BOOLEAN, 0};

/* A get the mirror answers: 1 with value[] filled when it serves every value reference, else 0. */
SHIM_INLINE int mirror_read(const ShimMirror *m, ValueType type, const fmi2ValueReference vr[], size_t nvr, void *value)
{
    size_t i;
    if (!mirrored(m, vr, nvr, GET_FLAG[type])) return 0;
    if (type == VALUE_REAL) {
        fmi2Real *x = (fmi2Real *)value;
        for (i = 0; i < nvr; i++) x[i] = m->real[vr[i]];
    } else if (type == VALUE_INTEGER) {
        fmi2Integer *x = (fmi2Integer *)value;
        for (i = 0; i < nvr; i++) x[i] = m->ints[vr[i]];
    } else {
        fmi2Boolean *x = (fmi2Boolean *)value;
        for (i = 0; i < nvr; i++) x[i] = m->ints[vr[i]] ? fmi2True : fmi2False;
    }
    return 1;
}

/* A set the mirror takes: 1 with the values stored (a Boolean as 0/1), the inputs marked written
   and the block dirty, when it takes every value reference; else 0 and nothing stored. A Real
   that is not finite is never taken: the slave refuses it by name. */
SHIM_INLINE int mirror_store(ShimMirror *m, ValueType type, const fmi2ValueReference vr[], size_t nvr,
                             const void *value)
{
    size_t i;
    if (!mirrored(m, vr, nvr, SET_FLAG[type])) return 0;
    if (type == VALUE_REAL) {
        const fmi2Real *x = (const fmi2Real *)value;
        for (i = 0; i < nvr; i++)
            if (!isfinite(x[i])) return 0;
        for (i = 0; i < nvr; i++) m->real[vr[i]] = x[i];
    } else if (type == VALUE_INTEGER) {
        const fmi2Integer *x = (const fmi2Integer *)value;
        for (i = 0; i < nvr; i++) m->ints[vr[i]] = x[i];
    } else {
        const fmi2Boolean *x = (const fmi2Boolean *)value;
        for (i = 0; i < nvr; i++) m->ints[vr[i]] = x[i] != fmi2False;
    }
    for (i = 0; i < nvr; i++) m->flags[vr[i]] |= MIRROR_WRITTEN;
    m->dirty |= DIRTY_INPUTS;
    return 1;
}

/* Offset of the first byte of text that is not strict UTF-8 (as Python decodes it: no overlong
   forms, no surrogates, nothing above U+10FFFF), or -1 when all of it is. pythonfmu converts a
   string with Py_BuildValue("s") and turns the failure into fmi2Fatal, so such a string must not
   reach it. */
static long utf8_error(const char *text)
{
    const unsigned char *p = (const unsigned char *)text;
    while (*p) {
        unsigned cp, n, i;
        if (*p < 0x80) { p++; continue; }
        if (*p >= 0xC2 && *p <= 0xDF) { n = 1; cp = *p & 0x1F; }
        else if (*p >= 0xE0 && *p <= 0xEF) { n = 2; cp = *p & 0x0F; }
        else if (*p >= 0xF0 && *p <= 0xF4) { n = 3; cp = *p & 0x07; }
        else return (long)(p - (const unsigned char *)text);
        for (i = 1; i <= n; i++) {
            if ((p[i] & 0xC0) != 0x80) return (long)(p - (const unsigned char *)text);
            cp = (cp << 6) | (p[i] & 0x3F);
        }
        if ((n == 2 && (cp < 0x800 || (cp >= 0xD800 && cp <= 0xDFFF))) || (n == 3 && (cp < 0x10000 || cp > 0x10FFFF)))
            return (long)(p - (const unsigned char *)text);
        p += n + 1;
    }
    return -1;
}

/* Why fmi2SetString must not pass these strings to the slave (a NULL or one that is not UTF-8),
   refused with the reason; fmi2OK when they may pass. */
static fmi2Status refuse_strings(Shim *s, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[])
{
    size_t i;
    long bad;
    for (i = 0; i < nvr; i++) {
        if (value[i] == NULL) return refuse(s, "fmi2SetString: value[%zu] is NULL", i);
        if ((bad = utf8_error(value[i])) >= 0)
            return refuse(s, "fmi2SetString: value[%zu] (value reference %u) is not valid UTF-8 (byte %ld "
                          "is 0x%02x); nothing was set", i, (unsigned)vr[i], bad,
                          (unsigned)(unsigned char)value[i][bad]);
    }
    return fmi2OK;
}

/* fmi2GetReal, fmi2GetInteger, fmi2GetBoolean, fmi2GetString: from the mirror when it serves the
   call, else from the slave. */
SHIM_INLINE fmi2Status get_values(fmi2Component c, ValueType type, const fmi2ValueReference vr[], size_t nvr,
                                  void *value)
{
    SHIM_ENTER(c, GET_CALL[type]);
    SHIM_NEED_ARRAYS(GET_CALL[type], nvr, vr, value);
    if (mirror_read(s->mirror, type, vr, nvr, value)) return fmi2OK;
    switch (type) {
    case VALUE_REAL: return settle(s, g_api.GetReal(s->inner, vr, nvr, (fmi2Real *)value));
    case VALUE_INTEGER: return settle(s, g_api.GetInteger(s->inner, vr, nvr, (fmi2Integer *)value));
    case VALUE_BOOLEAN: return settle(s, g_api.GetBoolean(s->inner, vr, nvr, (fmi2Boolean *)value));
    default: return settle(s, g_api.GetString(s->inner, vr, nvr, (fmi2String *)value));
    }
}

/* fmi2SetReal, fmi2SetInteger, fmi2SetBoolean, fmi2SetString: into the mirror when it takes the
   call, else to the slave (a String only when the slave can take it). */
SHIM_INLINE fmi2Status set_values(fmi2Component c, ValueType type, const fmi2ValueReference vr[], size_t nvr,
                                  const void *value)
{
    fmi2Status refused;
    SHIM_ENTER(c, SET_CALL[type]);
    SHIM_NEED_ARRAYS(SET_CALL[type], nvr, vr, value);
    if (mirror_store(s->mirror, type, vr, nvr, value)) return fmi2OK;
    switch (type) {
    case VALUE_REAL: return settle(s, g_api.SetReal(s->inner, vr, nvr, (const fmi2Real *)value));
    case VALUE_INTEGER: return settle(s, g_api.SetInteger(s->inner, vr, nvr, (const fmi2Integer *)value));
    case VALUE_BOOLEAN: return settle(s, g_api.SetBoolean(s->inner, vr, nvr, (const fmi2Boolean *)value));
    default:
        refused = refuse_strings(s, vr, nvr, (const fmi2String *)value);
        return refused != fmi2OK ? refused : settle(s, g_api.SetString(s->inner, vr, nvr, (const fmi2String *)value));
    }
}

/* The eight exported functions fmi2GetReal ... fmi2SetString, as declared in fmi2Functions.h. */
#define SHIM_GET_SET(Type, type)                                                               \
    FMI2_Export fmi2Status fmi2Get##Type(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, \
                                         fmi2##Type value[])                                   \
    {                                                                                          \
        return get_values(c, type, vr, nvr, value);                                           \
    }                                                                                          \
    FMI2_Export fmi2Status fmi2Set##Type(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, \
                                         const fmi2##Type value[])                             \
    {                                                                                          \
        return set_values(c, type, vr, nvr, value);                                           \
    }
SHIM_GET_SET(Real, VALUE_REAL)
SHIM_GET_SET(Integer, VALUE_INTEGER)
SHIM_GET_SET(Boolean, VALUE_BOOLEAN)
SHIM_GET_SET(String, VALUE_STRING)
#undef SHIM_GET_SET

/* ---- FMU state ---- */

/* After a call that may have replaced *state: on failure keep the host's old pointer (and free a
   new object the inner binary made anyway); on success free the state that was replaced. */
static void replace_state(Shim *s, fmi2FMUstate old, fmi2FMUstate *state, fmi2Status st)
{
    fmi2FMUstate made = *state;
    if (st >= fmi2Error) {
        if (!s->dead && made != NULL && made != old) g_api.FreeFMUstate(s->inner, &made);
        *state = old;
    } else if (old != NULL && made != old) {
        g_api.FreeFMUstate(s->inner, &old);
    }
}

FMI2_Export fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    fmi2FMUstate old;
    fmi2Status st;
    SHIM_ENTER(c, "fmi2GetFMUstate");
    if (FMUstate == NULL) return refuse(s, "fmi2GetFMUstate: FMUstate is NULL");
    old = *FMUstate;
    st = settle(s, g_api.GetFMUstate(s->inner, FMUstate));
    replace_state(s, old, FMUstate, st);
    return st;
}

FMI2_Export fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    SHIM_ENTER(c, "fmi2SetFMUstate");
    if (FMUstate == NULL) return refuse(s, "fmi2SetFMUstate: FMUstate is NULL");
    return settle(s, g_api.SetFMUstate(s->inner, FMUstate));
}

FMI2_Export fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    fmi2Status st;
    SHIM_ENTER(c, "fmi2FreeFMUstate");
    if (FMUstate == NULL || *FMUstate == NULL) return fmi2OK;
    st = settle(s, g_api.FreeFMUstate(s->inner, FMUstate));
    if (st < fmi2Error) *FMUstate = NULL;
    return st;
}

FMI2_Export fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size)
{
    SHIM_ENTER(c, "fmi2SerializedFMUstateSize");
    if (FMUstate == NULL || size == NULL)
        return refuse(s, "fmi2SerializedFMUstateSize: FMUstate and size must not be NULL");
    return settle(s, g_api.SerializedFMUstateSize(s->inner, FMUstate, size));
}

FMI2_Export fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[],
                                             size_t size)
{
    size_t need = 0;
    fmi2Status st;
    SHIM_ENTER(c, "fmi2SerializeFMUstate");
    if (FMUstate == NULL) return refuse(s, "fmi2SerializeFMUstate: FMUstate is NULL");
    st = settle(s, g_api.SerializedFMUstateSize(s->inner, FMUstate, &need));
    if (st >= fmi2Error) return st;
    if (size < need)
        return refuse(s, "fmi2SerializeFMUstate: the buffer holds %zu bytes, the state needs %zu "
                      "(call fmi2SerializedFMUstateSize)", size, need);
    if (need > 0 && serializedState == NULL) return refuse(s, "fmi2SerializeFMUstate: the buffer is NULL");
    return settle(s, g_api.SerializeFMUstate(s->inner, FMUstate, serializedState, need));
}

/* CRC-32 (IEEE 802.3, reflected, as zlib.crc32) */
static unsigned long crc32_of(const unsigned char *p, size_t n)
{
    unsigned long crc = 0xFFFFFFFFul;
    size_t i;
    int k;
    for (i = 0; i < n; i++) {
        crc ^= p[i];
        for (k = 0; k < 8; k++) crc = (crc >> 1) ^ (0xEDB88320ul & (0ul - (crc & 1ul)));
    }
    return crc ^ 0xFFFFFFFFul;
}

static unsigned long le32(const unsigned char *p)
{
    return (unsigned long)p[0] | (unsigned long)p[1] << 8 | (unsigned long)p[2] << 16 | (unsigned long)p[3] << 24;
}

/* Why these bytes are not a state of the slave base (fmu_src/base/state.py: magic, version,
   length, CRC-32 of the payload), or NULL. Checked before pythonfmu sees them, so that garbage
   or a flipped bit is refused with a reason instead of becoming a state object. */
static const char *state_envelope_problem(const unsigned char *b, size_t n)
{
    static const unsigned char magic[8] = {'G', 'A', 'C', 'P', 'P', 'S', 'T', 0};
    if (n < 20) return "it is shorter than the 20-byte header of a state";
    if (memcmp(b, magic, 8) != 0) return "it is not an FMU state of this project (wrong magic bytes)";
    if (le32(b + 8) != 2ul) return "its format version is not 2, the one this FMU reads";
    if (le32(b + 12) != (unsigned long)(n - 20)) return "its length does not match its header";
    if (crc32_of(b + 20, n - 20) != le32(b + 16)) return "its checksum does not match its data (corrupted)";
    return NULL;
}

FMI2_Export fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                               fmi2FMUstate *FMUstate)
{
    fmi2FMUstate old;
    fmi2Status st;
    const char *problem;
    SHIM_ENTER(c, "fmi2DeSerializeFMUstate");
    if (FMUstate == NULL || (size > 0 && serializedState == NULL))
        return refuse(s, "fmi2DeSerializeFMUstate: FMUstate and serializedState must not be NULL");
    if (s->mirror != NULL && (problem = state_envelope_problem((const unsigned char *)serializedState, size)) != NULL)
        return refuse(s, "fmi2DeSerializeFMUstate refused: %s", problem);
    old = *FMUstate;
    st = settle(s, g_api.DeSerializeFMUstate(s->inner, serializedState, size, FMUstate));
    replace_state(s, old, FMUstate, st);
    return st;
}

FMI2_Export fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                                    size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                                    size_t nKnown, const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    SHIM_ENTER(c, "fmi2GetDirectionalDerivative");
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    return refuse(s, "fmi2GetDirectionalDerivative: not provided by this FMU "
                  "(providesDirectionalDerivative is false)");
}

/* ------------------------------------------------------------------------------------------ */
/* FMI 2.0 co-simulation functions                                                             */
/* ------------------------------------------------------------------------------------------ */

FMI2_Export fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                                   const fmi2Integer order[], const fmi2Real value[])
{
    SHIM_ENTER(c, "fmi2SetRealInputDerivatives");
    (void)vr; (void)nvr; (void)order; (void)value;
    return refuse(s, "fmi2SetRealInputDerivatives: not provided by this FMU (canInterpolateInputs is false)");
}

FMI2_Export fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                                    const fmi2Integer order[], fmi2Real value[])
{
    SHIM_ENTER(c, "fmi2GetRealOutputDerivatives");
    (void)vr; (void)nvr; (void)order; (void)value;
    return refuse(s, "fmi2GetRealOutputDerivatives: not provided by this FMU (maxOutputDerivativeOrder is 0)");
}

FMI2_Export fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                                  fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    fmi2Status status, inner;
    SHIM_ENTER(c, "fmi2DoStep");
    if (!fast_do_step(s, currentCommunicationPoint, communicationStepSize, &inner))
        inner = g_api.DoStep(s->inner, currentCommunicationPoint, communicationStepSize,
                             noSetFMUStatePriorToCurrentPoint);
    status = settle(s, inner);
    /* as pythonfmu does: the step's end when done; its start, and "terminate", when discarded.
       Decided on the settled status: the slave base refuses a call by returning False, which
       pythonfmu reports as fmi2Discard, but the shim settles a refusal as fmi2Error, and a
       refused step changes neither the time nor the terminate flag. */
    if (status == fmi2OK || status == fmi2Warning) {
        s->last_successful_time = currentCommunicationPoint + communicationStepSize;
    } else if (status == fmi2Discard) {
        s->last_successful_time = currentCommunicationPoint;
        s->wants_to_terminate = 1;
    }
    return status;
}

/* fmi2CancelStep is legal only while an asynchronous doStep is pending; this FMU never returns
   fmi2Pending (canRunAsynchronuously is false), so every call is refused like any illegal call. */
FMI2_Export fmi2Status fmi2CancelStep(fmi2Component c)
{
    SHIM_ENTER(c, "fmi2CancelStep");
    return refuse(s, "fmi2CancelStep refused: no fmi2DoStep is pending (this FMU never returns fmi2Pending)");
}

/* A status inquiry this FMU cannot answer (fmi2DoStepStatus and fmi2PendingStatus exist only for
   an asynchronous doStep; no Integer status is defined): fmi2Discard, "not available", with the
   reason logged. An inquiry changes nothing, so it does not start the error state. */
static fmi2Status no_status(Shim *s, const char *call, int kind)
{
    instance_log(s, fmi2Discard, "%s: status kind %d is not available from this FMU", call, kind);
    return fmi2Discard;
}

/* The five status inquiries, the index of INQUIRY_CALL. */
typedef enum { INQUIRY_STATUS, INQUIRY_REAL, INQUIRY_INTEGER, INQUIRY_BOOLEAN, INQUIRY_STRING } Inquiry;

static const char *const INQUIRY_CALL[] = {"fmi2GetStatus", "fmi2GetRealStatus", "fmi2GetIntegerStatus",
                                           "fmi2GetBooleanStatus", "fmi2GetStringStatus"};

/* fmi2LastSuccessfulTime and fmi2Terminated from the shim (it keeps them for both doStep paths), the
   other Real and Boolean kinds from pythonfmu, no fmi2Status, Integer or String kind (no_status).
   fmi2GetStatus never writes *value, so a NULL value is no error there. */
static fmi2Status inquire(fmi2Component c, Inquiry what, fmi2StatusKind kind, void *value)
{
    SHIM_ENTER(c, INQUIRY_CALL[what]);
    if (what != INQUIRY_STATUS && value == NULL) return refuse(s, "%s: value is NULL", INQUIRY_CALL[what]);
    if (what == INQUIRY_REAL && kind == fmi2LastSuccessfulTime) {
        *(fmi2Real *)value = s->last_successful_time;
        return fmi2OK;
    }
    if (what == INQUIRY_BOOLEAN && kind == fmi2Terminated) {
        *(fmi2Boolean *)value = s->wants_to_terminate ? fmi2True : fmi2False;
        return fmi2OK;
    }
    if (what == INQUIRY_REAL) return settle(s, g_api.GetRealStatus(s->inner, kind, (fmi2Real *)value));
    if (what == INQUIRY_BOOLEAN) return settle(s, g_api.GetBooleanStatus(s->inner, kind, (fmi2Boolean *)value));
    return no_status(s, INQUIRY_CALL[what], (int)kind);
}

/* fmi2GetStatus, fmi2GetRealStatus, ..., fmi2GetStringStatus, as declared in fmi2Functions.h */
#define SHIM_INQUIRY(Name, Type, what)                                                         \
    FMI2_Export fmi2Status fmi2Get##Name##Status(fmi2Component c, const fmi2StatusKind kind, Type *value) \
    {                                                                                          \
        return inquire(c, what, kind, value);                                                 \
    }
SHIM_INQUIRY(, fmi2Status, INQUIRY_STATUS)
SHIM_INQUIRY(Real, fmi2Real, INQUIRY_REAL)
SHIM_INQUIRY(Integer, fmi2Integer, INQUIRY_INTEGER)
SHIM_INQUIRY(Boolean, fmi2Boolean, INQUIRY_BOOLEAN)
SHIM_INQUIRY(String, fmi2String, INQUIRY_STRING)
#undef SHIM_INQUIRY

/* ------------------------------------------------------------------------------------------ */
/* FMI 2.0 model-exchange functions: stubs (this FMU is co-simulation only)                    */
/* ------------------------------------------------------------------------------------------ */

static fmi2Status me_only(fmi2Component c, const char *call)
{
    Shim *s = (Shim *)c;
    if (s == NULL) return fmi2Error;
    return refuse(s, "%s: this FMU supports co-simulation only", call);
}

FMI2_Export fmi2Status fmi2EnterEventMode(fmi2Component c) { return me_only(c, "fmi2EnterEventMode"); }

FMI2_Export fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *eventInfo)
{
    (void)eventInfo;
    return me_only(c, "fmi2NewDiscreteStates");
}

FMI2_Export fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c)
{
    return me_only(c, "fmi2EnterContinuousTimeMode");
}

FMI2_Export fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                                   fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation)
{
    (void)noSetFMUStatePriorToCurrentPoint;
    (void)enterEventMode;
    (void)terminateSimulation;
    return me_only(c, "fmi2CompletedIntegratorStep");
}

FMI2_Export fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time)
{
    (void)time;
    return me_only(c, "fmi2SetTime");
}

FMI2_Export fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx)
{
    (void)x;
    (void)nx;
    return me_only(c, "fmi2SetContinuousStates");
}

FMI2_Export fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx)
{
    (void)derivatives;
    (void)nx;
    return me_only(c, "fmi2GetDerivatives");
}

FMI2_Export fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni)
{
    (void)eventIndicators;
    (void)ni;
    return me_only(c, "fmi2GetEventIndicators");
}

FMI2_Export fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx)
{
    (void)x;
    (void)nx;
    return me_only(c, "fmi2GetContinuousStates");
}

FMI2_Export fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx)
{
    (void)x_nominal;
    (void)nx;
    return me_only(c, "fmi2GetNominalsOfContinuousStates");
}
