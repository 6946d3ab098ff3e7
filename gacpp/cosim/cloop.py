"""The master's stepping loop compiled from ``gacpp/cosim/csrc/cosim_steps.c``, loaded with ctypes.

:func:`load` compiles the source once per version (the file name carries a hash of the source,
the FMI header and the compiler) into the cache directory and returns the library, or None when
it cannot: not a POSIX system, no C compiler, fmpy's FMI headers missing, or the compiler
failing. The master then runs its Python loop, which makes the same FMI calls in the same order
and gives the same results, only slower (``summary.json`` and ``python benchmarks/fmu_step.py``
say which loop ran; ``GACPP_MASTER_LOOP=python`` measures the other).

``GACPP_MASTER_LOOP=python`` forces the Python loop, ``=c`` makes a failure to compile an error.
The cache is ``$GACPP_CACHE_DIR``, else ``$XDG_CACHE_HOME/gacpp``, else ``~/.cache/gacpp``, and
only when it is a directory of this user that no one else can write (made 0700); otherwise a
private directory under the temporary folder. A cached library is loaded only when it is owned
by this user, writable by it only, and its content matches the hash in its name; anything else
is rebuilt (this user's) or ignored (another's). The library is compiled to a temporary name and
renamed, so processes compiling at the same time (Dask workers) never load a half-written file.
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import platform
import stat
import sys
import tempfile
import threading
from pathlib import Path
from typing import Optional

from gacpp.errors import FmuBuildError, LoopUnavailableError
from gacpp.files import replacing
from gacpp.toolchain import compile_shared_library, find_c_compiler, fmi2_header_dir

__all__ = ["GacppOp", "GacppRecord", "OP_GET", "OP_SET", "OP_STEP", "OP_RECORD", "KIND_REAL", "KIND_INT", "KIND_BOOL",
           "STOP_NONE", "STOP_STATUS", "STOP_RECORD_FULL", "STOP_UNKNOWN_OP",
           "load", "loop_choice", "cache_dir", "library_name"]

logger = logging.getLogger(__name__)

OP_GET, OP_SET, OP_STEP, OP_RECORD = 0, 1, 2, 3
KIND_REAL, KIND_INT, KIND_BOOL = 0, 1, 2
STOP_NONE, STOP_STATUS, STOP_RECORD_FULL, STOP_UNKNOWN_OP = 0, 1, 2, 3  # why gacpp_cosim_steps returned

_SOURCE = Path(__file__).resolve().parent / "csrc" / "cosim_steps.c"
_HEADERS = ("fmi2FunctionTypes.h", "fmi2TypesPlatform.h", "fmi3FunctionTypes.h", "fmi3PlatformTypes.h")
# -ffp-contract=off: the unit conversions (a * x + b) round as in the Python loop, FMA or not
_CFLAGS = ("-std=c99", "-O2", "-fPIC", "-shared", "-ffp-contract=off", "-Wall", "-Wextra", "-Werror")
_ENV_LOOP = "GACPP_MASTER_LOOP"


class GacppOp(ctypes.Structure):
    _fields_ = [
        ("op", ctypes.c_int),
        ("kind", ctypes.c_int),
        ("fn", ctypes.c_void_p),
        ("c", ctypes.c_void_p),
        ("vr", ctypes.c_void_p),
        ("n", ctypes.c_size_t),
        ("buf", ctypes.c_void_p),
        ("src", ctypes.c_void_p),
        ("last", ctypes.c_void_p),
        ("have_last", ctypes.c_int),
        ("fmi", ctypes.c_int),
        ("substeps", ctypes.c_int),
        ("tmp", ctypes.c_void_p),
        ("nconv", ctypes.c_size_t),
        ("conv_index", ctypes.c_void_p),
        ("conv_factor", ctypes.c_void_p),
        ("conv_offset", ctypes.c_void_p),
    ]


class GacppRecord(ctypes.Structure):
    _fields_ = [
        ("ncols", ctypes.c_size_t),
        ("col", ctypes.c_void_p),
        ("kind", ctypes.c_void_p),
        ("rows", ctypes.c_void_p),
        ("capacity", ctypes.c_size_t),
        ("count", ctypes.c_size_t),
    ]


def loop_choice() -> str:
    """``auto`` (C when it compiles), ``c`` or ``python``, from ``$GACPP_MASTER_LOOP``."""
    value = os.environ.get(_ENV_LOOP, "auto").strip().lower() or "auto"
    if value not in ("auto", "c", "python"):
        raise ValueError(f"{_ENV_LOOP}={value!r}: expected auto, c or python")
    return value


def cache_dir() -> Path:
    env = os.environ.get("GACPP_CACHE_DIR")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "gacpp"


_lock = threading.Lock()
_loaded: dict[str, Optional[ctypes.CDLL]] = {}


def load() -> Optional[ctypes.CDLL]:
    """The compiled loop (``gacpp_cosim_steps`` with its argument types set), or None."""
    choice = loop_choice()
    if choice == "python":
        return None
    with _lock:
        if "lib" not in _loaded:
            try:
                _loaded["lib"] = _compile_and_load()
            except _Unavailable as exc:
                if choice == "c":
                    raise LoopUnavailableError(f"{_ENV_LOOP}=c but the C loop is unavailable: {exc}") from None
                logger.info("the master runs its Python loop: %s", exc)
                _loaded["lib"] = None
                _loaded["why"] = str(exc)
        if _loaded["lib"] is None and choice == "c":  # failed before, under "auto"
            raise LoopUnavailableError(f"{_ENV_LOOP}=c but the C loop is unavailable: {_loaded.get('why')}")
        return _loaded["lib"]


class _Unavailable(Exception):
    pass


def _compile_and_load() -> ctypes.CDLL:
    if os.name != "posix":
        raise _Unavailable(f"the C loop is built on POSIX systems only (this is {sys.platform})")
    compiler = find_c_compiler()
    headers = fmi2_header_dir()
    if compiler is None:
        raise _Unavailable("no C compiler: neither `cc` nor `gcc` is on PATH")
    if headers is None or not all((headers / name).is_file() for name in _HEADERS):
        raise _Unavailable("fmpy's FMI 2.0 and 3.0 headers (fmpy/c-code) were not found")
    if not _SOURCE.is_file():
        raise _Unavailable(f"{_SOURCE} is missing")
    prefix = library_name(compiler, headers)
    target = data = None
    for directory in (cache_dir(), Path(tempfile.gettempdir()) / f"gacpp-cache-{os.getuid()}"):
        try:
            _private_directory(directory)
            target = _cached(directory, prefix)
            if target is None:
                if data is None:
                    data = _compile(compiler, headers)
                target = directory / library_file(prefix, data)
                _write_atomically(data, target)
            break
        except OSError as exc:  # a read-only or shared cache: try the next place
            logger.debug("cannot use %s for the C loop: %s", directory, exc)
    if target is None:
        raise _Unavailable("no private, writable cache directory for the compiled loop")
    try:
        # PyDLL: the loop runs with the GIL held, so that pythonfmu FMUs do not release and
        # re-take it around each of their calls
        lib = ctypes.PyDLL(str(target))
    except OSError as exc:  # e.g. a cache shared with another kind of machine
        raise _Unavailable(f"cannot load {target}: {exc}") from None
    fn = lib.gacpp_cosim_steps
    fn.restype = ctypes.c_int
    fn.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p, ctypes.c_long, ctypes.c_long,
                   ctypes.c_double, ctypes.POINTER(ctypes.c_long), ctypes.POINTER(ctypes.c_size_t),
                   ctypes.POINTER(ctypes.c_int)]
    return lib


def _private_directory(directory: Path) -> None:
    """``directory`` as a directory of this user that no one else can write (made 0700 when
    missing); OSError otherwise. A library planted in a shared cache is never loaded."""
    if not directory.exists():
        directory.parent.mkdir(parents=True, exist_ok=True)
        directory.mkdir(mode=0o700, exist_ok=True)
    info = directory.lstat()
    if not stat.S_ISDIR(info.st_mode) or info.st_uid != os.getuid() or info.st_mode & 0o022:
        raise OSError(f"{directory} is not a directory of this user that only it can write")


def library_file(prefix: str, data: bytes) -> str:
    """The cached library's file name: what it is made from (``prefix``) and its own content's hash."""
    return f"{prefix}-{hashlib.sha256(data).hexdigest()[:16]}.so"


def _cached(directory: Path, prefix: str) -> Optional[Path]:
    """The cached library for ``prefix`` whose content matches the hash in its name, owned by this
    user and writable by it only; other candidates of this user are removed (stale or damaged),
    those of another user are left alone and never loaded."""
    for path in sorted(directory.glob(f"{prefix}-*.so")):
        try:
            info = path.lstat()
            ours = info.st_uid == os.getuid()
            if ours and stat.S_ISREG(info.st_mode) and not info.st_mode & 0o022 \
                    and path.name == library_file(prefix, path.read_bytes()):
                return path
            if ours:
                path.unlink()
        except OSError as exc:
            logger.debug("cached loop %s not used: %s", path, exc)
    return None


def library_name(compiler: str, headers: Path) -> str:
    """What the compiled loop is made from, as a name: the prefix of :func:`library_file`."""
    digest = hashlib.sha256()
    for part in (_SOURCE.read_bytes(), *[(headers / name).read_bytes() for name in _HEADERS], compiler.encode(),
                 f"{sys.platform} {platform.machine()}".encode()):
        digest.update(part)
    return f"cosim_steps-{digest.hexdigest()[:16]}"


def _compile(compiler: str, headers: Path) -> bytes:
    try:
        return compile_shared_library(compiler, headers, _SOURCE.name, _SOURCE.read_bytes(), _CFLAGS,
                                      what="the master's C loop")
    except FmuBuildError as exc:
        raise _Unavailable(str(exc)[:800]) from None


def _write_atomically(data: bytes, target: Path) -> None:
    with replacing(target, mode=0o700) as tmp:  # owner only, like the directory
        tmp.write_bytes(data)
