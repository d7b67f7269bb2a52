/* The executor's step loop in C (orchestrator/step_loop.py binds it; orchestrator/executor.py runs it).

   The executor turns its exchange plan into programs: lists of FMI calls on preallocated buffers, as the
   Python loop makes them (the same functions, arguments, order and buffers).  One call of run_program
   makes a whole program (the exchange and the recorded row of a communication point, or every doStep)
   and stops at the first call whose status is not fmi2OK, so that the executor handles that status
   exactly as the Python loop does, then resumes after it.  Per call it stores the heartbeat's activity
   code before the call and adds the call's wall time to its profile slot, as the Python loop does.

   Every value is moved, never computed: a recorded value is a copy of its slot (an Integer or Boolean
   converted to double, exact), so the results are those of the Python loop bit for bit. */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <time.h>

#define STEP_LOOP_VERSION 1

typedef int (*transfer_fn)(void *component, const unsigned int *vrs, size_t n, void *values);
typedef int (*step_fn)(void *component, double t, double h, int no_set_prior);

enum { CALL_TRANSFER = 0, CALL_STEP = 1 };

/* One FMI call: a get or set of n values at `values`, or a doStep at the program's t and h. */
typedef struct {
    void *function;
    void *component;
    const unsigned int *vrs;
    size_t n;
    void *values;
    int64_t activity; /* stored in *where before the call (heartbeat.activity) */
    int64_t slot;     /* index in spent[] */
    int64_t kind;     /* CALL_TRANSFER or CALL_STEP */
} Call;

/* One recorded column: row[column] = buffer value at slot (kind 0: double, 1: int32). */
typedef struct {
    int64_t column;
    int64_t kind;
    int64_t slot;
} Column;

typedef struct {
    const Call *calls;
    int64_t count;
    int64_t check_at;      /* before call check_at (count: after the last), the exchange buffer is tested
                              for non-finite values; -1: never */
    const Column *columns; /* the recorded row, after every call; NULL: no row */
    int64_t column_count;
    int64_t check_row;     /* 1: the whole row is tested for non-finite values */
} Program;

/* What the loop shares with the executor; the executor reads `stopped_at`, `status`, `bad` after a run. */
typedef struct {
    int64_t *where;     /* the heartbeat's activity word */
    double *spent;      /* wall time [s] per profile slot */
    const double *real; /* the Real exchange buffer */
    int64_t real_count;
    const int32_t *integer, *boolean;
    double t, h;        /* the communication point (and the recorded row's time) and the step of doStep */
    int64_t no_set_prior;
    int64_t stopped_at; /* the call that returned `status` */
    int64_t status;
    int64_t bad;        /* the non-finite slot or column */
} Loop;

enum { DONE = 0, CALL_STATUS = 1, NONFINITE_SLOT = 2, NONFINITE_COLUMN = 3 };

int step_loop_version(void) { return STEP_LOOP_VERSION; }
/* The size of each shared record (0: Call, 1: Column, 2: Program, 3: Loop): the binding checks its mirrors. */
size_t step_loop_size_of(int record)
{
    const size_t sizes[] = {sizeof(Call), sizeof(Column), sizeof(Program), sizeof(Loop)};
    return record >= 0 && record < 4 ? sizes[record] : 0;
}

static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts); /* the clock of Python's time.perf_counter on Linux */
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

static int64_t first_nonfinite(const double *values, int64_t n)
{
    for (int64_t i = 0; i < n; ++i)
        if (!isfinite(values[i])) return i;
    return -1;
}

/* Makes the program's calls from `resume` on, then its row (`row`: the block's row, NULL for none).
   Returns DONE, or why it stopped, with the call, status or slot in the loop. */
int64_t run_program(Loop *loop, const Program *program, int64_t resume, double *row)
{
    for (int64_t i = resume; i <= program->count; ++i) {
        if (i == program->check_at) {
            int64_t bad = first_nonfinite(loop->real, loop->real_count);
            if (bad >= 0) {
                loop->bad = bad;
                loop->stopped_at = i;
                return NONFINITE_SLOT;
            }
        }
        if (i == program->count) break;
        const Call *call = &program->calls[i];
        *loop->where = call->activity;
        double start = now_s();
        int status = call->kind == CALL_STEP
            ? ((step_fn)call->function)(call->component, loop->t, loop->h, (int)loop->no_set_prior)
            : ((transfer_fn)call->function)(call->component, call->vrs, call->n, call->values);
        loop->spent[call->slot] += now_s() - start;
        if (status != 0) {
            loop->stopped_at = i;
            loop->status = status;
            return CALL_STATUS;
        }
    }
    if (program->columns && row) {
        row[0] = loop->t;
        for (int64_t j = 0; j < program->column_count; ++j) {
            const Column *c = &program->columns[j];
            row[c->column] = c->kind == 0 ? loop->real[c->slot]
                           : c->kind == 1 ? (double)loop->integer[c->slot] : (double)loop->boolean[c->slot];
        }
        if (program->check_row) {
            int64_t bad = first_nonfinite(row, program->column_count + 1);
            if (bad >= 0) {
                loop->bad = bad;
                return NONFINITE_COLUMN;
            }
        }
    }
    return DONE;
}
