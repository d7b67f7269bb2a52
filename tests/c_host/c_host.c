/* A minimal C host, loading FMUs the way C tools do: dlopen(RTLD_LOCAL), dlsym, the FMI calls.

   c_host [--dlclose] [--cycles N] [--libpython PATH] [--thread] VERSION STEPS STEP FMU...
     VERSION  2 or 3 (FMI version of every FMU given)
     FMU      DIR,MODEL_IDENTIFIER,TOKEN,INPUTS,OUTPUTS: the extracted FMU's folder, its model
              identifier, the GUID / instantiation token to pass, inputs as vr=value;vr=value (or -),
              outputs as vr;vr (or -)

   For each FMU in turn: instances a and b alive at once, each set up, initialised and stepped
   STEPS times with the inputs set before every step; a is reset and run again (run a2); both are
   terminated and freed; then instance c is created, run and freed (instantiate after the last
   free).  Every output is printed after every step as MODEL,RUN,STEP,TIME,VALUES... with 17
   significant digits.  --cycles N then instantiates and frees N/4 times to warm up and N more
   times, and prints the resident memory before and after those N (RSS_KIB,before,after).  --dlclose closes every library
   before exit, as some tools do.  --libpython PATH loads that library with
   global symbols first, as a tool that embeds Python does (without initialising it).  --thread (FMI 2.0)
   then does the whole sequence for each FMU again on a second thread, one that has never run Python, and
   prints THREAD_NULL_ARRAYS,MODEL,STATUS: the status of an fmi2GetReal with NULL arrays and nvr 1 made
   there (the loader's fast path refuses it with 3, Error; pythonfmu's binary would crash).  Exit codes: 0 all went well, 3 instantiate returned NULL,
   4 a call returned Error or Fatal, 2 bad usage or a library that cannot be loaded. */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2FunctionTypes.h"
#include "fmi3FunctionTypes.h"

#define MAX_VARS 64
#define MAX_FMUS 8

typedef struct {
    char dir[2048], model[256], token[256];
    unsigned int in_vr[MAX_VARS], out_vr[MAX_VARS];
    double in_value[MAX_VARS];
    size_t n_in, n_out;
    void *library;
} Fmu;

static int version, steps;
static double step_size;

static void log_fmi2(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                 fmi2String message, ...)
{
    (void)env;
    va_list args;
    va_start(args, message);
    printf("LOG %s %d %s: ", name ? name : "?", (int)status, category ? category : "");
    vprintf(message, args);
    printf("\n");
    va_end(args);
    fflush(stdout);
}

static void log_fmi3(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message)
{
    (void)env;
    printf("LOG - %d %s: %s\n", (int)status, category ? category : "", message);
    fflush(stdout);
}

static void *symbol(Fmu *fmu, const char *name)
{
    void *f = dlsym(fmu->library, name);
    if (!f) {
        fprintf(stderr, "%s: no %s\n", fmu->model, name);
        exit(2);
    }
    return f;
}

static void check(int status, const char *call)
{
    if (status >= 3) { /* Error or Fatal, in both versions */
        fprintf(stderr, "%s returned %d\n", call, status);
        exit(4);
    }
}

static size_t parse_list(char *text, unsigned int *vrs, double *values)
{
    size_t n = 0;
    if (strcmp(text, "-") == 0) return 0;
    for (char *item = strtok(text, ";"); item && n < MAX_VARS; item = strtok(NULL, ";")) {
        vrs[n] = (unsigned int)strtoul(item, &item, 10);
        if (values) values[n] = (*item == '=') ? strtod(item + 1, NULL) : 0.0;
        ++n;
    }
    return n;
}

static void parse_fmu(char *spec, Fmu *fmu)
{
    char *field[5];
    for (int i = 0; i < 5; ++i) {
        field[i] = strsep(&spec, ",");
        if (!field[i]) {
            fprintf(stderr, "FMU argument needs DIR,MODEL,TOKEN,INPUTS,OUTPUTS\n");
            exit(2);
        }
    }
    snprintf(fmu->dir, sizeof fmu->dir, "%s", field[0]);
    snprintf(fmu->model, sizeof fmu->model, "%s", field[1]);
    snprintf(fmu->token, sizeof fmu->token, "%s", field[2]);
    fmu->n_in = parse_list(field[3], fmu->in_vr, fmu->in_value);
    fmu->n_out = parse_list(field[4], fmu->out_vr, NULL);
    char path[8192];
    snprintf(path, sizeof path, "%s/binaries/%s/%s.so", fmu->dir, version == 2 ? "linux64" : "x86_64-linux",
             fmu->model);
    fmu->library = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!fmu->library) {
        fprintf(stderr, "cannot load %s: %s\n", path, dlerror());
        exit(2);
    }
}

static void print_row(const Fmu *fmu, const char *run, int k, double t, const double *values)
{
    printf("%s,%s,%d,%.17g", fmu->model, run, k, t);
    for (size_t i = 0; i < fmu->n_out; ++i) printf(",%.17g", values[i]);
    printf("\n");
}

/* --- FMI 2.0 ---------------------------------------------------------------------------------- */
static fmi2CallbackFunctions callbacks2 = {log_fmi2, calloc, free, NULL, NULL};

static fmi2Component instantiate2(Fmu *fmu, const char *name)
{
    char uri[4200];
    snprintf(uri, sizeof uri, "file://%s/resources", fmu->dir);
    fmi2Component c = ((fmi2InstantiateTYPE *)symbol(fmu, "fmi2Instantiate"))(
        name, fmi2CoSimulation, fmu->token, uri, &callbacks2, fmi2False, fmi2True);
    if (!c) {
        printf("instantiate returned NULL\n");
        exit(3);
    }
    return c;
}

static void run2(Fmu *fmu, fmi2Component c, const char *run)
{
    double out[MAX_VARS], t = 0.0;
    check(((fmi2SetupExperimentTYPE *)symbol(fmu, "fmi2SetupExperiment"))(c, fmi2False, 0.0, 0.0, fmi2False, 0.0),
          "fmi2SetupExperiment");
    check(((fmi2EnterInitializationModeTYPE *)symbol(fmu, "fmi2EnterInitializationMode"))(c), "enterInit");
    check(((fmi2ExitInitializationModeTYPE *)symbol(fmu, "fmi2ExitInitializationMode"))(c), "exitInit");
    for (int k = 1; k <= steps; ++k) {
        if (fmu->n_in)
            check(((fmi2SetRealTYPE *)symbol(fmu, "fmi2SetReal"))(c, fmu->in_vr, fmu->n_in, fmu->in_value),
                  "fmi2SetReal");
        check(((fmi2DoStepTYPE *)symbol(fmu, "fmi2DoStep"))(c, t, step_size, fmi2True), "fmi2DoStep");
        t = k * step_size;
        if (fmu->n_out)
            check(((fmi2GetRealTYPE *)symbol(fmu, "fmi2GetReal"))(c, fmu->out_vr, fmu->n_out, out), "fmi2GetReal");
        print_row(fmu, run, k, t, out);
    }
}

static void lifecycle2(Fmu *fmu)
{
    fmi2Component a = instantiate2(fmu, "a"), b = instantiate2(fmu, "b");
    run2(fmu, a, "a");
    run2(fmu, b, "b");
    check(((fmi2ResetTYPE *)symbol(fmu, "fmi2Reset"))(a), "fmi2Reset");
    run2(fmu, a, "a2");
    check(((fmi2TerminateTYPE *)symbol(fmu, "fmi2Terminate"))(a), "fmi2Terminate");
    check(((fmi2TerminateTYPE *)symbol(fmu, "fmi2Terminate"))(b), "fmi2Terminate");
    ((fmi2FreeInstanceTYPE *)symbol(fmu, "fmi2FreeInstance"))(a);
    ((fmi2FreeInstanceTYPE *)symbol(fmu, "fmi2FreeInstance"))(b);
    fmi2Component c = instantiate2(fmu, "c");
    run2(fmu, c, "c");
    check(((fmi2TerminateTYPE *)symbol(fmu, "fmi2Terminate"))(c), "fmi2Terminate");
    ((fmi2FreeInstanceTYPE *)symbol(fmu, "fmi2FreeInstance"))(c);
}

/* --thread: the sequence again on a thread that has never run Python, and a probe of the fast path. */
static void *on_a_thread(void *argument)
{
    Fmu *fmu = argument;
    lifecycle2(fmu);
    fmi2Component c = instantiate2(fmu, "thread");
    fmi2Status status = ((fmi2GetRealTYPE *)symbol(fmu, "fmi2GetReal"))(c, NULL, 1, NULL);
    printf("THREAD_NULL_ARRAYS,%s,%d\n", fmu->model, (int)status);
    ((fmi2FreeInstanceTYPE *)symbol(fmu, "fmi2FreeInstance"))(c);
    return NULL;
}

static void cycle2(Fmu *fmu)
{
    fmi2Component c = instantiate2(fmu, "cycle");
    ((fmi2FreeInstanceTYPE *)symbol(fmu, "fmi2FreeInstance"))(c);
}

/* --- FMI 3.0 ---------------------------------------------------------------------------------- */
static fmi3Instance instantiate3(Fmu *fmu, const char *name)
{
    char path[4200];
    snprintf(path, sizeof path, "%s/resources/", fmu->dir);
    fmi3Instance c = ((fmi3InstantiateCoSimulationTYPE *)symbol(fmu, "fmi3InstantiateCoSimulation"))(
        name, fmu->token, path, fmi3False, fmi3True, fmi3False, fmi3False, NULL, 0, NULL, log_fmi3, NULL);
    if (!c) {
        printf("instantiate returned NULL\n");
        exit(3);
    }
    return c;
}

static void run3(Fmu *fmu, fmi3Instance c, const char *run)
{
    double out[MAX_VARS], t = 0.0, last;
    fmi3Boolean event, terminate, early;
    check(((fmi3EnterInitializationModeTYPE *)symbol(fmu, "fmi3EnterInitializationMode"))(
              c, fmi3False, 0.0, 0.0, fmi3False, 0.0), "enterInit");
    check(((fmi3ExitInitializationModeTYPE *)symbol(fmu, "fmi3ExitInitializationMode"))(c), "exitInit");
    for (int k = 1; k <= steps; ++k) {
        if (fmu->n_in)
            check(((fmi3SetFloat64TYPE *)symbol(fmu, "fmi3SetFloat64"))(c, fmu->in_vr, fmu->n_in, fmu->in_value,
                                                                       fmu->n_in), "fmi3SetFloat64");
        check(((fmi3DoStepTYPE *)symbol(fmu, "fmi3DoStep"))(c, t, step_size, fmi3True, &event, &terminate, &early,
                                                           &last), "fmi3DoStep");
        t = k * step_size;
        if (fmu->n_out)
            check(((fmi3GetFloat64TYPE *)symbol(fmu, "fmi3GetFloat64"))(c, fmu->out_vr, fmu->n_out, out, fmu->n_out),
                  "fmi3GetFloat64");
        print_row(fmu, run, k, t, out);
    }
}

static void lifecycle3(Fmu *fmu)
{
    fmi3Instance a = instantiate3(fmu, "a"), b = instantiate3(fmu, "b");
    run3(fmu, a, "a");
    run3(fmu, b, "b");
    check(((fmi3ResetTYPE *)symbol(fmu, "fmi3Reset"))(a), "fmi3Reset");
    run3(fmu, a, "a2");
    check(((fmi3TerminateTYPE *)symbol(fmu, "fmi3Terminate"))(a), "fmi3Terminate");
    check(((fmi3TerminateTYPE *)symbol(fmu, "fmi3Terminate"))(b), "fmi3Terminate");
    ((fmi3FreeInstanceTYPE *)symbol(fmu, "fmi3FreeInstance"))(a);
    ((fmi3FreeInstanceTYPE *)symbol(fmu, "fmi3FreeInstance"))(b);
    fmi3Instance c = instantiate3(fmu, "c");
    run3(fmu, c, "c");
    check(((fmi3TerminateTYPE *)symbol(fmu, "fmi3Terminate"))(c), "fmi3Terminate");
    ((fmi3FreeInstanceTYPE *)symbol(fmu, "fmi3FreeInstance"))(c);
}

static void cycle3(Fmu *fmu)
{
    fmi3Instance c = instantiate3(fmu, "cycle");
    ((fmi3FreeInstanceTYPE *)symbol(fmu, "fmi3FreeInstance"))(c);
}

static long rss_kib(void)
{
    char line[256];
    long kib = -1;
    FILE *f = fopen("/proc/self/status", "r");
    while (f && fgets(line, sizeof line, f))
        if (strncmp(line, "VmRSS:", 6) == 0) kib = strtol(line + 6, NULL, 10);
    if (f) fclose(f);
    return kib;
}

int main(int argc, char **argv)
{
    Fmu fmus[MAX_FMUS];
    int close_libraries = 0, cycles = 0, threaded = 0, i = 1, n = 0;
    for (; i < argc && strncmp(argv[i], "--", 2) == 0; ++i) {
        if (strcmp(argv[i], "--dlclose") == 0) close_libraries = 1;
        else if (strcmp(argv[i], "--thread") == 0) threaded = 1;
        else if (strcmp(argv[i], "--cycles") == 0 && i + 1 < argc) cycles = atoi(argv[++i]);
        else if (strcmp(argv[i], "--libpython") == 0 && i + 1 < argc && !dlopen(argv[++i], RTLD_NOW | RTLD_GLOBAL)) {
            fprintf(stderr, "cannot load %s: %s\n", argv[i], dlerror());
            return 2;
        }
    }
    if (argc - i < 4) {
        fprintf(stderr, "usage: c_host [--dlclose] [--cycles N] [--libpython PATH] [--thread] VERSION STEPS STEP "
                "FMU...\n");
        return 2;
    }
    version = atoi(argv[i]);
    steps = atoi(argv[i + 1]);
    step_size = strtod(argv[i + 2], NULL);
    for (i += 3; i < argc && n < MAX_FMUS; ++i) parse_fmu(argv[i], &fmus[n++]);
    for (int k = 0; k < n; ++k) (version == 2 ? lifecycle2 : lifecycle3)(&fmus[k]);
    for (int k = 0; threaded && version == 2 && k < n; ++k) {
        pthread_t thread;
        if (pthread_create(&thread, NULL, on_a_thread, &fmus[k]) != 0 || pthread_join(thread, NULL) != 0) {
            fprintf(stderr, "cannot run a thread\n");
            return 2;
        }
    }
    if (cycles) {
        for (int k = 0; k < cycles / 4; ++k) (version == 2 ? cycle2 : cycle3)(&fmus[0]); /* warm up */
        long before = rss_kib();
        for (int k = 0; k < cycles; ++k) (version == 2 ? cycle2 : cycle3)(&fmus[0]);
        printf("RSS_KIB,%ld,%ld\n", before, rss_kib());
    }
    if (close_libraries)
        for (int k = 0; k < n; ++k) dlclose(fmus[k].library);
    fflush(stdout);
    return 0;
}
