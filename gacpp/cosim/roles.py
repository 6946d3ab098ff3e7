"""The roles of the walking loop and their contract (docs/interface.md).

:data:`ROLES` are the three roles in the master order of the contract; :data:`DEFAULT_MODELS`
names the project FMU that fills each by default (the FMU file is ``<model>.fmu``);
:data:`ROLE_CONTRACT` lists the variables an FMU must have to fill a role and
:data:`OPTIONAL_CONTRACT` those it may have. The loop connects roles by contract name, an input
fed by the output of the same name: :data:`CONNECTIONS` are those links, derived from the
contract. Which FMU variable stands for a contract name, and in which unit, is the binding's
(:mod:`gacpp.cosim.binding`); a :class:`Mismatch` names a variable, what is expected and what
was found.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from gacpp.errors import ContractError

__all__ = ["ROLES", "DEFAULT_MODELS", "NATIVE_MODELS", "FMU_SETS", "ROLE_CONTRACT", "OPTIONAL_CONTRACT", "CONNECTIONS",
           "ContractVariable", "Mismatch",
           "ContractError", "connections_of", "default_fmus", "variable_unit"]

#: the roles, in the master order of the contract (pattern, controller, plant)
ROLES = ("pattern", "controller", "plant")

#: role -> model name of the project FMU that fills it by default (file ``<model>.fmu``): the
#: pythonfmu FMUs, which run the code of record
DEFAULT_MODELS = {"pattern": "GaitPattern", "controller": "GacppController", "plant": "ExoKneePlant"}

#: role -> the project's C FMU of the same contract and numbers (no Python at run time)
NATIVE_MODELS = {"pattern": "GaitPatternC", "controller": "GacppControllerC", "plant": "ExoKneePlantC"}

#: the project's FMU sets by name (a sweep spec's ``fmus = "native"``; the all-native packaged system)
FMU_SETS = {"python": DEFAULT_MODELS, "native": NATIVE_MODELS}


@dataclass(frozen=True)
class ContractVariable:
    name: str
    causality: str
    type: str
    unit: str | None
    meaning: str


#: Required variables of each role (docs/interface.md, "Roles").
ROLE_CONTRACT: dict[str, tuple[ContractVariable, ...]] = {
    "pattern": (
        ContractVariable("theta_ref", "output", "Real", "rad", "planned knee angle"),
        ContractVariable("stance", "output", "Boolean", None, "true while the leg carries the body"),
    ),
    "controller": (
        ContractVariable("theta_ref", "input", "Real", "rad", "planned knee angle"),
        ContractVariable("theta", "input", "Real", "rad", "measured knee angle"),
        ContractVariable("stance", "input", "Boolean", None, "gait phase used to switch models"),
        ContractVariable("tau", "output", "Real", "N.m", "joint torque command"),
    ),
    "plant": (
        ContractVariable("tau", "input", "Real", "N.m", "torque command, held over the step"),
        ContractVariable("theta", "output", "Real", "rad", "measured knee angle (after the sensor model)"),
        ContractVariable("omega", "output", "Real", "rad/s", "knee angular velocity"),
    ),
}


#: Variables a role may have (docs/interface.md, "Optional variables"): connected and checked when
#: present. A plant without ``stance`` decides its phase itself.
OPTIONAL_CONTRACT: dict[str, tuple[ContractVariable, ...]] = {
    "pattern": (ContractVariable("theta_ref_preview", "output", "Real", "rad",
                                 "planned knee angle two samples ahead"),),
    "controller": (ContractVariable("theta_ref_preview", "input", "Real", "rad",
                                    "reference preview of the feedforward (extrapolated when not connected)"),),
    "plant": (ContractVariable("stance", "input", "Boolean", None, "load side: body (stance) or free shank (swing)"),),
}


@dataclass(frozen=True)
class Mismatch:
    role: str
    variable: str
    expected: str
    found: str

    def __str__(self) -> str:
        return f"{self.role} role, variable '{self.variable}': expected {self.expected}; found {self.found}"


def variable_unit(var) -> str | None:
    """Unit of a model variable: its own ``unit`` or the unit of its declared type."""
    unit = getattr(var, "unit", None)
    if unit:
        return unit
    dt = getattr(var, "declaredType", None)
    if dt is not None and getattr(dt, "unit", None):
        return dt.unit
    return None


def _connections() -> tuple[tuple[str, str, str, str], ...]:
    def every(role):
        return ROLE_CONTRACT[role] + OPTIONAL_CONTRACT[role]

    outputs = {cv.name: role for role in ROLES for cv in every(role) if cv.causality == "output"}
    return tuple((outputs[cv.name], cv.name, role, cv.name)
                 for role in ROLES for cv in every(role) if cv.causality == "input")


#: ``(source role, output, destination role, input)`` by contract name: every input of the
#: contract (required or optional), fed by the output of the same name; a link whose either end
#: is optional and absent is left out
CONNECTIONS = _connections()


def connections_of(mds: dict) -> list[tuple[str, str, str, str]]:
    """The links of the FMUs ``{role: model description}`` by the master's rule: every input of
    a role fed by the output of the same name and type of another role (the first in
    :data:`ROLES` order that has one); the contract's :data:`CONNECTIONS` and the optional
    ``theta_ref_preview`` when both sides have it, and any other same-named pair."""
    outputs: dict[tuple[str, str], str] = {}
    for role in ROLES:
        for v in mds[role].modelVariables:
            if v.causality == "output":
                outputs.setdefault((v.name, v.type), role)
    links = []
    for role in ROLES:
        for v in mds[role].modelVariables:
            src = outputs.get((v.name, v.type)) if v.causality == "input" else None
            if src is not None and src != role:
                links.append((src, v.name, role, v.name))
    return links


def default_fmus(build_dir: str | Path) -> dict[str, Path]:
    """``{role: build_dir/<model>.fmu}`` of the project FMUs (whether they exist or not)."""
    return {role: Path(build_dir) / f"{model}.fmu" for role, model in DEFAULT_MODELS.items()}
