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

References: L. Ljung, *System Identification: Theory for the User*, 2nd ed. (instrumental
variables, recursive least squares); P. C. Young, *Recursive Estimation and Time-Series Analysis*
(auxiliary-model instrumental variables).
"""

from __future__ import annotations

import csv
import logging
import math
import os
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from gacpp.core.models import PhaseModel, discretize
from gacpp.core.paper import G, TABLE2

__all__ = [
    "PHASE_NAMES",
    "PhaseRLS",
    "StepEstimate",
    "PhaseEstimate",
    "IdentificationResult",
    "zoh_coefficients",
    "physical_parameters",
    "identify",
    "load_log",
    "identify_log",
    "format_table",
    "result_to_dict",
]

logger = logging.getLogger(__name__)

#: Phase names, in the order used by tables and dictionaries.
PHASE_NAMES = ("stance", "swing")

_METHODS = ("iv", "ls")
_HOLDS = ("trapezoid", "zoh")
_STATE_VERSION = 1


# --------------------------------------------------------------------------------------------
# parameter conversions


def _check_finite(
    name: str, value: float, *, positive: bool = False, nonneg: bool = False
) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real number, got {value!r}") from None
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if positive and value <= 0.0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    if nonneg and value < 0.0:
        raise ValueError(f"{name} must be >= 0, got {value!r}")
    return value


def zoh_coefficients(J: float, B: float, Ts: float) -> tuple[float, float, float]:
    """ZOH discretisation ``(p, b1, b0)`` of ``1 / (J s^2 + B s)``.

    Parameters
    ----------
    J : float
        Inertia [kg m^2], > 0.
    B : float
        Viscous damping [N m s/rad], > 0.
    Ts : float
        Sampling period [s], > 0.

    Returns
    -------
    p : float
        Discrete pole ``exp(-B Ts / J)`` [-].
    b1, b0 : float
        Numerator of ``(b1 z + b0) / ((z - 1)(z - p))`` [rad/(N m)].
    """
    J = _check_finite("J", J, positive=True)
    B = _check_finite("B", B, positive=True)
    Ts = _check_finite("Ts", Ts, positive=True)
    m = discretize(PhaseModel(J, B), Ts)  # the controller's own ZOH models
    return m.p, m.b1, m.b0


def physical_parameters(p: float, b1: float, b0: float, Ts: float) -> tuple[float, float]:
    """Invert :func:`zoh_coefficients`: ``(J, B)`` from ``(p, b1, b0)``.

    Uses ``B = Ts (1 - p) / (b1 + b0)`` and ``J = -B Ts / ln(p)``.

    Parameters
    ----------
    p : float
        Discrete pole [-]; a physical (J, B > 0) pair needs 0 < p < 1.
    b1, b0 : float
        Numerator coefficients [rad/(N m)]; needs b1 + b0 > 0.
    Ts : float
        Sampling period [s].

    Returns
    -------
    J : float
        Inertia [kg m^2], NaN when (p, b1, b0) has no positive (J, B).
    B : float
        Damping [N m s/rad], NaN likewise.
    """
    s = b1 + b0
    if not (0.0 < p < 1.0) or not (s > 0.0) or not math.isfinite(s):
        return math.nan, math.nan
    B = Ts * (1.0 - p) / s
    J = -B * Ts / math.log(p)
    return J, B


def _jb_and_gradient(theta: tuple[float, float, float], Ts: float):
    """(J, B) from normalised parameters (p, beta1, beta0) and their gradients."""
    p, c1, c0 = theta
    s = c1 + c0
    if not (0.0 < p < 1.0) or not (s > 0.0):
        return math.nan, math.nan, None, None
    B = (1.0 - p) / s
    lnp = math.log(p)
    J = -B * Ts / lnp
    dB = (-1.0 / s, -B / s, -B / s)
    dJ = tuple(-Ts * dBi / lnp for dBi in dB)
    dJ = (dJ[0] + Ts * B / (p * lnp * lnp), dJ[1], dJ[2])
    return J, B, dJ, dB


# --------------------------------------------------------------------------------------------
# online estimator


class PhaseRLS:
    """Online least-squares / instrumental-variable estimator of J and B for one gait phase.

    Feed the samples of one contiguous phase segment in time order with :meth:`update`; the last
    sample of a segment (the switching instant) is fed without torque, which closes the segment.
    Call :meth:`start_segment` before each segment (the regressor history never spans a phase
    switch) and :meth:`reset` to restart the covariance.  The per-sample update uses plain Python
    floats only, and :meth:`get_state` / :meth:`set_state` exchange plain data.

    Parameters
    ----------
    Ts : float
        Sampling period [s], > 0.
    gravity_gain : float, optional
        Signed gravity coefficient c [N m] of this phase, so that ``T_comp = tau + c sin(theta)``:
        ``+m_st g l_st`` for stance, ``-m_sw g l_sw`` for swing; 0 (default) for no compensation.
    lam : float, optional
        Forgetting factor in (0, 1] (default 1.0: no forgetting; memory ~ 1 / (1 - lam) rows).
    p0 : float, optional
        Initial covariance, a multiple of the identity for the normalised parameters
        (p [-], beta1, beta0 [rad/s per N m]); default 1e6 (prior negligible).
    method : {"iv", "ls"}, optional
        Reported estimate: auxiliary-model instrumental variables (default) or plain RLS.
    gravity_hold : {"trapezoid", "zoh"}, optional
        Gravity torque over a sample: mean of both ends (default) or the value at its start.
    initial : tuple of float, optional
        Initial guess ``(J [kg m^2], B [N m s/rad])``; default a neutral ``p = 0.5, beta = 0``.
    n_boot : int, optional
        Rows after a reset during which the RLS estimate drives the auxiliary model (default 50).
    """

    def __init__(
        self,
        Ts: float,
        *,
        gravity_gain: float = 0.0,
        lam: float = 1.0,
        p0: float = 1e6,
        method: str = "iv",
        gravity_hold: str = "trapezoid",
        initial: tuple[float, float] | None = None,
        n_boot: int = 50,
    ) -> None:
        self.Ts = _check_finite("Ts", Ts, positive=True)
        self.gravity_gain = _check_finite("gravity_gain", gravity_gain)
        lam = _check_finite("lam", lam)
        if not 0.0 < lam <= 1.0:
            raise ValueError(f"lam (forgetting factor) must be in (0, 1], got {lam!r}")
        self.lam = lam
        self.p0 = _check_finite("p0", p0, positive=True)
        if method not in _METHODS:
            raise ValueError(f"method must be one of {_METHODS}, got {method!r}")
        self.method = method
        if gravity_hold not in _HOLDS:
            raise ValueError(f"gravity_hold must be one of {_HOLDS}, got {gravity_hold!r}")
        self.gravity_hold = gravity_hold
        if isinstance(n_boot, bool) or not isinstance(n_boot, int) or n_boot < 0:
            raise ValueError(f"n_boot must be an integer >= 0, got {n_boot!r}")
        self.n_boot = n_boot
        if initial is None:
            theta0 = [0.5, 0.0, 0.0]
        else:
            if len(initial) != 2:
                raise ValueError(f"initial must be (J, B), got {initial!r}")
            p, b1, b0 = zoh_coefficients(initial[0], initial[1], self.Ts)
            theta0 = [p, b1 / self.Ts, b0 / self.Ts]
        self._th_ls = list(theta0)
        self._th_iv = list(theta0)
        self.reset()
        self.start_segment()

    # -- bookkeeping ----------------------------------------------------------------------

    def reset(self) -> None:
        """Restart the covariance and statistics; keep the current estimate as initial guess."""
        p0 = self.p0
        keep = self._th_iv if self.method == "iv" else self._th_ls
        self._th_ls = list(keep)
        self._th_iv = list(keep)
        # symmetric RLS covariance (00, 01, 02, 11, 12, 22) and full IV matrix (row-major)
        self._P_ls = [p0, 0.0, 0.0, p0, 0.0, p0]
        self._P_iv = [p0, 0.0, 0.0, 0.0, p0, 0.0, 0.0, 0.0, p0]
        # discounted sums: Sxx (sym 6), Sxy (3), Syy, Szz (sym 6), effective row count
        self._Sxx = [0.0] * 6
        self._Sxy = [0.0] * 3
        self._Syy = 0.0
        self._Szz = [0.0] * 6
        self._neff = 0.0
        self._rows_since_reset = 0

    def start_segment(self) -> None:
        """Forget the regressor history (call at each phase switch); keep estimate, covariance."""
        self._nseg = 0  # samples received in this segment
        self._rows_seg = 0
        self._closed = False
        self._th1 = self._th2 = 0.0  # theta[k-1], theta[k-2]
        self._tau1 = 0.0  # tau held over the last interval
        self._g1 = 0.0  # gravity torque at theta[k-1]
        self._T2 = 0.0  # compensated torque of interval k-2
        self._vhat = 0.0  # auxiliary-model output for the next row

    @property
    def n_rows(self) -> int:
        """Regression rows processed since the last :meth:`reset`."""
        return self._rows_since_reset

    @property
    def segment_rows(self) -> int:
        """Regression rows processed in the current segment."""
        return self._rows_seg

    @property
    def parameters(self) -> tuple[float, float, float]:
        """Current ``(p [-], b1 [rad/(N m)], b0 [rad/(N m)])`` of ``(b1 z + b0)/((z-1)(z-p))``."""
        th = self._th_iv if self.method == "iv" else self._th_ls
        return th[0], th[1] * self.Ts, th[2] * self.Ts

    @property
    def estimate(self) -> tuple[float, float]:
        """Current ``(J [kg m^2], B [N m s/rad])``; NaN while they are not physical."""
        th = self._th_iv if self.method == "iv" else self._th_ls
        p, c1, c0 = th
        s = c1 + c0
        if not (0.0 < p < 1.0) or not (s > 0.0):
            return math.nan, math.nan
        B = (1.0 - p) / s
        return -B * self.Ts / math.log(p), B

    # -- per-sample update ----------------------------------------------------------------

    def update(self, theta: float, tau: float | None = None) -> bool:
        """Add one sample of the current segment.

        Parameters
        ----------
        theta : float
            Knee angle measured at this sample [rad].
        tau : float or None
            Joint torque held from this sample to the next [N m], in this phase.  ``None`` for
            the last sample of the segment (the switching instant or the end of the log): it
            closes the previous interval and the segment.

        Returns
        -------
        bool
            True when a regression row was completed and the estimate updated.
        """
        if self._closed:
            raise RuntimeError(
                "segment is closed (a sample without tau was fed); call start_segment() first"
            )
        theta = float(theta)
        if not math.isfinite(theta):
            raise ValueError(f"theta must be finite, got {theta!r}")
        if tau is not None:
            tau = float(tau)
            if not math.isfinite(tau):
                raise ValueError(f"tau must be finite, got {tau!r}")
        g = self.gravity_gain * math.sin(theta)
        n = self._nseg
        row = False
        if n >= 1:
            if self.gravity_hold == "trapezoid":
                T1 = self._tau1 + 0.5 * (self._g1 + g)
            else:
                T1 = self._tau1 + self._g1
            if n >= 2:
                inv = 1.0 / self.Ts
                self._row((self._th1 - self._th2) * inv, T1, self._T2, (theta - self._th1) * inv)
                row = True
            self._T2 = T1
        self._th2 = self._th1
        self._th1 = theta
        self._g1 = g
        self._nseg = n + 1
        if tau is None:
            self._closed = True
        else:
            self._tau1 = tau
        return row

    def _row(self, x0: float, x1: float, x2: float, y: float) -> None:
        lam = self.lam
        # --- recursive least squares, symmetric covariance
        P = self._P_ls
        a0 = P[0] * x0 + P[1] * x1 + P[2] * x2
        a1 = P[1] * x0 + P[3] * x1 + P[4] * x2
        a2 = P[2] * x0 + P[4] * x1 + P[5] * x2
        den = lam + x0 * a0 + x1 * a1 + x2 * a2
        th = self._th_ls
        e = y - (th[0] * x0 + th[1] * x1 + th[2] * x2)
        k = e / den
        th[0] += a0 * k
        th[1] += a1 * k
        th[2] += a2 * k
        # forgetting only while the covariance stays below its initial size (no wind-up when
        # the excitation vanishes for a long time)
        il = 1.0 / lam if P[0] + P[3] + P[5] < 3.0 * self.p0 else 1.0
        r = 1.0 / den
        P[0] = (P[0] - a0 * a0 * r) * il
        P[1] = (P[1] - a0 * a1 * r) * il
        P[2] = (P[2] - a0 * a2 * r) * il
        P[3] = (P[3] - a1 * a1 * r) * il
        P[4] = (P[4] - a1 * a2 * r) * il
        P[5] = (P[5] - a2 * a2 * r) * il
        # --- auxiliary-model instrumental variables
        if self._rows_seg == 0:
            self._vhat = x0
        z0 = self._vhat
        if self.method == "iv":
            Q = self._P_iv
            q0 = Q[0] * z0 + Q[1] * x1 + Q[2] * x2  # Q z
            q1 = Q[3] * z0 + Q[4] * x1 + Q[5] * x2
            q2 = Q[6] * z0 + Q[7] * x1 + Q[8] * x2
            w0 = x0 * Q[0] + x1 * Q[3] + x2 * Q[6]  # x^T Q
            w1 = x0 * Q[1] + x1 * Q[4] + x2 * Q[7]
            w2 = x0 * Q[2] + x1 * Q[5] + x2 * Q[8]
            den = lam + x0 * q0 + x1 * q1 + x2 * q2
            tv = self._th_iv
            e = y - (tv[0] * x0 + tv[1] * x1 + tv[2] * x2)
            k = e / den
            tv[0] += q0 * k
            tv[1] += q1 * k
            tv[2] += q2 * k
            r = 1.0 / den
            il = 1.0 / lam if abs(Q[0]) + abs(Q[4]) + abs(Q[8]) < 3.0 * self.p0 else 1.0
            Q[0] = (Q[0] - q0 * w0 * r) * il
            Q[1] = (Q[1] - q0 * w1 * r) * il
            Q[2] = (Q[2] - q0 * w2 * r) * il
            Q[3] = (Q[3] - q1 * w0 * r) * il
            Q[4] = (Q[4] - q1 * w1 * r) * il
            Q[5] = (Q[5] - q1 * w2 * r) * il
            Q[6] = (Q[6] - q2 * w0 * r) * il
            Q[7] = (Q[7] - q2 * w1 * r) * il
            Q[8] = (Q[8] - q2 * w2 * r) * il
            aux = tv if self._rows_since_reset >= self.n_boot else th
            pa = aux[0]
            if not -0.999 < pa < 0.999:  # keep the auxiliary model stable
                aux = th
                pa = min(max(th[0], 0.0), 0.999)
            self._vhat = pa * z0 + aux[1] * x1 + aux[2] * x2
        # --- discounted sums for residual, excitation and standard errors
        S = self._Sxx
        S[0] = lam * S[0] + x0 * x0
        S[1] = lam * S[1] + x0 * x1
        S[2] = lam * S[2] + x0 * x2
        S[3] = lam * S[3] + x1 * x1
        S[4] = lam * S[4] + x1 * x2
        S[5] = lam * S[5] + x2 * x2
        Sy = self._Sxy
        Sy[0] = lam * Sy[0] + x0 * y
        Sy[1] = lam * Sy[1] + x1 * y
        Sy[2] = lam * Sy[2] + x2 * y
        self._Syy = lam * self._Syy + y * y
        Z = self._Szz
        Z[0] = lam * Z[0] + z0 * z0
        Z[1] = lam * Z[1] + z0 * x1
        Z[2] = lam * Z[2] + z0 * x2
        Z[3] = lam * Z[3] + x1 * x1
        Z[4] = lam * Z[4] + x1 * x2
        Z[5] = lam * Z[5] + x2 * x2
        self._neff = lam * self._neff + 1.0
        self._rows_since_reset += 1
        self._rows_seg += 1

    # -- diagnostics (numpy allowed: not per sample) ----------------------------------------

    @staticmethod
    def _sym(s: list[float]) -> np.ndarray:
        return np.array([[s[0], s[1], s[2]], [s[1], s[3], s[4]], [s[2], s[4], s[5]]])

    def excitation(self) -> float:
        """Reciprocal condition number of the normalised regressor information matrix [-].

        0 for no or collinear excitation (e.g. constant torque), up to 1 for orthogonal
        regressors of equal weight.
        """
        S = self._sym(self._Sxx)
        d = np.diag(S)
        if not np.all(d > 0.0):
            return 0.0
        C = S / np.sqrt(np.outer(d, d))
        ev = np.linalg.eigvalsh(C)
        return float(max(ev[0], 0.0) / ev[-1])

    def residual_std(self) -> float:
        """Standard deviation of the equation error at the current estimate [rad/s]."""
        dof = self._neff - 3.0
        if dof <= 0.0:
            return math.nan
        th = np.array(self._th_iv if self.method == "iv" else self._th_ls)
        S = self._sym(self._Sxx)
        rss = self._Syy - 2.0 * th @ np.array(self._Sxy) + th @ S @ th
        return math.sqrt(max(rss, 0.0) / dof)

    def covariance(self) -> np.ndarray:
        """Approximate covariance of the normalised parameters (p, beta1, beta0), 3x3."""
        sigma = self.residual_std()
        if not math.isfinite(sigma):
            return np.full((3, 3), np.nan)
        if self.method == "ls":
            return sigma**2 * self._sym(self._P_ls)
        Q = np.array(self._P_iv).reshape(3, 3)
        return sigma**2 * Q @ self._sym(self._Szz) @ Q.T

    def standard_errors(self) -> tuple[float, float]:
        """Approximate standard errors ``(se_J [kg m^2], se_B [N m s/rad])`` (delta method)."""
        th = tuple(self._th_iv if self.method == "iv" else self._th_ls)
        J, B, dJ, dB = _jb_and_gradient(th, self.Ts)
        if dJ is None:
            return math.nan, math.nan
        C = self.covariance()
        gJ = np.array(dJ)
        gB = np.array(dB)
        return float(math.sqrt(max(gJ @ C @ gJ, 0.0))), float(math.sqrt(max(gB @ C @ gB, 0.0)))

    # -- state ------------------------------------------------------------------------------

    _CONFIG = ("Ts", "gravity_gain", "lam", "p0", "method", "gravity_hold", "n_boot")
    _LISTS = ("_th_ls", "_th_iv", "_P_ls", "_P_iv", "_Sxx", "_Sxy", "_Szz")
    _SCALARS = ("_Syy", "_neff", "_rows_since_reset", "_nseg", "_rows_seg", "_closed",
                "_th1", "_th2", "_tau1", "_g1", "_T2", "_vhat")

    def get_state(self) -> dict[str, Any]:
        """Complete estimator state as plain data (floats, ints, bools, str, lists); JSON-safe."""
        state: dict[str, Any] = {"version": _STATE_VERSION}
        for name in self._CONFIG:
            state[name] = getattr(self, name)
        for name in self._LISTS:
            state[name.lstrip("_")] = list(getattr(self, name))
        for name in self._SCALARS:
            state[name.lstrip("_")] = getattr(self, name)
        return state

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state from :meth:`get_state`; the configuration must match this instance.

        Raises
        ------
        ValueError
            When the state is of another version, misses entries or was taken from an estimator
            with another configuration (the message names the entry and both values).
        """
        if not isinstance(state, dict) or state.get("version") != _STATE_VERSION:
            got = state.get("version") if isinstance(state, dict) else type(state).__name__
            raise ValueError(f"state version must be {_STATE_VERSION}, got {got!r}")
        for name in self._CONFIG:
            if name not in state:
                raise ValueError(f"state misses entry {name!r}")
            if state[name] != getattr(self, name):
                raise ValueError(
                    f"state {name}={state[name]!r} is incompatible with this estimator's "
                    f"{name}={getattr(self, name)!r}"
                )
        sizes = {"_th_ls": 3, "_th_iv": 3, "_P_ls": 6, "_P_iv": 9, "_Sxx": 6, "_Sxy": 3, "_Szz": 6}
        new: dict[str, Any] = {}
        for name in self._LISTS:
            key = name.lstrip("_")
            if key not in state:
                raise ValueError(f"state misses entry {key!r}")
            values = [float(v) for v in state[key]]
            if len(values) != sizes[name]:
                raise ValueError(
                    f"state entry {key!r} must have {sizes[name]} values, got {len(values)}"
                )
            new[name] = values
        for name in self._SCALARS:
            key = name.lstrip("_")
            if key not in state:
                raise ValueError(f"state misses entry {key!r}")
            new[name] = state[key]
        for name in ("_rows_since_reset", "_nseg", "_rows_seg"):
            new[name] = int(new[name])
        new["_closed"] = bool(new["_closed"])
        for name in ("_Syy", "_neff", "_th1", "_th2", "_tau1", "_g1", "_T2", "_vhat"):
            new[name] = float(new[name])
        for name, value in new.items():
            setattr(self, name, value)


# --------------------------------------------------------------------------------------------
# results


@dataclass
class StepEstimate:
    """Estimate of one step (one contiguous phase segment) [SI units].

    Attributes
    ----------
    index : int
        Number of the segment among this phase's segments in the log (0-based).
    t_start, t_end : float
        Times of the first and last sample fed to the estimator [s].
    n_rows : int
        Regression rows used.
    J, B : float
        Estimate at the end of the step [kg m^2], [N m s/rad]; NaN when not valid.
    se_J, se_B : float
        Approximate standard errors [kg m^2], [N m s/rad].
    p, b1, b0 : float
        Identified ZOH model ``(b1 z + b0)/((z-1)(z-p))`` [-], [rad/(N m)], [rad/(N m)].
    excitation : float
        Reciprocal condition number of the normalised information matrix [-].
    valid : bool
        True when the step passed the identifiability checks.
    reason : str
        Why the step is not valid ("" when valid).
    """

    index: int
    t_start: float
    t_end: float
    n_rows: int
    J: float
    B: float
    se_J: float
    se_B: float
    p: float
    b1: float
    b0: float
    excitation: float
    valid: bool
    reason: str = ""


@dataclass
class PhaseEstimate:
    """Identification result of one phase over all its steps.

    Attributes
    ----------
    phase : str
        "stance" or "swing".
    steps : list of StepEstimate
        Every step long enough to be used, valid or not, in time order.
    n_segments : int
        Segments of this phase in the log, including those too short to use.
    J_mean, J_max, J_min : float
        Statistics of J over the valid steps [kg m^2]; NaN when there is none.
    B_mean, B_max, B_min : float
        Statistics of B over the valid steps [N m s/rad]; NaN when there is none.
    identifiable : bool
        True when at least one step is valid.
    reason : str
        Why the phase is not identifiable ("" when it is).
    trace_time : numpy.ndarray
        Time at which each regression row became available [s] (adaptation trace).
    trace_J, trace_B : numpy.ndarray
        Estimate after each row [kg m^2], [N m s/rad]; NaN while not physical.
    """

    phase: str
    steps: list[StepEstimate]
    n_segments: int
    J_mean: float
    J_max: float
    J_min: float
    B_mean: float
    B_max: float
    B_min: float
    identifiable: bool
    reason: str
    trace_time: np.ndarray = field(repr=False)
    trace_J: np.ndarray = field(repr=False)
    trace_B: np.ndarray = field(repr=False)

    @property
    def n_steps(self) -> int:
        """Number of valid steps (those summarised by mean / max / min)."""
        return sum(1 for s in self.steps if s.valid)

    @property
    def step_J(self) -> np.ndarray:
        """Per-step J of the valid steps [kg m^2]."""
        return np.array([s.J for s in self.steps if s.valid], dtype=float)

    @property
    def step_B(self) -> np.ndarray:
        """Per-step B of the valid steps [N m s/rad]."""
        return np.array([s.B for s in self.steps if s.valid], dtype=float)

    @property
    def step_time(self) -> np.ndarray:
        """End time of each valid step [s]."""
        return np.array([s.t_end for s in self.steps if s.valid], dtype=float)


@dataclass
class IdentificationResult:
    """Result of :func:`identify`: one :class:`PhaseEstimate` per phase.

    Attributes
    ----------
    stance, swing : PhaseEstimate
        Per-phase results.
    Ts : float
        Sampling period of the data [s].
    n_samples : int
        Samples in the data.
    options : dict
        Settings used (gravity parameters, method, restart, lam, guard, ...).
    source : str
        File name, or "<arrays>".
    """

    stance: PhaseEstimate
    swing: PhaseEstimate
    Ts: float
    n_samples: int
    options: dict[str, Any]
    source: str = "<arrays>"

    def phase(self, name: str) -> PhaseEstimate:
        """Result of phase ``name`` ("stance" or "swing")."""
        if name not in PHASE_NAMES:
            raise ValueError(f"phase must be one of {PHASE_NAMES}, got {name!r}")
        return getattr(self, name)


# --------------------------------------------------------------------------------------------
# validation of series


def _validate_series(
    time,
    theta,
    tau,
    stance,
    *,
    where: Callable[[int], str],
    source: str,
    min_samples: int,
    ts_rtol: float,
    names: dict[str, str] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    label = dict(names or {})
    for role in ("time", "theta", "tau", "stance"):
        label.setdefault(role, role)
    arrays = {}
    for name, values in (("time", time), ("theta", theta), ("tau", tau), ("stance", stance)):
        a = np.asarray(values)
        if a.ndim != 1:
            raise ValueError(f"{source}: {name} must be one-dimensional, got shape {a.shape}")
        try:
            arrays[name] = a.astype(float)
        except (TypeError, ValueError):
            raise ValueError(f"{source}: {name} must be numeric, got dtype {a.dtype}") from None
    n = arrays["time"].size
    for name, a in arrays.items():
        if a.size != n:
            raise ValueError(f"{source}: {name} has {a.size} samples, time has {n}")
    if n < min_samples:
        raise ValueError(f"{source}: too few samples: got {n}, need at least {min_samples}")
    for name, a in arrays.items():
        bad = np.flatnonzero(~np.isfinite(a))
        if bad.size:
            i = int(bad[0])
            raise ValueError(
                f"{source}: column {label[name]!r} is not finite ({float(a[i])!r}) at {where(i)}"
                + (f" and {bad.size - 1} more" if bad.size > 1 else "")
            )
    st = arrays["stance"]
    bad = np.flatnonzero((st != 0.0) & (st != 1.0))
    if bad.size:
        i = int(bad[0])
        raise ValueError(
            f"{source}: column {label['stance']!r} must be 0 or 1, got {float(st[i])!r} "
            f"at {where(i)}"
        )
    t = arrays["time"]
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0.0)
    if bad.size:
        i = int(bad[0]) + 1
        raise ValueError(
            f"{source}: time must be strictly increasing, got {float(t[i])!r} after "
            f"{float(t[i - 1])!r} at {where(i)}"
        )
    Ts = float((t[-1] - t[0]) / (n - 1))
    dev = np.abs(dt - Ts)
    i = int(np.argmax(dev))
    if float(dev[i]) > ts_rtol * Ts:
        raise ValueError(
            f"{source}: non-uniform sampling: step {float(dt[i])!r} s at {where(i + 1)} differs "
            f"from the mean step {Ts!r} s by more than ts_rtol={ts_rtol!r} (relative)"
        )
    return t, arrays["theta"], arrays["tau"], st.astype(bool), Ts


def _segments(stance: np.ndarray) -> list[tuple[int, int, bool]]:
    """Maximal runs ``(start, stop, is_stance)`` of equal phase, stop exclusive."""
    edges = np.flatnonzero(stance[1:] != stance[:-1]) + 1
    starts = np.concatenate(([0], edges))
    stops = np.concatenate((edges, [stance.size]))
    return [(int(a), int(b), bool(stance[a])) for a, b in zip(starts, stops)]


def _stats(values: list[float]) -> tuple[float, float, float]:
    if not values:
        return math.nan, math.nan, math.nan
    return float(np.mean(values)), float(np.max(values)), float(np.min(values))


# --------------------------------------------------------------------------------------------
# batch identification


def identify(
    time,
    theta,
    tau,
    stance,
    *,
    m_stance: float = TABLE2["stance"]["m"],
    l_stance: float = TABLE2["stance"]["l"],
    m_swing: float = TABLE2["swing"]["m"],
    l_swing: float = TABLE2["swing"]["l"],
    g: float = G,
    method: str = "iv",
    restart: bool = True,
    lam: float = 1.0,
    p0: float = 1e6,
    guard: int = 2,
    min_rows: int = 100,
    gravity_hold: str = "trapezoid",
    max_rel_se: float = 0.25,
    min_excitation: float = 1e-8,
    ts_rtol: float = 1e-2,
    Ts: float | None = None,
    initial: dict[str, tuple[float, float]] | None = None,
    strict: bool = False,
    source: str = "<arrays>",
) -> IdentificationResult:
    """Identify J and B of both gait phases from a sampled log.

    Parameters
    ----------
    time : array_like
        Sample times [s], strictly increasing and uniform within ``ts_rtol``.
    theta : array_like
        Knee flexion [rad] at the sample times.
    tau : array_like
        Joint torque [N m] held from each sample to the next.
    stance : array_like
        Phase of the interval starting at each sample: 1 (True) stance, 0 (False) swing.
    m_stance, l_stance : float, optional
        Mass [kg] and centre-of-mass distance [m] loading the knee in stance (paper: 70.5, 0.457).
    m_swing, l_swing : float, optional
        Mass [kg] and distance [m] of the shank in swing (paper: 11.0, 0.237).
    g : float, optional
        Gravitational acceleration [m/s^2] (9.81).
    method : {"iv", "ls"}, optional
        Auxiliary-model instrumental variables (default, consistent under measurement noise)
        or plain recursive least squares.
    restart : bool, optional
        Restart each phase's estimator at every step (default; independent per-step
        estimates) or continue it across steps.
    lam : float, optional
        Forgetting factor in (0, 1] (default 1.0).
    p0 : float, optional
        Initial covariance of the normalised parameters (default 1e6).
    guard : int, optional
        Samples dropped at each side of every phase switch (default 2).
    min_rows : int, optional
        Segments with fewer regression rows are skipped (default 100).
    gravity_hold : {"trapezoid", "zoh"}, optional
        Gravity torque over a sample: mean of both ends (default) or start value (eq. 3 as is).
    max_rel_se : float, optional
        A step whose J or B has a larger relative standard error is not valid (default 0.25).
    min_excitation : float, optional
        A step whose excitation measure (:meth:`PhaseRLS.excitation`) is below this is not
        valid (default 1e-8).
    ts_rtol : float, optional
        Tolerated relative deviation of any sampling step from the mean step (default 0.01).
    Ts : float, optional
        Expected sampling period [s]; when given, the data must match it within ``ts_rtol``.
    initial : dict, optional
        Initial guesses ``{"stance": (J, B), "swing": (J, B)}`` [kg m^2, N m s/rad].
    strict : bool, optional
        Raise ValueError when a phase is not identifiable (default: report it, log a warning).
    source : str, optional
        Name of the data used in messages.

    Returns
    -------
    IdentificationResult

    Raises
    ------
    ValueError
        On malformed data or options (the message names the problem), or with ``strict=True``
        when a phase is not identifiable.
    """
    masses = {
        "m_stance": _check_finite("m_stance", m_stance, nonneg=True),
        "l_stance": _check_finite("l_stance", l_stance, nonneg=True),
        "m_swing": _check_finite("m_swing", m_swing, nonneg=True),
        "l_swing": _check_finite("l_swing", l_swing, nonneg=True),
        "g": _check_finite("g", g, nonneg=True),
    }
    for name, value in (("guard", guard), ("min_rows", min_rows)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
            raise ValueError(f"{name} must be an integer >= 0, got {value!r}")
    if not isinstance(restart, (bool, np.bool_)):
        raise ValueError(f"restart must be True or False, got {restart!r}")
    if min_rows < 3:
        raise ValueError(f"min_rows must be >= 3 (three parameters), got {min_rows!r}")
    max_rel_se = _check_finite("max_rel_se", max_rel_se, positive=True)
    min_excitation = _check_finite("min_excitation", min_excitation, nonneg=True)
    ts_rtol = _check_finite("ts_rtol", ts_rtol, positive=True)
    initial = dict(initial or {})
    for key in initial:
        if key not in PHASE_NAMES:
            raise ValueError(f"initial keys must be in {PHASE_NAMES}, got {key!r}")

    t, th, tq, st, Ts_data = _validate_series(
        time, theta, tau, stance, where=lambda i: f"index {i}", source=source,
        min_samples=min_rows + 3, ts_rtol=ts_rtol,
    )
    if Ts is not None:
        Ts = _check_finite("Ts", Ts, positive=True)
        if not math.isclose(Ts, Ts_data, rel_tol=ts_rtol):
            raise ValueError(
                f"{source}: sampling period of the data {Ts_data!r} s does not match Ts={Ts!r} s"
            )
    Ts = Ts_data
    n = t.size
    th_list = th.tolist()
    tq_list = tq.tolist()

    gains = {
        "stance": masses["m_stance"] * masses["g"] * masses["l_stance"],
        "swing": -masses["m_swing"] * masses["g"] * masses["l_swing"],
    }
    est = {
        ph: PhaseRLS(
            Ts, gravity_gain=gains[ph], lam=lam, p0=p0, method=method,
            gravity_hold=gravity_hold, initial=initial.get(ph),
        )
        for ph in PHASE_NAMES
    }
    steps: dict[str, list[StepEstimate]] = {ph: [] for ph in PHASE_NAMES}
    n_segments = {ph: 0 for ph in PHASE_NAMES}
    traces: dict[str, tuple[list[float], list[float], list[float]]] = {
        ph: ([], [], []) for ph in PHASE_NAMES
    }

    for a, b, is_stance in _segments(st):
        ph = "stance" if is_stance else "swing"
        index = n_segments[ph]
        n_segments[ph] += 1
        first = a + guard if a > 0 else a
        last = b - guard if b < n else n - 1  # last sample fed; closes interval last-1
        rows = last - first - 1
        if rows < min_rows:
            logger.debug("%s: %s segment %d (t = %.6g s) skipped: %d rows < min_rows=%d",
                         source, ph, index, t[a], max(rows, 0), min_rows)
            continue
        rls = est[ph]
        if restart:
            rls.reset()
        rls.start_segment()
        tt, tJ, tB = traces[ph]
        for i in range(first, last):
            if rls.update(th_list[i], tq_list[i]):
                J_i, B_i = rls.estimate
                tt.append(t[i])
                tJ.append(J_i)
                tB.append(B_i)
        if rls.update(th_list[last]):
            J_i, B_i = rls.estimate
            tt.append(t[last])
            tJ.append(J_i)
            tB.append(B_i)
        steps[ph].append(_step_estimate(rls, index, t[first], t[last], max_rel_se, min_excitation))

    phases = {}
    for ph in PHASE_NAMES:
        phases[ph] = _phase_estimate(ph, steps[ph], n_segments[ph], traces[ph], source, strict)
    options = dict(masses, method=method, restart=restart, lam=lam, p0=p0, guard=guard,
                   min_rows=min_rows, gravity_hold=gravity_hold, max_rel_se=max_rel_se,
                   min_excitation=min_excitation, ts_rtol=ts_rtol)
    result = IdentificationResult(phases["stance"], phases["swing"], Ts, n, options, source)
    for ph in PHASE_NAMES:
        pe = phases[ph]
        if pe.identifiable:
            logger.info("%s: %s J = %.5g kg m^2, B = %.5g N m s/rad (mean of %d steps)",
                        source, ph, pe.J_mean, pe.B_mean, pe.n_steps)
    return result


def _step_estimate(rls: PhaseRLS, index: int, t0: float, t1: float,
                   max_rel_se: float, min_excitation: float) -> StepEstimate:
    J, B = rls.estimate
    p, b1, b0 = rls.parameters
    exc = rls.excitation()
    se_J, se_B = rls.standard_errors()
    reason = ""
    if exc < min_excitation:
        reason = (f"insufficient excitation: excitation={exc:.3g} < "
                  f"min_excitation={min_excitation:.3g} "
                  "(torque nearly constant or regressors collinear)")
    elif not math.isfinite(J):
        reason = (f"no positive J, B: pole p={p:.6g} (needs 0 < p < 1), "
                  f"b1+b0={b1 + b0:.6g} rad/(N m) (needs > 0)")
    elif not (se_J <= max_rel_se * J and se_B <= max_rel_se * B):
        reason = (f"estimate too uncertain: relative standard errors J {se_J / J:.3g}, "
                  f"B {se_B / B:.3g} exceed max_rel_se={max_rel_se:.3g}")
    valid = not reason
    if not valid:
        J = B = math.nan
    return StepEstimate(index, float(t0), float(t1), rls.segment_rows, J, B, se_J, se_B,
                        p, b1, b0, exc, valid, reason)


def _phase_estimate(ph: str, steps: list[StepEstimate], n_segments: int, trace, source: str,
                    strict: bool) -> PhaseEstimate:
    good = [s for s in steps if s.valid]
    Js = _stats([s.J for s in good])
    Bs = _stats([s.B for s in good])
    reason = ""
    if not good:
        if n_segments == 0:
            reason = f"no {ph} segment in the data"
        elif not steps:
            reason = f"all {n_segments} {ph} segments are shorter than min_rows"
        else:
            kinds: dict[str, int] = {}
            for s in steps:
                kind = s.reason.split(":", 1)[0]
                kinds[kind] = kinds.get(kind, 0) + 1
            summary = ", ".join(f"{count} x {kind}" for kind, count in kinds.items())
            reason = (f"none of {len(steps)} {ph} steps is identifiable ({summary}); "
                      f"first: {steps[0].reason}")
        if strict:
            raise ValueError(f"{source}: {ph} phase not identifiable: {reason}")
        logger.warning("%s: %s phase not identifiable: %s", source, ph, reason)
    tt, tJ, tB = trace
    return PhaseEstimate(
        ph, steps, n_segments, *Js, *Bs, bool(good), reason,
        np.array(tt, dtype=float), np.array(tJ, dtype=float), np.array(tB, dtype=float),
    )


# --------------------------------------------------------------------------------------------
# logs


def load_log(
    path: str | os.PathLike,
    *,
    min_samples: int = 10,
    ts_rtol: float = 1e-2,
    tau_column: str = "tau",
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Read a log CSV with columns ``time, theta, tau, stance`` (extra columns ignored).

    Parameters
    ----------
    path : str or path-like
        CSV file with a header row; ``time`` [s], ``theta`` [rad], ``tau`` [N m] (held from the
        row's time to the next row's), ``stance`` (1/0 or true/false).
    min_samples : int, optional
        Fewest data rows accepted (default 10).
    ts_rtol : float, optional
        Tolerated relative deviation of a sampling step from the mean step (default 0.01).
    tau_column : str, optional
        Column read as the torque (default ``"tau"``; e.g. ``"tau_applied"`` when the log has the
        torque after an actuator model, which is what the knee feels).

    Returns
    -------
    time, theta, tau : numpy.ndarray
        Float arrays [s], [rad], [N m].
    stance : numpy.ndarray
        Bool array, True in stance.

    Raises
    ------
    ValueError
        Naming the file and the problem: empty file, missing column, unreadable or non-finite
        value (column and line), time not strictly increasing (line), too few samples,
        non-uniform sampling.
    """
    name = os.fspath(path)
    try:
        fh = open(name, newline="", encoding="utf-8-sig")
    except OSError as exc:
        raise ValueError(f"{name}: cannot open log: {exc.strerror or exc}") from None
    with fh:
        reader = csv.reader(fh)
        header = None
        for header in reader:
            if any(cell.strip() for cell in header):
                break
        else:
            header = None
        wanted = {"time": "time", "theta": "theta", "tau": str(tau_column), "stance": "stance"}
        if header is None:
            raise ValueError(
                f"{name}: file is empty (expected a header with columns "
                f"{', '.join(wanted.values())})"
            )
        names = [h.strip() for h in header]
        cols = {}
        for role, col in wanted.items():
            if col not in names:
                raise ValueError(f"{name}: missing column {col!r} (header has: {', '.join(names)})")
            cols[role] = names.index(col)
        width = len(names)
        data = {role: [] for role in wanted}
        lines: list[int] = []
        for row in reader:
            if not any(cell.strip() for cell in row):
                continue
            line = reader.line_num
            if len(row) != width:
                raise ValueError(
                    f"{name}: line {line} has {len(row)} fields, the header has {width}"
                )
            for role, j in cols.items():
                col = wanted[role]
                cell = row[j].strip()
                if role == "stance" and cell.lower() in ("true", "false"):
                    value = 1.0 if cell.lower() == "true" else 0.0
                else:
                    try:
                        value = float(cell)
                    except ValueError:
                        raise ValueError(
                            f"{name}: column {col!r} has non-numeric value {cell!r} at line {line}"
                        ) from None
                data[role].append(value)
            lines.append(line)
    if not lines:
        raise ValueError(f"{name}: file is empty (a header but no data rows)")

    def where(i: int) -> str:
        return f"line {lines[i]}"

    t, th, tq, st, _ = _validate_series(
        data["time"], data["theta"], data["tau"], data["stance"], where=where, source=name,
        min_samples=min_samples, ts_rtol=ts_rtol, names=wanted,
    )
    return t, th, tq, st


def identify_log(path: str | os.PathLike, **kw: Any) -> IdentificationResult:
    """:func:`load_log` then :func:`identify`; keyword arguments go to :func:`identify`.

    Parameters
    ----------
    path : str or path-like
        Log CSV (see :func:`load_log`).
    **kw
        Options of :func:`identify` (``m_stance``, ``method``, ``restart``, ...), and
        ``tau_column`` of :func:`load_log`.

    Returns
    -------
    IdentificationResult
    """
    name = os.fspath(path)
    load_kw = {k: kw[k] for k in ("ts_rtol",) if k in kw}
    if "tau_column" in kw:
        load_kw["tau_column"] = kw.pop("tau_column")
    t, th, tq, st = load_log(name, **load_kw)
    kw.setdefault("source", name)
    return identify(t, th, tq, st, **kw)


# --------------------------------------------------------------------------------------------
# output


def _fmt(x: float) -> str:
    return "n/a" if not math.isfinite(x) else f"{x:.5g}"


def format_table(result: IdentificationResult) -> str:
    """Table-2-style text: J and B mean / max / min per phase, with units.

    Parameters
    ----------
    result : IdentificationResult

    Returns
    -------
    str
        Multi-line table; phases that are not identifiable show "n/a" and a note.
    """
    st, sw = result.stance, result.swing
    head = ("Identified physical parameters "
            f"({result.source}, Ts = {result.Ts * 1e3:.6g} ms, "
            f"{st.n_steps} stance / {sw.n_steps} swing steps, "
            f"method {result.options.get('method')})")
    rows = [("Model parameter", "", "Units", "Stance", "Swing")]
    for qty, label, unit in (("J", "Load inertia J", "kg m^2"), ("B", "Damping B", "N m s/rad")):
        for i, stat in enumerate(("mean", "max", "min")):
            rows.append((label if i == 0 else "", stat.capitalize(), unit,
                         _fmt(getattr(st, f"{qty}_{stat}")), _fmt(getattr(sw, f"{qty}_{stat}"))))
    widths = [max(len(r[c]) for r in rows) for c in range(5)]
    out = [head]
    for k, r in enumerate(rows):
        out.append("  ".join([r[0].ljust(widths[0]), r[1].ljust(widths[1]), r[2].ljust(widths[2]),
                              r[3].rjust(widths[3]), r[4].rjust(widths[4])]).rstrip())
        if k == 0:
            out.append("-" * len(out[-1]))
    for pe in (st, sw):
        if not pe.identifiable:
            out.append(f"note: {pe.phase} not identifiable: {pe.reason}")
    return "\n".join(out)


def _clean(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def result_to_dict(result: IdentificationResult, *, include_trace: bool = False) -> dict[str, Any]:
    """JSON-ready dictionary of a result (NaN becomes None).

    Parameters
    ----------
    result : IdentificationResult
    include_trace : bool, optional
        Add the per-row adaptation traces (long; default False).

    Returns
    -------
    dict
        ``{"source", "Ts", "n_samples", "options", "units", "stance": {...}, "swing": {...}}``.
    """
    out: dict[str, Any] = {
        "source": result.source,
        "Ts": result.Ts,
        "n_samples": result.n_samples,
        "options": dict(result.options),
        "units": {
            "J": "kg m^2", "B": "N m s/rad", "time": "s", "b1": "rad/(N m)", "b0": "rad/(N m)",
        },
    }
    for ph in PHASE_NAMES:
        pe = result.phase(ph)
        d: dict[str, Any] = {
            "identifiable": pe.identifiable,
            "reason": pe.reason,
            "n_steps": pe.n_steps,
            "n_segments": pe.n_segments,
            "J": {"mean": _clean(pe.J_mean), "max": _clean(pe.J_max), "min": _clean(pe.J_min)},
            "B": {"mean": _clean(pe.B_mean), "max": _clean(pe.B_max), "min": _clean(pe.B_min)},
            "steps": [
                {
                    "index": s.index, "t_start": s.t_start, "t_end": s.t_end, "n_rows": s.n_rows,
                    "J": _clean(s.J), "B": _clean(s.B),
                    "se_J": _clean(s.se_J), "se_B": _clean(s.se_B),
                    "p": _clean(s.p), "b1": _clean(s.b1), "b0": _clean(s.b0),
                    "excitation": _clean(s.excitation), "valid": s.valid, "reason": s.reason,
                }
                for s in pe.steps
            ],
        }
        if include_trace:
            d["trace"] = {
                "time": pe.trace_time.tolist(),
                "J": [_clean(x) for x in pe.trace_J],
                "B": [_clean(x) for x in pe.trace_B],
            }
        out[ph] = d
    return out
