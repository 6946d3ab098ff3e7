"""The controller's parameters in one table: :data:`PARAMETERS`.

Each row (:class:`Parameter`) gives a parameter's name, kind (Real, Integer, Boolean or a text
choice), default, unit, bounds (each end closed, or the lower end open at 0), choices (the names
of a text choice, in the order of their integer codes), variability (fixed, or tunable: settable
between steps) and description. Everything else that describes a controller parameter derives
from the rows:

* :class:`gacpp.core.controller.ControllerConfig`: its fields, defaults, docstring and
  validation (:func:`refusal`: the reasons the FMUs give, word for word);
* the Python controller FMU's variables (``fmu_src/gacpp_controller_fmu.py``: start, unit,
  min/max, the validator ``positive`` for a bound open at 0, causality and variability, the
  description with the choices' codes), hence its model description and its documentation;
* the C controller FMU's variable table, which the build generates from that model description
  (``gacpp/fmu/native.py``);
* the parameter table of ``docs/controller.md`` (:func:`markdown_table`; a test keeps it current).

A parameter with a value outside its bounds is refused by :class:`ControllerConfig` and by both
controller FMUs with the same text, e.g. ``parameter 'Kp' = 2000000.0 refused: above the maximum
1000000.0`` (the FMUs prefix the call, ``fmi2SetReal: ``). Combinations of values that only the
design can judge (a Q cut-off above the Nyquist frequency, ...) are refused with the texts of
:data:`MESSAGES`, which the C model repeats (``#define MSG_...`` in
``fmu_src/native/GacppControllerC/gacpp_controller.c``; tests/test_parameters.py compares them).

Adding a parameter
------------------
One row here, then the algorithm: its use in ``gacpp.core`` (the controller, the design or the
adaptation), and in the C model (``gacpp_controller.c``: the variable in its ``cs-variables``
list, in table order, and its use). The dataclass, both FMUs' variables and the documentation
follow from the row.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np

from gacpp.core import paper
from gacpp.core.design import ALLOWANCE_FORMS, MESSAGES, Q_METHODS
from gacpp.core.filters import SWITCHING
from gacpp.core.models import PHASES, TABLE2

__all__ = ["Parameter", "PARAMETERS", "BY_NAME", "CHOICES", "MODES", "PRBS_MAX", "MAX_LOOP_DELAY", "MESSAGES", "KINDS",
           "refusal", "check_value", "format_value", "config_docstring", "markdown_table"]

#: Controller modes, in the order of their integer codes.
MODES = ("pd", "dob", "hybrid", "gacpp")

#: The dither's shift register: x^31 + x^28 + 1, a maximal-length sequence of 2^31 - 1 bits.
PRBS_MAX = 2 ** 31 - 1

#: The largest loop delay the design takes [samples] (the C model's filters hold 11 + 5 coefficients).
MAX_LOOP_DELAY = 5

#: Kinds of parameter: their FMI type (a choice is an FMI Integer, its code) and Python type.
KINDS = MappingProxyType({"Real": ("Real", float), "Integer": ("Integer", int), "Boolean": ("Boolean", bool),
                          "choice": ("Integer", str)})


@dataclass(frozen=True)
class Parameter:
    """One controller parameter.

    Attributes
    ----------
    name : str
        Field of ControllerConfig and FMU variable name.
    kind : {"Real", "Integer", "Boolean", "choice"}
        A choice is a text in the library and its integer code in the FMUs.
    default : float, int, bool or str
        Default value (a choice: its name).
    unit : str or None
        FMI unit of a Real ("s", "N.m/rad", "1", ...); None for the other kinds.
    min, max : float or int or None
        Bounds; None: unbounded on that side. A choice's bounds are its codes.
    min_open : bool
        The lower bound is open (only at 0: the FMUs' validator ``positive``, "must be > 0").
    choices : tuple of str
        The names of a choice, in the order of their codes.
    tunable : bool
        Settable between steps (FMI variability tunable); otherwise fixed after initialisation.
    description : str
        One line, for the docstring, the FMUs and the documentation.
    """

    name: str
    kind: str
    default: Any
    unit: str | None = None
    min: float | int | None = None
    max: float | int | None = None
    min_open: bool = False
    choices: tuple[str, ...] = ()
    tunable: bool = False
    description: str = ""

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"parameter {self.name!r}: kind {self.kind!r} is not one of {tuple(KINDS)}")
        if self.kind == "choice":
            if self.default not in self.choices or self.min is not None or self.max is not None:
                raise ValueError(f"parameter {self.name!r}: a choice has its default among its choices and no bounds")
        elif self.choices:
            raise ValueError(f"parameter {self.name!r}: only a choice has choices")
        if self.min_open and self.min != 0:
            raise ValueError(f"parameter {self.name!r}: a lower bound can be open at 0 only (the FMUs' `positive`)")
        if (self.unit is None) != (self.kind != "Real"):
            raise ValueError(f"parameter {self.name!r}: a Real has a unit, the other kinds none")
        reason = self.refusal(self.default)
        if reason:
            raise ValueError(f"parameter {self.name!r}: the default {self.default!r} is refused: {reason}")

    @property
    def fmi_type(self) -> str:
        """The FMI type of the FMU variable (a choice: Integer)."""
        return KINDS[self.kind][0]

    @property
    def code_bounds(self) -> tuple[int, int] | None:
        """``(0, n - 1)``: the codes of a choice; None for the other kinds."""
        return (0, len(self.choices) - 1) if self.kind == "choice" else None

    def refusal(self, value: Any) -> str | None:
        """Why ``value`` is refused for this parameter, or None: the texts of the FMUs' refusals
        (``the value is not finite``, ``below the minimum 0.0``, ``above the maximum 1000000.0``,
        ``must be > 0``), and for a type the FMUs cannot receive, what is expected."""
        if self.kind == "choice":
            if not isinstance(value, str) or value not in self.choices:
                return f"must be one of {self.choices}"
            return None
        if self.kind == "Boolean":
            return None if isinstance(value, (bool, np.bool_)) else "expected True or False"
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            return f"expected a{'n Integer' if self.kind == 'Integer' else ' Real number'}"
        if self.kind == "Integer" and not isinstance(value, numbers.Integral):
            return "expected an Integer"
        if not math.isfinite(value):
            return "the value is not finite"
        if self.min is not None and not self.min_open and value < self.min:
            return f"below the minimum {self.min!r}"
        if self.max is not None and value > self.max:
            return f"above the maximum {self.max!r}"
        if self.min_open and not value > 0:
            return "must be > 0"
        return None

    def bounds_text(self) -> str:
        """The bounds in interval notation (``(0, 0.1]``, ``[1, 8]``, ``[0, inf)``), or the codes."""
        if self.kind == "choice":
            return ", ".join(f"{i} = {c}" for i, c in enumerate(self.choices))
        if self.kind == "Boolean":
            return "true, false"
        lo = "(-inf" if self.min is None else f"{'(' if self.min_open else '['}{self.min:g}"
        hi = "inf)" if self.max is None else f"{self.max:g}]"
        return f"{lo}, {hi}"


_ST, _SW = TABLE2["stance"], TABLE2["swing"]

#: Every controller parameter, in ControllerConfig's field order (= the FMUs' value references).
PARAMETERS: tuple[Parameter, ...] = (
    Parameter("mode", "choice", "gacpp", choices=MODES, description="controller mode"),
    Parameter("Ts", "Real", 1e-3, "s", 0.0, 0.1, True, description="sampling period = communication step"),
    Parameter("Kp", "Real", paper.KP, "N.m/rad", 0.0, 1e6, description="proportional gain of the PD"),
    Parameter("Kd", "Real", paper.KD, "N.m.s/rad", 0.0, 1e4, description="derivative gain of the PD"),
    Parameter("tau_max", "Real", paper.TAU_MAX, "N.m", 0.0, 1e4, True, description="torque saturation"),
    Parameter("q_cutoff_hz", "Real", paper.Q_CUTOFF_HZ, "Hz", 0.0, 1e5, True,
              description="Q-filter cut-off, below the Nyquist frequency 1/(2 Ts)"),
    Parameter("q_order", "Integer", 3, min=1, max=8, description="Q-filter denominator order"),
    Parameter("q_rel_degree", "Integer", 2, min=0, max=8,
              description="Q-filter continuous relative degree (discrete relative degree must be >= 1)"),
    Parameter("q_discretization", "choice", "zoh", choices=Q_METHODS, description="Q-filter discretisation"),
    Parameter("allowance", "choice", "dc", choices=ALLOWANCE_FORMS[1:],
              description="allowance-filter form in gacpp mode"),
    Parameter("alpha0", "Real", -1.0, "1", -10.0, 10.0, description="static gain of the paper's allowance filter"),
    Parameter("switching", "choice", "serial", choices=SWITCHING, description="block switching of the hybrid modes"),
    Parameter("nominal", "choice", "mean", choices=PHASES, description="fixed nominal model of the dob mode"),
    Parameter("feedforward", "Boolean", True, description="hybrid feedforward on (DOB modes)"),
    Parameter("ff_extrapolation", "Integer", 3, min=-1, max=6,
              description="order of the reference extrapolation giving the feedforward its 2-sample preview "
                          "(-1: none)"),
    Parameter("J_stance", "Real", _ST["J"][0], "kg.m2", 0.0, 100.0, True, tunable=True,
              description="nominal stance inertia (settable between steps)"),
    Parameter("B_stance", "Real", _ST["B"][0], "N.m.s/rad", 0.0, 1e5, True, tunable=True,
              description="nominal stance damping (settable between steps)"),
    Parameter("J_swing", "Real", _SW["J"][0], "kg.m2", 0.0, 100.0, True, tunable=True,
              description="nominal swing inertia (settable between steps)"),
    Parameter("B_swing", "Real", _SW["B"][0], "N.m.s/rad", 0.0, 1e5, True, tunable=True,
              description="nominal swing damping (settable between steps)"),
    Parameter("ff_preview", "Boolean", True,
              description="use theta_ref_preview when the master sets it before the first step"),
    Parameter("dither_amplitude", "Real", 0.0, "N.m", 0.0, 1e4,
              description="pseudo-random binary torque added for identification (0: off)"),
    Parameter("dither_hold", "Integer", 1, min=1, max=1_000_000, description="samples each dither level is held"),
    Parameter("dither_seed", "Integer", 1, min=1, max=PRBS_MAX,
              description="start of the dither's 31-bit shift register"),
    Parameter("loop_delay", "Integer", 0, min=0, max=MAX_LOOP_DELAY,
              description="transport delay of the loop in samples, designed for: the DOB's nominal model is "
                          "z^-d Gn and the feedforward previews d samples further (1: a Jacobi master)"),
    Parameter("adapt", "Boolean", False,
              description="adapt the nominal phase models (J, B) online (modes hybrid and gacpp)"),
    Parameter("adapt_delay", "Integer", 1, min=0, max=MAX_LOOP_DELAY,
              description="samples from a torque command to the torque acting on the knee, for the estimator "
                          "(walkon plant: 1; ideal: 0; a Jacobi master adds 1)"),
    Parameter("adapt_interval", "Integer", 200, min=1, max=1_000_000,
              description="rows of a phase between two checks of its estimate (mid-phase)"),
    Parameter("adapt_min_rows", "Integer", 100, min=3, max=1_000_000,
              description="rows a phase's estimator needs before its first update"),
    Parameter("adapt_min_excitation", "Real", 1e-6, "1", 0.0, 1.0,
              description="least determinant of the regressors' correlation matrix for an update"),
    Parameter("adapt_max_rel_se", "Real", 0.25, "1", 0.0, 10.0, True,
              description="largest relative standard error of an estimate used for an update (the online errors "
                          "are about sqrt(1 + adapt_forgetting) times the true spread: 0.25 acts like 0.18)"),
    Parameter("adapt_min_factor", "Real", 0.2, "1", 0.0, 1.0, True,
              description="lower bound of a nominal J or B, times its initial value"),
    Parameter("adapt_max_factor", "Real", 5.0, "1", 1.0, 1000.0,
              description="upper bound of a nominal J or B, times its initial value"),
    Parameter("adapt_rate_up", "Real", 1.25, "1", 1.0, 100.0,
              description="largest factor by which one update raises a nominal J or B"),
    Parameter("adapt_rate_down", "Real", 2.5, "1", 1.0, 100.0,
              description="largest factor by which one update lowers a nominal J or B"),
    Parameter("adapt_b_margin", "Real", 0.9, "1", 0.0, 10.0, True,
              description="nominal B = this times the estimated B (below 1: the side of the loop's margin)"),
    Parameter("adapt_J", "Boolean", True,
              description="update J too (at checks where B holds), not only B"),
    Parameter("adapt_forgetting", "Real", 0.9995, "1", 0.9, 1.0,
              description="forgetting factor of the estimators (memory about 1/(1 - it) rows)"),
    Parameter("adapt_mgl_stance", "Real", paper.gravity_torque("stance"), "N.m", 0.0, 1e4,
              description="m g l of the stance gravity term of the estimator (eq. 3)"),
    Parameter("adapt_mgl_swing", "Real", paper.gravity_torque("swing"), "N.m", 0.0, 1e4,
              description="m g l of the swing gravity term of the estimator (eq. 3)"),
)

#: The rows by name.
BY_NAME = MappingProxyType({p.name: p for p in PARAMETERS})

#: The text-valued choices, in the order of their integer codes (an FMU exposes them as Integer
#: parameters: code ``i`` means ``CHOICES[name][i]``).
CHOICES = MappingProxyType({p.name: p.choices for p in PARAMETERS if p.kind == "choice"})



def format_value(p: Parameter, value: Any) -> str:
    """``value`` as the FMUs write it in a refusal: a Real's repr as a float, an Integer's as an int."""
    try:
        if p.kind == "Real" and isinstance(value, numbers.Real) and not isinstance(value, bool):
            return repr(float(value))
        if p.kind == "Integer" and isinstance(value, numbers.Integral) and not isinstance(value, bool):
            return repr(int(value))
    except (TypeError, ValueError, OverflowError):
        pass
    return repr(value)


def refusal(name: str, value: Any) -> str | None:
    """Why parameter ``name`` cannot take ``value`` (None: it can); KeyError for an unknown name."""
    return BY_NAME[name].refusal(value)


def check_value(name: str, value: Any) -> None:
    """Raise ValueError ``parameter 'name' = value refused: reason`` when ``value`` is refused."""
    p = BY_NAME[name]
    reason = p.refusal(value)
    if reason:
        raise ValueError(f"parameter {name!r} = {format_value(p, value)} refused: {reason}")


def _unit_text(p: Parameter) -> str:
    return "" if p.unit in (None, "1") else f" [{p.unit}]"


def config_docstring() -> str:
    """ControllerConfig's numpydoc docstring, from the table."""
    lines = ["Parameters of the controller (SI units), one field per row of", "``gacpp.core.parameters.PARAMETERS``.",
             "", "Attributes", "----------"]
    for p in PARAMETERS:
        kind = {"choice": "{" + ", ".join(f'"{c}"' for c in p.choices) + "}", "Real": "float", "Integer": "int",
                "Boolean": "bool"}[p.kind]
        lines.append(f"{p.name} : {kind}")
        tun = ", tunable" if p.tunable else ""
        bounds = "" if p.kind in ("choice", "Boolean") else f" {p.bounds_text()}"
        lines.append(f"    {p.description[0].upper()}{p.description[1:]}{_unit_text(p)}{bounds}; "
                     f"default {p.default!r}{tun}.")
    return "\n".join(lines) + "\n"


def markdown_table() -> str:
    """The table as Markdown: name, kind, default, unit, bounds (or codes), variability, description."""
    lines = ["| name | kind | default | unit | bounds or codes | variability | description |",
             "|---|---|---|---|---|---|---|"]
    for p in PARAMETERS:
        default = str(p.default).lower() if p.kind == "Boolean" else p.default
        lines.append(f"| `{p.name}` | {p.kind} | {default} | {p.unit or ''} | {p.bounds_text()} | "
                     f"{'tunable' if p.tunable else 'fixed'} | {p.description} |")
    return "\n".join(lines) + "\n"
