"""Byte layout of one PDO: the mapped objects packed little-endian, as CiA 301 maps them.

Both sides of the bus use it on the hot path (a ``struct.Struct`` per PDO), instead of
decoding each mapped variable through the object dictionary.
"""

from __future__ import annotations

import struct
from typing import Iterable, Sequence

from canopen.objectdictionary import ObjectDictionary, datatypes

__all__ = ["PdoLayout", "mapping_entry", "split_mapping_entry"]

_CODES = {
    datatypes.BOOLEAN: ("?", 8),
    datatypes.INTEGER8: ("b", 8),
    datatypes.UNSIGNED8: ("B", 8),
    datatypes.INTEGER16: ("h", 16),
    datatypes.UNSIGNED16: ("H", 16),
    datatypes.INTEGER32: ("i", 32),
    datatypes.UNSIGNED32: ("I", 32),
    datatypes.REAL32: ("f", 32),
    datatypes.REAL64: ("d", 64),
}


def mapping_entry(index: int, subindex: int, bits: int) -> int:
    """Value of a PDO mapping entry (0x16xx/0x1Axx sub n): index << 16 | subindex << 8 | bits."""
    return (index << 16) | (subindex << 8) | bits


def split_mapping_entry(entry: int) -> tuple[int, int, int]:
    """(index, subindex, bits) of a PDO mapping entry."""
    return (entry >> 16) & 0xFFFF, (entry >> 8) & 0xFF, entry & 0xFF


def _variable(od: ObjectDictionary, index: int, subindex: int):
    obj = od[index]
    if hasattr(obj, "subindices"):
        return obj[subindex]
    return obj


class PdoLayout:
    """The mapped objects of one PDO and their packing.

    Parameters
    ----------
    entries
        ``(index, subindex, bits)`` in mapping order.
    od
        Object dictionary giving each object's data type.

    Raises
    ------
    ValueError
        An object that is not in the dictionary, or not a byte-aligned integer of 8, 16 or 32
        bits whose size equals the mapped length, or more than 8 bytes in all.
    """

    def __init__(self, entries: Iterable[tuple[int, int, int]], od: ObjectDictionary) -> None:
        self.entries = tuple((int(i), int(s), int(b)) for i, s, b in entries)
        fmt = "<"
        for index, sub, bits in self.entries:
            try:
                var = _variable(od, index, sub)
            except KeyError:
                raise ValueError(f"PDO mapping: object 0x{index:04X}:{sub:02X} is not in the object "
                                 "dictionary") from None
            code = _CODES.get(var.data_type)
            if code is None or code[1] != bits:
                raise ValueError(f"PDO mapping: object 0x{index:04X}:{sub:02X} ({var.name}) mapped with {bits} bits; "
                                 "only whole 8/16/32-bit integers and REAL32/REAL64 are supported")
            fmt += code[0]
        self._struct = struct.Struct(fmt)
        if self._struct.size > 8:
            raise ValueError(f"PDO mapping of {self._struct.size} bytes exceeds the 8 bytes of a CAN frame")
        self.keys = tuple((i, s) for i, s, _ in self.entries)
        self.size = self._struct.size

    def pack(self, values: Sequence[int]) -> bytes:
        return self._struct.pack(*values)

    def unpack(self, data: bytes) -> tuple:
        """Values in mapping order; ValueError if the frame is shorter than the mapping."""
        if len(data) < self.size:
            raise ValueError(f"PDO of {len(data)} bytes, the mapping needs {self.size}")
        return self._struct.unpack_from(bytes(data))

    def __repr__(self) -> str:
        items = ", ".join(f"0x{i:04X}:{s:02X}/{b}" for i, s, b in self.entries)
        return f"PdoLayout({items})"
