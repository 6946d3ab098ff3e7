"""Which torque delay the data support: the choice among candidate delays, and how sure it is.

Method
------
For every candidate delay ``d`` (0 to ``max_tau_delay`` samples) the log's rows are aligned with
that delay (:func:`gacpp.core.identify.align_torque`, the same rows for every candidate) and every
step is fitted as the identification fits it (per-step IV, :func:`gacpp.core.identify.fit_steps`).
The delay chosen minimises the summed Gaussian negative log-likelihood of the steps' equation
errors, ``sum_steps n_s / 2 ln(sigma_s(d)^2)``: the ZOH model fits the aligned torque best. Only
the steps of *informative* phases are summed, phases that pass the identification's checks
(:func:`gacpp.core.identify.identify`: enough valid steps) at one candidate delay at least. A
phase that fits at no delay carries no timing: a 14-bit stance, whose motion is below the
encoder's quantum, has a residual of quantisation noise that the controller's feedback of the
same noisy angle makes look best explained at the smallest delays, and its instrumental-variable
fits jump between delays. When no phase is informative, every step is summed and the choice is
reported as not sure.

Negative delays are not searched: in closed loop a torque computed from the angle after the
interval "predicts" that interval's motion through the controller, and wins on every log of the
project's loops (measured). A column logged at the end of its interval (``tau_applied``) needs
its delay given (``tau_delay=-1``).

How sure: each summed step is a replicate. With ``delta_s(d) = ln sigma_s(d) - ln sigma_s(chosen)``
for every other candidate ``d``, the paired t statistic of ``delta_s(d)`` over the steps (mean over
its standard error: the steps' scatter, not the residuals' assumed whiteness, sets the scale) is
computed, and its smallest value over the other candidates is ``t_stat``. The choice is

* ``sure``: at least two steps of informative phases summed and ``t_stat >= 2`` (the chosen delay
  fits better than each other one, consistently over the steps);
* ``likely``: not sure, but more than half of the summed steps of informative phases fit best at
  the chosen delay;
* ``uncertain``: otherwise (the data hardly tell the delays apart: a smooth torque without the
  controller's dither on the compliant transmission, or no phase informative).

The summary says how many steps fit best at the chosen delay and how much larger the pooled
residual RMS is at the runner-up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["DelayEstimate", "choose_delay"]


@dataclass(frozen=True)
class DelayEstimate:
    """The torque delay chosen from the data, with the evidence for it.

    Attributes
    ----------
    delay : int
        Chosen delay [samples]: the torque acting over row k is the command of row k - delay.
    candidates : tuple of int
        Delays compared [samples].
    residual_rms : tuple of float
        Pooled RMS of the equation error over the summed steps, per candidate [rad/s].
    score : tuple of float
        ``sum n_s / 2 ln(sigma_s^2)`` per candidate, minus its minimum [-] (0 at ``delay``).
    steps_used : int
        Steps summed.
    informative : bool
        True when the summed steps are the informative ones (False: no step passed the checks at
        any candidate, every step was summed).
    phases : tuple of str
        Phases of the summed steps.
    agreeing : int
        Summed steps whose own best delay is ``delay``.
    runner_up : int or None
        The next best candidate.
    margin : float
        Relative increase of the pooled residual RMS at ``runner_up`` over ``delay`` [-].
    t_stat : float
        Smallest paired t statistic, over the other candidates, of the steps' log residual ratio
        other / chosen [-].
    confidence : str
        ``"sure"``, ``"likely"`` or ``"uncertain"`` (see the module).
    """

    delay: int
    candidates: tuple[int, ...]
    residual_rms: tuple[float, ...]
    score: tuple[float, ...]
    steps_used: int
    informative: bool
    phases: tuple[str, ...]
    agreeing: int
    runner_up: int | None
    margin: float
    t_stat: float
    confidence: str

    @property
    def sure(self) -> bool:
        """True when the confidence is ``"sure"``."""
        return self.confidence == "sure"

    def evidence(self) -> str:
        """How sure, and why: the steps that fit best at ``delay`` and the margin to the runner-up."""
        phases = "/".join(self.phases) or "no"
        what = "" if self.informative else " (no phase identifiable at any delay)"
        line = f"{self.confidence}: {self.agreeing} of {self.steps_used} {phases} steps{what} fit best at {self.delay}"
        if self.runner_up is not None:
            line += (f"; at {self.runner_up}, the next best, the residual RMS is {100 * self.margin:.2g} % larger "
                     f"(paired t over steps {self.t_stat:.2g})")
        return line

    def summary(self) -> str:
        """One line: the delay chosen among the candidates, and :meth:`evidence`."""
        return (f"torque delay {self.delay} sample(s), estimated over {self.candidates[0]}..{self.candidates[-1]}, "
                f"{self.evidence()}")

    def to_dict(self) -> dict:
        """Plain data (JSON-safe; NaN as None)."""
        return {"delay": self.delay, "candidates": list(self.candidates),
                "residual_rms": [v if math.isfinite(v) else None for v in self.residual_rms],
                "score": [v if math.isfinite(v) else None for v in self.score],
                "steps_used": self.steps_used, "informative": self.informative, "phases": list(self.phases),
                "agreeing": self.agreeing, "runner_up": self.runner_up,
                "margin": self.margin if math.isfinite(self.margin) else None,
                "t_stat": self.t_stat if math.isfinite(self.t_stat) else None, "confidence": self.confidence,
                "summary": self.summary()}


def choose_delay(candidates, fits, informative_phases=None) -> DelayEstimate:
    """The delay whose fits explain the data best (the module's method).

    Parameters
    ----------
    candidates : sequence of int
        Delays compared [samples], in order of preference on a tie.
    fits : sequence of dict
        Per candidate, ``{phase: [StepEstimate, ...]}`` of :func:`gacpp.core.identify.fit_steps`
        on rows aligned with that candidate (the same rows and segments for every candidate).
    informative_phases : collection of str, optional
        Phases identifiable at one candidate at least; empty or None: every phase, not sure.

    Returns
    -------
    DelayEstimate
    """
    candidates = tuple(int(c) for c in candidates)
    if not candidates or len(fits) != len(candidates):
        raise ValueError(f"choose_delay needs one fit per candidate, got {len(candidates)} candidates and "
                         f"{len(fits)} fits")
    informative = bool(informative_phases)
    table: dict[tuple[str, int], list] = {}
    for fit in fits:
        for ph, steps in fit.items():
            if informative and ph not in informative_phases:
                continue
            for s in steps:
                table.setdefault((ph, s.index), []).append(s)
    used = [v for v in table.values() if len(v) == len(candidates)
            and all(math.isfinite(s.residual_std) and s.residual_std > 0 for s in v)]
    nc = len(candidates)
    if not used:
        return DelayEstimate(candidates[0], candidates, (math.nan,) * nc, (math.nan,) * nc, 0, False, (), 0,
                             None, math.nan, math.nan, "uncertain")
    logs = [[math.log(s.residual_std) for s in steps] for steps in used]
    weights = [steps[0].n_rows for steps in used]
    score = [sum(w * ls[i] for w, ls in zip(weights, logs)) for i in range(nc)]   # n/2 ln(sigma^2)
    best = min(range(nc), key=lambda i: score[i])
    others = [i for i in range(nc) if i != best]
    runner = min(others, key=lambda i: score[i]) if others else None
    rows = sum(weights)
    rms = tuple(math.sqrt(sum(w * s[i].residual_std ** 2 for w, s in zip(weights, used)) / rows) for i in range(nc))
    agreeing = sum(1 for ls in logs if min(range(nc), key=lambda i: ls[i]) == best)
    margin = t_stat = math.nan
    if runner is not None:
        margin = rms[runner] / rms[best] - 1.0
        t_stat = min(_paired_t([ls[i] - ls[best] for ls in logs]) for i in others)
    phases = tuple(ph for ph in ("stance", "swing") if any(ph == key[0] for key in table))
    confidence = "uncertain"
    if informative and len(used) >= 2 and t_stat >= 2.0:
        confidence = "sure"
    elif informative and 2 * agreeing > len(used):
        confidence = "likely"
    return DelayEstimate(candidates[best], candidates, rms, tuple(v - score[best] for v in score), len(used),
                         informative, phases, agreeing, None if runner is None else candidates[runner], margin,
                         t_stat, confidence)


def _paired_t(deltas: list[float]) -> float:
    """Mean over standard error of ``deltas`` (inf when they are all equal and positive)."""
    n = len(deltas)
    if n < 2:
        return math.nan
    mean = sum(deltas) / n
    sd = math.sqrt(sum((d - mean) ** 2 for d in deltas) / (n - 1))
    if sd == 0.0:
        return math.inf if mean > 0 else 0.0
    return mean / (sd / math.sqrt(n))
