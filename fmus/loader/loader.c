/* asmc-cosim's FMU loader: the binary an FMI host loads, in front of pythonfmu's unmodified one.

   pythonfmu's binary borrows the interpreter of the process that loads it: it is not linked to
   libpython, so a C or C++ host cannot even load it, and Python's extension modules (numpy, math)
   need libpython's symbols in the global scope.  This loader, compiled by fmus/build.py into
   binaries/<platform>/<modelIdentifier>.so, exports every FMI function of its FMI version and:

   - on the first instantiate, finds Python: in a process that already has one (fmpy, ecospy, our
     master) it adds nothing; otherwise it loads a libpython with global symbol visibility (the one
     named by $ASMC_COSIM_LIBPYTHON, else the one of the Python that built the FMU, else the newest
     libpython3.X the dynamic loader finds) and initialises it without signal handlers, as the
     Python executable that belongs to that library (so its prefix and site-packages are that
     Python's, whatever the host's PATH: the building Python, venv included, or e.g. /usr/bin/python3.11
     for /usr/lib/x86_64-linux-gnu/libpython3.11.so.1.0);
   - then loads pythonfmu's binary from beside itself and forwards every call to it unchanged;
   - refuses to instantiate, with one message through the host's logger, when no libpython,
     numpy, or the FMU's resources can be found, or when the GUID (instantiation token) passed is
     not this FMU's;
   - keeps pythonfmu's binary from corrupting the heap at process exit.  pythonfmu keeps its
     interpreter state in a namespace-scope std::shared_ptr; at exit (or dlclose) the C++ runtime
     destroys that shared_ptr first, and the library's __attribute__((destructor)) then assigns
     nullptr to the destroyed object, releasing the freed control block a second time.  The loader
     registers an exit handler after pythonfmu's binary is loaded, so it runs before that
     destructor, and empties the shared_ptr through pythonfmu's exported finalizePythonInterpreter;
     both later destructors then see an empty pointer.  Both binaries are pinned (RTLD_NODELETE)
     so that this happens once, at exit, whatever the host unloads.

   The Python that the loader initialises is never finalised: numpy does not survive a second
   initialisation, and hosts may instantiate again after freeing every instance.

   loader_config.h (generated per FMU) defines LOADER_FMI_VERSION, LOADER_MODEL, LOADER_TOKEN,
   LOADER_REAL_BINARY, LOADER_BUILDER_LIBPYTHON and LOADER_BUILDER_PYTHON. */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <limits.h>
#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/types.h>
#include <unistd.h>
#include <wchar.h>

#include "loader_config.h"

#if LOADER_FMI_VERSION == 2
#include "fmi2Functions.h"
#define FORWARDED "fmi2_forwarded.inc"
#define FMI_ERROR fmi2Error
#define FMI_WARNING fmi2Warning
#else
#include "fmi3Functions.h"
#define FORWARDED "fmi3_forwarded.inc"
#define FMI_ERROR fmi3Error
#define FMI_WARNING fmi3Warning
#endif

#define LIBPYTHON_ENV "ASMC_COSIM_LIBPYTHON"
#define MESSAGE_SIZE 2048
#define PATH_SIZE 4096

/* --- the CPython functions the loader calls, looked up at run time (the loader is never linked
   to libpython, so one binary serves every Python 3 version) ------------------------------------ */
typedef struct PyObjectOpaque PyObject;
typedef int GilState; /* PyGILState_STATE, an enum */
#define PY_FILE_INPUT 257 /* Py_file_input */

static struct {
    void (*SetProgramName)(const wchar_t *); /* deprecated since 3.11, still in 3.14; optional */
    int (*IsInitialized)(void);
    void (*InitializeEx)(int);
    void *(*EvalSaveThread)(void);
    GilState (*GILStateEnsure)(void);
    void (*GILStateRelease)(GilState);
    PyObject *(*DictNew)(void);
    int (*DictSetItemString)(PyObject *, const char *, PyObject *);
    PyObject *(*DictGetItemString)(PyObject *, const char *);
    PyObject *(*EvalGetBuiltins)(void);
    PyObject *(*UnicodeFromString)(const char *);
    const char *(*UnicodeAsUTF8)(PyObject *);
    PyObject *(*RunStringFlags)(const char *, int, PyObject *, PyObject *, void *);
    void (*ErrClear)(void);
    void (*DecRef)(PyObject *);
} py;

static const struct { const char *name; void **slot; } PY_FUNCTIONS[] = {
    {"Py_IsInitialized", (void **)&py.IsInitialized},
    {"Py_InitializeEx", (void **)&py.InitializeEx},
    {"PyEval_SaveThread", (void **)&py.EvalSaveThread},
    {"PyGILState_Ensure", (void **)&py.GILStateEnsure},
    {"PyGILState_Release", (void **)&py.GILStateRelease},
    {"PyDict_New", (void **)&py.DictNew},
    {"PyDict_SetItemString", (void **)&py.DictSetItemString},
    {"PyDict_GetItemString", (void **)&py.DictGetItemString},
    {"PyEval_GetBuiltins", (void **)&py.EvalGetBuiltins},
    {"PyUnicode_FromString", (void **)&py.UnicodeFromString},
    {"PyUnicode_AsUTF8", (void **)&py.UnicodeAsUTF8},
    {"PyRun_StringFlags", (void **)&py.RunStringFlags},
    {"PyErr_Clear", (void **)&py.ErrClear},
    {"Py_DecRef", (void **)&py.DecRef},
};

/* --- what the one-time preparation found ---------------------------------------------------- */
static pthread_once_t prepared = PTHREAD_ONCE_INIT;
static char prepare_error[MESSAGE_SIZE]; /* why nothing can be instantiated here; empty if it can */
static char libpython_path[PATH_SIZE];   /* the libpython (or executable) that provides Python */
static int numpy_checked;                /* numpy imported once: no need to ask again */
static void (*finalize_python_interpreter)(void);

/* Pointers into pythonfmu's binary; NULL for functions it does not export (calls give Error). */
#define X(ret, name, params, args) static name##TYPE *real_##name;
#include FORWARDED
#undef X
#if LOADER_FMI_VERSION == 2
static fmi2InstantiateTYPE *real_fmi2Instantiate;
static fmi2FreeInstanceTYPE *real_fmi2FreeInstance;
static fmi2DoStepTYPE *real_fmi2DoStep; /* these five: fmi2_fast_path.inc */
static fmi2GetRealTYPE *real_fmi2GetReal;
static fmi2SetRealTYPE *real_fmi2SetReal;
static fmi2ResetTYPE *real_fmi2Reset;
static fmi2GetRealStatusTYPE *real_fmi2GetRealStatus;
#else
static fmi3InstantiateCoSimulationTYPE *real_fmi3InstantiateCoSimulation;
static fmi3FreeInstanceTYPE *real_fmi3FreeInstance;
static fmi3EnterInitializationModeTYPE *real_fmi3EnterInitializationMode;
static fmi3ResetTYPE *real_fmi3Reset;
static fmi3DoStepTYPE *real_fmi3DoStep;
#endif

__attribute__((format(printf, 1, 2))) static void set_error(const char *format, ...)
{
    va_list args;
    va_start(args, format);
    vsnprintf(prepare_error, sizeof prepare_error, format, args);
    va_end(args);
}

/* The loader's own file, as the dynamic loader knows it. */
static const char *own_path(void)
{
    Dl_info info;
    if (!dladdr((void *)&own_path, &info) || !info.dli_fname) return NULL;
    return info.dli_fname;
}

/* Where the running Python's symbols come from: its libpython, or a statically linked executable. */
static void note_libpython_path(void)
{
    Dl_info info;
    if (dladdr((void *)py.IsInitialized, &info) && info.dli_fname)
        snprintf(libpython_path, sizeof libpython_path, "%s", info.dli_fname);
}

/* Load a libpython into the global scope so that pythonfmu's binary and Python's extension modules
   resolve against it.  Order: $ASMC_COSIM_LIBPYTHON (no fallback when set), the building Python's,
   the newest libpython3.X that the dynamic loader finds. */
static int load_libpython(void)
{
    const char *chosen = getenv(LIBPYTHON_ENV);
    char name[64];
    if (chosen && *chosen) {
        if (dlopen(chosen, RTLD_NOW | RTLD_GLOBAL)) return 0;
        set_error(LIBPYTHON_ENV "=%s cannot be loaded (%s): set it to the path of a libpython3.X.so.1.0 whose "
                  "Python has numpy", chosen, dlerror());
        return -1;
    }
    if (LOADER_BUILDER_LIBPYTHON[0] && access(LOADER_BUILDER_LIBPYTHON, R_OK) == 0
        && dlopen(LOADER_BUILDER_LIBPYTHON, RTLD_NOW | RTLD_GLOBAL))
        return 0;
    for (int minor = 40; minor >= 8; --minor) {
        snprintf(name, sizeof name, "libpython3.%d.so.1.0", minor);
        if (dlopen(name, RTLD_NOW | RTLD_GLOBAL)) return 0;
    }
    set_error("no libpython found: " LIBPYTHON_ENV " is not set, the Python that built this FMU (%s) is not on "
              "this machine, and the dynamic loader finds no libpython3.X.so.1.0. Install one (Debian: package "
              "libpython3.11) with numpy for it, or set " LIBPYTHON_ENV " to its path",
              LOADER_BUILDER_LIBPYTHON[0] ? LOADER_BUILDER_LIBPYTHON : "unknown");
    return -1;
}

/* Run Python statements in a fresh namespace that holds the given str variables, under the GIL.
   The statements leave a str in `result`: empty for success, else what went wrong. */
static void run_python(const char *code, const char *const names[], const char *const values[], int count,
                       char *result, size_t size)
{
    GilState gil = py.GILStateEnsure();
    PyObject *globals = py.DictNew();
    snprintf(result, size, "the loader's Python check could not run");
    if (globals && py.DictSetItemString(globals, "__builtins__", py.EvalGetBuiltins()) == 0) {
        for (int i = 0; i < count; ++i) {
            PyObject *value = py.UnicodeFromString(values[i]);
            if (value) {
                py.DictSetItemString(globals, names[i], value);
                py.DecRef(value);
            }
        }
        PyObject *done = py.RunStringFlags(code, PY_FILE_INPUT, globals, globals, NULL);
        PyObject *text = done ? py.DictGetItemString(globals, "result") : NULL;
        const char *utf8 = text ? py.UnicodeAsUTF8(text) : NULL;
        if (utf8) snprintf(result, size, "%s", utf8);
        if (done) py.DecRef(done);
    }
    py.ErrClear();
    if (globals) py.DecRef(globals);
    py.GILStateRelease(gil);
}

static const char IMPORT_NUMPY[] =
    "try:\n"
    "    import numpy\n"
    "    result = ''\n"
    "except BaseException as error:\n"
    "    result = '%s: %s' % (type(error).__name__, error)\n";

/* pythonfmu puts the resources folder at the front of sys.path on every instantiate and never
   removes it; keep the front entry and drop its repeats, so sys.path does not grow per instance. */
static const char DROP_REPEATED_FRONT_PATH[] =
    "import sys\n"
    "try:\n"
    "    front = sys.path[0]\n"
    "    sys.path[1:] = [entry for entry in sys.path[1:] if entry != front]\n"
    "except Exception:\n"
    "    pass\n"
    "result = ''\n";

static int same_file(const char *a, const char *b)
{
    char real_a[PATH_MAX], real_b[PATH_MAX];
    return a[0] && b[0] && realpath(a, real_a) && realpath(b, real_b) && strcmp(real_a, real_b) == 0;
}

/* The Python executable that belongs to a libpython: the building one (venv included) for the
   building Python's library, else python3.X in ../bin or ../../bin of the library's folder
   (pyenv and python.org builds; Debian's multiarch folder).  0 when none exists: Python then
   searches PATH, as any embedded Python does. */
static int python_of(const char *library, wchar_t *program, size_t size)
{
    char candidate[PATH_SIZE], folder[PATH_SIZE];
    const char *name = strrchr(library, '/');
    int minor = -1;
    if (same_file(library, LOADER_BUILDER_LIBPYTHON) && access(LOADER_BUILDER_PYTHON, X_OK) == 0) {
        snprintf(candidate, sizeof candidate, "%s", LOADER_BUILDER_PYTHON);
    } else {
        if (!name || sscanf(name, "/libpython3.%d", &minor) != 1) return 0;
        snprintf(folder, sizeof folder, "%.*s", (int)(name - library), library);
        snprintf(candidate, sizeof candidate, "%s/../bin/python3.%d", folder, minor);
        if (access(candidate, X_OK) != 0)
            snprintf(candidate, sizeof candidate, "%s/../../bin/python3.%d", folder, minor);
        if (access(candidate, X_OK) != 0) return 0;
    }
    return mbstowcs(program, candidate, size) != (size_t)-1;
}


static void call_finalize_python_interpreter(void)
{
    if (finalize_python_interpreter) finalize_python_interpreter();
}

static void prepare(void)
{
    char real_path[PATH_SIZE];
    const char *self = own_path();
    py.IsInitialized = (int (*)(void))dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    if (!py.IsInitialized) {
        if (load_libpython() != 0) return;
    }
    for (size_t i = 0; i < sizeof PY_FUNCTIONS / sizeof PY_FUNCTIONS[0]; ++i) {
        *PY_FUNCTIONS[i].slot = dlsym(RTLD_DEFAULT, PY_FUNCTIONS[i].name);
        if (!*PY_FUNCTIONS[i].slot) {
            set_error("the Python in this process has no %s: it is not CPython 3", PY_FUNCTIONS[i].name);
            return;
        }
    }
    note_libpython_path();
    if (!py.IsInitialized()) {
        static wchar_t program[PATH_SIZE];
        py.SetProgramName = (void (*)(const wchar_t *))dlsym(RTLD_DEFAULT, "Py_SetProgramName");
        if (py.SetProgramName && python_of(libpython_path, program, PATH_SIZE)) py.SetProgramName(program);
        py.InitializeEx(0); /* 0: the host keeps its own signal handlers */
        py.EvalSaveThread(); /* release the GIL: pythonfmu takes it for every call */
    }

    if (!self) {
        set_error("the loader cannot find its own file (dladdr failed)");
        return;
    }
    snprintf(real_path, sizeof real_path, "%s", self);
    char *slash = strrchr(real_path, '/');
    size_t folder = slash ? (size_t)(slash - real_path + 1) : 0;
    snprintf(real_path + folder, sizeof real_path - folder, "%s", LOADER_REAL_BINARY);
    void *real = dlopen(real_path, RTLD_NOW | RTLD_LOCAL | RTLD_NODELETE);
    if (!real) {
        set_error("pythonfmu's binary %s cannot be loaded: %s", real_path, dlerror());
        return;
    }
#define X(ret, name, params, args) real_##name = (name##TYPE *)dlsym(real, #name);
#include FORWARDED
#undef X
#if LOADER_FMI_VERSION == 2
    real_fmi2Instantiate = (fmi2InstantiateTYPE *)dlsym(real, "fmi2Instantiate");
    real_fmi2FreeInstance = (fmi2FreeInstanceTYPE *)dlsym(real, "fmi2FreeInstance");
    real_fmi2DoStep = (fmi2DoStepTYPE *)dlsym(real, "fmi2DoStep");
    real_fmi2GetReal = (fmi2GetRealTYPE *)dlsym(real, "fmi2GetReal");
    real_fmi2SetReal = (fmi2SetRealTYPE *)dlsym(real, "fmi2SetReal");
    real_fmi2Reset = (fmi2ResetTYPE *)dlsym(real, "fmi2Reset");
    real_fmi2GetRealStatus = (fmi2GetRealStatusTYPE *)dlsym(real, "fmi2GetRealStatus");
    if (!real_fmi2Instantiate || !real_fmi2FreeInstance) {
#else
    real_fmi3InstantiateCoSimulation = (fmi3InstantiateCoSimulationTYPE *)dlsym(real, "fmi3InstantiateCoSimulation");
    real_fmi3FreeInstance = (fmi3FreeInstanceTYPE *)dlsym(real, "fmi3FreeInstance");
    real_fmi3EnterInitializationMode = (fmi3EnterInitializationModeTYPE *)dlsym(real, "fmi3EnterInitializationMode");
    real_fmi3Reset = (fmi3ResetTYPE *)dlsym(real, "fmi3Reset");
    real_fmi3DoStep = (fmi3DoStepTYPE *)dlsym(real, "fmi3DoStep");
    if (!real_fmi3InstantiateCoSimulation || !real_fmi3FreeInstance) {
#endif
        set_error("%s does not export the FMI %s instantiate and free functions", real_path,
                  LOADER_FMI_VERSION == 2 ? "2.0" : "3.0");
        return;
    }
    /* Registered after pythonfmu's binary registered its static destructor: runs before it. */
    finalize_python_interpreter = (void (*)(void))dlsym(real, "finalizePythonInterpreter");
    atexit(call_finalize_python_interpreter);
    dlopen(self, RTLD_NOW | RTLD_NOLOAD | RTLD_NODELETE); /* our exit handler must outlive dlclose */
}

/* The resources folder named by an FMI 2.0 file URI (file:///p, file://localhost/p, file:/p),
   percent-decoded, or a plain path as FMI 3.0 passes it. */
static void resources_folder(const char *location, char *out, size_t size)
{
    const char *p = location;
    size_t n = 0;
    int uri = strncmp(p, "file:", 5) == 0;
    if (strncmp(p, "file://localhost/", 17) == 0) p += 16;
    else if (strncmp(p, "file://", 7) == 0) p += 7;
    else if (uri) p += 5;
    for (; *p && n + 1 < size; ++p) {
        unsigned int byte;
        if (uri && p[0] == '%' && p[1] && p[2] && sscanf(p + 1, "%2x", &byte) == 1) {
            out[n++] = (char)byte;
            p += 2;
        } else {
            out[n++] = *p;
        }
    }
    out[n] = '\0';
}

/* Why this FMU cannot be instantiated with these arguments (written to why), or 0 if it can. */
static int refuse(const char *token, const char *token_name, const char *resources, char *why, size_t size)
{
    char folder[PATH_SIZE], marker[PATH_SIZE + 32];
    pthread_once(&prepared, prepare);
    if (prepare_error[0]) {
        snprintf(why, size, "%s", prepare_error);
        return 1;
    }
    if (!token || strcmp(token, LOADER_TOKEN) != 0) {
        snprintf(why, size, "the %s passed to instantiate (%s) is not this FMU's (%s): the host read the "
                 "modelDescription.xml of another build of " LOADER_MODEL, token_name, token ? token : "NULL",
                 LOADER_TOKEN);
        return 1;
    }
    if (!resources || !*resources) {
        snprintf(why, size, "no resources location was passed to instantiate: pass the extracted FMU's "
                 "resources folder");
        return 1;
    }
    resources_folder(resources, folder, sizeof folder);
    snprintf(marker, sizeof marker, "%s%sslavemodule.txt", folder,
             folder[0] && folder[strlen(folder) - 1] == '/' ? "" : "/");
    if (access(marker, R_OK) != 0) {
        snprintf(why, size, "the FMU's resources are not at %s (from the resources location %s): pass the "
                 "extracted FMU's resources folder", folder, resources);
        return 1;
    }
    if (!numpy_checked) {
        char result[MESSAGE_SIZE];
        run_python(IMPORT_NUMPY, NULL, NULL, 0, result, sizeof result);
        if (result[0]) {
            snprintf(why, size, "numpy cannot be imported by the Python in %s (%s): install numpy for that "
                     "Python, or set PYTHONPATH to a site-packages folder with numpy for its version, or set "
                     LIBPYTHON_ENV " to a libpython whose Python has numpy", libpython_path, result);
            return 1;
        }
        numpy_checked = 1;
    }
    return 0;
}

static void forget_repeated_resources_path(void)
{
    char result[MESSAGE_SIZE];
    run_python(DROP_REPEATED_FRONT_PATH, NULL, NULL, 0, result, sizeof result);
}

/* --- statuses that tell the truth --------------------------------------------------------------------
   pythonfmu can return only OK, Discard and Fatal from Python: our models refuse a forbidden call by
   logging it at Error status and returning OK.  The loader gives pythonfmu a logger of its own, which
   notes an Error-status message on this thread, and each forwarded call that logged one while returning
   OK or Warning returns Error, as the FMI standard asks.  So that this does not depend on the host's
   loggingOn, pythonfmu always logs to the loader; the loader passes a message on to the host when it is
   at Error or Fatal status (every host sees an error, as in the Reference FMUs), or when the host asked
   for debug logging and for the message's category. */
static __thread int error_logged; /* an Error-status message was logged during the current call */

#define MAX_CATEGORIES 16
#define CATEGORY_SIZE 64

typedef struct Wrapped {
    void *instance;       /* pythonfmu's instance: the host's handle */
    int host_logging;     /* the host's loggingOn (fmiXSetDebugLogging changes it) */
    size_t n_categories;  /* the host's categories: 0 = all */
    char categories[MAX_CATEGORIES][CATEGORY_SIZE];
#if LOADER_FMI_VERSION == 2
    fmi2CallbackFunctions host;  /* as the host passed them */
    fmi2CallbackFunctions ours;  /* what pythonfmu gets: the loader's logger, this record as environment */
    /* The fast path (fmi2_fast_path.inc): the Python slave and what it calls, or all NULL. */
    PyObject *slave, *do_step, *get_real, *set_real, *messages;
    double last_successful_time; /* for fmi2GetRealStatus, as pythonfmu keeps it: NaN before any step */
#else
    fmi3InstanceEnvironment host_environment;
    fmi3LogMessageCallback host_log;
    fmi3IntermediateUpdateCallback host_intermediate_update;
    int stop_time_defined; /* pythonfmu3 drops the stopTime of fmi3EnterInitializationMode: the loader keeps it */
    double stop_time;
#endif
    char name[256]; /* the instance name, for the loader's own messages */
    struct Wrapped *next;
} Wrapped;

static Wrapped *wrapped_instances;
static pthread_mutex_t wrapped_lock = PTHREAD_MUTEX_INITIALIZER;

static Wrapped *new_wrapped(int logging_on)
{
    Wrapped *w = calloc(1, sizeof *w);
    if (w) w->host_logging = logging_on;
    return w;
}

static void keep_wrapped(Wrapped *w, void *instance)
{
    w->instance = instance;
    pthread_mutex_lock(&wrapped_lock);
    w->next = wrapped_instances;
    wrapped_instances = w;
    pthread_mutex_unlock(&wrapped_lock);
}

/* The record of an instance (removed from the list when ``take``), or NULL. */
static Wrapped *find_wrapped(void *instance, int take)
{
    pthread_mutex_lock(&wrapped_lock);
    Wrapped **link = &wrapped_instances;
    while (*link && (*link)->instance != instance) link = &(*link)->next;
    Wrapped *found = *link;
    if (found && take) *link = found->next;
    pthread_mutex_unlock(&wrapped_lock);
    return found;
}

static void set_host_logging(Wrapped *w, int logging_on, size_t n, const char *const categories[])
{
    w->host_logging = logging_on;
    w->n_categories = 0;
    for (size_t i = 0; categories && i < n && i < MAX_CATEGORIES; ++i)
        if (categories[i]) snprintf(w->categories[w->n_categories++], CATEGORY_SIZE, "%s", categories[i]);
}

/* Whether the host wants a message: every Error and Fatal, the rest as its debug logging says. */
static int host_wants(const Wrapped *w, int status, const char *category)
{
    if (status >= FMI_ERROR) return 1;
    if (!w->host_logging) return 0;
    if (w->n_categories == 0) return 1;
    for (size_t i = 0; i < w->n_categories; ++i)
        if (category && strcmp(category, w->categories[i]) == 0) return 1;
    return 0;
}

#define FORWARD_STATUS(status) ((status) <= FMI_WARNING && error_logged ? FMI_ERROR : (status))

/* --- the FMI functions -------------------------------------------------------------------------- */
#define X(ret, name, params, args) \
    ret name params { \
        if (!real_##name) return FMI_ERROR; \
        error_logged = 0; \
        ret status = real_##name args; \
        return FORWARD_STATUS(status); \
    }
#include FORWARDED
#undef X

#if LOADER_FMI_VERSION == 2

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

/* The host's logger takes a format string: the message goes as one with every % doubled. */
static void log_to_host(const fmi2CallbackFunctions *functions, fmi2String instanceName, fmi2Status status,
                        fmi2String category, const char *message)
{
    char escaped[2 * MESSAGE_SIZE];
    size_t n = 0;
    for (const char *p = message; *p && n + 2 < sizeof escaped; ++p) {
        if (*p == '%') escaped[n++] = '%';
        escaped[n++] = *p;
    }
    escaped[n] = '\0';
    functions->logger(functions->componentEnvironment, instanceName, status, category ? category : "", escaped);
}

static void log_refusal(const fmi2CallbackFunctions *functions, fmi2String instanceName, const char *message)
{
    if (functions && functions->logger)
        log_to_host(functions, instanceName ? instanceName : LOADER_MODEL, fmi2Error, "logStatusError", message);
    else
        fprintf(stderr, "%s: %s\n", instanceName ? instanceName : LOADER_MODEL, message);
}

/* The logger pythonfmu gets: note an error, pass the message on as the host asked. */
static void wrapped_logger(fmi2ComponentEnvironment environment, fmi2String instanceName, fmi2Status status,
                           fmi2String category, fmi2String message, ...)
{
    Wrapped *w = environment;
    if (status >= fmi2Error) error_logged = 1;
    if (!w || !w->host.logger || !host_wants(w, status, category)) return;
    char text[MESSAGE_SIZE];
    va_list args;
    va_start(args, message);
    vsnprintf(text, sizeof text, message ? message : "", args);
    va_end(args);
    log_to_host(&w->host, instanceName ? instanceName : LOADER_MODEL, status, category, text);
}

#include "fmi2_fast_path.inc"

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    char why[MESSAGE_SIZE];
    if (fmuType != fmi2CoSimulation) {
        log_refusal(functions, instanceName, LOADER_MODEL " is a co-simulation FMU: fmi2Instantiate was asked for "
                                             "model exchange");
        return NULL;
    }
    if (refuse(fmuGUID, "GUID", fmuResourceLocation, why, sizeof why)) {
        log_refusal(functions, instanceName, why);
        return NULL;
    }
    Wrapped *w = new_wrapped(loggingOn);
    if (!w) {
        log_refusal(functions, instanceName, "out of memory");
        return NULL;
    }
    if (functions) w->host = *functions;
    w->ours = w->host;
    w->ours.logger = wrapped_logger;
    w->ours.componentEnvironment = w;
    w->last_successful_time = NAN;
    snprintf(w->name, sizeof w->name, "%s", instanceName ? instanceName : LOADER_MODEL);
    prepare_fast_path();
    expect_handoff();
    error_logged = 0;
    fmi2Component instance = real_fmi2Instantiate(instanceName, fmuType, fmuGUID, fmuResourceLocation, &w->ours,
                                                  visible, fmi2True);
    forget_repeated_resources_path();
    if (instance) {
        keep_wrapped(w, instance);
        attach_fast_path(w);
    } else {
        drop_handoff();
        free(w);
    }
    return instance;
}

void fmi2FreeInstance(fmi2Component c)
{
    if (!c) return;
    Wrapped *w = find_wrapped(c, 1);
    if (w) detach_fast_path(w);
    if (real_fmi2FreeInstance) real_fmi2FreeInstance(c);
    free(w);
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    Wrapped *w = find_wrapped(c, 0);
    if (!w) return fmi2Error;
    set_host_logging(w, loggingOn, nCategories, categories);
    return fmi2OK; /* pythonfmu keeps logging everything to the loader */
}

/* pythonfmu 0.7.0 answers fmi2Terminated = true after every do_step that returned False, so a master that
 * follows the standard (fmpy) would take a refused step of our models for the end of the simulation and
 * report success.  Our models never end a simulation: a Discard from them is a refused step. */
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    if (!c || !value) return fmi2Error;
    if (s != fmi2Terminated) return fmi2Discard;  /* no other Boolean status is provided */
    *value = fmi2False;
    return fmi2OK;
}

#else

const char *fmi3GetVersion(void) { return fmi3Version; }

static void log_refusal(fmi3InstanceEnvironment environment, fmi3LogMessageCallback logMessage,
                        fmi3String instanceName, const char *message)
{
    if (logMessage)
        logMessage(environment, fmi3Error, "logStatusError", message);
    else
        fprintf(stderr, "%s: %s\n", instanceName ? instanceName : LOADER_MODEL, message);
}

/* The callbacks pythonfmu3 gets: note an error, pass the message on as the host asked. */
static void wrapped_log_message(fmi3InstanceEnvironment environment, fmi3Status status, fmi3String category,
                                fmi3String message)
{
    Wrapped *w = environment;
    if (status >= fmi3Error) error_logged = 1;
    if (w && w->host_log && host_wants(w, status, category)) w->host_log(w->host_environment, status, category,
                                                                         message);
}

static void wrapped_intermediate_update(fmi3InstanceEnvironment environment, fmi3Float64 time,
                                        fmi3Boolean setRequested, fmi3Boolean getAllowed, fmi3Boolean stepFinished,
                                        fmi3Boolean canReturnEarly, fmi3Boolean *earlyReturnRequested,
                                        fmi3Float64 *earlyReturnTime)
{
    Wrapped *w = environment;
    w->host_intermediate_update(w->host_environment, time, setRequested, getAllowed, stepFinished, canReturnEarly,
                                earlyReturnRequested, earlyReturnTime);
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate)
{
    char why[MESSAGE_SIZE];
    if (refuse(instantiationToken, "instantiation token", resourcePath, why, sizeof why)) {
        log_refusal(instanceEnvironment, logMessage, instanceName, why);
        return NULL;
    }
    Wrapped *w = new_wrapped(loggingOn);
    if (!w) {
        log_refusal(instanceEnvironment, logMessage, instanceName, "out of memory");
        return NULL;
    }
    w->host_environment = instanceEnvironment;
    w->host_log = logMessage;
    w->host_intermediate_update = intermediateUpdate;
    snprintf(w->name, sizeof w->name, "%s", instanceName ? instanceName : LOADER_MODEL);
    error_logged = 0;
    fmi3Instance instance = real_fmi3InstantiateCoSimulation(
        instanceName, instantiationToken, resourcePath, visible, fmi3True, eventModeUsed, earlyReturnAllowed,
        requiredIntermediateVariables, nRequiredIntermediateVariables, w, wrapped_log_message,
        intermediateUpdate ? wrapped_intermediate_update : NULL);
    forget_repeated_resources_path();
    if (instance)
        keep_wrapped(w, instance);
    else
        free(w);
    return instance;
}

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[])
{
    Wrapped *w = find_wrapped(instance, 0);
    if (!w) return fmi3Error;
    set_host_logging(w, loggingOn, nCategories, categories);
    return fmi3OK; /* pythonfmu3 keeps logging everything to the loader */
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage)
{
    (void)instantiationToken, (void)resourcePath, (void)visible, (void)loggingOn;
    log_refusal(instanceEnvironment, logMessage, instanceName, LOADER_MODEL " is a co-simulation FMU only");
    return NULL;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible,
                                               fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage,
                                               fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption)
{
    (void)instantiationToken, (void)resourcePath, (void)visible, (void)loggingOn;
    (void)clockUpdate, (void)lockPreemption, (void)unlockPreemption;
    log_refusal(instanceEnvironment, logMessage, instanceName, LOADER_MODEL " is a co-simulation FMU only");
    return NULL;
}

#define FORWARD(name, args) \
    if (!real_##name) return fmi3Error; \
    error_logged = 0; \
    fmi3Status status = real_##name args; \
    return FORWARD_STATUS(status)

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime)
{
    Wrapped *w = find_wrapped(instance, 0);
    if (w) {
        w->stop_time_defined = stopTimeDefined;
        w->stop_time = stopTime;
    }
    FORWARD(fmi3EnterInitializationMode, (instance, toleranceDefined, tolerance, startTime, stopTimeDefined,
                                          stopTime));
}

fmi3Status fmi3Reset(fmi3Instance instance)
{
    Wrapped *w = find_wrapped(instance, 0);
    if (w) w->stop_time_defined = 0;
    FORWARD(fmi3Reset, (instance));
}

/* A step past a defined stopTime is an Error (FMI 3.0, fmi3EnterInitializationMode), with the same relative
   tolerance as the models' own time checks (fmus/fmi/slave.py). */
fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn,
                      fmi3Float64 *lastSuccessfulTime)
{
    Wrapped *w = find_wrapped(instance, 0);
    if (w && w->stop_time_defined) {
        double end = currentCommunicationPoint + communicationStepSize, stop = w->stop_time;
        double scale = stop > 1.0 ? stop : (stop < -1.0 ? -stop : 1.0);
        if (end > stop + 1e-12 * scale) {
            char message[MESSAGE_SIZE];
            snprintf(message, sizeof message, "[%s] fmi3DoStep(currentCommunicationPoint=%.17g, "
                     "communicationStepSize=%.17g) refused: the step would end at %.17g, past stopTime %.17g",
                     w->name, currentCommunicationPoint, communicationStepSize, end, stop);
            if (w->host_log) w->host_log(w->host_environment, fmi3Error, "logStatusError", message);
            return fmi3Error;
        }
    }
    FORWARD(fmi3DoStep, (instance, currentCommunicationPoint, communicationStepSize, noSetFMUStatePriorToCurrentPoint,
                         eventHandlingNeeded, terminateSimulation, earlyReturn, lastSuccessfulTime));
}

void fmi3FreeInstance(fmi3Instance instance)
{
    if (!instance) return;
    if (real_fmi3FreeInstance) real_fmi3FreeInstance(instance);
    free(find_wrapped(instance, 1));
}

#endif
