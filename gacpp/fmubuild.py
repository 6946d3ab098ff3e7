"""Build FMI 2.0 co-simulation FMUs from pythonfmu slave scripts, and write cross-check files.

:func:`build_fmu` runs pythonfmu's builder (in-process, state handling enabled) and then
completes what pythonfmu 0.7.0 leaves out of the FMU:

* ``UnitDefinitions`` with SI base-unit exponents, and a ``unit`` on every Real parameter,
  input and output (from the slave's declarations and/or the ``units`` argument);
* ``ModelStructure/InitialUnknowns`` when the slave did not write it;
* ``DefaultExperiment``, a content-derived GUID, ``documentation/index.html``, extra resources;
* a deterministic archive (sorted entries, fixed timestamps; with ``SOURCE_DATE_EPOCH`` set
  two builds of the same sources are byte-identical);
* ``fmpy`` validation, then an atomic rename: a half-written or invalid FMU never appears;
* on Linux, when a C compiler is available, the FMI shim ``fmu_src/shim/gacpp_fmi2_shim.c`` as
  the FMU's binary (pythonfmu's binary is kept beside it as ``pythonfmu-export.so``). The shim
  turns a call that the slave refused by logging fmi2Error into a real fmi2Error. It also loads
  libpython itself, so non-Python importers work without ``LD_PRELOAD`` (see ``fmu_src/README.md``).

The package directories passed as ``project_files`` (``gacpp``, ``plants``) and the shared base
``fmu_src/fmu_base.py`` are copied into ``resources/``; pythonfmu puts ``resources/`` first on
``sys.path``, so the slave imports them as usual. Importing this module imports neither pythonfmu
nor ``fmu_src``: pythonfmu's builder is imported when a build starts.

:func:`write_reference_files` writes the FMI cross-check files ``<Model>_ref.csv``,
``<Model>_ref.opt`` and ``<Model>_in.csv``.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import html
import importlib.util
import logging
import math
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import uuid
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path
from typing import Any, Iterable, Mapping, Optional, Sequence, Union

__all__ = [
    "FmuBuildError",
    "MissingFileError",
    "PythonFmuNotFoundError",
    "FmuValidationError",
    "SI_UNITS",
    "SHIM_INNER_BINARY",
    "SHIM_LIBPYTHON_RESOURCE",
    "build_fmu",
    "build_platform",
    "compile_shared_library",
    "requirements_text",
    "find_c_compiler",
    "fmi2_header_dir",
    "fmu_src_candidates",
    "finalize_model_description",
    "write_reference_files",
]

logger = logging.getLogger(__name__)

PathLike = Union[str, os.PathLike]


# --------------------------------------------------------------------------------------------
# errors
# --------------------------------------------------------------------------------------------

class FmuBuildError(RuntimeError):
    """An FMU could not be built; the message names the file, variable or tool at fault."""


class MissingFileError(FmuBuildError, FileNotFoundError):
    """A file the build needs (script, project file, readme, resource) does not exist."""


class PythonFmuNotFoundError(FmuBuildError, ImportError):
    """pythonfmu (or its binary for this platform) is not available."""


class FmuValidationError(FmuBuildError):
    """The built FMU does not pass ``fmpy validate``; :attr:`problems` lists what fmpy found."""

    def __init__(self, message: str, problems: Sequence[str]):
        super().__init__(message)
        self.problems = list(problems)


# --------------------------------------------------------------------------------------------
# units
# --------------------------------------------------------------------------------------------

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

# child order of fmiModelDescription in the FMI 2.0 schema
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
    try:
        root = ET.fromstring(xml)
    except ET.ParseError as exc:
        raise FmuBuildError(f"modelDescription.xml is not well-formed XML: {exc}") from None
    if root.tag != "fmiModelDescription" or root.get("fmiVersion") != "2.0":
        raise FmuBuildError("modelDescription.xml is not an FMI 2.0 model description")

    if model_name is not None:
        if not model_name.isidentifier() or not model_name.isascii():
            raise FmuBuildError(f"model_name {model_name!r} must be an ASCII C identifier")
        root.set("modelName", model_name)
        for tag in ("ModelExchange", "CoSimulation"):
            for el in root.findall(tag):
                el.set("modelIdentifier", model_name)

    mv = root.find("ModelVariables")
    svs = [] if mv is None else mv.findall("ScalarVariable")
    by_name = {sv.get("name"): sv for sv in svs}

    for name, unit in (units or {}).items():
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

    table = {**SI_UNITS, **{k: dict(v) for k, v in (unit_definitions or {}).items()}}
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

    if default_experiment is not None:
        attrs = _default_experiment_attrs(default_experiment)
        for old in root.findall("DefaultExperiment"):
            root.remove(old)
        _insert_ordered(root, ET.Element("DefaultExperiment", attrs))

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

    def initial_of(sv: ET.Element) -> str:
        if sv.get("initial"):
            return sv.get("initial")
        if sv.get("causality") == "output":
            return "exact" if sv.get("variability") == "constant" else "calculated"
        return "calculated" if sv.get("causality") == "calculatedParameter" else "exact"

    expected = sorted(index[sv.get("name")] for sv in svs
                      if (sv.get("causality") == "output" and initial_of(sv) in ("approx", "calculated"))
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

    if guid is not _KEEP:
        root.set("guid", str(guid))
    if generation_date is not _KEEP:
        if generation_date is None:
            root.attrib.pop("generationDateAndTime", None)
        else:
            root.set("generationDateAndTime", str(generation_date))

    ET.indent(root, space="  ")
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True) + b"\n"


# --------------------------------------------------------------------------------------------
# building
# --------------------------------------------------------------------------------------------

_IGNORE = shutil.ignore_patterns("__pycache__", "*.pyc", "*.pyo", ".pytest_cache", ".mypy_cache",
                                 "*.egg-info", ".git", ".DS_Store")
_GUID_PLACEHOLDER = "00000000-0000-0000-0000-000000000000"
_GUID_NAMESPACE = uuid.UUID("6f1c8e2a-3b7d-5e0f-9a4c-1d2e3f405162")


def _import_builder() -> Any:
    try:
        import pythonfmu
        from pythonfmu.builder import FmuBuilder
    except ImportError as exc:
        raise PythonFmuNotFoundError(
            f"pythonfmu is not importable in {sys.executable} ({exc}); install it with "
            "`pip install 'pythonfmu>=0.7,<0.8'`") from exc
    if not FmuBuilder.has_binary():
        raise PythonFmuNotFoundError(
            f"pythonfmu {getattr(pythonfmu, '__version__', '?')} has no binary for this platform "
            f"({sys.platform}); FMUs cannot be built here")
    return FmuBuilder


def _source_date() -> tuple[Optional[_dt.datetime], tuple[int, int, int, int, int, int]]:
    epoch = os.environ.get("SOURCE_DATE_EPOCH")
    if epoch:
        try:
            when = _dt.datetime.fromtimestamp(int(epoch), _dt.timezone.utc)
        except (ValueError, OverflowError, OSError):
            raise FmuBuildError(f"SOURCE_DATE_EPOCH = {epoch!r} is not a POSIX timestamp") from None
        zip_time = max(when, _dt.datetime(1980, 1, 1, tzinfo=_dt.timezone.utc))
        return when, zip_time.timetuple()[:6]
    return None, (1980, 1, 1, 0, 0, 0)


def _other_module_origin(module: str, script: Path) -> Optional[str]:
    """Where ``import module`` would come from if the script were not there (None: nowhere)."""
    def keep(entry: str) -> bool:
        try:
            p = Path(entry or ".").resolve()
        except OSError:
            return True
        return p != script.parent and not (p / "slavemodule.txt").is_file()  # skip loaded FMUs' resources

    saved = sys.path[:]
    try:
        sys.path[:] = [e for e in saved if keep(e)]
        for finder in sys.meta_path:
            find = getattr(finder, "find_spec", None)
            if find is None:
                continue
            try:
                spec = find(module, None)
            except Exception:  # a broken finder must not stop the build
                continue
            if spec is not None:
                origin = spec.origin or "<namespace package>"
                try:
                    if spec.origin and Path(spec.origin).resolve() == script:
                        continue
                except OSError:
                    pass
                return origin
        return None
    finally:
        sys.path[:] = saved


def _check_module_name(module: str, script: Path, reserved: Iterable[str]) -> None:
    if not module.isidentifier():
        raise FmuBuildError(f"slave script {script.name!r}: the file stem {module!r} must be a Python identifier")
    if module in set(reserved):
        raise FmuBuildError(f"slave script {script.name!r}: the module name {module!r} equals a package in the "
                            "FMU resources; rename the script (e.g. gacpp_<role>_fmu.py)")
    origin = _other_module_origin(module, script)
    if origin is not None:
        raise FmuBuildError(f"slave script {script.name!r}: the module name {module!r} shadows the importable "
                            f"module at {origin}; give every slave script a unique name (e.g. gacpp_<role>_fmu.py)")


def _stage(project_files: Sequence[Path], include_base: bool, stage: Path) -> list[Path]:
    stage.mkdir()
    out: list[Path] = []
    names: set[str] = set()
    for src in project_files:
        if src.name in names:
            raise FmuBuildError(f"project_files: two entries are named {src.name!r}")
        names.add(src.name)
        dst = stage / src.name
        if src.is_dir():
            shutil.copytree(src, dst, ignore=_IGNORE)
        else:
            shutil.copy2(src, dst)
        out.append(dst)
    if include_base and "fmu_src" not in names:
        base = _locate_fmu_base()
        pkg = stage / "fmu_src"
        pkg.mkdir()
        init = base.parent / "__init__.py"
        if init.is_file():
            shutil.copy2(init, pkg / "__init__.py")
        else:
            (pkg / "__init__.py").write_text("")
        shutil.copy2(base, pkg / "fmu_base.py")
        out.append(pkg)
    return out


def fmu_src_candidates(*relative: str) -> list[Path]:
    """Where ``fmu_src/<relative>`` may be: in the installed ``fmu_src`` package, then beside
    this package (a source checkout). Found without importing fmu_src (find_spec of a top-level
    name does not execute it)."""
    try:
        spec = importlib.util.find_spec("fmu_src")
    except (ImportError, ValueError):
        spec = None
    candidates = []
    if spec is not None and spec.submodule_search_locations:
        candidates += [Path(p).joinpath(*relative) for p in spec.submodule_search_locations]
    candidates.append(Path(__file__).resolve().parent.parent.joinpath("fmu_src", *relative))
    return candidates


def _locate_fmu_base() -> Path:
    candidates = fmu_src_candidates("fmu_base.py")
    for c in candidates:
        if c.is_file():
            return c
    raise MissingFileError(f"the shared slave base fmu_src/fmu_base.py was not found (looked at "
                           f"{[str(c) for c in candidates]}); pass it in project_files or include_base=False")


def _run_pythonfmu(builder: Any, script: Path, raw: Path, staged: Sequence[Path], options: Mapping[str, bool]) -> None:
    """Run pythonfmu's builder and undo its side effects on sys.path / sys.modules."""
    module = script.stem
    saved_path = sys.path[:]
    had_module = module in sys.modules
    saved_module = sys.modules.pop(module, None)
    before = set(sys.modules)
    try:
        builder.build_FMU(script, dest=raw, project_files=list(staged), **options)
    except FmuBuildError:
        raise
    except Exception as exc:
        raise FmuBuildError(f"pythonfmu could not build {script.name}: {type(exc).__name__}: {exc}") from exc
    finally:
        sys.path[:] = saved_path
        sys.modules.pop(module, None)
        if had_module:
            sys.modules[module] = saved_module
        tmp_root = Path(tempfile.gettempdir()).resolve()
        for name in set(sys.modules) - before:
            f = getattr(sys.modules.get(name), "__file__", None)
            if not f:
                continue
            p = Path(f).resolve()
            # modules imported from the builder's temporary copies would point at deleted files
            if p.is_relative_to(raw.parent) or (p.is_relative_to(tmp_root) and
                                                p.relative_to(tmp_root).parts[0].startswith("pythonfmu_")):
                sys.modules.pop(name, None)


def _readme_entries(readme: Union[str, Path, None], title: str) -> dict[str, bytes]:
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


def _resource_entries(extra: Union[Sequence[PathLike], Mapping[str, PathLike]]) -> dict[str, bytes]:
    pairs = extra.items() if isinstance(extra, Mapping) else ((Path(p).name, p) for p in extra)
    out: dict[str, bytes] = {}
    for arcname, src in pairs:
        src = Path(src)
        if not src.exists():
            raise MissingFileError(f"extra resource not found: {src}")
        arc = Path(arcname)
        if arc.is_absolute() or ".." in arc.parts:
            raise FmuBuildError(f"extra resource name {arcname!r} must be a relative path inside resources/")
        files = [src] if src.is_file() else sorted(p for p in src.rglob("*") if p.is_file()
                                                   and "__pycache__" not in p.parts)
        for f in files:
            rel = arc if f == src else arc / f.relative_to(src)
            out[f"resources/{rel.as_posix()}"] = f.read_bytes()
    return out


# --------------------------------------------------------------------------------------------
# the FMI shim (fmu_src/shim/gacpp_fmi2_shim.c)
# --------------------------------------------------------------------------------------------

SHIM_INNER_BINARY = "pythonfmu-export.so"
"""Name of pythonfmu's own binary in ``binaries/linux64/`` when the shim is the FMU's binary."""

SHIM_LIBPYTHON_RESOURCE = "gacpp_libpython.txt"
"""Resource file listing the libpython candidates the shim loads in a non-Python host."""

_SHIM_SOURCE_NAME = "gacpp_fmi2_shim.c"
_SHIM_CFLAGS = ("-O2", "-fPIC", "-shared", "-fvisibility=hidden")
_SHIM_LIBS = ("-ldl", "-pthread")
_SHIM_CACHE: dict[tuple[str, str, str], bytes] = {}

_NO_SHIM_CONSEQUENCE = (
    "illegal calls will then be answered with fmi2OK plus a logged fmi2Error, and the next fmi2DoStep "
    "with fmi2Discard; a non-Python importer must also preload libpython")


def find_c_compiler() -> Optional[str]:
    for name in ("cc", "gcc"):
        found = shutil.which(name)
        if found:
            return found
    return None


def fmi2_header_dir() -> Optional[Path]:
    """``fmpy/c-code`` of the installed fmpy (its FMI 2.0 headers), or None."""
    spec = importlib.util.find_spec("fmpy")
    if spec is None or not spec.submodule_search_locations:
        return None
    for location in spec.submodule_search_locations:
        headers = Path(location) / "c-code"
        if (headers / "fmi2Functions.h").is_file():
            return headers
    return None


def _locate_shim_source() -> Optional[Path]:
    return next((c for c in fmu_src_candidates("shim", _SHIM_SOURCE_NAME) if c.is_file()), None)


def _libpython_candidates() -> list[str]:
    """libpython of the building interpreter: the full path, then the soname."""
    out: list[str] = []
    libdir = sysconfig.get_config_var("LIBDIR")
    ldlibrary = sysconfig.get_config_var("LDLIBRARY")
    soname = sysconfig.get_config_var("INSTSONAME")
    if libdir and ldlibrary and ".so" in ldlibrary:
        full = Path(libdir) / ldlibrary
        if full.exists():
            out.append(str(full))
    if soname and ".so" in soname and soname not in out:
        out.append(soname)
    if ldlibrary and ".so" in ldlibrary and ldlibrary not in out:
        out.append(ldlibrary)
    return out


def _libpython_resource() -> bytes:
    lines = [
        "# libpython for importers that are not Python processes, tried in order by the gacpp FMI",
        "# shim (after $GACPP_LIBPYTHON); written by gacpp.fmubuild from the building interpreter.",
        *_libpython_candidates(),
    ]
    return ("\n".join(lines) + "\n").encode("utf-8")


def _shim_toolchain(shim: Optional[bool], script: Path) -> Optional[tuple[str, Path, Path]]:
    """(compiler, header dir, shim source) if the shim is to be built, None if not.

    ``shim=None`` uses it when everything is available and warns otherwise; ``True`` requires it.
    """
    if shim is False:
        return None
    if shim not in (None, True):
        raise FmuBuildError(f"shim must be True, False or None, not {shim!r}")
    problem = None
    compiler = headers = source = None
    if not sys.platform.startswith("linux"):
        problem = f"the shim is built for Linux only (this is {sys.platform})"
    else:
        compiler = find_c_compiler()
        headers = fmi2_header_dir()
        source = _locate_shim_source()
        if compiler is None:
            problem = "no C compiler: neither `cc` nor `gcc` is on PATH"
        elif headers is None:
            problem = "the FMI 2.0 headers of fmpy (fmpy/c-code/fmi2Functions.h) were not found; install fmpy"
        elif source is None:
            problem = f"the shim source fmu_src/shim/{_SHIM_SOURCE_NAME} was not found"
    if problem is None:
        return compiler, headers, source
    if shim:
        raise FmuBuildError(f"shim=True: {problem}")
    logger.warning("%s: building without the FMI shim, %s; %s", script.name, problem, _NO_SHIM_CONSEQUENCE)
    return None


def _compile_shim(compiler: str, headers: Path, source: Path) -> bytes:
    """The shim binary (compiled once per process and source; the output is deterministic)."""
    code = source.read_bytes()
    key = (compiler, str(headers), hashlib.sha256(code).hexdigest())
    cached = _SHIM_CACHE.get(key)
    if cached is not None:
        return cached
    data = compile_shared_library(compiler, headers, _SHIM_SOURCE_NAME, code, _SHIM_CFLAGS, _SHIM_LIBS,
                                  what="the FMI shim")
    _SHIM_CACHE[key] = data
    return data


def compile_shared_library(compiler: str, headers: Path, name: str, code: bytes, flags: Sequence[str],
                           libs: Sequence[str] = (), *, what: str) -> bytes:
    """Compile one C source (``code``, file name ``name``) against the FMI headers into a shared
    library and return its bytes.

    The compiler runs in a fresh directory on relative names, so that no path of this machine
    enters the binary. FmuBuildError naming ``what`` and the command on failure; compiler
    warnings are logged.
    """
    with tempfile.TemporaryDirectory(prefix="gacpp_cc_") as tmp:
        (Path(tmp) / name).write_bytes(code)
        cmd = [compiler, *flags, "-I", str(headers), name, "-o", "out.so", *libs]
        try:
            proc = subprocess.run(cmd, cwd=tmp, capture_output=True, text=True, timeout=120)
        except (OSError, subprocess.SubprocessError) as exc:
            raise FmuBuildError(f"{what} could not be compiled with {compiler}: {exc}") from exc
        if proc.returncode != 0:
            raise FmuBuildError(f"{what} could not be compiled ({' '.join(cmd)}):\n"
                                f"{(proc.stderr or proc.stdout).strip()}")
        if proc.stderr.strip():
            logger.warning("compiler messages for %s:\n%s", name, proc.stderr.strip())
        return (Path(tmp) / "out.so").read_bytes()


def build_platform() -> str:
    """The FMI platform folder of this machine (``linux64``, ``darwin64``, ``win64``)."""
    if sys.platform.startswith("linux"):
        return "linux64"
    return "darwin64" if sys.platform == "darwin" else "win64"


def _keep_own_platform(entries: dict[str, bytes]) -> list[str]:
    """Drop pythonfmu's stock binaries of other platforms; returns the folders dropped.

    pythonfmu's wheel brings a win64 DLL beside the Linux binary. The FMI shim (and with it the
    fmi2Error mapping, the value mirror, the libpython loading and the exit fix) is built only
    for the machine that builds the FMU, so an FMU that kept the stock DLL would claim a
    platform on which its documented behaviour does not hold. It carries its own platform only.
    """
    own = build_platform()
    dropped = sorted({n.split("/")[1] for n in entries if n.startswith("binaries/") and n.count("/") >= 2
                      and n.split("/")[1] != own})
    for name in [n for n in entries if n.startswith("binaries/") and n.split("/")[1] in dropped]:
        del entries[name]
    return dropped


def requirements_text(distributions: Sequence[str]) -> str:
    """``resources/requirements.txt`` of an FMU: the distributions its slave imports, pinned to
    the versions installed here (the versions the FMU is built and tested against).

    ``pythonfmu deploy -f FMU`` installs them into the Python that runs it (pip).
    """
    from importlib import metadata

    lines = ["# Python packages the slave of this FMU imports, at the versions it was built with.",
             "# Install them into the Python the importer embeds: `pythonfmu deploy -f THIS.fmu`, or",
             "# `pip install -r requirements.txt`. The FMU's binary needs libpython "
             f"{sys.version_info.major}.{sys.version_info.minor} (resources/{SHIM_LIBPYTHON_RESOURCE})."]
    for name in distributions:
        try:
            version = metadata.version(name)
        except metadata.PackageNotFoundError:
            raise FmuBuildError(f"requirements: the distribution {name!r} is not installed here") from None
        lines.append(f"{name}=={version}")
    return "\n".join(lines) + "\n"


def _install_shim(entries: dict[str, bytes], identifier: str, shim_binary: bytes) -> None:
    binary = f"binaries/linux64/{identifier}.so"
    if binary not in entries:
        raise FmuBuildError(f"the FMU has no {binary} to put behind the FMI shim")
    entries[f"binaries/linux64/{SHIM_INNER_BINARY}"] = entries.pop(binary)
    entries[binary] = shim_binary
    entries[f"resources/{SHIM_LIBPYTHON_RESOURCE}"] = _libpython_resource()


def _write_zip(path: Path, entries: Mapping[str, bytes], date_time: tuple) -> None:
    with zipfile.ZipFile(path, "w") as zf:
        for name in sorted(entries):
            info = zipfile.ZipInfo(name, date_time=date_time)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            info.create_system = 3
            zf.writestr(info, entries[name])


def build_fmu(
    script: PathLike,
    dest_dir: PathLike,
    *,
    project_files: Sequence[PathLike] = (),
    model_name: Optional[str] = None,
    units: Optional[Mapping[str, str]] = None,
    default_experiment: Any = None,
    readme: Union[str, Path, None] = None,
    extra_resources: Union[Sequence[PathLike], Mapping[str, PathLike]] = (),
    include_base: bool = True,
    unit_definitions: Optional[Mapping[str, Mapping[str, float]]] = None,
    require_units: bool = True,
    validate: bool = True,
    shim: bool | None = None,
    requirements: Sequence[str] = (),
) -> Path:
    """Build ``<dest_dir>/<modelIdentifier>.fmu`` from a pythonfmu slave script.

    Parameters
    ----------
    script
        The slave script; its file stem becomes the top-level module name inside the FMU and
        must be unique among all FMUs loaded in one process (e.g. ``gacpp_controller_fmu.py``).
    dest_dir
        Output directory (created if missing).
    project_files
        Files and package directories copied into ``resources/`` (e.g. the ``gacpp`` and
        ``plants`` package directories); ``__pycache__`` and similar are left out.
    model_name
        modelName/modelIdentifier (default: the slave's ``modelName``, i.e. its class name).
    units
        ``{variable: unit}`` for Real variables without a declared unit.
    default_experiment
        ``{"start_time", "stop_time", "step_size", "tolerance"}`` (or a pythonfmu
        DefaultExperiment); default: the slave's own.
    readme
        A ``Path`` to a readme file, or the readme text (``str``); written to
        ``documentation/index.html`` and beside it.
    extra_resources
        More files or directories for ``resources/`` (a list, or ``{name in resources: path}``).
    include_base
        Add ``fmu_src/__init__.py`` and ``fmu_src/fmu_base.py`` to the resources.
    unit_definitions
        Units beside :data:`SI_UNITS`, ``{name: {"kg": 1, "m": 2, "s": -2}}``.
    require_units
        Refuse Real parameters/inputs/outputs without a unit.
    validate
        Run ``fmpy.validation.validate_fmu`` and refuse an FMU with problems.
    shim
        Make the FMI shim (``fmu_src/shim/gacpp_fmi2_shim.c``, compiled here with ``cc``/``gcc``
        against fmpy's FMI 2.0 headers) the FMU's Linux binary, with pythonfmu's binary behind
        it. With the shim, an illegal or refused call returns fmi2Error, and a non-Python
        importer needs no ``LD_PRELOAD``. ``None`` (default): use it when a C compiler is
        available, otherwise log a warning and keep the plain pythonfmu binary (illegal calls
        then return fmi2OK with a logged fmi2Error, and the next doStep fmi2Discard).
        ``True``: require it. ``False``: never.
    requirements
        Distributions the slave imports besides the packages in its resources (e.g.
        ``("numpy", "scipy")``): written, pinned to the installed versions, to
        ``resources/requirements.txt`` (:func:`requirements_text`), which ``pythonfmu deploy``
        reads. The FMU carries binaries for the building platform only (see
        :func:`_keep_own_platform`).

    Returns
    -------
    Path of the FMU. An existing FMU of the same name is replaced atomically, and only by a
    complete, validated FMU.

    Raises
    ------
    MissingFileError
        A script, project file, readme or resource does not exist (also a FileNotFoundError).
    PythonFmuNotFoundError
        pythonfmu or its binary for this platform is missing (also an ImportError).
    FmuValidationError
        fmpy reports problems in the built FMU.
    FmuBuildError
        Anything else: a module-name clash, an unknown unit, a slave that cannot be instantiated,
        ``shim=True`` without a C compiler, a shim that does not compile.
    """
    script = Path(script).resolve()
    if not script.is_file():
        raise MissingFileError(f"slave script not found: {script}")
    if script.suffix != ".py":
        raise FmuBuildError(f"slave script {script} must be a .py file")
    project = []
    for p in project_files:
        p = Path(p).resolve()
        if not p.exists():
            raise MissingFileError(f"project file not found: {p}")
        if p == script or p == script.parent:
            raise FmuBuildError(f"project_files must not contain the script or its directory: {p}")
        project.append(p)
    reserved = {p.name if p.is_dir() else p.stem for p in project} | {"pythonfmu"}
    if include_base:
        reserved.add("fmu_src")
    _check_module_name(script.stem, script, reserved)
    if isinstance(readme, Path) and not readme.is_file():
        raise MissingFileError(f"readme not found: {readme}")
    resources = _resource_entries(extra_resources)
    toolchain = _shim_toolchain(shim, script)
    shim_binary = _compile_shim(*toolchain) if toolchain is not None else None

    builder = _import_builder()
    dest_dir = Path(dest_dir)
    dest_dir.mkdir(parents=True, exist_ok=True)
    when, zip_time = _source_date()
    options = {"canGetAndSetFMUstate": True, "canSerializeFMUstate": True}

    with tempfile.TemporaryDirectory(prefix="gacpp_fmubuild_") as tmp:
        tmp = Path(tmp).resolve()
        staged = _stage(project, include_base, tmp / "stage")
        raw = tmp / "raw.fmu"
        _run_pythonfmu(builder, script, raw, staged, options)
        with zipfile.ZipFile(raw) as zf:
            entries = {i.filename: zf.read(i) for i in zf.infolist() if not i.is_dir()}

        xml = finalize_model_description(
            entries["modelDescription.xml"], units=units, default_experiment=default_experiment,
            model_name=model_name, unit_definitions=unit_definitions, require_units=require_units,
            guid=_GUID_PLACEHOLDER, generation_date=None)
        root = ET.fromstring(xml)
        identifier = root.find("CoSimulation").get("modelIdentifier")
        old_identifier = ET.fromstring(entries["modelDescription.xml"]).find("CoSimulation").get("modelIdentifier")
        if identifier != old_identifier:  # rename the binaries with the model
            for name in [n for n in entries if n.startswith("binaries/")]:
                p = Path(name)
                if p.stem == old_identifier:
                    entries[(p.parent / f"{identifier}{p.suffix}").as_posix()] = entries.pop(name)
        dropped = _keep_own_platform(entries)
        if dropped:
            logger.debug("%s: pythonfmu's binaries for %s left out (no FMI shim for them)", identifier, dropped)
        if shim_binary is not None:
            _install_shim(entries, identifier, shim_binary)
        if requirements:
            entries["resources/requirements.txt"] = requirements_text(requirements).encode("utf-8")
        for name, data in resources.items():
            if name in entries:
                raise FmuBuildError(f"extra resource {name!r} collides with a file pythonfmu puts in the FMU")
            entries[name] = data
        entries.update(_readme_entries(readme, root.get("modelName")))
        entries["modelDescription.xml"] = xml

        digest = hashlib.sha256()
        for name in sorted(entries):
            digest.update(name.encode() + b"\0" + hashlib.sha256(entries[name]).digest())
        guid = str(uuid.uuid5(_GUID_NAMESPACE, digest.hexdigest()))
        stamp = (when or _dt.datetime.now(_dt.timezone.utc)).isoformat(timespec="seconds").replace("+00:00", "Z")
        entries["modelDescription.xml"] = finalize_model_description(xml, guid=guid, generation_date=stamp,
                                                                     require_units=require_units,
                                                                     unit_definitions=unit_definitions)

        final = dest_dir / f"{identifier}.fmu"
        fd, part_name = tempfile.mkstemp(prefix=f".{identifier}.", suffix=".fmu.part", dir=dest_dir)
        os.close(fd)
        part = Path(part_name)
        try:
            _write_zip(part, entries, zip_time)
            if validate:
                problems = _validate(part)
                if problems:
                    raise FmuValidationError(f"{final.name} does not pass fmpy validate: " + "; ".join(problems),
                                             problems)
            with open(part, "rb") as fh:
                os.fsync(fh.fileno())
            os.replace(part, final)
        finally:
            if part.exists():
                part.unlink()
    logger.info("built %s (%s)", final, "with the FMI shim" if shim_binary is not None else "plain pythonfmu binary")
    return final


def _validate(path: Path) -> list[str]:
    try:
        from fmpy.validation import validate_fmu
    except ImportError:
        logger.warning("fmpy is not installed: %s was not validated", path.name)
        return []
    return list(validate_fmu(str(path)))


# --------------------------------------------------------------------------------------------
# FMI cross-check reference files
# --------------------------------------------------------------------------------------------

def _columns(data: Any, what: str) -> dict[str, list]:
    names = getattr(getattr(data, "dtype", None), "names", None)
    if names:
        cols = {n: list(data[n]) for n in names}
    elif isinstance(data, Mapping):
        cols = {str(k): list(v) for k, v in data.items()}
    else:
        raise TypeError(f"{what}: expected a numpy structured array or a mapping of columns, "
                        f"got {type(data).__name__}")
    if "time" not in cols:
        raise ValueError(f"{what}: a 'time' column is required (got {list(cols)})")
    lengths = {k: len(v) for k, v in cols.items()}
    if len(set(lengths.values())) != 1:
        raise ValueError(f"{what}: columns differ in length: {lengths}")
    if lengths["time"] < 2:
        raise ValueError(f"{what}: at least two rows are required")
    time = [float(t) for t in cols["time"]]
    if not all(math.isfinite(t) for t in time) or any(b < a for a, b in zip(time, time[1:])):
        raise ValueError(f"{what}: time must be finite and non-decreasing")
    ordered = {"time": cols.pop("time")}
    ordered.update(cols)
    return ordered


def _literal(value: Any, name: str) -> str:
    kind = getattr(getattr(value, "dtype", None), "kind", None)  # numpy scalars
    if isinstance(value, bool) or kind == "b":
        return "1" if value else "0"
    if isinstance(value, int) or kind in ("i", "u"):
        return str(int(value))
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"column {name!r}: value {value!r} is not numeric") from None
    if not math.isfinite(v):
        raise ValueError(f"column {name!r}: value {v!r} is not finite")
    return repr(v)


def _csv_text(cols: Mapping[str, list]) -> str:
    header = ",".join('"' + n.replace('"', '""') + '"' for n in cols)
    rows = zip(*cols.values())
    names = list(cols)
    lines = [header] + [",".join(_literal(v, n) for v, n in zip(row, names)) for row in rows]
    return "\n".join(lines) + "\n"


def _atomic_write_text(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(text)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_reference_files(
    dest_dir: PathLike,
    model_name: str,
    result: Any,
    *,
    step_size: float,
    rel_tol: float = 1e-6,
    start_time: Optional[float] = None,
    stop_time: Optional[float] = None,
    inputs: Any = None,
) -> dict[str, Path]:
    """Write the FMI cross-check files of one model.

    Parameters
    ----------
    dest_dir
        Directory to write to (created if missing).
    model_name
        ``<Model>`` in the file names (the FMU's model name).
    result
        Reference result: a numpy structured array (e.g. fmpy's simulate_fmu result) or a
        mapping ``{name: column}``; must contain ``time``, which is written first.
    step_size, rel_tol
        StepSize and RelTol of ``<Model>_ref.opt`` (step size in s).
    start_time, stop_time
        Default: first and last time of ``result``.
    inputs
        Optional input signals (same forms as ``result``) for ``<Model>_in.csv``.

    Returns
    -------
    ``{"ref": path, "opt": path[, "in": path]}``
    """
    dest = Path(dest_dir)
    dest.mkdir(parents=True, exist_ok=True)
    if not model_name or any(c in model_name for c in "/\\"):
        raise ValueError(f"model_name {model_name!r} must be a plain file-name stem")
    cols = _columns(result, "result")
    t0 = float(cols["time"][0]) if start_time is None else float(start_time)
    t1 = float(cols["time"][-1]) if stop_time is None else float(stop_time)
    if not (math.isfinite(t0) and math.isfinite(t1) and t1 > t0):
        raise ValueError(f"StartTime = {t0!r} and StopTime = {t1!r}: need StopTime > StartTime")
    if not (math.isfinite(step_size) and 0 < step_size <= t1 - t0):
        raise ValueError(f"step_size = {step_size!r} must be in (0, StopTime - StartTime]")
    if not (math.isfinite(rel_tol) and rel_tol > 0):
        raise ValueError(f"rel_tol = {rel_tol!r} must be > 0")
    out = {"ref": dest / f"{model_name}_ref.csv", "opt": dest / f"{model_name}_ref.opt"}
    texts = {
        "ref": _csv_text(cols),
        "opt": (f"StartTime, {t0!r}\nStopTime, {t1!r}\nStepSize, {float(step_size)!r}\n"
                f"RelTol, {float(rel_tol)!r}\n"),
    }
    if inputs is not None:
        out["in"] = dest / f"{model_name}_in.csv"
        texts["in"] = _csv_text(_columns(inputs, "inputs"))
    for key, path in out.items():
        _atomic_write_text(path, texts[key])
    return out
