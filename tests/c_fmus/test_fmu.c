/* Small FMI 2.0 co-simulation FMUs for testing the master: MODEL_LAG, MODEL_INTEGRATOR, MODEL_GAIN,
 * MODEL_SUM, MODEL_UNICYCLE (compile with -DMODEL_...).  Every model has fault switches:
 *   fail_time (Real, < 0: never), fail_status (Integer: 1 Warning, 2 Discard, 3 Error, 4 Fatal; 10, 11, 12:
 *     the process ends in fmi2DoStep with exit(0), exit(1), exit(2); 20: with _Exit(0), no exit handler;
 *     30: a segfault in fmi2Terminate, whatever fail_time, after every step went well; 31: abort() in
 *     fmi2FreeInstance, likewise)
 *   nan_time (Real, < 0: never): outputs become NaN from that time on
 *   terminate_marker (String): a file written when fmi2Terminate is called
 * Value references: see the modelDescription written by tests/c_fmus/build.py (same order as below). */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"

#if defined(MODEL_LAG)
/* x' = (u - x) / T, y = x; exact for a held input. */
enum { U, Y, T_, X0, FAIL_TIME, NAN_TIME, NREAL };
#elif defined(MODEL_INTEGRATOR)
enum { U, Y, Y0, FAIL_TIME, NAN_TIME, NREAL };
#elif defined(MODEL_GAIN)
/* y = k u (direct feedthrough); n_out = 2 n_in (Integer feedthrough). */
enum { U, Y, K, FAIL_TIME, NAN_TIME, NREAL };
#elif defined(MODEL_SUM)
/* y = k1 u1 + k2 u2 + c + k3 u1^3 (direct feedthrough of both inputs: algebraic loops). */
enum { U1, U2, Y, K1, K2, C_, K3, FAIL_TIME, NAN_TIME, NREAL };
#elif defined(MODEL_UNICYCLE)
/* The RobotPlant interface (d = 0, constant disturbance, no friction or saturation), same RK4. */
enum { TAU_L, TAU_R, X, YY, THETA, V, W, TAU_D_L, TAU_D_R, VDOT, WDOT, M, I_, R_, RR, DC_L, DC_R, MAX_STEP,
       X0_, Y0_, TH0, V0, W0, FAIL_TIME, NAN_TIME, NREAL };
#else
#error choose a model
#endif
enum { FAIL_STATUS = NREAL, N_IN, N_OUT, NINT_END };
enum { MARKER = NINT_END, NVARS };

typedef struct {
    fmi2Real r[NREAL];
    fmi2Integer i[NINT_END - NREAL];
    char marker[1024];
    fmi2Real time;
    int failed;
    const fmi2CallbackFunctions *cb;
    char name[256];
} Instance;

static void logmsg(Instance *s, fmi2Status status, const char *msg) {
    if (s->cb && s->cb->logger) s->cb->logger(s->cb->componentEnvironment, s->name, status, "logAll", "%s", msg);
}

static void defaults(Instance *s) {
    memset(s->r, 0, sizeof s->r);
    s->r[FAIL_TIME] = -1.0; s->r[NAN_TIME] = -1.0;
#if defined(MODEL_LAG)
    s->r[T_] = 0.5; s->r[X0] = 1.0;
#elif defined(MODEL_GAIN)
    s->r[K] = 2.0;
#elif defined(MODEL_SUM)
    s->r[K1] = 1.0;
#elif defined(MODEL_UNICYCLE)
    s->r[M] = 12.0; s->r[I_] = 2.5; s->r[R_] = 0.05; s->r[RR] = 0.25; s->r[MAX_STEP] = 1e-3;
#endif
    s->i[FAIL_STATUS - NREAL] = 3; s->i[N_IN - NREAL] = 0; s->i[N_OUT - NREAL] = 0;
    s->marker[0] = 0; s->time = 0.0; s->failed = 0;
}

static void init_state(Instance *s) {
#if defined(MODEL_LAG)
    s->r[Y] = s->r[X0];
#elif defined(MODEL_INTEGRATOR)
    s->r[Y] = s->r[Y0];
#elif defined(MODEL_UNICYCLE)
    s->r[X] = s->r[X0_]; s->r[YY] = s->r[Y0_]; s->r[THETA] = s->r[TH0]; s->r[V] = s->r[V0]; s->r[W] = s->r[W0];
    s->r[TAU_D_L] = s->r[DC_L]; s->r[TAU_D_R] = s->r[DC_R]; s->r[VDOT] = 0.0; s->r[WDOT] = 0.0;
#endif
}

static void outputs(Instance *s) {
#if defined(MODEL_GAIN)
    s->r[Y] = s->r[K] * s->r[U];
    s->i[N_OUT - NREAL] = 2 * s->i[N_IN - NREAL];
#elif defined(MODEL_SUM)
    s->r[Y] = s->r[K1] * s->r[U1] + s->r[K2] * s->r[U2] + s->r[C_] + s->r[K3] * s->r[U1] * s->r[U1] * s->r[U1];
#endif
    if (s->r[NAN_TIME] >= 0.0 && s->time >= s->r[NAN_TIME] - 1e-12) {
#if defined(MODEL_UNICYCLE)
        s->r[X] = NAN;
#else
        s->r[Y] = NAN;
#endif
    }
}

#if defined(MODEL_UNICYCLE)
static void deriv(const Instance *s, const double *q, double *dq) {
    double tl = s->r[TAU_L] - s->r[DC_L], tr = s->r[TAU_R] - s->r[DC_R];
    dq[0] = q[3] * cos(q[2]); dq[1] = q[3] * sin(q[2]); dq[2] = q[4];
    dq[3] = (tl + tr) / (s->r[R_] * s->r[M]);
    dq[4] = (tr - tl) * s->r[RR] / (s->r[R_] * s->r[I_]);
}
#endif

static void advance(Instance *s, double h) {
#if defined(MODEL_LAG)
    s->r[Y] = s->r[U] + (s->r[Y] - s->r[U]) * exp(-h / s->r[T_]);
#elif defined(MODEL_INTEGRATOR)
    s->r[Y] += s->r[U] * h;
#elif defined(MODEL_UNICYCLE)
    int n = (int)ceil(h / s->r[MAX_STEP] - 1e-9); if (n < 1) n = 1;
    double dt = h / n, q[5] = {s->r[X], s->r[YY], s->r[THETA], s->r[V], s->r[W]}, k1[5], k2[5], k3[5], k4[5], tmp[5];
    for (int j = 0; j < n; j++) {
        deriv(s, q, k1); for (int i = 0; i < 5; i++) tmp[i] = q[i] + 0.5 * dt * k1[i];
        deriv(s, tmp, k2); for (int i = 0; i < 5; i++) tmp[i] = q[i] + 0.5 * dt * k2[i];
        deriv(s, tmp, k3); for (int i = 0; i < 5; i++) tmp[i] = q[i] + dt * k3[i];
        deriv(s, tmp, k4);
        for (int i = 0; i < 5; i++) q[i] = q[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
    s->r[VDOT] = (q[3] - s->r[V]) / h; s->r[WDOT] = (q[4] - s->r[W]) / h;  /* mean accelerations over the step */
    s->r[X] = q[0]; s->r[YY] = q[1]; s->r[THETA] = q[2]; s->r[V] = q[3]; s->r[W] = q[4];
#else
    (void)h;
#endif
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
void fmi2FreeInstance(fmi2Component c) {
    if (c && ((Instance *)c)->i[FAIL_STATUS - NREAL] == 31) abort();  /* a crash after the run, in the free */
    free(c);
}
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real start, fmi2Boolean sd, fmi2Real stop) {
    ((Instance *)c)->time = start; return fmi2OK;
}
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { Instance *s = c; init_state(s); outputs(s); return fmi2OK; }
fmi2Status fmi2Terminate(fmi2Component c) {
    Instance *s = c;
    if (s->i[FAIL_STATUS - NREAL] == 30) *(volatile int *)0 = 1;  /* a crash after the last step */
    if (s->marker[0]) { FILE *f = fopen(s->marker, "w"); if (f) { fputs("terminated\n", f); fclose(f); } }
    return fmi2OK;
}
fmi2Status fmi2Reset(fmi2Component c) { defaults((Instance *)c); return fmi2OK; }

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]) {
    Instance *s = c; outputs(s);
    for (size_t k = 0; k < n; k++) { if (vr[k] >= NREAL) return fmi2Error; v[k] = s->r[vr[k]]; }
    return fmi2OK;
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]) {
    Instance *s = c;
    for (size_t k = 0; k < n; k++) { if (vr[k] >= NREAL) return fmi2Error; s->r[vr[k]] = v[k]; }
    return fmi2OK;
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {
    Instance *s = c; outputs(s);
    for (size_t k = 0; k < n; k++) { if (vr[k] < NREAL || vr[k] >= NINT_END) return fmi2Error; v[k] = s->i[vr[k] - NREAL]; }
    return fmi2OK;
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) {
    Instance *s = c;
    for (size_t k = 0; k < n; k++) { if (vr[k] < NREAL || vr[k] >= NINT_END) return fmi2Error; s->i[vr[k] - NREAL] = v[k]; }
    return fmi2OK;
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) { return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) { return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) {
    Instance *s = c;
    for (size_t k = 0; k < n; k++) { if (vr[k] != MARKER) return fmi2Error; v[k] = s->marker; }
    return fmi2OK;
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) {
    Instance *s = c;
    for (size_t k = 0; k < n; k++) { if (vr[k] != MARKER) return fmi2Error; snprintf(s->marker, sizeof s->marker, "%s", v[k]); }
    return fmi2OK;
}
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSet) {
    Instance *s = c;
    if (s->r[FAIL_TIME] >= 0.0 && t >= s->r[FAIL_TIME] - 1e-12) {
        int code = s->i[FAIL_STATUS - NREAL];
        if (code >= 10 && code <= 12) exit(code - 10);  /* a foreign FMU ending its host's process */
        if (code == 20) _Exit(0);
        if (code == 30 || code == 31) goto step;  /* the crash comes in fmi2Terminate or fmi2FreeInstance */
        fmi2Status st = (fmi2Status)code;
        char msg[128]; snprintf(msg, sizeof msg, "injected status %d at t = %g", (int)st, t);
        logmsg(s, st, msg);
        if (st != fmi2Warning) return st;
    }
step:
    advance(s, h);
    s->time = t + h;
    return (s->r[FAIL_TIME] >= 0.0 && t >= s->r[FAIL_TIME] - 1e-12) ? fmi2Warning : fmi2OK;
}
fmi2Status fmi2CancelStep(fmi2Component c) { return fmi2Error; }
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status *v) { return fmi2Error; }
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *v) { *v = ((Instance *)c)->time; return fmi2OK; }
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer *v) { return fmi2Error; }
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v) { *v = fmi2False; return fmi2OK; }
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String *v) { return fmi2Error; }
/* The FMU state: a copy of the instance (the callbacks and name stay the instance's own). */
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) {
    if (!*s) *s = malloc(sizeof(Instance));
    if (!*s) return fmi2Error;
    memcpy(*s, c, sizeof(Instance));
    return fmi2OK;
}
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) {
    Instance *me = c, saved = *me;
    if (!s) return fmi2Error;
    memcpy(me, s, sizeof(Instance));
    me->cb = saved.cb;
    memcpy(me->name, saved.name, sizeof me->name);
    return fmi2OK;
}
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) { free(*s); *s = NULL; return fmi2OK; }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n) { return fmi2Error; }
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) { return fmi2Error; }
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s) { return fmi2Error; }
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu, const fmi2ValueReference z[], size_t nz, const fmi2Real du[], fmi2Real dz[]) { return fmi2Error; }
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], const fmi2Real v[]) { return fmi2Error; }
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], fmi2Real v[]) { return fmi2Error; }
