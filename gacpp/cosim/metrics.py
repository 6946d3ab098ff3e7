"""Figures of merit of a walking run (the keys of ``summary.json``).

* ``rms_error_deg``: RMS of ``theta_ref - theta`` [deg] (``theta`` as measured by the plant's
  sensor model) over the evaluation window, which starts after the first gait cycle.
* ``max_abs_tau_nm``: largest torque command [N m] in the window.
* ``saturation_fraction``: fraction of the window's samples with the command at the limit.
* ``chatter_index``: RMS [N m] of the torque command above 100 Hz (zero-phase 4th-order
  Butterworth high-pass; at 0.8 of the Nyquist frequency when that is lower).  Torque energy at
  those frequencies does no tracking work: it is what the paper calls chattering.
* ``stable``: the run stayed finite, the tracking error stayed below 20 deg, and in no gait phase
  (one stance or one swing) of the window did the torque oscillate: the command never reached
  both limits (+tau_max and -tau_max) within one phase, and the high-frequency torque RMS of
  every phase stays below 10 % of ``tau_max`` (``max_phase_chatter`` is the largest).  A loop held
  bounded only by the torque limit (the conventional DOB of Fig. 9, banging between the limits)
  does not count as stable; a PD loop that saturates on one side because gravity needs more
  torque than its error gives does.
"""

from __future__ import annotations

import math
from typing import Mapping

import numpy as np
from scipy import signal

__all__ = ["summarize", "chatter_index", "first_cycle_end", "bang_bang", "STABLE_MAX_ERROR_DEG", "STABLE_MAX_CHATTER",
           "CHATTER_HZ"]

STABLE_MAX_ERROR_DEG = 20.0
STABLE_MAX_CHATTER = 0.1  # fraction of tau_max
CHATTER_HZ = 100.0


def chatter_index(tau: np.ndarray, Ts: float, cutoff_hz: float = CHATTER_HZ) -> float:
    """RMS of ``tau`` above ``cutoff_hz`` [same unit as ``tau``]."""
    tau = np.asarray(tau, dtype=float)
    fc = min(cutoff_hz, 0.8 * 0.5 / Ts)
    if len(tau) < 64:
        return float("nan")
    sos = signal.butter(4, fc, btype="highpass", fs=1.0 / Ts, output="sos")
    return float(np.sqrt(np.mean(signal.sosfiltfilt(sos, tau) ** 2)))


def first_cycle_end(time: np.ndarray, stance: np.ndarray) -> float:
    """End of the first gait cycle: the second change of phase (0 when there is none)."""
    st = np.asarray(stance, dtype=float) > 0.5
    edges = np.flatnonzero(st[1:] != st[:-1]) + 1
    return float(np.asarray(time)[edges[1]]) if len(edges) >= 2 else 0.0


def _window(data: Mapping[str, np.ndarray], Ts: float, t_start: float | None) -> tuple[np.ndarray, np.ndarray]:
    """``(time, mask)`` of the evaluation window (see :func:`summarize`)."""
    t = np.asarray(data["time"], dtype=float)
    if t_start is None:
        t_start = first_cycle_end(t, data["stance"]) if "stance" in data else 0.0
    if not len(t):
        raise ValueError("no samples to summarise")
    window = t >= t_start - 1e-9 * Ts
    if not np.any(window):  # a run shorter than the first gait cycle: evaluate all of it
        window = np.ones_like(t, dtype=bool)
    return t, window


def _phases(data: Mapping[str, np.ndarray], t: np.ndarray, window: np.ndarray, tau: np.ndarray) -> list[np.ndarray]:
    """The window's torque ``tau`` split into its gait phases (one stance or one swing each)."""
    stance = np.asarray(data.get("stance", np.zeros_like(t)), float)[window] > 0.5
    edges = np.flatnonzero(np.diff(stance.astype(int))) + 1
    return np.split(tau, edges)


def _reaches_both_limits(phases: list[np.ndarray], tau_max: float) -> bool:
    limit = tau_max * (1 - 1e-12)
    return any(seg.max() >= limit and seg.min() <= -limit for seg in phases if len(seg))


def bang_bang(data: Mapping[str, np.ndarray], Ts: float, tau_max: float, t_start: float | None = None) -> bool:
    """The saturation test of ``stable``: within one gait phase of the evaluation window, the
    torque command reached both limits (+tau_max and -tau_max).  True for a non-finite torque
    (as in :func:`summarize`); the arguments are those of :func:`summarize`."""
    t, window = _window(data, Ts, t_start)
    tau = np.asarray(data["tau"], float)[window]
    if not np.all(np.isfinite(tau)):
        return True
    return _reaches_both_limits(_phases(data, t, window, tau), tau_max)


def summarize(
    data: Mapping[str, np.ndarray], Ts: float, tau_max: float, t_start: float | None = None
) -> dict:
    """Compute the figures of merit from recorded columns ``time``, ``theta_ref``, ``theta``, ``tau``.

    Parameters
    ----------
    data : mapping of str to array
        Recorded signals (SI units).
    Ts : float
        Sampling period [s].
    tau_max : float
        Torque limit [N m] used to count saturated samples.
    t_start : float, optional
        Start of the evaluation window [s]; default: the end of the first gait cycle, found
        from the ``stance`` signal (the whole run when it has no complete cycle).
    """
    t, window = _window(data, Ts, t_start)
    err = np.degrees(np.asarray(data["theta_ref"], float)[window] - np.asarray(data["theta"], float)[window])
    tau = np.asarray(data["tau"], float)[window]
    finite = bool(np.all(np.isfinite(err)) and np.all(np.isfinite(tau)))
    sat = float(np.mean(np.abs(tau) >= tau_max * (1 - 1e-12))) if finite else 1.0
    rms = float(np.sqrt(np.mean(err**2))) if finite else math.inf
    max_err = float(np.max(np.abs(err))) if finite else math.inf
    phase_chatter = math.inf
    bang = True
    if finite:
        segments = _phases(data, t, window, tau)
        phase_chatter = max((chatter_index(seg, Ts) for seg in segments if len(seg) >= 64), default=0.0)
        bang = _reaches_both_limits(segments, tau_max)
    return {
        "rms_error_deg": rms,
        "max_abs_error_deg": max_err,
        "max_abs_tau_nm": float(np.max(np.abs(tau))) if finite else math.inf,
        "saturation_fraction": sat,
        "chatter_index": chatter_index(tau, Ts) if finite else math.inf,
        "max_phase_chatter": phase_chatter,
        "stable": bool(
            finite and max_err < STABLE_MAX_ERROR_DEG and not bang and phase_chatter < STABLE_MAX_CHATTER * tau_max
        ),
        "window_s": [float(t[window][0]), float(t[window][-1])],
    }
