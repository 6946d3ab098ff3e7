"""What the planned gait asks of the nominal knee: :func:`required_torque` (``plants/README.md``,
"Gait pattern", feasibility)."""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from .config import KneePlantConfig
from .gait import GaitPattern

__all__ = ["required_torque"]


def required_torque(pattern: GaitPattern, times: Sequence[float] | np.ndarray,
                    config: KneePlantConfig | None = None) -> np.ndarray:
    """Torque the nominal rigid plant needs to follow a pattern exactly.

    ``tau = J theta'' + B theta' -/+ m g l sin(theta)`` (minus in stance, plus in swing) with the
    phase's J and B of ``config`` (default: Table 2 means), from the pattern's analytic
    derivatives.

    Parameters
    ----------
    pattern : GaitPattern
        Planned gait.
    times : array_like of float
        Instants (s).
    config : KneePlantConfig or None
        Plant parameters; None gives the defaults.

    Returns
    -------
    numpy.ndarray
        Required joint torque (N m) at each instant.
    """
    cfg = KneePlantConfig() if config is None else config
    out = np.empty(len(times))
    for i, t in enumerate(times):
        th, om, al = pattern.derivatives(float(t))
        _, st = pattern.reference(float(t))
        if st:
            out[i] = cfg.J_stance * al + cfg.B_stance * om - cfg.m_stance * cfg.g * \
                cfg.l_stance * math.sin(th)
        else:
            out[i] = cfg.J_swing * al + cfg.B_swing * om + cfg.m_swing * cfg.g * \
                cfg.l_swing * math.sin(th)
    return out
