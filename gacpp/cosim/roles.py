"""The roles of the walking loop and their contract (shared/design/interface.md).

:data:`ROLES` are the three roles in the master order of the contract; :data:`DEFAULT_MODELS`
names the project FMU that fills each by default (the FMU file is ``<model>.fmu``);
:data:`ROLE_CONTRACT` lists the variables an FMU must have to fill a role. An orchestrator
connects roles by variable name, an input fed by the output of the same name:
:data:`CONNECTIONS` are those links, derived from the contract. :func:`check_role` compares a
model description with the contract and returns one :class:`Mismatch` per problem, each naming
the variable, what is expected and what was found.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from gacpp.errors import ContractError

__all__ = ["ROLES", "DEFAULT_MODELS", "ROLE_CONTRACT", "OPTIONAL_CONTRACT", "CONNECTIONS", "ContractVariable", "Mismatch",
           "ContractError", "check_role", "connections_of", "default_fmus", "variable_unit"]

#: the roles, in the master order of the contract (pattern, controller, plant)
ROLES = ("pattern", "controller", "plant")

#: role -> model name of the project FMU that fills it by default (file ``<model>.fmu``)
DEFAULT_MODELS = {"pattern": "GaitPattern", "controller": "GacppController", "plant": "ExoKneePlant"}


@dataclass(frozen=True)
class ContractVariable:
    name: str
    causality: str
    type: str
    unit: str | None
    meaning: str


#: Required variables of each role (interface.md, "Roles and their required variables").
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
        ContractVariable("stance", "input", "Boolean", None, "load side: body (stance) or free shank (swing)"),
        ContractVariable("theta", "output", "Real", "rad", "measured knee angle (after the sensor model)"),
        ContractVariable("omega", "output", "Real", "rad/s", "knee angular velocity"),
    ),
}


#: Variables a role may have (interface.md, "Optional"): used when present, checked when present.
OPTIONAL_CONTRACT: dict[str, tuple[ContractVariable, ...]] = {
    "pattern": (ContractVariable("theta_ref_preview", "output", "Real", "rad", "planned knee angle two samples ahead"),),
    "controller": (ContractVariable("theta_ref_preview", "input", "Real", "rad",
                                    "reference preview of the feedforward (extrapolated when not connected)"),),
    "plant": (),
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


def _describe(cv: ContractVariable) -> str:
    unit = f", unit {cv.unit}" if cv.unit else ""
    return f"causality {cv.causality}, type {cv.type}{unit}"


def check_role(md, role: str) -> list[Mismatch]:
    """Compare the model description ``md`` (``fmpy.read_model_description``) with ``role``."""
    if role not in ROLE_CONTRACT:
        raise ValueError(f"role must be one of {tuple(ROLE_CONTRACT)}, got {role!r}")
    problems: list[Mismatch] = []
    if not str(getattr(md, "fmiVersion", "")).startswith("2."):
        problems.append(Mismatch(role, "(model)", "FMI 2.0", f"FMI {md.fmiVersion}"))
    if getattr(md, "coSimulation", None) is None:
        problems.append(Mismatch(role, "(model)", "a co-simulation interface", "model exchange only"))
    by_name = {v.name: v for v in md.modelVariables}
    for cv in ROLE_CONTRACT[role] + OPTIONAL_CONTRACT[role]:
        v = by_name.get(cv.name)
        if v is None:
            if cv in ROLE_CONTRACT[role]:
                problems.append(Mismatch(role, cv.name, _describe(cv), "no such variable"))
            continue
        unit = variable_unit(v)
        bad = v.causality != cv.causality or v.type != cv.type or (cv.unit is not None and unit != cv.unit)
        if bad:
            found = f"causality {v.causality}, type {v.type}"
            if cv.unit is not None:
                found += f", unit {unit}" if unit else ", no unit"
            problems.append(Mismatch(role, cv.name, _describe(cv), found))
    return problems


def _connections() -> tuple[tuple[str, str, str, str], ...]:
    outputs = {cv.name: role for role in ROLES for cv in ROLE_CONTRACT[role] if cv.causality == "output"}
    return tuple((outputs[cv.name], cv.name, role, cv.name)
                 for role in ROLES for cv in ROLE_CONTRACT[role] if cv.causality == "input")


#: ``(source role, output, destination role, input)``: every input of the contract, fed by the
#: output of the same name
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
