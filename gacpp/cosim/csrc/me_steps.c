/*
 * me_steps.c -- the integration loops of gacpp.cosim.model_exchange.ModelExchangeFmu, in C.
 *
 * The host (gacpp/cosim/model_exchange.py) integrates a Model Exchange FMU between
 * communication points. Its two hot loops are here, so that no Python runs per derivative
 * evaluation:
 *
 *   gacpp_me_rhs, gacpp_me_roots   CVode's right-hand side and root function (CVRhsFn, CVRootFn;
 *                                  user_data is a GacppMe), given to fmpy's CVodeSolver
 *   gacpp_me_rk4                   classic RK4 sub-steps to a target time, a sign change of the
 *                                  event indicators located by bisection on the step length
 *
 * Up to a failing call they make exactly the FMI calls of the host's Python fallback, with the
 * same arithmetic in the same order (compiled with -ffp-contract=off), so both give the same
 * numbers bit for bit (tests/test_model_exchange.py). The FMI calls are made one per statement,
 * in order (tests/test_me_steps_statuses.py); a call that returns a status above fmi2Warning
 * stops the loop before the next one (the status kept is the worst of those returned, never an
 * OR of them), as does an exhausted budget of derivative evaluations; the host reports it. gacpp/cosim/model_exchange.py compiles this
 * file once per source version, with the cache rules of the master's loop (gacpp/cosim/cloop.py).
 */

#include <math.h>
#include <stddef.h>

#include "fmi2Functions.h"

#if defined(_WIN32)
#define GACPP_EXPORT __declspec(dllexport)
#else
#define GACPP_EXPORT __attribute__((visibility("default")))
#endif

enum { FAULT_NONE = 0, FAULT_STATUS = 1, FAULT_BUDGET = 2 };
enum { RK4_REACHED = 0, RK4_STATE_EVENT = 1, RK4_STEP_EVENT = 2, RK4_TERMINATE = 3, RK4_FAILED = -1 };

typedef struct {
    fmi2SetTimeTYPE *set_time;
    fmi2SetContinuousStatesTYPE *set_x;
    fmi2GetDerivativesTYPE *get_dx;
    fmi2GetEventIndicatorsTYPE *get_z;
    fmi2CompletedIntegratorStepTYPE *completed;
    double *(*array)(void *nvector);    /* N_VGetArrayPointer of the SUNDIALS that fmpy loaded */
    fmi2Component c;
    size_t nx, nz;
    int needs_completed;
    int discrete;                       /* CVode: no states (one dummy state of derivative 0) */
    long evaluations, max_evaluations;  /* derivative evaluations in this doStep, and the bound */
    int fault, status;                  /* why the last loop stopped; the failing call's status */
    double fault_time;                  /* at what time */
} GacppMe;

/* Keep the worse of *st and status (fmi2OK < fmi2Warning < fmi2Discard < fmi2Error < fmi2Fatal);
 * 1 when the call failed (above fmi2Warning), so that `bad(...) || bad(...)` stops at it. */
static int bad(int *st, int status)
{
    if (status > *st) *st = status;
    return status > fmi2Warning;
}

static int failed(GacppMe *me, int status, double t)
{
    me->fault = FAULT_STATUS;
    me->status = status;
    me->fault_time = t;
    return -1;
}

/* ------------------------------------------------------------------------------------ CVode */

GACPP_EXPORT int gacpp_me_rhs(double t, void *y, void *ydot, void *user_data)
{
    GacppMe *me = (GacppMe *)user_data;
    int st = fmi2OK;
    if (++me->evaluations > me->max_evaluations) {
        me->fault = FAULT_BUDGET;
        me->fault_time = t;
        return -1;
    }
    if (me->discrete) {
        me->array(ydot)[0] = 0.0;
        return bad(&st, me->set_time(me->c, t)) ? failed(me, st, t) : 0;
    }
    if (bad(&st, me->set_time(me->c, t)) || bad(&st, me->set_x(me->c, me->array(y), me->nx)) ||
        bad(&st, me->get_dx(me->c, me->array(ydot), me->nx)))
        return failed(me, st, t);
    return 0;
}

GACPP_EXPORT int gacpp_me_roots(double t, void *y, double *gout, void *user_data)
{
    GacppMe *me = (GacppMe *)user_data;
    int st = fmi2OK;
    if (bad(&st, me->set_time(me->c, t)) || (!me->discrete && bad(&st, me->set_x(me->c, me->array(y), me->nx))) ||
        bad(&st, me->get_z(me->c, gout, me->nz)))
        return failed(me, st, t);
    return 0;
}

/* ------------------------------------------------------------------------------------- RK4 */

static int crossed(const double *before, const double *after, size_t nz)
{
    size_t i;
    for (i = 0; i < nz; i++) {
        double a = before[i], b = after[i];
        if ((a < 0.0 && 0.0 <= b) || (a > 0.0 && 0.0 >= b)) return 1;
    }
    return 0;
}

/* One RK4 step of dt from (t, x) into out (the instance is at (t, x) already when placed); the
 * instance is left at (t + dt, out) with its event indicators in z. k: 4 nx, s: nx doubles. */
static int rk4(GacppMe *me, double t, const double *x, double dt, int placed, double *out, double *z, double *k,
               double *s)
{
    size_t i, nx = me->nx;
    double half = 0.5 * dt, sixth = dt / 6.0;
    double *k1 = k, *k2 = k + nx, *k3 = k + 2 * nx, *k4 = k + 3 * nx;
    int st = fmi2OK;
    me->evaluations += 4;
    if (me->evaluations > me->max_evaluations) {
        me->fault = FAULT_BUDGET;
        me->fault_time = t;
        return -1;
    }
    if (!placed && (bad(&st, me->set_time(me->c, t)) || bad(&st, me->set_x(me->c, x, nx)))) return failed(me, st, t);
    if (bad(&st, me->get_dx(me->c, k1, nx))) return failed(me, st, t);
    for (i = 0; i < nx; i++) s[i] = x[i] + half * k1[i];
    if (bad(&st, me->set_time(me->c, t + half)) || bad(&st, me->set_x(me->c, s, nx)) ||
        bad(&st, me->get_dx(me->c, k2, nx)))
        return failed(me, st, t);
    for (i = 0; i < nx; i++) s[i] = x[i] + half * k2[i];
    if (bad(&st, me->set_x(me->c, s, nx)) || bad(&st, me->get_dx(me->c, k3, nx))) return failed(me, st, t);
    for (i = 0; i < nx; i++) s[i] = x[i] + dt * k3[i];
    if (bad(&st, me->set_time(me->c, t + dt)) || bad(&st, me->set_x(me->c, s, nx)) ||
        bad(&st, me->get_dx(me->c, k4, nx)))
        return failed(me, st, t);
    for (i = 0; i < nx; i++) out[i] = x[i] + sixth * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    if (bad(&st, me->set_x(me->c, out, nx)) || (me->nz && bad(&st, me->get_z(me->c, z, me->nz))))
        return failed(me, st, t);
    return 0;
}

/* fmi2CompletedIntegratorStep: RK4_REACHED, RK4_STEP_EVENT, RK4_TERMINATE or RK4_FAILED. */
static int completed(GacppMe *me, int no_set, double t)
{
    fmi2Boolean enter = fmi2False, stop = fmi2False;
    int st;
    if (!me->needs_completed) return RK4_REACHED;
    st = me->completed(me->c, no_set, &enter, &stop);
    if (st > fmi2Warning) return failed(me, st, t);
    if (stop) return RK4_TERMINATE;
    return enter ? RK4_STEP_EVENT : RK4_REACHED;
}

/*
 * Integrate from *t to target in sub-steps of `step` (the last one shortened to land on target).
 * x (nx) and z (nz) hold the state and the event indicators at *t, the instance is there
 * (placed) when `placed` is set, and all three are at the new *t on return. work: 7 nx + 2 nz
 * doubles. A sign change of an indicator within a sub-step is located by bisection on its
 * length to `tol` s; the loop ends just after it (the indicators have their new sign).
 * *at is the time the instance is at (the last sub-step's t + dt, which may differ from target
 * in the last bit). Returns RK4_REACHED (*t = target), RK4_STATE_EVENT, RK4_STEP_EVENT,
 * RK4_TERMINATE (the completed-step outcome after a state event counts), or RK4_FAILED.
 */
GACPP_EXPORT int gacpp_me_rk4(GacppMe *me, double *t, double *at, double target, double step, double tol, int no_set,
                              int placed, double *x, double *z, double *work)
{
    size_t i, nx = me->nx, nz = me->nz;
    double *x1 = work, *k = work + nx, *s = work + 5 * nx, *xm = work + 6 * nx, *z1 = work + 7 * nx;
    double *zm = z1 + nz, tc = *t;
    double eps = 1e-12 * (fabs(target) > 1.0 ? fabs(target) : 1.0);
    me->fault = FAULT_NONE;
    while (target - tc > eps) {
        int outcome;
        double dt = target - tc <= step * (1 + 1e-9) ? target - tc : step;
        if (rk4(me, tc, x, dt, placed, x1, z1, k, s)) return RK4_FAILED;
        if (nz && crossed(z, z1, nz)) {
            double lo = 0.0, hi = dt;
            while (hi - lo > tol) {
                double mid = 0.5 * (lo + hi);
                if (rk4(me, tc, x, mid, 0, xm, zm, k, s)) return RK4_FAILED;
                if (crossed(z, zm, nz)) {
                    hi = mid;
                    for (i = 0; i < nx; i++) x1[i] = xm[i];
                    for (i = 0; i < nz; i++) z1[i] = zm[i];
                } else {
                    lo = mid;
                }
            }
            tc += hi;
            {
                int st = fmi2OK;
                if (bad(&st, me->set_time(me->c, tc)) || bad(&st, me->set_x(me->c, x1, nx)) ||
                    (nz && bad(&st, me->get_z(me->c, z1, nz))))
                    return failed(me, st, tc);
            }
            for (i = 0; i < nx; i++) x[i] = x1[i];
            for (i = 0; i < nz; i++) z[i] = z1[i];
            *t = *at = tc;
            outcome = completed(me, no_set, tc);
            return outcome == RK4_FAILED || outcome == RK4_TERMINATE ? outcome : RK4_STATE_EVENT;
        }
        *at = tc + dt;
        tc = dt < target - tc ? tc + dt : target;
        for (i = 0; i < nx; i++) x[i] = x1[i];
        for (i = 0; i < nz; i++) z[i] = z1[i];
        *t = tc;
        placed = *at == tc;
        outcome = completed(me, no_set, tc);
        if (outcome != RK4_REACHED) return outcome;
    }
    return RK4_REACHED;
}
