"""Every FMU the project builds, in one table, and ``gacpp build``.

:data:`PYTHON_FMUS` lists the pythonfmu FMUs: model name, the role it fills, its slave script in
``fmu_src/``, the gacpp subpackages it carries and the distributions it needs besides them
(written to its ``resources/requirements.txt``). :func:`build_all` writes into ``build/`` (or
``--out``):

* each pythonfmu FMU, with its documentation, and beside the three role FMUs their FMI
  cross-check files (:mod:`gacpp.fmu.references`);
* the C FMUs of :data:`gacpp.fmu.native.NATIVE_FMUS` (``ExoKneeIdealC.fmu``, the ``ideal``
  plant; ``GacppControllerC.fmu`` and ``GaitPatternC.fmu``, the contracts of GacppController and
  GaitPattern with no Python at run time), when a C compiler is found (each skipped with a
  logged reason otherwise): FMI 2.0 in ``build/``, FMI 3.0 under the same names in
  ``build/fmi3/`` (``built["fmi3/<model>"]``), each with a win64 binary when MinGW-w64 is found;
* ``GacppWalkOnC.fmu`` and ``.ssp``: the same with the C FMUs (no Python inside);
* ``GacppWalkOn.fmu`` (the three role FMUs in fmpy's container) and ``GacppWalkOn.ssp`` (SSP
  1.0), written by :func:`gacpp.fmu.packaging.package_system` as ``gacpp package`` writes them.
  Both couple the FMUs with a Jacobi scheme, so they are built with the plant's one-sample
  ``delay`` effect off, baked into the packaged plant's start values: the coupling itself
  supplies that sample, and the packaged loop then equals the contract's Gauss-Seidel walkon
  loop in any tool, whether it applies the SSP's parameter set or not;
* a stamp with the digest of the sources (:func:`is_current`).

The default FMU of each role is :data:`gacpp.cosim.roles.DEFAULT_MODELS`.
"""

from __future__ import annotations

import logging
import tempfile
from pathlib import Path

from fmpy import read_model_description

from gacpp.cosim.roles import DEFAULT_MODELS, NATIVE_MODELS, default_fmus
from gacpp.files import atomic_write
from gacpp.fmu.builder import build_fmu
from gacpp.fmu.catalog import PACKAGED_PARAMETERS, PYTHON_FMUS, STAMP, PythonFmu, is_current
from gacpp.fmu.description import fmu_readme
from gacpp.fmu.native import NATIVE_FMUS, NativeFmu, build_native, native_spec
from gacpp.fmu.packaging import package_system
from gacpp.fmu.references import REF_DURATION, reference_signals, write_reference_files
from gacpp.fmu.sources import fmu_src_file, sources_digest, sources_fingerprint

__all__ = ["PythonFmu", "PYTHON_FMUS", "PACKAGED_PARAMETERS", "STAMP", "FMI3_DIR", "NATIVE_SYSTEM", "NATIVE_MODELS",
           "role_fmus", "build_all", "build_python_fmu", "build_native_fmu", "is_current", "ensure_built"]

logger = logging.getLogger(__name__)

FMI3_DIR = "fmi3"

#: the all-native packaged system: the C FMU of each role (the same loop as GacppWalkOn, in C)
NATIVE_SYSTEM = "GacppWalkOnC"
"""The folder of ``build/`` that holds the FMI 3.0 builds of the C FMUs, under the same names."""


def build_python_fmu(spec: PythonFmu, out_dir: str | Path, *, shim: bool | None = None) -> Path:
    """Build one pythonfmu FMU of :data:`PYTHON_FMUS` with its documentation; returns its path.

    The documentation tables the built FMU's variables, so a first build without it gives the
    model description they are read from.
    """
    script = fmu_src_file(spec.script)
    kw = {} if shim is None else {"shim": shim}
    common = dict(model_name=spec.model, packages=spec.packages, requirements=spec.requirements, **kw)
    with tempfile.TemporaryDirectory(prefix="gacpp-build-") as tmp:
        md = read_model_description(str(build_fmu(script, tmp, **common)), validate=False)
    return build_fmu(script, out_dir, readme=fmu_readme(script, md, spec.notes), **common)


def build_native_fmu(model: str | NativeFmu, out_dir: str | Path, *, shim: bool | None = None,
                     fmi_version: int = 2) -> Path | None:
    """Build one C FMU of :data:`gacpp.fmu.native.NATIVE_FMUS` (None without a C compiler); the
    pythonfmu FMU whose contract it takes is built first, in a temporary folder."""
    spec = native_spec(model) if isinstance(model, str) else model
    if spec.mirrors is None:
        return build_native(spec, out_dir, fmi_version=fmi_version)
    python = next(p for p in PYTHON_FMUS if p.model == spec.mirrors)
    with tempfile.TemporaryDirectory(prefix="gacpp-build-") as tmp:
        kw = {} if shim is None else {"shim": shim}
        mirrored = build_fmu(fmu_src_file(python.script), tmp, model_name=python.model, packages=python.packages,
                             requirements=python.requirements, **kw)
        return build_native(spec, out_dir, mirrored=mirrored, fmi_version=fmi_version)


def build_all(out_dir: str | Path = "build", *, references: bool = True, packages: bool = True,
              shim: bool | None = None) -> dict[str, Path]:
    """Build every FMU of the project into ``out_dir`` (see the module docstring); returns
    ``{name: path}``. ``packages=False`` leaves out the container and the SSP, ``references=False``
    the cross-check files."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    built: dict[str, Path] = {}
    for spec in PYTHON_FMUS:
        missing = spec.missing()
        if missing:  # an optional FMU whose extra is not installed
            logger.warning("%s.fmu not built: %s not installed (pip install 'gacpp[%s]')", spec.model,
                           ", ".join(missing), spec.extra)
            continue
        built[spec.model] = build_python_fmu(spec, out, shim=shim)
        logger.info("built %s", built[spec.model])
    for native in NATIVE_FMUS:  # the C FMUs, FMI 2.0 and 3.0, when a C compiler is present
        path = build_native(native, out, mirrored=built.get(native.mirrors))
        if path is not None:
            built[native.model] = path
        path = build_native(native, out / FMI3_DIR, mirrored=built.get(native.mirrors), fmi_version=3)
        if path is not None:
            built[f"{FMI3_DIR}/{native.model}"] = path
    if packages:  # what `gacpp package --out DIR` writes for the project's FMUs
        roles = {role: built[model] for role, model in DEFAULT_MODELS.items()}
        written = package_system(roles, out, parameters=PACKAGED_PARAMETERS)
        built["GacppWalkOn.fmu"], built["GacppWalkOn.ssp"] = written["container"], written["ssp"]
        if all(model in built for model in NATIVE_MODELS.values()):  # the C FMUs only: no Python inside
            native = {role: built[model] for role, model in NATIVE_MODELS.items()}
            written = package_system(native, out, parameters=PACKAGED_PARAMETERS, name=NATIVE_SYSTEM)
            built[f"{NATIVE_SYSTEM}.fmu"], built[f"{NATIVE_SYSTEM}.ssp"] = written["container"], written["ssp"]
    if references:
        refs = reference_signals()
        Ts = refs["_meta"]["Ts"]
        for model in DEFAULT_MODELS.values():
            write_reference_files(out, model, refs[model]["out"], step_size=Ts, rel_tol=1e-6,
                                  start_time=0.0, stop_time=REF_DURATION - Ts, inputs=refs[model]["in"])
    atomic_write(out / STAMP, f"{sources_digest()}\n{sources_fingerprint()}\n")
    return built


def role_fmus(build_dir: str | Path = "build") -> list[tuple[str, Path]]:
    """``(role, path)`` of every FMU of the registry that is in ``build_dir``: the pythonfmu FMUs
    and the C FMUs, FMI 2.0 and 3.0 (what ``gacpp check --registry`` checks, and ``.ci/run``)."""
    out = Path(build_dir)
    found = [(spec.role, out / f"{spec.model}.fmu") for spec in PYTHON_FMUS]
    for native in NATIVE_FMUS:
        found += [(native.role, out / f"{native.model}.fmu"), (native.role, out / FMI3_DIR / f"{native.model}.fmu")]
    return [(role, path) for role, path in found if path.is_file()]


def ensure_built(out_dir: str | Path = "build", *, announce=None) -> dict[str, Path]:
    """The project's role FMUs in ``out_dir`` (``{role: path}``), built first when missing or
    built from other sources; ``announce(text)`` is called before a build."""
    if not is_current(out_dir):
        if announce is not None:
            announce(f"building the FMUs into {out_dir}/ (missing, or built from other sources) ...")
        build_all(out_dir)
    return default_fmus(out_dir)
