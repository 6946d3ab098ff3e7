"""The FMI shim in front of pythonfmu's binary (``fmu_src/shim/gacpp_fmi2_shim.c``).

On Linux, with a C compiler and fmpy's FMI headers, the shim is compiled (once per process and
source; its output is deterministic) and becomes the FMU's binary; pythonfmu's own binary stays
beside it as ``pythonfmu-export.so``. The shim turns the slave's logged refusals into real
fmi2Error statuses, answers get/set in step mode from its value mirror, loads libpython by itself
for non-Python hosts (the candidates are written to ``resources/gacpp_libpython.txt``) and fixes
pythonfmu's exit crash. Why, and what it does per call: its header comment and
``fmu_src/README.md``.
"""

from __future__ import annotations

import hashlib
import logging
import sys
import sysconfig
from pathlib import Path
from typing import Optional

from gacpp.errors import FmuBuildError, MissingFileError
from gacpp.fmu.sources import fmu_src_file
from gacpp.toolchain import compile_shared_library, find_c_compiler, fmi2_header_dir

__all__ = ["SHIM_INNER_BINARY", "SHIM_LIBPYTHON_RESOURCE", "shim_toolchain", "compile_shim", "install_shim"]

logger = logging.getLogger(__name__)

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


def _locate_shim_source() -> Optional[Path]:
    try:
        return fmu_src_file("shim", _SHIM_SOURCE_NAME)
    except MissingFileError:
        return None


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
        "# shim (after $GACPP_LIBPYTHON); written by gacpp.fmu.shim from the building interpreter.",
        *_libpython_candidates(),
    ]
    return ("\n".join(lines) + "\n").encode("utf-8")


def shim_toolchain(shim: Optional[bool], script: Path) -> Optional[tuple[str, Path, Path]]:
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


def compile_shim(compiler: str, headers: Path, source: Path) -> bytes:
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


def install_shim(entries: dict[str, bytes], identifier: str, shim_binary: bytes) -> None:
    binary = f"binaries/linux64/{identifier}.so"
    if binary not in entries:
        raise FmuBuildError(f"the FMU has no {binary} to put behind the FMI shim")
    entries[f"binaries/linux64/{SHIM_INNER_BINARY}"] = entries.pop(binary)
    entries[binary] = shim_binary
    entries[f"resources/{SHIM_LIBPYTHON_RESOURCE}"] = _libpython_resource()
