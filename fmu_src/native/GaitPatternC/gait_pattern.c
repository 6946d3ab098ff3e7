/*
 * GaitPatternC: the analytic gait pattern (plants.GaitPattern) as an FMI 2.0 and FMI 3.0
 * co-simulation FMU in C, on the project's framework (fmu_src/native/cs_core.h).  The contract
 * of GaitPattern.fmu without its csv_path parameter: the variable table comes from that FMU's
 * model description, generated at build time into gait_pattern_vars.h by gacpp/fmu/native.py.
 *
 *     theta_ref(t) = base_angle + bump * sin(pi s)^2,   s = (t - t_phase_start) / T_phase
 *
 * phases alternating (stance first unless start_in_stance is false); theta_ref_preview is the
 * pattern preview_s ahead.  Outputs at a communication point are the pattern at t0 + k h (no
 * accumulated rounding), computed with the operations of plants/gait.py in the same order.
 */

#include <math.h>
#include <stdio.h>
#include <string.h>

#include "cs_core.h"
#include "gait_pattern_vars.h"

#ifndef GAIT_PATTERN_GUID
#define GAIT_PATTERN_GUID "@GUID@"
#endif

/* The variables this file implements; the build refuses a generated table that differs.
 * cs-variables: stance_duration swing_duration start_in_stance base_angle stance_bump swing_bump preview_s
 * theta_ref stance theta_ref_preview */

#define PI 3.141592653589793       /* math.pi */
#define SWITCH_TOLERANCE 1e-9       /* plants.gait.SWITCH_TOLERANCE */

typedef struct { /* memory: the time grid of the steps */
    double h, t_base, k;
    int has_h;
} Memory;

typedef struct { double d, a; int stance; } Phase;

static void phases(const Vars *v, Phase *first, Phase *second)
{
    Phase st = {v->stance_duration, v->stance_bump, 1}, sw = {v->swing_duration, v->swing_bump, 0};
    *first = v->start_in_stance ? st : sw;
    *second = v->start_in_stance ? sw : st;
}

/* GaitPattern.reference of the analytic pattern */
static double reference(const Vars *v, double t, int *stance)
{
    Phase p1, p2;
    double cycle = v->stance_duration + v->swing_duration, s, a, r, sn;
    phases(v, &p1, &p2);
    if (t <= 0.0) {
        s = 0.0; a = p1.a; *stance = p1.stance;
    } else {
        double k = floor(t / cycle);
        r = t - k * cycle;
        if (r >= cycle - SWITCH_TOLERANCE) r = 0.0;
        else if (r < 0.0) r = 0.0; /* rounding of k * cycle */
        if (r < p1.d - SWITCH_TOLERANCE) {
            s = r / p1.d; a = p1.a; *stance = p1.stance;
        } else {
            double r2 = r - p1.d;
            if (r2 < 0.0) r2 = 0.0;
            s = r2 / p2.d; a = p2.a; *stance = p2.stance;
        }
    }
    sn = sin(PI * s);
    return v->base_angle + a * sn * sn;
}

static void publish(Vars *v, double t)
{
    int ignored;
    v->theta_ref = reference(v, t, &v->stance);
    v->theta_ref_preview = reference(v, t + v->preview_s, &ignored);
}

static void initial_outputs(cs_instance *inst) { publish((Vars *)cs_vars(inst), cs_start_time(inst)); }

static cs_result setup(cs_instance *inst, char *why, size_t size)
{
    Memory *m = (Memory *)cs_memory(inst);
    (void)why;
    (void)size;
    memset(m, 0, sizeof *m);
    m->t_base = cs_start_time(inst);
    initial_outputs(inst);
    return CS_OK;
}

static cs_result step(cs_instance *inst, double t, double h, char *why, size_t size)
{
    Memory *m = (Memory *)cs_memory(inst);
    (void)why;
    (void)size;
    if (!m->has_h || h != m->h) { /* time on the grid t0 + k h while the step size stays the same */
        m->t_base = t;
        m->h = h;
        m->has_h = 1;
        m->k = 0.0;
    }
    m->k += 1.0;
    publish((Vars *)cs_vars(inst), m->t_base + m->k * h);
    return CS_OK;
}

static const char *memory_problem(const cs_instance *inst)
{
    const Memory *m = (const Memory *)cs_memory(inst);
    if (!isfinite(m->h) || !isfinite(m->t_base) || !isfinite(m->k))
        return "a value of the pattern's memory is not finite";
    if (m->has_h & ~1) return "a flag is neither 0 nor 1";
    return NULL;
}

const cs_model CS_MODEL = {
    "GaitPatternC", GAIT_PATTERN_GUID, 1u, VARIABLES, N_VARIABLES, sizeof(Vars), sizeof(Memory), 0, STEP_SIZE_VR,
    initial_outputs, setup, step, memory_problem,
};
