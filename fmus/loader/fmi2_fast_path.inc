/* The loader's fast path for the calls of a co-simulation step (FMI 2.0): fmi2DoStep, fmi2GetReal and
   fmi2SetReal call our slave's do_step, get_real and set_real directly, under the GIL, instead of through
   pythonfmu's binary.  Included by loader.c, after the Wrapped record and the logging helpers.

   Why: per call, pythonfmu looks the method up by name, builds its arguments from a format string,
   and makes four Python strings to read its log queue, whether or not a message is queued.  That is
   most of the cost of a call that does little (a get of two outputs), and it is paid in every host.

   What it calls is exactly what pythonfmu calls: the same methods of the same Python object, with the
   same arguments (a list of int value references, a list of float values, two floats), so the FMU's
   behaviour is the same by construction; the Python slave holds every guard and the state machine.
   Like pythonfmu, it then passes the messages the call queued to the host (through the loader's logger,
   so that an Error-status message still makes the call return fmi2Error), and it answers
   fmi2GetRealStatus(fmi2LastSuccessfulTime) from the steps it took.  Unlike pythonfmu's, an exception
   raised by the slave leaves the Python object intact (pythonfmu 0.7.0 releases it, and objects it
   does not own, before returning fmi2Fatal): the call returns fmi2Fatal with the exception's type and
   text logged at Fatal status.

   How the loader gets the object: the module HANDOFF_MODULE, which the loader creates, holds a dict
   `created` keyed by thread identifier (not a threading.local: in a C host each PyGILState_Ensure of a
   thread without Python state makes a new, temporary thread state, and a threading.local would die with
   it).  Before pythonfmu's fmi2Instantiate (or fmi2Reset, which creates a new Python object) the loader
   puts None under its thread's key; our slaves' base class (fmus/fmi/slave.py) replaces that None by
   the new instance, and only then (so a plain build of our slaves, which has no loader, hands nothing
   over and leaks nothing); afterwards the loader takes the key out, on the same thread.  It checks that
   the object's instance_name is the one passed.  Any other slave (a plain pythonfmu one) hands nothing
   over, and its calls go to pythonfmu as before, as does every call of an instance whose fast path
   could not be set up.

   Messages: our slaves escape every % as %% because pythonfmu passes their text to the logger as a
   printf format; the fast path undoes that escape before the loader's logger escapes it for the host. */

#define HANDOFF_MODULE "asmc_cosim_loader_handoff"

typedef ssize_t PySsize; /* Py_ssize_t on every platform the loader supports */

/* The further CPython functions the fast path calls; the fast path is off when one is missing. */
static struct {
    PyObject *(*FloatFromDouble)(double);
    double (*FloatAsDouble)(PyObject *);
    PyObject *(*LongFromUnsignedLong)(unsigned long);
    long (*LongAsLong)(PyObject *);
    PyObject *(*ListNew)(PySsize);
    int (*ListSetItem)(PyObject *, PySsize, PyObject *);
    PyObject *(*ListGetItem)(PyObject *, PySsize);
    PySsize (*ListSize)(PyObject *);
    int (*ListSetSlice)(PyObject *, PySsize, PySsize, PyObject *);
    PyObject *(*CallFunctionObjArgs)(PyObject *, ...);
    PyObject *(*GetAttrString)(PyObject *, const char *);
    int (*SetAttrString)(PyObject *, const char *, PyObject *);
    int (*IsTrue)(PyObject *);
    PyObject *(*Str)(PyObject *);
    PyObject *(*ErrOccurred)(void);
    void (*ErrFetch)(PyObject **, PyObject **, PyObject **);
    void (*ErrNormalizeException)(PyObject **, PyObject **, PyObject **);
    PyObject *(*ImportAddModule)(const char *);
    PyObject *(*DictGetItemWithError)(PyObject *, PyObject *);
    int (*DictSetItem)(PyObject *, PyObject *, PyObject *);
    int (*DictDelItem)(PyObject *, PyObject *);
    unsigned long (*ThreadIdent)(void);
    void (*IncRef)(PyObject *);
} fast;

static const struct { const char *name; void **slot; } FAST_FUNCTIONS[] = {
    {"PyFloat_FromDouble", (void **)&fast.FloatFromDouble},
    {"PyFloat_AsDouble", (void **)&fast.FloatAsDouble},
    {"PyLong_FromUnsignedLong", (void **)&fast.LongFromUnsignedLong},
    {"PyLong_AsLong", (void **)&fast.LongAsLong},
    {"PyList_New", (void **)&fast.ListNew},
    {"PyList_SetItem", (void **)&fast.ListSetItem},
    {"PyList_GetItem", (void **)&fast.ListGetItem},
    {"PyList_Size", (void **)&fast.ListSize},
    {"PyList_SetSlice", (void **)&fast.ListSetSlice},
    {"PyObject_CallFunctionObjArgs", (void **)&fast.CallFunctionObjArgs},
    {"PyObject_GetAttrString", (void **)&fast.GetAttrString},
    {"PyObject_SetAttrString", (void **)&fast.SetAttrString},
    {"PyObject_IsTrue", (void **)&fast.IsTrue},
    {"PyObject_Str", (void **)&fast.Str},
    {"PyErr_Occurred", (void **)&fast.ErrOccurred},
    {"PyErr_Fetch", (void **)&fast.ErrFetch},
    {"PyErr_NormalizeException", (void **)&fast.ErrNormalizeException},
    {"PyImport_AddModule", (void **)&fast.ImportAddModule},
    {"PyDict_GetItemWithError", (void **)&fast.DictGetItemWithError},
    {"PyDict_SetItem", (void **)&fast.DictSetItem},
    {"PyDict_DelItem", (void **)&fast.DictDelItem},
    {"PyThread_get_thread_ident", (void **)&fast.ThreadIdent},
    {"Py_IncRef", (void **)&fast.IncRef},
};

static pthread_once_t fast_prepared = PTHREAD_ONCE_INIT;
static int fast_available; /* set once by prepare_fast_path */

/* Creates the hand-off module (once per process: every loader FMU of it shares the module; setdefault
   is one step under the GIL, so two loaders starting at once agree on one module). */
static const char MAKE_HANDOFF[] =
    "import sys, types\n"
    "handoff = types.ModuleType('" HANDOFF_MODULE "', 'asmc-cosim FMU loader: new slaves, by thread')\n"
    "handoff.created = {}\n"
    "sys.modules.setdefault('" HANDOFF_MODULE "', handoff)\n"
    "result = ''\n";

static void xdecref(PyObject *object)
{
    if (object) py.DecRef(object);
}

/* The hand-off dict (borrowed) and this thread's key (a new reference), or 0.  Under the GIL. */
static int handoff_entry(PyObject **created, PyObject **key)
{
    PyObject *module = fast.ImportAddModule(HANDOFF_MODULE); /* borrowed */
    *created = module ? fast.GetAttrString(module, "created") : NULL;
    if (*created) py.DecRef(*created); /* the module keeps it */
    *key = *created ? fast.LongFromUnsignedLong(fast.ThreadIdent()) : NULL;
    py.ErrClear();
    return *key != NULL;
}

/* Marks this thread as expecting a new slave (None under its key): the next one made here hands itself over. */
static void expect_handoff(void)
{
    PyObject *created, *key, *none = NULL;
    if (!fast_available) return;
    GilState gil = py.GILStateEnsure();
    if (handoff_entry(&created, &key)) {
        none = (PyObject *)dlsym(RTLD_DEFAULT, "_Py_NoneStruct");
        if (none) fast.DictSetItem(created, key, none);
        py.DecRef(key);
    }
    py.ErrClear();
    py.GILStateRelease(gil);
}

/* Takes this thread's entry out: the slave handed over (a new reference), or NULL.  Under the GIL. */
static PyObject *take_handoff(void)
{
    PyObject *created, *key, *slave = NULL;
    if (!handoff_entry(&created, &key)) return NULL;
    PyObject *entry = fast.DictGetItemWithError(created, key); /* borrowed */
    if (entry) {
        fast.IncRef(entry);
        fast.DictDelItem(created, key);
        if (entry != (PyObject *)dlsym(RTLD_DEFAULT, "_Py_NoneStruct")) slave = entry;
        else py.DecRef(entry);
    }
    py.DecRef(key);
    py.ErrClear();
    return slave;
}

/* Forgets this thread's entry (an instantiate that failed). */
static void drop_handoff(void)
{
    if (!fast_available) return;
    GilState gil = py.GILStateEnsure();
    xdecref(take_handoff());
    py.GILStateRelease(gil);
}

static void detach_fast_path(Wrapped *w)
{
    if (!w->slave) return;
    GilState gil = py.GILStateEnsure();
    xdecref(w->do_step), xdecref(w->get_real), xdecref(w->set_real), xdecref(w->messages), xdecref(w->slave);
    w->slave = w->do_step = w->get_real = w->set_real = w->messages = NULL;
    py.GILStateRelease(gil);
}

/* Takes the slave the last instantiate or reset of this thread handed over, if it is this instance's. */
static void attach_fast_path(Wrapped *w)
{
    if (!fast_available) return;
    GilState gil = py.GILStateEnsure();
    PyObject *slave = take_handoff();
    PyObject *name = slave ? fast.GetAttrString(slave, "instance_name") : NULL;
    const char *utf8 = name ? py.UnicodeAsUTF8(name) : NULL;
    if (utf8 && strcmp(utf8, w->name) == 0) {
        PyObject *queue_of = fast.GetAttrString(slave, "_get_log_queue");
        w->messages = queue_of ? fast.CallFunctionObjArgs(queue_of, NULL) : NULL;
        xdecref(queue_of);
        w->do_step = fast.GetAttrString(slave, "do_step");
        w->get_real = fast.GetAttrString(slave, "get_real");
        w->set_real = fast.GetAttrString(slave, "set_real");
        w->slave = slave;
        slave = NULL;
        if (!w->messages || fast.ListSize(w->messages) < 0 || !w->do_step || !w->get_real || !w->set_real)
            detach_fast_path(w); /* pythonfmu serves this instance */
    }
    xdecref(name);
    xdecref(slave);
    py.ErrClear();
    py.GILStateRelease(gil);
}

/* Once per process (pthread_once): whether this Python has every function of the fast path, and the
   hand-off module. */
static void find_fast_functions(void)
{
    char result[MESSAGE_SIZE];
    for (size_t i = 0; i < sizeof FAST_FUNCTIONS / sizeof FAST_FUNCTIONS[0]; ++i)
        if (!(*FAST_FUNCTIONS[i].slot = dlsym(RTLD_DEFAULT, FAST_FUNCTIONS[i].name))) return;
    if (!dlsym(RTLD_DEFAULT, "_Py_NoneStruct")) return;
    run_python(MAKE_HANDOFF, NULL, NULL, 0, result, sizeof result);
    fast_available = result[0] == '\0';
}

static void prepare_fast_path(void)
{
    pthread_once(&fast_prepared, find_fast_functions);
}

/* A message to the host, as the loader's logger passes pythonfmu's: noted if Error, filtered as asked. */
static void deliver(const Wrapped *w, fmi2Status status, const char *category, const char *message)
{
    if (status >= fmi2Error) error_logged = 1;
    if (w->host.logger && host_wants(w, status, category))
        log_to_host(&w->host, w->name, status, category, message);
}

static const char *text_of(PyObject *object, PyObject **keep)
{
    *keep = object ? fast.Str(object) : NULL;
    const char *utf8 = *keep ? py.UnicodeAsUTF8(*keep) : NULL;
    py.ErrClear();
    return utf8 ? utf8 : "";
}

/* The message as the host's printf-style logger would have printed it from pythonfmu: %% is %. */
static void unescape_percent(const char *text, char *out, size_t size)
{
    size_t n = 0;
    for (const char *p = text; *p && n + 1 < size; ++p) {
        out[n++] = *p;
        if (p[0] == '%' && p[1] == '%') ++p;
    }
    out[n] = '\0';
}

/* Passes the messages the slave queued during a call to the host, then empties the queue (as
   pythonfmu does after every call).  Under the GIL, with no exception set. */
static void flush_messages(const Wrapped *w)
{
    PySsize n = fast.ListSize(w->messages);
    for (PySsize i = 0; i < n; ++i) {
        PyObject *message = fast.ListGetItem(w->messages, i); /* borrowed */
        PyObject *status = message ? fast.GetAttrString(message, "status") : NULL;
        py.ErrClear();
        PyObject *text = message ? fast.GetAttrString(message, "msg") : NULL;
        py.ErrClear();
        PyObject *category = message ? fast.GetAttrString(message, "category") : NULL;
        py.ErrClear();
        long level = status ? fast.LongAsLong(status) : fmi2Error;
        py.ErrClear();
        PyObject *text_str, *category_str = NULL;
        char printed[MESSAGE_SIZE];
        unescape_percent(text_of(text, &text_str), printed, sizeof printed);
        /* None or "" is no category, as in pythonfmu */
        int named = category && fast.IsTrue(category) == 1;
        py.ErrClear();
        const char *category_utf8 = named ? text_of(category, &category_str) : "";
        deliver(w, level < fmi2OK || level > fmi2Pending ? fmi2Error : (fmi2Status)level, category_utf8, printed);
        xdecref(status), xdecref(text), xdecref(category), xdecref(text_str), xdecref(category_str);
    }
    if (n > 0) fast.ListSetSlice(w->messages, 0, n, NULL);
    py.ErrClear();
}

/* The call failed in Python: the queued messages, then the exception at Fatal status. */
static fmi2Status fatal_exception(const Wrapped *w, const char *call)
{
    PyObject *type = NULL, *value = NULL, *traceback = NULL;
    fast.ErrFetch(&type, &value, &traceback);
    if (type) fast.ErrNormalizeException(&type, &value, &traceback);
    PyObject *type_name = type ? fast.GetAttrString(type, "__name__") : NULL;
    PyObject *name_str, *value_str;
    const char *name_utf8 = text_of(type_name, &name_str);
    const char *value_utf8 = text_of(value, &value_str);
    char message[MESSAGE_SIZE];
    snprintf(message, sizeof message, "%s raised %s: %s", call, name_utf8[0] ? name_utf8 : "an exception", value_utf8);
    xdecref(type_name), xdecref(name_str), xdecref(value_str), xdecref(type), xdecref(value), xdecref(traceback);
    py.ErrClear();
    flush_messages(w);
    deliver(w, fmi2Fatal, "logStatusFatal", message);
    return fmi2Fatal;
}

/* The instance's record when its fast path is set up, else NULL. */
static Wrapped *fast_instance(fmi2Component c)
{
    Wrapped *w = c ? find_wrapped(c, 0) : NULL;
    return w && w->slave ? w : NULL;
}

/* A list of the value references as Python ints (a new reference), or NULL with an exception set. */
static PyObject *reference_list(const fmi2ValueReference vr[], size_t nvr)
{
    PyObject *list = fast.ListNew((PySsize)nvr);
    for (size_t i = 0; list && i < nvr; ++i) {
        PyObject *item = fast.LongFromUnsignedLong(vr[i]);
        if (!item || fast.ListSetItem(list, (PySsize)i, item) != 0) { /* SetItem steals item */
            py.DecRef(list);
            return NULL;
        }
    }
    return list;
}

static fmi2Status refuse_null_arrays(fmi2Component c, const char *call)
{
    Wrapped *w = find_wrapped(c, 0);
    char message[MESSAGE_SIZE];
    snprintf(message, sizeof message, "%s refused: a value reference or value array is NULL while nvr > 0", call);
    if (w) deliver(w, fmi2Error, "logStatusError", message);
    return fmi2Error;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    Wrapped *w = fast_instance(c);
    error_logged = 0;
    if (!w) {
        if (!real_fmi2DoStep) return fmi2Error;
        fmi2Status status = real_fmi2DoStep(c, currentCommunicationPoint, communicationStepSize,
                                            noSetFMUStatePriorToCurrentPoint);
        return FORWARD_STATUS(status);
    }
    fmi2Status status;
    GilState gil = py.GILStateEnsure();
    PyObject *time = fast.FloatFromDouble(currentCommunicationPoint);
    PyObject *step = fast.FloatFromDouble(communicationStepSize);
    PyObject *done = time && step ? fast.CallFunctionObjArgs(w->do_step, time, step, NULL) : NULL;
    int taken = done ? fast.IsTrue(done) : -1;
    xdecref(time), xdecref(step), xdecref(done);
    if (taken < 0) {
        status = fatal_exception(w, "fmi2DoStep");
    } else {
        /* As pythonfmu: a refused step ends where it began (a Python slave cannot say otherwise). */
        w->last_successful_time = taken ? currentCommunicationPoint + communicationStepSize
                                        : currentCommunicationPoint;
        status = taken ? fmi2OK : fmi2Discard;
        flush_messages(w);
    }
    py.GILStateRelease(gil);
    return FORWARD_STATUS(status);
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    Wrapped *w = fast_instance(c);
    error_logged = 0;
    if (!w) {
        if (!real_fmi2GetReal) return fmi2Error;
        fmi2Status status = real_fmi2GetReal(c, vr, nvr, value);
        return FORWARD_STATUS(status);
    }
    if (nvr > 0 && (!vr || !value)) return refuse_null_arrays(c, "fmi2GetReal");
    fmi2Status status = fmi2OK;
    GilState gil = py.GILStateEnsure();
    PyObject *references = reference_list(vr, nvr);
    PyObject *values = references ? fast.CallFunctionObjArgs(w->get_real, references, NULL) : NULL;
    PySsize count = values ? fast.ListSize(values) : -1;
    if (!values || count < 0) {
        status = fatal_exception(w, "fmi2GetReal");
    } else if ((size_t)count < nvr) {
        char message[MESSAGE_SIZE];
        snprintf(message, sizeof message, "fmi2GetReal: the slave returned %zd values for %zu value references",
                 (ssize_t)count, nvr);
        flush_messages(w);
        deliver(w, fmi2Fatal, "logStatusFatal", message);
        status = fmi2Fatal;
    } else {
        for (size_t i = 0; i < nvr; ++i) {
            double x = fast.FloatAsDouble(fast.ListGetItem(values, (PySsize)i));
            if (x == -1.0 && fast.ErrOccurred()) {
                status = fatal_exception(w, "fmi2GetReal");
                break;
            }
            value[i] = x;
        }
        if (status == fmi2OK) flush_messages(w);
    }
    xdecref(references), xdecref(values);
    py.GILStateRelease(gil);
    return FORWARD_STATUS(status);
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    Wrapped *w = fast_instance(c);
    error_logged = 0;
    if (!w) {
        if (!real_fmi2SetReal) return fmi2Error;
        fmi2Status status = real_fmi2SetReal(c, vr, nvr, value);
        return FORWARD_STATUS(status);
    }
    if (nvr > 0 && (!vr || !value)) return refuse_null_arrays(c, "fmi2SetReal");
    fmi2Status status = fmi2OK;
    GilState gil = py.GILStateEnsure();
    PyObject *references = reference_list(vr, nvr);
    PyObject *values = references ? fast.ListNew((PySsize)nvr) : NULL;
    for (size_t i = 0; values && i < nvr; ++i) {
        PyObject *item = fast.FloatFromDouble(value[i]);
        if (!item || fast.ListSetItem(values, (PySsize)i, item) != 0) {
            py.DecRef(values);
            values = NULL;
        }
    }
    PyObject *done = values ? fast.CallFunctionObjArgs(w->set_real, references, values, NULL) : NULL;
    if (!done)
        status = fatal_exception(w, "fmi2SetReal");
    else
        flush_messages(w);
    xdecref(references), xdecref(values), xdecref(done);
    py.GILStateRelease(gil);
    return FORWARD_STATUS(status);
}

/* pythonfmu re-creates the Python object on reset: the fast path takes the new one. */
fmi2Status fmi2Reset(fmi2Component c)
{
    Wrapped *w = c ? find_wrapped(c, 0) : NULL;
    if (!real_fmi2Reset) return fmi2Error;
    if (w) detach_fast_path(w);
    if (w) expect_handoff();
    error_logged = 0;
    fmi2Status status = real_fmi2Reset(c);
    if (w) attach_fast_path(w); /* takes this thread's entry out, whatever the reset did */
    return FORWARD_STATUS(status);
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    Wrapped *w = fast_instance(c);
    if (w && s == fmi2LastSuccessfulTime && value) {
        *value = w->last_successful_time;
        return fmi2OK;
    }
    if (!real_fmi2GetRealStatus) return fmi2Error;
    error_logged = 0;
    fmi2Status status = real_fmi2GetRealStatus(c, s, value);
    return FORWARD_STATUS(status);
}
