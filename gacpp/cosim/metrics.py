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

import cmath
import math
import sys
from typing import Mapping

import numpy as np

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
    return float(np.sqrt(np.mean(np.square(highpass_filtfilt(tau, fc, 1.0 / Ts)))))


# The zero-phase high-pass is written here rather than taken from scipy.signal (butter(4, ...,
# output="sos") and sosfiltfilt), whose import alone costs 0.7-1 s: more than the loop of a 20 s
# walk through the FMUs. It is the same filter, designed and applied the same way
# (tests/test_simulate.py compares it with scipy.signal to 1e-12).

def butter_highpass_sos(fc: float, fs: float, order: int = 4) -> list[tuple[float, ...]]:
    """Second-order sections ``(b0, b1, b2, 1, a1, a2)`` of the digital Butterworth high-pass
    of even ``order`` with cut-off ``fc`` [Hz] at sampling rate ``fs`` [Hz]: the analogue
    prototype's poles, the pre-warped cut-off, low-pass to high-pass, the bilinear transform,
    conjugate pole pairs nearest the unit circle last, the gain in the first section."""
    if order % 2 or order < 2 or not 0 < fc < fs / 2:
        raise ValueError(f"need an even order >= 2 and 0 < fc < fs/2, got order {order}, fc {fc}, fs {fs}")
    wn = 2.0 * fc / fs  # normalised to Nyquist, then designed at fs = 2
    warped = 4.0 * math.tan(math.pi * wn / 2.0)
    proto = [-cmath.exp(1j * math.pi * m / (2 * order)) for m in range(-order + 1, order, 2)]
    analog = [warped / p for p in proto]
    digital = [(4.0 + p) / (4.0 - p) for p in analog]
    gain = 1.0
    for p in analog:
        gain *= 4.0 / (4.0 - p)
    pairs = sorted((p for p in digital if p.imag > 0), key=lambda p: abs(p))  # farthest from the circle first
    sos = []
    for i, p in enumerate(pairs):
        g = gain.real if i == 0 else 1.0
        sos.append((g, -2.0 * g, g, 1.0, -2.0 * p.real, abs(p) ** 2))
    return sos


def _sos_steady_state(sos) -> list[tuple[float, float]]:
    """Initial states of the sections for a unit step input (as ``scipy.signal.sosfilt_zi``)."""
    out, scale = [], 1.0
    for b0, b1, b2, _a0, a1, a2 in sos:
        z0 = ((b1 - a1 * b0) + (b2 - a2 * b0)) / (1.0 + a1 + a2)
        out.append((scale * z0, scale * ((b2 - a2 * b0) - a2 * z0)))
        scale *= (b0 + b1 + b2) / (1.0 + a1 + a2)
    return out


def _sos_filter(sos, x, x0: float):
    """``x`` through the sections (transposed direct form II), started in the steady state of
    the constant input ``x0`` (``scipy.signal.sosfilt`` with ``zi = sosfilt_zi(sos) * x0``):
    scipy's compiled loop when :func:`_scipy_sosfilt` offers it (the same numbers, as an array),
    else :func:`_sos_loop` (a list)."""
    fast = _scipy_sosfilt()
    if fast is not None:
        return _sos_scipy(fast, sos, x, x0)
    return _sos_loop(sos, x, x0)


_SOSFILT: list = []  # empty until scipy.signal is seen, then [sosfilt] or [None]


def _scipy_sosfilt():
    """``scipy.signal.sosfilt`` when this process has imported scipy.signal already (a sweep's
    workers do; importing it only for this would cost more than a walk) and it repeats
    :func:`_sos_loop` bit for bit on a test signal (checked once); else None."""
    if not _SOSFILT:
        signal = sys.modules.get("scipy.signal")
        if signal is None:
            return None
        sos = butter_highpass_sos(100.0, 1000.0)
        x = [math.sin(0.37 * k) * (1.0 + 0.01 * k) for k in range(256)]
        _SOSFILT.append(signal.sosfilt if _sos_scipy(signal.sosfilt, sos, x, x[0]).tolist() == _sos_loop(sos, x, x[0])
                        else None)
    return _SOSFILT[0]


def _sos_scipy(sosfilt, sos, x, x0: float) -> np.ndarray:
    zi = np.array(_sos_steady_state(sos)) * x0
    return sosfilt(np.array(sos), np.asarray(x, dtype=float), zi=zi)[0]


def _sos_loop(sos, x: list, x0: float) -> list:
    for (b0, b1, b2, _a0, a1, a2), (z0, z1) in zip(sos, _sos_steady_state(sos)):
        z0 *= x0
        z1 *= x0
        y = []
        append = y.append
        for v in x:
            out = b0 * v + z0
            z0 = b1 * v - a1 * out + z1
            z1 = b2 * v - a2 * out
            append(out)
        x = y
    return x


def highpass_filtfilt(x: np.ndarray, fc: float, fs: float, order: int = 4) -> np.ndarray:
    """``x`` through the Butterworth high-pass forwards and backwards (zero phase), with the odd
    extension of 3 (2 n_sections + 1) samples at each end and steady-state initial conditions,
    as ``scipy.signal.sosfiltfilt`` does."""
    sos = butter_highpass_sos(fc, fs, order)
    x = np.asarray(x, dtype=float)
    pad = 3 * (2 * len(sos) + 1)
    if len(x) <= pad:
        raise ValueError(f"need more than {pad} samples, got {len(x)}")
    ext = np.concatenate((2 * x[0] - x[pad:0:-1], x, 2 * x[-1] - x[-2:-(pad + 2):-1])).tolist()
    y = _sos_filter(sos, ext, ext[0])
    y = _sos_filter(sos, y[::-1], y[-1])
    return np.asarray(y[::-1][pad:-pad])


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
    why = "the angle or the torque became non-finite"
    if finite:
        segments = _phases(data, t, window, tau)
        chatter = [chatter_index(seg, Ts) if len(seg) >= 64 else 0.0 for seg in segments]
        phase_chatter = max(chatter, default=0.0)
        bang = _reaches_both_limits(segments, tau_max)
        why = _why_unstable(data, t, window, segments, chatter, tau_max, max_err)
    stable = bool(finite and max_err < STABLE_MAX_ERROR_DEG and not bang
                  and phase_chatter < STABLE_MAX_CHATTER * tau_max)
    out = {
        "rms_error_deg": rms,
        "max_abs_error_deg": max_err,
        "max_abs_tau_nm": float(np.max(np.abs(tau))) if finite else math.inf,
        "saturation_fraction": sat,
        "chatter_index": chatter_index(tau, Ts) if finite else math.inf,
        "max_phase_chatter": phase_chatter,
        "stable": stable,
        "window_s": [float(t[window][0]), float(t[window][-1])],
    }
    if not stable:
        out["unstable_reason"] = why
    return out


def _why_unstable(data, t, window, segments, chatter, tau_max: float, max_err: float) -> str:
    """Which test of ``stable`` failed first, and in which gait phase (for the one line a user reads)."""
    starts = np.concatenate([[0], np.cumsum([len(seg) for seg in segments])[:-1]]).astype(int)
    times = t[window]
    stance = np.asarray(data.get("stance", np.zeros_like(t)), float)[window] > 0.5
    limit = tau_max * (1 - 1e-12)

    def phase(i: int) -> str:
        k = starts[i]
        return f"the {'stance' if stance[k] else 'swing'} phase from {times[k]:.3f} s"

    for i, seg in enumerate(segments):
        if len(seg) and seg.max() >= limit and seg.min() <= -limit:
            return f"in {phase(i)} the torque went from +{tau_max:g} to -{tau_max:g} N m (bang-bang at the limits)"
    for i, c in enumerate(chatter):
        if c >= STABLE_MAX_CHATTER * tau_max:
            return f"in {phase(i)} the torque chattered: {c:.3g} N m RMS above {CHATTER_HZ:g} Hz"
    if max_err >= STABLE_MAX_ERROR_DEG:
        return f"the tracking error reached {max_err:.3g} deg (the limit is {STABLE_MAX_ERROR_DEG:g})"
    return "unknown"
