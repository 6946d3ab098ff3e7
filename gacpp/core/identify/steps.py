"""One estimate per step: a log's rows cut into phase segments, each fitted by :class:`PhaseRLS`.

:func:`fit_steps` is the loop that :func:`gacpp.core.identify.identify` and
:func:`gacpp.core.identify.estimate_tau_delay` share, on rows whose torque is already aligned
(:func:`gacpp.core.identify.align_torque`). See :mod:`gacpp.core.identify` for the checks.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from gacpp.core.identify.arx import PHASE_NAMES, PhaseRLS
from gacpp.core.paper import TABLE2

__all__ = ["StepEstimate", "validate_series", "segments", "estimate_quantum", "fit_steps"]

logger = logging.getLogger(__name__)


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
    residual_std : float
        Standard deviation of the equation error at the estimate [rad/s] (the fit that
        :func:`gacpp.core.identify.estimate_tau_delay` compares between delays).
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
    residual_std: float = math.nan

    @property
    def rel_se_J(self) -> float:
        """Relative standard error of J [-] (NaN when J is not valid)."""
        return self.se_J / self.J if self.valid else math.nan

    @property
    def rel_se_B(self) -> float:
        """Relative standard error of B [-] (NaN when B is not valid)."""
        return self.se_B / self.B if self.valid else math.nan



# --------------------------------------------------------------------------------------------
# validation of series


def validate_series(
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


def segments(stance: np.ndarray) -> list[tuple[int, int, bool]]:
    """Maximal runs ``(start, stop, is_stance)`` of equal phase, stop exclusive."""
    edges = np.flatnonzero(stance[1:] != stance[:-1]) + 1
    starts = np.concatenate(([0], edges))
    stops = np.concatenate((edges, [stance.size]))
    return [(int(a), int(b), bool(stance[a])) for a, b in zip(starts, stops)]



def estimate_quantum(theta: np.ndarray) -> float:
    """Resolution of a quantised angle [rad]: the smallest change between samples when every
    change is a whole multiple of it (to 1e-6), else 0 (not quantised, or unknown)."""
    d = np.abs(np.diff(np.asarray(theta, float)))
    d = d[d > 0]
    if not d.size:
        return 0.0
    q = float(np.min(d))
    ratio = d / q
    return q if np.all(np.abs(ratio - np.round(ratio)) <= 1e-6 * np.maximum(ratio, 1.0)) else 0.0


def _nominal_gain(phase: str, Ts: float) -> float:
    """Per-sample motion per N m of a held torque change at the paper's mean J, B [rad/(N m)]:
    ``Ts (1 - p) / B``, the b1 + b0 of the ZOH model."""
    J, B = TABLE2[phase]["J"][0], TABLE2[phase]["B"][0]
    return Ts * -math.expm1(-B * Ts / J) / B


def _why(reason: str, quantum: float, motion: float, dT: float) -> str:
    """The cause of a refusal: the encoder quantum against the motion the torque's changes cause
    per sample, or (with a quantum small enough) a model that does not describe the data."""
    if quantum > motion:
        return (f"quantum against motion: the encoder quantum {quantum:.2g} rad is larger than the "
                f"per-sample motion {motion:.2g} rad that the torque's sample-to-sample change "
                f"({dT:.3g} N m RMS) causes: a finer encoder or more excitation (the controller's "
                f"dither) is needed ({reason})")
    return (f"model mismatch: the per-sample motion {motion:.2g} rad exceeds the encoder quantum "
            f"{quantum:.2g} rad, yet the ZOH model of 1/(J s^2 + B s) does not fit ({reason}); "
            "transmission compliance, actuator lag or a torque delay not aligned (tau_delay) act on "
            "the pole's time scale")


def _step_estimate(rls: PhaseRLS, index: int, t0: float, t1: float,
                   max_rel_se: float, min_excitation: float, quantum: float = 0.0,
                   dT: float = 0.0, phase: str = "stance") -> StepEstimate:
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
        if exc >= min_excitation:  # say why: the encoder, or the model
            gain = b1 + b0 if math.isfinite(J) else _nominal_gain(phase, rls.Ts)
            reason = f"{reason.split(':', 1)[0]}: {_why(reason, quantum, gain * dT, dT)}"
        J = B = math.nan
    return StepEstimate(index, float(t0), float(t1), rls.segment_rows, J, B, se_J, se_B,
                        p, b1, b0, exc, valid, reason, rls.residual_std())



def fit_steps(
    t: np.ndarray,
    th: np.ndarray,
    tq: np.ndarray,
    st: np.ndarray,
    *,
    estimators: dict[str, PhaseRLS],
    restart: bool,
    guard: int,
    min_rows: int,
    max_rel_se: float,
    min_excitation: float,
    quantum: float,
    source: str = "<arrays>",
    trace: bool = True,
):
    """Fit every step of aligned rows (row k: angle ``th[k]``, torque ``tq[k]`` held over its
    interval, phase ``st[k]``) with the phase's estimator.

    Parameters
    ----------
    t, th, tq, st : numpy.ndarray
        Time [s], angle [rad], acting torque [N m], stance flag (bool) per row.
    estimators : dict
        ``{"stance": PhaseRLS, "swing": PhaseRLS}``, used and left in their final state.
    restart : bool
        Restart each phase's covariance at every step.
    guard, min_rows, max_rel_se, min_excitation : int, int, float, float
        As :func:`gacpp.core.identify.identify`.
    quantum : float
        Encoder quantum [rad] for the refusal's cause (0: unknown).
    source : str, optional
        Name of the data in log messages.
    trace : bool, optional
        Record the estimate after each row (default True).

    Returns
    -------
    steps : dict
        ``{phase: [StepEstimate, ...]}`` in time order.
    n_segments : dict
        ``{phase: number of segments}``, including those too short to use.
    traces : dict
        ``{phase: (times, J, B)}`` lists (empty when ``trace`` is False).
    """
    n = t.size
    th_list = th.tolist()
    tq_list = tq.tolist()
    steps: dict[str, list[StepEstimate]] = {ph: [] for ph in PHASE_NAMES}
    n_segments = {ph: 0 for ph in PHASE_NAMES}
    traces: dict[str, tuple[list[float], list[float], list[float]]] = {ph: ([], [], []) for ph in PHASE_NAMES}
    for a, b, is_stance in segments(st):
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
        rls = estimators[ph]
        if restart:
            rls.reset()
        rls.start_segment()
        tt, tJ, tB = traces[ph]
        for i in range(first, last):
            if rls.update(th_list[i], tq_list[i]) and trace:
                J_i, B_i = rls.estimate
                tt.append(t[i])
                tJ.append(J_i)
                tB.append(B_i)
        if rls.update(th_list[last]) and trace:
            J_i, B_i = rls.estimate
            tt.append(t[last])
            tJ.append(J_i)
            tB.append(B_i)
        dT = float(np.sqrt(np.mean(np.diff(tq[first:last]) ** 2))) if last - first > 1 else 0.0
        steps[ph].append(_step_estimate(rls, index, t[first], t[last], max_rel_se, min_excitation,
                                        quantum, dT, ph))
    return steps, n_segments, traces
