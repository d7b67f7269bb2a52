/* CStair3: an FMI 3.0 co-simulation FMU that ends the simulation, for testing a master's doStep handling.
 * count += 1 and elapsed = the FMU's time at every step; the step that ends at stop_at (a parameter,
 * < 0: never) returns fmi3OK with terminateSimulation = true and lastSuccessfulTime = its end (no early
 * return), as FMI 3.0 4.2.3 describes.  Value references: 1 elapsed, 2 stop_at, 3 count (0 is time). */
#include <stdlib.h>
#include <string.h>
#include "fmi3Functions.h"

typedef struct {
    fmi3Float64 time, stop_at;
    fmi3Int32 count;
    int terminated;
} Instance;

const char *fmi3GetVersion(void) { return fmi3Version; }
fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean on, size_t n, const fmi3String categories[]) {
    return fmi3OK;
}
fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String resources, fmi3Boolean visible,
                                         fmi3Boolean logging, fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference required[], size_t nRequired,
                                         fmi3InstanceEnvironment environment, fmi3LogMessageCallback log,
                                         fmi3IntermediateUpdateCallback update) {
    Instance *s = calloc(1, sizeof(Instance));
    if (s) s->stop_at = -1.0;
    return s;
}
void fmi3FreeInstance(fmi3Instance c) { free(c); }
fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    ((Instance *)c)->time = startTime;
    return fmi3OK;
}
fmi3Status fmi3ExitInitializationMode(fmi3Instance c) { return fmi3OK; }
fmi3Status fmi3EnterStepMode(fmi3Instance c) { return fmi3OK; }
fmi3Status fmi3Terminate(fmi3Instance c) { return fmi3OK; }
fmi3Status fmi3Reset(fmi3Instance c) {
    Instance *s = c; memset(s, 0, sizeof *s); s->stop_at = -1.0; return fmi3OK;
}
fmi3Status fmi3GetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Float64 v[], size_t nv) {
    Instance *s = c;
    for (size_t k = 0; k < n; k++) {
        if (vr[k] == 0 || vr[k] == 1) v[k] = s->time;
        else if (vr[k] == 2) v[k] = s->stop_at;
        else return fmi3Error;
    }
    return fmi3OK;
}
fmi3Status fmi3SetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Float64 v[], size_t nv) {
    Instance *s = c;
    for (size_t k = 0; k < n; k++) {
        if (vr[k] != 2) return fmi3Error;
        s->stop_at = v[k];
    }
    return fmi3OK;
}
fmi3Status fmi3GetInt32(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Int32 v[], size_t nv) {
    for (size_t k = 0; k < n; k++) { if (vr[k] != 3) return fmi3Error; v[k] = ((Instance *)c)->count; }
    return fmi3OK;
}
fmi3Status fmi3SetInt32(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Int32 v[], size_t nv) {
    return n ? fmi3Error : fmi3OK;
}
fmi3Status fmi3GetBoolean(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Boolean v[], size_t nv) {
    return n ? fmi3Error : fmi3OK;
}
fmi3Status fmi3SetBoolean(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Boolean v[], size_t nv) {
    return n ? fmi3Error : fmi3OK;
}
fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 t, fmi3Float64 h, fmi3Boolean noSet, fmi3Boolean *eventHandlingNeeded,
                      fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    Instance *s = c;
    if (s->terminated) return fmi3Error;
    s->time = t + h;
    s->count += 1;
    s->terminated = s->stop_at >= 0.0 && s->time >= s->stop_at - 1e-12;
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = s->terminated ? fmi3True : fmi3False;
    *earlyReturn = fmi3False;
    *lastSuccessfulTime = s->time;
    return fmi3OK;
}
