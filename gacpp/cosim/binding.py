"""Binding a role to an FMU: which variable stands for each contract variable, in which unit, and
how the FMU is stepped.

A role is a contract, not a naming rule (docs/interface.md). :func:`bind_role` takes a model
description (FMI 2.0 or 3.0, co-simulation or Model Exchange), the role, an optional map
``{contract name: FMU variable}`` and the loop's communication step, and returns a
:class:`Binding`:

* a :class:`Port` per contract variable found: the FMU variable, and the :class:`Conversion`
  from its unit to the contract's, read from the FMU's UnitDefinitions (``deg`` -> ``rad`` with
  factor 0.0174533; a unit of another base unit is refused, naming both);
* ``problems``: each reason the FMU cannot fill the role (a :class:`~gacpp.cosim.roles.Mismatch`
  naming the variable, what was expected and what was found, with the FMU's variables that could
  stand for a missing one);
* ``notes``: what the host does that the user should know (a conversion, sub-steps, an optional
  input left unconnected, Model Exchange integration);
* ``interface`` (``cs`` or ``me``) and ``substeps``: a co-simulation FMU that can only step at a
  smaller fixed step is stepped ``substeps`` times per communication step (read from its
  DefaultExperiment and ``canHandleVariableCommunicationStepSize``, or given).

A conversion maps the FMU's value ``x`` to the contract's as ``factor * x + offset`` (FMI's
BaseUnit: the value in SI), and a contract value ``y`` to the FMU's as ``(y - offset) / factor``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping

from gacpp.cosim.params import parse_float, parse_int
from gacpp.cosim.roles import (
    CONNECTIONS,
    OPTIONAL_CONTRACT,
    ROLE_CONTRACT,
    ROLES,
    ContractVariable,
    Mismatch,
    variable_unit,
)

__all__ = ["Conversion", "Port", "Binding", "bind_role", "check_role", "links_of", "kind_of", "candidates",
           "host_options", "conversion_between", "HOST_OPTIONS", "MAX_SUBSTEPS", "MAX_RTOL", "SOLVERS", "parse_map",
           "SI_UNITS"]

#: exponents of the SI base units (FMI's BaseUnit attributes, in their order)
_DIMENSIONS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")

#: the contract's units as exponents of the SI base units
SI_UNITS: dict[str, dict[str, int]] = {
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "s": {"s": 1},
}

#: options of the host, set like parameters (``--set plant.substeps=2``) on an FMU that has no
#: parameter of that name: how many steps per communication step, which interface of an FMU
#: that has both, and the Model Exchange solver (cvode, or a fixed-step method) and its settings
HOST_OPTIONS = ("substeps", "interface", "solver", "solver_step", "rtol")

#: the most sub-steps per communication step (each doStep ends in bounded time)
MAX_SUBSTEPS = 10_000

#: the Model Exchange host's integration methods: CVode (variable step, BDF) and classic RK4 at a
#: fixed step (``solver_step``)
SOLVERS = ("cvode", "rk4")

#: the largest relative tolerance CVode is given (``rtol``)
MAX_RTOL = 0.1

_KINDS = {"Real": "Real", "Float64": "Real", "Integer": "Integer", "Int32": "Integer", "Enumeration": "Integer",
          "Boolean": "Boolean", "String": "String"}


def kind_of(var) -> str:
    """The contract's type of an FMU variable: ``Real`` (FMI 3.0 Float64), ``Integer`` (FMI 3.0
    Int32; enumerations), ``Boolean``, ``String``, or its own type (FMI 3.0 Float32, Int64, ...:
    nothing the loop exchanges)."""
    return _KINDS.get(var.type, var.type)


@dataclass(frozen=True)
class Conversion:
    """``contract = factor * fmu + offset`` (``unit``: the FMU's unit)."""

    unit: str
    factor: float = 1.0
    offset: float = 0.0

    def to_contract(self, value: float) -> float:
        return self.factor * value + self.offset

    def to_fmu(self, value: float) -> float:
        return (value - self.offset) / self.factor

    def __str__(self) -> str:
        off = f", offset {self.offset:g}" if self.offset else ""
        return f"{self.unit} (factor {self.factor:g}{off})"


@dataclass(frozen=True)
class Port:
    """A contract variable bound to a variable of the FMU."""

    contract: ContractVariable
    variable: object                     # fmpy's ModelVariable
    conversion: Conversion | None = None  # None: the contract's unit already

    @property
    def name(self) -> str:
        return self.contract.name


@dataclass
class Binding:
    """How one FMU fills one role (see the module docstring)."""

    role: str
    md: object
    ports: dict[str, Port] = field(default_factory=dict)
    problems: list[Mismatch] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    interface: str = "cs"
    substeps: int = 1
    fmi: int = 2
    suggested: dict[str, str] = field(default_factory=dict)  # contract name -> the one candidate
    options: dict = field(default_factory=dict)  # the host options given, typed (see host_options)

    @property
    def ok(self) -> bool:
        return not self.problems

    def variable_of(self, contract_name: str) -> str | None:
        port = self.ports.get(contract_name)
        return port.variable.name if port is not None else None

    def contract_name_of(self, variable_name: str) -> str | None:
        """The contract name bound to the FMU variable ``variable_name``, or None."""
        return next((p.name for p in self.ports.values() if p.variable.name == variable_name), None)


def parse_map(items, *, roles=None) -> dict[str, dict[str, str]]:
    """``{role: {contract name: FMU variable}}`` from ``ROLE.CONTRACT_NAME=FMU_VARIABLE`` strings
    (the ``--map`` option) or from a ``{role: {name: variable}}`` table (a sweep spec's ``map``);
    ValueError naming the item otherwise."""
    roles = tuple(roles or ROLE_CONTRACT)
    out: dict[str, dict[str, str]] = {r: {} for r in roles}
    if isinstance(items, Mapping):
        for role, table in items.items():
            if role not in roles:
                raise ValueError(f"map: role {role!r} is not one of {roles}")
            if not isinstance(table, Mapping):
                raise ValueError(f"map.{role}: expected a table of contract name = FMU variable")
            for name, variable in table.items():
                _check_map_entry(role, str(name), variable, f"map.{role}.{name}")
                out[role][str(name)] = str(variable)
        return out
    for text in items or ():
        if "=" not in text or "." not in text.split("=", 1)[0]:
            raise ValueError(f"--map {text!r}: expected ROLE.CONTRACT_NAME=FMU_VARIABLE, e.g. plant.theta=inertia.phi")
        lhs, variable = text.split("=", 1)
        role, name = (part.strip() for part in lhs.split(".", 1))
        if role not in roles:
            raise ValueError(f"--map {text!r}: role {role!r} is not one of {roles}")
        _check_map_entry(role, name, variable.strip(), f"--map {text!r}")
        given = out[role].get(name)
        if given is not None and given != variable.strip():
            raise ValueError(f"--map {role}.{name}={given} and --map {role}.{name}={variable.strip()}: two variables "
                             f"for {role}.{name}; give one")
        out[role][name] = variable.strip()
    return out


def _check_map_entry(role: str, name: str, variable, where: str) -> None:
    known = [cv.name for cv in ROLE_CONTRACT[role] + OPTIONAL_CONTRACT[role]]
    if name not in known:
        raise ValueError(f"{where}: {name!r} is not a contract variable of the {role} role (known: {', '.join(known)})")
    if not isinstance(variable, str) or not variable.strip():
        raise ValueError(f"{where}: expected the name of a variable of the FMU")


def _base_of(md, unit: str):
    """``(exponents, factor, offset)`` of ``unit`` from the FMU's UnitDefinitions, or a reason."""
    definition = next((u for u in getattr(md, "unitDefinitions", None) or () if u.name == unit), None)
    if definition is None:
        return f"unit {unit}, which has no entry in the FMU's UnitDefinitions, so it cannot be converted"
    base = definition.baseUnit
    if base is None:
        return f"unit {unit}, which has no BaseUnit in the FMU's UnitDefinitions, so it cannot be converted"
    exponents = {d: int(getattr(base, d, 0) or 0) for d in _DIMENSIONS}
    factor = float(getattr(base, "factor", 1.0) if getattr(base, "factor", None) is not None else 1.0)
    offset = float(getattr(base, "offset", 0.0) or 0.0)
    if not (math.isfinite(factor) and factor != 0.0 and math.isfinite(offset)):
        return f"unit {unit}, whose factor {factor!r} and offset {offset!r} convert nothing"
    return exponents, factor, offset


def _dims_text(exponents: Mapping[str, int]) -> str:
    parts = [d if e == 1 else f"{d}{e}" for d in _DIMENSIONS if (e := exponents.get(d, 0))]
    return ".".join(parts) or "1"


def conversion_between(md, fmu_unit: str | None, contract_unit: str) -> tuple[Conversion | None, str | None]:
    """``(conversion, note)`` from ``fmu_unit`` to ``contract_unit``, or ``(None, reason)`` when it
    cannot be converted. A conversion of None with no reason is the identity."""
    if fmu_unit is None:
        return None, f"declares no unit: taken to be in {contract_unit}"
    if fmu_unit == contract_unit:
        return None, None
    found = _base_of(md, fmu_unit)
    if isinstance(found, str):
        return None, found
    exponents, factor, offset = found
    want = {d: SI_UNITS[contract_unit].get(d, 0) for d in _DIMENSIONS}
    if exponents != want:
        # SI counts the radian as dimensionless: a unit that leaves it out is taken as the same
        angle_free = {**exponents, "rad": want["rad"]}
        if exponents["rad"] != 0 or angle_free != want:
            return None, (f"unit {fmu_unit} (base {_dims_text(exponents)}), which cannot be converted to "
                          f"{contract_unit} (base {_dims_text(want)})")
    return Conversion(fmu_unit, factor, offset), None


def candidates(md, cv: ContractVariable, *, limit: int = 8) -> list[str]:
    """FMU variables that could stand for ``cv``: same causality (an output may also be a local
    variable, which FMI lets a host read) and type, and a unit convertible to the contract's;
    outputs before locals, each as ``name (causality, unit)``."""
    allowed = (cv.causality, "local") if cv.causality == "output" else (cv.causality,)
    found = []
    for v in md.modelVariables:
        if v.causality not in allowed or kind_of(v) != cv.type:
            continue
        unit = variable_unit(v)
        if cv.unit is not None and unit is not None and conversion_between(md, unit, cv.unit)[0] is None \
                and unit != cv.unit:
            continue
        found.append((allowed.index(v.causality), v.name, unit))
    found.sort(key=lambda item: item[0])
    return [f"{name} ({allowed[rank]}{', ' + unit if unit else ''})" for rank, name, unit in found[:limit]]


def _describe(cv: ContractVariable) -> str:
    unit = f", unit {cv.unit}" if cv.unit else ""
    return f"causality {cv.causality}, type {cv.type}{unit}"


def host_options(role: str, options: Mapping | None) -> dict:
    """The host options of :data:`HOST_OPTIONS` in ``options`` (text, as ``--set`` gives them, or
    typed), typed and checked: ``substeps`` an integer from 1 to :data:`MAX_SUBSTEPS`,
    ``interface`` cs or me, ``solver`` one of :data:`SOLVERS`, ``solver_step`` [s] a finite number
    > 0, ``rtol`` in (0, :data:`MAX_RTOL`]. ValueError naming ``ROLE.OPTION``, the value and what is
    expected otherwise; the other entries of ``options`` are left out."""
    out: dict = {}
    for name, value in (options or {}).items():
        if value is not None and name in HOST_OPTIONS:
            out[name] = _host_option(f"{role}.{name}", name, value)
    if out.get("solver") == "rk4" and "solver_step" not in out:
        raise ValueError(f"{role}.solver='rk4' needs {role}.solver_step (the fixed step in s, e.g. 1e-5)")
    return out


def _host_option(where: str, name: str, value):
    """One host option typed, or ValueError naming ``where``, the value and what is expected."""
    if name in ("interface", "solver"):
        choices = ("cs", "me") if name == "interface" else SOLVERS
        text = value.strip().lower() if isinstance(value, str) else None
        if text not in choices:
            raise ValueError(f"{where}={value!r}: expected one of {', '.join(choices)}")
        return text
    if name == "substeps":
        expected, parse, within = f"an integer from 1 to {MAX_SUBSTEPS}", parse_int, (1, MAX_SUBSTEPS)
    elif name == "rtol":
        expected, parse, within = f"a relative tolerance in (0, {MAX_RTOL:g}]", parse_float, (0.0, MAX_RTOL)
    else:  # solver_step
        expected, parse, within = "a number of seconds > 0", parse_float, (0.0, math.inf)
    try:
        number = parse(value, where)
    except ValueError:
        number = None
    low, high = within
    if number is None or not (low <= number <= high if name == "substeps" else low < number <= high):
        raise ValueError(f"{where}={value!r}: expected {expected}")
    return number


def _interface(md, role: str, options: Mapping, binding: Binding) -> None:
    wanted = options.get("interface")
    cs, me = getattr(md, "coSimulation", None), getattr(md, "modelExchange", None)
    if wanted == "me" and me is None:
        binding.problems.append(Mismatch(role, "(model)", "a Model Exchange interface (interface=me)",
                                         "co-simulation only"))
    elif wanted == "cs" and cs is None:
        binding.problems.append(Mismatch(role, "(model)", "a co-simulation interface (interface=cs)",
                                         "Model Exchange only"))
    elif cs is None and me is None:
        binding.problems.append(Mismatch(role, "(model)", "a co-simulation or Model Exchange interface", "neither"))
    binding.interface = wanted or ("cs" if cs is not None else "me")
    if binding.interface == "me" and role != "plant":
        binding.problems.append(Mismatch(role, "(model)", "a co-simulation interface (only a plant may be Model "
                                         "Exchange: the host integrates it)", "Model Exchange only"))
    elif binding.interface == "me" and me is not None and binding.fmi == 3:
        binding.problems.append(Mismatch(role, "(model)", "a co-simulation interface (the host integrates FMI 2.0 "
                                         "Model Exchange FMUs only; an FMI 3.0 FMU needs a co-simulation interface)",
                                         "FMI 3.0, " + ("Model Exchange only" if cs is None else "interface=me")))
    elif binding.interface == "me" and me is not None:
        step = options.get("solver_step")
        solver = f"rk4, step {step:g} s" if step is not None else (options.get("solver") or "cvode")
        binding.notes.append(f"Model Exchange: integrated by the host between communication points ({solver}), "
                             "the inputs held")


def _substeps(md, role: str, step_size: float | None, options: Mapping, binding: Binding) -> None:
    k = options.get("substeps")
    if k is not None:
        binding.substeps = k
        if k > 1:
            binding.notes.append(f"stepped {k} times per communication step (substeps = {k})")
        return
    cs = getattr(md, "coSimulation", None)
    if binding.interface != "cs" or cs is None or step_size is None or role == "controller":
        return
    de = getattr(md, "defaultExperiment", None)
    own = float(de.stepSize) if de is not None and de.stepSize not in (None, "") else None
    fixed = getattr(cs, "fixedInternalStepSize", None)
    if cs.canHandleVariableCommunicationStepSize or own is None:
        return
    own = float(fixed) if fixed else own
    if math.isclose(own, step_size, rel_tol=1e-9):
        return
    k = round(step_size / own)
    if k < 1 or k > MAX_SUBSTEPS or not math.isclose(k * own, step_size, rel_tol=1e-9):
        binding.problems.append(Mismatch(
            role, "(step)", f"a whole number of steps per communication step of {step_size:g} s",
            f"it steps at {own:g} s only (canHandleVariableCommunicationStepSize=false); no whole number of its "
            f"steps makes {step_size:g} s (set {role}.substeps=K to force one)"))
        return
    binding.substeps = k
    binding.notes.append(f"steps at {own:g} s only: stepped {k} times per communication step of {step_size:g} s")


def _bind_port(md, role: str, cv: ContractVariable, name: str, mapped: bool, by_name: dict, binding: Binding,
               required: bool) -> None:
    v = by_name.get(name)
    if v is None:
        if not required and not mapped:
            if cv.causality == "input":
                found = candidates(md, cv)
                what = ("the plant decides its phase itself" if (role, cv.name) == ("plant", "stance")
                        else "not connected")
                names = [f.split(" (")[0] for f in found]
                hint = ""
                if len(names) == 1:
                    hint = f"; if {names[0]} is it, map it (--map {role}.{cv.name}={names[0]})"
                    binding.suggested[cv.name] = names[0]
                elif names:
                    hint = f"; if one of {', '.join(names)} is it, map it (--map {role}.{cv.name}=NAME)"
                binding.notes.append(f"no {cv.name} input: {what}{hint}")
            return
        found = candidates(md, cv)
        what = f"mapped to {name!r}: no such variable" if mapped else "no such variable"
        hint = f"; candidates: {', '.join(found)}" if found else "; no variable of the FMU could stand for it"
        same = [f.split(" (")[0] for f in found if f.split(" (")[1].startswith(cv.causality)]
        if len(same) == 1:  # one variable of the same causality: the map to try
            binding.suggested[cv.name] = same[0]
            hint += f" (--map {role}.{cv.name}={same[0]})"
        binding.problems.append(Mismatch(role, cv.name, _describe(cv), what + hint))
        return
    allowed = (cv.causality, "local") if cv.causality == "output" else (cv.causality,)
    unit = variable_unit(v)
    label = f"'{name}'" if name != cv.name else ""
    if v.causality not in allowed or kind_of(v) != cv.type:
        found = f"{label + ': ' if label else ''}causality {v.causality}, type {v.type}"
        if cv.unit is not None:
            found += f", unit {unit}" if unit else ", no unit"
        binding.problems.append(Mismatch(role, cv.name, _describe(cv), found))
        return
    conversion = None
    if cv.unit is not None:
        conversion, note = conversion_between(md, unit, cv.unit)
        if conversion is None and note is not None and unit is not None:
            binding.problems.append(Mismatch(role, cv.name, _describe(cv), f"{label + ': ' if label else ''}{note}"))
            return
        if note is not None:
            binding.notes.append(f"{cv.name}{' = ' + name if label else ''}: {note}")
        if conversion is not None:
            binding.notes.append(f"{cv.name}{' = ' + name if label else ''}: converted from {conversion} to {cv.unit}")
    if v.causality == "local":
        binding.notes.append(f"{cv.name} = {name}: a local variable of the FMU, read as an output")
    binding.ports[cv.name] = Port(cv, v, conversion)


def bind_role(md, role: str, mapping: Mapping[str, str] | None = None, *, step_size: float | None = None,
              options: Mapping | None = None) -> Binding:
    """How the FMU of model description ``md`` fills ``role`` (see the module docstring).

    ``mapping``: ``{contract name: FMU variable}``; ``step_size``: the loop's communication step
    [s] (for sub-steps); ``options``: the host options of :data:`HOST_OPTIONS` given for it."""
    if role not in ROLE_CONTRACT:
        raise ValueError(f"role must be one of {tuple(ROLE_CONTRACT)}, got {role!r}")
    mapping = dict(mapping or {})
    for name in mapping:
        _check_map_entry(role, name, mapping[name], f"map {role}.{name}")
    options = host_options(role, options)
    version = str(getattr(md, "fmiVersion", ""))
    binding = Binding(role, md, fmi=3 if version.startswith("3.") else 2, options=options)
    if not (version.startswith("2.") or version.startswith("3.")):
        binding.problems.append(Mismatch(role, "(model)", "FMI 2.0 or 3.0", f"FMI {version}"))
    _interface(md, role, options, binding)
    by_name = {v.name: v for v in md.modelVariables}
    for cv in ROLE_CONTRACT[role]:
        _bind_port(md, role, cv, mapping.get(cv.name, cv.name), cv.name in mapping, by_name, binding, True)
    for cv in OPTIONAL_CONTRACT[role]:
        _bind_port(md, role, cv, mapping.get(cv.name, cv.name), cv.name in mapping, by_name, binding, False)
    _shared_variables(role, mapping, binding)
    _substeps(md, role, step_size, options, binding)
    bound = {p.variable.name for p in binding.ports.values()} | set(binding.suggested.values())
    for v in md.modelVariables:
        if v.causality == "input" and v.name not in bound:
            binding.notes.append(f"input '{v.name}' is not part of the {role} role: it keeps its start value, unless "
                                 "another role has an output of the same name and type that is not part of its role")
    return binding


def _shared_variables(role: str, mapping: Mapping[str, str], binding: Binding) -> None:
    """A Mismatch for each FMU variable that stands for two contract variables (the loop would
    feed one input from two outputs, or read one output as two): naming the maps that do it."""
    by_variable: dict[str, list[str]] = {}
    for port in binding.ports.values():
        by_variable.setdefault(port.variable.name, []).append(port.name)
    for variable, names in by_variable.items():
        if len(names) < 2:
            continue
        how = [f"--map {role}.{n}={variable}" if n in mapping else f"{n} by its own name" for n in names]
        binding.problems.append(Mismatch(
            role, names[-1], "an FMU variable of its own",
            f"'{variable}', bound to {' and '.join(names)} ({', '.join(how)}): map each to its own variable"))


def check_role(md, role: str, mapping: Mapping[str, str] | None = None, **kw) -> list[Mismatch]:
    """The reasons the FMU of ``md`` cannot fill ``role`` (empty when it can)."""
    return bind_role(md, role, mapping, **kw).problems


def links_of(bindings: Mapping[str, Binding]) -> list[tuple[str, str, str, str]]:
    """``(source role, FMU output, destination role, FMU input)`` of the loop: every input port
    fed by the output port of the same contract name (:data:`gacpp.cosim.roles.CONNECTIONS`),
    when both are bound; then every other input fed by an output of the same name and type of
    another role (the first in ROLES order), among the variables no port binds."""
    links = []
    for src, out, dst, inp in CONNECTIONS:
        sp, dp = bindings[src].ports.get(out), bindings[dst].ports.get(inp)
        if sp is not None and dp is not None:
            links.append((src, sp.variable.name, dst, dp.variable.name))
    bound = {(role, p.variable.name) for role, b in bindings.items() for p in b.ports.values()}
    outputs: dict[tuple[str, str], str] = {}
    for role in ROLES:
        for v in bindings[role].md.modelVariables:
            if v.causality == "output" and (role, v.name) not in bound:
                outputs.setdefault((v.name, kind_of(v)), role)
    for role in ROLES:
        for v in bindings[role].md.modelVariables:
            if v.causality != "input" or (role, v.name) in bound:
                continue
            src = outputs.get((v.name, kind_of(v)))
            if src is not None and src != role:
                links.append((src, v.name, role, v.name))
    return links
