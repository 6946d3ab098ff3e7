"""Start values baked into a copy of a project FMU: what ``gacpp package`` does to a system's
parameters, so that the packaged FMUs' own start values are the system's.

An SSP carries parameters as a parameter set, and a tool may skip it (Ecos applies one only when
it is named on its command line); fmpy's container sets its components' parameters itself. So
the packaged system does not depend on either: :func:`bake_start_values` writes a copy of the FMU
whose model description gives the new start values and whose ``resources/`` holds
:data:`START_VALUES`, a ``name = value`` line per parameter, which the project's FMUs apply when
they are instantiated or reset (``fmu_src/base/slave.py`` for the pythonfmu FMUs,
``fmu_src/native`` for the C FMUs). An FMU made elsewhere holds its start values in its binary:
:func:`can_bake` is False for it, and its parameters stay in the SSP's parameter set.
"""

from __future__ import annotations

import math
import zipfile
from pathlib import Path
from typing import Any, Mapping
from xml.etree import ElementTree as ET

from gacpp.cosim.params import coerce_variable
from gacpp.errors import PackagingError
from gacpp.files import replacing

__all__ = ["START_VALUES", "can_bake", "bake_start_values", "start_values_text"]

#: the resource the project's FMUs read their baked start values from (fmu_src/base/slave.py
#: START_VALUES names the same file; tests/test_packaging.py holds the two equal)
START_VALUES = "gacpp_start_values.txt"

#: a file that marks a project FMU that reads START_VALUES: the pythonfmu slave base, or the C
#: framework's marker in the FMU's one source file
_PYTHON_MARK = "resources/gacpp/fmu_src/base/slave.py"
_C_MARK = b"gacpp_start_values.txt"


def can_bake(fmu: str | Path) -> bool:
    """Whether the FMU applies :data:`START_VALUES` (a project FMU)."""
    with zipfile.ZipFile(fmu) as z:
        names = set(z.namelist())
        if _PYTHON_MARK in names:
            return True
        return any(n.startswith("sources/") and n.endswith(".c") and _C_MARK in z.read(n) for n in names)


def _literal(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"{value!r} is not a start value")
        return repr(value)
    return str(int(value))


def start_values_text(values: Mapping[str, Any]) -> str:
    """The :data:`START_VALUES` file of ``values`` (typed: bool, int, float)."""
    lines = ["# start values baked by gacpp package: name = value"]
    lines += [f"{name} = {_literal(value)}" for name, value in values.items()]
    return "\n".join(lines) + "\n"


def bake_start_values(fmu: str | Path, values: Mapping[str, Any], out: str | Path) -> Path:
    """Write ``out``: a copy of the project FMU ``fmu`` whose parameters ``values`` (``{name:
    value}``, text or typed) start at those values. PackagingError when the FMU cannot take them
    (an FMU made elsewhere; a name that is not a parameter; a String parameter)."""
    fmu, out = Path(fmu), Path(out)
    if not can_bake(fmu):
        raise PackagingError(f"{fmu.name} holds its start values in its binary: they cannot be changed in a copy "
                             "(give them in the SSP's parameter set, which not every tool applies)")
    with zipfile.ZipFile(fmu) as z:
        entries = {info.filename: z.read(info) for info in z.infolist() if not info.is_dir()}
    root = ET.fromstring(entries["modelDescription.xml"])
    variables = root.find("ModelVariables")
    # FMI 2.0: ScalarVariable elements; FMI 3.0: one element per type (Float64, Int32, ...)
    by_name = {el.get("name"): el for el in (list(variables) if variables is not None else []) if el.get("name")}
    typed = {}
    for name, value in values.items():
        el = by_name.get(name)
        if el is None or el.get("causality") != "parameter":
            raise PackagingError(f"{fmu.name} has no parameter {name!r} to bake")
        kind_el = el[0] if el.tag == "ScalarVariable" else el
        kind = kind_el.tag if el.tag == "ScalarVariable" else _FMI3_KIND.get(el.tag, el.tag)
        if kind not in ("Real", "Integer", "Boolean", "Enumeration"):
            raise PackagingError(f"{fmu.name}: {name} is a {kind} parameter; only numbers and Booleans are baked")
        var = _Var(kind if kind != "Enumeration" else "Integer", el.get("description"))
        typed[name] = coerce_variable(var, value, name)
        for bound, outside in (("min", lambda x, b: x < b), ("max", lambda x, b: x > b)):
            limit = kind_el.get(bound)
            if limit is not None and not isinstance(typed[name], bool) and outside(typed[name], float(limit)):
                raise PackagingError(f"{fmu.name}: {name} = {typed[name]!r} refused: "
                                     f"{'below the minimum' if bound == 'min' else 'above the maximum'} {limit}")
        kind_el.set("start", _literal(typed[name]))
    entries["modelDescription.xml"] = ET.tostring(root, encoding="utf-8", xml_declaration=True)
    entries[f"resources/{START_VALUES}"] = start_values_text(typed).encode("utf-8")
    out.parent.mkdir(parents=True, exist_ok=True)
    with replacing(out) as part, zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in entries.items():
            z.writestr(name, data)
    return out


_FMI3_KIND = {"Float64": "Real", "Int32": "Integer", "Boolean": "Boolean", "Enumeration": "Enumeration"}


class _Var:
    """What :func:`gacpp.cosim.params.coerce_variable` reads of a variable."""

    def __init__(self, type_: str, description: str | None):
        self.type, self.description, self.declaredType = type_, description, None
