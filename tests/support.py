"""Helpers several test modules share: a time limit for a block, and one FMU host for the tests
that drive an FMU through fmpy's ctypes wrapper (:class:`FmuHost`)."""

from __future__ import annotations

import contextlib
import ctypes
import shutil
import signal
from pathlib import Path
from typing import Optional

from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)

from gacpp.cosim.hosting import fmi2_callbacks, release_callbacks

__all__ = ["within", "FmuHost", "fmi_status"]


@contextlib.contextmanager
def within(seconds):
    """Fail if the block takes longer than ``seconds`` (a hang becomes an error, not a stuck CI)."""
    def expired(_sig, _frame):
        raise TimeoutError(f"did not end within {seconds} s")
    old = signal.signal(signal.SIGALRM, expired)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def fmi_status(call) -> int:
    """The FMI status of ``call()``: fmpy raises FMICallException above fmi2Warning, else 0."""
    try:
        call()
    except FMICallException as exc:
        return exc.status
    return 0


class FmuHost:
    """One FMU instance through fmpy's ``FMU2Slave``, addressed by variable name, every message kept.

    Parameters
    ----------
    fmu
        The ``.fmu`` file.
    name
        The instance name.
    unzip
        The FMU extracted already (shared by several hosts, left in place); by default the host
        extracts it into a folder of its own, removed by :meth:`close`.
    instantiate
        Call fmi2Instantiate now (else :meth:`instantiate` does).
    logging_on
        The ``loggingOn`` argument of fmi2Instantiate.
    guid
        The GUID passed to fmi2Instantiate instead of the model description's.
    formatted
        True: the logger is :func:`gacpp.cosim.hosting.fmi2_callbacks`' (fmpy's native proxy
        formats each message as printf does, then one dispatcher, keyed by the instance's
        ``componentEnvironment``, calls this host). False: a plain ctypes callback that receives
        the format itself, kept in :attr:`raw`; :attr:`logs` then shows it as printf would print
        it without arguments ("%%" as "%").

    Attributes
    ----------
    logs
        ``(status, category, text)`` of every message, in order.
    raw
        The messages as they reached the logger, with ``formatted=False`` only.
    md, vars, vr, types
        The model description; by variable name: the variables, value references and types.
    """

    def __init__(self, fmu: Path | str, name: str = "inst", unzip: Path | str | None = None, *,
                 instantiate: bool = True, logging_on: bool = True, guid: Optional[str] = None,
                 formatted: bool = True):
        self.md = read_model_description(str(fmu))
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.types = {v.name: v.type for v in self.md.modelVariables}
        self.logs: list[tuple[int, str, str]] = []
        self.raw: list[str] = []
        self._owns_unzip = unzip is None
        self.unzip = str(unzip) if unzip is not None else extract(str(fmu))
        self.logging_on = logging_on
        self._log_key = None
        self._closed = False
        if formatted:
            self.callbacks, self._log_key = fmi2_callbacks(self._log)
        else:
            self.callbacks = self._plain_callbacks()
        try:
            self.fmu = FMU2Slave(guid=guid or self.md.guid, unzipDirectory=self.unzip,
                                 modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        except BaseException:
            self._release()
            raise
        if instantiate:
            try:
                self.instantiate()
            except BaseException:
                self.close()
                raise

    def _log(self, status: int, category: str, text: str) -> None:
        self.logs.append((status, category, text))

    def _plain_callbacks(self):
        def log(_env, _instance, status, category, message):
            text = message.decode("utf-8", "replace") if message else ""
            self.raw.append(text)
            self._log(status, (category or b"").decode("utf-8", "replace"), text.replace("%%", "%"))

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(log)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self._plain_logger = cb.logger  # kept alive as long as the instance
        return cb

    def instantiate(self) -> None:
        self.fmu.instantiate(callbacks=self.callbacks, loggingOn=self.logging_on)

    # ---- messages -----------------------------------------------------------------------------

    def messages(self, status: int) -> list[str]:
        """The texts of the messages logged with exactly this status."""
        return [m for s, _, m in self.logs if s == status]

    def errors(self) -> list[str]:
        """The texts of the messages of status fmi2Discard or worse."""
        return [m for s, _, m in self.logs if s >= 2]

    # ---- calls ------------------------------------------------------------------------------

    def status(self, function: str, *args) -> int:
        """Call the FMU's raw ``fmi2...`` function on this instance; its status (no exception)."""
        return self.fmu._functions[function](self.fmu.component, *args)

    def set(self, name: str, value) -> None:
        """Set one variable through fmpy (FMICallException above fmi2Warning)."""
        getattr(self.fmu, f"set{self.types[name]}")([self.vr[name]], [value])

    def try_set(self, name: str, value) -> int:
        """Set one variable; its FMI status, fmi2Warning included (no exception)."""
        try:
            self.set(name, value)
        except FMICallException as exc:
            return exc.status
        return 0

    def get(self, name: str):
        """One variable's value through fmpy (FMICallException above fmi2Warning)."""
        return getattr(self.fmu, f"get{self.types[name]}")([self.vr[name]])[0]

    def get_status(self, name: str) -> tuple[int, float]:
        """``(status, value)`` of a Real variable's fmi2GetReal, also when the call fails."""
        value = ctypes.c_double()
        st = self.status("fmi2GetReal", (ctypes.c_uint * 1)(self.vr[name]), 1, ctypes.byref(value))
        return st, value.value

    def init(self, t0: float = 0.0, stop: Optional[float] = None, **params) -> None:
        """Set ``params``, then setupExperiment(t0, stop), enter and exit initialisation mode
        (FMICallException above fmi2Warning)."""
        for k, v in params.items():
            self.set(k, v)
        self.fmu.setupExperiment(startTime=t0, stopTime=stop)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def step(self, t: float, h: float) -> int:
        """fmi2DoStep(t, h); its status, fmi2Warning included (no exception)."""
        return self.status("fmi2DoStep", ctypes.c_double(t), ctypes.c_double(h), 1)

    def close(self, terminate: bool = False) -> None:
        """Free the instance (or, if there is none, the library) and the host's logger; remove an
        extraction of its own; a second call does nothing. ``terminate``: call fmi2Terminate first
        (FMICallException above fmi2Warning, after freeing all the same)."""
        if self._closed:
            return
        self._closed = True
        try:
            if terminate and self.fmu.component is not None:
                self.fmu.terminate()
        finally:
            try:
                if self.fmu.component is not None:
                    self.fmu.freeInstance()
                    self.fmu.component = None
                else:
                    self.fmu.freeLibrary()
            finally:
                self._release()

    def _release(self) -> None:
        """Forget the logger and remove an extraction of the host's own."""
        self._closed = True
        if self._log_key is not None:
            release_callbacks(self._log_key)
            self._log_key = None
        if self._owns_unzip:
            shutil.rmtree(self.unzip, ignore_errors=True)
