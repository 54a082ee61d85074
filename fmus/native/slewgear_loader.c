/*
 * slewgear FMU loader: makes a pythonfmu FMU load in any native FMI 2.0 host.
 *
 * pythonfmu's binary (shipped beside this one as PYTHONFMU_BINARY) leaves the Python C API
 * undefined and expects the process to export it. A Python host does; a C/C++ host that loads
 * the FMU with dlopen(RTLD_NOW | RTLD_LOCAL) (FMIL, fmi4c, Dymola, OMSimulator, ...) does not.
 * This library is the FMU's binaries/<platform>/<modelIdentifier>.so. On the first
 * fmi2Instantiate it
 *
 *   1. checks whether the process already has the Python C API
 *      (dlsym(RTLD_DEFAULT, "Py_IsInitialized")); if not, it dlopens a shared libpython with
 *      RTLD_GLOBAL, so that pythonfmu's binary and Python's own extension modules (numpy,
 *      _ctypes, ...) resolve against it. Candidates, in order: the file named by the
 *      environment variable SLEWGEAR_LIBPYTHON (then the only candidate), the libpython of the
 *      interpreter that built the FMU (SLEWGEAR_BUILD_LIBPYTHON), then libpython3.X.so.1.0 by
 *      name for the build's X first and then other 3.X;
 *   2. starts that interpreter if nobody has (see ensure_interpreter: it is never finalised);
 *   3. loads pythonfmu's binary from this library's own directory and forwards every fmi2
 *      function to it (in a native host with the host's callbacks wrapped: wrapped_logger).
 *
 * In a Python host steps 1 and 2 find the C API and a running interpreter and change nothing. If no libpython can be loaded,
 * fmi2Instantiate logs one fmi2Fatal message naming SLEWGEAR_LIBPYTHON and returns NULL.
 * The Python that runs must be able to import numpy and scipy (PYTHONPATH).
 *
 * The FMI 2.0 function signatures are declared here (plain C types, as the standard's headers
 * define them) so that the file compiles with nothing but a C compiler and libdl.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <pthread.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>
#include <wchar.h>

#ifndef PYTHONFMU_BINARY
#define PYTHONFMU_BINARY "pythonfmu-export.so"
#endif
#ifndef SLEWGEAR_BUILD_LIBPYTHON
#define SLEWGEAR_BUILD_LIBPYTHON ""
#endif
#ifndef SLEWGEAR_PY_MINOR
#define SLEWGEAR_PY_MINOR 11
#endif

#define EXPORT __attribute__((visibility("default")))

/* ---- FMI 2.0 types (ABI of fmi2TypesPlatform.h / fmi2FunctionTypes.h) ------------------ */
typedef void *fmi2Component;
typedef void *fmi2ComponentEnvironment;
typedef void *fmi2FMUstate;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Integer;
typedef int fmi2Boolean;
typedef char fmi2Char;
typedef const fmi2Char *fmi2String;
typedef char fmi2Byte;
typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;
typedef int fmi2StatusKind;
typedef void (*fmi2CallbackLogger)(fmi2ComponentEnvironment, fmi2String, fmi2Status,
                                   fmi2String, fmi2String, ...);
typedef struct {
    fmi2CallbackLogger logger;
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(fmi2ComponentEnvironment, fmi2Status);
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

/* ---- the forwarded functions: X(name, return type, parameter list, argument list) ------- */
#define FMI2_FORWARDED(X)                                                                      \
    X(fmi2SetDebugLogging, fmi2Status, (fmi2Component c, fmi2Boolean on, size_t n,            \
                                        const fmi2String cats[]), (c, on, n, cats))            \
    X(fmi2SetupExperiment, fmi2Status, (fmi2Component c, fmi2Boolean tolDefined,              \
                                        fmi2Real tol, fmi2Real start, fmi2Boolean stopDefined, \
                                        fmi2Real stop),                                        \
      (c, tolDefined, tol, start, stopDefined, stop))                                          \
    X(fmi2EnterInitializationMode, fmi2Status, (fmi2Component c), (c))                        \
    X(fmi2ExitInitializationMode, fmi2Status, (fmi2Component c), (c))                         \
    X(fmi2Terminate, fmi2Status, (fmi2Component c), (c))                                      \
    X(fmi2Reset, fmi2Status, (fmi2Component c), (c))                                          \
    X(fmi2GetReal, fmi2Status, (fmi2Component c, const fmi2ValueReference vr[], size_t n,     \
                                fmi2Real v[]), (c, vr, n, v))                                  \
    X(fmi2GetInteger, fmi2Status, (fmi2Component c, const fmi2ValueReference vr[], size_t n,  \
                                   fmi2Integer v[]), (c, vr, n, v))                            \
    X(fmi2GetBoolean, fmi2Status, (fmi2Component c, const fmi2ValueReference vr[], size_t n,  \
                                   fmi2Boolean v[]), (c, vr, n, v))                            \
    X(fmi2GetString, fmi2Status, (fmi2Component c, const fmi2ValueReference vr[], size_t n,   \
                                  fmi2String v[]), (c, vr, n, v))                              \
    X(fmi2SetReal, fmi2Status, (fmi2Component c, const fmi2ValueReference vr[], size_t n,     \
                                const fmi2Real v[]), (c, vr, n, v))                            \
    X(fmi2SetInteger, fmi2Status, (fmi2Component c, const fmi2ValueReference vr[], size_t n,  \
                                   const fmi2Integer v[]), (c, vr, n, v))                      \
    X(fmi2SetBoolean, fmi2Status, (fmi2Component c, const fmi2ValueReference vr[], size_t n,  \
                                   const fmi2Boolean v[]), (c, vr, n, v))                      \
    X(fmi2SetString, fmi2Status, (fmi2Component c, const fmi2ValueReference vr[], size_t n,   \
                                  const fmi2String v[]), (c, vr, n, v))                        \
    X(fmi2GetFMUstate, fmi2Status, (fmi2Component c, fmi2FMUstate *s), (c, s))                \
    X(fmi2SetFMUstate, fmi2Status, (fmi2Component c, fmi2FMUstate s), (c, s))                 \
    X(fmi2FreeFMUstate, fmi2Status, (fmi2Component c, fmi2FMUstate *s), (c, s))               \
    X(fmi2SerializedFMUstateSize, fmi2Status, (fmi2Component c, fmi2FMUstate s, size_t *n),   \
      (c, s, n))                                                                               \
    X(fmi2SerializeFMUstate, fmi2Status, (fmi2Component c, fmi2FMUstate s, fmi2Byte b[],      \
                                          size_t n), (c, s, b, n))                             \
    X(fmi2DeSerializeFMUstate, fmi2Status, (fmi2Component c, const fmi2Byte b[], size_t n,    \
                                            fmi2FMUstate *s), (c, b, n, s))                    \
    X(fmi2GetDirectionalDerivative, fmi2Status,                                                \
      (fmi2Component c, const fmi2ValueReference u[], size_t nu, const fmi2ValueReference z[], \
       size_t nz, const fmi2Real dz[], fmi2Real dv[]), (c, u, nu, z, nz, dz, dv))              \
    X(fmi2SetRealInputDerivatives, fmi2Status,                                                 \
      (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer order[],    \
       const fmi2Real v[]), (c, vr, n, order, v))                                              \
    X(fmi2GetRealOutputDerivatives, fmi2Status,                                                \
      (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer order[],    \
       fmi2Real v[]), (c, vr, n, order, v))                                                    \
    X(fmi2DoStep, fmi2Status, (fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean discard), \
      (c, t, h, discard))                                                                      \
    X(fmi2CancelStep, fmi2Status, (fmi2Component c), (c))                                     \
    X(fmi2GetStatus, fmi2Status, (fmi2Component c, const fmi2StatusKind k, fmi2Status *v),    \
      (c, k, v))                                                                               \
    X(fmi2GetRealStatus, fmi2Status, (fmi2Component c, const fmi2StatusKind k, fmi2Real *v), \
      (c, k, v))                                                                               \
    X(fmi2GetIntegerStatus, fmi2Status, (fmi2Component c, const fmi2StatusKind k,             \
                                         fmi2Integer *v), (c, k, v))                           \
    X(fmi2GetBooleanStatus, fmi2Status, (fmi2Component c, const fmi2StatusKind k,             \
                                         fmi2Boolean *v), (c, k, v))                           \
    X(fmi2GetStringStatus, fmi2Status, (fmi2Component c, const fmi2StatusKind k,              \
                                        fmi2String *v), (c, k, v))

typedef fmi2Component (*InstantiateFn)(fmi2String, fmi2Type, fmi2String, fmi2String,
                                       const fmi2CallbackFunctions *, fmi2Boolean, fmi2Boolean);
typedef void (*FreeInstanceFn)(fmi2Component);

static struct {
    void *handle;
    InstantiateFn fmi2Instantiate;
    FreeInstanceFn fmi2FreeInstance;
#define SLOT(name, ret, params, args) ret(*name) params;
    FMI2_FORWARDED(SLOT)
#undef SLOT
} inner;

static pthread_mutex_t load_lock = PTHREAD_MUTEX_INITIALIZER;
/* 1: a Python host (its own interpreter); 0: a native host, Python brought in by a slewgear
 * loader (this one, or that of another FMU in the process: the marker variable holds the pid
 * of the process whose loader did it, so a child process does not inherit the answer). */
static int python_host = -1;
#define MARKER "SLEWGEAR_LOADER_PYTHON_PID"
static char load_error[4096];

static void set_error(const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(load_error, sizeof load_error, fmt, ap);
    va_end(ap);
}

/* The Python C API: already in the process, or from a libpython loaded RTLD_GLOBAL. */
static int ensure_python(void) {
    char tried[2048] = "";
    char name[64];
    const char *explicit_path = getenv("SLEWGEAR_LIBPYTHON");
    char pid[32];
    snprintf(pid, sizeof pid, "%ld", (long)getpid());
    if (dlsym(RTLD_DEFAULT, "Py_IsInitialized") != NULL) {
        const char *marker = getenv(MARKER);
        python_host = !(marker != NULL && strcmp(marker, pid) == 0);
        return 1;
    }
    python_host = 0;
    setenv(MARKER, pid, 1);
    if (explicit_path != NULL && explicit_path[0] != '\0') {
        const char *why = "it has no Python C API";
        if (dlopen(explicit_path, RTLD_NOW | RTLD_GLOBAL) == NULL)
            why = dlerror();
        else if (dlsym(RTLD_DEFAULT, "Py_IsInitialized") != NULL)
            return 1;
        set_error("cannot load the libpython named by SLEWGEAR_LIBPYTHON=%s (%s); set "
                  "SLEWGEAR_LIBPYTHON to the path of a shared libpython3 (libpython3.X.so.1.0) "
                  "whose Python can import numpy and scipy",
                  explicit_path, why ? why : "unknown error");
        return 0;
    }
    if (SLEWGEAR_BUILD_LIBPYTHON[0] != '\0') {
        if (dlopen(SLEWGEAR_BUILD_LIBPYTHON, RTLD_NOW | RTLD_GLOBAL) != NULL)
            return 1;
        snprintf(tried, sizeof tried, "%s", SLEWGEAR_BUILD_LIBPYTHON);
    }
    for (int k = -1; k <= 20; ++k) { /* the build's minor version first, then 3.8 ... 3.20 */
        int minor = k < 0 ? SLEWGEAR_PY_MINOR : 8 + k;
        if (k >= 0 && minor == SLEWGEAR_PY_MINOR)
            continue;
        snprintf(name, sizeof name, "libpython3.%d.so.1.0", minor);
        if (dlopen(name, RTLD_NOW | RTLD_GLOBAL) != NULL)
            return 1;
    }
    set_error("no shared libpython found (tried SLEWGEAR_LIBPYTHON: unset; the build's "
              "%s; libpython3.8 to 3.20.so.1.0 on the library path); set the environment "
              "variable SLEWGEAR_LIBPYTHON to the path of a shared libpython3 "
              "(libpython3.X.so.1.0) whose Python can import numpy and scipy",
              tried[0] ? tried : "(none recorded)");
    return 0;
}

/* An interpreter that lives until the process ends. pythonfmu 0.7 finalises an interpreter it
 * started itself when its library is unloaded or the process exits, and that finalisation can
 * corrupt the heap (seen: a segmentation fault in Py_FinalizeEx in about 1 run in 40 of a
 * native host); an interpreter that has imported numpy cannot be started again either. So the
 * loader starts it (as pythonfmu would: no signal handlers, pythonfmu's program name, so the
 * library's own prefix is used) and releases the GIL; pythonfmu then finds it running and
 * never finalises it. A Python host's interpreter is left alone. */
static int ensure_interpreter(void) {
    int (*is_initialized)(void) = (int (*)(void))dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    void (*set_program_name)(const wchar_t *) =
        (void (*)(const wchar_t *))dlsym(RTLD_DEFAULT, "Py_SetProgramName");
    void (*initialize)(int) = (void (*)(int))dlsym(RTLD_DEFAULT, "Py_InitializeEx");
    void *(*save_thread)(void) = (void *(*)(void))dlsym(RTLD_DEFAULT, "PyEval_SaveThread");
    if (is_initialized == NULL || initialize == NULL || save_thread == NULL) {
        set_error("the loaded libpython lacks Py_IsInitialized, Py_InitializeEx or "
                  "PyEval_SaveThread; set SLEWGEAR_LIBPYTHON to a CPython 3 libpython");
        return 0;
    }
    if (is_initialized())
        return 1;
    if (set_program_name != NULL)
        set_program_name(L"./PythonFMU");
    initialize(0);
    if (!is_initialized()) {
        set_error("the embedded Python failed to start (check PYTHONHOME and PYTHONPATH)");
        return 0;
    }
    (void)save_thread(); /* this thread state is kept, never restored: the GIL is free */
    return 1;
}

/* pythonfmu's binary, from the directory this library was loaded from. */
static int load_inner(void) {
    Dl_info self;
    char path[4096];
    const char *slash;
    if (dladdr((void *)&load_inner, &self) == 0 || self.dli_fname == NULL) {
        set_error("cannot find the FMU's binary directory (dladdr failed)");
        return 0;
    }
    slash = strrchr(self.dli_fname, '/');
    if (slash == NULL)
        snprintf(path, sizeof path, "./%s", PYTHONFMU_BINARY);
    else
        snprintf(path, sizeof path, "%.*s/%s", (int)(slash - self.dli_fname), self.dli_fname,
                 PYTHONFMU_BINARY);
    inner.handle = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (inner.handle == NULL) {
        set_error("cannot load pythonfmu's binary %s: %s", path, dlerror());
        return 0;
    }
#define RESOLVE(name)                                                                          \
    do {                                                                                       \
        *(void **)(&inner.name) = dlsym(inner.handle, #name);                                  \
        if (inner.name == NULL) {                                                              \
            set_error("%s does not export %s", path, #name);                                   \
            return 0;                                                                          \
        }                                                                                      \
    } while (0);
    RESOLVE(fmi2Instantiate)
    RESOLVE(fmi2FreeInstance)
#define RESOLVE_SLOT(name, ret, params, args) RESOLVE(name)
    FMI2_FORWARDED(RESOLVE_SLOT)
#undef RESOLVE_SLOT
#undef RESOLVE
    return 1;
}

static int ensure_loaded(void) {
    int ok;
    pthread_mutex_lock(&load_lock);
    ok = inner.fmi2Instantiate != NULL ||
         (ensure_python() && ensure_interpreter() && load_inner());
    pthread_mutex_unlock(&load_lock);
    return ok;
}

/* ---- the host's callbacks, wrapped (native hosts only) ------------------------------------
 * pythonfmu 0.7 logs some messages (a failed import of the slave module, for one) with a NULL
 * category, and hosts that build a string from it crash (OMSimulator: std::logic_error, abort).
 * It also passes every message as the format string, without arguments, so a '%' in a Python
 * traceback would be read as a conversion by a C host's printf. In a process where the loader
 * brought Python in, each instance gets callbacks of its own that pass the message as "%s" with
 * the text as its argument, and substitute the status's log category and the instance name
 * where pythonfmu passes NULL. A Python host's callbacks (fmpy's take the message as plain
 * text) are passed through unchanged. */
typedef struct Wrapped {
    fmi2CallbackFunctions mine;
    fmi2CallbackFunctions host;
    char name[256];
    fmi2Component component;
    struct Wrapped *next;
} Wrapped;

static Wrapped *wrapped_list;

static const char *status_category(fmi2Status status) {
    switch (status) {
    case fmi2Warning: return "logStatusWarning";
    case fmi2Discard: return "logStatusDiscard";
    case fmi2Error: return "logStatusError";
    case fmi2Fatal: return "logStatusFatal";
    default: return "logAll";
    }
}

static void wrapped_logger(fmi2ComponentEnvironment env, fmi2String instanceName,
                           fmi2Status status, fmi2String category, fmi2String message, ...) {
    Wrapped *w = (Wrapped *)env;
    w->host.logger(w->host.componentEnvironment, instanceName ? instanceName : w->name, status,
                   category ? category : status_category(status), "%s",
                   message ? message : "");
}

static void wrapped_step_finished(fmi2ComponentEnvironment env, fmi2Status status) {
    Wrapped *w = (Wrapped *)env;
    if (w->host.stepFinished != NULL)
        w->host.stepFinished(w->host.componentEnvironment, status);
}

/* ---- exported FMI 2.0 functions ---------------------------------------------------------- */
EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }

EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

EXPORT fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type type, fmi2String guid,
                                     fmi2String resources,
                                     const fmi2CallbackFunctions *functions,
                                     fmi2Boolean visible, fmi2Boolean loggingOn) {
    if (!ensure_loaded()) {
        if (functions != NULL && functions->logger != NULL)
            functions->logger(functions->componentEnvironment, instanceName, fmi2Fatal,
                              "logStatusFatal", "%s", load_error);
        else
            fprintf(stderr, "%s: %s\n", instanceName ? instanceName : "slewgear FMU",
                    load_error);
        return NULL;
    }
    Wrapped *w = NULL;
    fmi2Component c;
    if (python_host == 0 && functions != NULL && functions->logger != NULL &&
        (w = calloc(1, sizeof *w)) != NULL) {
        w->host = *functions;
        w->mine = *functions;
        w->mine.logger = wrapped_logger;
        w->mine.stepFinished = functions->stepFinished ? wrapped_step_finished : NULL;
        w->mine.componentEnvironment = w;
        snprintf(w->name, sizeof w->name, "%s", instanceName ? instanceName : "");
    }
    c = inner.fmi2Instantiate(instanceName, type, guid, resources, w ? &w->mine : functions,
                              visible, loggingOn);
    if (w != NULL) {
        if (c == NULL) {
            free(w);
        } else {
            w->component = c;
            pthread_mutex_lock(&load_lock);
            w->next = wrapped_list;
            wrapped_list = w;
            pthread_mutex_unlock(&load_lock);
        }
    }
    return c;
}

EXPORT void fmi2FreeInstance(fmi2Component c) {
    Wrapped **p, *w = NULL;
    if (c == NULL || inner.fmi2FreeInstance == NULL)
        return;
    inner.fmi2FreeInstance(c); /* may still log through the wrapper: free that afterwards */
    pthread_mutex_lock(&load_lock);
    for (p = &wrapped_list; *p != NULL; p = &(*p)->next) {
        if ((*p)->component == c) {
            w = *p;
            *p = w->next;
            break;
        }
    }
    pthread_mutex_unlock(&load_lock);
    free(w);
}

/* Every other function needs an instance, so pythonfmu's binary is loaded when it is called;
 * without one (a host calling with NULL) the answer is fmi2Error. */
#define FORWARD(name, ret, params, args)                                                       \
    EXPORT ret name params {                                                                   \
        if (c == NULL || inner.name == NULL)                                                   \
            return fmi2Error;                                                                  \
        return inner.name args;                                                                \
    }
FMI2_FORWARDED(FORWARD)
#undef FORWARD
