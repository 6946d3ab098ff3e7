"""The project's C FMUs: one small co-simulation framework, one model file per FMU, FMI 2.0 and 3.0.

``fmu_src/native/`` holds the framework (``cs_core.h``, ``cs_core.c``: the model API and the
shared core; ``fmi2_layer.*`` and ``fmi3_layer.*``: the FMI functions of each version over it)
and a folder per model with its model file and readme (the Reference-FMUs layout;
``fmu_src/native/README.md``). :data:`NATIVE_FMUS` lists the models and :func:`build_native`
builds any of them the same way, as an FMI 2.0 or an FMI 3.0 co-simulation FMU:

* the model description: the folder's ``modelDescription.xml`` template, or, for a model that
  takes the contract of a pythonfmu FMU (``mirrors``), that FMU's model description with its
  ``drop`` variables left out, so the two cannot drift. The C variable table is then generated
  from the same description into ``<source stem>_vars.h`` (struct ``Vars``, ``VR_<name>``,
  ``VARIABLES``, ``STEP_SIZE_VR``), with the refusals min/max cannot say read from the
  description's annotations (``<Refuse check="positive"/>``) and from the slave script's syntax
  tree, never imported (validators, safe outputs, the step-size parameter);
  the model file lists the variables it implements (``cs-variables:``) and a different table is
  refused. The FMI 3.0 description is made from the FMI 2.0 one
  (:mod:`gacpp.fmu.fmi3_description`);
* ``cs_facts.h`` (:func:`facts_header`): the numbers whose one home is in Python, as C
  constants: the step tolerances of ``fmu_src/base/slave.py`` (read from its syntax tree) and the
  paper's Table 2, g and torque limit (:mod:`gacpp.core.paper`); a template's ``@CS_...@``
  placeholders take the same values, so the XML start values and the C defaults agree;
* the layer's header, ``cs_facts.h``, the core's header, the generated table, the model file,
  the core and the layer as one translation unit, compiled against the FMI headers of the
  installed fmpy (``fmpy/c-code``, never copied) and shipped as ``sources/<model file>``: a source
  FMU whose one file compiles by itself. It is compiled for linux64 with the machine's C
  compiler and, when ``x86_64-w64-mingw32-gcc`` is on PATH, for win64 (``binaries/win64`` in
  FMI 2.0, ``binaries/x86_64-windows`` in FMI 3.0), the two compiles running side by side;
* a GUID (FMI 3.0: instantiationToken) derived from the description and the sources (UUID-5)
  replaces ``@GUID@`` in both, so the binary refuses any other, and two builds of the same
  sources are byte-identical.

Without a C compiler, fmpy's headers or Linux, the build logs why and returns None: the caller
skips the FMU. A compile error or a description that ``fmpy validate`` rejects raises
:class:`gacpp.errors.FmuBuildError`; a half-written FMU never appears.

    from gacpp.fmu.native import NATIVE_FMUS, build_native
    fmu = build_native(NATIVE_FMUS[0], "build")                       # build/ExoKneeIdealC.fmu
    ctl = build_native(NATIVE_FMUS[1], "build/fmi3", mirrored="build/GacppController.fmu", fmi_version=3)
"""

from __future__ import annotations

import ast
import hashlib
import logging
import os
import re
import sys
import uuid
import xml.etree.ElementTree as ET
import zipfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from gacpp.core import paper
from gacpp.errors import FmuBuildError
from gacpp.fmu.builder import write_archive
from gacpp.fmu.description import readme_entries
from gacpp.fmu.fmi3_description import (
    BUILD_DESCRIPTION_NAME,
    TYPE_FLAGS_NAME,
    build_description,
    fmi3_description,
    type_flags_header,
)
from gacpp.fmu.sources import fmu_src_file
from gacpp.toolchain import (
    compile_shared_library,
    find_c_compiler,
    find_mingw,
    fmi2_header_dir,
    fmi3_header_dir,
)

__all__ = ["NativeFmu", "NATIVE_FMUS", "FRAMEWORK", "LAYERS", "FMI_VERSIONS", "PLATFORMS", "FACTS_NAME",
           "build_native", "native_spec", "model_dir", "translation_unit", "variables_header", "mirrored_description",
           "compile_flags", "windows_compile_flags", "guid_of", "find_c_compiler", "find_mingw", "facts",
           "facts_header", "fill_facts", "TEMPLATE_NAME"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class NativeFmu:
    """One C FMU of the project: ``fmu_src/native/<model>/<source>`` on the framework."""

    model: str                      # model name, modelIdentifier, folder and file stem
    role: str                       # the role it fills
    source: str                     # its model file
    mirrors: str | None = None      # the pythonfmu FMU whose contract (description, table) it takes
    script: str | None = None       # that FMU's slave script in fmu_src/ (validators, safe outputs)
    drop: tuple[str, ...] = ()      # variables of that FMU it leaves out


NATIVE_FMUS = (
    NativeFmu("ExoKneeIdealC", "plant", "exoknee_ideal.c"),
    NativeFmu("GacppControllerC", "controller", "gacpp_controller.c", "GacppController", "gacpp_controller_fmu.py"),
    NativeFmu("GaitPatternC", "pattern", "gait_pattern.c", "GaitPattern", "gacpp_pattern_fmu.py", ("csv_path",)),
    NativeFmu("ExoKneePlantC", "plant", "exoknee_plant.c", "ExoKneePlant", "gacpp_plant_fmu.py"),
)

#: the core's files in fmu_src/native/: its header before the model, its code after
FRAMEWORK = ("cs_core.h", "cs_core.c")
#: the layer of each FMI version: its header first in the translation unit, its functions last
LAYERS = {2: ("fmi2_layer.h", "fmi2_layer.c"), 3: ("fmi3_layer.h", "fmi3_layer.c")}
FMI_VERSIONS = (2, 3)
#: the binaries' folders of each FMI version
PLATFORMS = {2: {"linux": "linux64", "windows": "win64"}, 3: {"linux": "x86_64-linux", "windows": "x86_64-windows"}}
FACTS_NAME = "cs_facts.h"
TEMPLATE_NAME = "modelDescription.xml"
README_NAME = "README.md"
GUID_PLACEHOLDER = "@GUID@"

# Portable C99; -ffp-contract=off keeps a*b+c from becoming an FMA on targets that have one, so
# the numbers do not depend on the machine's instruction set (and equal the Python design's).
# Hidden visibility: only the FMI functions (the FMI headers declare them with default
# visibility) and what a model marks FMI2_Export are exported. A warning is a failed build.
_CFLAGS = ("-std=c99", "-O2", "-fPIC", "-shared", "-fvisibility=hidden", "-ffp-contract=off", "-Wall", "-Wextra",
           "-Werror")
# The same for win64 with MinGW-w64: the FMI headers mark the exports dllexport; libgcc linked in
# (the DLL needs only KERNEL32 and msvcrt); stripped (MinGW's static runtime brings a symbol table
# three times the code); no link time stamp, so that builds are reproducible.
_WIN_CFLAGS = ("-std=c99", "-O2", "-shared", "-ffp-contract=off", "-Wall", "-Wextra", "-Werror", "-static-libgcc",
               "-s", "-Wl,--no-insert-timestamp")
_LIBS = ("-lm",)
_NAMESPACE = uuid.UUID("0b6f3c1e-9d2a-5c47-8e13-6a5d4b3c2f10")
_C_VALIDATORS = {"positive": "cs_positive", "nonnegative": "cs_nonnegative"}
_C_TYPES = {"Real": ("double", "CS_REAL"), "Integer": ("int", "CS_INTEGER"), "Boolean": ("int", "CS_BOOLEAN")}
_CS_CO_SIMULATION = {  # what the framework provides, for a description taken from a pythonfmu FMU
    "needsExecutionTool": "false", "canInterpolateInputs": "false", "maxOutputDerivativeOrder": "0",
    "canRunAsynchronuously": "false", "canBeInstantiatedOnlyOncePerProcess": "false",
    "canNotUseMemoryManagementFunctions": "false", "canGetAndSetFMUstate": "true", "canSerializeFMUstate": "true",
    "providesDirectionalDerivative": "false"}
#: the step tolerances of the Python slave base, by their names in fmu_src/base/slave.py
_SLAVE_TOLERANCES = {"COMM_POINT_RTOL": "CS_COMM_RTOL", "STEP_SIZE_RTOL": "CS_STEP_SIZE_RTOL"}


def native_spec(model: str) -> NativeFmu:
    """The entry of :data:`NATIVE_FMUS` named ``model`` (KeyError naming the known ones)."""
    for spec in NATIVE_FMUS:
        if spec.model == model:
            return spec
    raise KeyError(f"no native FMU {model!r}; known: {[s.model for s in NATIVE_FMUS]}")


def model_dir(spec: NativeFmu) -> Path:
    """``fmu_src/native/<model>`` (:class:`gacpp.errors.MissingFileError` when it is not there)."""
    fmu_src_file("native", spec.model, spec.source)
    return fmu_src_file("native", spec.model)


def compile_flags() -> list[str]:
    """Flags of the compile command (``cc FLAGS -I<fmpy>/c-code <model>.c -o X.so -lm``)."""
    return list(_CFLAGS)


def windows_compile_flags() -> list[str]:
    """Flags of the win64 compile (``x86_64-w64-mingw32-gcc FLAGS -I<fmpy>/c-code <model>.c -o X.dll -lm``)."""
    return list(_WIN_CFLAGS)


def facts() -> dict[str, float]:
    """The numbers of ``cs_facts.h``: ``{C name: value}`` (see the module docstring)."""
    out: dict[str, float] = {}
    tree = ast.parse(fmu_src_file("base", "slave.py").read_text(encoding="utf-8"))
    for node in tree.body:
        if isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name) \
                and node.targets[0].id in _SLAVE_TOLERANCES:
            out[_SLAVE_TOLERANCES[node.targets[0].id]] = float(ast.literal_eval(node.value))
    missing = sorted(set(_SLAVE_TOLERANCES.values()) - set(out))
    if missing:
        raise FmuBuildError(f"fmu_src/base/slave.py does not define {missing} as plain numbers (module level)")
    for phase, row in paper.TABLE2.items():
        for key in ("J", "B"):
            for column, suffix in ((paper.MEAN, ""), (paper.MAX, "_MAX"), (paper.MIN, "_MIN")):
                out[f"CS_TABLE2_{key}_{phase.upper()}{suffix}"] = float(row[key][column])
        for key in ("m", "l"):
            out[f"CS_TABLE2_{key.upper()}_{phase.upper()}"] = float(row[key])
    out["CS_PAPER_G"] = float(paper.G)
    out["CS_PAPER_TAU_MAX"] = float(paper.TAU_MAX)
    return out


def facts_header() -> str:
    """``cs_facts.h``: :func:`facts` as C constants (each the shortest text of its double)."""
    lines = [f"/* {FACTS_NAME}: numbers of the C FMUs whose one home is in Python, generated by gacpp/fmu/native.py",
             " * at every build: the step tolerances of fmu_src/base/slave.py (COMM_POINT_RTOL, STEP_SIZE_RTOL)",
             " * and the paper's numbers of gacpp/core/paper.py (Table 2: J and B as mean, _MAX, _MIN; m and l;",
             " * g; the torque limit). Do not edit. */",
             "#ifndef GACPP_CS_FACTS_H", "#define GACPP_CS_FACTS_H"]
    lines += [f"#define {name} {_c_number(repr(value))}" for name, value in facts().items()]
    return "\n".join([*lines, "#endif", ""])


def fill_facts(text: str) -> str:
    """``text`` with every ``@CS_...@`` placeholder of a fact replaced by its value; an unknown
    placeholder raises FmuBuildError."""
    values = facts()

    def value(m: re.Match) -> str:
        if m.group(1) not in values:
            raise FmuBuildError(f"unknown placeholder @{m.group(1)}@ (known: {sorted(values)})")
        return repr(values[m.group(1)])
    return re.sub(r"@(CS_[A-Z0-9_]+)@", value, text)


def guid_of(template: str, source: str) -> str:
    """GUID of the FMU built from this description and these sources (placeholders still in)."""
    digest = hashlib.sha256(template.encode("utf-8") + b"\0" + source.encode("utf-8")).hexdigest()
    return str(uuid.uuid5(_NAMESPACE, digest))


# ------------------------------------------------------------------------------------------------
# the model description and the variable table of a model that mirrors a pythonfmu FMU
# ------------------------------------------------------------------------------------------------
def mirrored_description(spec: NativeFmu, python_fmu: str | os.PathLike) -> ET.Element:
    """The model description of ``spec`` made from the pythonfmu FMU's: the same variables (less
    ``spec.drop``, value references renumbered in order), units, DefaultExperiment and log
    categories; the C FMU's name, identifier, capabilities and source file."""
    with zipfile.ZipFile(python_fmu) as zf:
        root = ET.fromstring(zf.read("modelDescription.xml"))
    if root.get("modelName") != spec.mirrors:
        raise FmuBuildError(f"{python_fmu} is the FMU {root.get('modelName')!r}, not {spec.mirrors!r} "
                            f"(whose contract {spec.model} takes)")
    root.set("modelName", spec.model)
    root.set("guid", GUID_PLACEHOLDER)
    root.set("generationTool", "gacpp.fmu.native (fmu_src/native: C on the project's FMI 2.0 framework)")
    root.set("description", f"{root.get('description', spec.mirrors)}; in C, no Python inside")
    root.attrib.pop("generationDateAndTime", None)
    cs = root.find("CoSimulation")
    cs.set("modelIdentifier", spec.model)
    for key, value in _CS_CO_SIMULATION.items():
        cs.set(key, value)
    for child in list(cs):
        cs.remove(child)
    ET.SubElement(ET.SubElement(cs, "SourceFiles"), "File", {"name": spec.source})
    variables = root.find("ModelVariables")
    old = [sv.get("name") for sv in variables]
    unknown = sorted(set(spec.drop) - set(old))
    if unknown:
        raise FmuBuildError(f"{spec.model}: variables to leave out {unknown} are not variables of {spec.mirrors}")
    for sv in list(variables):
        if sv.get("name") in spec.drop:
            variables.remove(sv)
    kept = [sv.get("name") for sv in variables]
    for vr, sv in enumerate(variables):
        sv.set("valueReference", str(vr))
    index = {name: str(kept.index(name) + 1) for name in kept}
    structure = root.find("ModelStructure")
    for group in list(structure) if structure is not None else []:
        for unknown_el in list(group):
            name = old[int(unknown_el.get("index")) - 1]
            if name not in index:
                group.remove(unknown_el)
                continue
            unknown_el.set("index", index[name])
            deps = unknown_el.get("dependencies")
            if deps:
                unknown_el.set("dependencies", " ".join(index[old[int(d) - 1]] for d in deps.split()
                                                        if old[int(d) - 1] in index))
    ET.indent(root, space="  ")
    return root


def _slave_facts(script: Path) -> tuple[dict[str, str], dict[str, float], str | None]:
    """``({variable: validator}, safe_outputs, step_size_parameter)`` of a slave script, read from
    its syntax tree (the script is never imported)."""
    tree = ast.parse(script.read_text(encoding="utf-8"))
    validators: dict[str, str] = {}
    safe: dict[str, float] = {}
    step_size = None
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant):
            for kw in node.keywords:
                if kw.arg == "validator":
                    name = node.args[0].value
                    if not (isinstance(kw.value, ast.Name) and kw.value.id in _C_VALIDATORS):
                        raise FmuBuildError(f"{script.name}: the validator {ast.unparse(kw.value)} of {name!r} has no "
                                            f"C counterpart in fmu_src/native (known: {sorted(_C_VALIDATORS)})")
                    validators[name] = kw.value.id
        elif isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name):
            if node.targets[0].id == "safe_outputs":
                safe = {k: float(v) for k, v in ast.literal_eval(node.value).items()}
            elif node.targets[0].id == "step_size_parameter":
                step_size = ast.literal_eval(node.value)
    return validators, safe, step_size


def _c_number(text: str) -> str:
    value = float(text)
    if value != value or value in (float("inf"), float("-inf")):
        raise FmuBuildError(f"a start, min or max of {text!r} cannot be a C constant")
    return repr(value)


def variables_header(spec: NativeFmu, root: ET.Element, script: Path) -> str:
    """The C variable table of the description ``root`` (see the module docstring)."""
    validators, safe, step_size = _slave_facts(script)
    for sv in root.find("ModelVariables"):  # a validator the description names (FmuSlaveBase.to_xml)
        refuse = sv.find("Annotations/Tool[@name='gacpp']/Refuse")
        if refuse is not None and refuse.get("check") in _C_VALIDATORS:
            validators.setdefault(sv.get("name"), refuse.get("check"))
    names = [sv.get("name") for sv in root.find("ModelVariables")]
    for name in [*validators, *safe, *([step_size] if step_size else [])]:
        if name not in names and name not in spec.drop:
            raise FmuBuildError(f"{script.name}: {name!r} is not a variable of {spec.mirrors}")
    fields, rows, vrs = [], [], []
    for vr, sv in enumerate(root.find("ModelVariables")):
        name, causality, variability = sv.get("name"), sv.get("causality"), sv.get("variability")
        el = sv[0]
        if el.tag not in _C_TYPES or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", name):
            raise FmuBuildError(f"{spec.model}: variable {name!r} of type {el.tag} has no C form in fmu_src/native")
        ctype, code = _C_TYPES[el.tag]
        start = el.get("start")
        if el.tag == "Boolean" and start is not None:
            start = "1" if start == "true" else "0"
        bounds = []
        for key in ("min", "max"):
            bounds.append(("1", _c_number(el.get(key))) if el.get(key) is not None else ("0", "0"))
        check = _C_VALIDATORS[validators[name]] if name in validators else "NULL"
        fields.append(f"    {ctype} {name};")
        vrs.append(f"    VR_{name} = {vr},")
        rows.append(f'    {{"{name}", {code}, CS_{causality.upper()}, CS_{variability.upper()}, '
                    f"offsetof(Vars, {name}), "
                    f"{int(start is not None)}, {_c_number(start) if start is not None else '0'}, "
                    f"{bounds[0][0]}, {bounds[1][0]}, {bounds[0][1]}, {bounds[1][1]}, {check}, "
                    f"{int(name in safe)}, {repr(safe[name]) if name in safe else '0'}}},")
    header = [
        f"/* {Path(spec.source).stem}_vars.h: the variable table of {spec.model}, generated by gacpp.fmu.native from",
        f" * {spec.mirrors}.fmu's model description and fmu_src/{spec.script} (validators, safe outputs,",
        " * step-size parameter). Do not edit: it is made at every build. */",
        "typedef struct {", *fields, "} Vars;", "",
        "enum {", *vrs, f"    N_VARIABLES = {len(names)}", "};", "",
        f"#define STEP_SIZE_VR {'VR_' + step_size if step_size else '-1'}", "",
        "static const cs_variable VARIABLES[N_VARIABLES] = {",
        "    /* name, type, causality, variability, offset, has_start, start, has_min, has_max, min, max, check,",
        "       has_safe, safe */",
        *rows, "};", ""]
    return "\n".join(header)


def _implemented(source: str) -> list[str] | None:
    """The ``cs-variables:`` list of a model file (the variables it implements), or None."""
    m = re.search(r"cs-variables:(.*?)\*/", source, re.S)
    return None if m is None else m.group(1).replace("*", " ").split()


# ------------------------------------------------------------------------------------------------
# the build
# ------------------------------------------------------------------------------------------------
def translation_unit(parts: list[tuple[str, str]]) -> str:
    """The files ``[(name, text)]`` as one C translation unit: each after a ``#line`` marker,
    with its ``#include`` of the others removed."""
    names = {name for name, _ in parts}
    pattern = re.compile(r'^\s*#\s*include\s+"([^"]+)"\s*$')
    out = []
    for name, text in parts:
        lines = [("" if (m := pattern.match(line)) and m.group(1) in names else line) for line in text.splitlines()]
        out.append(f'#line 1 "{name}"\n' + "\n".join(lines) + "\n")
    return "".join(out)


def _toolchain(fmu_name: str, fmi_version: int) -> tuple[str, Path] | None:
    if not sys.platform.startswith("linux"):
        logger.warning("%s not built: the C FMUs are built on Linux only (this is %s)", fmu_name, sys.platform)
        return None
    compiler = find_c_compiler()
    if compiler is None:
        logger.warning("%s not built: no C compiler (neither `cc` nor `gcc` is on PATH); the C FMU is skipped",
                       fmu_name)
        return None
    headers = fmi2_header_dir() if fmi_version == 2 else fmi3_header_dir()
    if headers is None:
        logger.warning("%s not built: the FMI %d.0 headers of fmpy (fmpy/c-code/fmi%dFunctions.h) were not found; "
                       "install fmpy", fmu_name, fmi_version, fmi_version)
        return None
    return compiler, headers


@dataclass(frozen=True)
class _Model:
    """What the FMI 2.0 and FMI 3.0 builds of a model share."""

    template: str                       # the FMI 2.0 model description, @GUID@ still in
    parts: tuple[tuple[str, str], ...]  # the model's files of the translation unit (table, model file)
    step_size: str | None               # the step-size parameter, or None
    readme: str


def _model(spec: NativeFmu, mirrored, src_dir: Path) -> _Model:
    source = (src_dir / spec.source).read_text(encoding="utf-8")
    readme_path = src_dir / README_NAME
    readme = readme_path.read_text(encoding="utf-8") if readme_path.is_file() else f"# {spec.model}\n"
    if spec.mirrors is None:
        template = fill_facts((src_dir / TEMPLATE_NAME).read_text(encoding="utf-8"))
        parts, step_size = ((spec.source, source),), None
    else:
        if mirrored is None:
            raise FmuBuildError(f"{spec.model}.fmu takes the contract of {spec.mirrors}.fmu: give the built FMU "
                                "(mirrored=)")
        root = mirrored_description(spec, mirrored)
        template = ET.tostring(root, encoding="unicode", xml_declaration=True) + "\n"
        script = fmu_src_file(spec.script)
        names = [sv.get("name") for sv in root.find("ModelVariables")]
        if _implemented(source) != names:
            raise FmuBuildError(f"fmu_src/native/{spec.model}/{spec.source} implements the variables "
                                f"{_implemented(source)}, but {spec.mirrors} (less {list(spec.drop)}) has {names}: "
                                "update the model file")
        parts = ((f"{Path(spec.source).stem}_vars.h", variables_header(spec, root, script)), (spec.source, source))
        step_size = _slave_facts(script)[2]
    for name, text in ((TEMPLATE_NAME, template), (spec.source, source)):
        if GUID_PLACEHOLDER not in text:
            raise FmuBuildError(f"{spec.model}: {name} has no {GUID_PLACEHOLDER} placeholder")
    return _Model(template, parts, step_size, readme)


def _sources(model: _Model, fmi_version: int) -> tuple[str, str]:
    """``(model description, translation unit)`` of one FMI version, the GUID filled in."""
    def native(name: str) -> str:
        return fmu_src_file("native", name).read_text(encoding="utf-8")
    layer_h, layer_c = LAYERS[fmi_version]
    parts = [(layer_h, native(layer_h)), (FACTS_NAME, facts_header()), (FRAMEWORK[0], native(FRAMEWORK[0])),
             *model.parts, (FRAMEWORK[1], native(FRAMEWORK[1])), (layer_c, native(layer_c))]
    template = model.template
    if fmi_version == 3:
        root2 = ET.fromstring(model.template)
        parts.insert(1, (TYPE_FLAGS_NAME, type_flags_header(root2)))
        root = fmi3_description(root2, step_size_parameter=model.step_size, token=GUID_PLACEHOLDER,
                                generation_tool="gacpp.fmu.native (fmu_src/native: C on the project's framework, "
                                "FMI 3.0 layer)")
        template = ET.tostring(root, encoding="unicode", xml_declaration=True) + "\n"
    unit = translation_unit(parts)
    guid = guid_of(template, unit)
    return template.replace(GUID_PLACEHOLDER, guid), unit.replace(GUID_PLACEHOLDER, guid)


def _compile(spec: NativeFmu, compiler: str, headers: Path, csource: str, fmi_version: int) -> dict[str, bytes]:
    """``{archive name: binary}``: linux64 always, win64 when MinGW-w64 is on PATH (side by side)."""
    code = csource.encode("utf-8")
    what = f"{spec.model} (FMI {fmi_version}.0, {spec.source} on fmu_src/native)"
    mingw = find_mingw()
    jobs = {f"binaries/{PLATFORMS[fmi_version]['linux']}/{spec.model}.so": (compiler, _CFLAGS, "linux64")}
    if mingw is not None:
        jobs[f"binaries/{PLATFORMS[fmi_version]['windows']}/{spec.model}.dll"] = (mingw, _WIN_CFLAGS, "win64")
    else:
        logger.warning("%s.fmu (FMI %d.0): no win64 binary (x86_64-w64-mingw32-gcc is not on PATH; Debian: "
                       "gcc-mingw-w64-x86-64); built for linux64 only", spec.model, fmi_version)
    with ThreadPoolExecutor(max_workers=len(jobs)) as pool:
        futures = {name: pool.submit(compile_shared_library, cc, headers, spec.source, code, flags, _LIBS,
                                     what=f"{what} for {platform}")
                   for name, (cc, flags, platform) in jobs.items()}
        return {name: future.result() for name, future in futures.items()}


def build_native(spec: NativeFmu, out_dir: str | os.PathLike, *, mirrored: str | os.PathLike | None = None,
                 source_dir: str | os.PathLike | None = None, fmi_version: int = 2) -> Path | None:
    """Build the C FMU ``spec`` (FMI ``fmi_version``.0) into ``out_dir``; returns its path, or None
    (with a logged reason) without a C compiler, fmpy's headers or Linux.

    ``mirrored``: the built pythonfmu FMU ``spec.mirrors`` whose description the FMU takes
    (required for such a model). ``source_dir``: the folder of the model file, template and
    readme (default :func:`model_dir`)."""
    if fmi_version not in FMI_VERSIONS:
        raise FmuBuildError(f"fmi_version = {fmi_version!r} refused: the C FMUs are built for FMI {FMI_VERSIONS}")
    fmu_name = f"{spec.model}.fmu"
    tools = _toolchain(fmu_name, fmi_version)
    if tools is None:
        return None
    compiler, headers = tools
    model = _model(spec, mirrored, Path(source_dir) if source_dir is not None else model_dir(spec))
    xml, csource = _sources(model, fmi_version)
    entries = {"modelDescription.xml": xml.encode("utf-8"), **_compile(spec, compiler, headers, csource, fmi_version),
               f"sources/{spec.source}": csource.encode("utf-8"), **readme_entries(model.readme, spec.model)}
    if fmi_version == 3:
        entries[f"sources/{BUILD_DESCRIPTION_NAME}"] = build_description(spec.model, spec.source)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    final = write_archive(out / fmu_name, entries)  # fmpy validate: FmuValidationError, no file, when it fails
    logger.info("built %s (FMI %d.0 C source FMU, %s, compiled with %s)", final, fmi_version,
                ", ".join(name.split("/")[1] for name in entries if name.startswith("binaries/")), compiler)
    return final

