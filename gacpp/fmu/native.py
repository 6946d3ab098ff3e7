"""The project's C FMUs: one small FMI 2.0 co-simulation framework, one model file per FMU.

``fmu_src/native/`` holds the framework (``fmi2_cs.h``, ``fmi2_cs.c``: the FMI functions over
one shared core) and a folder per model with its model file and readme (the Reference-FMUs
layout; ``fmu_src/native/README.md``). :data:`NATIVE_FMUS` lists the models and
:func:`build_native` builds any of them the same way:

* the model description: the folder's ``modelDescription.xml`` template, or, for a model that
  takes the contract of a pythonfmu FMU (``mirrors``), that FMU's model description with its
  ``drop`` variables left out, so the two cannot drift. The C variable table is then generated
  from the same description into ``<source stem>_vars.h`` (struct ``Vars``, ``VR_<name>``,
  ``VARIABLES``, ``STEP_SIZE_VR``), with the refusals the XML cannot say (validators, safe
  outputs, the step-size parameter) read from the slave script's syntax tree, never imported;
  the model file lists the variables it implements (``cs-variables:``) and a different table is
  refused;
* the framework, the generated header and the model file as one translation unit, compiled with
  the machine's C compiler against the FMI 2.0 headers of the installed fmpy (``fmpy/c-code``,
  never copied) and shipped as ``sources/<model file>``: a source FMU whose one file compiles by
  itself;
* a GUID derived from the description and the sources (UUID-5) replaces ``@GUID@`` in both, so
  the binary refuses any other, and two builds of the same sources are byte-identical.

Without a C compiler, fmpy's headers or Linux, the build logs why and returns None: the caller
skips the FMU. A compile error or a description that ``fmpy validate`` rejects raises
:class:`gacpp.errors.FmuBuildError`; a half-written FMU never appears.

    from gacpp.fmu.native import NATIVE_FMUS, build_native
    fmu = build_native(NATIVE_FMUS[0], "build")                       # build/ExoKneeIdealC.fmu
    ctl = build_native(NATIVE_FMUS[1], "build", mirrored="build/GacppController.fmu")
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
from dataclasses import dataclass
from pathlib import Path

from fmpy.validation import validate_fmu

from gacpp.errors import FmuBuildError
from gacpp.fmu.builder import write_archive
from gacpp.fmu.description import readme_entries
from gacpp.fmu.sources import fmu_src_file
from gacpp.toolchain import compile_shared_library, find_c_compiler, fmi2_header_dir

__all__ = ["NativeFmu", "NATIVE_FMUS", "FRAMEWORK", "build_native", "native_spec", "model_dir", "translation_unit",
           "variables_header", "mirrored_description", "compile_flags", "guid_of", "find_c_compiler",
           "MODEL_NAME", "FMU_NAME", "SOURCE_NAME", "TEMPLATE_NAME", "build_c_plant", "c_plant_dir"]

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

#: the framework's files in fmu_src/native/, in translation-unit order around the model
FRAMEWORK = ("fmi2_cs.h", "fmi2_cs.c")
TEMPLATE_NAME = "modelDescription.xml"
README_NAME = "README.md"
GUID_PLACEHOLDER = "@GUID@"

# Portable C99; -ffp-contract=off keeps a*b+c from becoming an FMA on targets that have one, so
# the numbers do not depend on the machine's instruction set (and equal the Python design's).
# Hidden visibility: only the FMI functions (fmi2Functions.h declares them with default
# visibility) and what a model marks FMI2_Export are exported.
_CFLAGS = ("-std=c99", "-O2", "-fPIC", "-shared", "-fvisibility=hidden", "-ffp-contract=off", "-Wall", "-Wextra")
_LIBS = ("-lm",)
_NAMESPACE = uuid.UUID("0b6f3c1e-9d2a-5c47-8e13-6a5d4b3c2f10")
_C_VALIDATORS = {"positive": "cs_positive", "nonnegative": "cs_nonnegative"}
_C_TYPES = {"Real": ("double", "CS_REAL"), "Integer": ("int", "CS_INTEGER"), "Boolean": ("int", "CS_BOOLEAN")}
_CS_CO_SIMULATION = {  # what the framework provides, for a description taken from a pythonfmu FMU
    "needsExecutionTool": "false", "canInterpolateInputs": "false", "maxOutputDerivativeOrder": "0",
    "canRunAsynchronuously": "false", "canBeInstantiatedOnlyOncePerProcess": "false",
    "canNotUseMemoryManagementFunctions": "false", "canGetAndSetFMUstate": "true", "canSerializeFMUstate": "true",
    "providesDirectionalDerivative": "false"}

# the plant's names, as before the framework (tests/test_c_plant.py uses them)
MODEL_NAME = NATIVE_FMUS[0].model
FMU_NAME = f"{MODEL_NAME}.fmu"
SOURCE_NAME = NATIVE_FMUS[0].source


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


def c_plant_dir() -> Path:
    """``fmu_src/native/ExoKneeIdealC``: the plant's model file, template and readme."""
    fmu_src_file("native", MODEL_NAME, TEMPLATE_NAME)
    return model_dir(NATIVE_FMUS[0])


def compile_flags() -> list[str]:
    """Flags of the compile command (``cc FLAGS -I<fmpy>/c-code <model>.c -o X.so -lm``)."""
    return list(_CFLAGS)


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
        rows.append(f'    {{"{name}", {code}, CS_{causality.upper()}, CS_{variability.upper()}, offsetof(Vars, {name}), '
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


def _toolchain(fmu_name: str) -> tuple[str, Path] | None:
    if not sys.platform.startswith("linux"):
        logger.warning("%s not built: the C FMUs are built for linux64 only (this is %s)", fmu_name, sys.platform)
        return None
    compiler = find_c_compiler()
    if compiler is None:
        logger.warning("%s not built: no C compiler (neither `cc` nor `gcc` is on PATH); the C FMU is skipped", fmu_name)
        return None
    headers = fmi2_header_dir()
    if headers is None:
        logger.warning("%s not built: the FMI 2.0 headers of fmpy (fmpy/c-code/fmi2Functions.h) were not found; "
                       "install fmpy", fmu_name)
        return None
    return compiler, headers


def build_native(spec: NativeFmu, out_dir: str | os.PathLike, *, mirrored: str | os.PathLike | None = None,
                 source_dir: str | os.PathLike | None = None) -> Path | None:
    """Build the C FMU ``spec`` into ``out_dir``; returns its path, or None (with a logged reason)
    without a C compiler, fmpy's headers or Linux.

    ``mirrored``: the built pythonfmu FMU ``spec.mirrors`` whose description the FMU takes
    (required for such a model). ``source_dir``: the folder of the model file, template and
    readme (default :func:`model_dir`)."""
    fmu_name = f"{spec.model}.fmu"
    tools = _toolchain(fmu_name)
    if tools is None:
        return None
    compiler, headers = tools
    src_dir = Path(source_dir) if source_dir is not None else model_dir(spec)
    source = (src_dir / spec.source).read_text(encoding="utf-8")
    parts = [(name, fmu_src_file("native", name).read_text(encoding="utf-8")) for name in FRAMEWORK]
    if spec.mirrors is None:
        template = (src_dir / TEMPLATE_NAME).read_text(encoding="utf-8")
        parts.insert(1, (spec.source, source))
    else:
        if mirrored is None:
            raise FmuBuildError(f"{fmu_name} takes the contract of {spec.mirrors}.fmu: give the built FMU (mirrored=)")
        root = mirrored_description(spec, mirrored)
        template = ET.tostring(root, encoding="unicode", xml_declaration=True) + "\n"
        header = variables_header(spec, root, fmu_src_file(spec.script))
        names = [sv.get("name") for sv in root.find("ModelVariables")]
        if _implemented(source) != names:
            raise FmuBuildError(f"fmu_src/native/{spec.model}/{spec.source} implements the variables "
                                f"{_implemented(source)}, but {spec.mirrors} (less {list(spec.drop)}) has {names}: "
                                "update the model file")
        parts[1:1] = [(f"{Path(spec.source).stem}_vars.h", header), (spec.source, source)]
    for name, text in ((TEMPLATE_NAME, template), (spec.source, source)):
        if GUID_PLACEHOLDER not in text:
            raise FmuBuildError(f"{spec.model}: {name} has no {GUID_PLACEHOLDER} placeholder")
    unit = translation_unit(parts)
    guid = guid_of(template, unit)
    xml = template.replace(GUID_PLACEHOLDER, guid)
    csource = unit.replace(GUID_PLACEHOLDER, guid)
    binary = compile_shared_library(compiler, headers, spec.source, csource.encode("utf-8"), _CFLAGS, _LIBS,
                                    what=f"{spec.model} ({spec.source} on fmu_src/native)")
    readme_path = src_dir / README_NAME
    readme = readme_path.read_text(encoding="utf-8") if readme_path.is_file() else f"# {spec.model}\n"
    entries = {
        "modelDescription.xml": xml.encode("utf-8"),
        f"binaries/linux64/{spec.model}.so": binary,
        f"sources/{spec.source}": csource.encode("utf-8"),
        **readme_entries(readme, spec.model),
    }
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    final = write_archive(out / fmu_name, entries)
    problems = _validate(final)
    if problems:
        final.unlink()
        raise FmuBuildError(f"{fmu_name}: fmpy validate found {len(problems)} problem(s): " + "; ".join(problems))
    logger.info("built %s (C source FMU, compiled with %s)", final, compiler)
    return final


def _validate(path: Path) -> list[str]:
    return [str(p).strip() for p in validate_fmu(str(path))]


def build_c_plant(out_dir: str | os.PathLike) -> Path | None:
    """``ExoKneeIdealC.fmu`` (see :func:`build_native`), from :func:`c_plant_dir`."""
    return build_native(NATIVE_FMUS[0], out_dir, source_dir=c_plant_dir())
