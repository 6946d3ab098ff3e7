"""Phase models of the knee joint and their zero-order-hold discretisation.

Each gait phase is modelled for control as ``G(s) = 1 / (J s^2 + B s)``; gravity is left to the
disturbance observer (paper, eq. 4).  The zero-order-hold equivalent at sampling period ``Ts`` is

    G(z) = Bo(z) / Ao(z),   Bo(z) = b1 z + b0,   Ao(z) = (z - 1)(z - p),   p = exp(-B Ts / J)

with

    b1 = (Ts - (1 - p) / a) / B,    b0 = ((1 - p) / a - Ts p) / B,    a = B / J.

The ZOH creates the *sampling zero* ``-b0 / b1`` on the negative real axis (paper, Fig. 3a).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from gacpp.core import paper as _paper

__all__ = [
    "TABLE2",
    "PHASES",
    "PhaseModel",
    "DiscreteModel",
    "discretize",
    "phase_models",
    "check_sampling_period",
]

#: Table 2 of the paper (``gacpp.core.paper``): ``TABLE2[phase]["J" | "B"] = (mean, max, min)``.
TABLE2 = _paper.TABLE2

#: Names of the nominal models a controller can be built on.
PHASES = ("stance", "swing", "mean")


def _positive_finite(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value) or value <= 0.0:
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return value


def check_sampling_period(Ts: float) -> float:
    """Return ``Ts`` as float, or raise ValueError naming it when it is not finite and > 0 [s]."""
    return _positive_finite("Ts", Ts)


@dataclass(frozen=True)
class PhaseModel:
    """Continuous-time nominal model ``1 / (J s^2 + B s)`` of one gait phase.

    Parameters
    ----------
    J : float
        Inertia [kg m^2], > 0.
    B : float
        Viscous damping [N m s/rad], > 0.
    """

    J: float
    B: float

    def __post_init__(self) -> None:
        _positive_finite("J", self.J)
        _positive_finite("B", self.B)


@dataclass(frozen=True)
class DiscreteModel:
    """ZOH-discretised phase model ``(b1 z + b0) / ((z - 1)(z - p))``.

    Polynomials are exposed in ascending powers of ``z^-1`` (scipy ``lfilter`` convention):
    ``G = (b1 z^-1 + b0 z^-2) / (1 - (1 + p) z^-1 + p z^-2)``.
    """

    J: float
    B: float
    Ts: float
    b1: float
    b0: float
    p: float

    @property
    def sampling_zero(self) -> float:
        """Zero of ``Bo(z)`` created by the ZOH, ``-b0 / b1`` (on the negative real axis)."""
        return -self.b0 / self.b1

    @property
    def Bo(self) -> tuple[float, float]:
        """``Bo(z) = b1 z + b0`` as coefficients of ``(1, z^-1)`` after dividing by ``z``."""
        return (self.b1, self.b0)

    @property
    def Ao(self) -> tuple[float, float, float]:
        """``Ao(z) = (z - 1)(z - p)`` as coefficients of ``(1, z^-1, z^-2)`` after dividing by ``z^2``."""
        return (1.0, -(1.0 + self.p), self.p)

    @property
    def num(self) -> tuple[float, float, float]:
        """Numerator of G in ascending powers of ``z^-1``: ``(0, b1, b0)``."""
        return (0.0, self.b1, self.b0)

    @property
    def den(self) -> tuple[float, float, float]:
        """Denominator of G in ascending powers of ``z^-1``: ``Ao``."""
        return self.Ao

    @property
    def poles(self) -> tuple[float, float]:
        return (1.0, self.p)


def discretize(model: PhaseModel, Ts: float) -> DiscreteModel:
    """ZOH-discretise a phase model.

    Parameters
    ----------
    model : PhaseModel
        Continuous nominal model.
    Ts : float
        Sampling period [s], > 0.
    """
    Ts = check_sampling_period(Ts)
    J, B = model.J, model.B
    a = B / J
    one_minus_p = -math.expm1(-a * Ts)  # accurate for small a Ts
    p = 1.0 - one_minus_p
    b1 = (Ts - one_minus_p / a) / B
    b0 = (one_minus_p / a - Ts * p) / B
    return DiscreteModel(J=J, B=B, Ts=Ts, b1=b1, b0=b0, p=p)


def phase_models(
    Ts: float,
    *,
    J_stance: float = TABLE2["stance"]["J"][0],
    B_stance: float = TABLE2["stance"]["B"][0],
    J_swing: float = TABLE2["swing"]["J"][0],
    B_swing: float = TABLE2["swing"]["B"][0],
) -> dict[str, DiscreteModel]:
    """Discrete nominal models of stance, swing and their mean (defaults: Table 2 means).

    The ``mean`` model averages J and B of the two phases; it is one of the fixed nominal models a
    conventional DOB can use (the paper does not say which one it used).
    """
    st = PhaseModel(J_stance, B_stance)
    sw = PhaseModel(J_swing, B_swing)
    mean = PhaseModel(0.5 * (st.J + sw.J), 0.5 * (st.B + sw.B))
    return {name: discretize(m, Ts) for name, m in (("stance", st), ("swing", sw), ("mean", mean))}
