"""One conversion of parameter values, for every engine: text or typed value -> the value of a variable.

Values arrive as text (``--set ROLE.NAME=VALUE``) or typed (a sweep spec's TOML, Python code).
:func:`coerce` turns either into the Python value of a variable of FMI type Real, Integer,
Boolean or String, with the checks every engine needs, once: a finite Real; an Integer within
FMI's 32-bit range (never truncated), also given by the name of a documented choice
(``mode (0 = pd, 1 = dob, ...)``); a Boolean as a word or 1/0. :func:`coerce_variable` takes the
type and the choices from an FMU's model description, :func:`coerce_field` from a configuration
dataclass of the in-process engine. What comes out is typed; the master sets it as it is, and the
FMU checks its own bounds.

Each error names the parameter (``where``) and the value, as the command line reports it in one
line.
"""

from __future__ import annotations

import math
import re
from typing import Any, Mapping

from gacpp.cosim.roles import ROLES

__all__ = ["INT32_MIN", "INT32_MAX", "parse_bool", "parse_float", "parse_int", "parse_assignment",
           "choice_codes", "coerce", "coerce_variable", "coerce_field"]

INT32_MIN, INT32_MAX = -(2 ** 31), 2 ** 31 - 1
"""The range of an FMI 2.0 Integer (fmi2Integer is a C int)."""

_TRUE = ("1", "true", "yes", "on")
_FALSE = ("0", "false", "no", "off")
_CODE = re.compile(r"(-?\d+)\s*=\s*([A-Za-z][\w-]*)")


def parse_bool(value: Any, where: str) -> bool:
    """``true/false``, ``yes/no``, ``on/off`` or ``1/0`` (any case); a bool passes through."""
    if isinstance(value, bool):
        return value
    if isinstance(value, int) and value in (0, 1):
        return bool(value)
    low = str(value).strip().lower()
    if low in _TRUE:
        return True
    if low in _FALSE:
        return False
    raise ValueError(f"{where}={value!r}: expected a Boolean (true/false)")


def parse_float(value: Any, where: str) -> float:
    """A finite number."""
    if isinstance(value, bool):
        raise ValueError(f"{where}={value!r}: expected a number, not a Boolean")
    try:
        number = float(value)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"{where}={value!r}: expected a number") from None
    if not math.isfinite(number):
        raise ValueError(f"{where}={value!r}: expected a finite number")
    return number


def parse_int(value: Any, where: str, codes: Mapping[str, int] | None = None) -> int:
    """An integer in FMI's 32-bit range, a Boolean word (1/0), or a name from ``codes``."""
    number = None
    if isinstance(value, bool):
        number = int(value)
    elif isinstance(value, int):
        number = value
    elif isinstance(value, float) and math.isfinite(value) and value.is_integer():
        number = int(value)
    else:
        try:
            number = int(str(value).strip())
        except ValueError:
            low = str(value).strip().lower()
            if low in _TRUE[1:] or low in _FALSE[1:]:
                number = int(low in _TRUE)
            elif codes and low in codes:
                number = codes[low]
    if number is None:
        hint = f" (one of {', '.join(codes)})" if codes else ""
        raise ValueError(f"{where}={value!r}: expected an integer{hint}")
    if not INT32_MIN <= number <= INT32_MAX:
        raise ValueError(f"{where}={value!r}: outside the range of an FMI Integer [{INT32_MIN}, {INT32_MAX}]")
    return number


def parse_assignment(text: str) -> tuple[str, str, str]:
    """Split ``ROLE.NAME=VALUE``; ValueError with the expected form otherwise."""
    if "=" not in text or "." not in text.split("=", 1)[0]:
        raise ValueError(f"--set {text!r}: expected ROLE.NAME=VALUE, e.g. controller.q_cutoff_hz=60")
    lhs, value = text.split("=", 1)
    role, name = (part.strip() for part in lhs.split(".", 1))
    if role not in ROLES:
        raise ValueError(f"--set {text!r}: role {role!r} is not one of {ROLES}")
    return role, name, value


def choice_codes(description: str | None) -> dict[str, int]:
    """``{name: code}`` of the choices an Integer parameter's description lists (``0 = pd, 1 = dob``)."""
    return {name.lower(): int(code) for code, name in _CODE.findall(description or "")}


def coerce(kind: str, value: Any, where: str, codes: Mapping[str, int] | None = None) -> Any:
    """``value`` (text or typed) as the Python value of an FMI ``kind`` (Real, Integer,
    Enumeration, Boolean, String); ValueError naming ``where`` otherwise."""
    if kind == "Real":
        return parse_float(value, where)
    if kind in ("Integer", "Enumeration"):
        return parse_int(value, where, codes)
    if kind == "Boolean":
        return parse_bool(value, where)
    if kind == "String":
        if not isinstance(value, (str, int, float)) or isinstance(value, bool):
            raise ValueError(f"{where}={value!r}: expected text")
        return str(value)
    raise ValueError(f"{where}: variables of type {kind} cannot be set")


_FMI3_KINDS = {"Float64": "Real", "Float32": "Real", "Int8": "Integer", "Int16": "Integer", "Int32": "Integer",
               "Int64": "Integer", "UInt8": "Integer", "UInt16": "Integer", "UInt32": "Integer", "UInt64": "Integer"}


def coerce_variable(var: Any, value: Any, where: str) -> Any:
    """``value`` for the model variable ``var`` (fmpy's ModelVariable, FMI 2.0 or 3.0): its type,
    its choices (an Integer's documented codes, an Enumeration's items)."""
    kind = _FMI3_KINDS.get(var.type, var.type)
    codes = None
    if kind in ("Integer", "Enumeration"):
        codes = choice_codes(var.description)
        items = getattr(getattr(var, "declaredType", None), "items", None) or ()
        codes.update({item.name.lower(): int(item.value) for item in items if item.value is not None})
    return coerce(kind, value, where, codes)


_KINDS = {bool: "Boolean", int: "Integer", float: "Real", str: "String"}


def coerce_field(config: Any, name: str, value: Any, where: str) -> Any:
    """``value`` for the field ``name`` of a configuration dataclass, typed like its current
    value (a text field takes text: its choices are checked by the configuration's validate)."""
    current = getattr(config, name)
    kind = _KINDS.get(type(current))
    if kind is None:
        raise ValueError(f"{where}: the parameter {name!r} cannot be set from here")
    return coerce(kind, value, where)
