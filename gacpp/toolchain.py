"""The C toolchain: compilers (the machine's, MinGW-w64 for win64), FMI headers, one compile helper.

The compile helper serves the FMU builds and the C loop. The FMI 2.0 and 3.0 headers are those
of the installed fmpy (``fmpy/c-code``); none is copied into the
repository or an FMU. ``compile_shared_library`` compiles in a fresh folder on relative names,
so no path of this machine enters a binary. It serves the FMI shim and the C FMUs
(``gacpp.fmu``) and the master's C loop (``gacpp.cosim.cloop``): a leaf module below both rooms,
so that neither imports the other for it. It imports nothing of the project but
:mod:`gacpp.errors`.
"""

from __future__ import annotations

import importlib.util
import logging
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Mapping, Optional, Sequence

from gacpp.errors import FmuBuildError

__all__ = ["find_c_compiler", "find_mingw", "fmi2_header_dir", "fmi3_header_dir", "compile_shared_library",
           "build_platform", "MINGW"]

logger = logging.getLogger(__name__)


MINGW = "x86_64-w64-mingw32-gcc"
"""The cross compiler of the win64 binaries (Debian: gcc-mingw-w64-x86-64)."""


def find_c_compiler() -> Optional[str]:
    """The machine's C compiler (``cc``, else ``gcc``), or None."""
    for name in ("cc", "gcc"):
        found = shutil.which(name)
        if found:
            return found
    return None


def find_mingw() -> Optional[str]:
    """The MinGW-w64 cross compiler for win64 (:data:`MINGW`) on PATH, or None."""
    return shutil.which(MINGW)


def _header_dir(header: str) -> Optional[Path]:
    spec = importlib.util.find_spec("fmpy")
    if spec is None or not spec.submodule_search_locations:
        return None
    for location in spec.submodule_search_locations:
        headers = Path(location) / "c-code"
        if (headers / header).is_file():
            return headers
    return None


def fmi2_header_dir() -> Optional[Path]:
    """``fmpy/c-code`` of the installed fmpy (its FMI 2.0 headers), or None."""
    return _header_dir("fmi2Functions.h")


def fmi3_header_dir() -> Optional[Path]:
    """``fmpy/c-code`` of the installed fmpy (its FMI 3.0 headers), or None."""
    return _header_dir("fmi3Functions.h")


def compile_shared_library(compiler: str, headers: Path, name: str, code: bytes, flags: Sequence[str],
                           libs: Sequence[str] = (), *, what: str,
                           beside: Optional[Mapping[str, bytes]] = None) -> bytes:
    """Compile one C source (``code``, file name ``name``) against the FMI headers into a shared
    library and return its bytes.

    The compiler runs in a fresh directory on relative names, so that no path of this machine
    enters the binary; ``beside`` are further files written there (``{file name: bytes}``, e.g.
    a generated header the source includes). FmuBuildError naming ``what`` and the command on
    failure; compiler warnings are logged.
    """
    with tempfile.TemporaryDirectory(prefix="gacpp_cc_") as tmp:
        for other, data in (beside or {}).items():
            (Path(tmp) / other).write_bytes(data)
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
