"""Parameters of the knee plant: :class:`KneePlantConfig` (defaults: the ``ideal`` scenario)
and its validation."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from gacpp.core import paper as _paper

from .gait import DEFAULT_INITIAL_ANGLE

__all__ = ["KneePlantConfig", "TABLE2", "BOUNDS", "ARCMIN", "WEARER_FACTORS"]

#: Table 2 of the paper and its human factors (``gacpp.core.paper.TABLE2``).
TABLE2 = _paper.TABLE2
_MEAN, _MAX, _MIN = 0, 1, 2

_ST = TABLE2["stance"]
_SW = TABLE2["swing"]

#: One minute of arc in rad.
ARCMIN = math.pi / (180.0 * 60.0)

_INERTIA = (1e-4, 100.0, "kg m^2")       # a shank alone .. a whole body about the knee, x7
_DAMPING = (0.0, 1e4, "N m s/rad")        # Table 2's stance B is 76.6
_TIME = (0.0, 10.0, "s")
_J_FACTOR = (0.1, 10.0, "")              # a tenth .. ten times Table 2's inertia
_B_FACTOR = (0.0, 10.0, "")              # no damping .. ten times Table 2's
_DRIFT = (-10.0, 10.0, "")

#: The wearer factors: ``name: (drift parameter, bounds of the factor at every instant)``.
WEARER_FACTORS: dict[str, tuple[str, tuple[float, float, str]]] = {
    "J_stance_factor": ("J_stance_drift", _J_FACTOR), "B_stance_factor": ("B_stance_drift", _B_FACTOR),
    "J_swing_factor": ("J_swing_drift", _J_FACTOR), "B_swing_factor": ("B_swing_drift", _B_FACTOR),
}

#: ``name: (min, max, unit)`` of every numeric parameter: physically meaningful ranges, wide
#: around the knee of a powered exoskeleton (``plants/README.md``, "Bounds"). :meth:`validate`
#: refuses a value outside them with a message naming the bound; the plant FMU declares them as
#: the variables' min and max. They also bound the work of a step: no parameter within them
#: makes a step's loops (balancing, impacts, sub-steps) run long.
BOUNDS: dict[str, tuple[float, float, str]] = {
    "J_stance": _INERTIA, "J_swing": _INERTIA,
    "J_stance_min": _INERTIA, "J_stance_max": _INERTIA,
    "J_swing_min": _INERTIA, "J_swing_max": _INERTIA,
    "B_stance": _DAMPING, "B_swing": _DAMPING,
    "B_stance_min": _DAMPING, "B_stance_max": _DAMPING,
    "B_swing_min": _DAMPING, "B_swing_max": _DAMPING,
    "m_stance": (0.0, 300.0, "kg"), "m_swing": (0.0, 300.0, "kg"),
    "l_stance": (0.0, 2.0, "m"), "l_swing": (0.0, 2.0, "m"),
    "g": (0.0, 30.0, "m/s^2"),
    "tau_max": (1e-3, 1e4, "N m"),
    "theta0": (-math.pi, math.pi, "rad"),
    "omega0": (-100.0, 100.0, "rad/s"),
    "t0": (-1e9, 1e9, "s"),
    "actuator_bandwidth_hz": (1.0, 1e5, "Hz"),
    "motor_inertia": (1e-6, 100.0, "kg m^2"),
    "transmission_stiffness": (10.0, 1e8, "N m/rad"),
    "transmission_damping": (0.0, 1e4, "N m s/rad"),
    "encoder_counts": (4, 2 ** 30, "counts/rev"),
    "delay_s": (0.0, 1.0, "s"),
    "slant_torque_max": (0.0, 1e3, "N m"),
    "slant_ramp_min": (1e-3, 10.0, "s"), "slant_ramp_max": (1e-3, 10.0, "s"),
    "crutch_count_min": (0, 10, ""), "crutch_count_max": (0, 10, ""),
    "crutch_torque_min": (0.0, 1e3, "N m"), "crutch_torque_max": (0.0, 1e3, "N m"),
    "crutch_duration_min": (1e-3, 1.0, "s"), "crutch_duration_max": (1e-3, 1.0, "s"),
    "crutch_onset_min": _TIME, "crutch_onset_max": _TIME,
    "seed": (0, 2 ** 31 - 1, ""),
    "backlash_arcmin": (0.0, 600.0, "arcmin"),
    "friction_torque": (0.0, 1e3, "N m"),
    "friction_velocity": (1e-4, 10.0, "rad/s"),
    **{name: bounds for name, (_, bounds) in WEARER_FACTORS.items()},
    **{drift: _DRIFT for drift, _ in WEARER_FACTORS.values()},
    "drift_start": (0.0, 1e6, "s"),
    "drift_duration": (1e-3, 1e6, "s"),
}


@dataclass
class KneePlantConfig:
    """Every parameter of the knee plant (SI units).

    The defaults are the ``ideal`` scenario: Table 2 means, rigid transmission, exact torque,
    exact sensor, no delay, no variation, no disturbance. The hardware values used when a switch
    is turned on are the ``walkon`` values argued in ``plants/README.md``.

    Parameters
    ----------
    J_stance, B_stance : float
        Total joint inertia (kg m^2) and damping (N m s/rad) in stance. Table 2 means.
    m_stance, l_stance : float
        Mass (kg) and lever arm (m) of the stance gravity term (the body over the knee), Sec. 4.2.
    J_swing, B_swing : float
        Total joint inertia (kg m^2) and damping (N m s/rad) in swing. Table 2 means.
    m_swing, l_swing : float
        Mass (kg) and lever arm (m) of the swing gravity term (the shank and foot), Sec. 4.2.
    g : float
        Gravitational acceleration (m/s^2).
    tau_max : float
        Torque saturation (N m): commands are clipped to +-tau_max. Paper: 115 N m.
    theta0, omega0 : float
        Initial knee angle (rad) and velocity (rad/s), both sides of the transmission. theta0
        defaults to the default gait pattern's initial reference (5 deg).
    t0 : float
        Initial plant time (s).
    actuator : bool
        First-order torque lag (current loop of the servo drive) on/off.
    actuator_bandwidth_hz : float
        -3 dB bandwidth of that lag (Hz); time constant 1 / (2 pi f).
    compliance : bool
        Two-mass transmission on/off.
    motor_inertia : float
        Motor-side inertia reflected to the joint (kg m^2); must stay below the smallest
        total J the plant can take (the load side gets J - motor_inertia).
    transmission_stiffness : float
        Torsional stiffness of reducer and structure (N m/rad).
    transmission_damping : float
        Viscous damping across the transmission spring (N m s/rad).
    quantization : bool
        Load-side encoder quantisation on/off.
    encoder_counts : int
        Counts per revolution of the load-side encoder.
    delay : bool
        Computation/bus delay on/off.
    delay_s : float
        Delay (s): the torque acting at t is the command issued at t - delay_s (zero before the
        first command). Need not be a multiple of the step.
    variation : bool
        Step-to-step variation of J and B on/off.
    J_stance_min, J_stance_max, B_stance_min, B_stance_max : float
        Range of the stance draws (kg m^2, N m s/rad). Table 2 min/max.
    J_swing_min, J_swing_max, B_swing_min, B_swing_max : float
        Range of the swing draws (kg m^2, N m s/rad). Table 2 min/max.
    disturbance : bool
        Human disturbance torque d_h on/off (acts in stance only).
    slant_torque_max : float
        Upper-body slant: each stance ramps to a level drawn uniformly in
        [-slant_torque_max, slant_torque_max] (N m).
    slant_ramp_min, slant_ramp_max : float
        Duration range of that smooth ramp from 0 at stance onset (s).
    crutch_count_min, crutch_count_max : int
        Number of crutch impacts per stance, drawn uniformly (inclusive).
    crutch_torque_min, crutch_torque_max : float
        Peak magnitude range of one impact (N m); the sign is drawn too.
    crutch_duration_min, crutch_duration_max : float
        Support (total length) range of one impact pulse (s).
    crutch_onset_min, crutch_onset_max : float
        Range of the impact onset after the stance onset (s).
    seed : int
        Seed of the random draws (variation and disturbance use independent streams).
    backlash : bool
        Dead zone in the transmission on/off (needs ``compliance``): the spring and its damper
        act only once the play is taken up.
    backlash_arcmin : float
        Total play of the transmission (arcmin): the spring is slack while
        ``|theta_m - theta| <= backlash_arcmin / 2`` (in rad).
    friction : bool
        Coulomb friction of the transmission on/off (on the motor side with ``compliance``,
        on the joint without).
    friction_torque : float
        Coulomb friction torque reflected to the joint (N m).
    friction_velocity : float
        Velocity (rad/s) below which the friction is viscous, ``friction_torque * omega /
        friction_velocity`` (the usual regularisation of the sign function: a stuck drive
        train creeps instead of chattering between the two signs).
    J_stance_factor, B_stance_factor, J_swing_factor, B_swing_factor : float
        The wearer: factors on the J and B of each phase (1: Table 2's values). They scale the
        nominal value and, with ``variation``, the drawn one (the draws stay the same).
    J_stance_drift, B_stance_drift, J_swing_drift, B_swing_drift : float
        Change of each factor over the drift ramp: the factor is ``factor + drift r(t)`` with
        ``r`` rising linearly from 0 at ``t0 + drift_start`` to 1 at ``t0 + drift_start +
        drift_duration`` and held there. It is evaluated at the start of each phase segment and
        held over the segment, like the variation's draws. Factor plus drift stays within the
        factor's bounds.
    drift_start, drift_duration : float
        Start (s after t0) and length (s) of the drift ramp.
    """

    J_stance: float = _ST["J"][_MEAN]
    B_stance: float = _ST["B"][_MEAN]
    m_stance: float = _ST["m"]
    l_stance: float = _ST["l"]
    J_swing: float = _SW["J"][_MEAN]
    B_swing: float = _SW["B"][_MEAN]
    m_swing: float = _SW["m"]
    l_swing: float = _SW["l"]
    g: float = _paper.G
    tau_max: float = _paper.TAU_MAX
    theta0: float = DEFAULT_INITIAL_ANGLE
    omega0: float = 0.0
    t0: float = 0.0
    actuator: bool = False
    actuator_bandwidth_hz: float = 1000.0
    compliance: bool = False
    motor_inertia: float = 0.0015
    transmission_stiffness: float = 2.0e4
    transmission_damping: float = 0.5
    quantization: bool = False
    encoder_counts: int = 16384
    delay: bool = False
    delay_s: float = 0.001
    variation: bool = False
    J_stance_min: float = _ST["J"][_MIN]
    J_stance_max: float = _ST["J"][_MAX]
    B_stance_min: float = _ST["B"][_MIN]
    B_stance_max: float = _ST["B"][_MAX]
    J_swing_min: float = _SW["J"][_MIN]
    J_swing_max: float = _SW["J"][_MAX]
    B_swing_min: float = _SW["B"][_MIN]
    B_swing_max: float = _SW["B"][_MAX]
    disturbance: bool = False
    slant_torque_max: float = 10.0
    slant_ramp_min: float = 0.2
    slant_ramp_max: float = 0.5
    crutch_count_min: int = 1
    crutch_count_max: int = 2
    crutch_torque_min: float = 5.0
    crutch_torque_max: float = 15.0
    crutch_duration_min: float = 0.03
    crutch_duration_max: float = 0.08
    crutch_onset_min: float = 0.05
    crutch_onset_max: float = 0.85
    seed: int = 0
    backlash: bool = False
    backlash_arcmin: float = 3.0
    friction: bool = False
    friction_torque: float = 2.0
    friction_velocity: float = 0.01
    J_stance_factor: float = 1.0
    B_stance_factor: float = 1.0
    J_swing_factor: float = 1.0
    B_swing_factor: float = 1.0
    J_stance_drift: float = 0.0
    B_stance_drift: float = 0.0
    J_swing_drift: float = 0.0
    B_swing_drift: float = 0.0
    drift_start: float = 0.0
    drift_duration: float = 30.0

    # ------------------------------------------------------------------ the wearer
    def wearer_factors(self, stance: bool, t: float) -> tuple[float, float]:
        """Factors ``(on J, on B)`` of the phase at plant time ``t`` (s): the factor plus its drift
        times the ramp ``r = clip((t - t0 - drift_start) / drift_duration, 0, 1)``."""
        r = ((t - float(self.t0)) - float(self.drift_start)) / float(self.drift_duration)
        r = 0.0 if r < 0.0 else (1.0 if r > 1.0 else r)
        if stance:
            return (float(self.J_stance_factor) + float(self.J_stance_drift) * r,
                    float(self.B_stance_factor) + float(self.B_stance_drift) * r)
        return (float(self.J_swing_factor) + float(self.J_swing_drift) * r,
                float(self.B_swing_factor) + float(self.B_swing_drift) * r)

    def _smallest_factor(self, phase: str) -> float:
        factor = float(getattr(self, f"J_{phase}_factor"))
        return min(factor, factor + float(getattr(self, f"J_{phase}_drift")))

    # ------------------------------------------------------------------ validation
    def validate(self) -> None:
        """Check every parameter.

        Raises
        ------
        ValueError
            Naming the parameter, the value received and what was expected: non-finite
            numbers, a value outside its :data:`BOUNDS` (the message names the bound),
            motor_inertia not below the smallest J (with compliance on), min > max of a range, a
            wearer's factor that its drift takes out of range, backlash without compliance.
        """
        self._check_types()
        self._check_ranges()
        if self.backlash and not self.compliance:
            _fail("backlash", self.backlash, "False without compliance (the play sits in the "
                  "two-mass transmission: set compliance=True)")
        if self.compliance:
            self._check_motor_inertia()

    def _check_types(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.type in ("bool", bool):
                if not isinstance(value, (bool, np.bool_)):
                    _fail(f.name, value, "a bool")
            elif f.type in ("int", int):
                if isinstance(value, (bool, np.bool_)) or not isinstance(
                        value, (int, np.integer)):
                    _fail(f.name, value, "an integer")
            else:
                if isinstance(value, (bool, np.bool_)) or not isinstance(
                        value, (int, float, np.integer, np.floating)):
                    _fail(f.name, value, "a real number")
                if not math.isfinite(value):
                    _fail(f.name, value, "a finite number")

    def _check_ranges(self) -> None:
        """The bounds, min <= max of each range, the wearer's factors at the end of the drift."""
        for name, (lo, hi, unit) in BOUNDS.items():
            value = getattr(self, name)
            if not lo <= value <= hi:
                side, bound = (">=", "minimum") if value < lo else ("<=", "maximum")
                _fail(name, value, f"a value {side} {lo if value < lo else hi!r}"
                      f"{' ' + unit if unit else ''}, the {bound} of its range [{lo!r}, {hi!r}]")
        for lo, hi in (("J_stance_min", "J_stance_max"), ("B_stance_min", "B_stance_max"),
                       ("J_swing_min", "J_swing_max"), ("B_swing_min", "B_swing_max"),
                       ("slant_ramp_min", "slant_ramp_max"),
                       ("crutch_count_min", "crutch_count_max"),
                       ("crutch_torque_min", "crutch_torque_max"),
                       ("crutch_duration_min", "crutch_duration_max"),
                       ("crutch_onset_min", "crutch_onset_max")):
            if getattr(self, lo) > getattr(self, hi):
                _fail(hi, getattr(self, hi), f"a value >= {lo} = {getattr(self, lo)!r}")
        for name, (drift, (lo, hi, _)) in WEARER_FACTORS.items():
            end = getattr(self, name) + getattr(self, drift)
            if not lo <= end <= hi:
                _fail(drift, getattr(self, drift), f"a value that keeps {name} + {drift} = {end!r} within the "
                      f"factor's range [{lo!r}, {hi!r}]")

    def _check_motor_inertia(self) -> None:
        """motor_inertia below every total J the plant can take (the smallest factor counts)."""
        candidates = [("J_stance", self.J_stance, "stance"), ("J_swing", self.J_swing, "swing")]
        if self.variation:
            candidates += [("J_stance_min", self.J_stance_min, "stance"),
                           ("J_swing_min", self.J_swing_min, "swing")]
        scaled = []
        for name, value, phase in candidates:
            factor = self._smallest_factor(phase)
            if factor != 1.0:
                name, value = f"{name} x {factor!r} (the smallest J_{phase} factor)", value * factor
            scaled.append((name, value))
        which, smallest = min(scaled, key=lambda c: c[1])
        if not self.motor_inertia < smallest:
            _fail("motor_inertia", self.motor_inertia,
                  f"a value below the smallest total inertia the plant can take "
                  f"({which} = {smallest!r} kg m^2), since the load side gets "
                  "J - motor_inertia")

    def to_dict(self) -> dict[str, Any]:
        """All parameters as a plain dictionary (JSON-serialisable)."""
        out = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, (bool, np.bool_)):
                value = bool(value)
            elif isinstance(value, (int, np.integer)) and f.type in ("int", int):
                value = int(value)
            else:
                value = float(value)
            out[f.name] = value
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "KneePlantConfig":
        """Inverse of :meth:`to_dict`; unknown keys raise ValueError naming them."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"KneePlantConfig: unknown parameter(s) {unknown}; expected "
                             f"names among {sorted(names)}")
        return cls(**data)


def _fail(name: str, value: object, expected: str) -> None:
    raise ValueError(f"KneePlantConfig.{name} = {value!r}: expected {expected}")
