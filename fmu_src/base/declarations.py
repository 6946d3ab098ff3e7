"""Declarations of a slave's variables: :class:`Var`, the validators, the FMI state :class:`Mode`,
and :class:`_Slot`, the resolved declaration the slave uses per value reference."""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import Any, Callable, Optional

from pythonfmu.variables import Boolean, Integer, Real, String

__all__ = ["Var", "Mode", "positive", "nonnegative", "in_range", "XML_CHECKS", "XML_TOOL"]


# --------------------------------------------------------------------------------------------
# validators
# --------------------------------------------------------------------------------------------

def positive(value: float) -> Optional[str]:
    """Validator: the value must be > 0."""
    return None if value > 0 else "must be > 0"


def nonnegative(value: float) -> Optional[str]:
    """Validator: the value must be >= 0."""
    return None if value >= 0 else "must be >= 0"


#: The validators a model description names (``<Annotations><Tool name="gacpp"><Refuse
#: check="positive"/>``), by the name of their counterpart in the C framework's ``cs_positive``,
#: ``cs_nonnegative`` (fmu_src/native/cs_core.h): the C build of a mirrored FMU reads them there.
XML_CHECKS = {positive: "positive", nonnegative: "nonnegative"}
XML_TOOL = "gacpp"


def in_range(lo: float, hi: float, *, lo_open: bool = False, hi_open: bool = False) -> Callable[[float], Optional[str]]:
    """Validator factory: ``lo <= value <= hi`` (``<`` on an open end)."""
    left = "(" if lo_open else "["
    right = ")" if hi_open else "]"

    def check(value: float) -> Optional[str]:
        ok_lo = value > lo if lo_open else value >= lo
        ok_hi = value < hi if hi_open else value <= hi
        return None if (ok_lo and ok_hi) else f"must be in {left}{lo!r}, {hi!r}{right}"

    return check


# --------------------------------------------------------------------------------------------
# declarations
# --------------------------------------------------------------------------------------------

_TYPES: dict[str, tuple[type, type, Any]] = {
    # FMI type name: (pythonfmu variable class, Python type, default value)
    "Real": (Real, float, 0.0),
    "Integer": (Integer, int, 0),
    "Boolean": (Boolean, bool, False),
    "String": (String, str, ""),
}
_CAUSALITIES = ("parameter", "calculatedParameter", "input", "output", "local")
_VARIABILITIES = ("constant", "fixed", "tunable", "discrete", "continuous")
_INITIALS = ("exact", "approx", "calculated")


@dataclass(frozen=True)
class Var:
    """Declaration of one FMU variable.

    Prefer the constructors :meth:`parameter`, :meth:`input`, :meth:`output`, :meth:`local`
    and :meth:`calculated_parameter`; they fill variability and initial as FMI 2.0 and fmpy
    expect (Integer/Boolean/String inputs and outputs are ``discrete``, parameters ``fixed``
    unless tunable).

    Parameters
    ----------
    name
        Flat variable name, a Python identifier not starting with ``_``; the value lives in
        the slave attribute of the same name.
    causality
        ``parameter``, ``calculatedParameter``, ``input``, ``output`` or ``local``.
    type
        ``Real``, ``Integer``, ``Boolean`` or ``String``.
    start
        Start value (required for parameters, inputs and initial exact/approx).
    unit
        SI unit of a Real (``rad``, ``N.m``, ``1``...), written into the model description.
    min, max
        Inclusive physical range (Real/Integer); a set outside it is refused.
    validator
        ``f(value) -> None | str`` returning the reason a value is refused (or raising
        ValueError), e.g. :func:`positive`.
    depends_on
        Outputs only: inputs the output depends on directly (ModelStructure/Outputs
        ``dependencies``); ``()`` for an output computed only in doStep; ``None`` omits the
        attribute (= depends on every input).
    initial_depends_on
        Outputs with initial approx/calculated: inputs/parameters the initial value depends on
        (ModelStructure/InitialUnknowns); ``None`` omits the attribute.
    """

    name: str
    causality: str
    type: str = "Real"
    start: Any = None
    unit: Optional[str] = None
    description: Optional[str] = None
    variability: Optional[str] = None
    initial: Optional[str] = None
    min: Optional[float] = None
    max: Optional[float] = None
    validator: Optional[Callable[[Any], Optional[str]]] = None
    depends_on: Optional[tuple[str, ...]] = None
    initial_depends_on: Optional[tuple[str, ...]] = None

    @classmethod
    def parameter(cls, name: str, start: Any, *, type: str = "Real", tunable: bool = False, **kw: Any) -> "Var":
        """A parameter (``fixed``, or ``tunable`` if ``tunable=True``), initial exact."""
        return cls(name, "parameter", type, start, variability="tunable" if tunable else "fixed",
                   initial="exact", **kw)

    @classmethod
    def input(cls, name: str, start: Any, *, type: str = "Real", **kw: Any) -> "Var":
        """An input (Real: continuous, others: discrete)."""
        return cls(name, "input", type, start, **kw)

    @classmethod
    def output(cls, name: str, *, type: str = "Real", start: Any = None, initial: Optional[str] = None,
               **kw: Any) -> "Var":
        """An output; initial ``calculated`` unless a start is given (then ``exact``)."""
        if initial is None:
            initial = "exact" if start is not None else "calculated"
        return cls(name, "output", type, start, initial=initial, **kw)

    @classmethod
    def local(cls, name: str, *, type: str = "Real", start: Any = None, initial: Optional[str] = None,
              **kw: Any) -> "Var":
        """A local (internal, readable) variable."""
        if initial is None:
            initial = "exact" if start is not None else "calculated"
        return cls(name, "local", type, start, initial=initial, **kw)

    @classmethod
    def calculated_parameter(cls, name: str, *, type: str = "Real", **kw: Any) -> "Var":
        """A calculated parameter (computed from parameters; readable from initialization on)."""
        return cls(name, "calculatedParameter", type, None, variability="fixed", initial="calculated", **kw)


class Mode(str, Enum):
    """States of the FMI 2.0 co-simulation state machine that the slave distinguishes."""

    INSTANTIATED = "instantiated"
    INITIALIZATION = "initializationMode"
    STEP = "stepComplete"
    TERMINATED = "terminated"
    ERROR = "error"


_GET_MODES = frozenset({Mode.INITIALIZATION, Mode.STEP, Mode.TERMINATED, Mode.ERROR})
_STEP_MODE = Mode.STEP


class _Slot:
    """Resolved declaration used on the hot path (one per value reference)."""

    __slots__ = ("name", "type", "pytype", "causality", "variability", "initial", "start", "unit",
                 "description", "min", "max", "validator", "depends_on", "initial_depends_on",
                 "vr", "get_modes", "set_modes", "has_start", "kind")

    def __init__(self, var: Var, vr: int):
        if var.type not in _TYPES:
            raise ValueError(f"variable {var.name!r}: type {var.type!r} is not one of {sorted(_TYPES)}")
        if var.causality not in _CAUSALITIES:
            raise ValueError(f"variable {var.name!r}: causality {var.causality!r} is not one of {_CAUSALITIES}")
        self.name = var.name
        self.type = var.type
        self.pytype = _TYPES[var.type][1]
        self.causality = var.causality
        variability = var.variability
        if variability is None:
            if var.causality in ("parameter", "calculatedParameter"):
                variability = "fixed"
            else:
                variability = "continuous" if var.type == "Real" else "discrete"
        if variability not in _VARIABILITIES:
            raise ValueError(f"variable {var.name!r}: variability {variability!r} is not one of {_VARIABILITIES}")
        if variability == "continuous" and var.type != "Real":
            raise ValueError(f"variable {var.name!r}: a {var.type} cannot be continuous (use discrete)")
        self.variability = variability
        initial = var.initial
        if var.causality == "input":
            if initial is not None:
                raise ValueError(f"input {var.name!r}: inputs take no initial attribute")
        elif initial is None:
            initial = "exact" if var.causality == "parameter" else "calculated"
        if initial is not None and initial not in _INITIALS:
            raise ValueError(f"variable {var.name!r}: initial {initial!r} is not one of {_INITIALS}")
        self.initial = initial
        self.has_start = var.causality in ("parameter", "input") or initial in ("exact", "approx") \
            or variability == "constant"
        if self.has_start and var.start is None:
            raise ValueError(f"variable {var.name!r} ({var.causality}, initial={initial}) needs a start value")
        if not self.has_start and var.start is not None:
            raise ValueError(f"variable {var.name!r} has initial=calculated and must not have a start value")
        if var.unit is not None and var.type != "Real":
            raise ValueError(f"variable {var.name!r}: only Real variables carry a unit")
        if (var.min is not None or var.max is not None) and var.type not in ("Real", "Integer"):
            raise ValueError(f"variable {var.name!r}: min/max apply to Real and Integer only")
        self.start = None if var.start is None else _coerce(self.pytype, var.start)
        self.unit = var.unit
        self.description = var.description
        self.min = var.min
        self.max = var.max
        self.validator = var.validator
        self.depends_on = None if var.depends_on is None else tuple(var.depends_on)
        self.initial_depends_on = None if var.initial_depends_on is None else tuple(var.initial_depends_on)
        if self.depends_on is not None and var.causality != "output":
            raise ValueError(f"variable {var.name!r}: depends_on applies to outputs only")
        self.vr = vr
        self.kind = {"calculatedParameter": "calculated parameter"}.get(var.causality, var.causality)
        if var.causality == "input":
            self.set_modes = frozenset({Mode.INSTANTIATED, Mode.INITIALIZATION, Mode.STEP})
        elif var.causality == "parameter" and variability == "tunable":
            self.set_modes = frozenset({Mode.INSTANTIATED, Mode.INITIALIZATION, Mode.STEP})
        elif var.causality == "parameter":
            self.set_modes = frozenset({Mode.INSTANTIATED, Mode.INITIALIZATION})
        else:
            self.set_modes = frozenset()
        # FMI 2.0 allows fmi2GetXXX from initialization mode on. Parameters and inputs, whose value
        # is fixed by their start, are also served in the state instantiated (a harmless
        # extension); outputs never are, even with a start value: the role contract lists a get of
        # an output before initialisation as an illegal call.
        readable_early = self.has_start and (var.causality in ("parameter", "input") or variability == "constant")
        self.get_modes = _GET_MODES | {Mode.INSTANTIATED} if readable_early else _GET_MODES

    def refusal(self, value: Any) -> Optional[str]:
        """Why ``value`` cannot be accepted for this variable, or None."""
        if self.pytype is float and not math.isfinite(value):
            return "the value is not finite"
        if self.min is not None and value < self.min:
            return f"below the minimum {self.min!r}"
        if self.max is not None and value > self.max:
            return f"above the maximum {self.max!r}"
        if self.validator is not None:
            try:
                reason = self.validator(value)
            except (ValueError, TypeError, ArithmeticError) as exc:
                reason = str(exc) or type(exc).__name__
            if reason:
                return str(reason)
        return None


def _coerce(pytype: type, value: Any) -> Any:
    if pytype is str:
        return "" if value is None else str(value)
    return pytype(value)
