"""A knee plant FMU that is not made with Python: ``ExoKneeIdealC.fmu`` from C sources.

:func:`build_c_plant` compiles ``fmu_src/c_plant/exoknee_ideal.c`` (the ``ideal`` scenario of
:class:`plants.KneePlant`: the rigid two-phase plant, ETDRK4 with sub-steps, its own FMI 2.0
co-simulation state machine) with the machine's C compiler against the FMI 2.0 headers of the
installed fmpy (``fmpy/c-code``; never copied into the repository or the FMU), and writes a
*source* FMU: ``binaries/linux64/ExoKneeIdealC.so`` plus ``sources/exoknee_ideal.c``, the model
description from ``fmu_src/c_plant/modelDescription.xml`` and ``documentation/``.

The GUID is derived from the template and the C source (a UUID-5), replaced for the placeholder
``@GUID@`` in both, so the binary checks the GUID of the model description it ships with and two
builds of the same sources give byte-identical FMUs.  Without a C compiler (``cc`` or ``gcc`` on
PATH) or without fmpy's headers the build logs why and returns None: the caller skips this FMU.

    from gacpp.cplant import build_c_plant
    fmu = build_c_plant("build")          # build/ExoKneeIdealC.fmu, or None (no compiler)
    # gacpp simulate --plant build/ExoKneeIdealC.fmu --scenario ideal
"""

from __future__ import annotations

import hashlib
import html
import logging
import os
import sys
import uuid
import zipfile
from pathlib import Path

from .fmubuild import compile_shared_library, fmi2_header_dir, find_c_compiler, fmu_src_candidates

__all__ = ["MODEL_NAME", "FMU_NAME", "SOURCE_NAME", "TEMPLATE_NAME", "build_c_plant", "c_plant_dir",
           "compile_flags", "guid_of"]

logger = logging.getLogger(__name__)

MODEL_NAME = "ExoKneeIdealC"
FMU_NAME = f"{MODEL_NAME}.fmu"
SOURCE_NAME = "exoknee_ideal.c"
TEMPLATE_NAME = "modelDescription.xml"
README_NAME = "README.md"
GUID_PLACEHOLDER = "@GUID@"

# Portable C99; -ffp-contract=off keeps a*b+c from becoming an FMA on targets that have one, so
# the numbers do not depend on the machine's instruction set.  Hidden visibility: only the FMI
# functions (declared with default visibility by fmi2Functions.h) are exported.
_CFLAGS = ("-std=c99", "-O2", "-fPIC", "-shared", "-fvisibility=hidden", "-ffp-contract=off", "-Wall", "-Wextra")
_LIBS = ("-lm",)
_NAMESPACE = uuid.UUID("0b6f3c1e-9d2a-5c47-8e13-6a5d4b3c2f10")
_DATE = (1980, 1, 1, 0, 0, 0)  # fixed zip timestamps: reproducible archives


def c_plant_dir() -> Path:
    """``fmu_src/c_plant`` (the C source, the model description template, the readme);
    :class:`gacpp.fmubuild.MissingFileError` when it is not there."""
    candidates = fmu_src_candidates("c_plant")
    for c in candidates:
        if (c / SOURCE_NAME).is_file() and (c / TEMPLATE_NAME).is_file():
            return c
    from .fmubuild import MissingFileError

    raise MissingFileError(f"fmu_src/c_plant/{SOURCE_NAME} and {TEMPLATE_NAME} not found (looked in "
                           + ", ".join(str(c) for c in candidates) + ")")


def compile_flags() -> list[str]:
    """Flags of the compile command (``cc FLAGS -I<fmpy>/c-code exoknee_ideal.c -o X.so -lm``)."""
    return list(_CFLAGS)


def guid_of(template: str, source: str) -> str:
    """GUID of the FMU built from these two texts (placeholders still in)."""
    digest = hashlib.sha256(template.encode("utf-8") + b"\0" + source.encode("utf-8")).hexdigest()
    return str(uuid.uuid5(_NAMESPACE, digest))


def _compile(compiler: str, headers: Path, source: str) -> bytes:
    return compile_shared_library(compiler, headers, SOURCE_NAME, source.encode("utf-8"), _CFLAGS, _LIBS,
                                  what=SOURCE_NAME)


def _documentation(readme: str) -> dict[str, bytes]:
    page = ("<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>ExoKneeIdealC</title></head>\n"
            f"<body><pre>\n{html.escape(readme)}</pre></body></html>\n")
    return {"documentation/index.html": page.encode("utf-8"), "documentation/readme.md": readme.encode("utf-8")}


def build_c_plant(out_dir: str | os.PathLike) -> Path | None:
    """Build ``ExoKneeIdealC.fmu`` into ``out_dir``; returns its path, or None (with a logged
    message saying why) when there is no C compiler, no fmpy headers, or the platform is not
    Linux.  A compile error or a model description that ``fmpy validate`` rejects raises
    :class:`gacpp.fmubuild.FmuBuildError`; a half-written FMU never appears."""
    from .fmubuild import FmuBuildError

    if not sys.platform.startswith("linux"):
        logger.warning("%s not built: the C plant is built for linux64 only (this is %s)", FMU_NAME, sys.platform)
        return None
    compiler = find_c_compiler()
    if compiler is None:
        logger.warning("%s not built: no C compiler (neither `cc` nor `gcc` is on PATH); the C plant FMU is "
                       "skipped", FMU_NAME)
        return None
    headers = fmi2_header_dir()
    if headers is None:
        logger.warning("%s not built: the FMI 2.0 headers of fmpy (fmpy/c-code/fmi2Functions.h) were not found; "
                       "install fmpy", FMU_NAME)
        return None
    src_dir = c_plant_dir()
    template = (src_dir / TEMPLATE_NAME).read_text(encoding="utf-8")
    source = (src_dir / SOURCE_NAME).read_text(encoding="utf-8")
    for name, text in ((TEMPLATE_NAME, template), (SOURCE_NAME, source)):
        if GUID_PLACEHOLDER not in text:
            raise FmuBuildError(f"fmu_src/c_plant/{name} has no {GUID_PLACEHOLDER} placeholder")
    guid = guid_of(template, source)
    xml = template.replace(GUID_PLACEHOLDER, guid)
    csource = source.replace(GUID_PLACEHOLDER, guid)
    binary = _compile(compiler, headers, csource)
    readme_path = src_dir / README_NAME
    readme = readme_path.read_text(encoding="utf-8") if readme_path.is_file() else f"# {MODEL_NAME}\n"
    entries = {
        "modelDescription.xml": xml.encode("utf-8"),
        f"binaries/linux64/{MODEL_NAME}.so": binary,
        f"sources/{SOURCE_NAME}": csource.encode("utf-8"),
        **_documentation(readme),
    }
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    final = out / FMU_NAME
    part = out / (FMU_NAME + ".part")
    try:
        with zipfile.ZipFile(part, "w") as zf:
            for name in sorted(entries):
                info = zipfile.ZipInfo(name, date_time=_DATE)
                info.compress_type = zipfile.ZIP_DEFLATED
                info.external_attr = (0o755 if name.endswith(".so") else 0o644) << 16
                info.create_system = 3
                zf.writestr(info, entries[name])
        from fmpy.validation import validate_fmu

        problems = list(validate_fmu(str(part)))
        if problems:
            raise FmuBuildError(f"{FMU_NAME} does not validate: " + "; ".join(str(p).strip() for p in problems))
        os.replace(part, final)
    finally:
        if part.exists():
            part.unlink()
    logger.info("built %s (C source FMU, compiled with %s)", final, compiler)
    return final
