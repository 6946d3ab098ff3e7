"""Real-drive adapter: a CiA 402 CANopen drive in the plant role, and an emulated drive.

Neither the control algorithm (:mod:`gacpp`) nor plant physics (:mod:`plants`): the CANopen
master logic (:mod:`drive.cia402`), the emulated drive that integrates :class:`plants.KneePlant`
(:mod:`drive.emulator`), the buses (:mod:`drive.transport`), the adapter the ``CanopenDrive`` FMU
calls (:mod:`drive.adapter`), its build (:mod:`drive.build`) and command line (:mod:`drive.cli`).
See ``drive/README.md``.
"""

from .adapter import AdapterConfig, DriveAdapter
from gacpp.errors import DriveConfigError, DriveError, DriveFaultError, DriveNotFoundError

from .cia402 import DEFAULT_RESOLUTION, Cia402Drive, DriveConfig, Sample
from .emulator import EmulatedDrive, EmulatorConfig, parse_options
from .od import DEFAULT_EDS
from .transport import LoopbackMulticastBus, open_bus

__all__ = [
    "AdapterConfig", "DriveAdapter", "Cia402Drive", "DriveConfig", "Sample", "DriveError", "DriveNotFoundError",
    "DriveConfigError", "DriveFaultError", "DEFAULT_RESOLUTION", "EmulatedDrive", "EmulatorConfig", "parse_options",
    "DEFAULT_EDS", "LoopbackMulticastBus", "open_bus",
]
