"""Identification of J and B per phase and per step from a log's arrays (:func:`identify`).

See :mod:`gacpp.core.identify` for steps, restarts, forgetting and identifiability, and
:mod:`gacpp.core.identify.delay` for the choice of the torque delay.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gacpp.core.identify.align import align_torque, check_tau_delay
from gacpp.core.identify.arx import PHASE_NAMES, PhaseRLS, _check_finite
from gacpp.core.identify.delay import DelayEstimate, choose_delay
from gacpp.core.identify.steps import StepEstimate, estimate_quantum, fit_steps, validate_series
from gacpp.core.paper import TABLE2, G

__all__ = ["PhaseEstimate", "IdentificationResult", "identify", "estimate_tau_delay"]

logger = logging.getLogger(__name__)

#: Largest delay tried by default when the delay is estimated [samples].
MAX_TAU_DELAY_AUTO = 5

# --------------------------------------------------------------------------------------------
# results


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
        Statistics of J over the valid steps [kg m^2]; NaN when the phase is not identifiable.
    B_mean, B_max, B_min : float
        Statistics of B over the valid steps [N m s/rad]; NaN likewise.
    identifiable : bool
        True when the phase passed its checks (see :func:`identify`'s Returns).
    reason : str
        Why the phase is not identifiable ("" when it is).
    trace_time : numpy.ndarray
        Time at which each regression row became available [s] (adaptation trace).
    trace_J, trace_B : numpy.ndarray
        Estimate after each row [kg m^2], [N m s/rad]; NaN while not physical.
    se_J_mean, se_B_mean : float
        Standard errors of ``J_mean`` [kg m^2] and ``B_mean`` [N m s/rad]: the larger of the
        steps' own standard errors propagated to the mean, ``sqrt(sum se_i^2) / n``, and the
        scatter between steps, ``sd / sqrt(n)`` (n >= 2); NaN when not identifiable. The
        standard error of ``J_max`` / ``J_min`` is that of its step (:meth:`step_at`).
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
    se_J_mean: float = math.nan
    se_B_mean: float = math.nan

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

    def step_at(self, qty: str, stat: str) -> StepEstimate | None:
        """The valid step whose ``qty`` ("J" or "B") is the phase's ``stat`` ("max" or "min")."""
        good = [s for s in self.steps if s.valid]
        if not good or not self.identifiable:
            return None
        pick = max if stat == "max" else min
        return pick(good, key=lambda s: getattr(s, qty))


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
        Settings used (gravity parameters, method, restart, lam, guard, tau_delay, ...).
    source : str
        File name, or "<arrays>".
    delay : DelayEstimate or None
        The data's evidence on the torque delay, when it was estimated (``tau_delay="auto"``,
        then ``options["tau_delay_estimated"]`` is True) or checked (``check_delay``).
    """

    stance: PhaseEstimate
    swing: PhaseEstimate
    Ts: float
    n_samples: int
    options: dict[str, Any]
    source: str = "<arrays>"
    delay: DelayEstimate | None = None

    def phase(self, name: str) -> PhaseEstimate:
        """Result of phase ``name`` ("stance" or "swing")."""
        if name not in PHASE_NAMES:
            raise ValueError(f"phase must be one of {PHASE_NAMES}, got {name!r}")
        return getattr(self, name)


# --------------------------------------------------------------------------------------------
# options and data


def _options(masses: dict, **kw) -> dict:
    """The estimation options, validated (ValueError names the option and its value)."""
    for name in ("guard", "min_rows"):
        value = kw[name]
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
            raise ValueError(f"{name} must be an integer >= 0, got {value!r}")
    if not isinstance(kw["restart"], (bool, np.bool_)):
        raise ValueError(f"restart must be True or False, got {kw['restart']!r}")
    if kw["min_rows"] < 3:
        raise ValueError(f"min_rows must be >= 3 (three parameters), got {kw['min_rows']!r}")
    for name in ("max_rel_se", "ts_rtol"):
        kw[name] = _check_finite(name, kw[name], positive=True)
    kw["min_excitation"] = _check_finite("min_excitation", kw["min_excitation"], nonneg=True)
    frac = _check_finite("min_valid_fraction", kw["min_valid_fraction"], nonneg=True)
    if frac > 1.0:
        raise ValueError(f"min_valid_fraction must be in [0, 1], got {frac!r}")
    kw["min_valid_fraction"] = frac
    kw["initial"] = dict(kw["initial"] or {})
    for key in kw["initial"]:
        if key not in PHASE_NAMES:
            raise ValueError(f"initial keys must be in {PHASE_NAMES}, got {key!r}")
    kw["max_tau_delay"] = check_tau_delay(kw["max_tau_delay"], name="max_tau_delay", causal=True)
    kw["gains"] = {"stance": masses["m_stance"] * masses["g"] * masses["l_stance"],
                   "swing": -masses["m_swing"] * masses["g"] * masses["l_swing"]}
    return kw


def _masses(m_stance, l_stance, m_swing, l_swing, g) -> dict:
    return {"m_stance": _check_finite("m_stance", m_stance, nonneg=True),
            "l_stance": _check_finite("l_stance", l_stance, nonneg=True),
            "m_swing": _check_finite("m_swing", m_swing, nonneg=True),
            "l_swing": _check_finite("l_swing", l_swing, nonneg=True),
            "g": _check_finite("g", g, nonneg=True)}


def _series(time, theta, tau, stance, opts: dict, Ts, source: str):
    t, th, tq, st, Ts_data = validate_series(
        time, theta, tau, stance, where=lambda i: f"index {i}", source=source,
        min_samples=opts["min_rows"] + 3, ts_rtol=opts["ts_rtol"],
    )
    if Ts is not None:
        Ts = _check_finite("Ts", Ts, positive=True)
        if not math.isclose(Ts, Ts_data, rel_tol=opts["ts_rtol"]):
            raise ValueError(
                f"{source}: sampling period of the data {Ts_data!r} s does not match Ts={Ts!r} s"
            )
    return t, th, tq, st, Ts_data


def _fit(series, Ts: float, opts: dict, tau_delay: int, quantum, source: str, *, first_row=None,
         stop_row=None, trace=True):
    """:func:`fit_steps` on the rows aligned with ``tau_delay``; returns the fit and the quantum."""
    t, th, tq, st = align_torque(*series, tau_delay, first_row=first_row, stop_row=stop_row)
    if t.size < opts["min_rows"] + 3:
        raise ValueError(f"{source}: too few samples after tau_delay={tau_delay}: {t.size}")
    if quantum is None:
        quantum = estimate_quantum(th)
    estimators = {ph: PhaseRLS(Ts, gravity_gain=opts["gains"][ph], lam=opts["lam"], p0=opts["p0"],
                               method=opts["method"], gravity_hold=opts["gravity_hold"],
                               initial=opts["initial"].get(ph))
                  for ph in PHASE_NAMES}
    fit = fit_steps(t, th, tq, st, estimators=estimators, restart=opts["restart"], guard=opts["guard"],
                    min_rows=opts["min_rows"], max_rel_se=opts["max_rel_se"],
                    min_excitation=opts["min_excitation"], quantum=quantum, source=source, trace=trace)
    return fit, quantum, t.size


def _delay_evidence(series, Ts: float, opts: dict, quantum, source: str, given: int | None = None) -> DelayEstimate:
    """Every delay 0 .. max_tau_delay (and a ``given`` one) fitted on the same rows, and the
    choice among them."""
    candidates = sorted(set(range(0, opts["max_tau_delay"] + 1)) | ({given} if given is not None else set()))
    first, stop = max(candidates[-1], 0), series[0].size + min(candidates[0], 0)
    fits, informative = [], set()
    for d in candidates:
        (steps, _, _), _, _ = _fit(series, Ts, opts, d, quantum, source, first_row=first, stop_row=stop,
                                   trace=False)
        fits.append(steps)
        informative |= {ph for ph in PHASE_NAMES if _phase_ok(ph, steps[ph], opts)}
    return choose_delay(candidates, fits, informative)


def _phase_ok(ph: str, steps: list[StepEstimate], opts: dict) -> bool:
    """True when a phase's steps pass the phase-level checks of :func:`identify`."""
    good = [s for s in steps if s.valid]
    if not good:
        return False
    means = (float(np.mean([s.J for s in good])), float(np.mean([s.B for s in good])))
    ses = (_mean_se([s.J for s in good], [s.se_J for s in good]), _mean_se([s.B for s in good], [s.se_B for s in good]))
    return not _phase_check(ph, steps, good, means, ses, opts)


# --------------------------------------------------------------------------------------------
# batch identification


def _stats(values: list[float]) -> tuple[float, float, float]:
    if not values:
        return math.nan, math.nan, math.nan
    return float(np.mean(values)), float(np.max(values)), float(np.min(values))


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
    tau_delay: int | str = 0,
    max_tau_delay: int = MAX_TAU_DELAY_AUTO,
    check_delay: bool = False,
    min_valid_fraction: float = 0.5,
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
    tau_delay : int or "auto", optional
        Samples by which the logged torque precedes the torque acting on the knee: the torque
        held over row k's interval is ``tau[k - tau_delay]`` (default 0;
        :func:`gacpp.core.identify.align_torque`). A drive logs the command it receives, which
        acts one bus cycle later (``tau_delay=1`` for the walkon plant's 1-ms delay); the first
        ``tau_delay`` rows are dropped. A negative value takes the torque from later rows: the
        plant's ``tau_applied`` of result.csv is the torque at the end of the previous interval,
        so ``tau_delay=-1`` aligns it (without actuator lag). ``"auto"``: the delay from 0 to
        ``max_tau_delay`` that the data fit best (:func:`estimate_tau_delay`), in the result's
        ``delay``.
    max_tau_delay : int, optional
        Largest delay tried by ``tau_delay="auto"`` and ``check_delay`` [samples] (default 5).
    check_delay : bool, optional
        With a given ``tau_delay``, also compare it and the delays 0 to ``max_tau_delay`` on the
        data and put that evidence in the result's ``delay`` (the given delay is the one used).
    min_valid_fraction : float, optional
        A phase is identifiable only when at least this fraction of its steps is valid (default
        0.5): when most steps of a phase fit no physical J, B, the model does not describe that
        phase's data and the few that pass do so by chance.
    encoder_quantum : float, optional
        Resolution of the angle [rad], used to say why a step is refused; default: estimated
        from the data (the smallest change of theta when every change is a multiple of it,
        else 0).

    Returns
    -------
    IdentificationResult
        Per phase the valid steps' mean / max / min with standard errors; a phase is
        identifiable when it has valid steps, at least ``min_valid_fraction`` of its steps are
        valid and the relative standard error of its mean J and B is at most ``max_rel_se``.

    Raises
    ------
    ValueError
        On malformed data or options (the message names the problem), or with ``strict=True``
        when a phase is not identifiable.
    """
    masses = _masses(m_stance, l_stance, m_swing, l_swing, g)
    opts = _options(masses, method=method, restart=restart, lam=lam, p0=p0, guard=guard, min_rows=min_rows,
                    gravity_hold=gravity_hold, max_rel_se=max_rel_se, min_excitation=min_excitation,
                    ts_rtol=ts_rtol, initial=initial, max_tau_delay=max_tau_delay,
                    min_valid_fraction=min_valid_fraction)
    if not (isinstance(tau_delay, str) and tau_delay == "auto"):
        tau_delay = check_tau_delay(tau_delay)
    quantum = (None if encoder_quantum is None
               else _check_finite("encoder_quantum", encoder_quantum, nonneg=True))
    *series, Ts = _series(time, theta, tau, stance, opts, Ts, source)
    delay = None
    if tau_delay == "auto" or check_delay:
        delay = _delay_evidence(series, Ts, opts, quantum, source, None if tau_delay == "auto" else tau_delay)
    estimated = tau_delay == "auto"
    if estimated:
        tau_delay = delay.delay
    (steps, n_segments, traces), quantum, n = _fit(series, Ts, opts, tau_delay, quantum, source)
    phases = {ph: _phase_estimate(ph, steps[ph], n_segments[ph], traces[ph], source, strict, opts)
              for ph in PHASE_NAMES}
    options = dict(masses, method=method, restart=restart, lam=lam, p0=p0, guard=guard,
                   min_rows=min_rows, gravity_hold=gravity_hold, max_rel_se=opts["max_rel_se"],
                   min_excitation=opts["min_excitation"], ts_rtol=opts["ts_rtol"], tau_delay=tau_delay,
                   tau_delay_estimated=estimated, min_valid_fraction=opts["min_valid_fraction"],
                   encoder_quantum=quantum)
    result = IdentificationResult(phases["stance"], phases["swing"], Ts, n, options, source, delay)
    for ph in PHASE_NAMES:
        pe = phases[ph]
        if pe.identifiable:
            logger.info("%s: %s J = %.5g kg m^2, B = %.5g N m s/rad (mean of %d steps)",
                        source, ph, pe.J_mean, pe.B_mean, pe.n_steps)
    return result


def estimate_tau_delay(
    time,
    theta,
    tau,
    stance,
    *,
    max_tau_delay: int = MAX_TAU_DELAY_AUTO,
    source: str = "<arrays>",
    encoder_quantum: float | None = None,
    Ts: float | None = None,
    **options: Any,
) -> DelayEstimate:
    """The torque delay, 0 to ``max_tau_delay`` samples, that a log's per-phase fits support.

    The method is :mod:`gacpp.core.identify.delay`'s; the delay's meaning is
    :func:`gacpp.core.identify.align_torque`'s (the torque acting at row k is the command of row
    k - delay). Arguments as :func:`identify` (``options``: its estimation options, ``m_stance``,
    ``method``, ``guard``, ``max_rel_se``, ...).

    Returns
    -------
    DelayEstimate
        The delay, the residual per candidate, and how sure the choice is (``summary()``).
    """
    known = {"m_stance", "l_stance", "m_swing", "l_swing", "g", "method", "restart", "lam", "p0", "guard",
             "min_rows", "gravity_hold", "max_rel_se", "min_excitation", "ts_rtol", "initial",
             "min_valid_fraction"}
    unknown = sorted(set(options) - known)
    if unknown:
        raise ValueError(f"estimate_tau_delay got unknown option(s) {unknown}; known: {sorted(known)}")
    defaults = dict(m_stance=TABLE2["stance"]["m"], l_stance=TABLE2["stance"]["l"], m_swing=TABLE2["swing"]["m"],
                    l_swing=TABLE2["swing"]["l"], g=G, method="iv", restart=True, lam=1.0, p0=1e6, guard=2,
                    min_rows=100, gravity_hold="trapezoid", max_rel_se=0.25, min_excitation=1e-8, ts_rtol=1e-2,
                    initial=None, min_valid_fraction=0.5)
    kw = {**defaults, **options}
    masses = _masses(*(kw.pop(k) for k in ("m_stance", "l_stance", "m_swing", "l_swing", "g")))
    opts = _options(masses, max_tau_delay=max_tau_delay, **kw)
    quantum = (None if encoder_quantum is None
               else _check_finite("encoder_quantum", encoder_quantum, nonneg=True))
    *series, Ts = _series(time, theta, tau, stance, opts, Ts, source)
    return _delay_evidence(series, Ts, opts, quantum, source)


def _mean_se(values: list[float], ses: list[float]) -> float:
    """Standard error of the mean of per-step estimates (see :class:`PhaseEstimate`)."""
    n = len(values)
    if not n:
        return math.nan
    propagated = math.sqrt(sum(s * s for s in ses)) / n
    scatter = float(np.std(values, ddof=1)) / math.sqrt(n) if n >= 2 else 0.0
    return max(propagated, scatter)


def _why_not(ph: str, steps: list[StepEstimate], n_segments: int) -> str:
    """Why a phase without a valid step is not identifiable."""
    if n_segments == 0:
        return f"no {ph} segment in the data"
    if not steps:
        return f"all {n_segments} {ph} segments are shorter than min_rows"
    kinds: dict[str, int] = {}
    for s in steps:
        kind = ": ".join(s.reason.split(": ")[:2])  # the check, and the cause
        kinds[kind] = kinds.get(kind, 0) + 1
    summary = ", ".join(f"{count} x {kind}" for kind, count in kinds.items())
    return f"none of {len(steps)} {ph} steps is identifiable ({summary}); first: {steps[0].reason}"


def _phase_check(ph: str, steps: list[StepEstimate], good: list[StepEstimate], means, ses, opts: dict) -> str:
    """The phase-level checks of a phase with valid steps: enough of them, a precise mean."""
    frac = opts["min_valid_fraction"]
    if len(good) < frac * len(steps):
        bad = next(s for s in steps if not s.valid)
        return (f"too few valid steps: {len(good)} of {len(steps)} {ph} steps are identifiable, fewer than "
                f"min_valid_fraction={frac:g} of them: the model does not describe this phase's data and "
                f"the steps that pass do so by chance; first refused: {bad.reason}")
    rel = [se / m for m, se in zip(means, ses)]
    if not all(r <= opts["max_rel_se"] for r in rel):
        return (f"mean too uncertain: relative standard errors of the mean J {rel[0]:.3g}, B {rel[1]:.3g} "
                f"exceed max_rel_se={opts['max_rel_se']:.3g} (the steps scatter beyond their own errors)")
    return ""


def _phase_estimate(ph: str, steps: list[StepEstimate], n_segments: int, trace, source: str,
                    strict: bool, opts: dict) -> PhaseEstimate:
    good = [s for s in steps if s.valid]
    Js = _stats([s.J for s in good])
    Bs = _stats([s.B for s in good])
    ses = (_mean_se([s.J for s in good], [s.se_J for s in good]),
           _mean_se([s.B for s in good], [s.se_B for s in good]))
    reason = _phase_check(ph, steps, good, (Js[0], Bs[0]), ses, opts) if good else _why_not(ph, steps, n_segments)
    if reason:
        Js = Bs = (math.nan,) * 3
        ses = (math.nan, math.nan)
        if strict:
            raise ValueError(f"{source}: {ph} phase not identifiable: {reason}")
        logger.info("%s: %s phase not identifiable: %s", source, ph, reason)
    tt, tJ, tB = trace
    return PhaseEstimate(
        ph, steps, n_segments, *Js, *Bs, not reason, reason,
        np.array(tt, dtype=float), np.array(tJ, dtype=float), np.array(tB, dtype=float), *ses,
    )
