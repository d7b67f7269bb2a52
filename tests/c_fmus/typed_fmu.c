/* CStair: an FMI 2.0 co-simulation FMU for testing how a master handles standard FMU behaviour.
 *
 * - Inputs of every kind: a continuous Real u, a discrete Real ud, an Integer n_in, a Boolean b_in,
 *   an Enumeration mode_in (type Mode: idle 1, drive 2, brake 3).
 * - Outputs are states (no direct feedthrough), so two masters agree row by row:
 *   sum_u += u dt, sum_ud += ud dt, sum_n += n_in, count += 1 per doStep, b_last = b_in, mode = mode_in,
 *   elapsed = the FMU's time; and a String output label.
 * - stop_at (Real, < 0: never): the step that reaches stop_at ends there, the FMU asks to terminate
 *   the simulation (doStep returns fmi2Discard, fmi2Terminated is true, fmi2LastSuccessfulTime = stop_at).
 * - discard_at (Real, < 0: never): doStep returns fmi2Discard from that time on, without terminating.
 * Value references: see tests/c_fmus/build.py (STAIR_VARIABLES). */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"

enum { U, UD, SUM_U, SUM_UD, STOP_AT, DISCARD_AT, ELAPSED, NREAL };
enum { N_IN, SUM_N, COUNT, MODE_IN, MODE, NINT };
enum { B_IN, B_LAST, NBOOL };
enum { LABEL, NSTRING };

typedef struct {
    fmi2Real r[NREAL];
    fmi2Integer i[NINT];
    fmi2Boolean b[NBOOL];
    fmi2Real time;
    int terminated;
    const fmi2CallbackFunctions *cb;
    char name[256];
} Instance;

static void logmsg(Instance *s, fmi2Status status, const char *msg) {
    if (s->cb && s->cb->logger) s->cb->logger(s->cb->componentEnvironment, s->name, status, "logAll", "%s", msg);
}

static void defaults(Instance *s) {
    memset(s->r, 0, sizeof s->r);
    memset(s->i, 0, sizeof s->i);
    memset(s->b, 0, sizeof s->b);
    s->r[STOP_AT] = -1.0; s->r[DISCARD_AT] = -1.0;
    s->i[MODE_IN] = 1; s->i[MODE] = 1;
    s->time = 0.0; s->terminated = 0;
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) { return fmi2OK; }

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String res,
                              const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean logging) {
    Instance *s = calloc(1, sizeof(Instance));
    if (!s) return NULL;
    s->cb = cb;
    snprintf(s->name, sizeof s->name, "%s", name ? name : "");
    defaults(s);
    return s;
}
void fmi2FreeInstance(fmi2Component c) { free(c); }
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real start, fmi2Boolean sd,
                               fmi2Real stop) {
    Instance *s = c; s->time = start; s->r[ELAPSED] = start; return fmi2OK;
}
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { Instance *s = c; s->i[MODE] = s->i[MODE_IN]; return fmi2OK; }
fmi2Status fmi2Terminate(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) { defaults((Instance *)c); return fmi2OK; }

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    Instance *s = c;
    for (size_t k = 0; k < n; k++) { if (vr[k] >= NREAL) return fmi2Error; v[k] = s->r[vr[k]]; }
    return fmi2OK;
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    Instance *s = c;
    for (size_t k = 0; k < n; k++) { if (vr[k] >= NREAL) return fmi2Error; s->r[vr[k]] = v[k]; }
    return fmi2OK;
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {
    Instance *s = c;
    for (size_t k = 0; k < n; k++) { if (vr[k] >= NINT) return fmi2Error; v[k] = s->i[vr[k]]; }
    return fmi2OK;
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) {
    Instance *s = c;
    for (size_t k = 0; k < n; k++) {
        if (vr[k] >= NINT) return fmi2Error;
        if (vr[k] == MODE_IN && (v[k] < 1 || v[k] > 3)) { logmsg(s, fmi2Error, "mode_in out of range"); return fmi2Error; }
        s->i[vr[k]] = v[k];
    }
    return fmi2OK;
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) {
    Instance *s = c;
    for (size_t k = 0; k < n; k++) { if (vr[k] >= NBOOL) return fmi2Error; v[k] = s->b[vr[k]]; }
    return fmi2OK;
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) {
    Instance *s = c;
    for (size_t k = 0; k < n; k++) { if (vr[k] >= NBOOL) return fmi2Error; s->b[vr[k]] = v[k] ? fmi2True : fmi2False; }
    return fmi2OK;
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) {
    for (size_t k = 0; k < n; k++) { if (vr[k] != LABEL) return fmi2Error; v[k] = "stair"; }
    return fmi2OK;
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) {
    return n ? fmi2Error : fmi2OK;
}
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSet) {
    Instance *s = c;
    if (s->terminated) { logmsg(s, fmi2Error, "doStep after the FMU ended the simulation"); return fmi2Error; }
    if (s->r[DISCARD_AT] >= 0.0 && t >= s->r[DISCARD_AT] - 1e-12) {
        logmsg(s, fmi2Discard, "step discarded (discard_at), no termination requested");
        return fmi2Discard;
    }
    double end = t + h;
    int terminate = s->r[STOP_AT] >= 0.0 && end >= s->r[STOP_AT] - 1e-12;
    if (terminate) end = s->r[STOP_AT] > t ? s->r[STOP_AT] : t;
    double dt = end - t;
    s->r[SUM_U] += s->r[U] * dt;
    s->r[SUM_UD] += s->r[UD] * dt;
    s->i[SUM_N] += s->i[N_IN];
    s->i[COUNT] += 1;
    s->b[B_LAST] = s->b[B_IN];
    s->i[MODE] = s->i[MODE_IN];
    s->time = end;
    s->r[ELAPSED] = end;
    if (terminate) {
        s->terminated = 1;
        logmsg(s, fmi2OK, "stop_at reached: the FMU requests the end of the simulation");
        return fmi2Discard;
    }
    return fmi2OK;
}
fmi2Status fmi2CancelStep(fmi2Component c) { return fmi2Error; }
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status *v) { return fmi2Error; }
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *v) {
    if (k != fmi2LastSuccessfulTime) return fmi2Error;
    *v = ((Instance *)c)->time; return fmi2OK;
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer *v) { return fmi2Error; }
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v) {
    if (k != fmi2Terminated) return fmi2Error;
    *v = ((Instance *)c)->terminated ? fmi2True : fmi2False; return fmi2OK;
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String *v) { return fmi2Error; }
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) { return fmi2Error; }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) { return fmi2Error; }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) { return fmi2Error; }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) { return fmi2Error; }
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) { return fmi2Error; }
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s) { return fmi2Error; }
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference z[], size_t nz, const fmi2Real du[], fmi2Real dz[]) {
    return fmi2Error;
}
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[],
                                       const fmi2Real v[]) { return fmi2Error; }
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[],
                                        fmi2Real v[]) { return fmi2Error; }
