/*
 * fmi2_host.c - a minimal non-Python FMI 2.0 Co-Simulation host.
 *
 * It proves that the cranking FMUs run in a plain C process (no Python host
 * interpreter), the way a C/C++ importer (a simulator, a HIL rig, OMSimulator,
 * libcosim, ...) loads them.  tests/test_c_host.py compiles it with gcc and
 * compares its output with the same FMU run in-process by fmpy.
 *
 * Usage:
 *   fmi2_host FMU_DIR MODEL_IDENTIFIER GUID N_STEPS STEP_SIZE OUT_VRS [VR=VALUE ...]
 *
 *   FMU_DIR           folder of an extracted FMU (holds modelDescription.xml)
 *   MODEL_IDENTIFIER  CoSimulation modelIdentifier: loads
 *                     FMU_DIR/binaries/linux64/MODEL_IDENTIFIER.so
 *   GUID              the guid attribute of modelDescription.xml
 *   N_STEPS           number of fmi2DoStep calls (>= 0)
 *   STEP_SIZE         communication step size h [s] (> 0); start time is 0
 *   OUT_VRS           comma-separated value references to print, e.g. "1,2,3"
 *   VR=VALUE          fmi2SetReal(VR, VALUE) in initialization mode (inputs and
 *                     parameters); inputs stay at that value for the whole run
 *
 * Call sequence: fmi2Instantiate (resource location file://FMU_DIR/resources,
 * loggingOn = fmi2True, logger printing to stderr) -> fmi2SetupExperiment(0)
 * -> fmi2EnterInitializationMode -> fmi2SetReal(VR=VALUE ...) ->
 * fmi2ExitInitializationMode -> N_STEPS x (fmi2DoStep(t, h), fmi2GetReal) ->
 * fmi2Terminate -> fmi2FreeInstance.
 *
 * Output (stdout): one CSV line "time,v1,v2,..." after initialization (t = 0)
 * and one after every step (t = i*h), numbers printed with %.17g so that they
 * read back bit for bit.  All diagnostics go to stderr.
 *
 * Exit status: 0 on success; 1 bad command line; otherwise the FMI status
 * (2 = fmi2Discard, 3 = fmi2Error, 4 = fmi2Fatal, 5 = fmi2Pending) of the first
 * call that returned more than fmi2Warning, after a message naming the call on
 * stderr; EXIT_LOAD_FAILED (9) if the library or a function could not be
 * loaded or fmi2Instantiate returned NULL.
 *
 * The resource location is built by plain concatenation, without
 * percent-encoding: the pythonfmu wrapper strips "file://" and uses the rest
 * as a path (a folder name with spaces works when passed literally).
 *
 * C99 + POSIX/XSI (dlopen, realpath); no FMI headers are needed.
 */

#define _XOPEN_SOURCE 700 /* realpath() is XSI; also gives POSIX.1-2008 */

#include <dlfcn.h>
#include <errno.h>
#include <limits.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* ---- FMI 2.0 types (ABI of fmi2TypesPlatform.h / fmi2FunctionTypes.h) ---- */

typedef void *fmi2Component;
typedef void *fmi2ComponentEnvironment;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Boolean;
typedef const char *fmi2String;

typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;

/* Exit status when nothing could be called (distinct from every fmi2Status value). */
#define EXIT_LOAD_FAILED 9
typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;

typedef void (*fmi2CallbackLogger)(fmi2ComponentEnvironment, fmi2String instanceName,
                                   fmi2Status status, fmi2String category, fmi2String message,
                                   ...);
typedef struct {
    fmi2CallbackLogger logger;
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(fmi2ComponentEnvironment, fmi2Status);
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

typedef const char *GetVersionFn(void);
typedef fmi2Component InstantiateFn(fmi2String, fmi2Type, fmi2String, fmi2String,
                                    const fmi2CallbackFunctions *, fmi2Boolean, fmi2Boolean);
typedef void FreeInstanceFn(fmi2Component);
typedef fmi2Status SetupExperimentFn(fmi2Component, fmi2Boolean, fmi2Real, fmi2Real, fmi2Boolean,
                                     fmi2Real);
typedef fmi2Status ComponentFn(fmi2Component);
typedef fmi2Status RealArrayFn(fmi2Component, const fmi2ValueReference[], size_t, fmi2Real[]);
typedef fmi2Status SetRealFn(fmi2Component, const fmi2ValueReference[], size_t,
                             const fmi2Real[]);
typedef fmi2Status DoStepFn(fmi2Component, fmi2Real, fmi2Real, fmi2Boolean);

typedef struct {
    GetVersionFn *getVersion;
    InstantiateFn *instantiate;
    FreeInstanceFn *freeInstance;
    SetupExperimentFn *setupExperiment;
    ComponentFn *enterInitializationMode;
    ComponentFn *exitInitializationMode;
    ComponentFn *terminate;
    SetRealFn *setReal;
    RealArrayFn *getReal;
    DoStepFn *doStep;
} Api;

static const char *status_name(int status)
{
    static const char *names[] = {"fmi2OK",    "fmi2Warning", "fmi2Discard",
                                  "fmi2Error", "fmi2Fatal",   "fmi2Pending"};
    return status >= 0 && status <= 5 ? names[status] : "unknown status";
}

/* The importer's logger: the message is a printf format (FMI 2.0, 2.1.5). */
static void host_logger(fmi2ComponentEnvironment env, fmi2String instanceName, fmi2Status status,
                        fmi2String category, fmi2String message, ...)
{
    va_list args;
    (void)env;
    fprintf(stderr, "[%s] %s (%s): ", status_name((int)status),
            instanceName != NULL ? instanceName : "?", category != NULL ? category : "");
    va_start(args, message);
    vfprintf(stderr, message != NULL ? message : "", args);
    va_end(args);
    fputc('\n', stderr);
}

/* dlsym into a function pointer without an object-to-function pointer cast. */
static int resolve(void *handle, const char *name, void *out_fn, size_t fn_size)
{
    void *sym;
    dlerror();
    sym = dlsym(handle, name);
    if (sym == NULL) {
        const char *err = dlerror();
        fprintf(stderr, "fmi2_host: cannot resolve %s: %s\n", name,
                err != NULL ? err : "symbol is NULL");
        return -1;
    }
    memcpy(out_fn, &sym, fn_size);
    return 0;
}

static int parse_double(const char *text, double *out)
{
    char *end;
    errno = 0;
    *out = strtod(text, &end);
    return errno == 0 && end != text && *end == '\0' ? 0 : -1;
}

static int parse_vr(const char *text, char **end, fmi2ValueReference *out)
{
    unsigned long value;
    errno = 0;
    value = strtoul(text, end, 10);
    if (errno != 0 || *end == text || value > 0xFFFFFFFFul) {
        return -1;
    }
    *out = (fmi2ValueReference)value;
    return 0;
}

/* "1,2,3" -> array of value references; returns the count or -1. */
static long parse_vr_list(const char *text, fmi2ValueReference **out)
{
    size_t n = 1, i = 0;
    const char *p;
    char *end;
    for (p = text; *p != '\0'; ++p) {
        n += *p == ',';
    }
    *out = (fmi2ValueReference *)calloc(n, sizeof **out);
    if (*out == NULL) {
        return -1;
    }
    p = text;
    while (i < n) {
        if (parse_vr(p, &end, &(*out)[i]) != 0 || (*end != ',' && *end != '\0')) {
            return -1;
        }
        ++i;
        p = end + 1;
    }
    return (long)n;
}

static void usage(void)
{
    fprintf(stderr, "usage: fmi2_host FMU_DIR MODEL_IDENTIFIER GUID N_STEPS STEP_SIZE OUT_VRS "
                    "[VR=VALUE ...]\n");
}

static void print_row(double t, const fmi2Real *values, size_t n)
{
    size_t i;
    printf("%.17g", t);
    for (i = 0; i < n; ++i) {
        printf(",%.17g", values[i]);
    }
    putchar('\n');
}

/* A failed call: report it; free the instance unless it is fatal (then nothing may be called). */
static int fail(const Api *api, fmi2Component c, const char *call, fmi2Status status, double t)
{
    fprintf(stderr, "fmi2_host: %s returned %s (status %d) at t = %.17g\n", call,
            status_name((int)status), (int)status, t);
    if (status != fmi2Fatal && c != NULL) {
        api->freeInstance(c);
    }
    fflush(stdout);
    return (int)status;
}

int main(int argc, char **argv)
{
    char fmu_dir[PATH_MAX];
    char *library = NULL, *resources = NULL;
    const char *model_identifier, *guid;
    long n_steps, n_out, i;
    double step_size;
    fmi2ValueReference *out_vrs = NULL, *set_vrs = NULL;
    fmi2Real *set_values = NULL, *out_values = NULL;
    size_t n_set = 0;
    void *handle;
    Api api;
    fmi2CallbackFunctions callbacks = {host_logger, calloc, free, NULL, NULL};
    fmi2Component c;
    fmi2Status status;
    size_t len;
    char *end;

    if (argc < 7) {
        usage();
        return 1;
    }
    if (realpath(argv[1], fmu_dir) == NULL) {
        fprintf(stderr, "fmi2_host: FMU_DIR '%s': %s\n", argv[1], strerror(errno));
        return 1;
    }
    model_identifier = argv[2];
    guid = argv[3];
    errno = 0;
    n_steps = strtol(argv[4], &end, 10);
    if (errno != 0 || *end != '\0' || n_steps < 0) {
        fprintf(stderr, "fmi2_host: N_STEPS '%s' is not a non-negative integer\n", argv[4]);
        return 1;
    }
    if (parse_double(argv[5], &step_size) != 0 || !(step_size > 0.0)) {
        fprintf(stderr, "fmi2_host: STEP_SIZE '%s' is not a positive number\n", argv[5]);
        return 1;
    }
    n_out = parse_vr_list(argv[6], &out_vrs);
    if (n_out < 0) {
        fprintf(stderr, "fmi2_host: OUT_VRS '%s' is not a comma-separated list of value "
                        "references\n", argv[6]);
        return 1;
    }
    out_values = (fmi2Real *)calloc((size_t)n_out, sizeof *out_values);
    set_vrs = (fmi2ValueReference *)calloc((size_t)argc, sizeof *set_vrs);
    set_values = (fmi2Real *)calloc((size_t)argc, sizeof *set_values);
    if (out_values == NULL || set_vrs == NULL || set_values == NULL) {
        fprintf(stderr, "fmi2_host: out of memory\n");
        return 1;
    }
    for (i = 7; i < argc; ++i) {
        if (parse_vr(argv[i], &end, &set_vrs[n_set]) != 0 || *end != '=' ||
            parse_double(end + 1, &set_values[n_set]) != 0) {
            fprintf(stderr, "fmi2_host: '%s' is not VR=VALUE\n", argv[i]);
            return 1;
        }
        ++n_set;
    }

    len = strlen(fmu_dir) + strlen(model_identifier) + 64;
    library = (char *)malloc(len);
    resources = (char *)malloc(len);
    if (library == NULL || resources == NULL) {
        fprintf(stderr, "fmi2_host: out of memory\n");
        return 1;
    }
    snprintf(library, len, "%s/binaries/linux64/%s.so", fmu_dir, model_identifier);
    snprintf(resources, len, "file://%s/resources", fmu_dir);

    handle = dlopen(library, RTLD_NOW | RTLD_LOCAL);
    if (handle == NULL) {
        const char *err = dlerror();
        fprintf(stderr, "fmi2_host: cannot load %s: %s\n", library, err ? err : "unknown error");
        return EXIT_LOAD_FAILED;
    }
    if (resolve(handle, "fmi2GetVersion", &api.getVersion, sizeof api.getVersion) ||
        resolve(handle, "fmi2Instantiate", &api.instantiate, sizeof api.instantiate) ||
        resolve(handle, "fmi2FreeInstance", &api.freeInstance, sizeof api.freeInstance) ||
        resolve(handle, "fmi2SetupExperiment", &api.setupExperiment,
                sizeof api.setupExperiment) ||
        resolve(handle, "fmi2EnterInitializationMode", &api.enterInitializationMode,
                sizeof api.enterInitializationMode) ||
        resolve(handle, "fmi2ExitInitializationMode", &api.exitInitializationMode,
                sizeof api.exitInitializationMode) ||
        resolve(handle, "fmi2Terminate", &api.terminate, sizeof api.terminate) ||
        resolve(handle, "fmi2SetReal", &api.setReal, sizeof api.setReal) ||
        resolve(handle, "fmi2GetReal", &api.getReal, sizeof api.getReal) ||
        resolve(handle, "fmi2DoStep", &api.doStep, sizeof api.doStep)) {
        return EXIT_LOAD_FAILED;
    }
    if (strcmp(api.getVersion(), "2.0") != 0) {
        fprintf(stderr, "fmi2_host: %s reports FMI version '%s', not 2.0\n", library,
                api.getVersion());
        return EXIT_LOAD_FAILED;
    }

    c = api.instantiate(model_identifier, fmi2CoSimulation, guid, resources, &callbacks, 0, 1);
    if (c == NULL) {
        fprintf(stderr, "fmi2_host: fmi2Instantiate returned NULL for %s (resources %s); see "
                        "the log messages above\n", library, resources);
        return EXIT_LOAD_FAILED;
    }
    status = api.setupExperiment(c, 0, 0.0, 0.0, 0, 0.0);
    if (status > fmi2Warning) {
        return fail(&api, c, "fmi2SetupExperiment", status, 0.0);
    }
    status = api.enterInitializationMode(c);
    if (status > fmi2Warning) {
        return fail(&api, c, "fmi2EnterInitializationMode", status, 0.0);
    }
    if (n_set > 0) {
        status = api.setReal(c, set_vrs, n_set, set_values);
        if (status > fmi2Warning) {
            return fail(&api, c, "fmi2SetReal", status, 0.0);
        }
    }
    status = api.exitInitializationMode(c);
    if (status > fmi2Warning) {
        return fail(&api, c, "fmi2ExitInitializationMode", status, 0.0);
    }
    status = api.getReal(c, out_vrs, (size_t)n_out, out_values);
    if (status > fmi2Warning) {
        return fail(&api, c, "fmi2GetReal", status, 0.0);
    }
    print_row(0.0, out_values, (size_t)n_out);

    for (i = 0; i < n_steps; ++i) {
        /* t = i*h, not a running sum: the same grid as fmpy's simulate loop. */
        double t = (double)i * step_size;
        double t_next = (double)(i + 1) * step_size;
        status = api.doStep(c, t, t_next - t, 1);
        if (status > fmi2Warning) {
            return fail(&api, c, "fmi2DoStep", status, t);
        }
        status = api.getReal(c, out_vrs, (size_t)n_out, out_values);
        if (status > fmi2Warning) {
            return fail(&api, c, "fmi2GetReal", status, t_next);
        }
        print_row(t_next, out_values, (size_t)n_out);
    }

    status = api.terminate(c);
    if (status > fmi2Warning) {
        return fail(&api, c, "fmi2Terminate", status, (double)n_steps * step_size);
    }
    api.freeInstance(c);
    fflush(stdout);
    /* The library is deliberately not dlclose()d: unloading an embedded
     * interpreter's extension code at exit is a classic source of crashes. */
    free(library);
    free(resources);
    free(out_vrs);
    free(out_values);
    free(set_vrs);
    free(set_values);
    return 0;
}
