"""Plant models and gait patterns of the knee exoskeleton (plain Python, no FMI code).

Public names:

- :class:`KneePlant`, :func:`required_torque` (``plants.knee``), :class:`KneePlantConfig`,
  :data:`TABLE2` (``plants.config``): hybrid stance/swing knee plant with switchable hardware
  effects.
- :func:`scenario`, :data:`SCENARIOS` (``plants.scenarios``): ``ideal`` and ``walkon``
  configurations.
- :class:`GaitPattern`, :class:`GaitConfig` (``plants.gait``): planned knee trajectory.
"""

from .gait import DEFAULT_INITIAL_ANGLE, GaitConfig, GaitPattern
from .config import TABLE2, KneePlantConfig
from .knee import STATE_VERSION, KneePlant, required_torque
from .scenarios import SCENARIOS, scenario

__all__ = [
    "KneePlant",
    "KneePlantConfig",
    "TABLE2",
    "STATE_VERSION",
    "required_torque",
    "scenario",
    "SCENARIOS",
    "GaitPattern",
    "GaitConfig",
    "DEFAULT_INITIAL_ANGLE",
]
