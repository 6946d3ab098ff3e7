"""Named plant configurations: ``ideal``, ``walkon`` and ``backlash``.

``ideal``
    Table 2 means, rigid transmission, exact torque, exact encoder, no delay, no step-to-step
    variation, no human disturbance (the plant the controller's nominal model describes, plus
    gravity).
``walkon``
    Hardware-like: the six effects of the paper's hardware on, with the datasheet-like values
    argued in ``plants/README.md`` (1 kHz torque loop, 2e4 N m/rad cycloidal transmission with
    0.0015 kg m^2 motor side and about 5 % damping ratio, 14-bit load-side encoder, one 1-ms
    CANopen cycle of delay, Table 2 variation, crutch impacts and upper-body slant in stance).
    Backlash and friction are off.
``backlash``
    ``walkon`` with a 3-arcmin play in the transmission (a dead zone of the two-mass model) and
    a lightly damped mesh contact (0.05 N m s/rad, 0.5 % damping ratio): the plant on which the
    hybrid DOB without allowance filter chatters as in the paper's Fig. 11 with a first-order Q
    (``plants/README.md``, "The backlash scenario"; calibrated on the baselines).
"""

from __future__ import annotations

import dataclasses
import difflib
from types import MappingProxyType
from typing import Any

from .config import KneePlantConfig

__all__ = ["SCENARIOS", "SWITCHES", "scenario"]

#: The switchable effects, in the order of the plant FMU's parameters.
SWITCHES: tuple[str, ...] = ("actuator", "compliance", "quantization", "delay", "variation",
                             "disturbance", "backlash", "friction")

_WALKON = {s: True for s in SWITCHES[:6]}

#: What each scenario changes from the defaults of :class:`KneePlantConfig`.
_DEFINITIONS = MappingProxyType({
    "ideal": MappingProxyType({}),
    "walkon": MappingProxyType(_WALKON),
    "backlash": MappingProxyType({**_WALKON, "backlash": True, "backlash_arcmin": 3.0,
                                  "transmission_damping": 0.05}),
})

#: Names accepted by :func:`scenario` (their index is the plant FMU's ``scenario`` code).
SCENARIOS: tuple[str, ...] = tuple(_DEFINITIONS)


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
    if name not in _DEFINITIONS:
        raise ValueError(f"scenario name = {name!r}: expected one of {list(SCENARIOS)}")
    fields = {f.name for f in dataclasses.fields(KneePlantConfig)}
    unknown = sorted(k for k in overrides if k not in fields)
    if unknown:
        hints = {k: difflib.get_close_matches(k, fields, n=1) for k in unknown}
        hint = "; ".join(f"{k!r}: did you mean {v[0]!r}?" for k, v in hints.items() if v)
        raise ValueError(f"scenario({name!r}): unknown override(s) {unknown}; expected "
                         f"KneePlantConfig field names{' (' + hint + ')' if hint else ''}")
    config = KneePlantConfig(**{**_DEFINITIONS[name], **overrides})
    config.validate()
    return config
