/*
 * slewgear FMU loader, FMI 3.0: makes a pythonfmu3 FMU load in any native FMI 3.0 host.
 *
 * The FMI 3.0 counterpart of slewgear_loader.c (read that file's comment first). pythonfmu3's
 * binary (shipped beside this one as PYTHONFMU_BINARY, binaries/x86_64-linux/<id>.pythonfmu.so)
 * leaves the Python C API undefined, so a host that dlopens it with RTLD_NOW | RTLD_LOCAL and
 * has no Python (fmusim, FMIL 3, fmi4c, OMSimulator, ...) fails with "undefined symbol:
 * _Py_NoneStruct". This library is the FMU's binaries/x86_64-linux/<modelIdentifier>.so. On the
 * first fmi3Instantiate* it
 *
 *   1. finds the Python C API in the process, or dlopens a shared libpython RTLD_GLOBAL
 *      (SLEWGEAR_LIBPYTHON if set, then the build interpreter's libpython, then
 *      libpython3.X.so.1.0 by name), exactly as the FMI 2.0 loader;
 *   2. starts that interpreter if nobody has, never to be finalised, and releases the GIL;
 *   3. loads pythonfmu3's binary from this library's directory and forwards every fmi3
 *      function of the FMI 3.0 API to it, with the host's callbacks wrapped (wrapped_logger).
 *
 * What it adds to pythonfmu3 0.3.4 (each refusal is fmi3Error, or NULL from fmi3Instantiate*,
 * with one message through the host's logger, category logStatusError):
 *
 *   - the instantiation token is checked against the FMU's own (resources/slewgear_token.txt,
 *     else the instantiationToken of ../modelDescription.xml, found from the resource path);
 *   - pythonfmu3 implements neither Scheduled Execution nor the Float32, Int8, Int16, UInt8,
 *     UInt16, UInt32, Binary and Clock accessors, intervals, shifts, variable dependencies and
 *     adjoint derivatives: its versions throw a C++ exception out of a C function, which ends
 *     the host process (std::terminate). The loader answers them itself (NOT_IMPLEMENTED
 *     below): these FMUs have no variables of those types, so nothing is lost;
 *   - the FMU's Python module is imported before pythonfmu3 tries (import_slave_module): a
 *     failed import (numpy missing, say) crashed pythonfmu3 0.3.4 with a segmentation fault;
 *     here it is one fmi3Fatal message and NULL;
 *   - fmi3UpdateDiscreteStates clears the host's flags before pythonfmu3 sees them: pythonfmu3
 *     0.3.4 sets none of them (it reads misspelt attribute names), so fmusim, which passes
 *     discreteStatesNeedUpdate = true, looped in event mode for ever;
 *   - pythonfmu3 logs its own failures with an empty category: the wrapper names the status's
 *     category (logStatusFatal, ...) there, so hosts that filter or print categories see one;
 *   - after fmi3Fatal every call but fmi3FreeInstance is refused, and that one forgets the
 *     instance without forwarding (a fatal instance's Python object may be half built);
 *   - calls with an instance this loader did not return are refused (fmi3Error), never
 *     forwarded to pythonfmu3, which would dereference them.
 *
 * No FMI 3.0 state machine is enforced beyond that (the FMI 2.0 loader's is): pythonfmu3's own
 * mode functions are forwarded as they are.
 *
 * The FMI 3.0 function signatures are declared here (the ABI of fmi3PlatformTypes.h and
 * fmi3FunctionTypes.h), so the file compiles with nothing but a C compiler, libdl and
 * libpthread.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>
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

/* ---- FMI 3.0 types (ABI of fmi3PlatformTypes.h / fmi3FunctionTypes.h) ------------------ */
typedef void *fmi3Instance;
typedef void *fmi3InstanceEnvironment;
typedef void *fmi3FMUState;
typedef uint32_t fmi3ValueReference;
typedef float fmi3Float32;
typedef double fmi3Float64;
typedef int8_t fmi3Int8;
typedef uint8_t fmi3UInt8;
typedef int16_t fmi3Int16;
typedef uint16_t fmi3UInt16;
typedef int32_t fmi3Int32;
typedef uint32_t fmi3UInt32;
typedef int64_t fmi3Int64;
typedef uint64_t fmi3UInt64;
typedef bool fmi3Boolean;
typedef char fmi3Char;
typedef const fmi3Char *fmi3String;
typedef uint8_t fmi3Byte;
typedef const fmi3Byte *fmi3Binary;
typedef bool fmi3Clock;
typedef enum { fmi3OK, fmi3Warning, fmi3Discard, fmi3Error, fmi3Fatal } fmi3Status;
typedef enum {
    fmi3Independent, fmi3Constant, fmi3Fixed, fmi3Tunable, fmi3Discrete, fmi3Dependent
} fmi3DependencyKind;
typedef enum {
    fmi3IntervalNotYetKnown, fmi3IntervalUnchanged, fmi3IntervalChanged
} fmi3IntervalQualifier;
typedef void (*fmi3LogMessageCallback)(fmi3InstanceEnvironment, fmi3Status, fmi3String,
                                       fmi3String);
typedef void (*fmi3ClockUpdateCallback)(fmi3InstanceEnvironment);
typedef void (*fmi3IntermediateUpdateCallback)(fmi3InstanceEnvironment, fmi3Float64,
                                               fmi3Boolean, fmi3Boolean, fmi3Boolean,
                                               fmi3Boolean, fmi3Boolean *, fmi3Float64 *);
typedef void (*fmi3LockPreemptionCallback)(void);
typedef void (*fmi3UnlockPreemptionCallback)(void);

/* ---- the forwarded functions: X(name, parameter list, argument list) ---------------------
 * Every one returns fmi3Status and takes the instance as its first parameter `c`. */
#define GETTER_PARAMS(T) (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, T v[],  \
                          size_t nv)
#define SETTER_PARAMS(T) (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,         \
                          const T v[], size_t nv)
#define ACCESS_ARGS (c, vr, nvr, v, nv)

#define FMI3_FORWARDED(X)                                                                      \
    X(fmi3SetDebugLogging, (fmi3Instance c, fmi3Boolean on, size_t n, const fmi3String cats[]),\
      (c, on, n, cats))                                                                        \
    X(fmi3EnterInitializationMode, (fmi3Instance c, fmi3Boolean tolDefined, fmi3Float64 tol,   \
                                    fmi3Float64 start, fmi3Boolean stopDefined,                \
                                    fmi3Float64 stop),                                         \
      (c, tolDefined, tol, start, stopDefined, stop))                                          \
    X(fmi3ExitInitializationMode, (fmi3Instance c), (c))                                       \
    X(fmi3EnterEventMode, (fmi3Instance c), (c))                                               \
    X(fmi3Terminate, (fmi3Instance c), (c))                                                    \
    X(fmi3Reset, (fmi3Instance c), (c))                                                        \
    X(fmi3GetFloat64, GETTER_PARAMS(fmi3Float64), ACCESS_ARGS)                                 \
    X(fmi3GetInt32, GETTER_PARAMS(fmi3Int32), ACCESS_ARGS)                                     \
    X(fmi3GetInt64, GETTER_PARAMS(fmi3Int64), ACCESS_ARGS)                                     \
    X(fmi3GetUInt64, GETTER_PARAMS(fmi3UInt64), ACCESS_ARGS)                                   \
    X(fmi3GetBoolean, GETTER_PARAMS(fmi3Boolean), ACCESS_ARGS)                                 \
    X(fmi3GetString, GETTER_PARAMS(fmi3String), ACCESS_ARGS)                                   \
    X(fmi3SetFloat64, SETTER_PARAMS(fmi3Float64), ACCESS_ARGS)                                 \
    X(fmi3SetInt32, SETTER_PARAMS(fmi3Int32), ACCESS_ARGS)                                     \
    X(fmi3SetInt64, SETTER_PARAMS(fmi3Int64), ACCESS_ARGS)                                     \
    X(fmi3SetUInt64, SETTER_PARAMS(fmi3UInt64), ACCESS_ARGS)                                   \
    X(fmi3SetBoolean, SETTER_PARAMS(fmi3Boolean), ACCESS_ARGS)                                 \
    X(fmi3SetString, SETTER_PARAMS(fmi3String), ACCESS_ARGS)                                   \
    X(fmi3GetFMUState, (fmi3Instance c, fmi3FMUState *s), (c, s))                              \
    X(fmi3SetFMUState, (fmi3Instance c, fmi3FMUState s), (c, s))                               \
    X(fmi3FreeFMUState, (fmi3Instance c, fmi3FMUState *s), (c, s))                             \
    X(fmi3SerializedFMUStateSize, (fmi3Instance c, fmi3FMUState s, size_t *n), (c, s, n))      \
    X(fmi3SerializeFMUState, (fmi3Instance c, fmi3FMUState s, fmi3Byte b[], size_t n),         \
      (c, s, b, n))                                                                            \
    X(fmi3DeserializeFMUState, (fmi3Instance c, const fmi3Byte b[], size_t n,                  \
                                fmi3FMUState *s), (c, b, n, s))                                \
    X(fmi3GetDirectionalDerivative, (fmi3Instance c, const fmi3ValueReference u[], size_t nu,  \
                                     const fmi3ValueReference k[], size_t nk,                  \
                                     const fmi3Float64 seed[], size_t ns,                      \
                                     fmi3Float64 sens[], size_t nsens),                        \
      (c, u, nu, k, nk, seed, ns, sens, nsens))                                                \
    X(fmi3EnterConfigurationMode, (fmi3Instance c), (c))                                       \
    X(fmi3ExitConfigurationMode, (fmi3Instance c), (c))                                        \
    X(fmi3EnterContinuousTimeMode, (fmi3Instance c), (c))                                      \
    X(fmi3CompletedIntegratorStep, (fmi3Instance c, fmi3Boolean noSetPrior,                    \
                                    fmi3Boolean *enterEvent, fmi3Boolean *terminate),          \
      (c, noSetPrior, enterEvent, terminate))                                                  \
    X(fmi3SetTime, (fmi3Instance c, fmi3Float64 t), (c, t))                                    \
    X(fmi3SetContinuousStates, (fmi3Instance c, const fmi3Float64 x[], size_t n), (c, x, n))   \
    X(fmi3GetContinuousStateDerivatives, (fmi3Instance c, fmi3Float64 dx[], size_t n),         \
      (c, dx, n))                                                                              \
    X(fmi3GetEventIndicators, (fmi3Instance c, fmi3Float64 z[], size_t n), (c, z, n))          \
    X(fmi3GetContinuousStates, (fmi3Instance c, fmi3Float64 x[], size_t n), (c, x, n))         \
    X(fmi3GetNominalsOfContinuousStates, (fmi3Instance c, fmi3Float64 x[], size_t n),          \
      (c, x, n))                                                                               \
    X(fmi3GetNumberOfEventIndicators, (fmi3Instance c, size_t *n), (c, n))                     \
    X(fmi3GetNumberOfContinuousStates, (fmi3Instance c, size_t *n), (c, n))                    \
    X(fmi3EnterStepMode, (fmi3Instance c), (c))                                                \
    X(fmi3GetOutputDerivatives, (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,    \
                                 const fmi3Int32 orders[], fmi3Float64 v[], size_t nv),        \
      (c, vr, nvr, orders, v, nv))                                                             \
    X(fmi3DoStep, (fmi3Instance c, fmi3Float64 t, fmi3Float64 h, fmi3Boolean noSetPrior,       \
                   fmi3Boolean *eventNeeded, fmi3Boolean *terminate, fmi3Boolean *early,       \
                   fmi3Float64 *lastTime),                                                     \
      (c, t, h, noSetPrior, eventNeeded, terminate, early, lastTime))

/* Forwarded after a fix-up of their own (see below). */
#define FMI3_FIXED(X)                                                                          \
    X(fmi3UpdateDiscreteStates, (fmi3Instance c, fmi3Boolean *needUpdate,                      \
                                 fmi3Boolean *terminate, fmi3Boolean *nominalsChanged,         \
                                 fmi3Boolean *valuesChanged, fmi3Boolean *nextDefined,         \
                                 fmi3Float64 *next),                                           \
      (c, needUpdate, terminate, nominalsChanged, valuesChanged, nextDefined, next))

/* What pythonfmu3 0.3.4 exports but throws from (see the comment at the top): answered here. */
#define FMI3_NOT_IMPLEMENTED(X)                                                                \
    X(fmi3GetFloat32, GETTER_PARAMS(fmi3Float32))                                              \
    X(fmi3GetInt8, GETTER_PARAMS(fmi3Int8))                                                    \
    X(fmi3GetUInt8, GETTER_PARAMS(fmi3UInt8))                                                  \
    X(fmi3GetInt16, GETTER_PARAMS(fmi3Int16))                                                  \
    X(fmi3GetUInt16, GETTER_PARAMS(fmi3UInt16))                                                \
    X(fmi3GetUInt32, GETTER_PARAMS(fmi3UInt32))                                                \
    X(fmi3SetFloat32, SETTER_PARAMS(fmi3Float32))                                              \
    X(fmi3SetInt8, SETTER_PARAMS(fmi3Int8))                                                    \
    X(fmi3SetUInt8, SETTER_PARAMS(fmi3UInt8))                                                  \
    X(fmi3SetInt16, SETTER_PARAMS(fmi3Int16))                                                  \
    X(fmi3SetUInt16, SETTER_PARAMS(fmi3UInt16))                                                \
    X(fmi3SetUInt32, SETTER_PARAMS(fmi3UInt32))                                                \
    X(fmi3GetBinary, (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,              \
                      size_t sizes[], fmi3Binary v[], size_t nv))                              \
    X(fmi3SetBinary, (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,              \
                      const size_t sizes[], const fmi3Binary v[], size_t nv))                  \
    X(fmi3GetClock, (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,               \
                     fmi3Clock v[]))                                                           \
    X(fmi3SetClock, (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,               \
                     const fmi3Clock v[]))                                                     \
    X(fmi3GetNumberOfVariableDependencies, (fmi3Instance c, fmi3ValueReference vr,            \
                                            size_t *n))                                        \
    X(fmi3GetVariableDependencies, (fmi3Instance c, fmi3ValueReference dependent,             \
                                    size_t elementsOfDependent[],                              \
                                    fmi3ValueReference independents[],                         \
                                    size_t elementsOfIndependents[],                           \
                                    fmi3DependencyKind kinds[], size_t n))                     \
    X(fmi3GetAdjointDerivative, (fmi3Instance c, const fmi3ValueReference u[], size_t nu,     \
                                 const fmi3ValueReference k[], size_t nk,                      \
                                 const fmi3Float64 seed[], size_t ns, fmi3Float64 sens[],      \
                                 size_t nsens))                                                \
    X(fmi3GetIntervalDecimal, (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,     \
                               fmi3Float64 intervals[], fmi3IntervalQualifier q[]))            \
    X(fmi3GetIntervalFraction, (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,    \
                                fmi3UInt64 counters[], fmi3UInt64 resolutions[],               \
                                fmi3IntervalQualifier q[]))                                    \
    X(fmi3GetShiftDecimal, (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,        \
                            fmi3Float64 shifts[]))                                             \
    X(fmi3GetShiftFraction, (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,       \
                             fmi3UInt64 counters[], fmi3UInt64 resolutions[]))                 \
    X(fmi3SetIntervalDecimal, (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,     \
                               const fmi3Float64 intervals[]))                                 \
    X(fmi3SetIntervalFraction, (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,    \
                                const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]))  \
    X(fmi3SetShiftDecimal, (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,        \
                            const fmi3Float64 shifts[]))                                       \
    X(fmi3SetShiftFraction, (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,       \
                             const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]))     \
    X(fmi3EvaluateDiscreteStates, (fmi3Instance c))                                            \
    X(fmi3ActivateModelPartition, (fmi3Instance c, fmi3ValueReference clock,                  \
                                   fmi3Float64 activationTime))

typedef fmi3Instance (*InstantiateMEFn)(fmi3String, fmi3String, fmi3String, fmi3Boolean,
                                        fmi3Boolean, fmi3InstanceEnvironment,
                                        fmi3LogMessageCallback);
typedef fmi3Instance (*InstantiateCSFn)(fmi3String, fmi3String, fmi3String, fmi3Boolean,
                                        fmi3Boolean, fmi3Boolean, fmi3Boolean,
                                        const fmi3ValueReference[], size_t,
                                        fmi3InstanceEnvironment, fmi3LogMessageCallback,
                                        fmi3IntermediateUpdateCallback);
typedef void (*FreeInstanceFn)(fmi3Instance);

static struct {
    void *handle;
    InstantiateMEFn fmi3InstantiateModelExchange;
    InstantiateCSFn fmi3InstantiateCoSimulation;
    FreeInstanceFn fmi3FreeInstance;
#define SLOT(name, params, args) fmi3Status(*name) params;
    FMI3_FORWARDED(SLOT)
    FMI3_FIXED(SLOT)
#undef SLOT
} inner;

static pthread_mutex_t load_lock = PTHREAD_MUTEX_INITIALIZER;
/* 1: a Python host; 0: a native host, Python brought in by a slewgear loader (of FMI 2.0 or
 * 3.0: both use the same marker variable, holding the pid of the process that did it). */
static int python_host = -1;
#define MARKER "SLEWGEAR_LOADER_PYTHON_PID"
static char load_error[4096];

static void set_error(const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(load_error, sizeof load_error, fmt, ap);
    va_end(ap);
}

/* ---- libpython and the interpreter (as in slewgear_loader.c) ----------------------------- */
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

/* An interpreter that lives until the process ends (why: slewgear_loader.c). pythonfmu3, like
 * pythonfmu, finalises only an interpreter it started itself, so it never finalises this one. */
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

/* pythonfmu3's binary, from the directory this library was loaded from. */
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
        set_error("cannot load pythonfmu3's binary %s: %s", path, dlerror());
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
    RESOLVE(fmi3InstantiateModelExchange)
    RESOLVE(fmi3InstantiateCoSimulation)
    RESOLVE(fmi3FreeInstance)
#define RESOLVE_SLOT(name, params, args) RESOLVE(name)
    FMI3_FORWARDED(RESOLVE_SLOT)
    FMI3_FIXED(RESOLVE_SLOT)
#undef RESOLVE_SLOT
#undef RESOLVE
    return 1;
}

static int ensure_loaded(void) {
    int ok;
    pthread_mutex_lock(&load_lock);
    ok = inner.fmi3InstantiateCoSimulation != NULL ||
         (ensure_python() && ensure_interpreter() && load_inner());
    pthread_mutex_unlock(&load_lock);
    return ok;
}

/* ---- instances ----------------------------------------------------------------------------
 * Every instance is registered here, keyed by pythonfmu3's fmi3Instance. pythonfmu3 gets the
 * registry entry as its instance environment and wrapped_logger as its logger; the wrapper
 * passes each message on to the host's logger with the host's environment, the status's
 * category where pythonfmu3 gives an empty or NULL one, and "" for a NULL message. */
typedef struct Instance {
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback logger;
    fmi3IntermediateUpdateCallback intermediate;
    char name[256];
    fmi3Instance component;
    int fatal;
    struct Instance *next;
} Instance;

static Instance *instances;
static pthread_mutex_t instances_lock = PTHREAD_MUTEX_INITIALIZER;

static const char *status_category(fmi3Status status) {
    switch (status) {
    case fmi3Warning: return "logStatusWarning";
    case fmi3Discard: return "logStatusDiscard";
    case fmi3Error: return "logStatusError";
    case fmi3Fatal: return "logStatusFatal";
    default: return "logAll";
    }
}

static void wrapped_logger(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category,
                           fmi3String message) {
    Instance *w = (Instance *)env;
    if (w->logger != NULL)
        w->logger(w->env, status,
                  category != NULL && category[0] != '\0' ? category : status_category(status),
                  message ? message : "");
}

static void wrapped_intermediate(fmi3InstanceEnvironment env, fmi3Float64 t, fmi3Boolean set,
                                 fmi3Boolean get, fmi3Boolean finished, fmi3Boolean early,
                                 fmi3Boolean *requested, fmi3Float64 *early_time) {
    Instance *w = (Instance *)env;
    if (w->intermediate != NULL)
        w->intermediate(w->env, t, set, get, finished, early, requested, early_time);
}

/* One message of the loader's own, through the host's logger (stderr without one). */
static void log_to(fmi3LogMessageCallback logger, fmi3InstanceEnvironment env,
                   const char *name, fmi3Status status, const char *fmt, ...) {
    char text[2048];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(text, sizeof text, fmt, ap);
    va_end(ap);
    if (logger == NULL) {
        fprintf(stderr, "[%s][%s] %s\n", name ? name : "slewgear FMU", status_category(status),
                text);
        return;
    }
    logger(env, status, status_category(status), text);
}

#define LOG_ERROR(inst, ...) log_to((inst)->logger, (inst)->env, (inst)->name, fmi3Error,     \
                                    __VA_ARGS__)

static Instance *find_instance(fmi3Instance c) {
    Instance *w;
    pthread_mutex_lock(&instances_lock);
    for (w = instances; w != NULL && w->component != c; w = w->next)
        ;
    pthread_mutex_unlock(&instances_lock);
    return w;
}

/* The instance of c if a call may be forwarded to it, else NULL (after logging why). */
static Instance *admit(fmi3Instance c, const char *function) {
    Instance *w = c != NULL ? find_instance(c) : NULL;
    if (w == NULL) {
        fprintf(stderr, "[slewgear FMU][logStatusError] %s: %p is not an instance of this FMU "
                "(NULL, freed, or never returned by fmi3Instantiate*)\n", function, c);
        return NULL;
    }
    if (w->fatal) {
        LOG_ERROR(w, "%s refused: this instance returned fmi3Fatal before; FMI 3.0 allows "
                     "nothing but fmi3FreeInstance after that", function);
        return NULL;
    }
    return w;
}

static fmi3Status settle(Instance *w, fmi3Status status) {
    if (status == fmi3Fatal)
        w->fatal = 1;
    return status;
}

/* ---- the instantiation token, read at fmi3Instantiate* --------------------------------------
 * The token is a hash of the archive, which holds this binary, so it cannot be compiled in.
 * The build writes it to resources/slewgear_token.txt (outside the hash); failing that it is
 * read from the root element of ../modelDescription.xml. FMI 3.0 passes the resource folder as
 * a native path (with a trailing '/'); a file URI is accepted too. */
#define TOKEN_FILE "slewgear_token.txt"

static int hexval(char ch) {
    if (ch >= '0' && ch <= '9')
        return ch - '0';
    if (ch >= 'a' && ch <= 'f')
        return ch - 'a' + 10;
    if (ch >= 'A' && ch <= 'F')
        return ch - 'A' + 10;
    return -1;
}

/* The resources folder of `location` (a path or a file URI), no trailing '/'; 0 if none. */
static int resources_path(const char *location, char *out, size_t size) {
    const char *p = location;
    size_t j = 0;
    int uri;
    if (location == NULL || location[0] == '\0')
        return 0;
    uri = strncmp(p, "file:", 5) == 0;
    if (uri) {
        p += 5;
        if (strncmp(p, "//", 2) == 0) {
            p += 2;
            if (strncmp(p, "localhost", 9) == 0)
                p += 9;
            if (*p != '/')
                return 0; /* a remote host */
        }
    }
    for (; *p != '\0'; ++p) {
        if (j + 1 >= size)
            return 0;
        if (uri && *p == '%' && hexval(p[1]) >= 0 && hexval(p[2]) >= 0) {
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

/* The instantiationToken attribute of the root element of a model description; 0 if none. */
static int token_attribute(const char *xml, char *out, size_t size) {
    const char *root = strstr(xml, "<fmiModelDescription");
    const char *end = root ? strchr(root, '>') : NULL, *p;
    const char *key = "instantiationToken";
    size_t klen = strlen(key);
    for (p = root; end != NULL && (p = strstr(p, key)) != NULL && p < end; p += klen) {
        const char *q = p + klen, *close;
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

static int read_token(const char *resources, char *out, size_t size, char *from,
                      size_t from_size) {
    static char text[65536];
    char *slash;
    size_t n;
    snprintf(from, from_size, "%s/%s", resources, TOKEN_FILE);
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
    return read_head(from, text, sizeof text) > 0 && token_attribute(text, out, size);
}

/* ---- the slave module, imported before pythonfmu3 does -------------------------------------
 * pythonfmu3 0.3.4 prints a failed import of the FMU's Python module (PyErr_Print clears the
 * error), then goes on with a NULL module and crashes the process (a segmentation fault in
 * PyObject_GetAttr, in a Python host as in a native one). So the loader imports it first, from
 * the resources folder (put at the front of sys.path, as pythonfmu3 does), and turns a failure
 * into one fmi3Fatal message naming the module and the exception. Returns 1 if the module
 * imports (pythonfmu3 then finds it in sys.modules). */
typedef struct {
    int (*ensure)(void);
    void (*release)(int);
    void *(*sys_get)(const char *);
    void *(*unicode)(const char *);
    int (*contains)(void *, void *);
    int (*insert)(void *, ptrdiff_t, void *);
    void *(*import)(const char *);
    void (*fetch)(void **, void **, void **);
    void (*normalize)(void **, void **, void **);
    void *(*repr)(void *);
    const char *(*utf8)(void *);
    void (*decref)(void *);
} PyApi;

static int import_slave_module(const char *folder, char *why, size_t size) {
    PyApi py;
    char path[4200], module[512];
    size_t n;
    void *sys_path, *entry, *m;
    int gil, ok;
    *(void **)&py.ensure = dlsym(RTLD_DEFAULT, "PyGILState_Ensure");
    *(void **)&py.release = dlsym(RTLD_DEFAULT, "PyGILState_Release");
    *(void **)&py.sys_get = dlsym(RTLD_DEFAULT, "PySys_GetObject");
    *(void **)&py.unicode = dlsym(RTLD_DEFAULT, "PyUnicode_FromString");
    *(void **)&py.contains = dlsym(RTLD_DEFAULT, "PySequence_Contains");
    *(void **)&py.insert = dlsym(RTLD_DEFAULT, "PyList_Insert");
    *(void **)&py.import = dlsym(RTLD_DEFAULT, "PyImport_ImportModule");
    *(void **)&py.fetch = dlsym(RTLD_DEFAULT, "PyErr_Fetch");
    *(void **)&py.normalize = dlsym(RTLD_DEFAULT, "PyErr_NormalizeException");
    *(void **)&py.repr = dlsym(RTLD_DEFAULT, "PyObject_Repr");
    *(void **)&py.utf8 = dlsym(RTLD_DEFAULT, "PyUnicode_AsUTF8");
    *(void **)&py.decref = dlsym(RTLD_DEFAULT, "Py_DecRef");
    for (size_t k = 0; k < sizeof py / sizeof(void *); ++k)
        if (((void **)&py)[k] == NULL)
            return 1; /* an unusual libpython: leave the import to pythonfmu3 */
    snprintf(path, sizeof path, "%s/slavemodule.txt", folder);
    n = read_head(path, module, sizeof module);
    while (n > 0 && (module[n - 1] == '\n' || module[n - 1] == '\r' || module[n - 1] == ' '))
        module[--n] = '\0';
    if (n == 0)
        return 1; /* pythonfmu3 reports a missing slavemodule.txt itself */
    gil = py.ensure();
    sys_path = py.sys_get("path"); /* borrowed */
    entry = py.unicode(folder);
    if (sys_path != NULL && entry != NULL && py.contains(sys_path, entry) == 0)
        py.insert(sys_path, 0, entry);
    if (entry != NULL)
        py.decref(entry);
    m = py.import(module);
    ok = m != NULL;
    if (ok) {
        py.decref(m);
    } else {
        void *type = NULL, *value = NULL, *tb = NULL, *text;
        py.fetch(&type, &value, &tb);
        py.normalize(&type, &value, &tb);
        text = value != NULL ? py.repr(value) : NULL;
        snprintf(why, size, "cannot import the FMU's Python module %s from %s: %s", module,
                 folder, text != NULL && py.utf8(text) ? py.utf8(text) : "unknown error");
        if (text != NULL)
            py.decref(text);
        if (type != NULL)
            py.decref(type);
        if (value != NULL)
            py.decref(value);
        if (tb != NULL)
            py.decref(tb);
    }
    py.release(gil);
    return ok;
}

/* Load everything and check the token; a new registry entry (not yet registered) or NULL. */
static Instance *prepare(fmi3String name, fmi3String token, fmi3String resources,
                         fmi3InstanceEnvironment env, fmi3LogMessageCallback logger,
                         const char *function) {
    char folder[4096], path[4200], expected[256];
    int found;
    Instance *w;
    if (!ensure_loaded()) {
        log_to(logger, env, name, fmi3Fatal, "%s", load_error);
        return NULL;
    }
    if (!resources_path(resources, folder, sizeof folder)) {
        log_to(logger, env, name, fmi3Error, "%s: expected the FMU's resource path "
               "(.../resources/) but found %s", function, resources ? resources : "NULL");
        return NULL;
    }
    pthread_mutex_lock(&load_lock); /* read_token's buffer */
    found = read_token(folder, expected, sizeof expected, path, sizeof path);
    pthread_mutex_unlock(&load_lock);
    if (!found) {
        log_to(logger, env, name, fmi3Error, "%s: cannot read the FMU's instantiation token "
               "from %s/%s or its modelDescription.xml (resource path %s), so the host's token "
               "cannot be checked", function, folder, TOKEN_FILE, resources);
        return NULL;
    }
    if (token == NULL || strcmp(token, expected) != 0) {
        log_to(logger, env, name, fmi3Error, "%s: expected instantiationToken %s (%s) but "
               "found %s: the host's model description is not this FMU's", function, expected,
               path, token ? token : "NULL");
        return NULL;
    }
    if (!import_slave_module(folder, path, sizeof path)) {
        log_to(logger, env, name, fmi3Fatal, "%s: %s", function, path);
        return NULL;
    }
    if ((w = calloc(1, sizeof *w)) == NULL) {
        log_to(logger, env, name, fmi3Error, "%s: out of memory", function);
        return NULL;
    }
    w->env = env;
    w->logger = logger;
    snprintf(w->name, sizeof w->name, "%s", name ? name : "");
    return w;
}

static fmi3Instance enroll(Instance *w, fmi3Instance c) {
    if (c == NULL) {
        free(w);
        return NULL;
    }
    w->component = c;
    pthread_mutex_lock(&instances_lock);
    w->next = instances;
    instances = w;
    pthread_mutex_unlock(&instances_lock);
    return c;
}

/* ---- exported FMI 3.0 functions ---------------------------------------------------------- */
EXPORT const char *fmi3GetVersion(void) { return "3.0"; }

EXPORT fmi3Instance fmi3InstantiateModelExchange(fmi3String name, fmi3String token,
                                                 fmi3String resources, fmi3Boolean visible,
                                                 fmi3Boolean loggingOn,
                                                 fmi3InstanceEnvironment env,
                                                 fmi3LogMessageCallback logger) {
    Instance *w = prepare(name, token, resources, env, logger, "fmi3InstantiateModelExchange");
    if (w == NULL)
        return NULL;
    return enroll(w, inner.fmi3InstantiateModelExchange(name, token, resources, visible,
                                                        loggingOn, w, wrapped_logger));
}

EXPORT fmi3Instance fmi3InstantiateCoSimulation(
    fmi3String name, fmi3String token, fmi3String resources, fmi3Boolean visible,
    fmi3Boolean loggingOn, fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
    const fmi3ValueReference required[], size_t nRequired, fmi3InstanceEnvironment env,
    fmi3LogMessageCallback logger, fmi3IntermediateUpdateCallback intermediate) {
    Instance *w = prepare(name, token, resources, env, logger, "fmi3InstantiateCoSimulation");
    if (w == NULL)
        return NULL;
    w->intermediate = intermediate;
    return enroll(w, inner.fmi3InstantiateCoSimulation(
                         name, token, resources, visible, loggingOn, eventModeUsed,
                         earlyReturnAllowed, required, nRequired, w, wrapped_logger,
                         intermediate ? wrapped_intermediate : NULL));
}

/* pythonfmu3's version throws a C++ exception (std::terminate in a C host). */
EXPORT fmi3Instance fmi3InstantiateScheduledExecution(
    fmi3String name, fmi3String token, fmi3String resources, fmi3Boolean visible,
    fmi3Boolean loggingOn, fmi3InstanceEnvironment env, fmi3LogMessageCallback logger,
    fmi3ClockUpdateCallback clockUpdate, fmi3LockPreemptionCallback lock,
    fmi3UnlockPreemptionCallback unlock) {
    (void)token, (void)resources, (void)visible, (void)loggingOn, (void)clockUpdate,
        (void)lock, (void)unlock;
    log_to(logger, env, name, fmi3Error, "fmi3InstantiateScheduledExecution: this FMU offers "
           "Model Exchange and Co-Simulation only (its model description has no "
           "ScheduledExecution element)");
    return NULL;
}

/* A fatal instance is forgotten, not forwarded (its memory is left to the process's end). */
EXPORT void fmi3FreeInstance(fmi3Instance c) {
    Instance **p, *w = NULL, *known;
    if (c == NULL || inner.fmi3FreeInstance == NULL || (known = find_instance(c)) == NULL)
        return; /* not an instance of this FMU (or freed already): never forwarded */
    if (!known->fatal)
        inner.fmi3FreeInstance(c); /* may still log through the wrapper: free that after */
    pthread_mutex_lock(&instances_lock);
    for (p = &instances; *p != NULL; p = &(*p)->next) {
        if ((*p)->component == c) {
            w = *p;
            *p = w->next;
            break;
        }
    }
    pthread_mutex_unlock(&instances_lock);
    free(w);
}

#define FORWARD(name, params, args)                                                            \
    EXPORT fmi3Status name params {                                                            \
        Instance *w = admit(c, #name);                                                         \
        if (w == NULL)                                                                         \
            return fmi3Error;                                                                  \
        return settle(w, inner.name args);                                                     \
    }
FMI3_FORWARDED(FORWARD)
#undef FORWARD

/* pythonfmu3 0.3.4 reads its Python result under names the result does not have
 * (discreteStatesNeedUpdate, nominalContinuousStatesChanged) and then leaves those flags as the
 * host passed them: fmusim passes discreteStatesNeedUpdate = true and iterated event mode for
 * ever. Every flag starts false here, so a flag the FMU does not set means "no". */
EXPORT fmi3Status fmi3UpdateDiscreteStates(fmi3Instance c, fmi3Boolean *needUpdate,
                                           fmi3Boolean *terminate, fmi3Boolean *nominalsChanged,
                                           fmi3Boolean *valuesChanged, fmi3Boolean *nextDefined,
                                           fmi3Float64 *next) {
    Instance *w = admit(c, "fmi3UpdateDiscreteStates");
    fmi3Boolean *flags[] = {needUpdate, terminate, nominalsChanged, valuesChanged, nextDefined};
    if (w == NULL)
        return fmi3Error;
    for (size_t k = 0; k < sizeof flags / sizeof flags[0]; ++k) {
        if (flags[k] == NULL) {
            LOG_ERROR(w, "fmi3UpdateDiscreteStates: output argument %zu is NULL", k + 2);
            return fmi3Error;
        }
        *flags[k] = false;
    }
    if (next == NULL) {
        LOG_ERROR(w, "fmi3UpdateDiscreteStates: nextEventTime is NULL");
        return fmi3Error;
    }
    return settle(w, inner.fmi3UpdateDiscreteStates(c, needUpdate, terminate, nominalsChanged,
                                                    valuesChanged, nextDefined, next));
}

#define REFUSE(name, params)                                                                   \
    EXPORT fmi3Status name params {                                                            \
        Instance *w = admit(c, #name);                                                         \
        if (w == NULL)                                                                         \
            return fmi3Error;                                                                  \
        LOG_ERROR(w, "%s is not supported by this FMU (pythonfmu3 does not implement it; "     \
                     "the FMU has no variable or feature that needs it)", #name);              \
        return fmi3Error;                                                                      \
    }
FMI3_NOT_IMPLEMENTED(REFUSE)
#undef REFUSE
