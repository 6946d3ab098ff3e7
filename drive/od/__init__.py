"""Object dictionaries shipped with the drive adapter.

``knee_drive.eds``: the emulated CiA 402 knee drive (cyclic synchronous torque), used by
:mod:`drive.emulator` and, by default, by the client :mod:`drive.cia402`.
"""

from pathlib import Path

__all__ = ["DEFAULT_EDS", "has_entry"]

#: The EDS of the emulated knee drive.
DEFAULT_EDS = Path(__file__).resolve().parent / "knee_drive.eds"


def has_entry(od, index: int, sub: int = 0) -> bool:
    """Whether the canopen ObjectDictionary ``od`` has the entry ``index:sub`` (a variable
    without subindices counts as sub 0)."""
    if index not in od:
        return False
    obj = od[index]
    return sub in obj if hasattr(obj, "subindices") else sub == 0
