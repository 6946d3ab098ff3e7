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

__all__ = ["KneePlantConfig", "TABLE2"]

#: Table 2 of the paper and its human factors (``gacpp.core.paper.TABLE2``).
TABLE2 = _paper.TABLE2
_MEAN, _MAX, _MIN = 0, 1, 2

_ST = TABLE2["stance"]
_SW = TABLE2["swing"]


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

    # ------------------------------------------------------------------ validation
    def validate(self) -> None:
        """Check every parameter.

        Raises
        ------
        ValueError
            Naming the parameter, the value received and what was expected: non-finite
            numbers, J <= 0, B < 0, motor_inertia not below the smallest J (with compliance on),
            encoder_counts < 1, delay_s < 0, min > max of a range, and so on.
        """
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

        for name, unit in (("J_stance", "kg m^2"), ("J_swing", "kg m^2"),
                           ("J_stance_min", "kg m^2"), ("J_swing_min", "kg m^2"),
                           ("tau_max", "N m"), ("actuator_bandwidth_hz", "Hz"),
                           ("motor_inertia", "kg m^2"), ("transmission_stiffness", "N m/rad"),
                           ("slant_ramp_min", "s"), ("crutch_duration_min", "s")):
            if not getattr(self, name) > 0.0:
                _fail(name, getattr(self, name), f"a value > 0 ({unit})")
        for name, unit in (("B_stance", "N m s/rad"), ("B_swing", "N m s/rad"),
                           ("B_stance_min", "N m s/rad"), ("B_swing_min", "N m s/rad"),
                           ("m_stance", "kg"), ("l_stance", "m"), ("m_swing", "kg"),
                           ("l_swing", "m"), ("g", "m/s^2"),
                           ("transmission_damping", "N m s/rad"), ("delay_s", "s"),
                           ("slant_torque_max", "N m"), ("crutch_torque_min", "N m"),
                           ("crutch_onset_min", "s"), ("crutch_count_min", ""),
                           ("seed", "")):
            if not getattr(self, name) >= 0:
                _fail(name, getattr(self, name), f"a value >= 0 ({unit})" if unit else
                      "a value >= 0")
        if not self.encoder_counts >= 1:
            _fail("encoder_counts", self.encoder_counts, "at least 1 count per revolution")
        for lo, hi in (("J_stance_min", "J_stance_max"), ("B_stance_min", "B_stance_max"),
                       ("J_swing_min", "J_swing_max"), ("B_swing_min", "B_swing_max"),
                       ("slant_ramp_min", "slant_ramp_max"),
                       ("crutch_count_min", "crutch_count_max"),
                       ("crutch_torque_min", "crutch_torque_max"),
                       ("crutch_duration_min", "crutch_duration_max"),
                       ("crutch_onset_min", "crutch_onset_max")):
            if getattr(self, lo) > getattr(self, hi):
                _fail(hi, getattr(self, hi), f"a value >= {lo} = {getattr(self, lo)!r}")
        if self.compliance:
            candidates = [("J_stance", self.J_stance), ("J_swing", self.J_swing)]
            if self.variation:
                candidates += [("J_stance_min", self.J_stance_min),
                               ("J_swing_min", self.J_swing_min)]
            which, smallest = min(candidates, key=lambda c: c[1])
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
