"""The FMU state as plain builtin data: conversion of the subclass memory, and an unpickler
that refuses every global."""

from __future__ import annotations

import pickle
from typing import Any

__all__ = ["STATE_FORMAT"]

STATE_FORMAT = "gacpp-fmu-state/1"
"""Identifier written into every saved FMU state."""


class _PlainUnpickler(pickle.Unpickler):
    """Unpickler that refuses every global: only builtin containers and scalars come back."""

    def find_class(self, module: str, name: str) -> Any:  # pragma: no cover - defensive
        raise pickle.UnpicklingError(f"FMU state refers to {module}.{name}; only plain data is allowed")


def _plain(obj: Any, path: str) -> Any:
    """Return ``obj`` as builtin plain data, or raise TypeError naming the offending path."""
    t = type(obj)
    if t in (float, int, bool, str, bytes) or obj is None:
        return obj
    if t is list:
        return [_plain(v, f"{path}[{i}]") for i, v in enumerate(obj)]
    if t is tuple:
        return tuple(_plain(v, f"{path}[{i}]") for i, v in enumerate(obj))
    if t is dict:
        out = {}
        for k, v in obj.items():
            if type(k) not in (str, int):
                raise TypeError(f"{path} has a key of type {type(k).__name__}; keys must be str or int")
            out[k] = _plain(v, f"{path}[{k!r}]")
        return out
    if isinstance(obj, float):  # e.g. numpy.float64
        return float(obj)
    if isinstance(obj, int) and not isinstance(obj, bool):
        return int(obj)
    raise TypeError(f"{path} has type {t.__module__}.{t.__qualname__}; FMU memory must be plain data "
                    "(None, bool, int, float, str, bytes, list, tuple, dict)")
