"""The FMI shim in front of pythonfmu's binary (``fmu_src/shim/gacpp_fmi2_shim.c``).

On Linux, with a C compiler and fmpy's FMI headers, the shim is compiled (once per process and
source; its output is deterministic) and becomes the FMU's binary; pythonfmu's own binary stays
beside it as ``pythonfmu-export.so``. The shim turns the slave's logged refusals into real
fmi2Error statuses, answers get/set in step mode from its value mirror, loads libpython by itself
for non-Python hosts (the candidates are written to ``resources/gacpp_libpython.txt``) and fixes
pythonfmu's exit crash. Why, and what it does per call: its header comment and
``fmu_src/README.md``.

The layout of the value mirror block, which the shim and the slave base share, is defined once,
by the tables ``MIRROR_FIELDS`` and ``MIRROR_CONSTANTS`` of ``fmu_src/base/mirror.py``: the slave
base makes its ctypes structure from them, and :func:`mirror_header` writes them as the C header
``gacpp_shim_mirror.h`` that the shim includes, at every compile. The tables are read from the
file as literals: this room handles ``fmu_src`` as files.
"""

from __future__ import annotations

import ast
import hashlib
import logging
import sys
import sysconfig
from pathlib import Path
from typing import Optional, Sequence

from gacpp.errors import FmuBuildError, MissingFileError
from gacpp.fmu.sources import fmu_src_file
from gacpp.toolchain import compile_shared_library, find_c_compiler, fmi2_header_dir

__all__ = ["SHIM_INNER_BINARY", "SHIM_LIBPYTHON_RESOURCE", "SHIM_MIRROR_HEADER", "shim_toolchain", "mirror_tables",
           "mirror_header", "compile_shim", "install_shim"]

logger = logging.getLogger(__name__)

SHIM_INNER_BINARY = "pythonfmu-export.so"
"""Name of pythonfmu's own binary in ``binaries/linux64/`` when the shim is the FMU's binary."""
SHIM_LIBPYTHON_RESOURCE = "gacpp_libpython.txt"
"""Resource file listing the libpython candidates the shim loads in a non-Python host."""
SHIM_MIRROR_HEADER = "gacpp_shim_mirror.h"
"""The header with the value mirror's layout, written beside the shim source for each compile."""
_SHIM_SOURCE_NAME = "gacpp_fmi2_shim.c"
_SHIM_CFLAGS = ("-std=c99", "-O2", "-fPIC", "-shared", "-fvisibility=hidden", "-Wall", "-Wextra", "-Werror")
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


_MIRROR_TABLES = ("MIRROR_FIELDS", "MIRROR_CONSTANTS")


def mirror_tables(path: Optional[Path] = None) -> tuple[tuple, tuple]:
    """``(MIRROR_FIELDS, MIRROR_CONSTANTS)`` of ``path`` (default ``fmu_src/base/mirror.py``),
    read as literals without importing the file; FmuBuildError naming the file otherwise."""
    path = path if path is not None else fmu_src_file("base", "mirror.py")
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found = {}
    for node in tree.body:
        target = node.targets[0] if isinstance(node, ast.Assign) and len(node.targets) == 1 else None
        if isinstance(target, ast.Name) and target.id in _MIRROR_TABLES:
            try:
                found[target.id] = ast.literal_eval(node.value)
            except ValueError as exc:
                raise FmuBuildError(f"{path}: {target.id} must be a plain literal ({exc})") from None
    missing = [name for name in _MIRROR_TABLES if name not in found]
    if missing:
        raise FmuBuildError(f"{path} defines no {' and no '.join(missing)}: the value mirror's layout is unknown")
    for name, second in (("MIRROR_FIELDS", str), ("MIRROR_CONSTANTS", int)):
        for row in found[name]:
            if not (isinstance(row, tuple) and len(row) == 3 and isinstance(row[0], str)
                    and type(row[1]) is second and isinstance(row[2], str)):
                raise FmuBuildError(f"{path}: {name} row {row!r} is not (name, {second.__name__}, description)")
    return found["MIRROR_FIELDS"], found["MIRROR_CONSTANTS"]


def _c_comment(text: str) -> str:
    if "*/" in text:
        raise FmuBuildError(f"mirror layout: the description {text!r} contains '*/'")
    return f"/* {text} */"


def _c_declaration(name: str, ctype: str) -> str:
    """``int active``, ``void *const *pull_name``, ``char reason[MIRROR_REASON_SIZE]``."""
    if not (name.isidentifier() and name.isascii()):
        raise FmuBuildError(f"mirror layout: field name {name!r} is not a C identifier")
    base, bracket, size = ctype.partition("[")
    if bracket:
        return f"{base} {name}[{size}"
    return f"{ctype}{name}" if ctype.endswith("*") else f"{ctype} {name}"


def mirror_header(fields: Sequence[tuple], constants: Sequence[tuple]) -> str:
    """The C header with the value mirror's layout: every constant as a ``#define``, and the
    struct ``ShimMirror`` with the fields in order (:func:`mirror_tables` gives both)."""
    lines = ["/* gacpp_shim_mirror.h: the layout of the value mirror block shared by the FMI shim and the",
             "   slave base, written by gacpp.fmu.shim.mirror_header from MIRROR_FIELDS and MIRROR_CONSTANTS",
             "   in fmu_src/base/mirror.py for each compile of the shim (change the tables there). */",
             "#ifndef GACPP_SHIM_MIRROR_H", "#define GACPP_SHIM_MIRROR_H", "", "#include <stddef.h>", ""]
    for name, value, meaning in constants:
        if not (name.isidentifier() and name.isascii()):
            raise FmuBuildError(f"mirror layout: constant name {name!r} is not a C identifier")
        lines.append(f"#define {name} {value} {_c_comment(meaning)}")
    lines += ["", "typedef struct {"]
    lines += [f"    {_c_declaration(name, ctype)}; {_c_comment(what)}" for name, ctype, what in fields]
    lines += ["} ShimMirror;", "", "#endif", ""]
    return "\n".join(lines)


def compile_shim(compiler: str, headers: Path, source: Path) -> bytes:
    """The shim binary (compiled once per process, source and mirror layout; the output is
    deterministic). The mirror header is generated from ``fmu_src/base/mirror.py`` each time."""
    code = source.read_bytes()
    layout = mirror_header(*mirror_tables()).encode("utf-8")
    key = (compiler, str(headers), hashlib.sha256(code + b"\0" + layout).hexdigest())
    cached = _SHIM_CACHE.get(key)
    if cached is not None:
        return cached
    data = compile_shared_library(compiler, headers, _SHIM_SOURCE_NAME, code, _SHIM_CFLAGS, _SHIM_LIBS,
                                  what="the FMI shim", beside={SHIM_MIRROR_HEADER: layout})
    _SHIM_CACHE[key] = data
    return data


def install_shim(entries: dict[str, bytes], identifier: str, shim_binary: bytes) -> None:
    binary = f"binaries/linux64/{identifier}.so"
    if binary not in entries:
        raise FmuBuildError(f"the FMU has no {binary} to put behind the FMI shim")
    entries[f"binaries/linux64/{SHIM_INNER_BINARY}"] = entries.pop(binary)
    entries[binary] = shim_binary
    entries[f"resources/{SHIM_LIBPYTHON_RESOURCE}"] = _libpython_resource()
