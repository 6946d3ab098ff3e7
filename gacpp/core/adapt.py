"""Adaptive GACPP: the nominal models follow the wearer (goes beyond the paper).

The paper identifies J and B offline and runs GACPP on fixed phase models. The loop's stability
depends almost only on the ratio nominal B / true B (the project's loop analysis of the walkon
plant: the swing loop is unstable from a ratio of about 1.8, stance from about 2.1; J between
0.25 and 4 times the true value barely matters, and a B ratio of 0.8 gives the swing loop its
fastest poles). A wearer lighter than Table 2 therefore makes the fixed controller bang between
the torque limits. :class:`Adaptation` estimates J and B of each phase while the controller
runs and moves the nominal models the controller uses towards them, with guards.

Per sample k (after the controller computed ``tau[k]``):

* the torque acting on the knee over ``[t_k, t_k+1]`` is ``tau[k - adapt_delay]`` (a drive
  applies a command one bus cycle later: 1 for the walkon plant; 0 for the ideal one; a Jacobi
  master adds one); the controller's torque is the saturated command, dither included;
* the phase's :class:`gacpp.core.identify.PhaseRLS` (ZOH-exact ARX row on the gravity-
  compensated torque of eq. 3, ``T = tau +/- m g l sin(theta)`` with the phase's ``m g l``:
  ``adapt_mgl_stance``, ``adapt_mgl_swing``; forgetting factor ``adapt_forgetting``) takes
  ``(theta[k], tau[k - adapt_delay])``. Its regressor history restarts at each phase switch
  (the first ``GUARD`` samples of a phase are left out); its estimate and covariance continue
  across the steps of the phase;
* every ``adapt_interval`` rows of a phase, mid-phase, the phase's estimate is checked: at least
  ``adapt_min_rows`` rows since the start, a physical estimate (0 < p < 1, b1 + b0 > 0),
  excitation (:func:`quality`: the determinant of the regressors' correlation matrix) at least
  ``adapt_min_excitation``, a relative standard error of B at most ``adapt_max_rel_se``. Then
  the nominal B becomes ``adapt_b_margin`` times the estimate (below 1: the side where the loop
  has its margin), held within ``[adapt_min_factor, adapt_max_factor]`` times the phase's
  initial B, moved by at most ``x adapt_rate_up`` or ``/ adapt_rate_down`` per update and at
  most the parameter table's maximum of ``B_<phase>`` (a host may feed it back). With
  ``adapt_J``, J follows its estimate the same way (its own standard error within the bound,
  the same bounds and rate limits), but only at a check where B moves by less than a factor
  ``B_SETTLED`` (1.05): B first, since B decides stability, and J is biased low by a compliant
  transmission (the motor side's share);
* an update is applied from the next sample on: the controller redesigns the phase's filters
  (plain floats) and keeps their memory (serial switching's rule: past outputs are treated as
  the new model's), so the change is bumpless.

The standard errors are those of :meth:`PhaseRLS.covariance`, the forgetting factor's discounted
sums taken as if they were plain ones. With ``adapt_forgetting`` lambda < 1 that overstates the
spread of the estimate by about ``sqrt(1 + lambda)`` (a Monte Carlo of the estimator: 1.46 to
1.51 times the true spread at lambda = 0.9995, 0.93 to 0.97 at lambda = 1), so the test is
conservative: ``adapt_max_rel_se = 0.25`` acts like a bound of about 0.18 on the true relative
error. The computation is kept as it is (the measurements of docs/adaptation.md are made with
it); read the bound accordingly.

Everything per sample is a fixed number of float operations; a check costs a few hundred, a
redesign of one phase a few thousand: the C controller (fmu_src/native/GacppControllerC)
repeats them operation for operation.
"""

from __future__ import annotations

import math
from typing import Any

from gacpp.core.identify.arx import PhaseRLS
from gacpp.core.parameters import BY_NAME

__all__ = ["Adaptation", "quality", "GUARD", "B_SETTLED", "PHASE_INDEX"]

#: Samples left out after each phase switch (a phase flag not exactly synchronous with contact).
GUARD = 2

#: J moves only at a check where B moves by less than this factor (B first: B decides stability).
B_SETTLED = 1.05

#: The estimators' phases, in the order of the controller's phase index.
PHASE_INDEX = ("stance", "swing")


def quality(rls: PhaseRLS) -> tuple[float, float, float, float, float]:
    """``(excitation, J, B, se_J, se_B)`` of an estimator, in plain floats (the C port's order).

    ``excitation`` is the determinant of the correlation matrix of the regressors (velocity and
    the two torques): 1 for uncorrelated regressors, 0 for collinear ones (a constant torque),
    and 0 when a product of two of their sums of squares is not positive (it underflows for
    regressors of about 1e-160).
    ``J``, ``B`` [kg m^2, N m s/rad] are NaN and the standard errors [same units] NaN while the
    estimate is not physical or has fewer than 4 rows (the delta method on the covariance of
    :meth:`PhaseRLS.covariance`, written out); the standard errors are infinite when the residual
    or the variance overflows (no NaN or overflow reads as "no uncertainty").
    """
    S = rls._Sxx
    d0, d1, d2 = S[0], S[3], S[5]
    p01, p02, p12 = d0 * d1, d0 * d2, d1 * d2
    # a product of two positive sums can underflow to 0 (regressors of 1e-160): no excitation
    if d0 > 0.0 and d1 > 0.0 and d2 > 0.0 and p01 > 0.0 and p02 > 0.0 and p12 > 0.0:
        c01 = S[1] / math.sqrt(p01)
        c02 = S[2] / math.sqrt(p02)
        c12 = S[4] / math.sqrt(p12)
        exc = 1.0 + 2.0 * c01 * c02 * c12 - c01 * c01 - c02 * c02 - c12 * c12
        exc = exc if exc > 0.0 else 0.0
    else:
        exc = 0.0
    th = rls._th_iv if rls.method == "iv" else rls._th_ls
    p, c1, c0 = th[0], th[1], th[2]
    s = c1 + c0
    nan = math.nan
    if not (0.0 < p < 1.0) or not (s > 0.0):
        return exc, nan, nan, nan, nan
    B = (1.0 - p) / s
    lnp = math.log(p)
    Ts = rls.Ts
    J = -B * Ts / lnp
    dof = rls._neff - 3.0
    if dof <= 0.0:
        return exc, J, B, nan, nan
    Sy = rls._Sxy
    sym = ((S[0], S[1], S[2]), (S[1], S[3], S[4]), (S[2], S[4], S[5]))
    rss = rls._Syy - 2.0 * (th[0] * Sy[0] + th[1] * Sy[1] + th[2] * Sy[2])
    for i in range(3):
        acc = 0.0
        for j in range(3):
            acc += sym[i][j] * th[j]
        rss += th[i] * acc
    if not math.isfinite(rss):  # the residual's sum overflowed: nothing bounds the estimate's spread
        return exc, J, B, math.inf, math.inf
    var = (rss if rss > 0.0 else 0.0) / dof
    cov = _covariance(rls, var)
    dB = (-1.0 / s, -B / s, -B / s)
    dJ = (-Ts * dB[0] / lnp + Ts * B / (p * lnp * lnp), -Ts * dB[1] / lnp, -Ts * dB[2] / lnp)
    return exc, J, B, math.sqrt(_quadratic(cov, dJ)), math.sqrt(_quadratic(cov, dB))


def _covariance(rls: PhaseRLS, var: float) -> list[list[float]]:
    """``var * P`` (least squares) or ``var * Q Szz Q^T`` (instrumental variables)."""
    if rls.method == "ls":
        P = rls._P_ls
        sym = ((P[0], P[1], P[2]), (P[1], P[3], P[4]), (P[2], P[4], P[5]))
        return [[var * sym[i][j] for j in range(3)] for i in range(3)]
    Q = rls._P_iv
    Z = rls._Szz
    zz = ((Z[0], Z[1], Z[2]), (Z[1], Z[3], Z[4]), (Z[2], Z[4], Z[5]))
    qz = []
    for i in range(3):
        row = []
        for j in range(3):
            acc = 0.0
            for k in range(3):
                acc += Q[3 * i + k] * zz[k][j]
            row.append(acc)
        qz.append(row)
    out = []
    for i in range(3):
        row = []
        for j in range(3):
            acc = 0.0
            for k in range(3):
                acc += qz[i][k] * Q[3 * j + k]
            row.append(var * acc)
        out.append(row)
    return out


def _quadratic(C: list[list[float]], g: tuple[float, float, float]) -> float:
    """``g^T C g``, at least 0; infinite when it is not finite (an overflowed product: no bound on
    the spread, so that the standard-error guard refuses the estimate)."""
    acc = 0.0
    for i in range(3):
        row = 0.0
        for j in range(3):
            row += C[i][j] * g[j]
        acc += g[i] * row
    if not math.isfinite(acc):
        return math.inf
    return acc if acc > 0.0 else 0.0


def _finite(rls: PhaseRLS) -> bool:
    """Every number of the estimator's state is finite (the sum is, unless one is not or the sum
    overflows)."""
    total = rls._Syy + rls._neff + rls._th1 + rls._th2 + rls._tau1 + rls._g1 + rls._T2 + rls._vhat
    for values in (rls._th_ls, rls._th_iv, rls._P_ls, rls._P_iv, rls._Sxx, rls._Sxy, rls._Szz):
        for v in values:
            total += v
    return math.isfinite(total)


def _limited(target: float, current: float, anchor: float, cfg, most: float) -> float:
    """``target`` within the bounds around ``anchor`` and the rate limits around ``current``, and
    at most ``most`` (the parameter table's maximum of that J or B, so that a host can feed the
    model in use back as the parameter)."""
    lo, hi = cfg.adapt_min_factor * anchor, cfg.adapt_max_factor * anchor
    value = lo if target < lo else hi if target > hi else target
    up, down = current * cfg.adapt_rate_up, current / cfg.adapt_rate_down
    value = up if value > up else down if value < down else value
    return most if value > most else value


class Adaptation:
    """Per-phase estimation of J and B and the guarded updates of the nominal models.

    Parameters
    ----------
    cfg : ControllerConfig
        The controller's configuration (its ``adapt_*`` parameters and ``Ts``).
    nominal : dict
        ``{"stance": (J, B), "swing": (J, B)}`` in use at the start [kg m^2, N m s/rad]: the
        estimators' initial guesses and the anchors of the bounds.

    Attributes
    ----------
    anchor : dict
        The values the bounds ``adapt_min_factor`` .. ``adapt_max_factor`` refer to (the initial
        models, or the last ones :meth:`set_anchor` was given).
    checks, updates, refused, restarts : dict
        Per phase: checks made, checks that called for an update, updates the design refused, and
        restarts of the estimator whose sums overflowed (absurd inputs, e.g. an angle of 1e300).
    """

    def __init__(self, cfg, nominal: dict[str, tuple[float, float]]) -> None:
        self.cfg = cfg
        self._initial = {ph: (float(nominal[ph][0]), float(nominal[ph][1])) for ph in PHASE_INDEX}
        self.reset()

    def reset(self) -> None:
        """The state of a fresh instance."""
        self.rls = {ph: self._fresh(ph, self._initial[ph]) for ph in PHASE_INDEX}
        self.anchor = dict(self._initial)
        self.checks = {ph: 0 for ph in PHASE_INDEX}
        self.updates = {ph: 0 for ph in PHASE_INDEX}
        self.refused = {ph: 0 for ph in PHASE_INDEX}
        self.restarts = {ph: 0 for ph in PHASE_INDEX}
        self._taus: list[float] = []     # the last adapt_delay + 1 torque commands, oldest first
        self._phase = -1                 # phase of the segment being fed (-1: none)
        self._skip = 0                   # samples still left out before it starts
        self._open = False               # its estimator's segment is started
        self._rows = [0, 0]              # rows since the last check, per phase

    def _fresh(self, phase: str, guess: tuple[float, float]) -> PhaseRLS:
        """A new estimator of ``phase`` starting from ``guess`` = (J, B), its segment started."""
        cfg = self.cfg
        gain = float(cfg.adapt_mgl_stance) if phase == "stance" else -float(cfg.adapt_mgl_swing)
        return PhaseRLS(cfg.Ts, gravity_gain=gain, lam=cfg.adapt_forgetting, initial=guess)

    def set_anchor(self, phase: str, J: float, B: float) -> None:
        """New anchors of ``phase``'s bounds (the nominal model a host set)."""
        self.anchor[phase] = (float(J), float(B))

    def step(self, theta: float, stance: bool, tau: float, nominal: dict[str, tuple[float, float]]):
        """Feed sample k (``theta[k]`` [rad], phase, ``tau[k]`` [N m]) and return the update of
        the nominal models it calls for, ``(phase, J, B)``, or None (``nominal``: those in use)."""
        taus = self._taus
        taus.append(tau)
        if len(taus) > self.cfg.adapt_delay + 1:
            del taus[0]
        ph = 0 if stance else 1
        if ph != self._phase:
            if self._open:
                last = PHASE_INDEX[self._phase]
                self.rls[last].update(theta)  # closes the segment's last interval
                if not _finite(self.rls[last]):
                    self.restarts[last] += 1
                    self.rls[last] = self._fresh(last, nominal[last])
            self._phase, self._skip, self._open = ph, GUARD, False
        if not self._open:
            if self._skip > 0:
                self._skip -= 1
                return None
            if len(taus) <= self.cfg.adapt_delay:
                return None  # the torque acting now is not known yet
            self.rls[PHASE_INDEX[ph]].start_segment()
            self._open = True
        name = PHASE_INDEX[ph]
        rls = self.rls[name]
        row = rls.update(theta, taus[0])
        if not _finite(rls):  # absurd inputs overflowed the sums: start again from the model in use
            self.restarts[name] += 1
            self.rls[name] = rls = self._fresh(name, nominal[name])
            rls.update(theta, taus[0])
            return None
        if not row:
            return None
        self._rows[ph] += 1
        if self._rows[ph] < self.cfg.adapt_interval:
            return None
        self._rows[ph] = 0
        return self._check(name, nominal[name])

    def _check(self, phase: str, current: tuple[float, float]):
        cfg = self.cfg
        self.checks[phase] += 1
        rls = self.rls[phase]
        if rls.n_rows < cfg.adapt_min_rows:
            return None
        exc, J, B, se_J, se_B = quality(rls)
        if not (exc >= cfg.adapt_min_excitation and math.isfinite(J) and se_B <= cfg.adapt_max_rel_se * B):
            return None
        J0, B0 = current
        aJ, aB = self.anchor[phase]
        B1 = _limited(cfg.adapt_b_margin * B, B0, aB, cfg, BY_NAME[f"B_{phase}"].max)
        J1 = J0
        settled = B0 / B_SETTLED <= B1 <= B0 * B_SETTLED
        if cfg.adapt_J and settled and se_J <= cfg.adapt_max_rel_se * J:
            J1 = _limited(J, J0, aJ, cfg, BY_NAME[f"J_{phase}"].max)
        if (J1, B1) == (J0, B0):
            return None
        self.updates[phase] += 1
        return phase, J1, B1

    # -- state as plain data -------------------------------------------------------------------
    def get_state(self) -> dict[str, Any]:
        return {"rls": {ph: self.rls[ph].get_state() for ph in PHASE_INDEX},
                "anchor": {ph: list(self.anchor[ph]) for ph in PHASE_INDEX},
                "checks": dict(self.checks), "updates": dict(self.updates), "refused": dict(self.refused),
                "restarts": dict(self.restarts),
                "taus": list(self._taus),
                "phase": self._phase, "skip": self._skip, "open": self._open, "rows": list(self._rows)}

    def set_state(self, state: dict[str, Any]) -> None:
        phase, skip, opened = int(state["phase"]), int(state["skip"]), bool(state["open"])
        # phase -1 (no segment fed yet) has no segment open (the C port checks the same)
        if phase not in (-1, 0, 1) or not 0 <= skip <= GUARD or (phase == -1 and opened):
            raise ValueError(f"the adaptation's segment is out of range (phase={phase}, skip={skip}, "
                             f"open={opened}; expected phase -1, 0 or 1, skip 0 to {GUARD}, no open segment "
                             "at phase -1)")
        for ph in PHASE_INDEX:
            self.rls[ph].set_state(state["rls"][ph])
        self.anchor = {ph: (float(state["anchor"][ph][0]), float(state["anchor"][ph][1])) for ph in PHASE_INDEX}
        self.checks = {ph: int(state["checks"][ph]) for ph in PHASE_INDEX}
        self.updates = {ph: int(state["updates"][ph]) for ph in PHASE_INDEX}
        self.refused = {ph: int(state["refused"][ph]) for ph in PHASE_INDEX}
        self.restarts = {ph: int(state["restarts"][ph]) for ph in PHASE_INDEX}
        taus = [float(v) for v in state["taus"]]
        if len(taus) > self.cfg.adapt_delay + 1:
            raise ValueError("the adaptation's torque history is longer than adapt_delay + 1")
        self._taus = taus
        self._phase, self._skip, self._open = phase, skip, opened
        self._rows = [int(v) for v in state["rows"]]
