/*
 * ExoKneeIdealC: the `ideal` scenario of the gacpp knee plant as an FMI 2.0 and FMI 3.0
 * co-simulation FMU written in C (no Python inside), for the plant role.  The FMI side is the
 * project's framework (fmu_src/native/cs_core.h); this file is the model.
 *
 *     stance:  J_st theta'' + B_st theta' = u + m_st g l_st sin(theta)
 *     swing:   J_sw theta'' + B_sw theta' = u - m_sw g l_sw sin(theta)
 *     u = clip(tau, -tau_max, tau_max), tau and stance held over each communication step
 *
 * theta is knee flexion (rad, 0 straight, positive flexing), omega = theta' (rad/s).  The
 * outputs are the state at the current communication point (no direct feed-through).
 *
 * Integrator: exponential time differencing, fourth order (Cox-Matthews ETDRK4), with the
 * damping as the linear part: x = (theta, omega), x' = L x + (0, n(theta)),
 * L = [[0, 1], [0, -B/J]], n = (u +- m g l sin(theta)) / J.  The stiff part (B/J = 2095 1/s in
 * stance, h B/J = 2.1 at 1 ms) is integrated exactly; its matrix functions reduce to scalar
 * phi-functions of -dt B/J (see etd_coefficients).  The gravity term is sampled at the stages;
 * m equal sub-steps per communication step, m = ceil(h * max(16000 1/s, 170 sqrt(m g l / J))):
 * 16 per 1-ms step in both phases.  Measured on the walking loop's commands against DOP853
 * (rtol 2.2e-14): see README.md ("Integrator and accuracy").
 *
 * The build (gacpp/fmu/native.py) replaces the GUID placeholder below by the GUID of the model
 * description (modelDescription.xml beside this file, whose value references and start values
 * agree with the table below: the paper's numbers are the same @CS_...@ facts in both, and
 * tests/test_c_plant.py checks it through the binary).
 */

#include <math.h>
#include <stdio.h>
#include <string.h>

#include "cs_core.h"

#ifndef EXOKNEE_GUID
#define EXOKNEE_GUID "@GUID@"
#endif

#define MIN_SUBSTEP_RATE 16000.0 /* sub-steps per second of h, at least (16 per 1-ms step) */
#define GRAVITY_SUBSTEPS 170.0   /* sub-steps per unit of h sqrt(m g l / J), at least */
/* longest step: 62.5 s with the defaults; a step at the bound takes about 0.1 s (1e8 took 10 s,
 * beyond the 5 s that any FMI call of this project's FMUs may take) */
#define MAX_SUBSTEPS 1.0e6

typedef struct {
    double J_stance, B_stance, m_stance, l_stance, J_swing, B_swing, m_swing, l_swing, g, tau_max, theta0, omega0;
    double tau;
    int stance;
    double theta, omega;
} Vars;

static const char *positive(double v) { return v > 0.0 ? NULL : "it must be > 0"; }
static const char *nonnegative(double v) { return v >= 0.0 ? NULL : "it must be >= 0"; }

#define PARAM(name, start, check) \
    {#name, CS_REAL, CS_PARAMETER, CS_FIXED, offsetof(Vars, name), 1, start, 0, 0, 0, 0, check, 0, 0}

/* Defaults: Table 2 means, g and the torque limit of gacpp/core/paper.py (the `ideal` scenario of
 * plants.KneePlantConfig), through the generated cs_facts.h. */
static const cs_variable VARIABLES[] = {
    PARAM(J_stance, CS_TABLE2_J_STANCE, positive),
    PARAM(B_stance, CS_TABLE2_B_STANCE, nonnegative),
    PARAM(m_stance, CS_TABLE2_M_STANCE, nonnegative),
    PARAM(l_stance, CS_TABLE2_L_STANCE, nonnegative),
    PARAM(J_swing, CS_TABLE2_J_SWING, positive),
    PARAM(B_swing, CS_TABLE2_B_SWING, nonnegative),
    PARAM(m_swing, CS_TABLE2_M_SWING, nonnegative),
    PARAM(l_swing, CS_TABLE2_L_SWING, nonnegative),
    PARAM(g, CS_PAPER_G, nonnegative),
    PARAM(tau_max, CS_PAPER_TAU_MAX, positive),
    PARAM(theta0, 0.08726646259971647, NULL), /* 5 deg */
    PARAM(omega0, 0.0, NULL),
    {"tau", CS_REAL, CS_INPUT, CS_CONTINUOUS, offsetof(Vars, tau), 1, 0.0, 0, 0, 0, 0, NULL, 0, 0},
    {"stance", CS_BOOLEAN, CS_INPUT, CS_DISCRETE, offsetof(Vars, stance), 1, 1.0, 0, 0, 0, 0, NULL, 0, 0},
    {"theta", CS_REAL, CS_OUTPUT, CS_CONTINUOUS, offsetof(Vars, theta), 0, 0.0, 0, 0, 0, 0, NULL, 0, 0},
    {"omega", CS_REAL, CS_OUTPUT, CS_CONTINUOUS, offsetof(Vars, omega), 0, 0.0, 0, 0, 0, 0, NULL, 0, 0},
};

/* Coefficients of one ETDRK4 sub-step (see etd_coefficients). */
typedef struct {
    double a, dt; /* the key */
    double e01, e11, h01, h11, qt, qb, f1t, f1b, f2t, f2b, f3t, f3b;
} Etd;

/* Derived data: the coefficient sets of the last two (a, dt) pairs (stance and swing at a fixed
 * step), a pure function of the key, so not part of the FMU state. */
typedef struct {
    Etd etd[2];
    int etd_valid[2];
    int etd_last;
} Cache;

typedef struct {
    double a;          /* B / J (1/s): the linear, stiff part */
    double k_over_j;   /* +-m g l / J (1/s^2): gravity, + in stance (destabilising), - in swing */
    double u_over_j;   /* saturated torque / J (rad/s^2) */
    double rate;       /* sub-steps per second of h */
} Phase;

static void phase_of(const Vars *m, Phase *ph)
{
    double J, B, K, u, g_rate;
    if (m->stance) {
        J = m->J_stance;
        B = m->B_stance;
        K = m->m_stance * m->g * m->l_stance;    /* destabilising */
    } else {
        J = m->J_swing;
        B = m->B_swing;
        K = -(m->m_swing * m->g * m->l_swing);   /* restoring */
    }
    u = m->tau;
    if (u > m->tau_max) u = m->tau_max;
    else if (u < -m->tau_max) u = -m->tau_max;
    ph->a = B / J;
    ph->k_over_j = K / J;
    ph->u_over_j = u / J;
    g_rate = GRAVITY_SUBSTEPS * sqrt(fabs(ph->k_over_j));
    ph->rate = g_rate > MIN_SUBSTEP_RATE ? g_rate : MIN_SUBSTEP_RATE;
}

static double substeps_needed(const Phase *ph, double h)
{
    double n = ceil(h * ph->rate * (1.0 - 1e-12)); /* 1 ms at 16000/s: 16, not 17 by rounding */
    return n < 1.0 ? 1.0 : n;
}

/* phi_0 .. phi_4 of z (phi_0 = exp, phi_{k+1}(z) = (phi_k(z) - 1/k!) / z, phi_k(0) = 1/k!).
 * Small |z|: the Taylor series sum_j z^j / (j + k)!, which has no cancellation; otherwise the
 * recurrence from exp(z), whose divisions by |z| >= 1 do not amplify rounding much. */
static void phi_functions(double z, double phi[5])
{
    static const double inv_fact[5] = {1.0, 1.0, 0.5, 1.0 / 6.0, 1.0 / 24.0};
    int k, j;
    if (fabs(z) < 1.0) {
        for (k = 0; k < 5; k++) {
            double term = inv_fact[k], sum = 0.0;
            for (j = 1; j < 40 && term != 0.0; j++) {
                sum += term;
                term *= z / (double)(j + k);
                if (fabs(term) < 1e-17 * fabs(sum)) { sum += term; break; }
            }
            phi[k] = sum;
        }
    } else {
        phi[0] = exp(z);
        for (k = 0; k < 4; k++) phi[k + 1] = (phi[k] - inv_fact[k]) / z;
    }
}

/* Coefficients of one ETDRK4 sub-step of length dt for x = (theta, omega),
 * x' = L x + (0, n(theta)), L = [[0, 1], [0, -a]], n = u/J + (K/J) sin(theta).
 * For M = dt L (eigenvalues 0 and z = -a dt) any function f gives
 * f(M) = [[f(0), dt (f(z) - f(0)) / z], [0, f(z)]], and (phi_k(z) - phi_k(0)) / z = phi_{k+1}(z),
 * so phi_k(M) applied to (0, n) is (dt phi_{k+1}(z) n, phi_k(z) n): scalar functions only. */
static void etd_coefficients(double a, double dt, Etd *c)
{
    double p[5], q[5], hh = 0.5 * dt;
    phi_functions(-a * dt, p);
    phi_functions(-a * hh, q);
    c->a = a;
    c->dt = dt;
    c->e01 = dt * p[1];             /* exp(M) = [[1, e01], [0, e11]] */
    c->e11 = p[0];
    c->h01 = hh * q[1];             /* exp(M/2) = [[1, h01], [0, h11]] */
    c->h11 = q[0];
    c->qt = hh * hh * q[2];         /* (dt/2) phi_1(M/2) (0, 1) */
    c->qb = hh * q[1];
    c->f1t = dt * dt * (p[2] - 3.0 * p[3] + 4.0 * p[4]);  /* dt (phi1 - 3 phi2 + 4 phi3)(M) (0, 1) */
    c->f1b = dt * (p[1] - 3.0 * p[2] + 4.0 * p[3]);
    c->f2t = 2.0 * dt * dt * (p[3] - 2.0 * p[4]);         /* 2 dt (phi2 - 2 phi3)(M) (0, 1) */
    c->f2b = 2.0 * dt * (p[2] - 2.0 * p[3]);
    c->f3t = dt * dt * (4.0 * p[4] - p[3]);               /* dt (4 phi3 - phi2)(M) (0, 1) */
    c->f3b = dt * (4.0 * p[3] - p[2]);
}

static const Etd *coefficients(Cache *cache, double a, double dt)
{
    int i;
    for (i = 0; i < 2; i++)
        if (cache->etd_valid[i] && cache->etd[i].a == a && cache->etd[i].dt == dt) {
            cache->etd_last = i;
            return &cache->etd[i];
        }
    i = 1 - cache->etd_last; /* replace the one not used last */
    etd_coefficients(a, dt, &cache->etd[i]);
    cache->etd_valid[i] = 1;
    cache->etd_last = i;
    return &cache->etd[i];
}

/* Cox-Matthews ETDRK4, m sub-steps.  With n(.) of the angle only:
 *   A = E2 x + q n(x),  B = E2 x + q n(A),  C = E2 A + q (2 n(B) - n(x)),
 *   x+ = E x + f1 n(x) + f2 (n(A) + n(B)) + f3 n(C). */
static void integrate(const Phase *ph, const Etd *c, long m, double *theta, double *omega)
{
    const double uj = ph->u_over_j, kj = ph->k_over_j;
    double th = *theta, w = *omega;
    long i;
    for (i = 0; i < m; i++) {
        double nx = uj + kj * sin(th);
        double b0 = th + c->h01 * w, b1 = c->h11 * w;           /* E2 x */
        double a0 = b0 + c->qt * nx, a1 = b1 + c->qb * nx;
        double na = uj + kj * sin(a0);
        double nb = uj + kj * sin(b0 + c->qt * na);
        double nc = uj + kj * sin(a0 + c->h01 * a1 + c->qt * (2.0 * nb - nx));
        double s = na + nb;
        double th_next = th + c->e01 * w + c->f1t * nx + c->f2t * s + c->f3t * nc;
        w = c->e11 * w + c->f1b * nx + c->f2b * s + c->f3b * nc;
        th = th_next;
    }
    *theta = th;
    *omega = w;
}

/* ------------------------------------------------------------------------------ the hooks */

static void initial_outputs(cs_instance *inst)
{
    Vars *v = (Vars *)cs_vars(inst);
    v->theta = v->theta0;
    v->omega = v->omega0;
}

static cs_result setup(cs_instance *inst, char *why, size_t size)
{
    (void)why;
    (void)size;
    initial_outputs(inst);
    return CS_OK;
}

static cs_result step(cs_instance *inst, double t, double h, char *why, size_t size)
{
    Vars *v = (Vars *)cs_vars(inst);
    Phase ph;
    double n, theta = v->theta, omega = v->omega;
    char a[CS_NUM_SIZE], b[CS_NUM_SIZE];
    (void)t;
    phase_of(v, &ph);
    n = substeps_needed(&ph, h);
    if (n > MAX_SUBSTEPS) {
        snprintf(why, size, "the step is too long for the integrator (more than 1e6 sub-steps); the longest step "
                 "for these parameters is %s s", cs_num(MAX_SUBSTEPS / ph.rate, a));
        return CS_ERROR;
    }
    integrate(&ph, coefficients((Cache *)cs_derived(inst), ph.a, h / n), (long)n, &theta, &omega);
    if (!isfinite(theta) || !isfinite(omega)) { /* the outputs keep the values at t */
        snprintf(why, size, "the step produced a non-finite state (theta=%s, omega=%s); the outputs keep the values "
                 "at t", cs_num(theta, a), cs_num(omega, b));
        return CS_DISCARD;
    }
    v->theta = theta;
    v->omega = omega;
    return CS_OK;
}

const cs_model CS_MODEL = {
    "ExoKneeIdealC", EXOKNEE_GUID, 1u, VARIABLES, sizeof VARIABLES / sizeof VARIABLES[0],
    sizeof(Vars), 0, sizeof(Cache), -1, initial_outputs, setup, step, NULL,
};
