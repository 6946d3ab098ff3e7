"""Hosting one FMU with fmpy: read its model description, extract it safely, instantiate it.

Every part of the project that loads an FMU (the master, ``gacpp check``, the sweeps' workers)
goes through here, so that each check is made once:

* :func:`load_model_description` refuses a file that is not an FMU, with a message naming it;
* :func:`extract_fmu` refuses an archive whose entries would land outside the extraction folder
  (an absolute name, ``..``, a backslash, a link), and :func:`binary_path` refuses a
  ``modelIdentifier`` that is not a plain C identifier or a binary that does not resolve inside
  the extracted FMU: no library from outside the FMU is ever loaded (fmpy would ``dlopen``
  ``binaries/linux64/<modelIdentifier>.so`` as it comes, ``../`` included);
* :class:`HostedFmu` instantiates it with logging on (pythonfmu drops every message otherwise)
  and a logger that keeps the last messages, so that an error status can be reported with the
  FMU's own reason;
* :func:`fmi2_callbacks` makes the callbacks every instance gets: FMI 2.0 log messages are printf
  formats with variadic arguments, which a ctypes callback cannot read, so the logger is fmpy's
  native proxy (``fmpy.logging.addLoggerProxy``), which formats the message and calls Python.
"""

from __future__ import annotations

import ctypes
import itertools
import logging
import os
import shutil
import sys
import tempfile
import threading
import zipfile
from pathlib import Path, PurePosixPath
from typing import Callable, Optional

from gacpp.errors import FmuError, UnsafeFmuError

__all__ = ["STATUS_NAMES", "PLATFORM", "PLATFORM3", "load_model_description", "extract_fmu", "binary_path", "HostedFmu",
           "HostedFmu3", "fmi_major", "status_name", "fmi2_callbacks", "release_callbacks", "install_logger_proxy"]

logger = logging.getLogger(__name__)

#: fmi2Status values by number
STATUS_NAMES = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")

#: the FMI 2.0 platform folder of this machine
PLATFORM = "linux64" if sys.platform.startswith("linux") else ("darwin64" if sys.platform == "darwin" else "win64")
#: the FMI 3.0 platform tuple of this machine (x86-64 machines: the ones the project builds for)
PLATFORM3 = {"linux64": "x86_64-linux", "darwin64": "x86_64-darwin", "win64": "x86_64-windows"}[PLATFORM]
_EXTENSION = {"linux64": ".so", "darwin64": ".dylib", "win64": ".dll"}[PLATFORM]


def status_name(status: int) -> str:
    return STATUS_NAMES[status] if 0 <= status < len(STATUS_NAMES) else str(status)


#: model descriptions read in this process, by (path, size, modification time): a run reads each
#: FMU's twice (parameters, then instantiation), a sweep worker once per run
_DESCRIPTIONS: dict[tuple, object] = {}


def load_model_description(path: str | os.PathLike, role: Optional[str] = None):
    """Read an FMU's model description; FmuError naming the file when it is not a usable FMU.
    The object is shared by later calls for the same unchanged file: treat it as read-only."""
    from fmpy import read_model_description

    path = Path(path)
    where = f"{role} FMU" if role else "FMU"
    if not path.is_file():
        raise FmuError(f"{where} not found: {path}")
    st = path.stat()
    key = (str(path.resolve()), st.st_size, st.st_mtime_ns)
    md = _DESCRIPTIONS.get(key)
    if md is not None:
        return md
    if not zipfile.is_zipfile(path):
        raise FmuError(f"{path} is not an FMU (not a zip archive)")
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as exc:  # fmpy raises plain Exceptions for missing or invalid XML
        raise FmuError(f"{path} is not an FMU: {exc}") from None
    for interface in (md.coSimulation, md.modelExchange):
        if interface is not None:
            _plain_identifier(interface.modelIdentifier, path)
    if len(_DESCRIPTIONS) > 64:
        _DESCRIPTIONS.clear()
    _DESCRIPTIONS[key] = md
    return md


def _plain_identifier(ident, fmu) -> str:
    """The modelIdentifier, which names the binary: a plain C identifier, or UnsafeFmuError
    (``../../elsewhere/evil`` would make fmpy load a library outside the FMU)."""
    ident = ident or ""
    if not (ident.isidentifier() and ident.isascii()):
        raise UnsafeFmuError(f"{fmu}: modelIdentifier {ident!r} is not a plain identifier; refused before "
                             "loading any library")
    return ident


def _unsafe_entry(info: zipfile.ZipInfo) -> Optional[str]:
    name = info.filename
    if "\\" in name:
        return "contains a backslash"
    pure = PurePosixPath(name)
    if pure.is_absolute() or name.startswith("/"):
        return "is an absolute path"
    if ".." in pure.parts:
        return "leaves the archive's folder (..)"
    if (info.external_attr >> 16) & 0o170000 == 0o120000:
        return "is a symbolic link"
    return None


def extract_fmu(path: str | os.PathLike, dest: Optional[str | os.PathLike] = None, *,
                prefix: str = "gacpp-fmu-") -> Path:
    """Extract the FMU into ``dest`` (default: a new temporary folder); UnsafeFmuError naming the
    first entry that would not land inside it."""
    path = Path(path)
    with zipfile.ZipFile(path) as archive:
        for info in archive.infolist():
            why = _unsafe_entry(info)
            if why:
                raise UnsafeFmuError(f"{path}: the archive entry {info.filename!r} {why}; refused")
        target = Path(dest) if dest is not None else Path(tempfile.mkdtemp(prefix=prefix))
        target.mkdir(parents=True, exist_ok=True)
        try:
            archive.extractall(target)
        except BaseException:
            if dest is None:
                shutil.rmtree(target, ignore_errors=True)
            raise
    return target


def fmi_major(md) -> int:
    """2 or 3: the major FMI version of a model description."""
    return 3 if str(getattr(md, "fmiVersion", "")).startswith("3.") else 2


def binary_path(md, unzip: str | os.PathLike, fmu: str | os.PathLike = "the FMU", interface: str | None = None) -> Path:
    """The binary of this platform inside the extracted FMU ``unzip`` for ``interface`` (``cs``
    or ``me``; default: co-simulation when the FMU has it, else Model Exchange).

    UnsafeFmuError when the ``modelIdentifier`` is not a plain C identifier or the binary does
    not resolve inside ``unzip`` (a link pointing out of it); FmuError when there is none.
    """
    if interface is None:
        interface = "cs" if md.coSimulation is not None else "me"
    found = md.coSimulation if interface == "cs" else md.modelExchange
    if found is None:
        raise FmuError(f"{fmu} has no {'co-simulation' if interface == 'cs' else 'Model Exchange'} interface")
    ident = _plain_identifier(found.modelIdentifier, fmu)
    folder = PLATFORM3 if fmi_major(md) == 3 else PLATFORM
    root = Path(unzip).resolve()
    binary = root / "binaries" / folder / f"{ident}{_EXTENSION}"
    resolved = binary.resolve()
    if not resolved.is_relative_to(root):
        raise UnsafeFmuError(f"{fmu}: binaries/{folder}/{ident}{_EXTENSION} resolves to {resolved}, outside the "
                             "FMU; refused")
    if not resolved.is_file():
        raise FmuError(f"{fmu} has no binary for this platform: binaries/{folder}/{ident}{_EXTENSION} is missing")
    return binary


# ------------------------------------------------------------------------------------------------
# log messages: one native formatting proxy, one Python dispatcher
# ------------------------------------------------------------------------------------------------
# fmpy's proxy keeps a single Python logger for the whole process (the one registered last), so
# every instance registers the same module-level dispatcher, and each instance's callbacks carry
# its own key as componentEnvironment, which FMI 2.0 FMUs pass back on every log call.
_LOG_TARGETS: dict[int, Callable[[int, str, str], None]] = {}
_LOG_KEYS = itertools.count(1)
_LOG_LOCK = threading.Lock()


def _dispatch(env, _instance, status, category, message) -> None:
    target = _LOG_TARGETS.get(env or 0)
    text = message.decode("utf-8", "replace") if message else ""
    if target is None:  # an instance made elsewhere in this process (fmpy's default callbacks)
        logger.debug("FMU [%s]: %s", status_name(status), text)
        return
    target(status, category.decode("utf-8", "replace") if category else "", text)


_DISPATCHER = None


def fmi2_callbacks(log: Callable[[int, str, str], None]):
    """``(callbacks, key)``: fmi2CallbackFunctions whose logger formats each message (fmpy's native
    proxy) and calls ``log(status, category, text)``; calloc/free for memory. Keep ``callbacks``
    alive as long as the instance, and give ``key`` to :func:`release_callbacks` after freeing it."""
    from fmpy import calloc, free
    from fmpy.fmi2 import (
        fmi2CallbackAllocateMemoryTYPE,
        fmi2CallbackFreeMemoryTYPE,
        fmi2CallbackFunctions,
        fmi2CallbackLoggerTYPE,
    )

    global _DISPATCHER
    with _LOG_LOCK:
        if _DISPATCHER is None:
            _DISPATCHER = fmi2CallbackLoggerTYPE(_dispatch)
        key = next(_LOG_KEYS)
        _LOG_TARGETS[key] = log
        cb = fmi2CallbackFunctions()
        cb.logger = _DISPATCHER
        try:
            from fmpy.logging import addLoggerProxy

            addLoggerProxy(ctypes.byref(cb))  # cb.logger becomes the native proxy of _DISPATCHER
        except (ImportError, OSError, AttributeError) as exc:  # no proxy: formats arrive unformatted
            logger.debug("fmpy's logger proxy is unavailable (%s); FMU messages are not formatted", exc)
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    cb.componentEnvironment = ctypes.c_void_p(key)
    return cb, key


def install_logger_proxy() -> None:
    """Make the project's dispatcher fmpy's proxy target again (after code that registered
    another logger with ``addLoggerProxy``)."""
    cb, key = fmi2_callbacks(lambda *_: None)
    release_callbacks(key)


def release_callbacks(key: int) -> None:
    """Forget the logger of :func:`fmi2_callbacks` ``key`` (after fmi2FreeInstance)."""
    with _LOG_LOCK:
        _LOG_TARGETS.pop(key, None)


class HostedFmu:
    """One instance of an extracted FMU through fmpy's ``FMU2Slave``, logging on.

    ``messages`` keeps the last 50 ``(status, text)`` the FMU logged; :meth:`check` raises
    FmuError for a status above fmi2Warning with the FMU's last error message.
    """

    def __init__(self, md, unzip: str | os.PathLike, instance_name: str, *, what: str = "FMU",
                 logging_on: bool = True, log_name: Optional[str] = None):
        from fmpy.fmi2 import FMU2Slave

        self.md, self.what = md, what
        self.messages: list[tuple[int, str]] = []
        binary_path(md, unzip, what)  # refuses a library from outside the FMU before fmpy loads it
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=str(unzip), modelIdentifier=md.coSimulation.modelIdentifier,
                             instanceName=instance_name)
        name = log_name or what

        def log(status, _category, text):
            self.messages.append((status, text))
            del self.messages[:-50]
            # errors reach the user in the FmuError message; here they are detail for -v
            logger.log(logging.INFO if status >= 1 else logging.DEBUG, "%s [%s]: %s", name, status_name(status), text)

        self._callbacks, self._log_key = fmi2_callbacks(log)  # kept alive as long as the instance
        try:
            self.fmu.instantiate(callbacks=self._callbacks, loggingOn=logging_on)
        except Exception as exc:
            release_callbacks(self._log_key)
            raise FmuError(f"{what}: instantiation failed: {self.last_message() or exc}") from None
        self.dll = self.fmu.dll
        self.c = self.fmu.component

    def last_message(self) -> str:
        """The last error (or, without one, the last message) the FMU logged."""
        errors = [m for s, m in self.messages if s >= 2]
        return errors[-1] if errors else (self.messages[-1][1] if self.messages else "")

    def check(self, status: int, call: str) -> None:
        """FmuError naming the call and the FMU's reason for a status above fmi2Warning."""
        if status > 1:
            reason = self.last_message()
            raise FmuError(f"{self.what}: {call} returned {status_name(status)}" + (f": {reason}" if reason else ""))

    def free(self) -> None:
        """fmi2FreeInstance (idempotent)."""
        if getattr(self.fmu, "component", None) is not None:
            try:
                self.fmu.freeInstance()
            finally:
                self.fmu.component = None
                release_callbacks(self._log_key)


class HostedFmu3(HostedFmu):
    """One instance of an extracted FMI 3.0 co-simulation FMU through fmpy's ``FMU3Slave``,
    logging on; the same messages, :meth:`check` and :meth:`free` as :class:`HostedFmu`.
    FMI 3.0 log messages arrive formatted, so no proxy is needed."""

    def __init__(self, md, unzip: str | os.PathLike, instance_name: str, *, what: str = "FMU",
                 logging_on: bool = True, log_name: Optional[str] = None):
        from fmpy.fmi3 import FMU3Slave

        self.md, self.what = md, what
        self.messages = []
        binary_path(md, unzip, what, "cs")
        self.fmu = FMU3Slave(guid=md.guid, unzipDirectory=str(unzip), modelIdentifier=md.coSimulation.modelIdentifier,
                             instanceName=instance_name)
        name = log_name or what

        def log(_env, status, _category, message):
            text = message.decode("utf-8", "replace") if message else ""
            self.messages.append((status, text))
            del self.messages[:-50]
            logger.log(logging.INFO if status >= 1 else logging.DEBUG, "%s [%s]: %s", name, status_name(status), text)

        self._log_key = 0
        try:
            self.fmu.instantiate(loggingOn=logging_on, logMessage=log)
        except Exception as exc:
            raise FmuError(f"{what}: instantiation failed: {self.last_message() or exc}") from None
        self.dll = self.fmu.dll
        self.c = self.fmu.component

