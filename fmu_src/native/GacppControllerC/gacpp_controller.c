/*
 * GacppControllerC: the GACPP knee controller (gacpp.core.controller.GacppController) as an
 * FMI 2.0 co-simulation FMU in C, on the project's framework (fmu_src/native/fmi2_cs.h).  The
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
 *
 * gacpp_controller_design() is exported for the tests only: it returns one designed filter.
 */

#include <math.h>
#include <stdio.h>
#include <string.h>

#include "fmi2_cs.h"
#include "gacpp_controller_vars.h"

#ifndef GACPP_CONTROLLER_GUID
#define GACPP_CONTROLLER_GUID "@GUID@"
#endif

/* The variables this file implements; the build refuses a generated table that differs.
 * cs-variables: mode Ts Kp Kd tau_max q_cutoff_hz q_order q_rel_degree q_discretization allowance alpha0
 * switching nominal feedforward ff_extrapolation J_stance B_stance J_swing B_swing ff_preview dither_amplitude
 * dither_hold dither_seed loop_delay theta_ref theta_ref_preview theta stance tau d_hat r theta_hat u_c dither */

/* The refusals of parameter combinations: gacpp.core.design.MESSAGES, word for word
 * (tests/test_c_controller.py compares them); each is logged after "ValueError: ". */
#define MSG_DITHER "dither_amplitude must be in [0, tau_max = %s] N m, got %s"
#define MSG_GAINS "Kp and Kd cannot both be 0"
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

#define MAX_DELAY 5    /* gacpp.core.parameters.MAX_LOOP_DELAY */
#define MAXC 16        /* coefficients of one filter (feedforward with extrapolation 6: 11, + the loop delay) */
#define PRBS_TAPS 0x48000000u
#define PI 3.141592653589793 /* math.pi */

enum { MODE_PD = 0, MODE_DOB, MODE_HYBRID, MODE_GACPP };
enum { FORM_NONE = -1, FORM_PAPER = 0, FORM_DC = 1 };   /* allowance codes: 0 = paper, 1 = dc */
enum { F_Q = 0, F_FF, F_FFP, F_FTHETA, F_FU, F_PSI, F_MODEL, F_PD };

typedef struct { double b1, b0, p; } Model;                   /* ZOH of 1 / (J s^2 + B s) */
typedef struct { int nn, nd; double num[MAXC], den[MAXC]; } Tf; /* ascending powers of z^-1 */

/* A switched filter's coefficients, normalised and padded (filters.SwitchedFilter) */
typedef struct { int nx, ny, copies; double b0[2], bt[2][MAXC], at[2][MAXC]; } Coef;
/* its memory: past inputs, past outputs of each copy */
typedef struct { double xh[MAXC], yh[2][MAXC]; } Hist;

typedef struct { /* derived: the design (not in the FMU state) */
    int n_phases, dob, use_ff, psi_on, dither_on;
    double k0, k1;
    Model model[3];                            /* stance, swing, mean */
    Tf q, ff[2], ffp[2], fth[2], fu[2], psi[2]; /* normalised, per phase of the design */
    Coef c_ff, c_ffp, c_fth, c_fu, c_psi;
} Design;

typedef struct { /* memory: part of the FMU state */
    Hist ff, ffp, fth, fu, psi;
    double e_prev;
    double dither;       /* the dither level held */
    double k;            /* samples done (an integer) */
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
    m.p = 1.0 - one_minus_p;
    m.b1 = (Ts - one_minus_p / a) / B;
    m.b0 = (one_minus_p / a - Ts * m.p) / B;
    return m;
}

/* design.check_model: 0, or -1 with the ValueError's text (which = 0 stance, 1 swing, 2 mean) */
static int check_model(const Model *m, int which, const Vars *v, char *why, size_t size)
{
    static const char *const NAMES[3] = {"stance", "swing", "mean"};
    char a[CS_NUM_SIZE], b[CS_NUM_SIZE], c[CS_NUM_SIZE], e[CS_NUM_SIZE], f[CS_NUM_SIZE], t[CS_NUM_SIZE];
    double J = which == 0 ? v->J_stance : which == 1 ? v->J_swing : 0.5 * (v->J_stance + v->J_swing);
    double B = which == 0 ? v->B_stance : which == 1 ? v->B_swing : 0.5 * (v->B_stance + v->B_swing);
    if (isfinite(m->b1) && isfinite(m->b0) && m->b1 > 0.0 && m->b0 >= 0.0 && m->p >= 0.0 && m->p < 1.0) return 0;
    snprintf(why, size, "ValueError: " MSG_MODEL, NAMES[which], cs_num(J, a), cs_num(B, b), cs_num(v->Ts, t),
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

/* filters.SwitchedFilter's coefficients of the phases' filters */
static void switched(const Tf *tf, int n_phases, int copies, Coef *c)
{
    int ph, i, nb = 0, na = 0;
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

/* ControllerConfig.validate and controller_design, in their order: 0, or -1 with the reason */
static int design(const Vars *v, Design *d, char *why, size_t size)
{
    static const int NOMINAL[3] = {0, 1, 2};
    char a[CS_NUM_SIZE], b[CS_NUM_SIZE];
    int phases[2], ph, form, copies;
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
    d->dob = v->mode != MODE_PD;
    d->use_ff = d->dob && v->feedforward;
    d->psi_on = v->mode == MODE_GACPP;
    d->dither_on = v->dither_amplitude > 0.0;
    if (!d->dob) return 0;
    d->model[0] = discretize(v->J_stance, v->B_stance, v->Ts);
    d->model[1] = discretize(v->J_swing, v->B_swing, v->Ts);
    d->model[2] = discretize(0.5 * (v->J_stance + v->J_swing), 0.5 * (v->B_stance + v->B_swing), v->Ts);
    if (v->mode == MODE_DOB) {
        d->n_phases = 1;
        phases[0] = NOMINAL[v->nominal];
    } else {
        d->n_phases = 2;
        phases[0] = 0;
        phases[1] = 1;
    }
    for (ph = 0; ph < d->n_phases; ph++)
        if (check_model(&d->model[phases[ph]], phases[ph], v, why, size) != 0) return -1;
    form = v->mode == MODE_GACPP ? v->allowance : FORM_NONE;
    if (q_filter(v->q_cutoff_hz, v->Ts, v->q_order, v->q_rel_degree, v->q_discretization == 1, &d->q, why, size))
        return -1;
    for (ph = 0; ph < d->n_phases; ph++) {
        const Model *m = &d->model[phases[ph]];
        feedforward(m, d->k0, d->k1, v->ff_extrapolation, v->loop_delay, 0, &d->ff[ph]);
        feedforward(m, d->k0, d->k1, v->ff_extrapolation, v->loop_delay, 1, &d->ffp[ph]);
        normalise(&d->ff[ph]);
        normalise(&d->ffp[ph]);
        if (dob(m, &d->q, form, v->alpha0, v->loop_delay, &d->fth[ph], &d->fu[ph], &d->psi[ph], why, size))
            return -1;
    }
    copies = (d->n_phases > 1 && v->switching == 1) ? d->n_phases : 1;
    switched(d->ff, d->n_phases, copies, &d->c_ff);
    switched(d->ffp, d->n_phases, copies, &d->c_ffp);
    switched(d->fth, d->n_phases, copies, &d->c_fth);
    switched(d->fu, d->n_phases, copies, &d->c_fu);
    switched(d->psi, d->n_phases, copies, &d->c_psi);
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

/* ---------------------------------------------------------------------------- the hooks */

static cs_result setup(cs_instance *inst, char *why, size_t size)
{
    Vars *v = (Vars *)cs_vars(inst);
    Design *d = (Design *)cs_derived(inst);
    Memory *m = (Memory *)cs_memory(inst);
    if (design(v, d, why, size) != 0) return CS_ERROR;
    memset(m, 0, sizeof *m); /* GacppController.reset(): filters filled with 0 */
    m->prbs = (unsigned int)v->dither_seed;
    v->tau = v->d_hat = v->r = v->theta_hat = v->u_c = v->dither = 0.0;
    return CS_OK;
}

static cs_result step(cs_instance *inst, double t, double h, char *why, size_t size)
{
    Vars *v = (Vars *)cs_vars(inst);
    const Design *d = (const Design *)cs_derived(inst);
    Memory *m = (Memory *)cs_memory(inst);
    double r, e, u_c, d_hat, u, tau, theta = v->theta;
    int phase;
    char a[CS_NUM_SIZE], b[CS_NUM_SIZE];
    (void)t;
    (void)h;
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
    return CS_OK;
}

static const char *memory_problem(const cs_instance *inst)
{
    const Memory *m = (const Memory *)cs_memory(inst);
    const double *p = (const double *)m;
    size_t i, n = (size_t)(&m->k - p) + 1; /* every double up to k */
    for (i = 0; i < n; i++)
        if (!isfinite(p[i])) return "a value of the controller's memory is not finite";
    if (m->k < 0.0 || m->k != floor(m->k)) return "the sample counter is not a count";
    if (m->prbs < 1u || m->prbs > 2147483647u) return "the dither's shift register is out of range";
    if (m->uses_preview & ~1) return "a flag is neither 0 nor 1";
    return NULL;
}

const cs_model CS_MODEL = {
    "GacppControllerC", GACPP_CONTROLLER_GUID, 1u, VARIABLES, N_VARIABLES, sizeof(Vars), sizeof(Memory),
    sizeof(Design), STEP_SIZE_VR, NULL, setup, step, memory_problem,
};

/* For tests/test_c_controller.py only: the designed filter `which` (F_Q ... F_PD) of one phase
 * of the design (F_MODEL: b1, b0, p of stance, swing, mean; F_PD: k0, k1), normalised as the
 * Python SwitchedFilter holds it; num and den hold MAXC values each.  Returns the number of
 * phases, or -1 (also for a NULL pointer). */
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
