"""Plant models and gait patterns of the knee exoskeleton (plain Python, no FMI code).

Public names:

- :class:`KneePlant` (``plants.knee``), :class:`KneePlantConfig`, :data:`TABLE2`, :data:`BOUNDS`
  (``plants.config``): hybrid stance/swing knee plant with switchable hardware effects;
  :func:`required_torque` (``plants.feasibility``).
- :func:`scenario`, :data:`SCENARIOS`, :data:`SWITCHES` (``plants.scenarios``): the ``ideal``,
  ``walkon`` and ``backlash`` configurations and the names of the switchable effects.
- :class:`GaitPattern`, :class:`GaitConfig`, :data:`GAIT_BOUNDS`, :data:`MAX_CSV_BYTES`
  (``plants.gait``): planned knee trajectory.
"""

from .config import BOUNDS, TABLE2, KneePlantConfig
from .feasibility import required_torque
from .gait import DEFAULT_INITIAL_ANGLE, GAIT_BOUNDS, MAX_CSV_BYTES, GaitConfig, GaitPattern
from .knee import STATE_VERSION, KneePlant
from .scenarios import SCENARIOS, SWITCHES, scenario

__all__ = [
    "KneePlant",
    "KneePlantConfig",
    "TABLE2",
    "BOUNDS",
    "STATE_VERSION",
    "required_torque",
    "scenario",
    "SCENARIOS",
    "SWITCHES",
    "GaitPattern",
    "GaitConfig",
    "DEFAULT_INITIAL_ANGLE",
    "GAIT_BOUNDS",
    "MAX_CSV_BYTES",
]
