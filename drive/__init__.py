"""Real-drive adapter: a CiA 402 CANopen drive in the plant role, and an emulated drive.

Neither the control algorithm (:mod:`gacpp`) nor plant physics (:mod:`plants`): the CANopen
master logic (:mod:`drive.cia402`), the emulated drive that integrates :class:`plants.KneePlant`
(:mod:`drive.emulator`), the buses (:mod:`drive.transport`), the adapter the ``CanopenDrive`` FMU
calls (:mod:`drive.adapter`), its build (:mod:`drive.build`) and command line (:mod:`drive.cli`).
See ``drive/README.md``.
"""

import importlib
from typing import TYPE_CHECKING

_NAMES = {
    ".adapter": ("AdapterConfig", "DriveAdapter"),
    "gacpp.errors": ("DriveConfigError", "DriveError", "DriveFaultError", "DriveNotFoundError"),
    ".cia402": ("DEFAULT_RESOLUTION", "Cia402Drive", "DriveConfig", "Sample"),
    ".emulator": ("EmulatedDrive", "EmulatorConfig", "parse_options"),
    ".od": ("DEFAULT_EDS",),
    ".transport": ("LoopbackMulticastBus", "open_bus"),
}

# editors and type checkers see the names where they live; tests/test_layout.py holds this in step with _NAMES
if TYPE_CHECKING:
    from gacpp.drive.adapter import AdapterConfig, DriveAdapter
    from gacpp.drive.cia402 import DEFAULT_RESOLUTION, Cia402Drive, DriveConfig, Sample
    from gacpp.drive.emulator import EmulatedDrive, EmulatorConfig, parse_options
    from gacpp.drive.od import DEFAULT_EDS
    from gacpp.drive.transport import LoopbackMulticastBus, open_bus
    from gacpp.errors import DriveConfigError, DriveError, DriveFaultError, DriveNotFoundError

_WHERE = {name: module for module, names in _NAMES.items() for name in names}

__all__ = sorted(_WHERE)


def __getattr__(name: str):
    # imported when first used: python-can and canopen load only when a drive is used
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module 'gacpp.drive' has no attribute {name!r}")
    value = getattr(importlib.import_module(module, __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_WHERE))
