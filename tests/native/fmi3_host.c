/*
 * A native FMI 3.0 host for the tests: a C process with no Python in it that loads FMU
 * binaries the way native tools do (dlopen with RTLD_NOW | RTLD_LOCAL) and runs each instance
 * as Co-Simulation or as Model Exchange.
 *
 * Usage: fmi3_host PLAN
 *
 * PLAN is a text file, one directive a line:
 *   fmu BINARY RESOURCE_PATH TOKEN NAME   start an instance (the lines below belong to it)
 *   mode cs|me                          Co-Simulation (default) or Model Exchange
 *   param VR VALUE                      fmi3SetFloat64 of a parameter before initialisation
 *   input VR A B W                      input VR = A + B sin(W t_k), set before each step
 *   output VR                           record this Float64
 *   probe                               instead of the run: call functions pythonfmu3 does
 *                                       not implement (and an unknown instance), print
 *                                       "probe LABEL STATUS" on stdout, then exit 0
 *   run H N                             step [s] and number of steps
 *
 * Co-Simulation: instantiate (loggingOn), parameters, enter/exitInitializationMode, N
 * fmi3DoStep on the grid t_k = k H with the inputs set before each step, fmi3GetFloat64 after
 * initialisation and after every step, terminate, free.
 * Model Exchange: the same up to exitInitializationMode, then enterContinuousTimeMode, the
 * states from fmi3GetContinuousStates, and on each t_k: fmi3SetTime, the inputs,
 * fmi3SetContinuousStates, the outputs, fmi3GetContinuousStateDerivatives, and an explicit
 * Euler step x += H dx (a fixed, reproducible scheme any host can repeat).
 *
 * Output (stdout): "python-in-process-before-load: yes|no", then one line per grid point: t_k
 * and every recorded output of every instance, in plan order, printed with %.17g. Messages the
 * FMUs log go to stderr as "[instance][category][status N] message" ("?" for a NULL category).
 * Exit status: 0 on success, 3 if an FMI call failed, 2 on a bad plan.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <math.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef void *fmi3Instance;
typedef uint32_t VR;
typedef enum { fmi3OK, fmi3Warning, fmi3Discard, fmi3Error, fmi3Fatal } fmi3Status;
typedef void (*Logger)(void *, fmi3Status, const char *, const char *);

typedef fmi3Instance (*InstantiateCSFn)(const char *, const char *, const char *, bool, bool,
                                        bool, bool, const VR *, size_t, void *, Logger,
                                        void *);
typedef fmi3Instance (*InstantiateMEFn)(const char *, const char *, const char *, bool, bool,
                                        void *, Logger);
typedef fmi3Instance (*InstantiateSEFn)(const char *, const char *, const char *, bool, bool,
                                        void *, Logger, void *, void *, void *);
typedef fmi3Status (*EnterInitFn)(fmi3Instance, bool, double, double, bool, double);
typedef fmi3Status (*ModeFn)(fmi3Instance);
typedef fmi3Status (*GetF64Fn)(fmi3Instance, const VR *, size_t, double *, size_t);
typedef fmi3Status (*SetF64Fn)(fmi3Instance, const VR *, size_t, const double *, size_t);
typedef fmi3Status (*GetF32Fn)(fmi3Instance, const VR *, size_t, float *, size_t);
typedef fmi3Status (*DoStepFn)(fmi3Instance, double, double, bool, bool *, bool *, bool *,
                               double *);
typedef fmi3Status (*SetTimeFn)(fmi3Instance, double);
typedef fmi3Status (*ArrayFn)(fmi3Instance, double *, size_t);
typedef fmi3Status (*SetArrayFn)(fmi3Instance, const double *, size_t);
typedef fmi3Status (*CountFn)(fmi3Instance, size_t *);
typedef fmi3Status (*NoArgFn)(fmi3Instance);
typedef void (*FreeFn)(fmi3Instance);

#define MAXV 64
#define MAXU 8

typedef struct {
    char binary[4096], resources[4096], token[128], name[128];
    int me, probe;
    void *lib;
    fmi3Instance c;
    size_t np, ni, no, nx;
    VR pvr[MAXV], ivr[MAXV], ovr[MAXV];
    double pval[MAXV], a[MAXV], b[MAXV], w[MAXV], x[MAXV], dx[MAXV];
    GetF64Fn get;
    SetF64Fn set;
    DoStepFn step;
    SetTimeFn set_time;
    SetArrayFn set_states;
    ArrayFn derivatives;
} Unit;

static void logger(void *env, fmi3Status status, const char *category, const char *message) {
    const Unit *u = (const Unit *)env;
    fprintf(stderr, "[%s][%s][status %d] %s\n", u ? u->name : "?", category ? category : "?",
            (int)status, message ? message : "(null)");
}

static void *sym(Unit *u, const char *name) {
    void *p = dlsym(u->lib, name);
    if (p == NULL) {
        fprintf(stderr, "%s: %s does not export %s\n", u->name, u->binary, name);
        exit(3);
    }
    return p;
}

static void check(const Unit *u, const char *what, fmi3Status s) {
    if (s > fmi3Warning) {
        fprintf(stderr, "%s: %s returned status %d\n", u->name, what, (int)s);
        exit(3);
    }
}

#define SHOW(label, call) printf("probe %s %d\n", label, (int)(call))

/* Functions pythonfmu3 throws from, and calls with a pointer that is no instance. */
static void probe(Unit *u) {
    VR vr = u->no ? u->ovr[0] : 0;
    float f;
    double d;
    int dummy;
    InstantiateSEFn se = (InstantiateSEFn)sym(u, "fmi3InstantiateScheduledExecution");
    printf("probe instantiateScheduledExecution %s\n",
           se(u->name, u->token, u->resources, false, true, u, logger, NULL, NULL, NULL) ? "instance"
                                                                                    : "NULL");
    SHOW("getFloat32", ((GetF32Fn)sym(u, "fmi3GetFloat32"))(u->c, &vr, 1, &f, 1));
    SHOW("evaluateDiscreteStates", ((NoArgFn)sym(u, "fmi3EvaluateDiscreteStates"))(u->c));
    SHOW("getFloat64-unknown-instance", u->get((fmi3Instance)&dummy, &vr, 1, &d, 1));
    SHOW("getFloat64", u->get(u->c, &vr, 1, &d, 1));
    SHOW("terminate", ((ModeFn)sym(u, "fmi3Terminate"))(u->c));
    ((FreeFn)sym(u, "fmi3FreeInstance"))(u->c);
}

static void inputs(Unit *u, double t) {
    double in[MAXV];
    for (size_t j = 0; j < u->ni; ++j)
        in[j] = u->a[j] + u->b[j] * sin(u->w[j] * t);
    if (u->ni)
        check(u, "fmi3SetFloat64 (inputs)", u->set(u->c, u->ivr, u->ni, in, u->ni));
}

int main(int argc, char **argv) {
    Unit units[MAXU];
    size_t nu = 0, n = 0;
    double h = 0.0;
    char line[9000];
    FILE *plan;
    if (argc != 2) {
        fprintf(stderr, "usage: %s PLAN\n", argv[0]);
        return 2;
    }
    plan = fopen(argv[1], "r");
    if (plan == NULL) {
        perror(argv[1]);
        return 2;
    }
    memset(units, 0, sizeof units);
    while (fgets(line, sizeof line, plan) != NULL) {
        Unit *u = nu ? &units[nu - 1] : NULL;
        unsigned vr;
        double x, y, z, v;
        char mode[8];
        if (strncmp(line, "fmu ", 4) == 0 && nu < MAXU) {
            u = &units[nu++];
            if (sscanf(line + 4, "%4095s %4095s %127s %127s", u->binary, u->resources,
                       u->token, u->name) != 4)
                return 2;
        } else if (u && sscanf(line, "mode %7s", mode) == 1) {
            u->me = strcmp(mode, "me") == 0;
        } else if (u && sscanf(line, "param %u %lf", &vr, &v) == 2 && u->np < MAXV) {
            u->pvr[u->np] = vr;
            u->pval[u->np++] = v;
        } else if (u && sscanf(line, "input %u %lf %lf %lf", &vr, &x, &y, &z) == 4 &&
                   u->ni < MAXV) {
            u->ivr[u->ni] = vr;
            u->a[u->ni] = x;
            u->b[u->ni] = y;
            u->w[u->ni++] = z;
        } else if (u && sscanf(line, "output %u", &vr) == 1 && u->no < MAXV) {
            u->ovr[u->no++] = vr;
        } else if (u && strncmp(line, "probe", 5) == 0) {
            u->probe = 1;
        } else if (sscanf(line, "run %lf %zu", &h, &n) == 2) {
        } else if (line[0] != '\n' && line[0] != '#') {
            fprintf(stderr, "bad plan line: %s", line);
            return 2;
        }
    }
    fclose(plan);
    if (nu == 0 || h <= 0.0) {
        fprintf(stderr, "plan: expected at least one fmu and a run line\n");
        return 2;
    }
    printf("python-in-process-before-load: %s\n",
           dlsym(RTLD_DEFAULT, "Py_IsInitialized") ? "yes" : "no");
    for (size_t i = 0; i < nu; ++i) {
        Unit *u = &units[i];
        u->lib = dlopen(u->binary, RTLD_NOW | RTLD_LOCAL);
        if (u->lib == NULL) {
            fprintf(stderr, "%s: cannot load %s: %s\n", u->name, u->binary, dlerror());
            return 3;
        }
        u->get = (GetF64Fn)sym(u, "fmi3GetFloat64");
        u->set = (SetF64Fn)sym(u, "fmi3SetFloat64");
        if (u->me) {
            u->c = ((InstantiateMEFn)sym(u, "fmi3InstantiateModelExchange"))(
                u->name, u->token, u->resources, false, true, u, logger);
        } else {
            u->c = ((InstantiateCSFn)sym(u, "fmi3InstantiateCoSimulation"))(
                u->name, u->token, u->resources, false, true, false, false, NULL, 0, u, logger,
                NULL);
        }
        if (u->c == NULL) {
            fprintf(stderr, "%s: fmi3Instantiate%s returned NULL\n", u->name,
                    u->me ? "ModelExchange" : "CoSimulation");
            return 3;
        }
        if (u->probe) {
            probe(u);
            return 0;
        }
        if (u->np)
            check(u, "fmi3SetFloat64 (parameters)", u->set(u->c, u->pvr, u->np, u->pval, u->np));
        check(u, "fmi3EnterInitializationMode",
              ((EnterInitFn)sym(u, "fmi3EnterInitializationMode"))(u->c, false, 0.0, 0.0, true,
                                                                    h * (double)n));
        inputs(u, 0.0);
        check(u, "fmi3ExitInitializationMode",
              ((ModeFn)sym(u, "fmi3ExitInitializationMode"))(u->c));
        if (u->me) {
            u->set_time = (SetTimeFn)sym(u, "fmi3SetTime");
            u->set_states = (SetArrayFn)sym(u, "fmi3SetContinuousStates");
            u->derivatives = (ArrayFn)sym(u, "fmi3GetContinuousStateDerivatives");
            check(u, "fmi3EnterContinuousTimeMode",
                  ((ModeFn)sym(u, "fmi3EnterContinuousTimeMode"))(u->c));
            check(u, "fmi3GetNumberOfContinuousStates",
                  ((CountFn)sym(u, "fmi3GetNumberOfContinuousStates"))(u->c, &u->nx));
            if (u->nx > MAXV)
                return 2;
            check(u, "fmi3GetContinuousStates",
                  ((ArrayFn)sym(u, "fmi3GetContinuousStates"))(u->c, u->x, u->nx));
        } else {
            u->step = (DoStepFn)sym(u, "fmi3DoStep");
        }
    }
    for (size_t k = 0;; ++k) {
        double t = (double)k * h; /* the integer grid */
        printf("%.17g", t);
        for (size_t i = 0; i < nu; ++i) {
            Unit *u = &units[i];
            double out[MAXV];
            if (u->me) {
                check(u, "fmi3SetTime", u->set_time(u->c, t));
                inputs(u, t);
                if (u->nx)
                    check(u, "fmi3SetContinuousStates", u->set_states(u->c, u->x, u->nx));
            }
            if (u->no)
                check(u, "fmi3GetFloat64", u->get(u->c, u->ovr, u->no, out, u->no));
            for (size_t j = 0; j < u->no; ++j)
                printf(" %.17g", out[j]);
        }
        printf("\n");
        if (k == n)
            break;
        for (size_t i = 0; i < nu; ++i) {
            Unit *u = &units[i];
            bool event = false, terminate = false, early = false;
            double last = 0.0;
            if (u->me) {
                if (u->nx)
                    check(u, "fmi3GetContinuousStateDerivatives",
                          u->derivatives(u->c, u->dx, u->nx));
                for (size_t j = 0; j < u->nx; ++j)
                    u->x[j] += h * u->dx[j];
            } else {
                inputs(u, t);
                check(u, "fmi3DoStep", u->step(u->c, t, h, true, &event, &terminate, &early,
                                               &last));
            }
        }
    }
    for (size_t i = 0; i < nu; ++i) {
        check(&units[i], "fmi3Terminate", ((ModeFn)sym(&units[i], "fmi3Terminate"))(units[i].c));
        ((FreeFn)sym(&units[i], "fmi3FreeInstance"))(units[i].c);
    }
    /* the libraries stay loaded: an embedded Python must not be unloaded */
    return 0;
}
