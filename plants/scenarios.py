"""Named plant configurations: ``ideal`` and ``walkon``.

``ideal``
    Table 2 means, rigid transmission, exact torque, exact encoder, no delay, no step-to-step
    variation, no human disturbance (the plant the controller's nominal model describes, plus
    gravity).
``walkon``
    Hardware-like: every effect on, with the datasheet-like values argued in
    ``plants/README.md`` (1 kHz torque loop, 2e4 N m/rad cycloidal transmission with
    0.0015 kg m^2 motor side and about 5 % damping ratio, 14-bit load-side encoder, one 1-ms
    CANopen cycle of delay, Table 2 variation, crutch impacts and upper-body slant in stance).
"""

from __future__ import annotations

import dataclasses
import difflib
from typing import Any

from .config import KneePlantConfig

__all__ = ["SCENARIOS", "scenario"]

_SWITCHES = ("actuator", "compliance", "quantization", "delay", "variation", "disturbance")

#: Names accepted by :func:`scenario`.
SCENARIOS: tuple[str, ...] = ("ideal", "walkon")


def scenario(name: str, **overrides: Any) -> KneePlantConfig:
    """Configuration of a named scenario, with optional parameter overrides.

    Parameters
    ----------
    name : str
        One of :data:`SCENARIOS`.
    **overrides
        Any :class:`~plants.config.KneePlantConfig` field, e.g. ``delay=False`` or ``seed=3``.

    Returns
    -------
    KneePlantConfig
        A new, validated configuration.

    Raises
    ------
    ValueError
        Unknown scenario name (the message lists the valid names), unknown override (the
        message names it) or an override value that fails validation.
    """
    if name not in SCENARIOS:
        raise ValueError(f"scenario name = {name!r}: expected one of {list(SCENARIOS)}")
    fields = {f.name for f in dataclasses.fields(KneePlantConfig)}
    unknown = sorted(k for k in overrides if k not in fields)
    if unknown:
        hints = {k: difflib.get_close_matches(k, fields, n=1) for k in unknown}
        hint = "; ".join(f"{k!r}: did you mean {v[0]!r}?" for k, v in hints.items() if v)
        raise ValueError(f"scenario({name!r}): unknown override(s) {unknown}; expected "
                         f"KneePlantConfig field names{' (' + hint + ')' if hint else ''}")
    base: dict[str, Any] = {}
    if name == "walkon":
        base = {s: True for s in _SWITCHES}
    base.update(overrides)
    config = KneePlantConfig(**base)
    config.validate()
    return config
