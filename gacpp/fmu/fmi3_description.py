"""The FMI 3.0 model description of a C FMU, made from its FMI 2.0 one (:mod:`gacpp.fmu.native`).

The FMI 3.0 FMUs of ``fmu_src/native`` are built from the same model files as the FMI 2.0 ones,
and their model descriptions from the FMI 2.0 descriptions, so the two cannot drift:

* the same variables in the same order with the same value references, descriptions, causality,
  variability, initial, start, unit, min and max; Real becomes ``Float64``, Integer ``Int32``,
  Boolean ``Boolean``;
* an Integer parameter whose description lists its choices, ``(0 = pd, 1 = dob, ...)``, becomes
  an ``Enumeration`` of an ``EnumerationType`` named ``<variable>_choice`` whose items are those
  choices (read and written with fmi3GetInt64/fmi3SetInt64, as FMI 3.0 wants);
* the independent variable FMI 3.0 asks for, ``time`` (Float64, unit s), with the value reference
  after the model's last (the layer answers it: the current communication point);
* the unit definitions, log categories and DefaultExperiment; the ModelStructure's Outputs and
  InitialUnknowns with their dependencies, by value reference instead of index;
* ``CoSimulation``: the FMI 2.0 capabilities under their FMI 3.0 names, no event mode, no
  intermediate update, no early return; a model with a step-size parameter (the controller's
  ``Ts``) declares ``fixedInternalStepSize`` = that parameter's start value and
  ``canHandleVariableCommunicationStepSize = false``.

:func:`type_flags_header` writes ``fmi3_types.h``, the C table that tells the FMI 3.0 layer
which Integer variables are Enumerations; :func:`build_description` the FMI 3.0 form of the
source FMU's file list, ``sources/buildDescription.xml``.
"""

from __future__ import annotations

import copy
import re
import xml.etree.ElementTree as ET

from gacpp.errors import FmuBuildError

__all__ = ["fmi3_description", "choices_of", "enumerations", "type_flags_header", "build_description",
           "TYPE_FLAGS_NAME", "BUILD_DESCRIPTION_NAME", "TIME_NAME"]

TYPE_FLAGS_NAME = "fmi3_types.h"
TIME_NAME = "time"
"""The FMI 3.0 independent variable; its value reference follows the model's variables."""
BUILD_DESCRIPTION_NAME = "buildDescription.xml"

_TYPES = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean"}
_VARIABLE_ATTRS = ("name", "valueReference", "description", "causality", "variability", "initial")
_TYPE_ATTRS = ("declaredType", "quantity", "unit", "displayUnit", "relativeQuantity", "min", "max", "nominal",
               "unbounded", "start")
_CHOICES = re.compile(r"\((\s*-?\d+\s*=\s*[A-Za-z_][A-Za-z0-9_]*(?:\s*,\s*-?\d+\s*=\s*[A-Za-z_][A-Za-z0-9_]*)+)\s*\)")
_CS_FMI3 = {  # FMI 2.0 name: FMI 3.0 name of the capabilities the framework has
    "needsExecutionTool": "needsExecutionTool",
    "canBeInstantiatedOnlyOncePerProcess": "canBeInstantiatedOnlyOncePerProcess",
    "canGetAndSetFMUstate": "canGetAndSetFMUState",
    "canSerializeFMUstate": "canSerializeFMUState",
    "canHandleVariableCommunicationStepSize": "canHandleVariableCommunicationStepSize",
    "maxOutputDerivativeOrder": "maxOutputDerivativeOrder"}
_CS_NONE = {"providesDirectionalDerivatives": "false", "providesAdjointDerivatives": "false",
            "providesPerElementDependencies": "false", "providesIntermediateUpdate": "false",
            "mightReturnEarlyFromDoStep": "false", "canReturnEarlyAfterIntermediateUpdate": "false",
            "hasEventMode": "false", "providesEvaluateDiscreteStates": "false"}


def choices_of(sv: ET.Element) -> list[tuple[str, int]] | None:
    """``[(name, value)]`` of an Integer parameter whose description lists its choices, else None."""
    if sv.find("Integer") is None or sv.get("causality") != "parameter":
        return None
    m = _CHOICES.search(sv.get("description", ""))
    if m is None:
        return None
    items = []
    for part in m.group(1).split(","):
        value, name = (s.strip() for s in part.split("="))
        items.append((name, int(value)))
    return items


def enumerations(root2: ET.Element) -> dict[str, list[tuple[str, int]]]:
    """``{variable: [(item, value)]}`` of the FMI 2.0 description's choice parameters."""
    out = {}
    for sv in root2.find("ModelVariables"):
        items = choices_of(sv)
        if items is not None:
            out[sv.get("name")] = items
    return out


def _copy_attrs(src: ET.Element, dst: ET.Element, names) -> None:
    for key in names:
        if src.get(key) is not None:
            dst.set(key, src.get(key))


def _co_simulation(cs2: ET.Element, step_size: float | None) -> ET.Element:
    cs = ET.Element("CoSimulation", {"modelIdentifier": cs2.get("modelIdentifier")})
    for old, new in _CS_FMI3.items():
        if cs2.get(old) is not None:
            cs.set(new, cs2.get(old))
    if step_size is not None:
        cs.set("canHandleVariableCommunicationStepSize", "false")
        cs.set("fixedInternalStepSize", repr(step_size))
    for key, value in _CS_NONE.items():
        cs.set(key, value)
    return cs


def _variable(sv: ET.Element, choices: dict[str, list[tuple[str, int]]]) -> ET.Element:
    name, typed = sv.get("name"), sv[0]
    if typed.tag not in _TYPES:
        raise FmuBuildError(f"variable {name!r} of type {typed.tag} has no FMI 3.0 form in fmu_src/native")
    tag = "Enumeration" if name in choices else _TYPES[typed.tag]
    v = ET.Element(tag)
    _copy_attrs(sv, v, _VARIABLE_ATTRS)
    if name in choices:
        v.set("declaredType", f"{name}_choice")
        start = typed.get("start")
        if start is not None and int(start) not in {value for _, value in choices[name]}:
            raise FmuBuildError(f"the start value {start} of {name!r} is not one of its choices {choices[name]}")
    _copy_attrs(typed, v, _TYPE_ATTRS)
    return v


def _structure(root2: ET.Element) -> ET.Element:
    """The FMI 3.0 ModelStructure: FMI 2.0's indices (1-based) become value references."""
    vrs = [sv.get("valueReference") for sv in root2.find("ModelVariables")]
    out = ET.Element("ModelStructure")
    structure = root2.find("ModelStructure")
    for group, tag in (("Outputs", "Output"), ("InitialUnknowns", "InitialUnknown")):
        element = structure.find(group) if structure is not None else None
        for unknown in element if element is not None else []:
            u = ET.SubElement(out, tag, {"valueReference": vrs[int(unknown.get("index")) - 1]})
            deps = unknown.get("dependencies")
            if deps is not None:
                u.set("dependencies", " ".join(vrs[int(d) - 1] for d in deps.split()))
            if unknown.get("dependenciesKind") is not None:
                u.set("dependenciesKind", unknown.get("dependenciesKind"))
    return out


def fmi3_description(root2: ET.Element, *, step_size_parameter: str | None = None, generation_tool: str = "",
                     token: str | None = None) -> ET.Element:
    """The FMI 3.0 model description of the FMI 2.0 description ``root2`` (see the module
    docstring). ``step_size_parameter``: the Real parameter every step size must equal (its start
    value becomes ``fixedInternalStepSize``); ``token``: the instantiationToken (default: the
    FMI 2.0 guid)."""
    root = ET.Element("fmiModelDescription", {"fmiVersion": "3.0", "modelName": root2.get("modelName"),
                                              "instantiationToken": token or root2.get("guid")})
    _copy_attrs(root2, root, ("description", "author", "version", "copyright", "license"))
    root.set("generationTool", generation_tool or root2.get("generationTool", ""))
    root.set("variableNamingConvention", root2.get("variableNamingConvention", "flat"))
    step_size = None
    variables2 = root2.find("ModelVariables")
    if step_size_parameter is not None:
        sv = next((sv for sv in variables2 if sv.get("name") == step_size_parameter), None)
        if sv is None or sv.find("Real") is None or sv.find("Real").get("start") is None:
            raise FmuBuildError(f"the step-size parameter {step_size_parameter!r} is not a Real with a start value")
        step_size = float(sv.find("Real").get("start"))
    root.append(_co_simulation(root2.find("CoSimulation"), step_size))
    if any(sv.get("name") == TIME_NAME for sv in variables2):
        raise FmuBuildError(f"a variable is named {TIME_NAME!r}, the name of the FMI 3.0 independent variable")
    units = copy.deepcopy(root2.find("UnitDefinitions"))
    if units is None:
        units = ET.Element("UnitDefinitions")
    if not any(u.get("name") == "s" for u in units):
        ET.SubElement(ET.SubElement(units, "Unit", {"name": "s"}), "BaseUnit", {"s": "1"})
    root.append(units)
    choices = enumerations(root2)
    if choices:
        types = ET.SubElement(root, "TypeDefinitions")
        for name, items in choices.items():
            et = ET.SubElement(types, "EnumerationType", {"name": f"{name}_choice"})
            for item, value in items:
                ET.SubElement(et, "Item", {"name": item, "value": str(value)})
    categories = copy.deepcopy(root2.find("LogCategories"))
    if categories is not None:
        for cat in categories:
            if cat.get("description"):
                cat.set("description", cat.get("description").replace("fmi2", "fmi3"))
        root.append(categories)
    if root2.find("DefaultExperiment") is not None:
        root.append(copy.deepcopy(root2.find("DefaultExperiment")))
    variables = ET.SubElement(root, "ModelVariables")
    ET.SubElement(variables, "Float64", {"name": TIME_NAME, "valueReference": str(len(variables2)),
                                         "description": "simulation time (the communication point)",
                                         "causality": "independent", "variability": "continuous", "unit": "s"})
    for sv in variables2:
        variables.append(_variable(sv, choices))
    root.append(_structure(root2))
    ET.indent(root, space="  ")
    return root


def type_flags_header(root2: ET.Element) -> str:
    """``fmi3_types.h``: one flag per variable of the FMI 2.0 description (by value reference),
    1 where the FMI 3.0 description makes an Integer an Enumeration."""
    variables = list(root2.find("ModelVariables"))
    flags = ["0"] * len(variables)
    for sv in variables:
        if choices_of(sv) is not None:
            flags[int(sv.get("valueReference"))] = "1"
    rows = [", ".join(flags[i:i + 32]) for i in range(0, len(flags), 32)]
    return "\n".join([
        f"/* {TYPE_FLAGS_NAME}: which Integer variables of {root2.get('modelName')} are FMI 3.0 Enumerations",
        " * (read and written with fmi3GetInt64/fmi3SetInt64), by value reference; generated by",
        " * gacpp/fmu/fmi3_description.py with the FMI 3.0 model description. Do not edit. */",
        f"#define CS_N_TYPE_FLAGS {len(flags)}u",
        f"#define CS_TIME_VR {len(flags)}u /* the independent variable '{TIME_NAME}' */",
        "static const unsigned char CS_ENUMERATION[CS_N_TYPE_FLAGS] = {",
        *(f"    {row}," for row in rows), "};", ""])


def build_description(model_identifier: str, source: str) -> bytes:
    """``sources/buildDescription.xml``: the one C99 file of the source FMU, linked with libm."""
    root = ET.Element("fmiBuildDescription", {"fmiVersion": "3.0"})
    config = ET.SubElement(root, "BuildConfiguration", {"modelIdentifier": model_identifier})
    files = ET.SubElement(config, "SourceFileSet", {"language": "C99"})
    ET.SubElement(files, "SourceFile", {"name": source})
    ET.SubElement(config, "Library", {"name": "m"})
    ET.indent(root, space="  ")
    return (ET.tostring(root, encoding="unicode", xml_declaration=True) + "\n").encode("utf-8")
