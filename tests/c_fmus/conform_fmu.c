/* CConform: a small FMI 2.0 co-simulation FMU that honours every rule `asmc-cosim conform` checks, unless
 * compiled with one VIOLATE_... switch, which breaks exactly one rule:
 *   VIOLATE_STEP_BEFORE_INIT    doStep is accepted (OK, and it steps) before initialisation
 *   VIOLATE_NAN_OUTPUT          y is published as NaN with status OK from the fourth step on
 *   VIOLATE_RESET_KEEPS_STATE   fmi2Reset keeps the integrator state: the rerun differs
 *   VIOLATE_HIDDEN_FEEDTHROUGH  y = x + u - 1, read at any time, though y is declared independent of u
 *   VIOLATE_CRASH_SECOND        a second instance alive at once crashes the process (SIGSEGV)
 *   VIOLATE_HANG                doStep never returns from the fourth step on
 *   END_EARLY                   (not a violation) asks to end the simulation in the fourth step
 *   FORK_CHILD                  (not a violation) each instantiate forks a process that sleeps for ever
 *   VIOLATE_END_TIME            with END_EARLY: reports a last successful time outside that step
 *   VIOLATE_PAST_STOP           a step past a defined stopTime is accepted
 *   VIOLATE_SHARED_STATE        n counts the steps of every instance (one static counter, reset with each)
 *   VIOLATE_TERMINATE_TWICE     a second fmi2Terminate returns OK
 *   VIOLATE_SET_OUTPUT          setting an output returns OK (and changes nothing)
 *   VIOLATE_CONSTANT_DRIFTS     the constant c grows by one at every step
 *   VIOLATE_UNKNOWN_VR          a Real value reference the XML does not declare is got as 0 and set as nothing, OK
 *   VIOLATE_NO_SERIALIZE        fmi2SerializeFMUstate returns Error (the XML still says canSerializeFMUstate)
 * Variables (value references): 0 u input [-10, 10], 1 u2 input, 2 y output (x' = k u, no feedthrough),
 * 3 z output = 2 u2 (direct feedthrough), 4 k fixed parameter, 5 c constant, Integer 0 n output (steps). */
#define _POSIX_C_SOURCE 200809L
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>
#include "fmi2Functions.h"

enum { U, U2, Y, Z, K, C, NREAL };
enum { INSTANTIATED, INITIALIZATION_MODE, STEP_COMPLETE, TERMINATED };
static const char *STATE_NAMES[] = {"Instantiated", "InitializationMode", "StepComplete", "Terminated"};

typedef struct {
    fmi2Real r[NREAL];
    fmi2Real x;        /* the integrator state */
    fmi2Integer n;     /* steps done */
    fmi2Real time;
    int state, setup_done, stop_defined, ended;
    fmi2Real stop;
} Model;

typedef struct {
    Model m;
    const fmi2CallbackFunctions *cb;
    char name[256];
} Instance;

static int live_instances;

static void logf_(Instance *s, fmi2Status status, const char *format, ...) __attribute__((format(printf, 3, 4)));
static void logf_(Instance *s, fmi2Status status, const char *format, ...) {
    char text[1024];
    va_list args;
    va_start(args, format);
    vsnprintf(text, sizeof text, format, args);
    va_end(args);
    if (s->cb && s->cb->logger) s->cb->logger(s->cb->componentEnvironment, s->name, status, "logStatusError", "%s", text);
}

static fmi2Status refuse(Instance *s, const char *call, const char *why) {
    logf_(s, fmi2Error, "%s refused in state %s: %s", call, STATE_NAMES[s->m.state], why);
    return fmi2Error;
}

#ifdef VIOLATE_SHARED_STATE
static fmi2Integer steps_seen;  /* one step counter for all instances: one alone counts right */
#endif

static void defaults(Model *m) {
    memset(m, 0, sizeof *m);
#ifdef VIOLATE_SHARED_STATE
    steps_seen = 0;
#endif
    m->r[U] = 1.0;  /* the start values of the XML */
    m->r[U2] = 0.5;
    m->r[K] = 1.0;
    m->r[C] = 3.0;
}


static double output_y(const Model *m) {
#ifdef VIOLATE_HIDDEN_FEEDTHROUGH
    return m->x + (m->r[U] - 1.0);  /* its start value still right (u starts at 1), y follows u */
#elif defined(VIOLATE_NAN_OUTPUT)
    return m->n >= 4 ? NAN : m->x;
#else
    return m->x;
#endif
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String resources,
                              const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean loggingOn) {
    (void)resources, (void)visible, (void)loggingOn;
    if (type != fmi2CoSimulation || !guid || strcmp(guid, "{c0f0c0f0-0000-4000-8000-00000000c0f0}") != 0) {
        if (cb && cb->logger) cb->logger(cb->componentEnvironment, name, fmi2Error, "logStatusError",
                                         "wrong GUID or not co-simulation");
        return NULL;
    }
#ifdef VIOLATE_CRASH_SECOND
    if (live_instances > 0) *(volatile int *)0 = 1;
#endif
#ifdef FORK_CHILD
    if (fork() == 0)
        for (;;) pause();
#endif
    Instance *s = calloc(1, sizeof *s);
    if (!s) return NULL;
    s->cb = cb;
    snprintf(s->name, sizeof s->name, "%s", name ? name : "CConform");
    defaults(&s->m);
    live_instances++;
    return s;
}

void fmi2FreeInstance(fmi2Component c) {
    if (!c) return;

    live_instances--;
    free(c);
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) {
    (void)c, (void)on, (void)n, (void)cat;
    return fmi2OK;
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDefined, fmi2Real tol, fmi2Real start,
                               fmi2Boolean stopDefined, fmi2Real stop) {
    Instance *s = c;
    (void)tolDefined, (void)tol;
    if (s->m.state != INSTANTIATED) return refuse(s, "fmi2SetupExperiment", "allowed only after instantiation");
    if (s->m.setup_done) return refuse(s, "fmi2SetupExperiment", "already called");
    s->m.setup_done = 1;
    s->m.time = start;
    s->m.stop_defined = stopDefined;
    s->m.stop = stop;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    Instance *s = c;
    if (s->m.state != INSTANTIATED) return refuse(s, "fmi2EnterInitializationMode", "allowed only after instantiation");
    s->m.state = INITIALIZATION_MODE;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Instance *s = c;
    if (s->m.state != INITIALIZATION_MODE) return refuse(s, "fmi2ExitInitializationMode", "not in initialisation mode");
    s->m.state = STEP_COMPLETE;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    Instance *s = c;
#ifdef VIOLATE_TERMINATE_TWICE
    if (s->m.state == TERMINATED) return fmi2OK;
#endif
    if (s->m.state != STEP_COMPLETE) return refuse(s, "fmi2Terminate", "allowed only in StepComplete");
    s->m.state = TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    Instance *s = c;
#ifdef VIOLATE_RESET_KEEPS_STATE
    double kept = s->m.x;
    defaults(&s->m);
    s->m.x = kept;
#else
    defaults(&s->m);
#endif
    return fmi2OK;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior) {
    Instance *s = c;
    Model *m = &s->m;
    (void)noSetPrior;
#ifdef VIOLATE_STEP_BEFORE_INIT
    if (m->state != STEP_COMPLETE && m->state != INSTANTIATED)
#else
    if (m->state != STEP_COMPLETE)
#endif
        return refuse(s, "fmi2DoStep", "allowed only in StepComplete");
    if (!(h > 0.0 && isfinite(h))) return refuse(s, "fmi2DoStep", "communicationStepSize must be finite and > 0");
    if (m->state == STEP_COMPLETE && !(fabs(t - m->time) <= 1e-12 * fmax(1.0, fabs(m->time))))
        return refuse(s, "fmi2DoStep", "currentCommunicationPoint does not continue the previous step");
#ifndef VIOLATE_PAST_STOP
    if (m->stop_defined && t + h > m->stop + 1e-12 * fmax(1.0, fabs(m->stop)))
        return refuse(s, "fmi2DoStep", "the step ends past stopTime");
#endif
#ifdef VIOLATE_HANG
    if (m->n >= 3) for (;;) pause();
#endif
#ifdef END_EARLY
    if (m->n >= 3) {
        m->ended = 1;
        return fmi2Discard;
    }
#endif
    m->x += m->r[K] * m->r[U] * h;
#ifdef VIOLATE_CONSTANT_DRIFTS
    m->r[C] += 1.0;
#endif
#ifdef VIOLATE_SHARED_STATE
    m->n = ++steps_seen;
#else
    m->n += 1;
#endif
    m->time = t + h;
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) { (void)c; return fmi2Error; }

static int real_vr_ok(Instance *s, const char *call, fmi2ValueReference vr) {
    if (vr < NREAL) return 1;
#ifdef VIOLATE_UNKNOWN_VR
    return 0;
#endif
    logf_(s, fmi2Error, "%s: value reference %u is not a Real variable", call, vr);
    return 0;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    Instance *s = c;
    for (size_t i = 0; i < n; ++i) {
        if (!real_vr_ok(s, "fmi2GetReal", vr[i])) {
#ifdef VIOLATE_UNKNOWN_VR
            v[i] = 0.0;
            continue;
#endif
            return fmi2Error;
        }
        v[i] = vr[i] == Y ? output_y(&s->m) : vr[i] == Z ? 2.0 * s->m.r[U2] : s->m.r[vr[i]];
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    Instance *s = c;
    for (size_t i = 0; i < n; ++i) {
        if (!real_vr_ok(s, "fmi2SetReal", vr[i])) {
#ifdef VIOLATE_UNKNOWN_VR
            return fmi2OK;
#endif
            return fmi2Error;
        }
#ifdef VIOLATE_SET_OUTPUT
        if (vr[i] == Y || vr[i] == Z) return fmi2OK;
#endif
        if (vr[i] == Y || vr[i] == Z) return refuse(s, "fmi2SetReal", "an output cannot be set");
        if (vr[i] == C) return refuse(s, "fmi2SetReal", "a constant cannot be set");
        if (vr[i] == K && s->m.state != INSTANTIATED && s->m.state != INITIALIZATION_MODE)
            return refuse(s, "fmi2SetReal", "the fixed parameter k can be set only before initialisation ends");
        if (!isfinite(v[i]) || (vr[i] == U && (v[i] < -10.0 || v[i] > 10.0)))
            return refuse(s, "fmi2SetReal", "the value is not finite or out of its range");
    }
    for (size_t i = 0; i < n; ++i) s->m.r[vr[i]] = v[i];
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {
    Instance *s = c;
    for (size_t i = 0; i < n; ++i) {
        if (vr[i] != 0) return refuse(s, "fmi2GetInteger", "unknown value reference");
        v[i] = s->m.n;
    }
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) {
    (void)vr, (void)v;
    return n ? refuse(c, "fmi2SetInteger", "no settable Integer variable") : fmi2OK;
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) {
    (void)vr, (void)v;
    return n ? refuse(c, "fmi2GetBoolean", "no Boolean variable") : fmi2OK;
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) {
    (void)vr, (void)v;
    return n ? refuse(c, "fmi2SetBoolean", "no Boolean variable") : fmi2OK;
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) {
    (void)vr, (void)v;
    return n ? refuse(c, "fmi2GetString", "no String variable") : fmi2OK;
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) {
    (void)vr, (void)v;
    return n ? refuse(c, "fmi2SetString", "no String variable") : fmi2OK;
}

/* --- FMU state: a copy of the model ----------------------------------------------------------------- */
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) {
    Model *copy = *state ? *state : malloc(sizeof *copy);
    if (!copy) return fmi2Error;
    *copy = ((Instance *)c)->m;
    *state = copy;
    return fmi2OK;
}
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) {
    if (!state) return refuse(c, "fmi2SetFMUstate", "no state");
    ((Instance *)c)->m = *(Model *)state;
#ifdef VIOLATE_SHARED_STATE
    steps_seen = ((Model *)state)->n;
#endif
    return fmi2OK;
}
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state) {
    (void)c;
    free(*state);
    *state = NULL;
    return fmi2OK;
}
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size) {
    (void)c, (void)state;
    *size = sizeof(Model);
    return fmi2OK;
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte bytes[], size_t size) {
#ifdef VIOLATE_NO_SERIALIZE
    return refuse(c, "fmi2SerializeFMUstate", "not implemented");
#endif
    if (size != sizeof(Model)) return refuse(c, "fmi2SerializeFMUstate", "wrong size");
    memcpy(bytes, state, size);
    return fmi2OK;
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size, fmi2FMUstate *state) {
    if (size != sizeof(Model)) return refuse(c, "fmi2DeSerializeFMUstate", "wrong size");
    Model *copy = malloc(sizeof *copy);
    if (!copy) return fmi2Error;
    memcpy(copy, bytes, size);
    *state = copy;
    return fmi2OK;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference z[], size_t nz, const fmi2Real du[], fmi2Real dz[]) {
    (void)u, (void)nu, (void)z, (void)nz, (void)du, (void)dz;
    return refuse(c, "fmi2GetDirectionalDerivative", "not provided");
}
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer order[], const fmi2Real v[]) {
    (void)vr, (void)n, (void)order, (void)v;
    return refuse(c, "fmi2SetRealInputDerivatives", "not provided");
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                        const fmi2Integer order[], fmi2Real v[]) {
    (void)vr, (void)n, (void)order, (void)v;
    return refuse(c, "fmi2GetRealOutputDerivatives", "not provided");
}

/* --- status queries: fmi2Terminated says whether the FMU asked to end the simulation -------------- */
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status *v) { (void)c, (void)k, (void)v; return fmi2Discard; }
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *v) {
    Model *m = &((Instance *)c)->m;
    if (k != fmi2LastSuccessfulTime || !m->ended) return fmi2Discard;
#ifdef VIOLATE_END_TIME
    *v = m->time + 100.0;
#else
    *v = m->time;
#endif
    return fmi2OK;
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer *v) { (void)c, (void)k, (void)v; return fmi2Discard; }
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v) {
    if (k != fmi2Terminated) return fmi2Discard;
    *v = ((Instance *)c)->m.ended;
    return fmi2OK;
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String *v) { (void)c, (void)k, (void)v; return fmi2Discard; }
