"""The serialized FMU state: a versioned, checksummed, schema-checked format of plain data.

A state is::

    b"GACPPST\\0" | version (u32) | payload length (u32) | CRC-32 of the payload (u32) | payload

all integers little-endian, the payload a JSON object (UTF-8, no NaN or infinity). It is its
own serialized form: ``fmi2SerializeFMUstate`` copies these bytes, and the FMI shim checks the
header and the checksum in ``fmi2DeSerializeFMUstate`` before anything reaches Python, so garbage
and a flipped bit are refused there with a reason (``fmu_src/shim/gacpp_fmi2_shim.c``,
``state_envelope_problem``). :func:`decode` checks the same again and then the schema: the
model, the state machine, every variable with its type and range, and the subclass memory
against the shape of the instance's own memory (:func:`conform`). JSON holds no code and no
object references, so restoring a state runs nothing but the checks and the slave's
``_restore``.
"""

from __future__ import annotations

import json
import math
import struct
import zlib
from typing import Any

__all__ = ["STATE_FORMAT", "STATE_VERSION", "MAGIC", "encode", "decode_envelope", "plain", "conform"]

MAGIC = b"GACPPST\0"
STATE_VERSION = 2
"""Version 1 was a pickle of plain data; it is refused."""
STATE_FORMAT = f"gacpp-fmu-state/{STATE_VERSION}"
_HEADER = struct.Struct("<8sIII")
_MAX_PAYLOAD = 64 << 20


def encode(data: dict) -> bytes:
    """The state bytes of ``data`` (plain data: see :func:`plain`)."""
    payload = json.dumps(data, allow_nan=False, sort_keys=True, separators=(",", ":")).encode("utf-8")
    return _HEADER.pack(MAGIC, STATE_VERSION, len(payload), zlib.crc32(payload)) + payload


def _refuse_constant(name: str) -> float:
    raise ValueError(f"the state holds {name}, which is not allowed")


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):  # 1e999 is valid JSON and reads as infinity
        raise ValueError(f"the state holds the number {text}, which is not finite")
    return value


def decode_envelope(state: Any) -> dict:
    """The JSON object of a state's bytes; ValueError naming what is wrong with them."""
    if not isinstance(state, (bytes, bytearray)) or not state:
        raise ValueError("the state is empty or invalid (was fmi2GetFMUstate refused?)")
    state = bytes(state)
    if len(state) < _HEADER.size:
        raise ValueError(f"the state has {len(state)} bytes, fewer than its {_HEADER.size}-byte header")
    magic, version, length, crc = _HEADER.unpack_from(state)
    if magic != MAGIC:
        raise ValueError("not an FMU state of this project (wrong magic bytes)")
    if version != STATE_VERSION:
        raise ValueError(f"the state has format version {version}; this FMU reads version {STATE_VERSION}")
    payload = state[_HEADER.size:]
    if length != len(payload) or length > _MAX_PAYLOAD:
        raise ValueError(f"the state's header says {length} bytes of data, it carries {len(payload)}")
    if zlib.crc32(payload) != crc:
        raise ValueError("the state's checksum does not match its data (corrupted)")
    try:
        data = json.loads(payload.decode("utf-8"), parse_constant=_refuse_constant, parse_float=_finite_float)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"the state's data is not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise ValueError("the state's data is not an object")
    return data


def plain(obj: Any, path: str) -> Any:
    """``obj`` as JSON-ready plain data (tuples become lists); TypeError naming the offending
    path for anything else, ValueError for a non-finite float."""
    t = type(obj)
    if obj is None or t in (bool, int, str):
        return obj
    if t is float or (isinstance(obj, float) and not isinstance(obj, bool)):
        value = float(obj)
        if not math.isfinite(value):
            raise ValueError(f"{path} = {value!r} is not finite; an FMU state holds finite numbers only")
        return value
    if t in (list, tuple):
        return [plain(v, f"{path}[{i}]") for i, v in enumerate(obj)]
    if t is dict:
        out = {}
        for k, v in obj.items():
            if type(k) is not str:
                raise TypeError(f"{path} has a key of type {type(k).__name__}; keys must be str")
            out[k] = plain(v, f"{path}[{k!r}]")
        return out
    if isinstance(obj, int):  # e.g. numpy.int64
        return int(obj)
    raise TypeError(f"{path} has type {t.__module__}.{t.__qualname__}; FMU memory must be plain data "
                    "(None, bool, int, float, str, list, tuple, dict)")


def _scalars(value: Any, path: str, depth: int) -> Any:
    """A scalar, or a list of them nested at most 4 deep (e.g. a queue of pending commands, whose
    items the slave's ``_restore`` converts and checks)."""
    if value is None or type(value) in (bool, int, float, str):
        return value
    if type(value) is list and depth < 4:
        return [_scalars(v, f"{path}[{i}]", depth + 1) for i, v in enumerate(value)]
    raise ValueError(f"{path}: expected a scalar or a list of scalars, found {type(value).__name__}")


def conform(template: Any, value: Any, path: str) -> Any:
    """``value`` (decoded JSON) checked against ``template`` (the instance's own memory of the
    same configuration) and given its container types back (a tuple where the template has one).

    The rules: a dict has the template's keys; a tuple its length; a list any length, each item
    conforming to the template's item at that place (or its last one); a number where the
    template has a number (an int is accepted for a float; never a bool for a number); text for
    text, a bool for a bool; where the template holds None (or an empty list), scalars or lists
    of them. ValueError naming
    the path otherwise.
    """
    if isinstance(template, dict):
        if not isinstance(value, dict) or set(value) != set(template):
            got = sorted(value) if isinstance(value, dict) else type(value).__name__
            raise ValueError(f"{path}: expected the keys {sorted(template)}, found {got}")
        return {k: conform(template[k], value[k], f"{path}[{k!r}]") for k in template}
    if isinstance(template, (list, tuple)):
        return _conform_sequence(template, value, path)
    if template is None:  # no example to follow (None, or the item of an empty list): plain scalars
        return _scalars(value, path, 0)
    return _conform_scalar(template, value, path)


def _conform_sequence(template: list | tuple, value: Any, path: str) -> list | tuple:
    """:func:`conform` of a list or tuple: a list, of the tuple's length; each item like the
    template's item at its place (or its last one)."""
    if not isinstance(value, list):
        raise ValueError(f"{path}: expected a list, found {type(value).__name__}")
    if isinstance(template, tuple) and len(value) != len(template):
        raise ValueError(f"{path}: expected {len(template)} items, found {len(value)}")
    if not template:
        items = [conform(None, v, f"{path}[{i}]") for i, v in enumerate(value)]
    else:
        items = [conform(template[min(i, len(template) - 1)], v, f"{path}[{i}]") for i, v in enumerate(value)]
    return tuple(items) if isinstance(template, tuple) else items


def _conform_scalar(template: Any, value: Any, path: str) -> Any:
    """:func:`conform` of a scalar: a bool, an integer, a number or text where the template has one."""
    if type(template) is bool:
        if type(value) is not bool:
            raise ValueError(f"{path}: expected true or false, found {value!r}")
        return value
    if type(template) is int:
        if type(value) is not int:
            raise ValueError(f"{path}: expected an integer, found {value!r}")
        return value
    if type(template) is float:
        if type(value) not in (int, float):
            raise ValueError(f"{path}: expected a number, found {value!r}")
        return float(value)
    if type(template) is str:
        if type(value) is not str:
            raise ValueError(f"{path}: expected text, found {value!r}")
        return value
    raise ValueError(f"{path}: the memory holds a {type(template).__name__}, which a state cannot carry")
