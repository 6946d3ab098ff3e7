"""The human disturbance of the knee plant in stance: upper-body slant and crutch impacts
(``plants/README.md``, "Human disturbance"). All random numbers of a stance are drawn at its
start by :func:`draw_events`; :func:`human_torque` evaluates the torque of those events."""

from __future__ import annotations

import numpy as np

from .config import KneePlantConfig

__all__ = ["draw_events", "human_torque"]


def _smoothstep7(s: float) -> float:
    """C^3 ramp 0 -> 1 on [0, 1] (first three derivatives vanish at both ends)."""
    return s * s * s * s * (35.0 + s * (-84.0 + s * (70.0 - 20.0 * s)))


def draw_events(rng: np.random.Generator, cfg: KneePlantConfig, t: float):
    """Slant ``(t_start s, ramp s, level N m)`` and impacts ``((onset s, duration s, peak N m),
    ...)`` (sorted by onset) of a stance starting at ``t`` (s), drawn from ``rng``; at most
    ``crutch_count_max`` impacts (10 at most by the configuration's bounds)."""
    level = float(rng.uniform(-cfg.slant_torque_max, cfg.slant_torque_max))
    ramp = float(rng.uniform(cfg.slant_ramp_min, cfg.slant_ramp_max))
    count = int(rng.integers(cfg.crutch_count_min, cfg.crutch_count_max + 1))
    pulses = []
    for _ in range(count):
        onset = t + float(rng.uniform(cfg.crutch_onset_min, cfg.crutch_onset_max))
        dur = float(rng.uniform(cfg.crutch_duration_min, cfg.crutch_duration_max))
        peak = float(rng.uniform(cfg.crutch_torque_min, cfg.crutch_torque_max))
        if rng.random() < 0.5:
            peak = -peak
        pulses.append((onset, dur, peak))
    return (t, ramp, level), tuple(sorted(pulses))


def human_torque(t: float, slant, pulses) -> float:
    """Disturbance torque (N m) at time ``t`` (s) of a slant (or None) and impacts."""
    d = 0.0
    if slant is not None:
        s = (t - slant[0]) / slant[1]
        if s >= 1.0:
            d = slant[2]
        elif s > 0.0:
            d = slant[2] * _smoothstep7(s)
    for onset, dur, peak in pulses:
        s = (t - onset) / dur
        if 0.0 < s < 1.0:
            p = 4.0 * s * (1.0 - s)
            p *= p
            d += peak * p * p
    return d
