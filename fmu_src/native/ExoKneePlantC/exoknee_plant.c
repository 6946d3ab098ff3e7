/*
 * ExoKneePlantC: the hybrid knee plant of the WalkON Suit (plants.KneePlant, plants/README.md)
 * as an FMI 2.0 and 3.0 co-simulation FMU in C, on the project's framework (fmu_src/native/cs_core.h).
 * The contract of ExoKneePlant.fmu: its variable table, start values and bounds come from that
 * FMU's model description, generated at build time into exoknee_plant_vars.h by
 * gacpp/fmu/native.py.  Every scenario and switch of the Python plant, the wearer's factors and
 * their drift, the same random draws (numpy's SeedSequence, PCG64 and Generator, written here),
 * and the same numbers: every operation of plants/{knee,integrators,drivetrain,disturbance}.py
 * is done in the same order, and what numpy hands to OpenBLAS is done as OpenBLAS does it
 * (README.md here, "Equal to the Python plant").
 *
 *     stance:  J_st theta'' + B_st theta' = tau + m_st g l_st sin(theta) + d_h(t)
 *     swing:   J_sw theta'' + B_sw theta' = tau - m_sw g l_sw sin(theta) + d_h(t)
 *
 * integrated by ETDRK4 with the linear part (damping, transmission, actuator lag, gravity
 * linearised at a 0.05-rad cell) exact; piecewise linear with backlash and friction.
 *
 * exoknee_plant_coefficients, exoknee_plant_config, exoknee_plant_memory, exoknee_pcg64 and
 * exoknee_fma are exported for the tests only (tests/test_native_plant.py, tests/test_pcg64.py).
 */

#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "cs_core.h"
#include "exoknee_plant_vars.h"

#ifndef EXOKNEE_PLANT_GUID
#define EXOKNEE_PLANT_GUID "@GUID@"
#endif

/* The variables this file implements; the build refuses a generated table that differs.
 * cs-variables: scenario actuator compliance quantization delay variation disturbance backlash friction
 * J_stance B_stance m_stance l_stance J_swing B_swing m_swing l_swing g tau_max theta0 omega0
 * actuator_bandwidth_hz motor_inertia transmission_stiffness transmission_damping encoder_counts delay_s
 * J_stance_min J_stance_max B_stance_min B_stance_max J_swing_min J_swing_max B_swing_min B_swing_max
 * slant_torque_max slant_ramp_min slant_ramp_max crutch_count_min crutch_count_max crutch_torque_min
 * crutch_torque_max crutch_duration_min crutch_duration_max crutch_onset_min crutch_onset_max seed
 * backlash_arcmin friction_torque friction_velocity J_stance_factor B_stance_factor J_swing_factor
 * B_swing_factor J_stance_drift B_stance_drift J_swing_drift B_swing_drift drift_start drift_duration
 * tau stance theta omega theta_true tau_applied d_human J B */

#define PI 3.141592653589793   /* math.pi */
#define CELL 0.05              /* plants.knee._CELL: width of the gravity linearisation cells (rad) */
#define SNAP 1e-9              /* plants.knee._SNAP */
#define MODE_DEPTH 6           /* plants.knee._MODE_DEPTH: halvings of a sub-step that leaves its mode */
#define NX 5                   /* the largest state: motor angle, velocity, load angle, velocity, tau_a */
#define NM (4 * NX)            /* the augmented matrix of the phi-functions */
#define PULSES_MAX 10          /* crutch_count_max <= 10 (plants.BOUNDS) */
#define PENDING_MAX 1024       /* commands in flight with the delay (delay_s / h < 1023) */
#define CACHE_SETS 64          /* coefficient sets cached: CACHE_SETS x CACHE_WAYS */
#define CACHE_WAYS 8
#define TODO_MAX (2 * (1 << MODE_DEPTH) + 2 * MODE_DEPTH + 2) /* the sub-steps of a modal step waiting */

enum { SC_IDEAL = 0, SC_WALKON, SC_BACKLASH, N_SCENARIOS };
enum { SW_ACTUATOR = 0, SW_COMPLIANCE, SW_QUANTIZATION, SW_DELAY, SW_VARIATION, SW_DISTURBANCE, SW_BACKLASH,
       SW_FRICTION, N_SWITCHES };

/* plants/scenarios.py: the switches of each scenario (walkon: the first six; backlash: walkon and the play) */
static const int SCENARIO_SWITCHES[N_SCENARIOS][N_SWITCHES] = {
    {0, 0, 0, 0, 0, 0, 0, 0}, {1, 1, 1, 1, 1, 1, 0, 0}, {1, 1, 1, 1, 1, 1, 1, 0}};
#define BACKLASH_DAMPING 0.05  /* the backlash scenario's contact damping (N m s/rad) */
#define BACKLASH_ARCMIN 3.0

/* ============================================================================ configuration */

/* plants.KneePlantConfig as the plant uses it: the scenario's values, the switches and what the
 * host set (doubles first, then ints: no padding inside). */
typedef struct {
    double J_stance, B_stance, m_stance, l_stance, J_swing, B_swing, m_swing, l_swing, g, tau_max, theta0, omega0, t0;
    double actuator_bandwidth_hz, motor_inertia, transmission_stiffness, transmission_damping, delay_s;
    double J_stance_min, J_stance_max, B_stance_min, B_stance_max, J_swing_min, J_swing_max, B_swing_min, B_swing_max;
    double slant_torque_max, slant_ramp_min, slant_ramp_max, crutch_torque_min, crutch_torque_max;
    double crutch_duration_min, crutch_duration_max, crutch_onset_min, crutch_onset_max;
    double backlash_arcmin, friction_torque, friction_velocity;
    double J_stance_factor, B_stance_factor, J_swing_factor, B_swing_factor;
    double J_stance_drift, B_stance_drift, J_swing_drift, B_swing_drift, drift_start, drift_duration;
    int sw[N_SWITCHES];
    int encoder_counts, crutch_count_min, crutch_count_max, seed;
} Config;

/* Where each quantity sits in the state vector (plants.drivetrain.Layout) and the constants the
 * step uses. */
typedef double (*Fma)(double, double, double);

typedef struct {
    int n, ith, iom, ita, ifr, compliance, actuator, backlash, friction, modal, quant, delay, variation, disturbance;
    double half_play, fv, tau_max, D, q, mgl_st, mgl_sw;
    Fma fma;     /* the C library's fma when it rounds correctly, else fma_emulated */
    Fma mm_fma;  /* for the matrix products: NULL for the processor's FMA instruction, else fma */
} Layout;

#define CFG(name) {#name, offsetof(Config, name), 0}
#define CFGI(name) {#name, offsetof(Config, name), 1}
typedef struct { const char *name; size_t offset; int is_int; } Field;
/* every field of plants.KneePlantConfig (exoknee_plant_config answers them by name) */
static const Field FIELDS[] = {
    CFG(J_stance), CFG(B_stance), CFG(m_stance), CFG(l_stance), CFG(J_swing), CFG(B_swing), CFG(m_swing),
    CFG(l_swing), CFG(g), CFG(tau_max), CFG(theta0), CFG(omega0), CFG(t0),
    {"actuator", offsetof(Config, sw) + SW_ACTUATOR * sizeof(int), 2}, CFG(actuator_bandwidth_hz),
    {"compliance", offsetof(Config, sw) + SW_COMPLIANCE * sizeof(int), 2}, CFG(motor_inertia),
    CFG(transmission_stiffness), CFG(transmission_damping),
    {"quantization", offsetof(Config, sw) + SW_QUANTIZATION * sizeof(int), 2}, CFGI(encoder_counts),
    {"delay", offsetof(Config, sw) + SW_DELAY * sizeof(int), 2}, CFG(delay_s),
    {"variation", offsetof(Config, sw) + SW_VARIATION * sizeof(int), 2}, CFG(J_stance_min), CFG(J_stance_max),
    CFG(B_stance_min), CFG(B_stance_max), CFG(J_swing_min), CFG(J_swing_max), CFG(B_swing_min), CFG(B_swing_max),
    {"disturbance", offsetof(Config, sw) + SW_DISTURBANCE * sizeof(int), 2}, CFG(slant_torque_max),
    CFG(slant_ramp_min), CFG(slant_ramp_max), CFGI(crutch_count_min), CFGI(crutch_count_max),
    CFG(crutch_torque_min), CFG(crutch_torque_max), CFG(crutch_duration_min), CFG(crutch_duration_max),
    CFG(crutch_onset_min), CFG(crutch_onset_max), CFGI(seed),
    {"backlash", offsetof(Config, sw) + SW_BACKLASH * sizeof(int), 2}, CFG(backlash_arcmin),
    {"friction", offsetof(Config, sw) + SW_FRICTION * sizeof(int), 2}, CFG(friction_torque),
    CFG(friction_velocity), CFG(J_stance_factor), CFG(B_stance_factor), CFG(J_swing_factor), CFG(B_swing_factor),
    CFG(J_stance_drift), CFG(B_stance_drift), CFG(J_swing_drift), CFG(B_swing_drift), CFG(drift_start),
    CFG(drift_duration),
};
#define N_FIELDS (sizeof FIELDS / sizeof FIELDS[0])

static double field_value(const Config *c, const Field *f)
{
    const unsigned char *p = (const unsigned char *)c + f->offset;
    return f->is_int ? (double)*(const int *)p : *(const double *)p;
}

static const Field *field_named(const char *name)
{
    size_t i;
    for (i = 0; i < N_FIELDS; i++)
        if (strcmp(FIELDS[i].name, name) == 0) return &FIELDS[i];
    return NULL;
}

/* The configuration of fmu_src/gacpp_plant_fmu.py's _config(): the scenario, each switch that is
 * not -1, and every parameter the host set (one it did not set takes the scenario's value: the
 * start values are ideal's and walkon's; backlash has its own contact damping and play). */
static void resolve(const cs_instance *inst, Config *c)
{
    const Vars *v = (const Vars *)cs_vars(inst);
    const int switches[N_SWITCHES] = {v->actuator, v->compliance, v->quantization, v->delay, v->variation,
                                      v->disturbance, v->backlash, v->friction};
    int sc = v->scenario >= 0 && v->scenario < N_SCENARIOS ? v->scenario : SC_IDEAL, i;
    memset(c, 0, sizeof *c);
    c->J_stance = v->J_stance; c->B_stance = v->B_stance; c->m_stance = v->m_stance; c->l_stance = v->l_stance;
    c->J_swing = v->J_swing; c->B_swing = v->B_swing; c->m_swing = v->m_swing; c->l_swing = v->l_swing;
    c->g = v->g; c->tau_max = v->tau_max; c->theta0 = v->theta0; c->omega0 = v->omega0;
    c->t0 = cs_start_time(inst);
    c->actuator_bandwidth_hz = v->actuator_bandwidth_hz; c->motor_inertia = v->motor_inertia;
    c->transmission_stiffness = v->transmission_stiffness;
    c->transmission_damping = (sc == SC_BACKLASH && !cs_was_set(inst, VR_transmission_damping))
                                  ? BACKLASH_DAMPING : v->transmission_damping;
    c->delay_s = v->delay_s;
    c->J_stance_min = v->J_stance_min; c->J_stance_max = v->J_stance_max;
    c->B_stance_min = v->B_stance_min; c->B_stance_max = v->B_stance_max;
    c->J_swing_min = v->J_swing_min; c->J_swing_max = v->J_swing_max;
    c->B_swing_min = v->B_swing_min; c->B_swing_max = v->B_swing_max;
    c->slant_torque_max = v->slant_torque_max; c->slant_ramp_min = v->slant_ramp_min;
    c->slant_ramp_max = v->slant_ramp_max; c->crutch_torque_min = v->crutch_torque_min;
    c->crutch_torque_max = v->crutch_torque_max; c->crutch_duration_min = v->crutch_duration_min;
    c->crutch_duration_max = v->crutch_duration_max; c->crutch_onset_min = v->crutch_onset_min;
    c->crutch_onset_max = v->crutch_onset_max;
    c->backlash_arcmin = (sc == SC_BACKLASH && !cs_was_set(inst, VR_backlash_arcmin)) ? BACKLASH_ARCMIN
                                                                                      : v->backlash_arcmin;
    c->friction_torque = v->friction_torque; c->friction_velocity = v->friction_velocity;
    c->J_stance_factor = v->J_stance_factor; c->B_stance_factor = v->B_stance_factor;
    c->J_swing_factor = v->J_swing_factor; c->B_swing_factor = v->B_swing_factor;
    c->J_stance_drift = v->J_stance_drift; c->B_stance_drift = v->B_stance_drift;
    c->J_swing_drift = v->J_swing_drift; c->B_swing_drift = v->B_swing_drift;
    c->drift_start = v->drift_start; c->drift_duration = v->drift_duration;
    for (i = 0; i < N_SWITCHES; i++) c->sw[i] = switches[i] >= 0 ? switches[i] != 0 : SCENARIO_SWITCHES[sc][i];
    c->encoder_counts = v->encoder_counts; c->crutch_count_min = v->crutch_count_min;
    c->crutch_count_max = v->crutch_count_max; c->seed = v->seed;
}

/* A field's value as Python's repr shows it (an int field without a decimal point). */
static const char *repr_field(const Config *c, const Field *f, char buf[CS_NUM_SIZE])
{
    if (f->is_int == 1) {
        snprintf(buf, CS_NUM_SIZE, "%d", (int)field_value(c, f));
        return buf;
    }
    if (f->is_int == 2) return field_value(c, f) != 0.0 ? "True" : "False";
    return cs_num(field_value(c, f), buf);
}

/* KneePlantConfig.wearer_factors: (factor on J, factor on B) of a phase at plant time t */
static void wearer_factors(const Config *c, int stance, double t, double *fj, double *fb)
{
    double r = ((t - c->t0) - c->drift_start) / c->drift_duration;
    r = r < 0.0 ? 0.0 : (r > 1.0 ? 1.0 : r);
    if (stance) {
        *fj = c->J_stance_factor + c->J_stance_drift * r;
        *fb = c->B_stance_factor + c->B_stance_drift * r;
    } else {
        *fj = c->J_swing_factor + c->J_swing_drift * r;
        *fb = c->B_swing_factor + c->B_swing_drift * r;
    }
}

/* The checks of KneePlantConfig.validate that the variable table cannot make (the bounds of a
 * set value are the table's; t0 comes from fmi2SetupExperiment), in its order and with its
 * texts: 0, or -1 with the reason. */
static int validate(const Config *c, char *why, size_t size)
{
    static const char *const PAIRS[][2] = {
        {"J_stance_min", "J_stance_max"}, {"B_stance_min", "B_stance_max"}, {"J_swing_min", "J_swing_max"},
        {"B_swing_min", "B_swing_max"}, {"slant_ramp_min", "slant_ramp_max"},
        {"crutch_count_min", "crutch_count_max"}, {"crutch_torque_min", "crutch_torque_max"},
        {"crutch_duration_min", "crutch_duration_max"}, {"crutch_onset_min", "crutch_onset_max"}};
    static const char *const WEARER[][2] = {{"J_stance_factor", "J_stance_drift"},
                                            {"B_stance_factor", "B_stance_drift"},
                                            {"J_swing_factor", "J_swing_drift"}, {"B_swing_factor", "B_swing_drift"}};
    static const double WEARER_BOUNDS[][2] = {{0.1, 10.0}, {0.0, 10.0}, {0.1, 10.0}, {0.0, 10.0}};
    char a[CS_NUM_SIZE], b[CS_NUM_SIZE], d[CS_NUM_SIZE], e[CS_NUM_SIZE];
    size_t i;
    if (!(c->t0 >= -1e9 && c->t0 <= 1e9)) {
        int low = c->t0 < -1e9;
        snprintf(why, size, "ValueError: KneePlantConfig.t0 = %s: expected a value %s %s s, the %s of its range "
                 "[-1000000000.0, 1000000000.0]", cs_num(c->t0, a), low ? ">=" : "<=",
                 low ? "-1000000000.0" : "1000000000.0", low ? "minimum" : "maximum");
        return -1;
    }
    for (i = 0; i < sizeof PAIRS / sizeof PAIRS[0]; i++) {
        const Field *lo = field_named(PAIRS[i][0]), *hi = field_named(PAIRS[i][1]);
        if (field_value(c, lo) > field_value(c, hi)) {
            snprintf(why, size, "ValueError: KneePlantConfig.%s = %s: expected a value >= %s = %s", hi->name,
                     repr_field(c, hi, a), lo->name, repr_field(c, lo, b));
            return -1;
        }
    }
    for (i = 0; i < 4; i++) {
        const Field *f = field_named(WEARER[i][0]), *dr = field_named(WEARER[i][1]);
        double end = field_value(c, f) + field_value(c, dr);
        if (!(WEARER_BOUNDS[i][0] <= end && end <= WEARER_BOUNDS[i][1])) {
            snprintf(why, size, "ValueError: KneePlantConfig.%s = %s: expected a value that keeps %s + %s = %s within "
                     "the factor's range [%s, %s]", dr->name, cs_num(field_value(c, dr), a), f->name, dr->name,
                     cs_num(end, b), cs_num(WEARER_BOUNDS[i][0], d), cs_num(WEARER_BOUNDS[i][1], e));
            return -1;
        }
    }
    if (c->sw[SW_BACKLASH] && !c->sw[SW_COMPLIANCE]) {
        snprintf(why, size, "ValueError: KneePlantConfig.backlash = True: expected False without compliance (the "
                 "play sits in the two-mass transmission: set compliance=True)");
        return -1;
    }
    if (c->sw[SW_COMPLIANCE]) {
        const char *names[4] = {"J_stance", "J_swing", "J_stance_min", "J_swing_min"};
        double values[4] = {c->J_stance, c->J_swing, c->J_stance_min, c->J_swing_min};
        double fst = c->J_stance_factor + c->J_stance_drift, fsw = c->J_swing_factor + c->J_swing_drift;
        double factors[4], best = 0.0;
        int k, which = -1, n = c->sw[SW_VARIATION] ? 4 : 2;
        fst = fst < c->J_stance_factor ? fst : c->J_stance_factor; /* min(factor, factor + drift) */
        fsw = fsw < c->J_swing_factor ? fsw : c->J_swing_factor;
        factors[0] = factors[2] = fst;
        factors[1] = factors[3] = fsw;
        for (k = 0; k < n; k++) {
            double value = factors[k] != 1.0 ? values[k] * factors[k] : values[k];
            if (which < 0 || value < best) {
                which = k;
                best = value;
            }
        }
        if (!(c->motor_inertia < best)) {
            char label[128];
            if (factors[which] != 1.0)
                snprintf(label, sizeof label, "%s x %s (the smallest J_%s factor)", names[which],
                         cs_num(factors[which], d), (which & 1) ? "swing" : "stance");
            else
                snprintf(label, sizeof label, "%s", names[which]);
            snprintf(why, size, "ValueError: KneePlantConfig.motor_inertia = %s: expected a value below the smallest "
                     "total inertia the plant can take (%s = %s kg m^2), since the load side gets J - motor_inertia",
                     cs_num(c->motor_inertia, a), label, cs_num(best, b));
            return -1;
        }
    }
    return 0;
}

/* ================================================================== a correctly rounded fma */
/*
 * The matrix products must round as OpenBLAS's FMA instructions do (see matmul): the C library's
 * fma() does on glibc, but not everywhere (mingw-w64's was measured off by an ulp in 15 % of
 * cancelling cases).  fma_emulated is Boldo and Melquiond's emulation ("Emulation of FMA and
 * correctly rounded sums: proved algorithms using rounding to odd", IEEE TC 57(4), 2008): the
 * exact product (Dekker, Veltkamp's split), an exact sum, one addition rounded to odd and a last
 * rounding to nearest.  It is exact while nothing overflows or underflows; outside that range it
 * hands over to fma().  The layout takes the C library's fma() when it agrees with the emulation
 * on a fixed set of hard cases (libm_fma_is_exact), the emulation otherwise; the matrix products
 * take the processor's FMA instruction where there is one (matmul_fma3).
 */

static void two_product(double a, double b, double *hi, double *lo)
{
    const double split = 134217729.0; /* 2^27 + 1 */
    double t = split * a, ah = t - (t - a), al = a - ah, bh, bl;
    t = split * b;
    bh = t - (t - b);
    bl = b - bh;
    *hi = a * b;
    *lo = ((ah * bh - *hi) + ah * bl + al * bh) + al * bl;
}

static void two_sum(double a, double b, double *s, double *e)
{
    double bp, ap;
    *s = a + b;
    bp = *s - a;
    ap = *s - bp;
    *e = (a - ap) + (b - bp);
}

static double add_round_to_odd(double a, double b)
{
    double s, e;
    uint64_t u;
    two_sum(a, b, &s, &e);
    if (e != 0.0 && isfinite(s)) {
        memcpy(&u, &s, sizeof u);
        if (!(u & 1u)) s = nextafter(s, e > 0.0 ? HUGE_VAL : -HUGE_VAL);
    }
    return s;
}

static double fma_emulated(double a, double b, double c)
{
    double uh, ul, th, tl, p = fabs(a * b);
    if (!(fabs(a) < 0x1p995 && fabs(b) < 0x1p995 && fabs(c) < 0x1p1000 && (p == 0.0 || p > 0x1p-960)))
        return fma(a, b, c);
    two_product(a, b, &uh, &ul);
    two_sum(c, uh, &th, &tl);
    return th + add_round_to_odd(tl, ul);
}

/* Whether the C library's fma() rounds correctly on cases a wrong one gets wrong: products
 * that nearly cancel against the addend, with the exact low part deciding the rounding. */
static int libm_fma_is_exact(void)
{
    uint64_t x = 0x9E3779B97F4A7C15ull;
    int i;
    for (i = 0; i < 96; i++) {
        double a, b, c, r;
        uint64_t u;
        x ^= x << 13; x ^= x >> 7; x ^= x << 17;
        u = (x & 0x800FFFFFFFFFFFFFull) | ((uint64_t)(1008 + (x >> 58)) << 52);
        memcpy(&a, &u, sizeof a);
        x ^= x << 13; x ^= x >> 7; x ^= x << 17;
        u = (x & 0x000FFFFFFFFFFFFFull) | ((uint64_t)(1016 + (x >> 59)) << 52);
        memcpy(&b, &u, sizeof b);
        r = a * b;
        c = (i % 3 == 0) ? -r : ((i % 3 == 1) ? -r * (1.0 + 0x1p-40) : -nextafter(r, 0.0));
        if (fma(a, b, c) != fma_emulated(a, b, c) || fma(a, b, 0.5 * c) != fma_emulated(a, b, 0.5 * c)) return 0;
    }
    return 1;
}

static int cpu_has_fma(void);

/* plants.drivetrain.layout and the constants of KneePlant._setup */
static void make_layout(const Config *c, Layout *l)
{
    memset(l, 0, sizeof *l);
    l->compliance = c->sw[SW_COMPLIANCE];
    l->actuator = c->sw[SW_ACTUATOR];
    l->backlash = c->sw[SW_BACKLASH];
    l->friction = c->sw[SW_FRICTION];
    l->modal = l->backlash || l->friction;
    l->n = (l->compliance ? 4 : 2) + (l->actuator ? 1 : 0);
    l->ith = l->compliance ? 2 : 0;
    l->iom = l->compliance ? 3 : 1;
    l->ita = l->actuator ? (l->compliance ? 4 : 2) : -1;
    l->ifr = l->compliance ? 1 : l->iom;
    l->half_play = 0.5 * c->backlash_arcmin * (PI / (180.0 * 60.0));
    l->fv = c->friction_velocity;
    l->quant = c->sw[SW_QUANTIZATION];
    l->delay = c->sw[SW_DELAY];
    l->variation = c->sw[SW_VARIATION];
    l->disturbance = c->sw[SW_DISTURBANCE];
    l->tau_max = c->tau_max;
    l->D = c->delay_s;
    l->q = 2.0 * PI / (double)c->encoder_counts;
    l->mgl_st = c->m_stance * c->g * c->l_stance;
    l->mgl_sw = c->m_swing * c->g * c->l_swing;
    l->fma = libm_fma_is_exact() ? fma : fma_emulated;
    l->mm_fma = cpu_has_fma() ? NULL : l->fma;
}

/* ======================================================================= random generators */
/*
 * numpy's random streams, written from their definitions (numpy/random/bit_generator.pyx,
 * src/pcg64/pcg64.h, _generator.pyx, src/distributions/distributions.c):
 *   SeedSequence(seed).spawn(2)[i]  entropy [seed, 0, 0, 0, i] hashed into a pool of 4 words;
 *   PCG64(child)                    4 uint64 words of the pool seed a 128-bit LCG (XSL-RR output);
 *   Generator.uniform(lo, hi)       lo + (hi - lo) * (next64 >> 11) * 2^-53;
 *   Generator.random()              (next64 >> 11) * 2^-53;
 *   Generator.integers(lo, hi)      lo + Lemire's bounded draw of hi - 1 - lo (32-bit words for a
 *                                   range below 2^32, taken two per 64-bit output as next_uint32 does).
 * The 128-bit arithmetic is done in two 64-bit halves (portable C99).
 */

typedef struct {
    uint64_t state_hi, state_lo, inc_hi, inc_lo;
    uint32_t uinteger; /* the upper half of the last 64-bit output, while has_uint32 */
    uint32_t has_uint32;
} Pcg64;

#define PCG_MULT_HI 2549297995355413924ULL
#define PCG_MULT_LO 4865540595714422341ULL

static void mul_64x64(uint64_t a, uint64_t b, uint64_t *hi, uint64_t *lo)
{
    uint64_t a0 = a & 0xFFFFFFFFu, a1 = a >> 32, b0 = b & 0xFFFFFFFFu, b1 = b >> 32;
    uint64_t p00 = a0 * b0, p01 = a0 * b1, p10 = a1 * b0, p11 = a1 * b1;
    uint64_t mid = (p00 >> 32) + (p01 & 0xFFFFFFFFu) + (p10 & 0xFFFFFFFFu);
    *lo = (mid << 32) | (p00 & 0xFFFFFFFFu);
    *hi = p11 + (p01 >> 32) + (p10 >> 32) + (mid >> 32);
}

/* state = state * MULT + inc (mod 2^128) */
static void pcg_step(Pcg64 *g)
{
    uint64_t hi, lo;
    mul_64x64(g->state_lo, PCG_MULT_LO, &hi, &lo);
    hi += g->state_hi * PCG_MULT_LO + g->state_lo * PCG_MULT_HI;
    g->state_lo = lo + g->inc_lo;
    g->state_hi = hi + g->inc_hi + (g->state_lo < lo);
}

static uint64_t pcg_next64(Pcg64 *g)
{
    uint64_t x;
    unsigned int rot;
    pcg_step(g);
    x = g->state_hi ^ g->state_lo;
    rot = (unsigned int)(g->state_hi >> 58);
    return (x >> rot) | (x << ((64u - rot) & 63u));
}

static uint32_t pcg_next32(Pcg64 *g)
{
    uint64_t next;
    if (g->has_uint32) {
        g->has_uint32 = 0;
        return g->uinteger;
    }
    next = pcg_next64(g);
    g->has_uint32 = 1;
    g->uinteger = (uint32_t)(next >> 32);
    return (uint32_t)(next & 0xFFFFFFFFu);
}

static double pcg_random(Pcg64 *g) { return (double)(pcg_next64(g) >> 11) * (1.0 / 9007199254740992.0); }

static double pcg_uniform(Pcg64 *g, double low, double high)
{
    double range = high - low;
    return low + range * pcg_random(g);
}

/* Generator.integers(low, high) (int64, high exclusive, low < high): Lemire's method */
static long long pcg_integers(Pcg64 *g, long long low, long long high)
{
    uint64_t rng = (uint64_t)(high - 1 - low), m, hi, lo, leftover;
    if (rng == 0) return low;
    if (rng <= 0xFFFFFFFFu) {
        uint32_t excl = (uint32_t)rng + 1u, left32;
        if (rng == 0xFFFFFFFFu) return low + (long long)pcg_next32(g);
        m = (uint64_t)pcg_next32(g) * excl;
        left32 = (uint32_t)(m & 0xFFFFFFFFu);
        if (left32 < excl) {
            uint32_t threshold = (uint32_t)(0xFFFFFFFFu - (uint32_t)rng) % excl;
            while (left32 < threshold) {
                m = (uint64_t)pcg_next32(g) * excl;
                left32 = (uint32_t)(m & 0xFFFFFFFFu);
            }
        }
        return low + (long long)(m >> 32);
    }
    /* 64-bit ranges do not occur in the plant (crutch counts are 0..10); the full method anyway */
    if (rng == 0xFFFFFFFFFFFFFFFFull) return low + (long long)pcg_next64(g);
    mul_64x64(pcg_next64(g), rng + 1, &hi, &lo);
    leftover = lo;
    if (leftover < rng + 1) {
        uint64_t threshold = (0xFFFFFFFFFFFFFFFFull - rng) % (rng + 1);
        while (leftover < threshold) {
            mul_64x64(pcg_next64(g), rng + 1, &hi, &lo);
            leftover = lo;
        }
    }
    return low + (long long)hi;
}

#define SS_INIT_A 0x43b0d7e5u
#define SS_MULT_A 0x931e8875u
#define SS_INIT_B 0x8b51f9ddu
#define SS_MULT_B 0x58f38dedu
#define SS_MIX_L 0xca01f9ddu
#define SS_MIX_R 0x4973f715u

static uint32_t ss_hashmix(uint32_t value, uint32_t *hash_const)
{
    value ^= *hash_const;
    *hash_const *= SS_MULT_A;
    value *= *hash_const;
    return value ^ (value >> 16);
}

static uint32_t ss_mix(uint32_t x, uint32_t y)
{
    uint32_t r = SS_MIX_L * x - SS_MIX_R * y;
    return r ^ (r >> 16);
}

/* PCG64(SeedSequence(seed).spawn(child + 1)[child]) for 0 <= seed < 2^32: the entropy words are
 * [seed, 0, 0, 0] (padded to the pool because a spawn key follows) and [child] */
static void pcg_seed(Pcg64 *g, uint32_t seed, uint32_t child)
{
    uint32_t entropy[5] = {seed, 0u, 0u, 0u, child}, pool[4], hc = SS_INIT_A, words[8], hb = SS_INIT_B;
    uint64_t s_hi, s_lo, i_hi, i_lo;
    int i, j;
    for (i = 0; i < 4; i++) pool[i] = ss_hashmix(entropy[i], &hc);
    for (i = 0; i < 4; i++)
        for (j = 0; j < 4; j++)
            if (i != j) pool[j] = ss_mix(pool[j], ss_hashmix(pool[i], &hc));
    for (j = 0; j < 4; j++) pool[j] = ss_mix(pool[j], ss_hashmix(entropy[4], &hc));
    for (i = 0; i < 8; i++) { /* generate_state(4, uint64): 8 words, paired little-endian */
        uint32_t w = pool[i % 4] ^ hb;
        hb *= SS_MULT_B;
        w *= hb;
        words[i] = w ^ (w >> 16);
    }
    s_hi = (uint64_t)words[0] | ((uint64_t)words[1] << 32);
    s_lo = (uint64_t)words[2] | ((uint64_t)words[3] << 32);
    i_hi = (uint64_t)words[4] | ((uint64_t)words[5] << 32);
    i_lo = (uint64_t)words[6] | ((uint64_t)words[7] << 32);
    g->state_hi = g->state_lo = 0;                    /* pcg_setseq_128_srandom_r */
    g->inc_hi = (i_hi << 1) | (i_lo >> 63);
    g->inc_lo = (i_lo << 1) | 1u;
    pcg_step(g);
    g->state_lo += s_lo;
    g->state_hi += s_hi + (g->state_lo < s_lo);
    pcg_step(g);
    g->has_uint32 = 0;
    g->uinteger = 0;
}

/* ============================================================================ linear models */

/* plants.drivetrain.linear_model: L, G, e, w of x' = L x + G v + w + e n for total inertia J,
 * damping B, linearised gravity stiffness gc and a mode (b, f) */
static void linear_model(const Config *c, const Layout *l, double J, double B, double gc, int bm, int fm,
                         double L[NX][NX], double G[NX], double e[NX], double w[NX])
{
    int drive_row;
    double drive_gain;
    memset(L, 0, sizeof(double) * NX * NX);
    memset(G, 0, sizeof(double) * NX);
    memset(e, 0, sizeof(double) * NX);
    memset(w, 0, sizeof(double) * NX);
    if (l->compliance) {
        double jm = c->motor_inertia, jl = J - jm;
        int contact = bm != 0 || !l->backlash;
        double k = contact ? c->transmission_stiffness : 0.0, cd = contact ? c->transmission_damping : 0.0;
        L[0][1] = 1.0;
        L[1][0] = -k / jm; L[1][1] = -cd / jm; L[1][2] = k / jm; L[1][3] = cd / jm;
        L[2][3] = 1.0;
        L[3][0] = k / jl; L[3][1] = cd / jl; L[3][2] = (gc - k) / jl; L[3][3] = -(cd + B) / jl;
        if (bm) { /* the spring acts on the deflection beyond the play: k (d - b h) */
            double offset = (double)bm * k * l->half_play;
            w[1] += offset / jm;
            w[3] -= offset / jl;
        }
        drive_row = 1;
        drive_gain = 1.0 / jm;
        e[l->iom] = 1.0 / jl;
    } else {
        L[l->ith][l->iom] = 1.0;
        L[l->iom][l->ith] = gc / J;
        L[l->iom][l->iom] = -B / J;
        drive_row = l->iom;
        drive_gain = 1.0 / J;
        e[l->iom] = 1.0 / J;
    }
    if (l->friction) {
        int row = l->ifr;
        if (fm) w[row] -= (double)fm * c->friction_torque * drive_gain;
        else L[row][row] -= c->friction_torque / c->friction_velocity * drive_gain;
    }
    if (l->actuator) {
        double wa = 2.0 * PI * c->actuator_bandwidth_hz;
        L[drive_row][l->ita] = drive_gain;
        L[l->ita][l->ita] = -wa;
        G[l->ita] = wa;
    } else {
        G[drive_row] = drive_gain;
    }
}

/* plants.integrators._balance: the exact power-of-two diagonal similarity D^-1 L D */
static void balance(int n, double A[NX][NX], double d[NX])
{
    int it, i, j, converged;
    for (i = 0; i < n; i++) d[i] = 1.0;
    for (it = 0; it < 64; it++) {
        converged = 1;
        for (i = 0; i < n; i++) {
            double c = 0.0, r = 0.0, f = 1.0, total;
            for (j = 0; j < n; j++)
                if (j != i) c += fabs(A[j][i]);
            for (j = 0; j < n; j++)
                if (j != i) r += fabs(A[i][j]);
            if (c == 0.0 || r == 0.0 || !(isfinite(c) && isfinite(r))) continue;
            total = c + r;
            while (c < 0.5 * r) { c = 2.0 * c; r = 0.5 * r; f = 2.0 * f; }
            while (c >= 2.0 * r) { c = 0.5 * c; r = 2.0 * r; f = 0.5 * f; }
            if (c + r < 0.95 * total) {
                converged = 0;
                d[i] *= f;
                for (j = 0; j < n; j++) {
                    A[j][i] *= f;
                    A[i][j] /= f;
                }
            }
        }
        if (converged) break;
    }
}

/* numpy's A @ B for float64 matrices goes to OpenBLAS's dgemm, whose kernels compute every
 * element as the chain acc = fma(a_ik, b_kj, acc) over k ascending from +0 (checked against
 * numpy by tests/test_native_plant.py).  A term with a zero factor leaves the chain unchanged
 * (the inputs are finite), so it is skipped: the augmented matrices are mostly zeros. */
#if defined(__GNUC__) && defined(__x86_64__)
/* The same chains with the processor's FMA instruction (IEEE 754's fused multiply-add: correctly
 * rounded, so the same numbers) where it has one: a call of fma() per term is most of the cost
 * of a coefficient set. */
__attribute__((target("fma"))) static void matmul_fma3(int N, const double *A, const double *B, double *C,
                                                       int cols[NM][NM], const int *count)
{
    int i, j, k, q;
    for (i = 0; i < N; i++) {
        double acc[NM];
        for (j = 0; j < N; j++) acc[j] = 0.0;
        for (k = 0; k < N; k++) {
            double a = A[i * N + k];
            const double *b = B + k * N;
            if (a == 0.0) continue;
            for (q = 0; q < count[k]; q++) {
                j = cols[k][q];
                acc[j] = __builtin_fma(a, b[j], acc[j]);
            }
        }
        for (j = 0; j < N; j++) C[i * N + j] = acc[j];
    }
}

static int cpu_has_fma(void)
{
    __builtin_cpu_init();
    return __builtin_cpu_supports("fma") != 0;
}
#else
static int cpu_has_fma(void) { return 0; }
#endif

static void matmul(int N, const double *A, const double *B, double *C, Fma fma_)
{
    int i, j, k, q, cols[NM][NM], count[NM];
    for (k = 0; k < N; k++) { /* the nonzero columns of each row of B */
        count[k] = 0;
        for (j = 0; j < N; j++)
            if (B[k * N + j] != 0.0) cols[k][count[k]++] = j;
    }
#if defined(__GNUC__) && defined(__x86_64__)
    if (fma_ == NULL) {
        matmul_fma3(N, A, B, C, cols, count);
        return;
    }
#endif
    for (i = 0; i < N; i++) {
        double acc[NM];
        for (j = 0; j < N; j++) acc[j] = 0.0;
        for (k = 0; k < N; k++) {
            double a = A[i * N + k];
            const double *b = B + k * N;
            if (a == 0.0) continue;
            for (q = 0; q < count[k]; q++) {
                j = cols[k][q];
                acc[j] = fma_(a, b[j], acc[j]);
            }
        }
        for (j = 0; j < N; j++) C[i * N + j] = acc[j];
    }
}

/* numpy's A @ x for an n x n float64 matrix goes to OpenBLAS's dgemv_t: four-lane FMA dot
 * products for 4 or more terms (lanes 0+2 and 1+3, then the fifth term by FMA), compiled FMA
 * chains for 2 and 3 terms; y starts at +0 */
static void matvec(int n, const double A[NX][NX], const double x[NX], double y[NX], Fma fma_)
{
    int i;
    for (i = 0; i < n; i++) {
        const double *r = A[i];
        double s;
        if (n >= 4) {
            s = 0.0 + ((r[0] * x[0] + r[2] * x[2]) + (r[1] * x[1] + r[3] * x[3]));
            if (n == 5) s = fma_(r[4], x[4], s);
        } else if (n == 3) {
            s = 0.0 + fma_(r[2], x[2], fma_(r[0], x[0], r[1] * x[1]));
        } else {
            s = 0.0 + fma_(r[0], x[0], r[1] * x[1]);
        }
        y[i] = s;
    }
}

/* numpy's np.abs(A).sum(axis=1).max(): each row summed pairwise (numpy's pairwise_sum: 8
 * accumulators from 8 terms on), onto the reduction's initial 0 */
static double row_norm(int N, const double *A)
{
    double best = 0.0;
    int i, j;
    for (i = 0; i < N; i++) {
        const double *a = A + i * N;
        double res;
        if (N < 8) {
            res = -0.0;
            for (j = 0; j < N; j++) res += fabs(a[j]);
        } else {
            double r[8];
            for (j = 0; j < 8; j++) r[j] = fabs(a[j]);
            for (j = 8; j < N - (N % 8); j += 8) {
                int q;
                for (q = 0; q < 8; q++) r[q] += fabs(a[j + q]);
            }
            res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
            for (; j < N; j++) res += fabs(a[j]);
        }
        res = 0.0 + res;
        if (i == 0 || res > best || res != res) best = res;
    }
    return best;
}

/* plants.integrators._expm_half_and_full: exp(A / 2) and exp(A), Taylor degree 18 after scaling
 * to norm <= 1/2, then squaring.  -1 (with the reason) for a matrix that is not finite or whose
 * scaling Python cannot form (2.0 ** s overflows). */
static int expm_half_and_full(int N, const double *A, double *Eh, double *E, Fma fma_, char *why, size_t size)
{
    double norm = row_norm(N, A), X[NM * NM], T[NM * NM], scale;
    int squarings = 1, i, k;
    char a[CS_NUM_SIZE];
    if (!isfinite(norm)) {
        snprintf(why, size, "ValueError: plant linear model is not finite (norm %s): check its parameters",
                 cs_num(norm, a));
        return -1;
    }
    if (norm > 0.5) {
        double s = ceil(log2(norm / 0.5));
        squarings = s > 1.0 ? (int)s : 1;
    }
    if (squarings > 1023) {
        snprintf(why, size, "OverflowError: (34, 'Numerical result out of range'): the step's matrix "
                 "exponential needs 2 ** %d", squarings);
        return -1;
    }
    scale = ldexp(1.0, squarings);
    for (i = 0; i < N * N; i++) X[i] = A[i] / scale;
    for (i = 0; i < N * N; i++) E[i] = 0.0;
    for (i = 0; i < N; i++) E[i * N + i] = 1.0;
    for (k = 18; k > 0; k--) { /* E = X E / k + I (a zero divided by k is itself: not divided) */
        double dk = (double)k;
        int r, c;
        matmul(N, X, E, T, fma_);
        for (r = 0; r < N; r++)
            for (c = 0; c < N; c++) {
                double t = T[r * N + c];
                if (t != 0.0) t /= dk;
                E[r * N + c] = t + (r == c ? 1.0 : 0.0);
            }
    }
    for (k = 0; k < squarings - 1; k++) { /* the squares alternate between E and T */
        double *from = (k & 1) ? T : E, *to = (k & 1) ? E : T;
        matmul(N, from, from, to, fma_);
    }
    if (squarings > 1 && ((squarings - 1) & 1)) memcpy(E, T, sizeof(double) * (size_t)(N * N));
    memcpy(Eh, E, sizeof(double) * (size_t)(N * N));
    matmul(N, Eh, Eh, E, fma_);
    return 0;
}

/* One coefficient set (plants.integrators.coefficients) and the friction velocity's row of the
 * linear model (KneePlant._rates). */
typedef struct {
    double E[NX][NX], E2[NX][NX];
    double qg[NX], qe[NX], pg[NX], f1[NX], f2[NX], f3[NX], qw[NX], pw[NX];
    double gc;
    double rate_L[NX], rate_g, rate_w, rate_e;
} Coef;

/* plants.integrators.phi_functions and coefficients for the step h */
static int coefficients(const Config *c, const Layout *l, double J, double B, double gk, double cell, double h,
                        int bm, int fm, Coef *out, char *why, size_t size)
{
    double L[NX][NX], G[NX], e[NX], w[NX], Lb[NX][NX], d[NX];
    double M[NM * NM], Xh[NM * NM], X[NM * NM];
    double P[4][NX][NX], P1h[NX][NX], hq[NX][NX], S[NX][NX], v[NX], hh;
    int n = l->n, N = 4 * l->n, i, j, b;
    double gc = gk * cos(cell * CELL);
    memset(out, 0, sizeof *out);
    memset(P, 0, sizeof P);
    linear_model(c, l, J, B, gc, bm, fm, L, G, e, w);
    memcpy(Lb, L, sizeof L);
    balance(n, Lb, d);
    for (i = 0; i < N * N; i++) M[i] = 0.0;
    for (i = 0; i < n; i++) {
        for (j = 0; j < n; j++) M[i * N + j] = h * Lb[i][j];
        M[i * N + n + i] = 1.0;
        M[(n + i) * N + 2 * n + i] = 1.0;
        M[(2 * n + i) * N + 3 * n + i] = 1.0;
    }
    if (expm_half_and_full(N, M, Xh, X, l->mm_fma, why, size)) return -1;
    for (i = 0; i < n; i++)
        for (j = 0; j < n; j++) {
            double sc = d[i] / d[j];                       /* D X D^-1 */
            for (b = 0; b < 4; b++) P[b][i][j] = X[i * N + b * n + j] * sc;
            out->E2[i][j] = Xh[i * N + j] * sc;
            P1h[i][j] = (2.0 * Xh[i * N + n + j]) * sc;
        }
    memcpy(out->E, P[0], sizeof out->E);
    hh = 0.5 * h;
    for (i = 0; i < n; i++)
        for (j = 0; j < n; j++) hq[i][j] = hh * P1h[i][j];
    matvec(n, (const double (*)[NX])hq, G, out->qg, l->fma);
    matvec(n, (const double (*)[NX])hq, e, out->qe, l->fma);
    matvec(n, (const double (*)[NX])hq, w, out->qw, l->fma);
    matvec(n, (const double (*)[NX])P[1], G, v, l->fma);
    for (i = 0; i < n; i++) out->pg[i] = h * v[i];
    matvec(n, (const double (*)[NX])P[1], w, v, l->fma);
    for (i = 0; i < n; i++) out->pw[i] = h * v[i];
    for (i = 0; i < n; i++)
        for (j = 0; j < n; j++) S[i][j] = (P[1][i][j] - 3.0 * P[2][i][j]) + 4.0 * P[3][i][j];
    matvec(n, (const double (*)[NX])S, e, v, l->fma);
    for (i = 0; i < n; i++) out->f1[i] = h * v[i];
    for (i = 0; i < n; i++)
        for (j = 0; j < n; j++) S[i][j] = P[2][i][j] - 2.0 * P[3][i][j];
    matvec(n, (const double (*)[NX])S, e, v, l->fma);
    for (i = 0; i < n; i++) out->f2[i] = (2.0 * h) * v[i];
    for (i = 0; i < n; i++)
        for (j = 0; j < n; j++) S[i][j] = 4.0 * P[3][i][j] - P[2][i][j];
    matvec(n, (const double (*)[NX])S, e, v, l->fma);
    for (i = 0; i < n; i++) out->f3[i] = h * v[i];
    out->gc = gc;
    for (j = 0; j < NX; j++) out->rate_L[j] = L[l->ifr][j];
    out->rate_g = G[l->ifr];
    out->rate_w = w[l->ifr];
    out->rate_e = e[l->ifr];
    for (i = 0; i < n; i++)
        for (j = 0; j < n; j++)
            if (!isfinite(out->E[i][j]) || !isfinite(out->E2[i][j])) {
                snprintf(why, size, "ValueError: plant linear model is not finite over the step h = %s: check its "
                         "parameters", cs_num(h, (char[CS_NUM_SIZE]){0}));
                return -1;
            }
    return 0;
}

/* ================================================================================= the plant */

typedef struct { double run, n, t, value; } Pending; /* a command in flight: run id, its step, time, value */

typedef struct { /* memory: part of the FMU state (KneePlant.get_state) */
    double x[NX];                   /* state vector (plants.drivetrain layout), zeros beyond n */
    double t_base, t_base_lo, h_run, n_run, run_id;
    double J, B, segment, segment_start, v, tau_cmd;
    double slant[3];                /* t_start, ramp, level */
    double pulses[PULSES_MAX][3];   /* onset, duration, peak; sorted */
    Pending pending[PENDING_MAX];   /* a ring: pending_head, pending_count */
    Pcg64 rng_var, rng_dist;
    int stance;                     /* -1 before the first step, 0 swing, 1 stance */
    int has_slant, n_pulses, dist_on, pending_head, pending_count;
} Memory;

typedef struct { /* one cached coefficient set, keyed like KneePlant._coefficients */
    double J, B, gk, cell, h;
    int bm, fm;
    unsigned int gen, spare;
    unsigned long long used;
    Coef c;
} Slot;

typedef struct { /* derived: not in the FMU state */
    Config cfg;
    Layout lay;
    unsigned int gen;               /* slots of another generation are empty (0: none yet) */
    unsigned int spare;
    unsigned long long clock;
    Slot *current;                  /* the last full step's set */
    Slot slots[CACHE_SETS][CACHE_WAYS];
} Derived;

typedef struct { /* what a step works with */
    const Config *c;
    const Layout *l;
    Derived *d;
    Memory *m;
    double cell;
    char *why;
    size_t size;
} Plant;

static double plant_time(const Memory *m) { return m->t_base + (m->t_base_lo + m->n_run * m->h_run); }

static double gravity_gain(const Plant *p) { return p->m->stance == 0 ? -p->l->mgl_sw : p->l->mgl_st; }

/* plants.disturbance.human_torque under the current segment's events */
static double human(const Memory *m, double t)
{
    double d = 0.0, s;
    int i;
    if (m->has_slant) {
        s = (t - m->slant[0]) / m->slant[1];
        if (s >= 1.0) d = m->slant[2];
        else if (s > 0.0) d = m->slant[2] * (s * s * s * s * (35.0 + s * (-84.0 + s * (70.0 - 20.0 * s))));
    }
    for (i = 0; i < m->n_pulses; i++) {
        s = (t - m->pulses[i][0]) / m->pulses[i][1];
        if (0.0 < s && s < 1.0) {
            double q = 4.0 * s * (1.0 - s);
            q *= q;
            d += m->pulses[i][2] * q * q;
        }
    }
    return d;
}

static double hum(const Memory *m, double t) { return m->dist_on ? human(m, t) : 0.0; }

static int tuple_less(const double *a, const double *b)
{
    int i;
    for (i = 0; i < 3; i++)
        if (a[i] != b[i]) return a[i] < b[i];
    return 0;
}

/* plants.disturbance.draw_events for a stance starting at t */
static void draw_events(const Config *c, Memory *m, double t)
{
    Pcg64 *g = &m->rng_dist;
    double level = pcg_uniform(g, -c->slant_torque_max, c->slant_torque_max);
    double ramp = pcg_uniform(g, c->slant_ramp_min, c->slant_ramp_max);
    long long count = pcg_integers(g, c->crutch_count_min, (long long)c->crutch_count_max + 1), k;
    int i, j;
    m->has_slant = 1;
    m->slant[0] = t;
    m->slant[1] = ramp;
    m->slant[2] = level;
    m->n_pulses = 0;
    for (k = 0; k < count && k < PULSES_MAX; k++) {
        double onset = t + pcg_uniform(g, c->crutch_onset_min, c->crutch_onset_max);
        double dur = pcg_uniform(g, c->crutch_duration_min, c->crutch_duration_max);
        double peak = pcg_uniform(g, c->crutch_torque_min, c->crutch_torque_max), row[3];
        if (pcg_random(g) < 0.5) peak = -peak;
        row[0] = onset; row[1] = dur; row[2] = peak;
        for (i = m->n_pulses; i > 0 && tuple_less(row, m->pulses[i - 1]); i--) /* sorted(pulses) */
            for (j = 0; j < 3; j++) m->pulses[i][j] = m->pulses[i - 1][j];
        for (j = 0; j < 3; j++) m->pulses[i][j] = row[j];
        m->n_pulses++;
    }
}

/* KneePlant._begin_segment */
static void begin_segment(const Plant *p, int stance, double t)
{
    const Config *c = p->c;
    Memory *m = p->m;
    double fj, fb;
    m->stance = stance;
    m->segment += 1.0;
    m->segment_start = t;
    wearer_factors(c, stance, t, &fj, &fb);
    if (p->l->variation) {
        double lo_j = stance ? c->J_stance_min : c->J_swing_min, hi_j = stance ? c->J_stance_max : c->J_swing_max;
        double lo_b = stance ? c->B_stance_min : c->B_swing_min, hi_b = stance ? c->B_stance_max : c->B_swing_max;
        m->J = pcg_uniform(&m->rng_var, lo_j, hi_j) * fj;
        m->B = pcg_uniform(&m->rng_var, lo_b, hi_b) * fb;
    } else {
        m->J = (stance ? c->J_stance : c->J_swing) * fj;
        m->B = (stance ? c->B_stance : c->B_swing) * fb;
    }
    m->dist_on = p->l->disturbance && stance;
    if (m->dist_on) {
        draw_events(c, m, t);
    } else {
        m->has_slant = 0;
        m->n_pulses = 0;
    }
}

static uint64_t bits_of(double x)
{
    uint64_t u;
    x += 0.0; /* -0.0 and 0.0 are the same key, as in a Python dict */
    memcpy(&u, &x, sizeof u);
    return u;
}

/* KneePlant._coefficients: the set of the current J, B, phase, cell, sub-step h and mode */
static Slot *coefficient_set(const Plant *p, double h, int bm, int fm)
{
    Derived *d = p->d;
    const Memory *m = p->m;
    double gk = gravity_gain(p);
    Slot *set, *victim = NULL;
    uint64_t key = bits_of(m->J) * 0x9E3779B97F4A7C15ull;
    int w;
    key = (key ^ (key >> 29) ^ bits_of(m->B)) * 0xBF58476D1CE4E5B9ull;
    key = (key ^ (key >> 31) ^ bits_of(gk) ^ (bits_of(p->cell) << 1)) * 0x94D049BB133111EBull;
    key = (key ^ (key >> 30) ^ bits_of(h) ^ (uint64_t)(bm + 1) << 3 ^ (uint64_t)(fm + 1)) * 0x9E3779B97F4A7C15ull;
    set = d->slots[(key >> 40) % CACHE_SETS];
    for (w = 0; w < CACHE_WAYS; w++) {
        Slot *s = &set[w];
        if (s->gen == d->gen && s->J == m->J && s->B == m->B && s->gk == gk && s->cell == p->cell && s->h == h &&
            s->bm == bm && s->fm == fm) {
            s->used = ++d->clock;
            return s;
        }
        if (victim == NULL || s->gen != d->gen || (victim->gen == d->gen && s->used < victim->used)) victim = s;
    }
    if (coefficients(p->c, p->l, m->J, m->B, gk, p->cell, h, bm, fm, &victim->c, p->why, p->size)) {
        victim->gen = 0;
        return NULL;
    }
    victim->J = m->J; victim->B = m->B; victim->gk = gk; victim->cell = p->cell; victim->h = h;
    victim->bm = bm; victim->fm = fm;
    victim->gen = d->gen;
    victim->used = ++d->clock;
    return victim;
}

/* plants.integrators.step_rigid: the rigid plant without actuator, unrolled */
static void step_rigid(const Memory *m, double *x, double v, double t, double h, const Coef *k, double gk)
{
    double x0 = x[0], x1 = x[1], dx = 0.0, dm = 0.0, de = 0.0, gc = k->gc;
    double nx, b0, b1, a0, a1, na, bt, nb, ct, nc, s;
    if (m->dist_on) {
        dx = human(m, t);
        dm = human(m, t + 0.5 * h);
        de = human(m, t + h);
    }
    nx = gk * sin(x0) - gc * x0 + dx;
    b0 = k->E2[0][0] * x0 + k->E2[0][1] * x1 + k->qg[0] * v;
    b1 = k->E2[1][0] * x0 + k->E2[1][1] * x1 + k->qg[1] * v;
    a0 = b0 + k->qe[0] * nx;
    a1 = b1 + k->qe[1] * nx;
    na = gk * sin(a0) - gc * a0 + dm;
    bt = b0 + k->qe[0] * na;
    nb = gk * sin(bt) - gc * bt + dm;
    ct = k->E2[0][0] * a0 + k->E2[0][1] * a1 + k->qg[0] * v + k->qe[0] * (2.0 * nb - nx);
    nc = gk * sin(ct) - gc * ct + de;
    s = na + nb;
    x[0] = k->E[0][0] * x0 + k->E[0][1] * x1 + k->pg[0] * v + k->f1[0] * nx + k->f2[0] * s + k->f3[0] * nc;
    x[1] = k->E[1][0] * x0 + k->E[1][1] * x1 + k->pg[1] * v + k->f1[1] * nx + k->f2[1] * s + k->f3[1] * nc;
}

static double row_dot(const double *r, const double *x, int n)
{
    double acc = 0.0;
    int j;
    for (j = 0; j < n; j++) acc += r[j] * x[j];
    return acc;
}

/* plants.integrators.step_any: any layout (load angle at ith); affine adds the mode's w */
static void step_any(const Memory *m, const Layout *l, const double *x, double *out, double v, double t, double h,
                     const Coef *k, double gk, int affine)
{
    int n = l->n, ith = l->ith, i;
    double base[NX], a[NX], dx = 0.0, dm = 0.0, de = 0.0, gc = k->gc, xt, nx, at, na, bt, nb, ct, nc, s;
    if (m->dist_on) {
        dx = human(m, t);
        dm = human(m, t + 0.5 * h);
        de = human(m, t + h);
    }
    xt = x[ith];
    nx = gk * sin(xt) - gc * xt + dx;
    for (i = 0; i < n; i++) {
        base[i] = row_dot(k->E2[i], x, n) + k->qg[i] * v;
        if (affine) base[i] = base[i] + k->qw[i];
    }
    for (i = 0; i < n; i++) a[i] = base[i] + k->qe[i] * nx;
    at = a[ith];
    na = gk * sin(at) - gc * at + dm;
    bt = base[ith] + k->qe[ith] * na;
    nb = gk * sin(bt) - gc * bt + dm;
    ct = row_dot(k->E2[ith], a, n) + k->qg[ith] * v + k->qe[ith] * (2.0 * nb - nx);
    if (affine) ct += k->qw[ith];
    nc = gk * sin(ct) - gc * ct + de;
    s = na + nb;
    for (i = 0; i < n; i++) {
        double y = row_dot(k->E[i], x, n) + k->pg[i] * v;
        if (affine) y = y + k->pw[i];
        out[i] = y + k->f1[i] * nx + k->f2[i] * s + k->f3[i] * nc;
    }
    for (; i < NX; i++) out[i] = 0.0;
}

/* plants.drivetrain.mode_of */
static void mode_of(const Layout *l, const double *x, int *bm, int *fm)
{
    *bm = *fm = 0;
    if (l->backlash) {
        double d = x[0] - x[2], h = l->half_play;
        *bm = d > h ? 1 : (d < -h ? -1 : 0);
    }
    if (l->friction) {
        double w = x[l->ifr], s = l->fv;
        *fm = w > s ? 1 : (w < -s ? -1 : 0);
    }
}

/* plants.drivetrain._hermite_range: smallest and largest value on [0, h] of the cubic with
 * values y0, y1 and rates r0, r1 at the ends (Python's min and max: the first of equals) */
static void hermite_range(double y0, double r0, double y1, double r1, double h, double *lo, double *hi)
{
    double m0 = h * r0, m1 = h * r1, a, b, c, roots[2];
    int nr = 0, i;
    *lo = y1 < y0 ? y1 : y0;
    *hi = y1 > y0 ? y1 : y0;
    a = 6.0 * (y0 - y1) + 3.0 * (m0 + m1);
    b = 6.0 * (y1 - y0) - 4.0 * m0 - 2.0 * m1;
    c = m0;
    if (a != 0.0) {
        double disc = b * b - 4.0 * a * c;
        if (!(disc < 0.0)) {
            roots[0] = (-b - sqrt(disc)) / (2.0 * a);
            roots[1] = (-b + sqrt(disc)) / (2.0 * a);
            nr = 2;
        }
    } else if (b != 0.0) {
        roots[0] = -c / b;
        nr = 1;
    }
    for (i = 0; i < nr; i++) {
        double s = roots[i];
        if (0.0 < s && s < 1.0) {
            double s2 = s * s, s3 = s2 * s;
            double y = (2.0 * s3 - 3.0 * s2 + 1.0) * y0 + (s3 - 2.0 * s2 + s) * m0 + (3.0 * s2 - 2.0 * s3) * y1 +
                       (s3 - s2) * m1;
            if (y < *lo) *lo = y;
            if (y > *hi) *hi = y;
        }
    }
}

static int outside(double lo, double hi, int mode, double bound)
{
    if (mode > 0) return lo <= bound;
    if (mode < 0) return hi >= -bound;
    return lo < -bound || hi > bound;
}

/* plants.drivetrain.leaves_mode */
static int leaves_mode(const Layout *l, int bm, int fm, const double *x0, const double *x1, double h, double acc0,
                       double acc1)
{
    double lo, hi;
    if (l->backlash) {
        hermite_range(x0[0] - x0[2], x0[1] - x0[3], x1[0] - x1[2], x1[1] - x1[3], h, &lo, &hi);
        if (outside(lo, hi, bm, l->half_play)) return 1;
    }
    if (l->friction) {
        hermite_range(x0[l->ifr], acc0, x1[l->ifr], acc1, h, &lo, &hi);
        if (outside(lo, hi, fm, l->fv)) return 1;
    }
    return 0;
}

/* KneePlant._acceleration: the rate of the friction velocity in a mode at state x */
static double acceleration(const Plant *p, const Coef *k, const double *x, double v, double t)
{
    double acc = row_dot(k->rate_L, x, p->l->n) + k->rate_g * v + k->rate_w;
    if (k->rate_e != 0.0) {
        double th = x[p->l->ith];
        acc += k->rate_e * (gravity_gain(p) * sin(th) - k->gc * th + hum(p->m, t));
    }
    return acc;
}

/* plants.drivetrain.contact_frequency at the current J */
static double contact_frequency(const Plant *p)
{
    double jm = p->c->motor_inertia, k = p->c->transmission_stiffness;
    if (!(p->l->modal && p->l->compliance)) return 0.0;
    return sqrt(k / jm + k / (p->m->J - jm)) / (2.0 * PI);
}

/* KneePlant._advance_modal: [t, t + h] through the drive-train modes, halving a sub-step that
 * leaves its mode down to h / 2^MODE_DEPTH (at most 2^(MODE_DEPTH + 1) - 1 kernel calls) */
static int advance_modal(const Plant *p, double v, double t, double h)
{
    struct { double ts, hs; int depth; } todo[TODO_MAX];
    double f = contact_frequency(p), hs, gk = gravity_gain(p);
    int first = 0, n = 0, i;
    Memory *m = p->m;
    if (f != 0.0) {
        double lg = ceil(log2(4.0 * h * f));
        if (!(lg < HUGE_VAL)) {
            snprintf(p->why, p->size, "OverflowError: cannot convert float infinity to integer (the contact "
                     "resonance's sub-steps of h)");
            return -1;
        }
        first = lg > 0.0 ? (lg < MODE_DEPTH ? (int)lg : MODE_DEPTH) : 0;
    }
    hs = h / (double)(1 << first);
    for (i = (1 << first) - 1; i >= 0; i--) {
        todo[n].ts = t + (double)i * hs;
        todo[n].hs = hs;
        todo[n].depth = first;
        n++;
    }
    while (n > 0) {
        double ts, x1[NX], acc0 = 0.0, acc1 = 0.0;
        int depth, bm, fm;
        const Slot *s;
        n--;
        ts = todo[n].ts;
        hs = todo[n].hs;
        depth = todo[n].depth;
        mode_of(p->l, m->x, &bm, &fm);
        s = coefficient_set(p, hs, bm, fm);
        if (s == NULL) return -1;
        step_any(m, p->l, m->x, x1, v, ts, hs, &s->c, gk, 1);
        if (depth < MODE_DEPTH) {
            if (p->l->friction) {
                acc0 = acceleration(p, &s->c, m->x, v, ts);
                acc1 = acceleration(p, &s->c, x1, v, ts + hs);
            }
            if (leaves_mode(p->l, bm, fm, m->x, x1, hs, acc0, acc1)) {
                double half = 0.5 * hs;
                todo[n].ts = ts + half; todo[n].hs = half; todo[n].depth = depth + 1;
                todo[n + 1].ts = ts; todo[n + 1].hs = half; todo[n + 1].depth = depth + 1;
                n += 2;
                continue;
            }
        }
        memcpy(m->x, x1, sizeof x1);
    }
    return 0;
}

/* KneePlant._advance: one step [t, t + h] of the held command v (full: the set of a whole step) */
static int advance(Plant *p, double v, double t, double h, int full)
{
    double x1[NX], gk;
    Slot *s;
    if (p->l->modal) return advance_modal(p, v, t, h);
    gk = gravity_gain(p);
    s = full ? p->d->current : NULL;
    if (s == NULL || s->gen != p->d->gen || s->J != p->m->J || s->B != p->m->B || s->gk != gk ||
        s->cell != p->cell || s->h != h || s->bm != 0 || s->fm != 0) {
        s = coefficient_set(p, h, 0, 0);
        if (s == NULL) return -1;
        if (full) p->d->current = s;
    }
    if (p->l->n == 2) {
        step_rigid(p->m, p->m->x, v, t, h, &s->c, gk);
    } else {
        step_any(p->m, p->l, p->m->x, x1, v, t, h, &s->c, gk, 0);
        memcpy(p->m->x, x1, sizeof x1);
    }
    return 0;
}

/* KneePlant._step_delayed: the commands whose activation falls inside the step split it */
static int step_delayed(Plant *p, double u, double t, double h)
{
    Memory *m = p->m;
    double D = p->l->D, tol = SNAP * h, pos = 0.0, v = m->v;
    Pending *q = &m->pending[(m->pending_head + m->pending_count) % PENDING_MAX];
    q->run = m->run_id;
    q->n = m->n_run;
    q->t = t;
    q->value = u;
    m->pending_count++;
    while (m->pending_count > 0) {
        const Pending *e = &m->pending[m->pending_head];
        double off = e->run == m->run_id ? D - (m->n_run - e->n) * m->h_run : (e->t + D) - t, value = e->value;
        if (!(off <= pos + tol) && off >= h - tol) break;
        m->pending_head = (m->pending_head + 1) % PENDING_MAX;
        m->pending_count--;
        if (!(off <= pos + tol)) {
            if (advance(p, v, t + pos, off - pos, 0)) return -1;
            pos = off;
        }
        v = value;
    }
    if (pos == 0.0) {
        if (advance(p, v, t, h, 1)) return -1;
    } else if (advance(p, v, t + pos, h - pos, 0)) {
        return -1;
    }
    m->v = v;
    return 0;
}

/* KneePlant._close_run: the finished run's n h onto the base time, compensated; the rounding
 * error of the product is exact by a correctly rounded fma (Python: Fraction arithmetic) */
static void close_run(Memory *m, Fma fma_)
{
    double n = m->n_run, h = m->h_run, inc, inc_err, hi, total, err;
    if (n == 0.0) return;
    inc = n * h;
    inc_err = n > 1.0 ? fma_(n, h, -inc) : 0.0;
    hi = m->t_base;
    total = hi + inc;
    err = fabs(hi) >= fabs(inc) ? (hi - total) + inc : (inc - total) + hi;
    m->t_base = total;
    m->t_base_lo += err + inc_err;
}

/* KneePlant.step: [t, t + h] with the command and the phase held */
static int plant_step(Plant *p, double tau, int stance, double h)
{
    Memory *m = p->m;
    const Layout *l = p->l;
    double u = tau, t, y;
    char a[CS_NUM_SIZE], b[CS_NUM_SIZE];
    int i;
    if (l->delay && m->pending_count >= PENDING_MAX) { /* refused before anything changes */
        snprintf(p->why, p->size, "the delay holds %d commands in flight, the most this plant keeps (delay_s = %s "
                 "over steps of h = %s): take longer steps or a shorter delay", PENDING_MAX, cs_num(l->D, a),
                 cs_num(h, b));
        return -2;
    }
    if (u > l->tau_max) u = l->tau_max;
    else if (u < -l->tau_max) u = -l->tau_max;
    if (h != m->h_run) {
        close_run(m, l->fma);
        m->h_run = h;
        m->n_run = 0.0;
        m->run_id += 1.0;
    }
    t = plant_time(m);
    if (stance != m->stance) begin_segment(p, stance, t);
    y = m->x[l->ith] * (1.0 / CELL) + 0.5;
    if (!isfinite(y)) {
        snprintf(p->why, p->size, "OverflowError: the knee angle %s is not finite", cs_num(m->x[l->ith], a));
        return -1;
    }
    p->cell = floor(y);
    m->tau_cmd = u;
    if (l->delay) {
        if (step_delayed(p, u, t, h)) return -1;
    } else {
        m->v = u;
        if (advance(p, u, t, h, 1)) return -1;
    }
    m->n_run += 1.0;
    for (i = 0; i < l->n; i++)
        if (!isfinite(m->x[i])) {
            snprintf(p->why, p->size, "the plant's state is not finite after the step (x[%d] = %s)", i,
                     cs_num(m->x[i], a));
            return -1;
        }
    return 0;
}

/* KneePlant.reset */
static void plant_reset(const Config *c, const Layout *l, Memory *m)
{
    double fj, fb;
    memset(m, 0, sizeof *m);
    m->x[l->ith] = c->theta0;
    m->x[l->iom] = c->omega0;
    if (l->compliance) {
        m->x[0] = c->theta0;
        m->x[1] = c->omega0;
    }
    m->t_base = c->t0;
    m->stance = -1;
    wearer_factors(c, 1, c->t0, &fj, &fb);
    m->J = c->J_stance * fj;
    m->B = c->B_stance * fb;
    m->segment_start = c->t0;
    pcg_seed(&m->rng_var, (uint32_t)c->seed, 0u);
    pcg_seed(&m->rng_dist, (uint32_t)c->seed, 1u);
}

/* ExoKneePlantSlave._publish */
static void publish(const Layout *l, const Memory *m, Vars *v)
{
    double th = m->x[l->ith];
    v->theta = l->quant ? l->q * floor(th / l->q + 0.5) : th;
    v->omega = m->x[l->iom];
    v->theta_true = th;
    v->tau_applied = l->actuator ? m->x[l->ita] : m->v;
    v->d_human = hum(m, plant_time(m));
    v->J = m->J;
    v->B = m->B;
}

/* ---------------------------------------------------------------------------- the hooks */

/* the outputs of a fresh plant, read in initialization mode (they need only theta0, omega0, the
 * encoder and the stance J and B; the configuration is checked at fmi2ExitInitializationMode) */
static void initial_outputs(cs_instance *inst)
{
    Config c;
    Layout l;
    Memory *m = (Memory *)cs_memory(inst);
    resolve(inst, &c);
    make_layout(&c, &l);
    plant_reset(&c, &l, m);
    publish(&l, m, (Vars *)cs_vars(inst));
}

static cs_result setup(cs_instance *inst, char *why, size_t size)
{
    Derived *d = (Derived *)cs_derived(inst);
    Config c;
    resolve(inst, &c);
    if (validate(&c, why, size)) return CS_ERROR;
    if (d->gen == 0 || memcmp(&c, &d->cfg, sizeof c) != 0) { /* the cached sets belong to the configuration */
        d->gen = d->gen + 1u == 0u ? 1u : d->gen + 1u;
        d->cfg = c;
        make_layout(&d->cfg, &d->lay);
    }
    d->current = NULL;
    plant_reset(&d->cfg, &d->lay, (Memory *)cs_memory(inst));
    publish(&d->lay, (Memory *)cs_memory(inst), (Vars *)cs_vars(inst));
    return CS_OK;
}

static cs_result step(cs_instance *inst, double t, double h, char *why, size_t size)
{
    Derived *d = (Derived *)cs_derived(inst);
    Vars *v = (Vars *)cs_vars(inst);
    Plant p;
    int r;
    (void)t;
    p.c = &d->cfg;
    p.l = &d->lay;
    p.d = d;
    p.m = (Memory *)cs_memory(inst);
    p.cell = 0.0;
    p.why = why;
    p.size = size;
    r = plant_step(&p, v->tau, v->stance != 0, h);
    if (r == -2) return CS_ERROR;
    if (r != 0) return CS_DISCARD;
    publish(p.l, p.m, v);
    return CS_OK;
}

static int finite_all(const double *p, size_t n)
{
    size_t i;
    for (i = 0; i < n; i++)
        if (!isfinite(p[i])) return 0;
    return 1;
}

static int is_count(double x) { return x >= 0.0 && x == floor(x) && x < 9007199254740992.0; }

/* A deserialized memory that the step could not work with safely is refused. */
static const char *memory_problem(const cs_instance *inst)
{
    const Memory *m = (const Memory *)cs_memory(inst);
    int i;
    if (!finite_all(m->x, (offsetof(Memory, rng_var) - offsetof(Memory, x)) / sizeof(double)))
        return "a value of the plant's memory is not finite";
    if (m->stance < -1 || m->stance > 1) return "the phase is not one of before the first step, swing, stance";
    if ((m->has_slant & ~1) || (m->dist_on & ~1) || (m->rng_var.has_uint32 & ~1u) || (m->rng_dist.has_uint32 & ~1u))
        return "a flag is neither 0 nor 1";
    if (m->n_pulses < 0 || m->n_pulses > PULSES_MAX) return "the number of crutch impacts is out of range";
    if (m->pending_head < 0 || m->pending_head >= PENDING_MAX || m->pending_count < 0 ||
        m->pending_count > PENDING_MAX)
        return "the delay's queue is out of range";
    if (!is_count(m->n_run) || !is_count(m->run_id) || !is_count(m->segment) || !(m->h_run >= 0.0))
        return "a step or segment count is not a count";
    if (!(m->J > 0.0) || !(m->B >= 0.0)) return "the drawn J or B is not a physical value";
    if (m->has_slant && !(m->slant[1] > 0.0)) return "the slant's ramp is not positive";
    for (i = 0; i < m->n_pulses; i++)
        if (!(m->pulses[i][1] > 0.0)) return "a crutch impact's duration is not positive";
    if (!(m->rng_var.inc_lo & 1u) || !(m->rng_dist.inc_lo & 1u)) return "a random generator's increment is even";
    return NULL;
}

const cs_model CS_MODEL = {
    "ExoKneePlantC", EXOKNEE_PLANT_GUID, 1u, VARIABLES, N_VARIABLES, sizeof(Vars), sizeof(Memory),
    sizeof(Derived), STEP_SIZE_VR, initial_outputs, setup, step, memory_problem,
};

/* ------------------------------------------------------------------------------- for tests */
/* No FMI host calls these: they are exported so that the tests can hold the C computations equal
 * to the Python ones (plants/) piece by piece, not only through the FMU's outputs. */

/* The coefficient set (plants.integrators.coefficients: E, E2, qg, qe, pg, f1, f2', f3, gc, qw,
 * pw, flattened, n x n matrices row by row) of the instance's configuration for J, B, gk, the
 * cell, h and a mode; 4 n^2 + 7 n + 1 values.  0, or -1 (also before initialisation).
 * Exported for tests/test_native_plant.py, which holds it equal to the Python integrator's, bit for bit. */
FMI2_Export int exoknee_plant_coefficients(fmi2Component comp, double J, double B, double gk, double cell, double h,
                                           int bm, int fm, double *out)
{
    cs_instance *inst = (cs_instance *)comp;
    const Derived *d;
    Coef k;
    char why[CS_MESSAGE_SIZE];
    int n, i, j, o = 0;
    if (inst == NULL || out == NULL) return -1;
    d = (const Derived *)cs_derived(inst);
    if (d->gen == 0 || coefficients(&d->cfg, &d->lay, J, B, gk, cell, h, bm, fm, &k, why, sizeof why)) return -1;
    n = d->lay.n;
    for (i = 0; i < n; i++)
        for (j = 0; j < n; j++) out[o++] = k.E[i][j];
    for (i = 0; i < n; i++)
        for (j = 0; j < n; j++) out[o++] = k.E2[i][j];
    for (i = 0; i < n; i++) out[o++] = k.qg[i];
    for (i = 0; i < n; i++) out[o++] = k.qe[i];
    for (i = 0; i < n; i++) out[o++] = k.pg[i];
    for (i = 0; i < n; i++) out[o++] = k.f1[i];
    for (i = 0; i < n; i++) out[o++] = k.f2[i];
    for (i = 0; i < n; i++) out[o++] = k.f3[i];
    out[o++] = k.gc;
    for (i = 0; i < n; i++) out[o++] = k.qw[i];
    for (i = 0; i < n; i++) out[o++] = k.pw[i];
    return 0;
}

/* The value of the configuration field `name` (plants.KneePlantConfig; switches 0/1) that the
 * instance's variables and start time give now.  0, or -1 for an unknown name.
 * Exported for tests/test_native_plant.py, which holds it equal to plants.scenario's, field by field. */
FMI2_Export int exoknee_plant_config(fmi2Component comp, const char *name, double *value)
{
    const Field *f = name != NULL ? field_named(name) : NULL;
    Config c;
    if (comp == NULL || f == NULL || value == NULL) return -1;
    resolve((const cs_instance *)comp, &c);
    *value = field_value(&c, f);
    return 0;
}

/* The plant's memory: x[0..4], t, stance (-1/0/1), segment, v, tau_cmd, J, B, commands in flight
 * (13 values).  0, or -1.
 * Exported for tests/test_native_plant_fmi.py, which finds the memory in a serialized state with it. */
FMI2_Export int exoknee_plant_memory(fmi2Component comp, double *out)
{
    const Memory *m;
    int i;
    if (comp == NULL || out == NULL) return -1;
    m = (const Memory *)cs_memory((const cs_instance *)comp);
    for (i = 0; i < NX; i++) out[i] = m->x[i];
    out[5] = plant_time(m);
    out[6] = m->stance;
    out[7] = m->segment;
    out[8] = m->v;
    out[9] = m->tau_cmd;
    out[10] = m->J;
    out[11] = m->B;
    out[12] = m->pending_count;
    return 0;
}

/* fma(a, b, c) as the plant computes it: emulated (1), the C library's (0), or the one the
 * plant uses here (-1); exoknee_fma_libm_exact() tells whether the C library's passed the check.
 * Both exported for tests/test_native_plant.py, which holds each exactly rounded and the choice right. */
FMI2_Export double exoknee_fma(double a, double b, double c, int which)
{
    if (which == 1) return fma_emulated(a, b, c);
    if (which == 0) return fma(a, b, c);
    return libm_fma_is_exact() ? fma(a, b, c) : fma_emulated(a, b, c);
}

FMI2_Export int exoknee_fma_libm_exact(void) { return libm_fma_is_exact(); }

/* numpy's Generator(PCG64(SeedSequence(seed).spawn(child + 1)[child])) through n draws:
 * kind[i] 0 = random(), 1 = uniform(a[i], b[i]), 2 = integers(a[i], b[i]); out[i] the draws,
 * state[6] the bit generator's state after them (state high, low, inc high, low, has_uint32,
 * uinteger).  0, or -1 for a bad argument.
 * Exported for tests/test_pcg64.py, which holds every draw and state equal to numpy's, bit for bit. */
FMI2_Export int exoknee_pcg64(unsigned int seed, unsigned int child, int n, const int *kind, const double *a,
                              const double *b, double *out, unsigned long long *state)
{
    Pcg64 g;
    int i;
    if (n < 0 || (n > 0 && (kind == NULL || a == NULL || b == NULL || out == NULL)) || state == NULL) return -1;
    pcg_seed(&g, seed, child);
    for (i = 0; i < n; i++) {
        if (kind[i] == 0) out[i] = pcg_random(&g);
        else if (kind[i] == 1) out[i] = pcg_uniform(&g, a[i], b[i]);
        else if (kind[i] == 2 && a[i] < b[i] && fabs(a[i]) < 4e18 && fabs(b[i]) < 4e18)
            out[i] = (double)pcg_integers(&g, (long long)a[i], (long long)b[i]);
        else return -1;
    }
    state[0] = g.state_hi;
    state[1] = g.state_lo;
    state[2] = g.inc_hi;
    state[3] = g.inc_lo;
    state[4] = g.has_uint32;
    state[5] = g.uinteger;
    return 0;
}
