"""Build FMI 2.0 co-simulation FMUs from pythonfmu slave scripts.

:func:`build_fmu` runs pythonfmu's builder (in-process, state handling enabled) and completes
what pythonfmu 0.7.0 leaves out of the FMU:

* the model description of :mod:`gacpp.fmu.description` (units, InitialUnknowns,
  DefaultExperiment), a content-derived GUID, ``documentation/index.html``, extra resources;
* ``resources/gacpp/``, the part of the project the slave imports (:mod:`gacpp.fmu.sources`),
  and ``resources/requirements.txt``, what else it imports, pinned as installed here;
* on Linux, when a C compiler is available, the FMI shim as the FMU's binary
  (:mod:`gacpp.fmu.shim`), and no binary for a platform the shim is not built for;
* a deterministic archive (sorted entries, fixed timestamps; with ``SOURCE_DATE_EPOCH`` set
  two builds of the same sources are byte-identical);
* ``fmpy`` validation, then an atomic rename: a half-written or invalid FMU never appears.

Importing this module imports neither pythonfmu nor ``gacpp.fmu_src``: pythonfmu's builder is
imported when a build starts (that part of the import is a heavy third-party package).
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import logging
import os
import shutil
import sys
import tempfile
import uuid
import xml.etree.ElementTree as ET
import zipfile
from importlib import metadata
from pathlib import Path
from typing import Any, Iterable, Mapping, Optional, Sequence, Union

from fmpy.validation import validate_fmu

from gacpp.errors import FmuBuildError, FmuValidationError, MissingFileError, PythonFmuNotFoundError
from gacpp.files import replacing
from gacpp.fmu.description import finalize_model_description, readme_entries
from gacpp.fmu.shim import SHIM_LIBPYTHON_RESOURCE, compile_shim, install_shim, shim_toolchain
from gacpp.fmu.sources import _IGNORE, stage_gacpp
from gacpp.toolchain import build_platform

__all__ = ["build_fmu", "requirements_text", "write_archive", "FIXED_ZIP_TIME"]

logger = logging.getLogger(__name__)

PathLike = Union[str, os.PathLike]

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
    return None, FIXED_ZIP_TIME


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


def _stage(project_files: Sequence[Path], include_base: bool, packages: Sequence[str], stage: Path) -> list[Path]:
    """The folders and files pythonfmu copies into ``resources/``: ``project_files``, and with
    ``include_base`` the ``gacpp`` tree of :func:`gacpp.fmu.sources.stage_gacpp`."""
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
    if include_base:
        if "gacpp" in names:
            raise FmuBuildError("project_files has a 'gacpp' entry and include_base is set: give the "
                                "subpackages as packages=(...) instead")
        out.append(stage_gacpp(stage / "tree", packages))
    elif packages:
        raise FmuBuildError("packages=... needs include_base=True")
    return out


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


FIXED_ZIP_TIME = (1980, 1, 1, 0, 0, 0)
"""Timestamp of every archive entry when SOURCE_DATE_EPOCH is not set: reproducible archives."""


def _write_zip(path: Path, entries: Mapping[str, bytes], date_time: tuple) -> None:
    with zipfile.ZipFile(path, "w") as zf:
        for name in sorted(entries):
            info = zipfile.ZipInfo(name, date_time=date_time)
            info.compress_type = zipfile.ZIP_DEFLATED
            executable = name.startswith("binaries/") and name.endswith((".so", ".dll", ".dylib"))
            info.external_attr = (0o755 if executable else 0o644) << 16
            info.create_system = 3
            zf.writestr(info, entries[name])


def write_archive(final: Path, entries: Mapping[str, bytes], *, date_time: tuple = FIXED_ZIP_TIME,
                  validate: bool = True) -> Path:
    """Write the FMU ``final`` from ``{name in the archive: bytes}``: sorted entries, fixed
    timestamps, checked by ``fmpy validate`` (FmuValidationError listing the problems), then
    renamed into place; a half-written or invalid FMU never appears."""
    with replacing(final) as part:  # the umask's mode, renamed into place only when valid
        _write_zip(part, entries, date_time)
        if validate:
            problems = _validate(part)
            if problems:
                raise FmuValidationError(f"{final.name} does not pass fmpy validate: " + "; ".join(problems),
                                         problems)
        with open(part, "rb") as fh:
            os.fsync(fh.fileno())
    return final


def _project_paths(project_files: Sequence[PathLike], script: Path) -> list[Path]:
    """``project_files`` resolved, each checked to exist and to be neither the script nor its folder."""
    project = []
    for p in project_files:
        p = Path(p).resolve()
        if not p.exists():
            raise MissingFileError(f"project file not found: {p}")
        if p == script or p == script.parent:
            raise FmuBuildError(f"project_files must not contain the script or its directory: {p}")
        project.append(p)
    return project


def _rename_binaries(entries: dict[str, bytes], old_identifier: str, identifier: str) -> None:
    """The binaries of ``entries`` named after ``old_identifier`` renamed with the model."""
    for name in [n for n in entries if n.startswith("binaries/")]:
        p = Path(name)
        if p.stem == old_identifier:
            entries[(p.parent / f"{identifier}{p.suffix}").as_posix()] = entries.pop(name)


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
    packages: Sequence[str] = (),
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
        More files and package directories copied into ``resources/`` (``__pycache__`` and
        similar are left out).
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
        Carry ``resources/gacpp/``: the package's ``__init__`` and ``errors`` and the slave base
        ``gacpp.fmu_src`` (:func:`gacpp.fmu.sources.stage_gacpp`). False for a plain pythonfmu
        slave that imports nothing of the project.
    packages
        Subpackages of gacpp the slave imports, carried in ``resources/gacpp/`` too: ``core``,
        ``plants``, ``drive``.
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
    project = _project_paths(project_files, script)
    reserved = {p.name if p.is_dir() else p.stem for p in project} | {"pythonfmu", "gacpp"}
    _check_module_name(script.stem, script, reserved)
    if isinstance(readme, Path) and not readme.is_file():
        raise MissingFileError(f"readme not found: {readme}")
    resources = _resource_entries(extra_resources)
    toolchain = shim_toolchain(shim, script)
    shim_binary = compile_shim(*toolchain) if toolchain is not None else None

    builder = _import_builder()
    dest_dir = Path(dest_dir)
    dest_dir.mkdir(parents=True, exist_ok=True)
    when, zip_time = _source_date()
    options = {"canGetAndSetFMUstate": True, "canSerializeFMUstate": True}

    with tempfile.TemporaryDirectory(prefix="gacpp_fmubuild_") as tmp:
        tmp = Path(tmp).resolve()
        staged = _stage(project, include_base, packages, tmp / "stage")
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
        if identifier != old_identifier:
            _rename_binaries(entries, old_identifier, identifier)
        dropped = _keep_own_platform(entries)
        if dropped:
            logger.debug("%s: pythonfmu's binaries for %s left out (no FMI shim for them)", identifier, dropped)
        if shim_binary is not None:
            install_shim(entries, identifier, shim_binary)
        if requirements:
            entries["resources/requirements.txt"] = requirements_text(requirements).encode("utf-8")
        for name, data in resources.items():
            if name in entries:
                raise FmuBuildError(f"extra resource {name!r} collides with a file pythonfmu puts in the FMU")
            entries[name] = data
        entries.update(readme_entries(readme, root.get("modelName")))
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
        write_archive(final, entries, date_time=zip_time, validate=validate)
    logger.info("built %s (%s)", final, "with the FMI shim" if shim_binary is not None else "plain pythonfmu binary")
    return final


def _validate(path: Path) -> list[str]:
    return list(validate_fmu(str(path)))
