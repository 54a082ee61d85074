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
 * In a Python host steps 1 and 2 find the C API and a running interpreter and change nothing.
 * If no libpython can be loaded, fmi2Instantiate logs one fmi2Fatal message naming
 * SLEWGEAR_LIBPYTHON and returns NULL. The Python that runs must be able to import numpy and
 * scipy (PYTHONPATH).
 *
 * Every host loads this library, so it also enforces what pythonfmu 0.7 does not (each refusal
 * is fmi2Error with one message through the host's logger, category logStatusError):
 *
 *   - fmi2Instantiate checks fmuType, and the GUID against the FMU's own (resources/
 *     slewgear_guid.txt, else modelDescription.xml, found from the resource location), and
 *     returns NULL on a mismatch;
 *   - every call is checked against the FMI 2.0 co-simulation state machine (section 4.2.4),
 *     per instance; after fmi2Fatal every call but fmi2FreeInstance is refused, and that
 *     one only forgets the instance (pythonfmu's crashed the process after fatal);
 *   - fmi2Get/Set<Type> check their arrays and each value reference against the table of
 *     variables generated at build time (slewgear_variables.h: type, causality, variability):
 *     unknown or wrongly typed references, outputs, and fixed parameters after
 *     initialisation are refused before pythonfmu sees them.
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

/* ---- the forwarded functions: X(name, return type, parameter list, argument list) -------
 * FMI2_GENERIC: forwarded after the state check of CALLABLE_IN_<name>; FMI2_CHECKED: written
 * out below (value references, FMU states). */
#define FMI2_GENERIC(X)                                                                        \
    X(fmi2SetDebugLogging, fmi2Status, (fmi2Component c, fmi2Boolean on, size_t n,             \
                                        const fmi2String cats[]), (c, on, n, cats))            \
    X(fmi2SetupExperiment, fmi2Status, (fmi2Component c, fmi2Boolean tolDefined,               \
                                        fmi2Real tol, fmi2Real start, fmi2Boolean stopDefined, \
                                        fmi2Real stop),                                        \
      (c, tolDefined, tol, start, stopDefined, stop))                                          \
    X(fmi2EnterInitializationMode, fmi2Status, (fmi2Component c), (c))                         \
    X(fmi2ExitInitializationMode, fmi2Status, (fmi2Component c), (c))                          \
    X(fmi2Terminate, fmi2Status, (fmi2Component c), (c))                                       \
    X(fmi2Reset, fmi2Status, (fmi2Component c), (c))                                           \
    X(fmi2SerializedFMUstateSize, fmi2Status, (fmi2Component c, fmi2FMUstate s, size_t *n),    \
      (c, s, n))                                                                               \
    X(fmi2SerializeFMUstate, fmi2Status, (fmi2Component c, fmi2FMUstate s, fmi2Byte b[],       \
                                          size_t n), (c, s, b, n))                             \
    X(fmi2GetDirectionalDerivative, fmi2Status,                                                \
      (fmi2Component c, const fmi2ValueReference u[], size_t nu, const fmi2ValueReference z[], \
       size_t nz, const fmi2Real dz[], fmi2Real dv[]), (c, u, nu, z, nz, dz, dv))              \
    X(fmi2SetRealInputDerivatives, fmi2Status,                                                 \
      (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer order[],    \
       const fmi2Real v[]), (c, vr, n, order, v))                                              \
    X(fmi2GetRealOutputDerivatives, fmi2Status,                                                \
      (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer order[],    \
       fmi2Real v[]), (c, vr, n, order, v))                                                    \
    X(fmi2DoStep, fmi2Status, (fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean discard),  \
      (c, t, h, discard))                                                                      \
    X(fmi2CancelStep, fmi2Status, (fmi2Component c), (c))                                      \
    X(fmi2GetStatus, fmi2Status, (fmi2Component c, const fmi2StatusKind k, fmi2Status *v),     \
      (c, k, v))                                                                               \
    X(fmi2GetRealStatus, fmi2Status, (fmi2Component c, const fmi2StatusKind k, fmi2Real *v),   \
      (c, k, v))                                                                               \
    X(fmi2GetIntegerStatus, fmi2Status, (fmi2Component c, const fmi2StatusKind k,              \
                                         fmi2Integer *v), (c, k, v))                           \
    X(fmi2GetBooleanStatus, fmi2Status, (fmi2Component c, const fmi2StatusKind k,              \
                                         fmi2Boolean *v), (c, k, v))                           \
    X(fmi2GetStringStatus, fmi2Status, (fmi2Component c, const fmi2StatusKind k,               \
                                        fmi2String *v), (c, k, v))

#define FMI2_CHECKED(X)                                                                        \
    X(fmi2GetReal, fmi2Status, (fmi2Component c, const fmi2ValueReference vr[], size_t n,      \
                                fmi2Real v[]), (c, vr, n, v))                                  \
    X(fmi2GetInteger, fmi2Status, (fmi2Component c, const fmi2ValueReference vr[], size_t n,   \
                                   fmi2Integer v[]), (c, vr, n, v))                            \
    X(fmi2GetBoolean, fmi2Status, (fmi2Component c, const fmi2ValueReference vr[], size_t n,   \
                                   fmi2Boolean v[]), (c, vr, n, v))                            \
    X(fmi2GetString, fmi2Status, (fmi2Component c, const fmi2ValueReference vr[], size_t n,    \
                                  fmi2String v[]), (c, vr, n, v))                              \
    X(fmi2SetReal, fmi2Status, (fmi2Component c, const fmi2ValueReference vr[], size_t n,      \
                                const fmi2Real v[]), (c, vr, n, v))                            \
    X(fmi2SetInteger, fmi2Status, (fmi2Component c, const fmi2ValueReference vr[], size_t n,   \
                                   const fmi2Integer v[]), (c, vr, n, v))                      \
    X(fmi2SetBoolean, fmi2Status, (fmi2Component c, const fmi2ValueReference vr[], size_t n,   \
                                   const fmi2Boolean v[]), (c, vr, n, v))                      \
    X(fmi2SetString, fmi2Status, (fmi2Component c, const fmi2ValueReference vr[], size_t n,    \
                                  const fmi2String v[]), (c, vr, n, v))                        \
    X(fmi2GetFMUstate, fmi2Status, (fmi2Component c, fmi2FMUstate *s), (c, s))                 \
    X(fmi2SetFMUstate, fmi2Status, (fmi2Component c, fmi2FMUstate s), (c, s))                  \
    X(fmi2FreeFMUstate, fmi2Status, (fmi2Component c, fmi2FMUstate *s), (c, s))                \
    X(fmi2DeSerializeFMUstate, fmi2Status, (fmi2Component c, const fmi2Byte b[], size_t n,     \
                                            fmi2FMUstate *s), (c, b, n, s))

#define FMI2_FORWARDED(X) FMI2_GENERIC(X) FMI2_CHECKED(X)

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

/* ---- the model's variables --------------------------------------------------------------
 * orchestrator/fmu/native.py generates slewgear_variables.h from the model description at
 * build time (compiled with -DSLEWGEAR_VARIABLES): one entry per variable, sorted by value
 * reference; type R(eal) I(nteger) B(oolean) S(tring) E(numeration); causality p(arameter)
 * c(alculatedParameter) i(nput) o(utput) l(ocal) x (independent); variability k (constant)
 * f(ixed) t(unable) d(iscrete) c(ontinuous). Without it no value reference is checked. */
typedef struct {
    fmi2ValueReference vr;
    char type, causality, variability;
    const char *name;
} Variable;

#ifdef SLEWGEAR_VARIABLES
#include "slewgear_variables.h"
#else
#define SLEWGEAR_N_VARIABLES 0
static const Variable slewgear_variables[1] = {{0u, 0, 0, 0, ""}};
#endif

static const Variable *find_variable(fmi2ValueReference vr) {
    size_t lo = 0, hi = SLEWGEAR_N_VARIABLES;
    while (lo < hi) {
        size_t mid = lo + (hi - lo) / 2;
        if (slewgear_variables[mid].vr == vr)
            return &slewgear_variables[mid];
        if (slewgear_variables[mid].vr < vr)
            lo = mid + 1;
        else
            hi = mid;
    }
    return NULL;
}

static const char *type_name(char type) {
    switch (type) {
    case 'R': return "Real";
    case 'I': return "Integer";
    case 'B': return "Boolean";
    case 'S': return "String";
    case 'E': return "Enumeration";
    default: return "unknown";
    }
}

/* ---- instances: the host's callbacks and the FMI 2.0 co-simulation state -------------------
 * Every instance is registered here, keyed by pythonfmu's fmi2Component, with its state in
 * the co-simulation state machine (FMI 2.0, section 4.2.4); each call is checked against it
 * before it is forwarded, and refused with fmi2Error and one message through the host's logger
 * when it is not allowed. After fmi2Error the instance is in state error (fmi2Reset,
 * fmi2FreeInstance, getters and FMU states only); after fmi2Fatal from pythonfmu nothing
 * reaches pythonfmu again (see fmi2FreeInstance). stepFailed (after fmi2Discard) counts as
 * stepComplete: the FMU itself keeps refusing steps with fmi2Discard.
 *
 * pythonfmu 0.7 logs some messages (a failed import of the slave module, for one) with a NULL
 * category, and hosts that build a string from it crash (OMSimulator: std::logic_error, abort).
 * It also passes every message as the format string, without arguments, so a '%' in a Python
 * traceback would be read as a conversion by a C host's printf. In a process where the loader
 * brought Python in, each instance gets callbacks of its own that pass the message as "%s" with
 * the text as its argument, and substitute the status's log category and the instance name
 * where pythonfmu passes NULL. A Python host's callbacks (fmpy's take the message as plain
 * text) are passed through unchanged. */
enum {
    S_INSTANTIATED = 1 << 0,
    S_INIT = 1 << 1,
    S_STEP = 1 << 2, /* stepComplete (and stepFailed) */
    S_TERMINATED = 1 << 3,
    S_ERROR = 1 << 4,
    S_FATAL = 1 << 5
};
#define S_ANY_BUT_FATAL (S_INSTANTIATED | S_INIT | S_STEP | S_TERMINATED | S_ERROR)

typedef struct SavedState {
    fmi2FMUstate s;
    int state; /* the instance's state when it was taken; 0: unknown (deserialised) */
    struct SavedState *next;
} SavedState;

typedef struct Instance {
    fmi2CallbackFunctions mine;
    fmi2CallbackFunctions host;
    int wrapped;
    char name[256];
    fmi2Component component;
    int state;
    SavedState *saved;
    struct Instance *next;
} Instance;

static Instance *instances;
static pthread_mutex_t instances_lock = PTHREAD_MUTEX_INITIALIZER;

static const char *state_name(int state) {
    switch (state) {
    case S_INSTANTIATED: return "instantiated";
    case S_INIT: return "initializationMode";
    case S_STEP: return "stepComplete";
    case S_TERMINATED: return "terminated";
    case S_ERROR: return "error";
    case S_FATAL: return "fatal";
    default: return "unknown";
    }
}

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
    Instance *w = (Instance *)env;
    w->host.logger(w->host.componentEnvironment, instanceName ? instanceName : w->name, status,
                   category ? category : status_category(status), "%s",
                   message ? message : "");
}

static void wrapped_step_finished(fmi2ComponentEnvironment env, fmi2Status status) {
    Instance *w = (Instance *)env;
    if (w->host.stepFinished != NULL)
        w->host.stepFinished(w->host.componentEnvironment, status);
}

/* One message of the loader's own, through the host's logger (stderr without one). A native
 * host gets it as "%s" and the text; a Python host (fmpy takes the message as plain text)
 * gets the text itself, any '%' doubled for C loggers behind a Python host. */
static void log_to(const fmi2CallbackFunctions *cb, const char *name, fmi2Status status,
                   const char *fmt, ...) {
    char text[2048], plain[4096];
    size_t j = 0;
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(text, sizeof text, fmt, ap);
    va_end(ap);
    if (cb == NULL || cb->logger == NULL) {
        fprintf(stderr, "[%s][%s] %s\n", name ? name : "slewgear FMU", status_category(status),
                text);
        return;
    }
    if (python_host == 0) {
        cb->logger(cb->componentEnvironment, name, status, status_category(status), "%s",
                   text);
        return;
    }
    for (size_t i = 0; text[i] != '\0' && j + 2 < sizeof plain; ++i) {
        plain[j++] = text[i];
        if (text[i] == '%')
            plain[j++] = '%';
    }
    plain[j] = '\0';
    cb->logger(cb->componentEnvironment, name, status, status_category(status), plain);
}

#define LOG_ERROR(inst, ...) log_to(&(inst)->host, (inst)->name, fmi2Error, __VA_ARGS__)

static Instance *find_instance(fmi2Component c) {
    Instance *w;
    pthread_mutex_lock(&instances_lock);
    for (w = instances; w != NULL && w->component != c; w = w->next)
        ;
    pthread_mutex_unlock(&instances_lock);
    return w;
}

/* The instance of c if `function` may be called in its state, else NULL (after logging why,
 * and moving it to state error unless it is fatal). */
static Instance *admit(fmi2Component c, const char *function, int allowed) {
    Instance *w = c != NULL ? find_instance(c) : NULL;
    if (w == NULL)
        return NULL;
    if (w->state & allowed)
        return w;
    if (w->state == S_FATAL) {
        LOG_ERROR(w, "%s refused: this instance returned fmi2Fatal before; FMI 2.0 allows "
                     "nothing but fmi2FreeInstance after that", function);
        return NULL;
    }
    LOG_ERROR(w, "%s is not allowed in state %s (FMI 2.0 co-simulation state machine, "
                 "section 4.2.4)", function, state_name(w->state));
    w->state = S_ERROR;
    return NULL;
}

/* The state after a forwarded call returned `status` (next: the state on success, 0 for no
 * change). */
static fmi2Status settle(Instance *w, fmi2Status status, int next) {
    if (status == fmi2Fatal)
        w->state = S_FATAL;
    else if (status == fmi2Error)
        w->state = S_ERROR;
    else if (next != 0 && status <= fmi2Warning)
        w->state = next;
    return status;
}

/* Which states each generic function may be called in, and the state it leads to. */
#define CALLABLE_IN_fmi2SetDebugLogging S_ANY_BUT_FATAL
#define CALLABLE_IN_fmi2SetupExperiment S_INSTANTIATED
#define CALLABLE_IN_fmi2EnterInitializationMode S_INSTANTIATED
#define CALLABLE_IN_fmi2ExitInitializationMode S_INIT
#define CALLABLE_IN_fmi2Terminate S_STEP
#define CALLABLE_IN_fmi2Reset S_ANY_BUT_FATAL
#define CALLABLE_IN_fmi2SerializedFMUstateSize S_ANY_BUT_FATAL
#define CALLABLE_IN_fmi2SerializeFMUstate S_ANY_BUT_FATAL
#define CALLABLE_IN_fmi2GetDirectionalDerivative (S_INIT | S_STEP | S_TERMINATED | S_ERROR)
#define CALLABLE_IN_fmi2SetRealInputDerivatives (S_INSTANTIATED | S_INIT | S_STEP)
#define CALLABLE_IN_fmi2GetRealOutputDerivatives (S_STEP | S_TERMINATED | S_ERROR)
#define CALLABLE_IN_fmi2DoStep S_STEP
#define CALLABLE_IN_fmi2CancelStep S_STEP
#define CALLABLE_IN_fmi2GetStatus (S_STEP | S_TERMINATED)
#define CALLABLE_IN_fmi2GetRealStatus (S_STEP | S_TERMINATED)
#define CALLABLE_IN_fmi2GetIntegerStatus (S_STEP | S_TERMINATED)
#define CALLABLE_IN_fmi2GetBooleanStatus (S_STEP | S_TERMINATED)
#define CALLABLE_IN_fmi2GetStringStatus (S_STEP | S_TERMINATED)
#define LEADS_TO_fmi2SetDebugLogging 0
#define LEADS_TO_fmi2SetupExperiment 0
#define LEADS_TO_fmi2EnterInitializationMode S_INIT
#define LEADS_TO_fmi2ExitInitializationMode S_STEP
#define LEADS_TO_fmi2Terminate S_TERMINATED
#define LEADS_TO_fmi2Reset S_INSTANTIATED
#define LEADS_TO_fmi2SerializedFMUstateSize 0
#define LEADS_TO_fmi2SerializeFMUstate 0
#define LEADS_TO_fmi2GetDirectionalDerivative 0
#define LEADS_TO_fmi2SetRealInputDerivatives 0
#define LEADS_TO_fmi2GetRealOutputDerivatives 0
#define LEADS_TO_fmi2DoStep 0
#define LEADS_TO_fmi2CancelStep 0
#define LEADS_TO_fmi2GetStatus 0
#define LEADS_TO_fmi2GetRealStatus 0
#define LEADS_TO_fmi2GetIntegerStatus 0
#define LEADS_TO_fmi2GetBooleanStatus 0
#define LEADS_TO_fmi2GetStringStatus 0

/* fmi2Get/Set<Type>: the arrays and every value reference checked before pythonfmu sees them
 * (pythonfmu 0.7 turns a bad one into fmi2Fatal, and crashed on the fifth such call). */
static int check_access(Instance *w, const char *function, char type, int set,
                        const fmi2ValueReference vr[], size_t n, const void *values) {
    if (n > 0 && (vr == NULL || values == NULL)) {
        LOG_ERROR(w, "%s: %s is NULL with nvr = %zu", function,
                  vr == NULL ? "the value reference array" : "the value array", n);
        return 0;
    }
    if (SLEWGEAR_N_VARIABLES == 0)
        return 1;
    for (size_t i = 0; i < n; ++i) {
        const Variable *v = find_variable(vr[i]);
        int type_ok = v != NULL && (v->type == type || (type == 'I' && v->type == 'E'));
        if (v == NULL) {
            LOG_ERROR(w, "%s: no variable has value reference %u (vr[%zu])", function, vr[i],
                      i);
            return 0;
        }
        if (!type_ok) {
            LOG_ERROR(w, "%s: value reference %u (vr[%zu]) is %s, a variable of type %s, not %s",
                      function, vr[i], i, v->name, type_name(v->type), type_name(type));
            return 0;
        }
        if (!set)
            continue;
        if (v->causality == 'o' || v->causality == 'l' || v->causality == 'c' ||
            v->causality == 'x' || v->variability == 'k') {
            LOG_ERROR(w, "%s: %s (value reference %u) is %s and cannot be set", function,
                      v->name, vr[i],
                      v->variability == 'k' ? "a constant"
                      : v->causality == 'o' ? "an output"
                      : v->causality == 'l' ? "a local variable"
                      : v->causality == 'c' ? "a calculated parameter"
                                            : "the independent variable");
            return 0;
        }
        if (v->causality == 'p' && v->variability == 'f' && !(w->state & (S_INSTANTIATED |
                                                                           S_INIT))) {
            LOG_ERROR(w, "%s: %s (value reference %u) is a fixed parameter: it can be set only "
                         "before fmi2ExitInitializationMode, not in state %s", function,
                      v->name, vr[i], state_name(w->state));
            return 0;
        }
    }
    return 1;
}

#define GETTER(name, ctype, type)                                                              \
    EXPORT fmi2Status name(fmi2Component c, const fmi2ValueReference vr[], size_t n,          \
                           ctype v[]) {                                                        \
        Instance *w = admit(c, #name, S_INIT | S_STEP | S_TERMINATED | S_ERROR);               \
        if (w == NULL)                                                                         \
            return fmi2Error;                                                                  \
        if (!check_access(w, #name, type, 0, vr, n, v))                                        \
            return settle(w, fmi2Error, 0);                                                    \
        return settle(w, inner.name(c, vr, n, v), 0);                                          \
    }
#define SETTER(name, ctype, type)                                                              \
    EXPORT fmi2Status name(fmi2Component c, const fmi2ValueReference vr[], size_t n,          \
                           const ctype v[]) {                                                  \
        Instance *w = admit(c, #name, S_INSTANTIATED | S_INIT | S_STEP);                       \
        if (w == NULL)                                                                         \
            return fmi2Error;                                                                  \
        if (!check_access(w, #name, type, 1, vr, n, v))                                        \
            return settle(w, fmi2Error, 0);                                                    \
        return settle(w, inner.name(c, vr, n, v), 0);                                          \
    }

/* ---- the GUID, read at fmi2Instantiate ---------------------------------------------------
 * The GUID is a hash of the archive, which holds this binary, so it cannot be compiled in.
 * The build writes it to resources/slewgear_guid.txt (left out of the hash); the loader reads
 * it from the resource location the host passes (file:///.../resources, percent-encoded), or
 * failing that from the root element of ../modelDescription.xml. fmpy's simulate_fmu, for
 * one, extracts no modelDescription.xml. */
#define GUID_FILE "slewgear_guid.txt"

static int hexval(char ch) {
    if (ch >= '0' && ch <= '9')
        return ch - '0';
    if (ch >= 'a' && ch <= 'f')
        return ch - 'a' + 10;
    if (ch >= 'A' && ch <= 'F')
        return ch - 'A' + 10;
    return -1;
}

/* The resources folder of resource location `uri`, no trailing '/'; 0 if it is no file URI. */
static int resources_path(const char *uri, char *out, size_t size) {
    const char *p;
    size_t j = 0;
    if (uri == NULL || strncmp(uri, "file:", 5) != 0)
        return 0;
    p = uri + 5;
    if (strncmp(p, "//", 2) == 0) {
        p += 2;
        if (strncmp(p, "localhost", 9) == 0)
            p += 9;
        if (*p != '/')
            return 0; /* a remote host */
    }
    for (; *p != '\0'; ++p) {
        if (j + 1 >= size)
            return 0;
        if (*p == '%' && hexval(p[1]) >= 0 && hexval(p[2]) >= 0) {
            out[j++] = (char)(hexval(p[1]) * 16 + hexval(p[2]));
            p += 2;
        } else {
            out[j++] = *p;
        }
    }
    out[j] = '\0';
    while (j > 1 && out[j - 1] == '/')
        out[--j] = '\0';
    return j > 0;
}

static size_t read_head(const char *path, char *buf, size_t size) {
    size_t n;
    FILE *f = fopen(path, "rb");
    if (f == NULL)
        return 0;
    n = fread(buf, 1, size - 1, f);
    fclose(f);
    buf[n] = '\0';
    return n;
}

/* The guid attribute of the root element of a model description (text in xml); 0 if none. */
static int guid_attribute(const char *xml, char *out, size_t size) {
    const char *root = strstr(xml, "<fmiModelDescription");
    const char *end = root ? strchr(root, '>') : NULL, *p;
    for (p = root; end != NULL && (p = strstr(p, "guid")) != NULL && p < end; p += 4) {
        const char *q = p + 4, *close;
        char quote;
        if (!(p[-1] == ' ' || p[-1] == '\t' || p[-1] == '\n' || p[-1] == '\r'))
            continue;
        while (*q == ' ' || *q == '\t' || *q == '\n' || *q == '\r')
            ++q;
        if (*q++ != '=')
            continue;
        while (*q == ' ' || *q == '\t' || *q == '\n' || *q == '\r')
            ++q;
        quote = *q;
        if (quote != '"' && quote != '\'')
            return 0;
        close = strchr(q + 1, quote);
        if (close == NULL || (size_t)(close - q - 1) >= size)
            return 0;
        memcpy(out, q + 1, (size_t)(close - q - 1));
        out[close - q - 1] = '\0';
        return 1;
    }
    return 0;
}

/* This FMU's GUID into out, and the file it came from into from; 0 if it cannot be read. */
static int read_guid(const char *resources, char *out, size_t size, char *from,
                     size_t from_size) {
    static char text[65536];
    char *slash;
    size_t n;
    snprintf(from, from_size, "%s/%s", resources, GUID_FILE);
    if ((n = read_head(from, text, 512)) > 0) {
        while (n > 0 && (text[n - 1] == '\n' || text[n - 1] == '\r' || text[n - 1] == ' '))
            text[--n] = '\0';
        if (n == 0 || n >= size)
            return 0;
        memcpy(out, text, n + 1);
        return 1;
    }
    snprintf(from, from_size, "%s", resources);
    slash = strrchr(from, '/');
    if (slash == NULL)
        return 0;
    snprintf(slash, from_size - (size_t)(slash - from), "/modelDescription.xml");
    return read_head(from, text, sizeof text) > 0 && guid_attribute(text, out, size);
}

/* ---- exported FMI 2.0 functions ---------------------------------------------------------- */
EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }

EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

EXPORT fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type type, fmi2String guid,
                                     fmi2String resources,
                                     const fmi2CallbackFunctions *functions,
                                     fmi2Boolean visible, fmi2Boolean loggingOn) {
    char folder[4096], path[4200], expected[256];
    int found;
    Instance *w;
    fmi2Component c;
    if (!ensure_loaded()) {
        log_to(functions, instanceName, fmi2Fatal, "%s", load_error);
        return NULL;
    }
    if (type != fmi2CoSimulation) {
        log_to(functions, instanceName, fmi2Error, "fmi2Instantiate: this FMU supports "
               "co-simulation only (fmuType = fmi2CoSimulation), not fmuType = %d", (int)type);
        return NULL;
    }
    if (!resources_path(resources, folder, sizeof folder)) {
        log_to(functions, instanceName, fmi2Error, "fmi2Instantiate: expected the FMU's "
               "resource location as a file URI (file:///.../resources) but found %s",
               resources ? resources : "NULL");
        return NULL;
    }
    pthread_mutex_lock(&load_lock); /* read_guid's buffer */
    found = read_guid(folder, expected, sizeof expected, path, sizeof path);
    pthread_mutex_unlock(&load_lock);
    if (!found) {
        log_to(functions, instanceName, fmi2Error, "fmi2Instantiate: cannot read the FMU's "
               "GUID from %s/%s or its modelDescription.xml (resource location %s), so the "
               "host's GUID cannot be checked", folder, GUID_FILE, resources);
        return NULL;
    }
    if (guid == NULL || strcmp(guid, expected) != 0) {
        log_to(functions, instanceName, fmi2Error, "fmi2Instantiate: expected GUID %s (%s) "
               "but found %s: the host's model description is not this FMU's", expected, path,
               guid ? guid : "NULL");
        return NULL;
    }
    if ((w = calloc(1, sizeof *w)) == NULL) {
        log_to(functions, instanceName, fmi2Error, "fmi2Instantiate: out of memory");
        return NULL;
    }
    if (functions != NULL)
        w->host = *functions;
    snprintf(w->name, sizeof w->name, "%s", instanceName ? instanceName : "");
    w->wrapped = python_host == 0 && functions != NULL && functions->logger != NULL;
    if (w->wrapped) {
        w->mine = *functions;
        w->mine.logger = wrapped_logger;
        w->mine.stepFinished = functions->stepFinished ? wrapped_step_finished : NULL;
        w->mine.componentEnvironment = w;
    }
    c = inner.fmi2Instantiate(instanceName, type, guid, resources,
                              w->wrapped ? &w->mine : functions, visible, loggingOn);
    if (c == NULL) {
        free(w);
        return NULL;
    }
    w->component = c;
    w->state = S_INSTANTIATED;
    pthread_mutex_lock(&instances_lock);
    w->next = instances;
    instances = w;
    pthread_mutex_unlock(&instances_lock);
    return c;
}

/* After fmi2Fatal pythonfmu's fmi2FreeInstance crashed the process (segmentation fault,
 * measured with fmpy after a failed fmi2DeSerializeFMUstate): such an instance is forgotten
 * here and its memory left to the process's end. */
EXPORT void fmi2FreeInstance(fmi2Component c) {
    Instance **p, *w = NULL, *known;
    if (c == NULL || inner.fmi2FreeInstance == NULL || (known = find_instance(c)) == NULL)
        return; /* not an instance of this FMU (or freed already): never forwarded */
    if (known->state != S_FATAL)
        inner.fmi2FreeInstance(c); /* may still log through the wrapper: free that after */
    pthread_mutex_lock(&instances_lock);
    for (p = &instances; *p != NULL; p = &(*p)->next) {
        if ((*p)->component == c) {
            w = *p;
            *p = w->next;
            break;
        }
    }
    pthread_mutex_unlock(&instances_lock);
    if (w != NULL) {
        while (w->saved != NULL) {
            SavedState *s = w->saved;
            w->saved = s->next;
            free(s);
        }
    }
    free(w);
}

#define FORWARD(name, ret, params, args)                                                       \
    EXPORT ret name params {                                                                   \
        Instance *w = admit(c, #name, CALLABLE_IN_##name);                                     \
        if (w == NULL)                                                                         \
            return fmi2Error;                                                                  \
        return settle(w, inner.name args, LEADS_TO_##name);                                    \
    }
FMI2_GENERIC(FORWARD)
#undef FORWARD

GETTER(fmi2GetReal, fmi2Real, 'R')
GETTER(fmi2GetInteger, fmi2Integer, 'I')
GETTER(fmi2GetBoolean, fmi2Boolean, 'B')
GETTER(fmi2GetString, fmi2String, 'S')
SETTER(fmi2SetReal, fmi2Real, 'R')
SETTER(fmi2SetInteger, fmi2Integer, 'I')
SETTER(fmi2SetBoolean, fmi2Boolean, 'B')
SETTER(fmi2SetString, fmi2String, 'S')

/* FMU states remember the state machine's state, which fmi2SetFMUstate restores. */
static void remember(Instance *w, fmi2FMUstate s, int state) {
    SavedState *r;
    for (r = w->saved; r != NULL && r->s != s; r = r->next)
        ;
    if (r == NULL) {
        if ((r = calloc(1, sizeof *r)) == NULL)
            return;
        r->s = s;
        r->next = w->saved;
        w->saved = r;
    }
    r->state = state;
}

EXPORT fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) {
    Instance *w = admit(c, "fmi2GetFMUstate", S_ANY_BUT_FATAL);
    fmi2Status status;
    if (w == NULL)
        return fmi2Error;
    if (s == NULL) {
        LOG_ERROR(w, "fmi2GetFMUstate: the FMUstate pointer is NULL");
        return settle(w, fmi2Error, 0);
    }
    status = inner.fmi2GetFMUstate(c, s);
    if (status <= fmi2Warning && *s != NULL)
        remember(w, *s, w->state);
    return settle(w, status, 0);
}

EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n,
                                          fmi2FMUstate *s) {
    Instance *w = admit(c, "fmi2DeSerializeFMUstate", S_ANY_BUT_FATAL);
    fmi2Status status;
    if (w == NULL)
        return fmi2Error;
    if (s == NULL || (n > 0 && b == NULL)) {
        LOG_ERROR(w, "fmi2DeSerializeFMUstate: a NULL %s", s == NULL ? "FMUstate pointer"
                                                                     : "byte array");
        return settle(w, fmi2Error, 0);
    }
    status = inner.fmi2DeSerializeFMUstate(c, b, n, s);
    if (status <= fmi2Warning && *s != NULL)
        remember(w, *s, 0);
    return settle(w, status, 0);
}

EXPORT fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) {
    Instance *w = admit(c, "fmi2SetFMUstate", S_ANY_BUT_FATAL);
    SavedState *r;
    int next;
    if (w == NULL)
        return fmi2Error;
    for (r = w->saved; r != NULL && r->s != s; r = r->next)
        ;
    if (s == NULL) {
        LOG_ERROR(w, "fmi2SetFMUstate: the FMUstate is NULL");
        return settle(w, fmi2Error, 0);
    }
    /* a deserialised state was taken after initialisation (pythonfmu serialises the model) */
    next = r != NULL && r->state != 0 ? r->state
           : (w->state & (S_INSTANTIATED | S_INIT)) ? w->state : S_STEP;
    return settle(w, inner.fmi2SetFMUstate(c, s), next);
}

EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) {
    Instance *w = admit(c, "fmi2FreeFMUstate", S_ANY_BUT_FATAL);
    SavedState **p;
    fmi2FMUstate old;
    if (w == NULL)
        return fmi2Error;
    if (s == NULL)
        return fmi2OK; /* nothing to free */
    old = *s;
    for (p = &w->saved; *p != NULL; p = &(*p)->next) {
        if ((*p)->s == old) {
            SavedState *r = *p;
            *p = r->next;
            free(r);
            break;
        }
    }
    return settle(w, inner.fmi2FreeFMUstate(c, s), 0);
}
