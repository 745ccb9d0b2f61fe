/*
 * fmi2_status_shim.c - FMI 2.0 Co-Simulation status shim for pythonfmu FMUs.
 *
 * Why this exists
 * ---------------
 * The prebuilt wrapper of pythonfmu 0.7.0 (libpythonfmu-export.so) maps every
 * Python exception to fmi2Fatal and a do_step() returning False to
 * fmi2Discard; it can never report fmi2Error.  fmi2Fatal kills the instance,
 * but a bad parameter or a diverging state is a *recoverable* error in FMI 2.0:
 * after fmi2Error the importer may still call fmi2Get*, fmi2SetFMUstate,
 * fmi2Reset, fmi2Terminate and fmi2FreeInstance.  In addition, pythonfmu drops
 * *all* log messages (even status-error ones) when the importer instantiates
 * with loggingOn = fmi2False, so the importer would not even learn why the FMU
 * failed.
 *
 * How it works
 * ------------
 * This library is installed as binaries/linux64/<modelIdentifier>.so and the
 * original pythonfmu wrapper is renamed to <modelIdentifier>_pythonfmu.so in
 * the same directory (see fmus/packaging/shim.py).  The shim exports the whole
 * FMI 2.0 CS API and forwards each call to the real wrapper ("the core"):
 *
 *   - The core is always instantiated with loggingOn = fmi2True, so every
 *     message of the Python slave reaches the shim's logger.  The shim
 *     filters them the way the importer asked for: status >= fmi2Warning is
 *     always forwarded, status fmi2OK only if the importer enabled logging.
 *   - Our Python slaves never raise.  To report an error they log a message
 *     with status fmi2Error (pythonfmu category "logStatusError") and return
 *     normally.  The shim logger notices that and the shim then turns the
 *     core's fmi2OK / fmi2Warning / fmi2Discard into fmi2Error.
 *   - After an fmi2Error the instance is "errored": fmi2DoStep and
 *     fmi2ExitInitializationMode refuse to run (return fmi2Error without
 *     calling the core) until fmi2Reset or fmi2SetFMUstate succeeds.
 *   - pythonfmu reports a do_step() returning False as fmi2Discard *and*
 *     fmi2Terminated = true: "stop", never "retry with a smaller step".  A
 *     slave that wants the step retried logs a message with status discard
 *     (category "logStatusDiscard") and returns False; the shim then answers
 *     fmi2GetBooleanStatus(fmi2Terminated) with false itself (and
 *     fmi2LastSuccessfulTime with the step's start), so the importer may roll
 *     back and retry.
 *
 * Design notes
 * ------------
 *   - Pure C99 + POSIX dlfcn; no FMI headers are needed, the few FMI 2.0 types
 *     used here are declared below (they are ABI-identical to the standard
 *     fmi2TypesPlatform.h / fmi2FunctionTypes.h).
 *   - No mutable global state but one flag (see "At process exit" below):
 *     every instance dlopen()s the core itself.  The dynamic loader
 *     reference-counts the library, so only the first fmi2Instantiate really
 *     loads it; this is thread-safe without locks.
 *   - The core is opened with RTLD_LOCAL, so its exported fmi2* symbols never
 *     interpose with the shim's identically named ones; the shim only reaches
 *     the core through dlsym() on the core's own handle.  (The core calls its
 *     own fmi2* functions directly, never through the PLT, so the reverse
 *     direction is safe as well.)
 *   - Shim-internal bookkeeping uses calloc/free; it never crosses the API.
 *
 * At process exit
 * ---------------
 * pythonfmu 0.7.0's core frees its interpreter state twice at exit() if it is
 * still loaded then: exit() first runs the C++ destructor of its global
 * std::shared_ptr<PyState>, then the loader's _dl_fini runs its
 * __attribute__((destructor)), which assigns nullptr to that destroyed
 * shared_ptr and so releases the freed control block a second time.  That is
 * a write into freed heap memory (valgrind: "Invalid read ... in
 * finalizePythonInterpreter ... inside a block of size 128 free'd").  When
 * glibc has put the block into a bin, the write lands on its list pointers
 * and the process aborts with "corrupted double-linked list" after it has done
 * all its work; otherwise it goes unnoticed.  (Unloaded before exit, the core
 * runs the two in the safe order.)
 *
 * A core is still loaded at exit if instances were never freed, and always
 * for the first pythonfmu core a process loads: the libstdc++ code it carries
 * has STB_GNU_UNIQUE symbols, and the object that first defines them is
 * marked NODELETE by the loader.
 *
 * Releasing the state first, through the core's own exported
 * finalizePythonInterpreter(), turns both into no-ops on a null pointer.
 * exit() runs atexit handlers in reverse order of registration, so a handler
 * registered right after the core was loaded runs before the core's
 * destructor.  The handler lives in the shim, so the shim must stay loaded as
 * long as its core: when the last instance has closed its handle on the core
 * and the core is still loaded, the shim makes itself NODELETE too (one small
 * library, once per process).  Otherwise it may be unloaded; its handler then
 * runs at that dlclose(), finds the core gone and does nothing.  It never
 * releases the state of a loaded core before exit, which for a C host would
 * finalize the interpreter pythonfmu started there.
 */

#define _GNU_SOURCE /* dladdr() and Dl_info are GNU extensions */

#include <dlfcn.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* ------------------------------------------------------------------------- */
/* Minimal FMI 2.0 declarations (ABI of fmi2TypesPlatform.h "default")         */
/* ------------------------------------------------------------------------- */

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

#define fmi2True 1
#define fmi2False 0

typedef enum {
    fmi2OK,
    fmi2Warning,
    fmi2Discard,
    fmi2Error,
    fmi2Fatal,
    fmi2Pending
} fmi2Status;

typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;

typedef enum {
    fmi2DoStepStatus,
    fmi2PendingStatus,
    fmi2LastSuccessfulTime,
    fmi2Terminated
} fmi2StatusKind;

typedef void (*fmi2CallbackLogger)(fmi2ComponentEnvironment componentEnvironment,
                                   fmi2String instanceName, fmi2Status status,
                                   fmi2String category, fmi2String message, ...);
typedef void *(*fmi2CallbackAllocateMemory)(size_t nobj, size_t size);
typedef void (*fmi2CallbackFreeMemory)(void *obj);
typedef void (*fmi2StepFinished)(fmi2ComponentEnvironment componentEnvironment,
                                 fmi2Status status);

typedef struct {
    fmi2CallbackLogger logger;
    fmi2CallbackAllocateMemory allocateMemory;
    fmi2CallbackFreeMemory freeMemory;
    fmi2StepFinished stepFinished;
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

/* Function types of the FMI 2.0 CS API (same names as fmi2FunctionTypes.h). */
typedef const char *fmi2GetTypesPlatformTYPE(void);
typedef const char *fmi2GetVersionTYPE(void);
typedef fmi2Status fmi2SetDebugLoggingTYPE(fmi2Component c, fmi2Boolean loggingOn,
                                           size_t nCategories, const fmi2String categories[]);
typedef fmi2Component fmi2InstantiateTYPE(fmi2String instanceName, fmi2Type fmuType,
                                          fmi2String fmuGUID, fmi2String fmuResourceLocation,
                                          const fmi2CallbackFunctions *functions,
                                          fmi2Boolean visible, fmi2Boolean loggingOn);
typedef void fmi2FreeInstanceTYPE(fmi2Component c);
typedef fmi2Status fmi2SetupExperimentTYPE(fmi2Component c, fmi2Boolean toleranceDefined,
                                           fmi2Real tolerance, fmi2Real startTime,
                                           fmi2Boolean stopTimeDefined, fmi2Real stopTime);
typedef fmi2Status fmi2EnterInitializationModeTYPE(fmi2Component c);
typedef fmi2Status fmi2ExitInitializationModeTYPE(fmi2Component c);
typedef fmi2Status fmi2TerminateTYPE(fmi2Component c);
typedef fmi2Status fmi2ResetTYPE(fmi2Component c);
typedef fmi2Status fmi2GetRealTYPE(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                   fmi2Real value[]);
typedef fmi2Status fmi2GetIntegerTYPE(fmi2Component c, const fmi2ValueReference vr[],
                                      size_t nvr, fmi2Integer value[]);
typedef fmi2Status fmi2GetBooleanTYPE(fmi2Component c, const fmi2ValueReference vr[],
                                      size_t nvr, fmi2Boolean value[]);
typedef fmi2Status fmi2GetStringTYPE(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                     fmi2String value[]);
typedef fmi2Status fmi2SetRealTYPE(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                   const fmi2Real value[]);
typedef fmi2Status fmi2SetIntegerTYPE(fmi2Component c, const fmi2ValueReference vr[],
                                      size_t nvr, const fmi2Integer value[]);
typedef fmi2Status fmi2SetBooleanTYPE(fmi2Component c, const fmi2ValueReference vr[],
                                      size_t nvr, const fmi2Boolean value[]);
typedef fmi2Status fmi2SetStringTYPE(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                     const fmi2String value[]);
typedef fmi2Status fmi2GetFMUstateTYPE(fmi2Component c, fmi2FMUstate *FMUstate);
typedef fmi2Status fmi2SetFMUstateTYPE(fmi2Component c, fmi2FMUstate FMUstate);
typedef fmi2Status fmi2FreeFMUstateTYPE(fmi2Component c, fmi2FMUstate *FMUstate);
typedef fmi2Status fmi2SerializedFMUstateSizeTYPE(fmi2Component c, fmi2FMUstate FMUstate,
                                                  size_t *size);
typedef fmi2Status fmi2SerializeFMUstateTYPE(fmi2Component c, fmi2FMUstate FMUstate,
                                             fmi2Byte serializedState[], size_t size);
typedef fmi2Status fmi2DeSerializeFMUstateTYPE(fmi2Component c, const fmi2Byte serializedState[],
                                               size_t size, fmi2FMUstate *FMUstate);
typedef fmi2Status fmi2GetDirectionalDerivativeTYPE(
    fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
    const fmi2ValueReference vKnown_ref[], size_t nKnown, const fmi2Real dvKnown[],
    fmi2Real dvUnknown[]);
typedef fmi2Status fmi2SetRealInputDerivativesTYPE(fmi2Component c, const fmi2ValueReference vr[],
                                                   size_t nvr, const fmi2Integer order[],
                                                   const fmi2Real value[]);
typedef fmi2Status fmi2GetRealOutputDerivativesTYPE(fmi2Component c,
                                                    const fmi2ValueReference vr[], size_t nvr,
                                                    const fmi2Integer order[], fmi2Real value[]);
typedef fmi2Status fmi2DoStepTYPE(fmi2Component c, fmi2Real currentCommunicationPoint,
                                  fmi2Real communicationStepSize,
                                  fmi2Boolean noSetFMUStatePriorToCurrentPoint);
typedef fmi2Status fmi2CancelStepTYPE(fmi2Component c);
typedef fmi2Status fmi2GetStatusTYPE(fmi2Component c, const fmi2StatusKind s, fmi2Status *value);
typedef fmi2Status fmi2GetRealStatusTYPE(fmi2Component c, const fmi2StatusKind s,
                                         fmi2Real *value);
typedef fmi2Status fmi2GetIntegerStatusTYPE(fmi2Component c, const fmi2StatusKind s,
                                            fmi2Integer *value);
typedef fmi2Status fmi2GetBooleanStatusTYPE(fmi2Component c, const fmi2StatusKind s,
                                            fmi2Boolean *value);
typedef fmi2Status fmi2GetStringStatusTYPE(fmi2Component c, const fmi2StatusKind s,
                                           fmi2String *value);

/*
 * Every API function the shim forwards to the core.  The X-macro generates
 * both the function-pointer table and the dlsym() loop, so the two can never
 * disagree.  fmi2GetTypesPlatform / fmi2GetVersion are answered by the shim
 * itself because importers call them before any instance (and core) exists.
 */
#define SHIM_CORE_FUNCTIONS(X)                                                                  \
    X(fmi2SetDebugLogging)                                                                      \
    X(fmi2Instantiate)                                                                          \
    X(fmi2FreeInstance)                                                                         \
    X(fmi2SetupExperiment)                                                                      \
    X(fmi2EnterInitializationMode)                                                              \
    X(fmi2ExitInitializationMode)                                                               \
    X(fmi2Terminate)                                                                            \
    X(fmi2Reset)                                                                                \
    X(fmi2GetReal)                                                                              \
    X(fmi2GetInteger)                                                                           \
    X(fmi2GetBoolean)                                                                           \
    X(fmi2GetString)                                                                            \
    X(fmi2SetReal)                                                                              \
    X(fmi2SetInteger)                                                                           \
    X(fmi2SetBoolean)                                                                           \
    X(fmi2SetString)                                                                            \
    X(fmi2GetFMUstate)                                                                          \
    X(fmi2SetFMUstate)                                                                          \
    X(fmi2FreeFMUstate)                                                                         \
    X(fmi2SerializedFMUstateSize)                                                               \
    X(fmi2SerializeFMUstate)                                                                    \
    X(fmi2DeSerializeFMUstate)                                                                  \
    X(fmi2GetDirectionalDerivative)                                                             \
    X(fmi2SetRealInputDerivatives)                                                              \
    X(fmi2GetRealOutputDerivatives)                                                             \
    X(fmi2DoStep)                                                                               \
    X(fmi2CancelStep)                                                                           \
    X(fmi2GetStatus)                                                                            \
    X(fmi2GetRealStatus)                                                                        \
    X(fmi2GetIntegerStatus)                                                                     \
    X(fmi2GetBooleanStatus)                                                                     \
    X(fmi2GetStringStatus)

/*
 * Prototypes of the exported API.  Declaring them with the TYPE typedefs makes
 * the compiler check every definition below against the FMI signature.
 */
#define SHIM_DECLARE(name) name##TYPE name;
fmi2GetTypesPlatformTYPE fmi2GetTypesPlatform;
fmi2GetVersionTYPE fmi2GetVersion;
SHIM_CORE_FUNCTIONS(SHIM_DECLARE)
#undef SHIM_DECLARE

/* ------------------------------------------------------------------------- */
/* Per-instance state                                                        */
/* ------------------------------------------------------------------------- */

/* Entry points of one dlopen()ed core plus the handle that keeps it loaded. */
typedef struct {
    void *handle;
#define SHIM_MEMBER(name) name##TYPE *name;
    SHIM_CORE_FUNCTIONS(SHIM_MEMBER)
#undef SHIM_MEMBER
} CoreApi;

typedef struct {
    CoreApi core_api;
    fmi2Component core; /* the pythonfmu instance */

    /* Copy of the importer's callbacks, so the shim does not depend on how
     * long the importer keeps its own struct alive. */
    fmi2CallbackFunctions importer;

    /* Callbacks handed to the core.  pythonfmu stores the *pointer*, so this
     * struct has to live exactly as long as the core instance: it is
     * embedded here and freed together with the instance. */
    fmi2CallbackFunctions to_core;

    char *instance_name; /* for the shim's own log messages */

    /* The importer's logging wish (fmi2Instantiate / fmi2SetDebugLogging).
     * It only filters fmi2OK messages; the core always logs everything. */
    fmi2Boolean logging_on;
    size_t n_categories; /* 0 = all categories */
    char **categories;

    int error_logged; /* a status >= fmi2Error message arrived during the current call */
    int discard_logged; /* a status fmi2Discard message arrived during the current call */
    int retry_discard;  /* the last fmi2DoStep was a retryable discard (see header) */
    fmi2Real step_start; /* currentCommunicationPoint of the last fmi2DoStep */
    int errored;      /* a call ended in fmi2Error/fmi2Fatal; cleared by Reset/SetFMUstate */
} ShimInstance;

/* ------------------------------------------------------------------------- */
/* Logging                                                                   */
/* ------------------------------------------------------------------------- */

static int category_enabled(const ShimInstance *inst, fmi2String category)
{
    size_t i;
    if (inst->n_categories == 0) {
        return 1;
    }
    for (i = 0; i < inst->n_categories; ++i) {
        /* pythonfmu declares "logAll" as "Log all messages". */
        if (strcmp(inst->categories[i], "logAll") == 0) {
            return 1;
        }
        if (category != NULL && strcmp(inst->categories[i], category) == 0) {
            return 1;
        }
    }
    return 0;
}

/* Should a message with this status/category reach the importer? */
static int should_forward(const ShimInstance *inst, fmi2Status status, fmi2String category)
{
    if (status >= fmi2Warning) {
        return 1; /* problems are always reported, whatever loggingOn says */
    }
    return inst->logging_on && category_enabled(inst, category);
}

/* Hand one finished message to the importer.  The FMI logger's `message` is
 * a printf format, so the text goes through "%s": a '%' in a Python message
 * (e.g. "SOC = 5 %") is then printed literally instead of reading garbage
 * varargs.  pythonfmu sometimes passes category NULL; importers get "". */
static void forward_message(const ShimInstance *inst, fmi2String instance_name,
                            fmi2Status status, fmi2String category, fmi2String text)
{
    if (inst->importer.logger == NULL) {
        return;
    }
    inst->importer.logger(inst->importer.componentEnvironment,
                          instance_name != NULL ? instance_name : "", status,
                          category != NULL ? category : "", "%s", text != NULL ? text : "");
}

/*
 * The logger the core sees.  pythonfmu calls it with the already formatted
 * message as the format argument and never passes varargs, so the text is
 * used verbatim (formatting it would misinterpret any '%').
 */
static void shim_logger(fmi2ComponentEnvironment env, fmi2String instanceName, fmi2Status status,
                        fmi2String category, fmi2String message, ...)
{
    ShimInstance *inst = (ShimInstance *)env;
    if (inst == NULL) {
        return;
    }
    if (status >= fmi2Error && status != fmi2Pending) {
        inst->error_logged = 1;
    }
    if (status == fmi2Discard) {
        inst->discard_logged = 1;
    }
    if (should_forward(inst, status, category)) {
        forward_message(inst, instanceName, status, category, message);
    }
}

/* printf-style logging of the shim's own messages (fmi2Error or fmi2Fatal). */
static void shim_log(const ShimInstance *inst, fmi2Status status, const char *fmt, ...)
{
    char buffer[2048];
    va_list args;
    const char *category = status == fmi2Fatal ? "logStatusFatal" : "logStatusError";

    va_start(args, fmt);
    vsnprintf(buffer, sizeof buffer, fmt, args);
    va_end(args);
    forward_message(inst, inst->instance_name, status, category, buffer);
}

/* ------------------------------------------------------------------------- */
/* Helpers                                                                   */
/* ------------------------------------------------------------------------- */

static char *copy_string(const char *s)
{
    size_t n;
    char *copy;
    if (s == NULL) {
        s = "";
    }
    n = strlen(s) + 1;
    copy = (char *)malloc(n);
    if (copy != NULL) {
        memcpy(copy, s, n);
    }
    return copy;
}

static void free_categories(ShimInstance *inst)
{
    size_t i;
    for (i = 0; i < inst->n_categories; ++i) {
        free(inst->categories[i]);
    }
    free(inst->categories);
    inst->categories = NULL;
    inst->n_categories = 0;
}

/* Handles on the core held by instances of this copy of the shim (see "At process exit"). */
static int core_handles = 0;
static void pin_shim_if_core_stays(void);

static void free_shim_instance(ShimInstance *inst)
{
    if (inst == NULL) {
        return;
    }
    if (inst->core_api.handle != NULL) {
        dlclose(inst->core_api.handle);
        if (__atomic_sub_fetch(&core_handles, 1, __ATOMIC_ACQ_REL) == 0) {
            pin_shim_if_core_stays();
        }
    }
    free_categories(inst);
    free(inst->instance_name);
    free(inst);
}

/*
 * Path of the real pythonfmu wrapper: "<dir of this library>/<stem>_pythonfmu.so".
 * dladdr() on one of our own functions tells where the loader found us, which
 * is binaries/linux64/ of the extracted FMU.  (dli_fname is the name the
 * importer passed to dlopen; importers use absolute paths, a relative one
 * would be resolved against the current working directory.)
 * Returns 0 on success, -1 (with a reason in `out`) on failure.
 */
static const char *shim_library_path(void)
{
    Dl_info info;
    /* Any address inside the shim will do; use this very function.  memcpy
     * avoids a function-to-object pointer cast. */
    const char *(*self_fn)(void) = shim_library_path;
    void *self_addr;
    memcpy(&self_addr, &self_fn, sizeof self_addr);
    if (dladdr(self_addr, &info) == 0) {
        return NULL;
    }
    return info.dli_fname; /* owned by the loader, valid while the shim is loaded */
}

static int core_library_path(char *out, size_t out_size)
{
    const char *self = shim_library_path();
    const char *slash;
    const char *dot;
    size_t dir_len;
    size_t stem_len;
    int n;

    if (self == NULL) {
        snprintf(out, out_size, "<unknown: dladdr failed to locate the shim library>");
        return -1;
    }
    slash = strrchr(self, '/');
    dir_len = slash != NULL ? (size_t)(slash - self) + 1 : 0; /* keeps the '/' */
    dot = strrchr(self + dir_len, '.');
    stem_len = dot != NULL ? (size_t)(dot - (self + dir_len)) : strlen(self + dir_len);

    n = snprintf(out, out_size, "%.*s%.*s_pythonfmu.so", (int)dir_len, self, (int)stem_len,
                 self + dir_len);
    if (n < 0 || (size_t)n >= out_size) {
        snprintf(out, out_size, "<path of %s too long>", self);
        return -1;
    }
    return 0;
}

/*
 * At exit, before the core's own destructors run: release its interpreter
 * state (see "At process exit" in the header).  Harmless while instances are
 * still alive (they hold their own reference to the state) and when the core
 * is not loaded or has no such function (another pythonfmu version).
 */
static void release_core_state_at_exit(void)
{
    char path[4096];
    void *handle;
    void *sym;
    void (*release)(void);

    if (core_library_path(path, sizeof path) != 0) {
        return;
    }
    handle = dlopen(path, RTLD_NOW | RTLD_LOCAL | RTLD_NOLOAD);
    if (handle == NULL) {
        return;
    }
    dlerror();
    sym = dlsym(handle, "finalizePythonInterpreter");
    if (sym != NULL) {
        memcpy(&release, &sym, sizeof sym);
        release();
    }
    dlclose(handle);
}

/* Set once this loaded copy of the shim has registered its exit handler. */
static int exit_handler_registered = 0;

/*
 * The last instance has closed its handle on the core: if the core stays loaded
 * (NODELETE, see "At process exit"), keep the shim and its exit handler too.
 */
static void pin_shim_if_core_stays(void)
{
    char path[4096];
    void *handle;
    const char *self = shim_library_path();

    if (self == NULL || core_library_path(path, sizeof path) != 0) {
        return;
    }
    handle = dlopen(path, RTLD_LAZY | RTLD_LOCAL | RTLD_NOLOAD);
    if (handle == NULL) {
        return; /* unloaded: it ran its destructors in the safe order */
    }
    dlclose(handle);
    /* Never closed: with RTLD_NODELETE the shim stays until exit. */
    dlopen(self, RTLD_LAZY | RTLD_LOCAL | RTLD_NOLOAD | RTLD_NODELETE);
}

/* dlopen the core and resolve all entry points; logs an fmi2Fatal on failure. */
static int load_core(ShimInstance *inst)
{
    char path[4096];
    void *handle;
    void *sym;

    if (core_library_path(path, sizeof path) != 0) {
        shim_log(inst, fmi2Fatal, "fmi2_status_shim: cannot locate the pythonfmu library: %s",
                 path);
        return -1;
    }
    handle = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (handle == NULL) {
        const char *err = dlerror();
        shim_log(inst, fmi2Fatal, "fmi2_status_shim: cannot load the pythonfmu library '%s': %s",
                 path, err != NULL ? err : "unknown dlopen error");
        return -1;
    }
    inst->core_api.handle = handle;
    __atomic_add_fetch(&core_handles, 1, __ATOMIC_ACQ_REL);
    /* After the core's first dlopen, so that exit() runs it before the core's destructors. */
    if (__atomic_exchange_n(&exit_handler_registered, 1, __ATOMIC_ACQ_REL) == 0) {
        atexit(release_core_state_at_exit);
    }

    /* dlsym returns void*; memcpy converts to a function pointer without the
     * object/function pointer cast that ISO C leaves undefined. */
#define SHIM_RESOLVE(name)                                                                      \
    dlerror();                                                                                  \
    sym = dlsym(handle, #name);                                                                 \
    if (sym == NULL) {                                                                          \
        const char *err = dlerror();                                                            \
        shim_log(inst, fmi2Fatal, "fmi2_status_shim: '%s' lacks %s: %s", path, #name,          \
                 err != NULL ? err : "symbol is NULL");                                         \
        return -1;                                                                              \
    }                                                                                           \
    memcpy(&inst->core_api.name, &sym, sizeof sym);
    SHIM_CORE_FUNCTIONS(SHIM_RESOLVE)
#undef SHIM_RESOLVE
    return 0;
}

/*
 * Start of every forwarded call: a NULL component cannot log anything, so it
 * just yields fmi2Error; otherwise forget errors logged by earlier calls.
 */
#define SHIM_ENTER(c)                                                                           \
    ShimInstance *inst = (ShimInstance *)(c);                                                   \
    if (inst == NULL || inst->core == NULL) {                                                   \
        return fmi2Error;                                                                       \
    }                                                                                           \
    inst->error_logged = 0;                                                                     \
    inst->discard_logged = 0

/*
 * End of every forwarded call: a status-error message turns a "successful"
 * core status into fmi2Error.  If `sticky`, an fmi2Error/fmi2Fatal result
 * also puts the instance into the error state (FMI 2.0: the simulation cannot
 * continue with this instance until it is reset or rolled back with
 * fmi2SetFMUstate).
 */
static fmi2Status shim_finish(ShimInstance *inst, fmi2Status status, int sticky)
{
    if (inst->error_logged &&
        (status == fmi2OK || status == fmi2Warning || status == fmi2Discard)) {
        status = fmi2Error;
    }
    inst->error_logged = 0;
    if (sticky && (status == fmi2Error || status == fmi2Fatal)) {
        inst->errored = 1;
    }
    return status;
}

/* Result of a call that runs the model (or could have changed it). */
static fmi2Status shim_result(ShimInstance *inst, fmi2Status status)
{
    return shim_finish(inst, status, 1);
}

/*
 * Result of a status inquiry (fmi2Get*Status).  pythonfmu answers most of
 * them with "not supported" + fmi2Error although nothing happened to the
 * model, and FMI 2.0 even suggests asking fmi2GetBooleanStatus(fmi2Terminated)
 * after an fmi2Discard.  Such a refusal must not lock the instance, so the
 * status is passed through without entering the error state.
 */
static fmi2Status shim_inquiry_result(ShimInstance *inst, fmi2Status status)
{
    return shim_finish(inst, status, 0);
}

/* Guard for calls that must not reach the core after an error. */
static int refuse_if_errored(const ShimInstance *inst, const char *function)
{
    if (!inst->errored) {
        return 0;
    }
    shim_log(inst, fmi2Error, "%s: instance is in error state; call fmi2Reset or fmi2SetFMUstate",
             function);
    return 1;
}

/*
 * File-system path of fmuResourceLocation ("file:///dir", "file://localhost/dir",
 * "file:/dir" or a plain path; %XX escapes decoded).  Returns 0 on success.
 */
static int resource_path(fmi2String location, char *out, size_t out_size)
{
    const char *s = location;
    size_t n = 0;
    if (s == NULL) {
        return -1;
    }
    if (strncmp(s, "file://localhost/", 17) == 0) {
        s += 16;
    } else if (strncmp(s, "file://", 7) == 0) {
        s += 7;
    } else if (strncmp(s, "file:", 5) == 0) {
        s += 5;
    }
    while (*s != '\0') {
        char c = *s++;
        if (c == '%' && s[0] != '\0' && s[1] != '\0') {
            char hex[3] = {s[0], s[1], '\0'};
            c = (char)strtol(hex, NULL, 16);
            s += 2;
        }
        if (n + 1 >= out_size) {
            return -1;
        }
        out[n++] = c;
    }
    while (n > 1 && out[n - 1] == '/') {
        --n; /* "resources/" and "resources" name the same folder */
    }
    out[n] = '\0';
    return 0;
}

static int is_readable_file(const char *path)
{
    FILE *f = fopen(path, "rb");
    if (f == NULL) {
        return 0;
    }
    fclose(f);
    return 1;
}

/*
 * pythonfmu's core reads the slave's module name from resources/slavemodule.txt and
 * imports it from resources/.  If either file is missing, the core crashes the
 * process (segmentation fault) instead of failing the instantiation, so the shim
 * checks both first and reports fmi2Error with a message naming the missing file.
 * Returns 0 if the slave can be imported as far as files go.
 */
static int check_slave_files(const ShimInstance *inst, fmi2String location)
{
    char dir[4096];
    char path[4608];
    char module[512];
    FILE *f;
    size_t len;

    if (resource_path(location, dir, sizeof dir) != 0) {
        shim_log(inst, fmi2Error,
                 "fmi2_status_shim: cannot import the Python slave: fmuResourceLocation '%s' "
                 "is not a usable file URI",
                 location != NULL ? location : "(null)");
        return -1;
    }
    snprintf(path, sizeof path, "%s/slavemodule.txt", dir);
    f = fopen(path, "r");
    if (f == NULL) {
        shim_log(inst, fmi2Error,
                 "fmi2_status_shim: cannot import the Python slave: %s is missing (is the "
                 "FMU's resources/ folder complete?)",
                 path);
        return -1;
    }
    module[0] = '\0';
    if (fgets(module, sizeof module, f) == NULL) {
        module[0] = '\0';
    }
    fclose(f);
    len = strcspn(module, "\r\n \t");
    module[len] = '\0';
    if (len == 0) {
        shim_log(inst, fmi2Error, "fmi2_status_shim: cannot import the Python slave: %s is empty",
                 path);
        return -1;
    }
    snprintf(path, sizeof path, "%s/%s.py", dir, module);
    if (is_readable_file(path)) {
        return 0;
    }
    snprintf(path, sizeof path, "%s/%s/__init__.py", dir, module);
    if (is_readable_file(path)) {
        return 0;
    }
    shim_log(inst, fmi2Error,
             "fmi2_status_shim: cannot import the Python slave: module '%s' (named in "
             "slavemodule.txt) is not in %s",
             module, dir);
    return -1;
}

/* ------------------------------------------------------------------------- */
/* FMI 2.0 API: inquiry, instantiation, logging                               */
/* ------------------------------------------------------------------------- */

const char *fmi2GetTypesPlatform(void)
{
    return "default";
}

const char *fmi2GetVersion(void)
{
    return "2.0";
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn)
{
    ShimInstance *inst = (ShimInstance *)calloc(1, sizeof *inst);
    if (inst == NULL) {
        if (functions != NULL && functions->logger != NULL) {
            functions->logger(functions->componentEnvironment,
                              instanceName != NULL ? instanceName : "", fmi2Fatal,
                              "logStatusFatal", "%s", "fmi2_status_shim: out of memory");
        }
        return NULL;
    }
    if (functions != NULL) {
        inst->importer = *functions;
    }
    inst->instance_name = copy_string(instanceName);
    inst->logging_on = loggingOn ? fmi2True : fmi2False;
    if (inst->instance_name == NULL) {
        shim_log(inst, fmi2Fatal, "fmi2_status_shim: out of memory");
        free_shim_instance(inst);
        return NULL;
    }

    if (check_slave_files(inst, fmuResourceLocation) != 0 || load_core(inst) != 0) {
        free_shim_instance(inst);
        return NULL;
    }

    /* The core logs into the shim; memory callbacks are passed through. */
    inst->to_core = inst->importer;
    inst->to_core.logger = shim_logger;
    inst->to_core.componentEnvironment = inst;

    /* Core logging is always on: the shim filters, pythonfmu must not. */
    inst->core = inst->core_api.fmi2Instantiate(instanceName, fmuType, fmuGUID,
                                                fmuResourceLocation, &inst->to_core, visible,
                                                fmi2True);
    if (inst->core == NULL) {
        /* The core has already reported why (forwarded as >= fmi2Warning). */
        free_shim_instance(inst);
        return NULL;
    }
    inst->core_api.fmi2SetDebugLogging(inst->core, fmi2True, 0, NULL);
    inst->error_logged = 0;
    return inst;
}

void fmi2FreeInstance(fmi2Component c)
{
    ShimInstance *inst = (ShimInstance *)c;
    if (inst == NULL) {
        return;
    }
    if (inst->core != NULL) {
        /* May still log (through inst), so inst is freed afterwards. */
        inst->core_api.fmi2FreeInstance(inst->core);
        inst->core = NULL;
    }
    free_shim_instance(inst);
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    size_t i;
    SHIM_ENTER(c);

    /* Record the importer's wish; it only filters fmi2OK messages. */
    free_categories(inst);
    inst->logging_on = loggingOn ? fmi2True : fmi2False;
    if (loggingOn && nCategories > 0 && categories != NULL) {
        inst->categories = (char **)calloc(nCategories, sizeof *inst->categories);
        if (inst->categories == NULL) {
            shim_log(inst, fmi2Error, "fmi2SetDebugLogging: out of memory");
            return shim_result(inst, fmi2Error);
        }
        for (i = 0; i < nCategories; ++i) {
            inst->categories[i] = copy_string(categories[i]);
            if (inst->categories[i] == NULL) {
                inst->n_categories = i;
                free_categories(inst);
                shim_log(inst, fmi2Error, "fmi2SetDebugLogging: out of memory");
                return shim_result(inst, fmi2Error);
            }
        }
        inst->n_categories = nCategories;
    }
    /* ... while the core keeps logging everything to the shim. */
    return shim_result(inst, inst->core_api.fmi2SetDebugLogging(inst->core, fmi2True, 0, NULL));
}

/* ------------------------------------------------------------------------- */
/* FMI 2.0 API: experiment life cycle                                        */
/* ------------------------------------------------------------------------- */

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined,
                               fmi2Real stopTime)
{
    SHIM_ENTER(c);
    return shim_result(inst, inst->core_api.fmi2SetupExperiment(inst->core, toleranceDefined,
                                                                tolerance, startTime,
                                                                stopTimeDefined, stopTime));
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    SHIM_ENTER(c);
    return shim_result(inst, inst->core_api.fmi2EnterInitializationMode(inst->core));
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    SHIM_ENTER(c);
    if (refuse_if_errored(inst, "fmi2ExitInitializationMode")) {
        return fmi2Error;
    }
    return shim_result(inst, inst->core_api.fmi2ExitInitializationMode(inst->core));
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    SHIM_ENTER(c);
    return shim_result(inst, inst->core_api.fmi2Terminate(inst->core));
}

fmi2Status fmi2Reset(fmi2Component c)
{
    fmi2Status status;
    SHIM_ENTER(c);
    status = shim_result(inst, inst->core_api.fmi2Reset(inst->core));
    if (status == fmi2OK || status == fmi2Warning) {
        inst->errored = 0; /* a fresh instance: stepping is allowed again */
    }
    return status;
}

/* ------------------------------------------------------------------------- */
/* FMI 2.0 API: variable access                                              */
/* ------------------------------------------------------------------------- */

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       fmi2Real value[])
{
    SHIM_ENTER(c);
    return shim_result(inst, inst->core_api.fmi2GetReal(inst->core, vr, nvr, value));
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[])
{
    SHIM_ENTER(c);
    return shim_result(inst, inst->core_api.fmi2GetInteger(inst->core, vr, nvr, value));
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Boolean value[])
{
    SHIM_ENTER(c);
    return shim_result(inst, inst->core_api.fmi2GetBoolean(inst->core, vr, nvr, value));
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[])
{
    SHIM_ENTER(c);
    return shim_result(inst, inst->core_api.fmi2GetString(inst->core, vr, nvr, value));
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[])
{
    SHIM_ENTER(c);
    return shim_result(inst, inst->core_api.fmi2SetReal(inst->core, vr, nvr, value));
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[])
{
    SHIM_ENTER(c);
    return shim_result(inst, inst->core_api.fmi2SetInteger(inst->core, vr, nvr, value));
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[])
{
    SHIM_ENTER(c);
    return shim_result(inst, inst->core_api.fmi2SetBoolean(inst->core, vr, nvr, value));
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[])
{
    SHIM_ENTER(c);
    return shim_result(inst, inst->core_api.fmi2SetString(inst->core, vr, nvr, value));
}

/* ------------------------------------------------------------------------- */
/* FMI 2.0 API: FMU state                                                    */
/* ------------------------------------------------------------------------- */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    SHIM_ENTER(c);
    return shim_result(inst, inst->core_api.fmi2GetFMUstate(inst->core, FMUstate));
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    fmi2Status status;
    SHIM_ENTER(c);
    status = shim_result(inst, inst->core_api.fmi2SetFMUstate(inst->core, FMUstate));
    if (status == fmi2OK || status == fmi2Warning) {
        inst->errored = 0; /* rolled back to a good state */
    }
    return status;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    SHIM_ENTER(c);
    return shim_result(inst, inst->core_api.fmi2FreeFMUstate(inst->core, FMUstate));
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size)
{
    SHIM_ENTER(c);
    return shim_result(inst, inst->core_api.fmi2SerializedFMUstateSize(inst->core, FMUstate, size));
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate,
                                 fmi2Byte serializedState[], size_t size)
{
    SHIM_ENTER(c);
    return shim_result(inst, inst->core_api.fmi2SerializeFMUstate(inst->core, FMUstate,
                                                                  serializedState, size));
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate)
{
    SHIM_ENTER(c);
    return shim_result(inst, inst->core_api.fmi2DeSerializeFMUstate(inst->core, serializedState,
                                                                    size, FMUstate));
}

/* ------------------------------------------------------------------------- */
/* FMI 2.0 API: derivatives (unsupported by pythonfmu; forwarded anyway)      */
/* ------------------------------------------------------------------------- */

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                        size_t nKnown, const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[])
{
    SHIM_ENTER(c);
    return shim_result(inst, inst->core_api.fmi2GetDirectionalDerivative(
                                 inst->core, vUnknown_ref, nUnknown, vKnown_ref, nKnown,
                                 dvKnown, dvUnknown));
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    SHIM_ENTER(c);
    return shim_result(inst, inst->core_api.fmi2SetRealInputDerivatives(inst->core, vr, nvr,
                                                                        order, value));
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                        size_t nvr, const fmi2Integer order[], fmi2Real value[])
{
    SHIM_ENTER(c);
    return shim_result(inst, inst->core_api.fmi2GetRealOutputDerivatives(inst->core, vr, nvr,
                                                                         order, value));
}

/* ------------------------------------------------------------------------- */
/* FMI 2.0 API: stepping and status inquiry                                  */
/* ------------------------------------------------------------------------- */

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    SHIM_ENTER(c);
    if (refuse_if_errored(inst, "fmi2DoStep")) {
        return fmi2Error;
    }
    /* do_step() returning False makes the core answer fmi2Discard; together
     * with a logged status error that becomes fmi2Error in shim_result(), with
     * a logged status discard it is a discard to retry (not a termination). */
    fmi2Status status = shim_result(
        inst, inst->core_api.fmi2DoStep(inst->core, currentCommunicationPoint,
                                        communicationStepSize, noSetFMUStatePriorToCurrentPoint));
    inst->retry_discard = status == fmi2Discard && inst->discard_logged;
    inst->step_start = currentCommunicationPoint;
    return status;
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    SHIM_ENTER(c);
    return shim_result(inst, inst->core_api.fmi2CancelStep(inst->core));
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    SHIM_ENTER(c);
    return shim_inquiry_result(inst, inst->core_api.fmi2GetStatus(inst->core, s, value));
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    SHIM_ENTER(c);
    if (inst->retry_discard && s == fmi2LastSuccessfulTime && value != NULL) {
        *value = inst->step_start;
        return fmi2OK;
    }
    return shim_inquiry_result(inst, inst->core_api.fmi2GetRealStatus(inst->core, s, value));
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
{
    SHIM_ENTER(c);
    return shim_inquiry_result(inst, inst->core_api.fmi2GetIntegerStatus(inst->core, s, value));
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    SHIM_ENTER(c);
    if (inst->retry_discard && s == fmi2Terminated && value != NULL) {
        *value = fmi2False;
        return fmi2OK;
    }
    return shim_inquiry_result(inst, inst->core_api.fmi2GetBooleanStatus(inst->core, s, value));
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{
    SHIM_ENTER(c);
    return shim_inquiry_result(inst, inst->core_api.fmi2GetStringStatus(inst->core, s, value));
}
