/*
 * cosim_steps.c -- the stepping loop of gacpp.cosim.master.CoSimulation, in C.
 *
 * The master (gacpp/cosim/master.py) loads and instantiates every FMU with fmpy, initialises them and
 * builds a "program": the FMI calls of one communication step in the order of its scheme
 * (Gauss-Seidel or Jacobi), each with the FMU's own function pointer, value references and
 * exchange buffers. This file runs that program for a range of steps. It makes exactly the FMI
 * calls the Python loop of the master makes, in the same order, with the same arguments, so the
 * two loops give the same results bit for bit (tests/test_master_loop.py).
 *
 * Why C: a call from Python through ctypes costs about 1 us, and the Python glue of a step
 * (copying outputs to inputs, recording a row) about as much as the nine FMI calls themselves;
 * with C FMUs that is most of the step. gacpp/cosim/cloop.py compiles this file once per source version
 * with the system C compiler; without one the master runs its Python loop (same results).
 *
 * Operations:
 *   GET     fn(c, vr, n, buf): the outputs of one type of one FMU into its buffer; then each
 *           converted element (a unit conversion of the role binding) becomes factor * x + offset,
 *           the contract's unit
 *   SET     buf[j] = *src[j] for every input, each converted element becoming (x - offset) / factor
 *           (the FMU's unit), then fn(c, vr, n, buf) unless every value equals the one sent last
 *           (== on the values: a NaN is always sent again)
 *   STEP    `substeps` doSteps of h / substeps from t = k * h (sub-step i at t + i h / substeps)
 *   RECORD  every recorded value into the next row of the record, as double
 * An operation's FMU is FMI 2.0 or 3.0 (`fmi`): FMI 3.0 gets and sets pass the number of values,
 * its Booleans are one byte (the op's `tmp` array; the exchange buffer keeps them as int, so links
 * and records are the same for both versions), and fmi3DoStep reports terminateSimulation, which
 * stops the loop as an error.
 * A call that returns more than fmi2Warning stops the loop; the caller reports it.
 */

#include <stdbool.h>
#include <stddef.h>
#include <string.h>

#include "fmi2Functions.h"
#include "fmi3FunctionTypes.h"

#if defined(_WIN32)
#define GACPP_EXPORT __declspec(dllexport)
#else
#define GACPP_EXPORT __attribute__((visibility("default")))
#endif

enum { OP_GET = 0, OP_SET = 1, OP_STEP = 2, OP_RECORD = 3 };
enum { KIND_REAL = 0, KIND_INT = 1, KIND_BOOL = 2 }; /* exchanged as double, int, int */

typedef struct {
    int op;
    int kind;
    void *fn;                      /* fmi2GetXXX, fmi2SetXXX or fmi2DoStep of the FMU */
    fmi2Component c;
    const fmi2ValueReference *vr;
    size_t n;
    void *buf;                     /* n doubles (KIND_REAL) or n ints */
    void *const *src;              /* SET: address of the value each input takes */
    void *last;                    /* SET: the values sent last, n elements */
    int have_last;                 /* SET: last holds values */
    int fmi;                       /* 2 or 3 */
    int substeps;                  /* STEP: doSteps per communication step (>= 1) */
    void *tmp;                     /* FMI 3.0 Boolean GET/SET: n bools */
    size_t nconv;                  /* GET/SET (KIND_REAL): elements with a unit conversion */
    const size_t *conv_index;
    const double *conv_factor;
    const double *conv_offset;
} GacppOp;

typedef struct {
    size_t ncols;
    void *const *col;              /* address of each recorded value */
    const int *kind;               /* KIND_REAL or KIND_INT per column */
    double *rows;                  /* capacity rows of ncols */
    size_t capacity;
    size_t count;                  /* rows written so far */
} GacppRecord;

static int set_ints(GacppOp *op, int *buf)
{
    size_t j;
    if (op->fmi == 2) /* fmi2SetInteger and fmi2SetBoolean have the same signature in FMI 2.0 */
        return ((fmi2SetIntegerTYPE *)op->fn)(op->c, op->vr, op->n, buf);
    if (op->kind == KIND_BOOL) {
        bool *tmp = (bool *)op->tmp;
        for (j = 0; j < op->n; j++) tmp[j] = buf[j] != 0;
        return ((fmi3SetBooleanTYPE *)op->fn)(op->c, op->vr, op->n, tmp, op->n);
    }
    return ((fmi3SetInt32TYPE *)op->fn)(op->c, op->vr, op->n, (const fmi3Int32 *)buf, op->n);
}

static int set_inputs(GacppOp *op)
{
    size_t j;
    int same = op->have_last;
    if (op->kind == KIND_REAL) {
        double *buf = (double *)op->buf, *last = (double *)op->last;
        for (j = 0; j < op->n; j++) buf[j] = *(const double *)op->src[j];
        for (j = 0; j < op->nconv; j++) {
            size_t i = op->conv_index[j];
            buf[i] = (buf[i] - op->conv_offset[j]) / op->conv_factor[j];
        }
        for (j = 0; j < op->n && same; j++)
            if (!(buf[j] == last[j])) same = 0;
        if (same) return fmi2OK;
        {
            int st = op->fmi == 2 ? ((fmi2SetRealTYPE *)op->fn)(op->c, op->vr, op->n, buf)
                                  : ((fmi3SetFloat64TYPE *)op->fn)(op->c, op->vr, op->n, buf, op->n);
            if (st > fmi2Warning) return st;
        }
        memcpy(last, buf, op->n * sizeof(double));
    } else {
        int *buf = (int *)op->buf, *last = (int *)op->last;
        for (j = 0; j < op->n; j++) {
            buf[j] = *(const int *)op->src[j];
            if (same && buf[j] != last[j]) same = 0;
        }
        if (same) return fmi2OK;
        {
            int st = set_ints(op, buf);
            if (st > fmi2Warning) return st;
        }
        memcpy(last, buf, op->n * sizeof(int));
    }
    op->have_last = 1;
    return fmi2OK;
}

static int get_outputs(GacppOp *op)
{
    size_t j;
    int st;
    if (op->kind == KIND_REAL) {
        double *buf = (double *)op->buf;
        st = op->fmi == 2 ? ((fmi2GetRealTYPE *)op->fn)(op->c, op->vr, op->n, buf)
                          : ((fmi3GetFloat64TYPE *)op->fn)(op->c, op->vr, op->n, buf, op->n);
        for (j = 0; j < op->nconv; j++) {
            size_t i = op->conv_index[j];
            buf[i] = op->conv_factor[j] * buf[i] + op->conv_offset[j];
        }
        return st;
    }
    if (op->fmi == 2)
        return ((fmi2GetIntegerTYPE *)op->fn)(op->c, op->vr, op->n, (int *)op->buf);
    if (op->kind == KIND_BOOL) {
        bool *tmp = (bool *)op->tmp;
        int *buf = (int *)op->buf;
        st = ((fmi3GetBooleanTYPE *)op->fn)(op->c, op->vr, op->n, tmp, op->n);
        for (j = 0; j < op->n; j++) buf[j] = tmp[j] ? 1 : 0;
        return st;
    }
    return ((fmi3GetInt32TYPE *)op->fn)(op->c, op->vr, op->n, (fmi3Int32 *)op->buf, op->n);
}

static int do_step(GacppOp *op, double t, double h)
{
    int i, st = fmi2OK;
    int k = op->substeps > 1 ? op->substeps : 1;
    double hs = k > 1 ? h / k : h;
    for (i = 0; i < k; i++) {
        double ti = k > 1 ? t + i * hs : t;
        int s;
        if (op->fmi == 2) {
            s = ((fmi2DoStepTYPE *)op->fn)(op->c, ti, hs, fmi2True);
        } else {
            bool event = false, terminate = false, early = false;
            double last = ti;
            s = ((fmi3DoStepTYPE *)op->fn)(op->c, ti, hs, true, &event, &terminate, &early, &last);
            if (s <= fmi2Warning && terminate) s = fmi2Error; /* the FMU asked to end the simulation */
        }
        if (s > st) st = s;
        if (st > fmi2Warning) return st;
    }
    return st;
}

/* 0, or -1 when the record is full */
static int record_row(GacppRecord *rec)
{
    size_t j;
    double *row;
    if (rec->count >= rec->capacity) return -1;
    row = rec->rows + rec->count * rec->ncols;
    for (j = 0; j < rec->ncols; j++)
        row[j] = rec->kind[j] == KIND_REAL ? *(const double *)rec->col[j] : (double)*(const int *)rec->col[j];
    rec->count++;
    return fmi2OK;
}

enum { STOP_NONE = 0, STOP_STATUS = 1, STOP_RECORD_FULL = 2, STOP_UNKNOWN_OP = 3 };

/* Run steps k0 <= k < k1. Returns STOP_NONE when every FMI call returned a status of at most
   fmi2Warning (like the Python loop, any other value counts as a failure only when it is above
   fmi2Warning); STOP_STATUS when a call returned more, with that status in *status; otherwise
   a fault of the master (STOP_RECORD_FULL, STOP_UNKNOWN_OP). The step is in *k_failed and the
   operation's index in *op_failed. */
GACPP_EXPORT int gacpp_cosim_steps(GacppOp *ops, size_t nops, GacppRecord *rec, long k0, long k1, double h,
                                   long *k_failed, size_t *op_failed, int *status)
{
    long k;
    size_t i;
    for (k = k0; k < k1; k++) {
        double t = (double)k * h;
        for (i = 0; i < nops; i++) {
            GacppOp *op = &ops[i];
            int st, why = STOP_STATUS;
            switch (op->op) {
            case OP_GET:
                st = get_outputs(op);
                break;
            case OP_SET:
                st = set_inputs(op);
                break;
            case OP_STEP:
                st = do_step(op, t, h);
                break;
            case OP_RECORD:
                st = record_row(rec) ? fmi2Error : fmi2OK;
                why = STOP_RECORD_FULL;
                break;
            default:
                st = fmi2Error;
                why = STOP_UNKNOWN_OP;
            }
            if (st > fmi2Warning) {
                *k_failed = k;
                *op_failed = i;
                *status = st;
                return why;
            }
        }
    }
    return STOP_NONE;
}
