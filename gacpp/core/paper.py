"""The numbers of the paper (ICCAS 2021, WalkON Suit knee), in one place.

Every default that comes from the paper is read from here: the controller's nominal models and
gains, the plant's parameters, identification's gravity terms, the sweeps' Table 2 ranges. The
numbers the paper leaves open (sampling period, encoder, actuator, ...) are not here; they are
choices, documented where they are made (``gacpp.core.controller``, ``plants/README.md``).

This module imports nothing; ``gacpp.plants`` imports it (and nothing else of ``gacpp.core``).
"""

from __future__ import annotations

from types import MappingProxyType

__all__ = ["TABLE2", "G", "TAU_MAX", "KP", "KD", "Q_CUTOFF_HZ", "PHASE_DURATION", "gravity_torque"]

MEAN, MAX, MIN = 0, 1, 2
"""Column indices of the (mean, max, min) triples of :data:`TABLE2`."""

#: Table 2 (identified over 40 steps) and the human factors of Sec. 4.2, per phase:
#: ``J`` (kg m^2) and ``B`` (N m s/rad) as (mean, max, min), the paper's column order; ``m``
#: (kg) and ``l`` (m), the mass and lever arm of the gravity term (stance: the body over the
#: knee; swing: shank and foot).
TABLE2 = MappingProxyType({
    "stance": MappingProxyType({"J": (0.036548, 0.037462, 0.035649), "B": (76.587, 84.397, 65.541),
                                "m": 70.5, "l": 0.457}),
    "swing": MappingProxyType({"J": (0.0049783, 0.0069679, 0.0036194), "B": (4.9100, 5.7227, 4.4496),
                               "m": 11.0, "l": 0.237}),
})

G = 9.81
"""Gravitational acceleration [m/s^2] of the gravity terms (eqs. 1-3)."""

TAU_MAX = 115.0
"""Maximum joint torque of the WalkON Suit knee actuator [N m]."""

KP = 600.0
"""Proportional gain of the PD feedback [N m/rad], both phases."""

KD = 0.6
"""Derivative gain of the PD feedback [N m s/rad], both phases."""

Q_CUTOFF_HZ = 45.0
"""Cut-off of the DOB's Q filter [Hz] (Sec. 4.3)."""

PHASE_DURATION = 1.0
"""Duration of each gait phase in the experiments [s] (Sec. 4.3)."""


def gravity_torque(phase: str) -> float:
    """``m g l`` of a phase [N m]: the amplitude of its gravity term."""
    row = TABLE2[phase]
    return row["m"] * G * row["l"]
