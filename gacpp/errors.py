"""The project's exceptions: one family, each class also a builtin exception.

Every exception the project raises on purpose derives from :class:`GacppError` and from the
builtin that says what kind of failure it is, so ``except ValueError`` (a refused value) or
``except FileNotFoundError`` still catches it, and ``except GacppError`` catches them all.
Messages name the input, the value received and what was expected. Plain ``ValueError`` stays
the answer of a function to a bad argument (as in scipy and python-control); the classes here
name failures a caller tells apart.

This module imports nothing of the project; every room may import it.
"""

from __future__ import annotations

from typing import Sequence

__all__ = [
    "GacppError",
    "ControllerError",
    "ContractError",
    "PackagingError",
    "FmuError",
    "UnsafeFmuError",
    "LoopUnavailableError",
    "FmuBuildError",
    "MissingFileError",
    "PythonFmuNotFoundError",
    "FmuValidationError",
    "DriveError",
    "DriveNotFoundError",
    "DriveConfigError",
    "DriveFaultError",
    "DriveUnavailable",
]


class GacppError(Exception):
    """Base of every exception the project raises on purpose."""


# -- the algorithm -------------------------------------------------------------------------------

class ControllerError(GacppError, RuntimeError):
    """The controller could not compute a finite torque (its output is 0 until reset)."""


# -- running the loop ----------------------------------------------------------------------------

class ContractError(GacppError, ValueError):
    """An FMU does not meet the contract of the role it was given.

    ``mismatches`` lists one object per problem, each naming the variable, what the contract
    expects and what was found.
    """

    def __init__(self, fmu: str, mismatches: Sequence):
        self.fmu = fmu
        self.mismatches = list(mismatches)
        lines = "; ".join(str(m) for m in self.mismatches)
        role = getattr(self.mismatches[0], "role", "?") if self.mismatches else "?"
        super().__init__(f"{fmu} cannot fill the {role} role: {lines}")


class PackagingError(GacppError, ValueError):
    """A packaging format cannot hold a system (the reason names what, and what to use instead)."""


class FmuError(GacppError, RuntimeError):
    """An FMU could not be loaded, or one of its calls returned an error status."""


class UnsafeFmuError(FmuError):
    """An FMU would make this process load a library from outside the FMU; it is refused."""


class LoopUnavailableError(GacppError, RuntimeError):
    """``GACPP_MASTER_LOOP=c`` asks for a compiled loop (the master's, or the Model Exchange
    host's) that cannot be built or loaded here; the message names what is missing."""


# -- making FMUs ---------------------------------------------------------------------------------

class FmuBuildError(GacppError, RuntimeError):
    """An FMU could not be built; the message names the file, variable or tool at fault."""


class MissingFileError(FmuBuildError, FileNotFoundError):
    """A file the build needs (script, project file, readme, resource) does not exist."""


class PythonFmuNotFoundError(FmuBuildError, ImportError):
    """pythonfmu (or its binary for this platform) is not available."""


class FmuValidationError(FmuBuildError):
    """The built FMU does not pass ``fmpy validate``; :attr:`problems` lists what fmpy found."""

    def __init__(self, message: str, problems: Sequence[str]):
        super().__init__(message)
        self.problems = list(problems)


# -- the real drive ------------------------------------------------------------------------------

class DriveError(GacppError, RuntimeError):
    """A CiA 402 drive could not be used; the message names node, interface and channel."""


class DriveNotFoundError(DriveError):
    """No drive answered (no boot-up, no SDO), or the CAN interface could not be opened."""


class DriveConfigError(DriveError):
    """The drive answered but cannot be used as configured (profile, modes, mapping, scaling)."""


class DriveFaultError(DriveError):
    """The drive is in fault at initialisation and no explicit fault reset was asked for."""


class DriveUnavailable(DriveError, ValueError):
    """A drive error at FMU initialisation, logged without a traceback (the message says it all)."""
