"""The model description and documentation of a pythonfmu FMU, completed for FMI 2.0.

pythonfmu 0.7.0 leaves out what the role contract (``docs/interface.md``) requires and fmpy checks:
:func:`finalize_model_description` adds ``UnitDefinitions`` with SI base-unit exponents and a
``unit`` on every Real parameter, input and output, ``ModelStructure/InitialUnknowns``, a
``DefaultExperiment``, a new model name, GUID and generation date; it is idempotent.
:func:`fmu_readme` writes an FMU's documentation (the slave's docstring and a table of its
variables), and :func:`readme_entries` its ``documentation/`` files.
"""

from __future__ import annotations

import ast
import html
import math
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence, Union

from gacpp.cosim.roles import variable_unit
from gacpp.errors import FmuBuildError, MissingFileError

__all__ = ["SI_UNITS", "finalize_model_description", "fmu_readme", "readme_entries"]


SI_UNITS: dict[str, dict[str, float]] = {
    # name: BaseUnit attributes (exponents of kg, m, s, A, K, mol, cd, rad; factor, offset)
    "1": {},
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "rad/s2": {"rad": 1, "s": -2},
    "deg": {"rad": 1, "factor": math.pi / 180.0},
    "s": {"s": 1},
    "Hz": {"s": -1},
    "kg": {"kg": 1},
    "m": {"m": 1},
    "m/s": {"m": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2},
    "N": {"kg": 1, "m": 1, "s": -2},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "N.m/rad": {"kg": 1, "m": 2, "s": -2, "rad": -1},
    "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1},
    "kg.m2": {"kg": 1, "m": 2},
    "W": {"kg": 1, "m": 2, "s": -3},
    "V": {"kg": 1, "m": 2, "s": -3, "A": -1},
    "A": {"A": 1},
}
"""Units the build knows, with their SI base-unit exponents (extend with ``unit_definitions``)."""
_BASE_UNIT_KEYS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad", "factor", "offset")
_ROOT_ORDER = ("ModelExchange", "CoSimulation", "UnitDefinitions", "TypeDefinitions", "LogCategories",
               "DefaultExperiment", "VendorAnnotations", "ModelVariables", "ModelStructure")
_KEEP = object()


def _insert_ordered(root: ET.Element, element: ET.Element) -> None:
    rank = _ROOT_ORDER.index(element.tag)
    pos = 0
    for i, child in enumerate(list(root)):
        if child.tag in _ROOT_ORDER and _ROOT_ORDER.index(child.tag) < rank:
            pos = i + 1
    root.insert(pos, element)


def _num(value: float) -> str:
    return str(int(value)) if float(value).is_integer() and abs(value) < 1e15 else repr(float(value))


def _default_experiment_attrs(default_experiment: Any) -> dict[str, str]:
    if isinstance(default_experiment, Mapping):
        items = dict(default_experiment)
    else:  # pythonfmu.DefaultExperiment or any object with these attributes
        items = {k: getattr(default_experiment, k, None)
                 for k in ("start_time", "stop_time", "step_size", "tolerance")}
    names = {"start_time": "startTime", "stop_time": "stopTime", "step_size": "stepSize",
             "tolerance": "tolerance", "startTime": "startTime", "stopTime": "stopTime",
             "stepSize": "stepSize"}
    attrs: dict[str, str] = {}
    for key, value in items.items():
        if key not in names:
            raise FmuBuildError(f"default_experiment: unknown key {key!r} (use start_time, stop_time, "
                                "step_size, tolerance)")
        if value is None:
            continue
        value = float(value)
        if not math.isfinite(value):
            raise FmuBuildError(f"default_experiment: {key} = {value!r} is not finite")
        attrs[names[key]] = repr(value)
    if "stepSize" in attrs and float(attrs["stepSize"]) <= 0:
        raise FmuBuildError(f"default_experiment: step_size = {attrs['stepSize']} must be > 0")
    if "startTime" in attrs and "stopTime" in attrs and float(attrs["stopTime"]) <= float(attrs["startTime"]):
        raise FmuBuildError("default_experiment: stop_time must be > start_time")
    return attrs


def finalize_model_description(
    xml: bytes,
    *,
    units: Optional[Mapping[str, str]] = None,
    default_experiment: Any = None,
    model_name: Optional[str] = None,
    unit_definitions: Optional[Mapping[str, Mapping[str, float]]] = None,
    require_units: bool = True,
    guid: Any = _KEEP,
    generation_date: Any = _KEEP,
) -> bytes:
    """Complete a pythonfmu modelDescription.xml (FMI 2.0); idempotent.

    Parameters
    ----------
    xml
        The model description as bytes.
    units
        ``{variable name: unit}`` for Real variables; must agree with units already declared.
    default_experiment
        Mapping with start_time/stop_time/step_size/tolerance (or a pythonfmu DefaultExperiment);
        replaces the DefaultExperiment element.
    model_name
        New modelName and modelIdentifier (a C identifier).
    unit_definitions
        Extra units ``{name: {"kg": 1, "m": 2, ...}}`` beside :data:`SI_UNITS`.
    require_units
        Refuse Real parameters, inputs and outputs without a unit (use ``"1"`` when dimensionless).
    guid, generation_date
        New values for these attributes; ``None`` removes generationDateAndTime.
    """
    root = _parse(xml)
    if model_name is not None:
        _rename(root, model_name)
    mv = root.find("ModelVariables")
    svs = [] if mv is None else mv.findall("ScalarVariable")
    _set_units(svs, units or {})
    _unit_definitions(root, svs, unit_definitions or {}, require_units)
    if default_experiment is not None:
        attrs = _default_experiment_attrs(default_experiment)
        for old in root.findall("DefaultExperiment"):
            root.remove(old)
        _insert_ordered(root, ET.Element("DefaultExperiment", attrs))
    _model_structure(root, svs)
    if guid is not _KEEP:
        root.set("guid", str(guid))
    if generation_date is not _KEEP:
        if generation_date is None:
            root.attrib.pop("generationDateAndTime", None)
        else:
            root.set("generationDateAndTime", str(generation_date))

    ET.indent(root, space="  ")
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True) + b"\n"


def _parse(xml: bytes) -> ET.Element:
    """The root of an FMI 2.0 model description, or a build error saying why it is not one."""
    try:
        root = ET.fromstring(xml)
    except ET.ParseError as exc:
        raise FmuBuildError(f"modelDescription.xml is not well-formed XML: {exc}") from None
    if root.tag != "fmiModelDescription" or root.get("fmiVersion") != "2.0":
        raise FmuBuildError("modelDescription.xml is not an FMI 2.0 model description")
    return root


def _rename(root: ET.Element, model_name: str) -> None:
    """The modelName and every modelIdentifier set to ``model_name`` (an ASCII C identifier)."""
    if not model_name.isidentifier() or not model_name.isascii():
        raise FmuBuildError(f"model_name {model_name!r} must be an ASCII C identifier")
    root.set("modelName", model_name)
    for tag in ("ModelExchange", "CoSimulation"):
        for el in root.findall(tag):
            el.set("modelIdentifier", model_name)


def _set_units(svs: list[ET.Element], units: Mapping[str, str]) -> None:
    """The ``unit`` of the Real variables named in ``units``; one already declared must agree."""
    by_name = {sv.get("name"): sv for sv in svs}
    for name, unit in units.items():
        sv = by_name.get(name)
        if sv is None:
            raise FmuBuildError(f"units: the model has no variable {name!r} (variables: {sorted(by_name)})")
        el = sv[0]
        if el.tag != "Real":
            raise FmuBuildError(f"units: variable {name!r} is a {el.tag}; only Real variables carry a unit")
        current = el.get("unit")
        if current is not None and current != unit:
            raise FmuBuildError(f"units: variable {name!r} declares unit {current!r}, the build asked for {unit!r}")
        el.set("unit", unit)


def _unit_definitions(root: ET.Element, svs: list[ET.Element], extra: Mapping[str, Mapping[str, float]],
                      require_units: bool) -> None:
    """``UnitDefinitions`` of every unit the variables use, with its SI base-unit exponents
    (:data:`SI_UNITS` and ``extra``); refuses an unknown unit and, with ``require_units``, a Real
    parameter, input or output without a unit."""
    table = {**SI_UNITS, **{k: dict(v) for k, v in extra.items()}}
    used = sorted({el.get("unit") for sv in svs for el in sv if el.get("unit") is not None})
    unknown = [u for u in used if u not in table]
    if unknown:
        raise FmuBuildError(f"unknown unit(s) {unknown}: known are {sorted(table)}; "
                            "pass unit_definitions={name: {'kg': 1, 'm': 2, ...}}")
    if require_units:
        missing = [sv.get("name") for sv in svs
                   if sv[0].tag == "Real" and sv[0].get("unit") is None
                   and sv.get("causality") in ("parameter", "calculatedParameter", "input", "output")]
        if missing:
            raise FmuBuildError(f"Real variables without a unit: {missing}; declare unit= in the slave "
                                "(\"1\" when dimensionless) or pass units={name: unit}")

    for old in root.findall("UnitDefinitions"):
        root.remove(old)
    if used:
        node = ET.Element("UnitDefinitions")
        for name in used:
            unit_el = ET.SubElement(node, "Unit", {"name": name})
            spec = table[name]
            bad = set(spec) - set(_BASE_UNIT_KEYS)
            if bad:
                raise FmuBuildError(f"unit {name!r}: unknown BaseUnit attribute(s) {sorted(bad)}")
            ET.SubElement(unit_el, "BaseUnit", {k: _num(spec[k]) for k in _BASE_UNIT_KEYS if k in spec})
        _insert_ordered(root, node)


def _initial_of(sv: ET.Element) -> str:
    """A variable's ``initial``, as declared or FMI 2.0's default for its causality and variability."""
    if sv.get("initial"):
        return sv.get("initial")
    if sv.get("causality") == "output":
        return "exact" if sv.get("variability") == "constant" else "calculated"
    return "calculated" if sv.get("causality") == "calculatedParameter" else "exact"


def _model_structure(root: ET.Element, svs: list[ET.Element]) -> None:
    """``ModelStructure`` with ``Outputs`` listing every output and ``InitialUnknowns`` every
    output computed at initialisation and every calculated parameter; an ``InitialUnknowns``
    already there must list exactly those."""
    structure = root.find("ModelStructure")
    if structure is None:
        structure = ET.Element("ModelStructure")
        _insert_ordered(root, structure)
    index = {sv.get("name"): i + 1 for i, sv in enumerate(svs)}
    outputs = [sv for sv in svs if sv.get("causality") == "output"]
    out_node = structure.find("Outputs")
    listed = set() if out_node is None else {int(u.get("index")) for u in out_node.findall("Unknown")}
    if listed != {index[sv.get("name")] for sv in outputs}:
        if out_node is not None:
            structure.remove(out_node)
        if outputs:
            out_node = ET.Element("Outputs")
            for sv in outputs:
                ET.SubElement(out_node, "Unknown", {"index": str(index[sv.get("name")])})
            structure.insert(0, out_node)

    expected = sorted(index[sv.get("name")] for sv in svs
                      if (sv.get("causality") == "output" and _initial_of(sv) in ("approx", "calculated"))
                      or sv.get("causality") == "calculatedParameter")
    iu_node = structure.find("InitialUnknowns")
    if iu_node is not None:
        present = sorted(int(u.get("index")) for u in iu_node.findall("Unknown"))
        if present != expected:
            raise FmuBuildError(f"ModelStructure/InitialUnknowns lists indices {present}, expected {expected}")
    elif expected:
        iu_node = ET.SubElement(structure, "InitialUnknowns")
        for i in expected:
            ET.SubElement(iu_node, "Unknown", {"index": str(i)})


def readme_entries(readme: Union[str, Path, None], title: str) -> dict[str, bytes]:
    if readme is None:
        return {}
    if isinstance(readme, Path):
        if not readme.is_file():
            raise MissingFileError(f"readme not found: {readme}")
        text = readme.read_text(encoding="utf-8")
        name = readme.name
    else:
        text, name = str(readme), "readme.md"
    page = (
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
        f"<title>{html.escape(title)}</title>\n</head>\n<body>\n"
        f"<h1>{html.escape(title)}</h1>\n<pre>{html.escape(text)}</pre>\n</body>\n</html>\n"
    )
    return {"documentation/index.html": page.encode("utf-8"), f"documentation/{name}": text.encode("utf-8")}


def fmu_readme(script: Path, md, notes: Sequence[str] = ()) -> str:
    """Markdown documentation of an FMU: the first paragraph and body of the slave script's
    docstring, ``notes``, and one table per causality of every variable with type, unit, start
    and description (``md`` is fmpy's model description of the built FMU)."""
    doc = ast.get_docstring(ast.parse(script.read_text(encoding="utf-8"))) or ""
    title, _, body = doc.partition("\n")
    lines = [f"# {md.modelName}", "", title.strip(), "", body.strip(), ""]
    lines += [*notes, *([""] if notes else [])]
    lines.append(f"FMI {md.fmiVersion} co-simulation, GUID `{md.guid}`, generated by gacpp.")
    if md.defaultExperiment is not None:
        de = md.defaultExperiment
        lines += ["", f"Default experiment: start {de.startTime}, stop {de.stopTime}, step size {de.stepSize} s."]
    for causality, heading in (("input", "Inputs"), ("output", "Outputs"), ("parameter", "Parameters")):
        vs = [v for v in md.modelVariables if v.causality == causality]
        if not vs:
            continue
        lines += ["", f"## {heading}", "", "| name | type | unit | start | description |", "|---|---|---|---|---|"]
        for v in vs:
            start = "" if v.start is None else v.start
            lines.append(f"| `{v.name}` | {v.type} | {variable_unit(v) or ''} | {start} | {v.description or ''} |")
    return "\n".join(lines) + "\n"
