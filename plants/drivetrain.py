"""The knee plant's drive train as a piecewise-linear system: state layout, the linear model of
each contact and friction mode, and the mode of a state.

State vector (``plants/README.md``, "Equations"): ``[theta, omega]`` for the rigid joint,
``[theta_m, omega_m, theta, omega]`` with the two-mass transmission, plus ``tau_a`` last with the
actuator lag. In each mode the dynamics is affine, ``x' = L x + G v + w + e n(theta, t)``:

* backlash mode ``b`` (with ``backlash``): -1 or +1 while the play is taken up in that direction
  (``theta_m - theta`` beyond -/+ half the play), where the spring ``k`` and its damper ``c`` act
  on the deflection beyond the play; 0 inside the play, where the two sides are uncoupled;
* friction mode ``f`` (with ``friction``): -1 or +1 while the friction velocity (motor side with
  compliance, joint without) is beyond -/+ ``friction_velocity``: a constant torque
  ``-f friction_torque``; 0 inside that band: viscous, ``-friction_torque omega /
  friction_velocity``.

Both forces are continuous in the state across the mode boundaries except the contact damper,
which acts from the instant of contact (the dead-zone model of backlash). The plant integrates
each (sub-)step in the mode of its start and halves a sub-step whose end is in another mode
(:meth:`plants.knee.KneePlant.step`), so a mode change falls within the finest sub-step. A
sub-step counts as leaving its mode when the cubic Hermite interpolant of the switching quantity
(the deflection from its values and rates at both ends; the friction velocity from its values and
accelerations) leaves the mode's interval anywhere in the sub-step: a contact that opens and
closes again within one step (a bounce) is caught too, not only a mode that differs at the end.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .config import ARCMIN, KneePlantConfig

__all__ = ["Layout", "layout", "linear_model", "mode_of", "leaves_mode", "contact_frequency", "NO_MODE"]

#: Mode of a plant without backlash and friction.
NO_MODE = (0, 0)


@dataclass(frozen=True)
class Layout:
    """Where each quantity sits in the state vector, and the drive-train parameters."""

    n: int                 # state dimension
    ith: int               # load angle
    iom: int               # load velocity
    ita: int               # actuator torque (-1 without actuator lag)
    compliance: bool
    actuator: bool
    backlash: bool
    friction: bool
    half_play: float       # rad
    friction_torque: float  # N m
    friction_velocity: float  # rad/s

    @property
    def modal(self) -> bool:
        """True when the dynamics switches between modes (backlash or friction on)."""
        return self.backlash or self.friction

    @property
    def ifr(self) -> int:
        """Index of the friction velocity: the motor side with compliance, else the joint."""
        return 1 if self.compliance else self.iom


def layout(cfg: KneePlantConfig) -> Layout:
    """The state layout and drive-train parameters of a (validated) configuration."""
    compliance, actuator = bool(cfg.compliance), bool(cfg.actuator)
    n = 4 if compliance else 2
    ith, iom = (2, 3) if compliance else (0, 1)
    return Layout(n + (1 if actuator else 0), ith, iom, n if actuator else -1, compliance, actuator,
                  bool(cfg.backlash), bool(cfg.friction), 0.5 * float(cfg.backlash_arcmin) * ARCMIN,
                  float(cfg.friction_torque), float(cfg.friction_velocity))


def contact_frequency(cfg: KneePlantConfig, lay: Layout, J: float) -> float:
    """Undamped resonance (Hz) of the engaged transmission at total inertia J; 0 when the
    drive train is rigid or has no modes (the plant then needs no sub-steps)."""
    if not (lay.modal and lay.compliance):
        return 0.0
    jm, k = float(cfg.motor_inertia), float(cfg.transmission_stiffness)
    return math.sqrt(k / jm + k / (J - jm)) / (2.0 * math.pi)


def mode_of(lay: Layout, x: list[float]) -> tuple[int, int]:
    """``(backlash mode, friction mode)`` of the state ``x`` (see the module docstring)."""
    b = f = 0
    if lay.backlash:
        d = x[0] - x[2]
        h = lay.half_play
        b = 1 if d > h else (-1 if d < -h else 0)
    if lay.friction:
        w = x[lay.ifr]
        s = lay.friction_velocity
        f = 1 if w > s else (-1 if w < -s else 0)
    return b, f


def linear_model(cfg: KneePlantConfig, lay: Layout, J: float, B: float, gc: float,
                 mode: tuple[int, int] = NO_MODE
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``L, G, e, w`` of ``x' = L x + G v + w + e n`` for total inertia J (kg m^2), damping B
    (N m s/rad), linearised gravity stiffness gc (N m/rad) on the load side and a mode."""
    n, ith, iom, ita = lay.n, lay.ith, lay.iom, lay.ita
    L = np.zeros((n, n))
    G = np.zeros(n)
    e = np.zeros(n)
    w = np.zeros(n)
    b, f = mode
    if lay.compliance:
        jm = float(cfg.motor_inertia)
        jl = J - jm
        contact = b != 0 or not lay.backlash
        k = float(cfg.transmission_stiffness) if contact else 0.0
        c = float(cfg.transmission_damping) if contact else 0.0
        L[0, 1] = 1.0
        L[1, 0], L[1, 1], L[1, 2], L[1, 3] = -k / jm, -c / jm, k / jm, c / jm
        L[2, 3] = 1.0
        L[3, 0], L[3, 1], L[3, 2], L[3, 3] = k / jl, c / jl, (gc - k) / jl, -(c + B) / jl
        if b:  # the spring acts on the deflection beyond the play: k (d - b h)
            offset = b * k * lay.half_play
            w[1] += offset / jm
            w[3] -= offset / jl
        drive_row, drive_gain = 1, 1.0 / jm
        e[iom] = 1.0 / jl
    else:
        L[ith, iom] = 1.0
        L[iom, ith] = gc / J
        L[iom, iom] = -B / J
        drive_row, drive_gain = iom, 1.0 / J
        e[iom] = 1.0 / J
    if lay.friction:
        row = lay.ifr
        if f:
            w[row] -= f * lay.friction_torque * drive_gain
        else:
            L[row, row] -= lay.friction_torque / lay.friction_velocity * drive_gain
    if lay.actuator:
        wa = 2.0 * math.pi * float(cfg.actuator_bandwidth_hz)
        L[drive_row, ita] = drive_gain
        L[ita, ita] = -wa
        G[ita] = wa
    else:
        G[drive_row] = drive_gain
    return L, G, e, w


def _hermite_range(y0: float, r0: float, y1: float, r1: float, h: float) -> tuple[float, float]:
    """Smallest and largest value on [0, h] of the cubic with values y0, y1 and rates r0, r1 at
    the ends."""
    m0, m1 = h * r0, h * r1
    lo, hi = min(y0, y1), max(y0, y1)
    # p'(s) = a s^2 + b s + c on s in [0, 1]
    a = 6.0 * (y0 - y1) + 3.0 * (m0 + m1)
    b = 6.0 * (y1 - y0) - 4.0 * m0 - 2.0 * m1
    c = m0
    if a != 0.0:
        disc = b * b - 4.0 * a * c
        roots = () if disc < 0.0 else ((-b - math.sqrt(disc)) / (2.0 * a), (-b + math.sqrt(disc)) / (2.0 * a))
    else:
        roots = (-c / b,) if b != 0.0 else ()
    for s in roots:
        if 0.0 < s < 1.0:
            s2 = s * s
            s3 = s2 * s
            y = ((2 * s3 - 3 * s2 + 1) * y0 + (s3 - 2 * s2 + s) * m0 + (3 * s2 - 2 * s3) * y1
                 + (s3 - s2) * m1)
            lo, hi = min(lo, y), max(hi, y)
    return lo, hi


def _outside(lo: float, hi: float, m: int, bound: float) -> bool:
    """True when [lo, hi] is not within the interval of mode m (-1: below -bound, 0: within
    +-bound, 1: above bound)."""
    if m > 0:
        return lo <= bound
    if m < 0:
        return hi >= -bound
    return lo < -bound or hi > bound


def leaves_mode(lay: Layout, mode: tuple[int, int], x0: list[float], x1: list[float], h: float,
                acc0: float = 0.0, acc1: float = 0.0) -> bool:
    """True when a sub-step of length h from x0 to x1 leaves ``mode`` (see the module
    docstring); ``acc0``, ``acc1`` are the friction velocity's rates at both ends."""
    b, f = mode
    if lay.backlash:
        lo, hi = _hermite_range(x0[0] - x0[2], x0[1] - x0[3], x1[0] - x1[2], x1[1] - x1[3], h)
        if _outside(lo, hi, b, lay.half_play):
            return True
    if lay.friction:
        i = lay.ifr
        lo, hi = _hermite_range(x0[i], acc0, x1[i], acc1, h)
        if _outside(lo, hi, f, lay.friction_velocity):
            return True
    return False
