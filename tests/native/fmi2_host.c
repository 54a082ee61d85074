/*
 * A native FMI 2.0 co-simulation host for the tests: a C process with no Python in it that
 * loads FMU binaries the way FMIL-based tools do (dlopen with RTLD_NOW | RTLD_LOCAL) and runs
 * each instance through the state machine: instantiate (loggingOn, as FMIL tools do),
 * parameters, setupExperiment,
 * enter/exitInitializationMode, N doSteps on the grid t_k = k H with inputs set before each
 * step, getReal after initialisation and after every step, terminate, freeInstance.
 *
 * Usage: fmi2_host PLAN
 *
 * PLAN is a text file, one directive a line:
 *   fmu BINARY RESOURCE_URI GUID NAME   start an instance (the lines below belong to it)
 *   param VR VALUE                      fmi2SetReal of a parameter before setupExperiment
 *   iparam VR VALUE                     fmi2SetInteger of a parameter before setupExperiment
 *   input VR A B W                      input VR = A + B sin(W t_k), set before each doStep
 *   output VR                           record this Real
 *   run H N                             communication step [s] and number of steps
 *   misuse OUT PARAM INPUT              instead of the run: calls the FMI 2.0 co-simulation
 *                                       state machine forbids (output, fixed parameter and
 *                                       input value references given), printed as
 *                                       "misuse LABEL STATUS" on stdout, then exit 0
 *
 * Output (stdout): "python-in-process-before-load: yes|no", then one line per communication
 * point: t_k and every recorded output of every instance, in plan order, printed with %.17g.
 * Messages the FMUs log go to stderr as "[instance][category][status N] message", with "?"
 * for a NULL instance name or category.
 * Exit status: 0 on success, 3 if an FMI call failed, 2 on a bad plan.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef void *fmi2Component;
typedef unsigned int fmi2ValueReference;
typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef void (*Logger)(void *, const char *, fmi2Status, const char *, const char *, ...);
typedef struct {
    Logger logger;
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(void *, fmi2Status);
    void *componentEnvironment;
} Callbacks;

typedef fmi2Component (*InstantiateFn)(const char *, int, const char *, const char *,
                                       const Callbacks *, int, int);
typedef fmi2Status (*SetupFn)(fmi2Component, int, double, double, int, double);
typedef fmi2Status (*ModeFn)(fmi2Component);
typedef fmi2Status (*RealFn)(fmi2Component, const fmi2ValueReference *, size_t, double *);
typedef fmi2Status (*SetRealFn)(fmi2Component, const fmi2ValueReference *, size_t,
                                const double *);
typedef fmi2Status (*SetIntegerFn)(fmi2Component, const fmi2ValueReference *, size_t,
                                   const int *);
typedef fmi2Status (*DoStepFn)(fmi2Component, double, double, int);
typedef void (*FreeFn)(fmi2Component);

#define MAXV 64
#define MAXU 8

typedef struct {
    char binary[4096], uri[4096], guid[128], name[128];
    void *lib;
    fmi2Component c;
    InstantiateFn instantiate;
    SetupFn setup;
    ModeFn enter, exit_, terminate;
    RealFn get;
    SetRealFn set;
    SetIntegerFn set_integer;
    DoStepFn step;
    FreeFn free_;
    size_t np, nip, ni, no;
    int misuse;
    fmi2ValueReference mvr[3];
    fmi2ValueReference pvr[MAXV], ipvr[MAXV], ivr[MAXV], ovr[MAXV];
    int ipval[MAXV];
    double pval[MAXV], a[MAXV], b[MAXV], w[MAXV];
} Unit;

static void logger(void *env, const char *name, fmi2Status status, const char *category,
                   const char *message, ...) {
    va_list ap;
    (void)env;
    fprintf(stderr, "[%s][%s][status %d] ", name ? name : "?", category ? category : "?",
            (int)status);
    va_start(ap, message);
    vfprintf(stderr, message, ap);
    va_end(ap);
    fputc('\n', stderr);
}

#define SHOW(label, call) printf("misuse %s %d\n", label, (int)(call))

/* Forbidden calls, each with its status; a well-behaved FMU answers 3 (fmi2Error) and goes on. */
static void misuse(Unit *u, ModeFn reset) {
    const fmi2ValueReference bad = 9999;
    double x = 1.0, y[1];
    int k;
    fmi2Status (*get_integer)(fmi2Component, const fmi2ValueReference *, size_t, int *) =
        (fmi2Status(*)(fmi2Component, const fmi2ValueReference *, size_t, int *))dlsym(
            u->lib, "fmi2GetInteger");
    SHOW("setupExperiment", u->setup(u->c, 0, 0.0, 0.0, 0, 0.0));
    SHOW("enterInitializationMode", u->enter(u->c));
    for (k = 0; k < 6; ++k)
        SHOW("getReal-invalid-vr", u->get(u->c, &bad, 1, y));
    SHOW("getInteger-on-real", get_integer(u->c, &u->mvr[0], 1, &k));
    SHOW("getReal-null-array", u->get(u->c, NULL, 1, y));
    SHOW("reset", reset(u->c));
    SHOW("setupExperiment", u->setup(u->c, 0, 0.0, 0.0, 0, 0.0));
    SHOW("enterInitializationMode", u->enter(u->c));
    SHOW("doStep-in-initialization", u->step(u->c, 0.0, 1e-3, 1));
    SHOW("reset", reset(u->c));
    SHOW("setReal-output", u->set(u->c, &u->mvr[0], 1, &x));
    SHOW("reset", reset(u->c));
    SHOW("setupExperiment", u->setup(u->c, 0, 0.0, 0.0, 0, 0.0));
    SHOW("enterInitializationMode", u->enter(u->c));
    SHOW("exitInitializationMode", u->exit_(u->c));
    SHOW("setReal-fixed-parameter-stepping", u->set(u->c, &u->mvr[1], 1, &x));
    SHOW("reset", reset(u->c));
    SHOW("setupExperiment", u->setup(u->c, 0, 0.0, 0.0, 0, 0.0));
    SHOW("enterInitializationMode", u->enter(u->c));
    SHOW("exitInitializationMode", u->exit_(u->c));
    SHOW("setReal-input-stepping", u->set(u->c, &u->mvr[2], 1, &x));
    SHOW("doStep", u->step(u->c, 0.0, 1e-3, 1));
    SHOW("terminate", u->terminate(u->c));
    SHOW("doStep-after-terminate", u->step(u->c, 1e-3, 1e-3, 1));
    u->free_(u->c);
}

static void *sym(Unit *u, const char *name) {
    void *p = dlsym(u->lib, name);
    if (p == NULL) {
        fprintf(stderr, "%s: %s does not export %s\n", u->name, u->binary, name);
        exit(3);
    }
    return p;
}

static void check(const Unit *u, const char *what, fmi2Status s) {
    if (s > fmi2Warning) {
        fprintf(stderr, "%s: %s returned status %d\n", u->name, what, (int)s);
        exit(3);
    }
}

int main(int argc, char **argv) {
    Unit units[MAXU];
    size_t nu = 0, n = 0;
    double h = 0.0;
    char line[9000];
    FILE *plan;
    Callbacks cb = {logger, calloc, free, NULL, NULL};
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
        if (strncmp(line, "fmu ", 4) == 0 && nu < MAXU) {
            u = &units[nu++];
            if (sscanf(line + 4, "%4095s %4095s %127s %127s", u->binary, u->uri, u->guid,
                       u->name) != 4)
                return 2;
        } else if (u && sscanf(line, "iparam %u %lf", &vr, &v) == 2 && u->nip < MAXV) {
            u->ipvr[u->nip] = vr;
            u->ipval[u->nip++] = (int)v;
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
        } else if (u && sscanf(line, "misuse %u %u %u", &u->mvr[0], &u->mvr[1], &u->mvr[2]) ==
                            3) {
            u->misuse = 1;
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
        u->instantiate = (InstantiateFn)sym(u, "fmi2Instantiate");
        u->setup = (SetupFn)sym(u, "fmi2SetupExperiment");
        u->enter = (ModeFn)sym(u, "fmi2EnterInitializationMode");
        u->exit_ = (ModeFn)sym(u, "fmi2ExitInitializationMode");
        u->terminate = (ModeFn)sym(u, "fmi2Terminate");
        u->get = (RealFn)sym(u, "fmi2GetReal");
        u->set = (SetRealFn)sym(u, "fmi2SetReal");
        u->set_integer = (SetIntegerFn)sym(u, "fmi2SetInteger");
        u->step = (DoStepFn)sym(u, "fmi2DoStep");
        u->free_ = (FreeFn)sym(u, "fmi2FreeInstance");
        u->c = u->instantiate(u->name, 1 /* fmi2CoSimulation */, u->guid, u->uri, &cb, 0, 1);
        if (u->c == NULL) {
            fprintf(stderr, "%s: fmi2Instantiate returned NULL\n", u->name);
            return 3;
        }
        if (u->misuse) {
            misuse(u, (ModeFn)sym(u, "fmi2Reset"));
            return 0;
        }
        if (u->np)
            check(u, "fmi2SetReal (parameters)", u->set(u->c, u->pvr, u->np, u->pval));
        if (u->nip)
            check(u, "fmi2SetInteger (parameters)",
                  u->set_integer(u->c, u->ipvr, u->nip, u->ipval));
        check(u, "fmi2SetupExperiment", u->setup(u->c, 0, 0.0, 0.0, 1, h * (double)n));
        check(u, "fmi2EnterInitializationMode", u->enter(u->c));
        check(u, "fmi2ExitInitializationMode", u->exit_(u->c));
    }
    for (size_t k = 0;; ++k) {
        double t = (double)k * h; /* the integer grid */
        printf("%.17g", t);
        for (size_t i = 0; i < nu; ++i) {
            double out[MAXV];
            if (units[i].no)
                check(&units[i], "fmi2GetReal", units[i].get(units[i].c, units[i].ovr,
                                                             units[i].no, out));
            for (size_t j = 0; j < units[i].no; ++j)
                printf(" %.17g", out[j]);
        }
        printf("\n");
        if (k == n)
            break;
        for (size_t i = 0; i < nu; ++i) {
            Unit *u = &units[i];
            double in[MAXV];
            for (size_t j = 0; j < u->ni; ++j)
                in[j] = u->a[j] + u->b[j] * sin(u->w[j] * t);
            if (u->ni)
                check(u, "fmi2SetReal (inputs)", u->set(u->c, u->ivr, u->ni, in));
            check(u, "fmi2DoStep", u->step(u->c, t, h, 1));
        }
    }
    for (size_t i = 0; i < nu; ++i) {
        check(&units[i], "fmi2Terminate", units[i].terminate(units[i].c));
        units[i].free_(units[i].c);
    }
    /* the libraries stay loaded: an embedded Python must not be unloaded */
    return 0;
}
