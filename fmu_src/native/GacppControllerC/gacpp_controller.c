/*
 * GacppControllerC: the GACPP knee controller (gacpp.core.controller.GacppController) as an
 * FMI 2.0 and 3.0 co-simulation FMU in C, on the project's framework (fmu_src/native/cs_core.h).  The
 * same contract as GacppController.fmu: its variable table, start values and DefaultExperiment
 * come from that FMU's model description, generated at build time into gacpp_controller_vars.h
 * (struct Vars, VR_*, VARIABLES, STEP_SIZE_VR) by gacpp/fmu/native.py.
 *
 * Per communication step (t, h = Ts), with the inputs at t:
 *
 *     r     = Ff theta_ref (or Ff_preview theta_ref_preview)    hybrid feedforward (ZPETC)
 *     u_c   = k0 (r - theta) + k1 e_prev                       PD, backward difference
 *     d_hat = F_theta theta - F_u u                            DOB, allowance filter cancelled
 *     tau   = sat(u_c - d_hat + dither, tau_max)
 *
 * The design is computed here, at fmi2ExitInitializationMode, from the parameters, with the
 * operations of gacpp/core/{models,design}.py in the same order (numpy.convolve's too), so the
 * coefficients equal the Python design's (tests/test_c_controller.py); the per-sample runtime
 * repeats gacpp/core/filters.py's SwitchedFilter (direct form I, serial or parallel switching).
 * The nominal models in use are part of the memory: a host that sets the tunable J_stance ...
 * B_swing, or the adaptation (gacpp/core/adapt.py, repeated here with the estimator of
 * gacpp/core/identify/arx.py), changes them, and the design phases whose model changed are
 * redesigned before the next torque, their filters' memory kept (tests/test_c_adapt.py).
 *
 * One file: the build compiles one model file with the framework (gacpp/fmu/native.py), so the
 * design, the runtime and the adaptation live here, in that order.
 *
 * gacpp_controller_design() is exported for the tests only: it returns one designed filter.
 */

#include <math.h>
#include <stdio.h>
#include <string.h>

#include "cs_core.h"
#include "gacpp_controller_vars.h"

#ifndef GACPP_CONTROLLER_GUID
#define GACPP_CONTROLLER_GUID "@GUID@"
#endif

/* The variables this file implements; the build refuses a generated table that differs.
 * cs-variables: mode Ts Kp Kd tau_max q_cutoff_hz q_order q_rel_degree q_discretization allowance alpha0
 * switching nominal feedforward ff_extrapolation J_stance B_stance J_swing B_swing ff_preview dither_amplitude
 * dither_hold dither_seed loop_delay adapt adapt_delay adapt_interval adapt_min_rows adapt_min_excitation
 * adapt_max_rel_se adapt_min_factor adapt_max_factor adapt_rate_up adapt_rate_down adapt_b_margin adapt_J
 * adapt_forgetting adapt_mgl_stance adapt_mgl_swing theta_ref theta_ref_preview theta stance tau d_hat r theta_hat
 * u_c dither J_stance_hat B_stance_hat J_swing_hat B_swing_hat */

/* The refusals of parameter combinations: gacpp.core.design.MESSAGES, word for word
 * (tests/test_parameters.py compares them); each is logged after "ValueError: ". */
#define MSG_DITHER "dither_amplitude must be in [0, tau_max = %s] N m, got %s"
#define MSG_GAINS "Kp and Kd cannot both be 0"
#define MSG_PD_GAIN "Kd=%s over Ts=%s s gives the PD a gain Kd/Ts that is not finite (k0=%s): Ts is too small for " \
    "this Kd"
#define MSG_NYQUIST "q_cutoff_hz must be > 0 and below the Nyquist frequency %g Hz (Ts = %g s), got %s"
#define MSG_Q_ORDER "q_order must be an integer from 1 to 8, got %s"
#define MSG_Q_REL_DEGREE "q_rel_degree must be an integer from 0 to q_order=%d, got %s"
#define MSG_Q_DIGITS "Q filter (q_order=%d, q_cutoff_hz=%s, Ts=%s) cannot be represented by coefficients " \
    "in powers of z^-1: they lose every digit of its DC gain (Ts / tau = %.3g is too small for this order)"
#define MSG_Q_DEGREE "Q filter (q_order=%d, q_rel_degree=%d, q_discretization='%s') has discrete relative " \
    "degree %d; at least 1 is needed so that Q Ga^-1 is proper and the u-path of the DOB is strictly proper " \
    "(no algebraic loop)"
#define MSG_Q_PROPER "Q must have a discrete relative degree of at least 1 (its first numerator coefficient 0)"
#define MSG_ALPHA0 "alpha0=%s puts the zero of Ga at %.4g, on or outside the unit circle: its inverse in the " \
    "DOB would be unstable"
#define MSG_MODEL "the %s model (J=%s, B=%s) has no ZOH model at Ts=%s with finite b1 > 0, b0 >= 0 and 0 <= p < 1 " \
    "(got b1=%s, b0=%s, p=%s): B/J is out of the range double precision resolves at this Ts"
#define MSG_MODEL_FIT "the %s model (J=%s, B=%s) needs a %s filter of %d and %d coefficients, longer than the %d " \
    "and %d the design made at initialisation (a model whose b0 is 0 has shorter filters)"

#define MAX_DELAY 5    /* gacpp.core.parameters.MAX_LOOP_DELAY */
#define MAXC 16        /* coefficients of one filter (feedforward with extrapolation 6: 11, + the loop delay) */
#define PRBS_TAPS 0x48000000u
#define PI 3.141592653589793 /* math.pi */

enum { MODE_PD = 0, MODE_DOB, MODE_HYBRID, MODE_GACPP };
enum { FORM_NONE = -1, FORM_PAPER = 0, FORM_DC = 1 };   /* allowance codes: 0 = paper, 1 = dc */
enum { F_Q = 0, F_FF, F_FFP, F_FTHETA, F_FU, F_PSI, F_MODEL, F_PD };

typedef struct { double b1, b0, p, J, B; } Model;             /* ZOH of 1 / (J s^2 + B s) */
typedef struct { int nn, nd; double num[MAXC], den[MAXC]; } Tf; /* ascending powers of z^-1 */

/* A switched filter's coefficients, normalised and padded (filters.SwitchedFilter) */
typedef struct { int nx, ny, copies; double b0[2], bt[2][MAXC], at[2][MAXC]; } Coef;
/* its memory: past inputs, past outputs of each copy */
typedef struct { double xh[MAXC], yh[2][MAXC]; } Hist;

typedef struct { /* derived: the design (not in the FMU state; redone from the memory's models) */
    int n_phases, dob, use_ff, psi_on, dither_on, adapting;
    int which[2];                              /* the model of each design phase: 0 stance, 1 swing, 2 mean */
    double k0, k1;
    double designed[2][2];                     /* J, B each design phase's filters were made from */
    Model model[3];                            /* stance, swing, mean of the parameters */
    Tf q, ff[2], ffp[2], fth[2], fu[2], psi[2]; /* normalised, per phase of the design */
    Coef c_ff, c_ffp, c_fth, c_fu, c_psi;
} Design;

/* One phase's estimator: identify.arx.PhaseRLS's state (every number a double; flags 0/1) */
typedef struct {
    double th_ls[3], th_iv[3], P_ls[6], P_iv[9], Sxx[6], Sxy[3], Szz[6];
    double Syy, neff, rows_reset, nseg, rows_seg, closed;
    double th1, th2, tau1, g1, T2, vhat;
} Rls;

/* adapt.Adaptation's state (doubles first; counts as doubles) */
typedef struct {
    Rls rls[2];
    double anchor[2][2], checks[2], updates[2], refused[2], restarts[2], taus[MAX_DELAY + 1], rows[2];
    double ntaus, skip;
    int phase, open;
} Adapt;

typedef struct { /* memory: part of the FMU state */
    Hist ff, ffp, fth, fu, psi;
    double e_prev;
    double dither;       /* the dither level held */
    double k;            /* samples done (an integer) */
    double nominal[2][2]; /* J, B in use per phase */
    double seen[2][2];   /* the parameters J_stance ... B_swing applied last */
    Adapt ad;
    unsigned int prbs;   /* the dither's shift register */
    int uses_preview;
} Memory;

/* -------------------------------------------------------------------- design (design.py) */

static long long comb(int n, int k)
{
    long long c = 1;
    int i;
    if (k < 0 || k > n) return 0;
    for (i = 1; i <= k; i++) c = c * (n - k + i) / i;
    return c;
}

/* Python's float ** int: pow of |x|, negated for an odd power of a negative base */
static double ipow(double x, int k)
{
    double r;
    if (k == 0) return 1.0;
    r = pow(fabs(x), (double)k);
    return (x < 0.0 && (k & 1)) ? -r : r;
}

static double seq_sum(const double *v, int n)
{
    double acc = 0.0;
    int i;
    for (i = 0; i < n; i++) acc += v[i];
    return acc;
}

/* numpy.convolve: the longer operand first, each sum ascending from 0.0 */
static int convolve(const double *a, int na, const double *v, int nv, double *out)
{
    int k, i, n;
    if (nv > na) {
        const double *t = a; int nt = na;
        a = v; na = nv; v = t; nv = nt;
    }
    n = na + nv - 1;
    for (k = 0; k < n; k++) {
        double acc = 0.0;
        for (i = k - nv + 1 > 0 ? k - nv + 1 : 0; i <= k && i < na; i++) acc += a[i] * v[k - i];
        out[k] = acc;
    }
    return n;
}

/* design.polymul of two polynomials: convolve([1.0], a) = a, then convolve(a, b) */
static int polymul(const double *a, int na, const double *b, int nb, double *out)
{
    double first[MAXC];
    int i;
    for (i = 0; i < na; i++) first[i] = 0.0 + a[i] * 1.0;
    return convolve(first, na, b, nb, out);
}

static int leading_zeros(const double *p, int n)
{
    double scale = 0.0;
    int i;
    for (i = 0; i < n; i++) if (fabs(p[i]) > scale) scale = fabs(p[i]);
    if (scale == 0.0) scale = 1.0;
    for (i = 0; i < n; i++) if (fabs(p[i]) > 1e-12 * scale) return i;
    return n;
}

static int relative_degree(const Tf *t) { return leading_zeros(t->num, t->nn) - leading_zeros(t->den, t->nd); }

static double exp_tail(int k, double x) /* sum_{j > k} x^j / j! */
{
    double t = 1.0, s = 0.0;
    int j;
    for (j = 1; j < k + 2; j++) t = t * x / j;
    j = k + 1;
    while (j < 400) {
        s += t;
        j += 1;
        t = t * x / j;
        if (t <= 1e-17 * s) { s += t; break; }
    }
    return s;
}

/* design._binomial_zoh: the exact ZOH of the binomial Q through its Jordan form */
static void binomial_zoh(int n, int r, double x, Tf *q)
{
    int m = n - r, i, j, k, step;
    double c[MAXC], phi[MAXC], v[MAXC], w[MAXC], h[MAXC], d, t, p;
    for (i = 0; i < n; i++) {
        long long nu = 0;
        for (k = i; k <= m; k++) nu += comb(n, k) * comb(k, i) * (((k - i) & 1) ? -1 : 1);
        c[i] = i <= m ? (double)nu : 0.0;
    }
    d = 0.0;
    if (m == n) { /* nu_n */
        long long nu = 0;
        for (k = n; k <= m; k++) nu += comb(n, k) * comb(k, n) * (((k - n) & 1) ? -1 : 1);
        d = (double)nu;
    }
    p = exp(-x);
    t = 1.0;
    for (k = 0; k < n; k++) {
        phi[k] = p * t;
        t = t * x / (k + 1);
    }
    for (i = 0; i < n; i++) v[i] = p * exp_tail(n - 1 - i, x);
    h[0] = d;
    for (step = 0; step < n; step++) {
        double acc = 0.0;
        for (i = 0; i < n; i++) acc += c[i] * v[i];
        h[step + 1] = acc;
        for (i = 0; i < n; i++) {
            acc = 0.0;
            for (k = i; k < n; k++) acc += phi[k - i] * v[k];
            w[i] = acc;
        }
        memcpy(v, w, sizeof(double) * (size_t)n);
    }
    for (i = 0; i <= n; i++) q->den[i] = (double)comb(n, i) * ipow(-p, i);
    for (j = 0; j <= n; j++) {
        double acc = 0.0;
        for (i = 0; i <= j; i++) acc += q->den[i] * h[j - i];
        q->num[j] = acc;
    }
    q->nn = q->nd = n + 1;
}

/* design._binomial_tustin (only its relative degree is used: it is always refused) */
static void binomial_tustin(int n, int r, double x, Tf *q)
{
    double kappa = 2.0 / x;
    int k, i, j;
    for (j = 0; j <= n; j++) q->num[j] = q->den[j] = 0.0;
    for (k = 0; k <= n; k++) {
        double coef = (double)comb(n, k) * ipow(kappa, k);
        for (j = 0; j <= n; j++) {
            long long poly = 0;
            for (i = (j - n + k > 0 ? j - n + k : 0); i <= (j < k ? j : k); i++)
                poly += comb(k, i) * ((i & 1) ? -1 : 1) * comb(n - k, j - i);
            q->den[j] += coef * (double)poly;
            if (k <= n - r) q->num[j] += coef * (double)poly;
        }
    }
    q->nn = q->nd = n + 1;
}

/* design.q_filter; 0, or -1 with the ValueError's text in why */
static int q_filter(double fc, double Ts, int n, int r, int tustin, Tf *q, char *why, size_t size)
{
    double nyquist = 0.5 / Ts, tau, x, scale = 0.0, total, gain, a0;
    char a[CS_NUM_SIZE], b[CS_NUM_SIZE];
    int i, rd;
    if (!isfinite(fc) || fc <= 0.0 || fc >= nyquist) {
        snprintf(why, size, "ValueError: " MSG_NYQUIST, nyquist, Ts, cs_num(fc, a));
        return -1;
    }
    if (n < 1 || n > 8) {
        snprintf(a, sizeof a, "%d", n);
        snprintf(why, size, "ValueError: " MSG_Q_ORDER, a);
        return -1;
    }
    if (r < 0 || r > n) {
        snprintf(a, sizeof a, "%d", r);
        snprintf(why, size, "ValueError: " MSG_Q_REL_DEGREE, n, a);
        return -1;
    }
    tau = 1.0 / (2.0 * PI * fc);
    x = Ts / tau;
    if (tustin) binomial_tustin(n, r, x, q);
    else binomial_zoh(n, r, x, q);
    for (i = 0; i < q->nn; i++) if (fabs(q->num[i]) > scale) scale = fabs(q->num[i]);
    if (scale == 0.0) scale = 1.0;
    for (i = 0; i < q->nn; i++) if (fabs(q->num[i]) < 1e-13 * scale) q->num[i] = 0.0;
    total = seq_sum(q->num, q->nn);
    gain = total != 0.0 ? seq_sum(q->den, q->nd) / total : INFINITY;
    if (!(isfinite(gain) && gain > 0.0)) {
        snprintf(why, size, "ValueError: " MSG_Q_DIGITS, n, cs_num(fc, a), cs_num(Ts, b), x);
        return -1;
    }
    for (i = 0; i < q->nn; i++) q->num[i] = q->num[i] * gain;
    rd = relative_degree(q);
    if (rd < 1) {
        snprintf(why, size, "ValueError: " MSG_Q_DEGREE, n, r, tustin ? "tustin" : "zoh", rd);
        return -1;
    }
    a0 = q->den[0];
    for (i = 0; i < q->nn; i++) q->num[i] = q->num[i] / a0;
    for (i = 0; i < q->nd; i++) q->den[i] = q->den[i] / a0;
    return 0;
}

/* models.discretize */
static Model discretize(double J, double B, double Ts)
{
    Model m;
    double a = B / J, one_minus_p = -expm1(-a * Ts);
    m.J = J;
    m.B = B;
    m.p = 1.0 - one_minus_p;
    m.b1 = (Ts - one_minus_p / a) / B;
    m.b0 = (one_minus_p / a - Ts * m.p) / B;
    return m;
}

/* design.check_model: 0, or -1 with the ValueError's text (which = 0 stance, 1 swing, 2 mean) */
static int check_model(const Model *m, int which, double Ts, char *why, size_t size)
{
    static const char *const NAMES[3] = {"stance", "swing", "mean"};
    char a[CS_NUM_SIZE], b[CS_NUM_SIZE], c[CS_NUM_SIZE], e[CS_NUM_SIZE], f[CS_NUM_SIZE], t[CS_NUM_SIZE];
    if (isfinite(m->b1) && isfinite(m->b0) && m->b1 > 0.0 && m->b0 >= 0.0 && m->p >= 0.0 && m->p < 1.0) return 0;
    snprintf(why, size, "ValueError: " MSG_MODEL, NAMES[which], cs_num(m->J, a), cs_num(m->B, b), cs_num(Ts, t),
             cs_num(m->b1, c), cs_num(m->b0, e), cs_num(m->p, f));
    return -1;
}

/* design.extrapolation_coefficients: Lagrange weights of x[k - i] for x[k + ahead]; their number */
static int extrapolation(int e, int ahead, double *ext)
{
    int i, j;
    if (e == -1) {
        ext[0] = 1.0;
        return 1;
    }
    for (i = 0; i <= e; i++) {
        double w = 1.0;
        for (j = 0; j <= e; j++)
            if (j != i) w *= (double)(ahead + j) / (double)(j - i);
        ext[i] = w;
    }
    return e + 1;
}

/* design.feedforward, with extrapolation order e (-1: none), for a loop delay of `delay` samples,
 * fed with the reference (preview 0) or with its preview two samples ahead (preview 1) */
static void feedforward(const Model *m, double k0, double k1, int e, int delay, int preview, Tf *out)
{
    double bo[3 + MAX_DELAY], pd[2] = {k0, k1}, conv[4 + MAX_DELAY], closed[4 + MAX_DELAY];
    double bo_rev[2] = {m->b0, m->b1}, num[MAXC], ext[8], s;
    int i, nn, ne, nl;
    for (i = 0; i < 1 + delay; i++) bo[i] = 0.0;
    bo[1 + delay] = m->b1;
    bo[2 + delay] = m->b0;
    nl = polymul(bo, 3 + delay, pd, 2, conv);
    for (i = 0; i < nl; i++) closed[i] = (i == 0 ? 1.0 : i == 1 ? -(1.0 + m->p) : i == 2 ? m->p : 0.0) + conv[i];
    nn = polymul(bo_rev, 2, closed, nl, num);
    if (preview) ne = delay ? extrapolation(e, delay, ext) : extrapolation(-1, 0, ext);
    else ne = extrapolation(e, 2 + delay, ext);
    out->nn = polymul(ext, ne, num, nn, out->num);
    s = pow(m->b1 + m->b0, 2.0);
    out->den[0] = s * k0;
    out->den[1] = s * k1;
    out->nd = 2;
}

/* design.delayed: z^-delay t */
static void delay_tf(Tf *t, int delay)
{
    int i;
    if (delay == 0) return;
    for (i = t->nn - 1; i >= 0; i--) t->num[i + delay] = t->num[i];
    for (i = 0; i < delay; i++) t->num[i] = 0.0;
    t->nn += delay;
}

/* design.allowance_numerator: 0, or -1 with the ValueError's text */
static int allowance(const Model *m, int form, double alpha0, double *c1, double *c0, char *why, size_t size)
{
    double zero;
    char a[CS_NUM_SIZE];
    if (form == FORM_NONE) { *c1 = m->b1; *c0 = m->b0; }
    else if (form == FORM_PAPER) { *c1 = m->b1; *c0 = (1.0 + alpha0) * m->b0; }
    else { *c1 = m->b1 + m->b0; *c0 = 0.0; }
    zero = *c0 != 0.0 ? -*c0 / *c1 : 0.0;
    if (fabs(zero) >= 1.0) {
        snprintf(why, size, "ValueError: " MSG_ALPHA0, cs_num(alpha0, a), zero);
        return -1;
    }
    return 0;
}

static void normalise(Tf *t) /* filters.normalize */
{
    double a0 = t->den[0];
    int i;
    for (i = 0; i < t->nn; i++) t->num[i] = t->num[i] / a0;
    for (i = 0; i < t->nd; i++) t->den[i] = t->den[i] / a0;
}

/* design.dob_filters and design.allowance_filter of one phase */
static int dob(const Model *m, const Tf *q, int form, double alpha0, int delay, Tf *fth, Tf *fu, Tf *psi, char *why,
               size_t size)
{
    double c1, c0, ba[2], ao[3] = {1.0, -(1.0 + m->p), m->p}, bo[2] = {m->b1, m->b0};
    int nba;
    if (relative_degree(q) < 1 || q->num[0] != 0.0) {
        snprintf(why, size, "ValueError: " MSG_Q_PROPER);
        return -1;
    }
    if (allowance(m, form, alpha0, &c1, &c0, why, size) != 0) return -1;
    ba[0] = c1;
    ba[1] = c0;
    nba = c0 == 0.0 ? 1 : 2; /* _trim_trailing */
    fth->nn = polymul(q->num + 1, q->nn - 1, ao, 3, fth->num);
    fth->nd = polymul(q->den, q->nd, ba, nba, fth->den);
    if (form == FORM_NONE) {
        *fu = *q;
    } else {
        fu->nn = polymul(q->num, q->nn, bo, 2, fu->num);
        fu->nd = polymul(q->den, q->nd, ba, nba, fu->den);
    }
    if (form == FORM_NONE) {
        psi->num[0] = 0.0; psi->den[0] = 1.0; psi->nn = psi->nd = 1;
    } else if (form == FORM_PAPER) {
        psi->num[0] = 0.0; psi->num[1] = 0.0; psi->num[2] = alpha0 * m->b0;
        memcpy(psi->den, ao, sizeof ao);
        psi->nn = psi->nd = 3;
    } else {
        psi->num[0] = 0.0; psi->num[1] = m->b0;
        psi->den[0] = 1.0; psi->den[1] = -m->p;
        psi->nn = psi->nd = 2;
    }
    delay_tf(fu, delay);
    if (form != FORM_NONE) delay_tf(psi, delay);
    normalise(fth);
    normalise(fu);
    normalise(psi);
    return 0;
}

/* filters.SwitchedFilter's coefficients of the phases' filters, holding at least nb and na
 * coefficients (a redesign keeps the lengths the initial design made, as set_phase does) */
static void switched(const Tf *tf, int n_phases, int copies, int nb, int na, Coef *c)
{
    int ph, i;
    memset(c, 0, sizeof *c);
    for (ph = 0; ph < n_phases; ph++) {
        if (tf[ph].nn > nb) nb = tf[ph].nn;
        if (tf[ph].nd > na) na = tf[ph].nd;
    }
    c->nx = nb - 1;
    c->ny = na - 1;
    c->copies = copies;
    for (ph = 0; ph < n_phases; ph++) {
        c->b0[ph] = tf[ph].num[0];
        for (i = 1; i < tf[ph].nn; i++) c->bt[ph][i - 1] = tf[ph].num[i];
        for (i = 1; i < tf[ph].nd; i++) c->at[ph][i - 1] = tf[ph].den[i];
    }
}

/* controller._phase_design: the filters of design phase i on model m (which: its name) */
static int design_phase(const Vars *v, Design *d, int i, const Model *m, int which, char *why, size_t size)
{
    int form = v->mode == MODE_GACPP ? v->allowance : FORM_NONE;
    if (check_model(m, which, v->Ts, why, size) != 0) return -1;
    if (dob(m, &d->q, form, v->alpha0, v->loop_delay, &d->fth[i], &d->fu[i], &d->psi[i], why, size)) return -1;
    feedforward(m, d->k0, d->k1, v->ff_extrapolation, v->loop_delay, 0, &d->ff[i]);
    feedforward(m, d->k0, d->k1, v->ff_extrapolation, v->loop_delay, 1, &d->ffp[i]);
    normalise(&d->ff[i]);
    normalise(&d->ffp[i]);
    return 0;
}

/* ControllerConfig.validate and controller_design, in their order: 0, or -1 with the reason */
static int design(const Vars *v, Design *d, char *why, size_t size)
{
    static const int NOMINAL[3] = {0, 1, 2};
    char a[CS_NUM_SIZE], b[CS_NUM_SIZE];
    int ph, copies;
    memset(d, 0, sizeof *d);
    if (!(v->dither_amplitude >= 0.0 && v->dither_amplitude <= v->tau_max)) {
        snprintf(why, size, "ValueError: " MSG_DITHER, cs_num(v->tau_max, a), cs_num(v->dither_amplitude, b));
        return -1;
    }
    if (v->Kp == 0.0 && v->Kd == 0.0) {
        snprintf(why, size, "ValueError: " MSG_GAINS);
        return -1;
    }
    d->k0 = v->Kp + v->Kd / v->Ts;
    d->k1 = -v->Kd / v->Ts;
    if (!(isfinite(d->k0) && isfinite(d->k1))) { /* a subnormal Ts: every torque would be refused */
        char c[CS_NUM_SIZE];
        snprintf(why, size, "ValueError: " MSG_PD_GAIN, cs_num(v->Kd, a), cs_num(v->Ts, b), cs_num(d->k0, c));
        return -1;
    }
    d->dob = v->mode != MODE_PD;
    d->use_ff = d->dob && v->feedforward;
    d->psi_on = v->mode == MODE_GACPP;
    d->dither_on = v->dither_amplitude > 0.0;
    d->adapting = v->adapt && (v->mode == MODE_HYBRID || v->mode == MODE_GACPP);
    if (!d->dob) return 0;
    d->model[0] = discretize(v->J_stance, v->B_stance, v->Ts);
    d->model[1] = discretize(v->J_swing, v->B_swing, v->Ts);
    d->model[2] = discretize(0.5 * (v->J_stance + v->J_swing), 0.5 * (v->B_stance + v->B_swing), v->Ts);
    if (v->mode == MODE_DOB) {
        d->n_phases = 1;
        d->which[0] = NOMINAL[v->nominal];
    } else {
        d->n_phases = 2;
        d->which[0] = 0;
        d->which[1] = 1;
    }
    for (ph = 0; ph < d->n_phases; ph++)
        if (check_model(&d->model[d->which[ph]], d->which[ph], v->Ts, why, size) != 0) return -1;
    if (q_filter(v->q_cutoff_hz, v->Ts, v->q_order, v->q_rel_degree, v->q_discretization == 1, &d->q, why, size))
        return -1;
    for (ph = 0; ph < d->n_phases; ph++) {
        const Model *m = &d->model[d->which[ph]];
        if (design_phase(v, d, ph, m, d->which[ph], why, size) != 0) return -1;
        d->designed[ph][0] = m->J;
        d->designed[ph][1] = m->B;
    }
    copies = (d->n_phases > 1 && v->switching == 1) ? d->n_phases : 1;
    switched(d->ff, d->n_phases, copies, 0, 0, &d->c_ff);
    switched(d->ffp, d->n_phases, copies, 0, 0, &d->c_ffp);
    switched(d->fth, d->n_phases, copies, 0, 0, &d->c_fth);
    switched(d->fu, d->n_phases, copies, 0, 0, &d->c_fu);
    switched(d->psi, d->n_phases, copies, 0, 0, &d->c_psi);
    return 0;
}

/* ---------------------------------------------------------------- runtime (filters.py) */

static double filter_output(const Coef *c, int ph, const double *xh, const double *yh, double x)
{
    double y = c->b0[ph] * x;
    int i;
    for (i = 0; i < c->nx; i++) y += c->bt[ph][i] * xh[i];
    for (i = 0; i < c->ny; i++) y -= c->at[ph][i] * yh[i];
    return y;
}

static void push(double *h, int n, double value)
{
    int i;
    for (i = n - 1; i > 0; i--) h[i] = h[i - 1];
    if (n > 0) h[0] = value;
}

static double filter_step(const Coef *c, Hist *h, double x, int phase)
{
    double y = 0.0;
    int k;
    if (c->copies == 1) {
        y = filter_output(c, phase, h->xh, h->yh[0], x);
        push(h->yh[0], c->ny, y);
    } else {
        for (k = 0; k < c->copies; k++) {
            double yk = filter_output(c, k, h->xh, h->yh[k], x);
            push(h->yh[k], c->ny, yk);
            if (k == phase) y = yk;
        }
    }
    push(h->xh, c->nx, x);
    return y;
}

static void filter_fill(const Coef *c, Hist *h, double x, double y)
{
    int i, k;
    for (i = 0; i < c->nx; i++) h->xh[i] = x;
    for (k = 0; k < c->copies; k++)
        for (i = 0; i < c->ny; i++) h->yh[k][i] = y;
}

/* ------------------------------------------- the nominal models in use (controller.py) */

/* models.phase_models of the nominal models nominal[phase] = {J, B}: stance, swing, mean */
static void models_of(const double nominal[2][2], double Ts, Model out[3])
{
    out[0] = discretize(nominal[0][0], nominal[0][1], Ts);
    out[1] = discretize(nominal[1][0], nominal[1][1], Ts);
    out[2] = discretize(0.5 * (nominal[0][0] + nominal[1][0]), 0.5 * (nominal[0][1] + nominal[1][1]), Ts);
}

/* GacppController._use_model: the design phases whose model differs from the one their filters
 * were made from are redesigned (their filters' memory kept); on a refusal (-1 with the
 * ValueError's text) nothing changes */
static int redesign(const Vars *v, Design *d, const double nominal[2][2], char *why, size_t size)
{
    static const char *const NAMES[3] = {"stance", "swing", "mean"};
    static const char *const LABELS[5] = {"ff", "ff_preview", "f_theta", "f_u", "psi"}; /* controller._FILTERS */
    Design next;
    Model models[3];
    int i, j, changed = 0, copies;
    if (!d->dob) return 0;
    models_of(nominal, v->Ts, models);
    next = *d;
    for (i = 0; i < d->n_phases; i++) {
        const Model *m = &models[d->which[i]];
        const Tf *tfs[5];
        const Coef *cs[5];
        if (m->J == d->designed[i][0] && m->B == d->designed[i][1]) continue;
        if (design_phase(v, &next, i, m, d->which[i], why, size) != 0) return -1;
        tfs[0] = &next.ff[i]; tfs[1] = &next.ffp[i]; tfs[2] = &next.fth[i]; tfs[3] = &next.fu[i];
        tfs[4] = &next.psi[i];
        cs[0] = &d->c_ff; cs[1] = &d->c_ffp; cs[2] = &d->c_fth; cs[3] = &d->c_fu; cs[4] = &d->c_psi;
        for (j = 0; j < 5; j++)
            if (tfs[j]->nn > cs[j]->nx + 1 || tfs[j]->nd > cs[j]->ny + 1) {
                char a[CS_NUM_SIZE], b[CS_NUM_SIZE];
                snprintf(why, size, "ValueError: " MSG_MODEL_FIT, NAMES[d->which[i]], cs_num(m->J, a), cs_num(m->B, b),
                         LABELS[j], tfs[j]->nn, tfs[j]->nd, cs[j]->nx + 1, cs[j]->ny + 1);
                return -1;
            }
        next.designed[i][0] = m->J;
        next.designed[i][1] = m->B;
        changed = 1;
    }
    if (!changed) return 0;
    copies = next.c_ff.copies;
    switched(next.ff, next.n_phases, copies, d->c_ff.nx + 1, d->c_ff.ny + 1, &next.c_ff);
    switched(next.ffp, next.n_phases, copies, d->c_ffp.nx + 1, d->c_ffp.ny + 1, &next.c_ffp);
    switched(next.fth, next.n_phases, copies, d->c_fth.nx + 1, d->c_fth.ny + 1, &next.c_fth);
    switched(next.fu, next.n_phases, copies, d->c_fu.nx + 1, d->c_fu.ny + 1, &next.c_fu);
    switched(next.psi, next.n_phases, copies, d->c_psi.nx + 1, d->c_psi.ny + 1, &next.c_psi);
    *d = next;
    return 0;
}

/* ---------------------------------------------- the estimator (identify/arx.py PhaseRLS) */

#define RLS_P0 1e6    /* PhaseRLS's defaults: p0, n_boot; method iv, gravity_hold trapezoid */
#define RLS_NBOOT 50.0
#define GUARD 2       /* gacpp.core.adapt.GUARD */
#define B_SETTLED 1.05 /* gacpp.core.adapt.B_SETTLED */

static double py_max(double a, double b) { return b > a ? b : a; } /* Python's max(a, b) */
static double py_min(double a, double b) { return b < a ? b : a; }

/* PhaseRLS(Ts, initial=(J, B)): reset() and start_segment() */
static void rls_init(Rls *r, double J, double B, double Ts)
{
    Model m = discretize(J, B, Ts);
    memset(r, 0, sizeof *r);
    r->th_ls[0] = r->th_iv[0] = m.p;
    r->th_ls[1] = r->th_iv[1] = m.b1 / Ts;
    r->th_ls[2] = r->th_iv[2] = m.b0 / Ts;
    r->P_ls[0] = r->P_ls[3] = r->P_ls[5] = RLS_P0;
    r->P_iv[0] = r->P_iv[4] = r->P_iv[8] = RLS_P0;
}

static void rls_start_segment(Rls *r)
{
    r->nseg = r->rows_seg = r->closed = 0.0;
    r->th1 = r->th2 = r->tau1 = r->g1 = r->T2 = r->vhat = 0.0;
}

/* PhaseRLS._row: least squares and auxiliary-model instrumental variables, one row */
static void rls_row(Rls *r, double x0, double x1, double x2, double y, double lam)
{
    double *P = r->P_ls, *th = r->th_ls, *Q = r->P_iv, *tv = r->th_iv, *S = r->Sxx, *Sy = r->Sxy, *Z = r->Szz;
    double a0, a1, a2, den, e, k, il, rr, z0, q0, q1, q2, w0, w1, w2, pa;
    const double *aux;
    a0 = P[0] * x0 + P[1] * x1 + P[2] * x2;
    a1 = P[1] * x0 + P[3] * x1 + P[4] * x2;
    a2 = P[2] * x0 + P[4] * x1 + P[5] * x2;
    den = lam + x0 * a0 + x1 * a1 + x2 * a2;
    e = y - (th[0] * x0 + th[1] * x1 + th[2] * x2);
    k = e / den;
    th[0] += a0 * k;
    th[1] += a1 * k;
    th[2] += a2 * k;
    il = P[0] + P[3] + P[5] < 3.0 * RLS_P0 ? 1.0 / lam : 1.0;
    rr = 1.0 / den;
    P[0] = (P[0] - a0 * a0 * rr) * il;
    P[1] = (P[1] - a0 * a1 * rr) * il;
    P[2] = (P[2] - a0 * a2 * rr) * il;
    P[3] = (P[3] - a1 * a1 * rr) * il;
    P[4] = (P[4] - a1 * a2 * rr) * il;
    P[5] = (P[5] - a2 * a2 * rr) * il;
    if (r->rows_seg == 0.0) r->vhat = x0;
    z0 = r->vhat;
    q0 = Q[0] * z0 + Q[1] * x1 + Q[2] * x2;
    q1 = Q[3] * z0 + Q[4] * x1 + Q[5] * x2;
    q2 = Q[6] * z0 + Q[7] * x1 + Q[8] * x2;
    w0 = x0 * Q[0] + x1 * Q[3] + x2 * Q[6];
    w1 = x0 * Q[1] + x1 * Q[4] + x2 * Q[7];
    w2 = x0 * Q[2] + x1 * Q[5] + x2 * Q[8];
    den = lam + x0 * q0 + x1 * q1 + x2 * q2;
    e = y - (tv[0] * x0 + tv[1] * x1 + tv[2] * x2);
    k = e / den;
    tv[0] += q0 * k;
    tv[1] += q1 * k;
    tv[2] += q2 * k;
    rr = 1.0 / den;
    il = fabs(Q[0]) + fabs(Q[4]) + fabs(Q[8]) < 3.0 * RLS_P0 ? 1.0 / lam : 1.0;
    Q[0] = (Q[0] - q0 * w0 * rr) * il;
    Q[1] = (Q[1] - q0 * w1 * rr) * il;
    Q[2] = (Q[2] - q0 * w2 * rr) * il;
    Q[3] = (Q[3] - q1 * w0 * rr) * il;
    Q[4] = (Q[4] - q1 * w1 * rr) * il;
    Q[5] = (Q[5] - q1 * w2 * rr) * il;
    Q[6] = (Q[6] - q2 * w0 * rr) * il;
    Q[7] = (Q[7] - q2 * w1 * rr) * il;
    Q[8] = (Q[8] - q2 * w2 * rr) * il;
    aux = r->rows_reset >= RLS_NBOOT ? tv : th;
    pa = aux[0];
    if (!(-0.999 < pa && pa < 0.999)) { /* keep the auxiliary model stable */
        aux = th;
        pa = py_min(py_max(th[0], 0.0), 0.999);
    }
    r->vhat = pa * z0 + aux[1] * x1 + aux[2] * x2;
    S[0] = lam * S[0] + x0 * x0;
    S[1] = lam * S[1] + x0 * x1;
    S[2] = lam * S[2] + x0 * x2;
    S[3] = lam * S[3] + x1 * x1;
    S[4] = lam * S[4] + x1 * x2;
    S[5] = lam * S[5] + x2 * x2;
    Sy[0] = lam * Sy[0] + x0 * y;
    Sy[1] = lam * Sy[1] + x1 * y;
    Sy[2] = lam * Sy[2] + x2 * y;
    r->Syy = lam * r->Syy + y * y;
    Z[0] = lam * Z[0] + z0 * z0;
    Z[1] = lam * Z[1] + z0 * x1;
    Z[2] = lam * Z[2] + z0 * x2;
    Z[3] = lam * Z[3] + x1 * x1;
    Z[4] = lam * Z[4] + x1 * x2;
    Z[5] = lam * Z[5] + x2 * x2;
    r->neff = lam * r->neff + 1.0;
    r->rows_reset += 1.0;
    r->rows_seg += 1.0;
}

/* PhaseRLS.update(theta, tau) (has_tau 0: tau None, the segment closes); 1 if a row was made */
static int rls_update(Rls *r, double theta, int has_tau, double tau, double gain, double Ts, double lam)
{
    double g = gain * sin(theta), n = r->nseg;
    int row = 0;
    if (n >= 1.0) {
        double T1 = r->tau1 + 0.5 * (r->g1 + g);
        if (n >= 2.0) {
            double inv = 1.0 / Ts;
            rls_row(r, (r->th1 - r->th2) * inv, T1, r->T2, (theta - r->th1) * inv, lam);
            row = 1;
        }
        r->T2 = T1;
    }
    r->th2 = r->th1;
    r->th1 = theta;
    r->g1 = g;
    r->nseg = n + 1.0;
    if (has_tau) r->tau1 = tau;
    else r->closed = 1.0;
    return row;
}

/* adapt._finite: the sum of the state, in Python's order, is finite */
static int rls_finite(const Rls *r)
{
    const double *lists[7] = {r->th_ls, r->th_iv, r->P_ls, r->P_iv, r->Sxx, r->Sxy, r->Szz};
    static const int LENGTHS[7] = {3, 3, 6, 9, 6, 3, 6};
    double total = r->Syy + r->neff + r->th1 + r->th2 + r->tau1 + r->g1 + r->T2 + r->vhat;
    int i, j;
    for (i = 0; i < 7; i++)
        for (j = 0; j < LENGTHS[i]; j++) total += lists[i][j];
    return isfinite(total);
}

/* adapt._covariance (instrumental variables): var * Q Szz Q^T */
static void rls_covariance(const Rls *r, double var, double C[3][3])
{
    const double *Q = r->P_iv, *Z = r->Szz;
    double zz[3][3], qz[3][3];
    int i, j, k;
    zz[0][0] = Z[0]; zz[0][1] = Z[1]; zz[0][2] = Z[2];
    zz[1][0] = Z[1]; zz[1][1] = Z[3]; zz[1][2] = Z[4];
    zz[2][0] = Z[2]; zz[2][1] = Z[4]; zz[2][2] = Z[5];
    for (i = 0; i < 3; i++)
        for (j = 0; j < 3; j++) {
            double acc = 0.0;
            for (k = 0; k < 3; k++) acc += Q[3 * i + k] * zz[k][j];
            qz[i][j] = acc;
        }
    for (i = 0; i < 3; i++)
        for (j = 0; j < 3; j++) {
            double acc = 0.0;
            for (k = 0; k < 3; k++) acc += qz[i][k] * Q[3 * j + k];
            C[i][j] = var * acc;
        }
}

static double quadratic(double C[3][3], const double g[3])
{
    double acc = 0.0;
    int i, j;
    for (i = 0; i < 3; i++) {
        double row = 0.0;
        for (j = 0; j < 3; j++) row += C[i][j] * g[j];
        acc += g[i] * row;
    }
    if (!isfinite(acc)) return INFINITY; /* an overflowed product: no bound on the spread */
    return acc > 0.0 ? acc : 0.0;
}

/* adapt.quality: excitation, J, B, se_J, se_B (NaN where Python has NaN) */
static void rls_quality(const Rls *r, double Ts, double q[5])
{
    const double *S = r->Sxx, *Sy = r->Sxy, *th = r->th_iv;
    double d0 = S[0], d1 = S[3], d2 = S[5], exc, p, c1, c0, s, B, lnp, J, dof, rss, var, C[3][3], dB[3], dJ[3];
    double sym[3][3], p01 = d0 * d1, p02 = d0 * d2, p12 = d1 * d2;
    int i, j;
    /* a product of two positive sums can underflow to 0 (regressors of 1e-160): no excitation */
    if (d0 > 0.0 && d1 > 0.0 && d2 > 0.0 && p01 > 0.0 && p02 > 0.0 && p12 > 0.0) {
        double c01 = S[1] / sqrt(p01), c02 = S[2] / sqrt(p02), c12 = S[4] / sqrt(p12);
        exc = 1.0 + 2.0 * c01 * c02 * c12 - c01 * c01 - c02 * c02 - c12 * c12;
        exc = exc > 0.0 ? exc : 0.0;
    } else {
        exc = 0.0;
    }
    q[0] = exc;
    q[1] = q[2] = q[3] = q[4] = NAN;
    p = th[0];
    c1 = th[1];
    c0 = th[2];
    s = c1 + c0;
    if (!(0.0 < p && p < 1.0) || !(s > 0.0)) return;
    B = (1.0 - p) / s;
    lnp = log(p);
    J = -B * Ts / lnp;
    q[1] = J;
    q[2] = B;
    dof = r->neff - 3.0;
    if (dof <= 0.0) return;
    sym[0][0] = S[0]; sym[0][1] = S[1]; sym[0][2] = S[2];
    sym[1][0] = S[1]; sym[1][1] = S[3]; sym[1][2] = S[4];
    sym[2][0] = S[2]; sym[2][1] = S[4]; sym[2][2] = S[5];
    rss = r->Syy - 2.0 * (th[0] * Sy[0] + th[1] * Sy[1] + th[2] * Sy[2]);
    for (i = 0; i < 3; i++) {
        double acc = 0.0;
        for (j = 0; j < 3; j++) acc += sym[i][j] * th[j];
        rss += th[i] * acc;
    }
    if (!isfinite(rss)) { /* the residual's sum overflowed: nothing bounds the estimate's spread */
        q[3] = q[4] = INFINITY;
        return;
    }
    var = (rss > 0.0 ? rss : 0.0) / dof;
    rls_covariance(r, var, C);
    dB[0] = -1.0 / s;
    dB[1] = -B / s;
    dB[2] = -B / s;
    dJ[0] = -Ts * dB[0] / lnp + Ts * B / (p * lnp * lnp);
    dJ[1] = -Ts * dB[1] / lnp;
    dJ[2] = -Ts * dB[2] / lnp;
    q[3] = sqrt(quadratic(C, dJ));
    q[4] = sqrt(quadratic(C, dB));
}

/* ------------------------------------------------------------- the adaptation (adapt.py) */

static double gravity_gain(const Vars *v, int ph) { return ph == 0 ? v->adapt_mgl_stance : -v->adapt_mgl_swing; }

/* Adaptation.reset, from the nominal models nominal */
static void adapt_reset(Adapt *a, const double nominal[2][2], double Ts)
{
    int ph;
    memset(a, 0, sizeof *a);
    for (ph = 0; ph < 2; ph++) {
        rls_init(&a->rls[ph], nominal[ph][0], nominal[ph][1], Ts);
        a->anchor[ph][0] = nominal[ph][0];
        a->anchor[ph][1] = nominal[ph][1];
    }
    a->phase = -1;
}

/* adapt._limited; most: the variable table's maximum of that J or B (its max attribute) */
static double limited(const Vars *v, double target, double current, double anchor, double most)
{
    double lo = v->adapt_min_factor * anchor, hi = v->adapt_max_factor * anchor, value, up, down;
    value = target < lo ? lo : target > hi ? hi : target;
    up = current * v->adapt_rate_up;
    down = current / v->adapt_rate_down;
    value = value > up ? up : value < down ? down : value;
    return value > most ? most : value;
}

/* Adaptation._check of phase ph: 1 with the update in JB, or 0 */
static int adapt_check(const Vars *v, Adapt *a, int ph, const double current[2], double JB[2])
{
    double q[5], J0 = current[0], B0 = current[1], B1, J1;
    a->checks[ph] += 1.0;
    if (a->rls[ph].rows_reset < (double)v->adapt_min_rows) return 0;
    rls_quality(&a->rls[ph], v->Ts, q);
    if (!(q[0] >= v->adapt_min_excitation && isfinite(q[1]) && q[4] <= v->adapt_max_rel_se * q[2])) return 0;
    B1 = limited(v, v->adapt_b_margin * q[2], B0, a->anchor[ph][1], VARIABLES[ph ? VR_B_swing : VR_B_stance].max);
    J1 = J0;
    if (v->adapt_J && B0 / B_SETTLED <= B1 && B1 <= B0 * B_SETTLED && q[3] <= v->adapt_max_rel_se * q[1])
        J1 = limited(v, q[1], J0, a->anchor[ph][0], VARIABLES[ph ? VR_J_swing : VR_J_stance].max);
    if (J1 == J0 && B1 == B0) return 0;
    a->updates[ph] += 1.0;
    JB[0] = J1;
    JB[1] = B1;
    return 1;
}

/* Adaptation.step: 1 when sample k calls for an update of phase *which, in JB */
static int adapt_step(const Vars *v, Adapt *a, double theta, int stance, double tau, const double nominal[2][2],
                      int *which, double JB[2])
{
    int ph = stance ? 0 : 1, row, n = v->adapt_delay + 1, i;
    Rls *r;
    if ((int)a->ntaus < n) {
        a->taus[(int)a->ntaus] = tau;
        a->ntaus += 1.0;
    } else {
        for (i = 0; i < n - 1; i++) a->taus[i] = a->taus[i + 1];
        a->taus[n - 1] = tau;
    }
    if (ph != a->phase) {
        if (a->open && a->phase >= 0) { /* closes the segment's last interval */
            Rls *last = &a->rls[a->phase];
            rls_update(last, theta, 0, 0.0, gravity_gain(v, a->phase), v->Ts, v->adapt_forgetting);
            if (!rls_finite(last)) {
                a->restarts[a->phase] += 1.0;
                rls_init(last, nominal[a->phase][0], nominal[a->phase][1], v->Ts);
            }
        }
        a->phase = ph;
        a->skip = GUARD;
        a->open = 0;
    }
    if (!a->open) {
        if (a->skip > 0.0) {
            a->skip -= 1.0;
            return 0;
        }
        if ((int)a->ntaus <= v->adapt_delay) return 0; /* the torque acting now is not known yet */
        rls_start_segment(&a->rls[ph]);
        a->open = 1;
    }
    r = &a->rls[ph];
    row = rls_update(r, theta, 1, a->taus[0], gravity_gain(v, ph), v->Ts, v->adapt_forgetting);
    if (!rls_finite(r)) { /* absurd inputs overflowed the sums: start again from the model in use */
        a->restarts[ph] += 1.0;
        rls_init(r, nominal[ph][0], nominal[ph][1], v->Ts);
        rls_update(r, theta, 1, a->taus[0], gravity_gain(v, ph), v->Ts, v->adapt_forgetting);
        return 0;
    }
    if (!row) return 0;
    a->rows[ph] += 1.0;
    if (a->rows[ph] < (double)v->adapt_interval) return 0;
    a->rows[ph] = 0.0;
    *which = ph;
    return adapt_check(v, a, ph, nominal[ph], JB);
}

/* ---------------------------------------------------------------------------- the hooks */

static void publish_nominal(Vars *v, const double nominal[2][2])
{
    v->J_stance_hat = nominal[0][0];
    v->B_stance_hat = nominal[0][1];
    v->J_swing_hat = nominal[1][0];
    v->B_swing_hat = nominal[1][1];
}

static void parameter_models(const Vars *v, double out[2][2])
{
    out[0][0] = v->J_stance;
    out[0][1] = v->B_stance;
    out[1][0] = v->J_swing;
    out[1][1] = v->B_swing;
}

static void initial_outputs(cs_instance *inst)
{
    Vars *v = (Vars *)cs_vars(inst);
    double nominal[2][2];
    parameter_models(v, nominal);
    publish_nominal(v, nominal);
}

static cs_result setup(cs_instance *inst, char *why, size_t size)
{
    Vars *v = (Vars *)cs_vars(inst);
    Design *d = (Design *)cs_derived(inst);
    Memory *m = (Memory *)cs_memory(inst);
    if (design(v, d, why, size) != 0) return CS_ERROR;
    memset(m, 0, sizeof *m); /* GacppController.reset(): filters filled with 0 */
    m->prbs = (unsigned int)v->dither_seed;
    parameter_models(v, m->nominal);
    parameter_models(v, m->seen);
    if (d->adapting) adapt_reset(&m->ad, m->nominal, v->Ts);
    v->tau = v->d_hat = v->r = v->theta_hat = v->u_c = v->dither = 0.0;
    publish_nominal(v, m->nominal);
    return CS_OK;
}

/* The nominal models at the start of a step: a state's (restored), then those the host set
 * between steps (GacppControllerSlave.step, GacppController.set_nominal); 0, or -1 with why */
static int nominal_models(Vars *v, Design *d, Memory *m, char *why, size_t size)
{
    double set[2][2];
    int ph;
    if (redesign(v, d, m->nominal, why, size) != 0) return -1;
    parameter_models(v, set);
    for (ph = 0; ph < 2; ph++) {
        double next[2][2];
        if (set[ph][0] == m->seen[ph][0] && set[ph][1] == m->seen[ph][1]) continue;
        memcpy(next, m->nominal, sizeof next);
        next[ph][0] = set[ph][0];
        next[ph][1] = set[ph][1];
        if (redesign(v, d, next, why, size) != 0) return -1;
        memcpy(m->nominal, next, sizeof next);
        if (d->adapting) {
            m->ad.anchor[ph][0] = set[ph][0];
            m->ad.anchor[ph][1] = set[ph][1];
        }
        m->seen[ph][0] = set[ph][0];
        m->seen[ph][1] = set[ph][1];
    }
    return 0;
}

static cs_result step(cs_instance *inst, double t, double h, char *why, size_t size)
{
    Vars *v = (Vars *)cs_vars(inst);
    Design *d = (Design *)cs_derived(inst);
    Memory *m = (Memory *)cs_memory(inst);
    double r, e, u_c, d_hat, u, tau, theta = v->theta;
    int phase;
    char a[CS_NUM_SIZE], b[CS_NUM_SIZE];
    (void)t;
    (void)h;
    if (nominal_models(v, d, m, why, size) != 0) return CS_DISCARD;
    if (m->k == 0.0) /* the preview is used when the master set it before the first step */
        m->uses_preview = d->use_ff && v->ff_preview && cs_was_set(inst, VR_theta_ref_preview);
    phase = (v->stance || d->n_phases == 1) ? 0 : 1;
    if (m->k == 0.0) { /* warm start: the steady state of the first inputs */
        m->e_prev = v->theta_ref - theta;
        if (d->dob) {
            double preview = m->uses_preview ? v->theta_ref_preview : v->theta_ref;
            filter_fill(&d->c_ff, &m->ff, v->theta_ref, v->theta_ref);
            filter_fill(&d->c_ffp, &m->ffp, preview, preview);
            filter_fill(&d->c_fth, &m->fth, theta, 0.0);
            filter_fill(&d->c_fu, &m->fu, 0.0, 0.0);
            filter_fill(&d->c_psi, &m->psi, 0.0, 0.0);
        }
    }
    if (!d->use_ff) r = v->theta_ref;
    else if (m->uses_preview) r = filter_step(&d->c_ffp, &m->ffp, v->theta_ref_preview, phase);
    else r = filter_step(&d->c_ff, &m->ff, v->theta_ref, phase);
    e = r - theta;
    u_c = d->k0 * e + d->k1 * m->e_prev;
    m->e_prev = e;
    if (d->dob) {
        /* F_u is strictly proper: step it with a placeholder, write the torque into its memory after */
        d_hat = filter_step(&d->c_fth, &m->fth, theta, phase) - filter_step(&d->c_fu, &m->fu, 0.0, phase);
        u = u_c - d_hat;
    } else {
        d_hat = 0.0;
        u = u_c;
    }
    if (d->dither_on) {
        if (fmod(m->k, (double)v->dither_hold) == 0.0) {
            unsigned int bit = m->prbs & 1u;
            m->prbs >>= 1;
            if (bit) m->prbs ^= PRBS_TAPS;
            m->dither = bit ? v->dither_amplitude : -v->dither_amplitude;
        }
        u += m->dither;
    }
    if (u > v->tau_max) tau = v->tau_max;
    else if (u < -v->tau_max) tau = -v->tau_max;
    else tau = u;
    if (!isfinite(u)) { /* tau becomes 0 (its safe value) with the error state */
        snprintf(why, size, "ControllerError: non-finite torque at sample %.0f (u_c=%s, d_hat=%s); output set to 0",
                 m->k, cs_num(u_c, a), cs_num(d_hat, b));
        return CS_DISCARD;
    }
    if (d->dob) {
        m->fu.xh[0] = tau;
        v->theta_hat = d->psi_on ? theta + filter_step(&d->c_psi, &m->psi, tau, phase) : theta;
    } else {
        v->theta_hat = theta;
    }
    v->r = r;
    v->u_c = u_c;
    v->d_hat = d_hat;
    v->tau = tau;
    v->dither = m->dither;
    m->k += 1.0;
    if (d->adapting) {
        double JB[2];
        int ph;
        if (adapt_step(v, &m->ad, theta, v->stance, tau, m->nominal, &ph, JB)) { /* GacppController._adapt */
            double next[2][2];
            char ignored[CS_MESSAGE_SIZE];
            memcpy(next, m->nominal, sizeof next);
            next[ph][0] = JB[0];
            next[ph][1] = JB[1];
            if (redesign(v, d, next, ignored, sizeof ignored) == 0) memcpy(m->nominal, next, sizeof next);
            else m->ad.refused[ph] += 1.0;
        }
    }
    publish_nominal(v, m->nominal);
    return CS_OK;
}

static int is_count(double x, double most) { return x >= 0.0 && x <= most && x == floor(x); }

static const char *rls_problem(const Rls *r)
{
    if (!is_count(r->rows_reset, 1e18) || !is_count(r->nseg, 1e18) || !is_count(r->rows_seg, 1e18))
        return "an estimator's count is not a count";
    if (r->closed != 0.0 && r->closed != 1.0) return "a flag is neither 0 nor 1";
    return NULL;
}

static const char *memory_problem(const cs_instance *inst)
{
    const Memory *m = (const Memory *)cs_memory(inst);
    const Vars *v = (const Vars *)cs_vars(inst);
    const Adapt *a = &m->ad;
    const double *p = (const double *)m;
    size_t i, n = offsetof(Memory, prbs) / sizeof(double); /* every double of the memory */
    int ph;
    for (i = 0; i < n; i++)
        if (!isfinite(p[i])) return "a value of the controller's memory is not finite";
    if (!is_count(m->k, 1e18)) return "the sample counter is not a count";
    if (m->prbs < 1u || m->prbs > 2147483647u) return "the dither's shift register is out of range";
    if ((m->uses_preview & ~1) || (a->open & ~1)) return "a flag is neither 0 nor 1";
    for (ph = 0; ph < 2; ph++) {
        if (!(m->nominal[ph][0] > 0.0 && m->nominal[ph][1] > 0.0 && a->anchor[ph][0] >= 0.0 &&
              a->anchor[ph][1] >= 0.0))
            return "a nominal model is not positive";
        if (rls_problem(&a->rls[ph]) != NULL) return rls_problem(&a->rls[ph]);
        if (!is_count(a->checks[ph], 1e18) || !is_count(a->updates[ph], 1e18) || !is_count(a->refused[ph], 1e18) ||
            !is_count(a->restarts[ph], 1e18) || !is_count(a->rows[ph], 1e9))
            return "an adaptation count is not a count";
    }
    /* phase -1 (no segment fed yet) has no segment open: an open one would index the estimators at -1 */
    if (!is_count(a->ntaus, (double)v->adapt_delay + 1.0) || !is_count(a->skip, GUARD) || a->phase < -1 ||
        a->phase > 1 || (a->phase == -1 && a->open))
        return "the adaptation's segment is out of range";
    return NULL;
}

const cs_model CS_MODEL = {
    "GacppControllerC", GACPP_CONTROLLER_GUID, 2u, VARIABLES, N_VARIABLES, sizeof(Vars), sizeof(Memory),
    sizeof(Design), STEP_SIZE_VR, initial_outputs, setup, step, memory_problem,
};

/* The designed filter `which` (F_Q ... F_PD) of one phase of the design (F_MODEL: b1, b0, p of
 * stance, swing, mean; F_PD: k0, k1), normalised as the Python SwitchedFilter holds it; num and
 * den hold MAXC values each.  Returns the number of phases, or -1 (also for a NULL pointer).
 * No FMI host calls it: exported for tests/test_c_controller.py, which holds every coefficient of
 * the C design equal to the Python design's (gacpp/core/design.py). */
FMI2_Export int gacpp_controller_design(fmi2Component c, int which, int phase, double *num, int *nn, double *den,
                                        int *nd)
{
    const Design *d;
    const Tf *t = NULL;
    if (c == NULL || num == NULL || nn == NULL || den == NULL || nd == NULL) return -1;
    d = (const Design *)cs_derived((cs_instance *)c);
    if (which == F_MODEL && phase >= 0 && phase < 3) {
        num[0] = d->model[phase].b1; num[1] = d->model[phase].b0; num[2] = d->model[phase].p;
        *nn = 3; *nd = 0;
        return d->n_phases;
    }
    if (which == F_PD) {
        num[0] = d->k0; num[1] = d->k1;
        *nn = 2; *nd = 0;
        return d->n_phases;
    }
    if (phase < 0 || phase >= d->n_phases) return -1;
    switch (which) {
    case F_Q: t = &d->q; break;
    case F_FF: t = &d->ff[phase]; break;
    case F_FFP: t = &d->ffp[phase]; break;
    case F_FTHETA: t = &d->fth[phase]; break;
    case F_FU: t = &d->fu[phase]; break;
    case F_PSI: t = &d->psi[phase]; break;
    default: return -1;
    }
    memcpy(num, t->num, sizeof(double) * (size_t)t->nn);
    memcpy(den, t->den, sizeof(double) * (size_t)t->nd);
    *nn = t->nn;
    *nd = t->nd;
    return d->n_phases;
}
