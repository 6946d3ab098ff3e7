"""Identification of J and B per phase and per step from a log's arrays (:func:`identify`).

See :mod:`gacpp.core.identify` for steps, restarts, forgetting and identifiability.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from gacpp.core.identify.arx import PHASE_NAMES, PhaseRLS, _check_finite
from gacpp.core.paper import G, TABLE2

__all__ = ["StepEstimate", "PhaseEstimate", "IdentificationResult", "identify", "validate_series",
           "estimate_quantum"]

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
    tau_delay: int = 0,
    encoder_quantum: float | None = None,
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
        Raise ValueError when a phase is not identifiable (default: report it in the result;
        the reason is logged at INFO level, so a table that prints it shows it once).
    source : str, optional
        Name of the data used in messages.
    tau_delay : int, optional
        Samples by which the logged torque precedes the torque acting on the knee: the torque
        held over row k's interval is ``tau[k - tau_delay]`` (default 0). A drive logs the
        command it receives, which acts one bus cycle later (``tau_delay=1`` for the walkon
        plant's 1-ms delay); the first ``tau_delay`` rows are dropped. A negative value takes the
        torque from later rows: the plant's ``tau_applied`` of result.csv is the torque at the
        end of the previous interval, so ``tau_delay=-1`` aligns it (without actuator lag).
    encoder_quantum : float, optional
        Resolution of the angle [rad], used to say why a step is refused; default: estimated
        from the data (the smallest change of theta when every change is a multiple of it,
        else 0).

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

    t, th, tq, st, Ts_data = validate_series(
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
    if isinstance(tau_delay, bool) or not isinstance(tau_delay, (int, np.integer)) or not -1000 <= tau_delay <= 1000:
        raise ValueError(f"tau_delay must be an integer from -1000 to 1000 samples, got {tau_delay!r}")
    tau_delay = int(tau_delay)
    if tau_delay:
        d = abs(tau_delay)
        if t.size - d < min_rows + 3:
            raise ValueError(f"{source}: too few samples after tau_delay={tau_delay}: {t.size - d}")
        if tau_delay > 0:   # the torque over row k's interval was logged d rows earlier
            t, th, tq, st = t[d:], th[d:], tq[:-d], st[d:]
        else:               # ... or d rows later (a torque logged at the end of its interval)
            t, th, tq, st = t[:-d], th[:-d], tq[d:], st[:-d]
    quantum = (estimate_quantum(th) if encoder_quantum is None
               else _check_finite("encoder_quantum", encoder_quantum, nonneg=True))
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
        dT = float(np.sqrt(np.mean(np.diff(tq[first:last]) ** 2))) if last - first > 1 else 0.0
        steps[ph].append(_step_estimate(rls, index, t[first], t[last], max_rel_se, min_excitation,
                                        quantum, dT, ph))

    phases = {}
    for ph in PHASE_NAMES:
        phases[ph] = _phase_estimate(ph, steps[ph], n_segments[ph], traces[ph], source, strict)
    options = dict(masses, method=method, restart=restart, lam=lam, p0=p0, guard=guard,
                   min_rows=min_rows, gravity_hold=gravity_hold, max_rel_se=max_rel_se,
                   min_excitation=min_excitation, ts_rtol=ts_rtol, tau_delay=tau_delay,
                   encoder_quantum=quantum)
    result = IdentificationResult(phases["stance"], phases["swing"], Ts, n, options, source)
    for ph in PHASE_NAMES:
        pe = phases[ph]
        if pe.identifiable:
            logger.info("%s: %s J = %.5g kg m^2, B = %.5g N m s/rad (mean of %d steps)",
                        source, ph, pe.J_mean, pe.B_mean, pe.n_steps)
    return result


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
                kind = ": ".join(s.reason.split(": ")[:2])  # the check, and the cause
                kinds[kind] = kinds.get(kind, 0) + 1
            summary = ", ".join(f"{count} x {kind}" for kind, count in kinds.items())
            reason = (f"none of {len(steps)} {ph} steps is identifiable ({summary}); "
                      f"first: {steps[0].reason}")
        if strict:
            raise ValueError(f"{source}: {ph} phase not identifiable: {reason}")
        logger.info("%s: %s phase not identifiable: %s", source, ph, reason)
    tt, tJ, tB = trace
    return PhaseEstimate(
        ph, steps, n_segments, *Js, *Bs, bool(good), reason,
        np.array(tt, dtype=float), np.array(tJ, dtype=float), np.array(tB, dtype=float),
    )


