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

    from gacpp.fmu.native import build_c_plant
    fmu = build_c_plant("build")          # build/ExoKneeIdealC.fmu, or None (no compiler)
    # gacpp simulate --plant build/ExoKneeIdealC.fmu --scenario ideal
"""

from __future__ import annotations

import hashlib
import logging
import os
import sys
import uuid
from pathlib import Path

from gacpp.errors import FmuBuildError
from gacpp.fmu.builder import write_archive
from gacpp.fmu.description import readme_entries
from gacpp.fmu.sources import fmu_src_file
from gacpp.toolchain import compile_shared_library, find_c_compiler, fmi2_header_dir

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


def c_plant_dir() -> Path:
    """``fmu_src/c_plant`` (the C source, the model description template, the readme);
    :class:`gacpp.errors.MissingFileError` when it is not there."""
    fmu_src_file("c_plant", SOURCE_NAME)
    fmu_src_file("c_plant", TEMPLATE_NAME)
    return fmu_src_file("c_plant")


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


def build_c_plant(out_dir: str | os.PathLike) -> Path | None:
    """Build ``ExoKneeIdealC.fmu`` into ``out_dir``; returns its path, or None (with a logged
    message saying why) when there is no C compiler, no fmpy headers, or the platform is not
    Linux.  A compile error or a model description that ``fmpy validate`` rejects raises
    :class:`gacpp.errors.FmuBuildError`; a half-written FMU never appears."""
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
        **readme_entries(readme, MODEL_NAME),
    }
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    final = write_archive(out / FMU_NAME, entries)
    logger.info("built %s (C source FMU, compiled with %s)", final, compiler)
    return final
