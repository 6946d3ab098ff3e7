"""The per-phase estimator: the ZOH-exact ARX row and its recursive least-squares / IV update.

See :mod:`gacpp.core.identify` for the model, the regressor and the choices.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np

from gacpp.core.models import PhaseModel, discretize

__all__ = ["PHASE_NAMES", "PhaseRLS", "zoh_coefficients", "physical_parameters"]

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
        """Approximate standard errors ``(se_J [kg m^2], se_B [N m s/rad])`` (delta method).

        The discounted sums are taken as plain ones: with a forgetting factor ``lam < 1`` the
        errors overstate the estimate's spread by about ``sqrt(1 + lam)`` (1.46 to 1.51 times
        at 0.9995 in a Monte Carlo of this estimator, 0.93 to 0.97 at 1), i.e. conservative.
        """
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


