"""Per-phase recursive identification of the knee inertia J and damping B (paper Sec. 2.3, 4.2).

Model and regressor
-------------------
In each gait phase the knee obeys ``J theta'' + B theta' = T_comp`` with the gravity-compensated
torque of eq. 3,

    stance:  T_comp = tau + m_st g l_st sin(theta)
    swing:   T_comp = tau - m_sw g l_sw sin(theta)

(theta knee flexion [rad], tau joint torque [N m]).  The identification uses the *exact*
zero-order-hold (ZOH) discrete form of ``G(s) = 1 / (J s^2 + B s)``, because the logged torque is
held over each sample (a row's ``tau`` acts from that row's time to the next):

    G(z) = (b1 z + b0) / ((z - 1)(z - p)),      p = exp(-B Ts / J),  a = B / J,
    b1 = (Ts - (1 - p) / a) / B,                b0 = ((1 - p) / a - Ts p) / B,

which, with ``v[k] = (theta[k] - theta[k-1]) / Ts`` [rad/s], is the linear-in-parameters ARX row

    v[k+1] = p v[k] + beta1 T[k] + beta0 T[k-1],        beta_i = b_i / Ts.

(The velocity scaling only conditions the numbers: p is dimensionless, beta ~ 1/B.)  The physical
parameters follow from ``b1 + b0 = Ts (1 - p) / B`` and ``ln p = -B Ts / J``:

    B = Ts (1 - p) / (b1 + b0) = (1 - p) / (beta1 + beta0),      J = -B Ts / ln(p),

valid for 0 < p < 1 and b1 + b0 > 0 (the tests check both against scipy's ZOH discretisation).
The ARX row is exact for the linear plant with held torque: with noise-free data it returns J and
B to rounding, whatever their values, including poles near the sampling rate (the paper's stance
time constant J/B = 0.48 ms is shorter than Ts = 1 ms).  A continuous-time
state-variable-filter regression was not chosen: its discrete approximation of theta'' is biased
exactly when J/B is comparable with Ts, which is the case here.

Gravity within a sample
-----------------------
Unlike tau, the gravity torque is not held: theta moves during the sample.  Eq. 3 evaluated at the
sample instants (``gravity_hold="zoh"``) is therefore an approximation; the default
``gravity_hold="trapezoid"`` uses the mean of the gravity torque at both ends of the interval,
``T[k] = tau[k] +/- m g l (sin theta[k] + sin theta[k+1]) / 2``, which removes the first-order
error.  Measured on a solve_ivp simulation (rtol 1e-10) of the two-phase plant at Ts = 1 ms
(sampled PD loop, Kp = 600, Kd = 0.6, gravity feed-forward, +/-10 N m white torque dither, paper
masses and lengths, knee speed up to 6-7 rad/s), error of the per-step estimates, 4 steps per
phase:

    =====================  =========  ================  ================
    J, B of the plant      hold       stance J / B      swing J / B
    =====================  =========  ================  ================
    0.05, 50 / 0.008, 3    zoh        +0.13 / -0.29 %   -0.05 / +0.38 %
    0.05, 50 / 0.008, 3    trapezoid  +0.10 / <1e-4 %   -0.05 / <1e-3 %
    paper Table 2 means    zoh        +0.25 / -0.19 %   -0.10 / +0.23 %
    paper Table 2 means    trapezoid  +0.17 / <1e-4 %   -0.08 / <1e-3 %
    =====================  =========  ================  ================

The remaining J bias comes from the gravity "spring" ``m g l cos(theta)`` acting within a sample
(theta is curved, not linear, between samples); it grows with m g l and with the torque's
high-frequency content and stays far below the step-to-step spread of Table 2.

Noise: recursive instrumental variables
---------------------------------------
Measurement noise and encoder quantisation on theta enter the regressor ``v[k]``, which biases
least squares (errors in variables).  The default ``method="iv"`` therefore runs, beside the RLS,
a recursive instrumental-variable estimator whose instrument replaces ``v[k]`` by the output
``v_hat[k]`` of the noise-free auxiliary model ``v_hat[k+1] = p v_hat[k] + beta1 T[k] + beta0
T[k-1]`` driven by the torque (Young's auxiliary-model IV; the RLS estimate drives the auxiliary
model for the first ``n_boot`` rows after a reset).  It is consistent under white measurement
noise, coincides with RLS on noise-free data, and costs some variance.  ``method="ls"`` reports
plain RLS.  (In closed loop the torque carries a little of the noise through the controller,
which IV with the torque as its own instrument does not remove; with the dither it is negligible.)
Same simulation (J, B = 0.05, 50 / 0.008, 3), mean +/- standard deviation over the steps:

    ===========================  =====================  ======================
    theta disturbance            stance J,  B           swing J,  B
    ===========================  =====================  ======================
    17-bit quantum (4.8e-5 rad)  IV +0.2+/-1.2, +0.01%  IV +0.0+/-0.2, -0.05%
                                 LS  -14+/-1.3, +0.2%   LS -0.1+/-0.2, +0.1%
    white, sigma 1e-5 rad        IV +0.2+/-2.0, +0.00%  IV -0.0+/-0.1, -0.05%
                                 LS -7.8+/-2.2, +0.1%   LS -0.1+/-0.1, +0.04%
    white, sigma 1e-4 rad        IV -0.9+/-7.9, +0.02%  IV -0.3+/-0.9, +0.4%
                                 LS refused (p < 0)     LS -4.7+/-0.7, +8.6%
    ===========================  =====================  ======================

With the paper's values the stance pole is p = 0.12 (J/B = 0.48 ms < Ts), so J_st carries even
less signal: IV gives -2.4 +/- 4.9 % at 17 bits and refuses J_st (relative standard error about
0.7) at 1e-4 rad, while B stays within 0.02 %.  J is carried by the torque content near
B / (2 pi J) (100-300 Hz here): a smooth torque (no dither, noise-free encoder) still gives J
exactly on noise-free data, but on quantised data J is then refused or biased.

Steps, restart and forgetting
-----------------------------
A *step* is one contiguous run of one phase in the log.  A regression row at k uses the intervals
k-1 and k, so the first row of a segment always mixes phases and is never formed; ``guard``
further samples are dropped at each side of every switch (default 2, for a phase flag that is
not exactly synchronous with the contact).  Segments with fewer than ``min_rows`` rows are
skipped.

With ``restart=True`` (default) each phase's estimator restarts at every step from the previous
step's estimate with a fresh covariance ``p0``: the per-step estimates are then independent
least-squares fits of one step each, which is what mean / max / min over steps (Table 2) should
summarise, and a parameter change between steps is followed immediately.  The per-sample trace
shows the adaptation within and across steps for a Fig. 8-style plot.  With ``restart=False`` one
estimator per phase continues across its steps (regressor history still restarts at each
switch), as one online estimator in the controller would; the forgetting factor ``lam`` then sets
its memory, about ``1 / (1 - lam)`` rows (0.999 ~ one 1 s step at 1 kHz).  The default
``lam = 1.0`` is right for ``restart=True`` (forgetting inside a step only discards data); with
``restart=False`` and ``lam = 1`` the estimate converges to the average over all steps and the
max / min over steps then describe the convergence, not the spread of the plant.

Identifiability
---------------
A step is *not identifiable* when its estimated pole is outside (0, 1) or ``b1 + b0 <= 0`` (no
positive J, B), when the regressors are (nearly) collinear (reciprocal condition number of the
normalised information matrix below ``min_excitation``: e.g. constant torque with the knee at
rest), or when the relative standard error of J or B exceeds ``max_rel_se``.  Such steps carry
NaN estimates and a reason and are excluded from mean / max / min; a phase without any
identifiable step is reported as not identifiable (``strict=True`` raises ValueError instead).

Why a phase is refused
----------------------
A refused step says which check failed and its cause. *Quantum against motion*: the encoder's
quantum (``encoder_quantum``, or estimated from the data: the smallest change of theta when every
change is a multiple of it) is larger than the per-sample motion the torque's sample-to-sample
changes cause, ``(b1 + b0) dT_rms`` (the step's own b1 + b0 when its J and B are physical, else
that of Table 2's mean model); the data then cannot resolve the pole. *Model mismatch*: the
motion is resolved, yet the ZOH model of ``1/(J s^2 + B s)`` does not fit: compliance, a torque
lag or a torque delay that is not aligned act on the pole's time scale. A phase without a valid
step reports the causes of its steps (``"3 x no positive J, B: quantum against motion"``); the
reason is in the result and in :func:`format_table`'s note, and logged at INFO level only, so a
command that prints the table says it once.

The torque column, and its delay
--------------------------------
Row k's torque must be the one held over [t_k, t_k+1]. A drive logs the torque *command* it
receives, which acts one bus cycle later (CiA 402 cyclic synchronous torque: the command of SYNC k
acts from SYNC k+1): identify such a log with ``tau_delay=1`` (the walkon plant's delay of one
1-ms sample; in general ``delay_s / Ts``), which pairs row k's angle with the torque logged
``tau_delay`` rows earlier and drops the first rows. Without it the fit is wrong by a factor of two
to three and can still pass every check. :mod:`gacpp.core.identify.align` holds the one
definition (the torque acting at row k is the command of row k - d), for arrays
(:func:`align_torque`) and sample by sample (:class:`TorqueDelayLine`, for an online estimator).
``tau_delay="auto"`` (the default of ``gacpp identify``) takes the delay from 0 to
``max_tau_delay`` whose per-step fits leave the smallest residual and says how sure that is
(:mod:`gacpp.core.identify.delay`, :func:`estimate_tau_delay`); measured on 51 logs of the
project's loops (PD with and without dither, hybrid, GACPP; walkon and ideal plants; bus delays of
0 to 3 samples; several seeds): 18 of 18 choices reported "sure" right, 16 of 18 "likely", 7 of
15 "uncertain" (PD without dither on the compliant transmission, or no identifiable phase), and
the default run's delay found ("likely"). The project's ``result.csv`` has
both ``tau`` (the command: use it with the plant's delay) and ``tau_applied`` (the torque acting
at the end of the previous interval: ``tau_delay=-1`` aligns it, exact without actuator lag; the
estimate does not search negative delays). :func:`load_log` reads ``result.csv`` (units in
brackets in the header) and the CSV files ``fmpy simulate`` writes (quoted names,
``True``/``False``) as they are.

Standard errors, and the phase's checks
---------------------------------------
Every estimate carries a standard error: a step's from the estimator's covariance (delta method),
a phase's mean the larger of the steps' errors propagated to the mean and the steps' scatter
(``sd / sqrt(n)``), a max / min its step's. A standard error measures the variance, not a bias
(a misaligned delay gives a tight, wrong fit): that is what the delay's estimate is for. On top
of the steps' checks, a phase is reported only when at least ``min_valid_fraction`` (0.5) of its
steps are valid (when most steps of a phase fit no physical J, B, the one that passes does so by
chance: the default run with the delay taken as 0 has one swing step of five at 3.5 times the
plant's J, relative standard error 0.21) and when the relative standard error of its mean J and
B is at most ``max_rel_se``.

Which data identify the stance inertia
--------------------------------------
Measured on the project's walkon plant, 40 s of PD walking (``docs/reproduction.md``, section 6,
``docs/identification.csv``): the swing phase (J/B = 1 ms) is identified from any of these logs;
the stance phase (J/B = 0.48 ms, p = 0.12) needs all of

* an encoder finer than the per-sample motion: at 14 bits the quantum, 3.8e-4 rad, is larger than
  what a torque change moves the stance knee in a sample (Ts / B_st = 1.3e-5 rad per N m, 1.3e-4
  rad for 10 N m): refused as quantum against motion; a 22-bit encoder (1.5e-6 rad) resolves it;
* excitation: the controller's PRBS dither (``controller.dither_amplitude``, 10 N m held one
  sample) puts torque changes at every frequency; the walking torque alone changes by 0.25 N m
  per sample;
* a rigid transmission without torque lag: with the two-mass transmission of 2e4 N m/rad and the
  1-kHz torque loop the stance data are a model mismatch even at 22 bits, and the swing J comes
  out some 19 % low (the motor side's share);
* an aligned torque delay (above), and few unmeasured torques: with the wearer's crutch impacts
  and trunk lean the stance J scatters by some 16 % between steps (mean error about +5 %); without
  them both phases come within 0.2 %.

``tests/test_identify.py`` generates such logs with the in-process engine (22-bit encoder, the
dither, rigid transmission, 1-ms delay, Table 2 variation) and requires every step's J and B within
5 % of the plant's; it also checks both refusals and their causes.

References: L. Ljung, *System Identification: Theory for the User*, 2nd ed. (instrumental
variables, recursive least squares); P. C. Young, *Recursive Estimation and Time-Series Analysis*
(auxiliary-model instrumental variables).
"""

from __future__ import annotations

from gacpp.core.identify.align import MAX_TAU_DELAY, TorqueDelayLine, acting_torque, align_torque
from gacpp.core.identify.arx import PHASE_NAMES, PhaseRLS, physical_parameters, zoh_coefficients
from gacpp.core.identify.delay import DelayEstimate, choose_delay
from gacpp.core.identify.estimate import IdentificationResult, PhaseEstimate, estimate_tau_delay, identify
from gacpp.core.identify.logs import delay_line, format_table, identify_log, load_log, result_to_dict
from gacpp.core.identify.steps import StepEstimate, estimate_quantum, fit_steps

__all__ = [
    "PHASE_NAMES",
    "PhaseRLS",
    "StepEstimate",
    "PhaseEstimate",
    "IdentificationResult",
    "zoh_coefficients",
    "physical_parameters",
    "identify",
    "estimate_quantum",
    "fit_steps",
    "MAX_TAU_DELAY",
    "acting_torque",
    "align_torque",
    "TorqueDelayLine",
    "DelayEstimate",
    "choose_delay",
    "estimate_tau_delay",
    "load_log",
    "identify_log",
    "format_table",
    "delay_line",
    "result_to_dict",
]
