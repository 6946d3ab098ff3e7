"""One FMU instance in a role of the loop, whatever its interface: the life cycle and the
functions of the step program for FMI 2.0 co-simulation (:class:`~gacpp.cosim.hosting.HostedFmu`),
FMI 3.0 co-simulation (:class:`~gacpp.cosim.hosting.HostedFmu3`) and FMI 2.0 Model Exchange
(:class:`~gacpp.cosim.model_exchange.ModelExchangeFmu`, integrated between communication points).
"""

from __future__ import annotations

import ctypes
import logging
import shutil
from dataclasses import dataclass, field
from pathlib import Path

from gacpp.cosim.binding import Binding
from gacpp.cosim.hosting import HostedFmu, HostedFmu3, fmi_major
from gacpp.cosim.model_exchange import ModelExchangeFmu
from gacpp.errors import FmuError

__all__ = ["RoleFmu", "value_references"]

logger = logging.getLogger(__name__)


@dataclass
class RoleFmu:
    """One loaded FMU instance in a role, hosted by :class:`~gacpp.cosim.hosting.HostedFmu` (FMI 2.0
    co-simulation), :class:`~gacpp.cosim.hosting.HostedFmu3` (FMI 3.0 co-simulation) or
    :class:`~gacpp.cosim.model_exchange.ModelExchangeFmu` (FMI 2.0 Model Exchange, integrated
    between communication points), as its :class:`~gacpp.cosim.binding.Binding` says."""

    role: str
    path: Path
    md: object
    unzip: Path
    binding: Binding | None = None
    options: dict = field(default_factory=dict)  # host options (gacpp.cosim.binding.HOST_OPTIONS)
    hosted: object | None = None
    vars: dict = field(default_factory=dict)
    running: bool = False  # set up and not yet terminated
    stop_time: float = 0.0

    @property
    def fmi(self) -> int:
        return fmi_major(self.md) if self.binding is None or self.binding.interface == "cs" else 2

    # --- life cycle -----------------------------------------------------------------------------
    def instantiate(self, logging_on: bool = True) -> None:
        """Instantiate with logging on by default: pythonfmu drops every message otherwise."""
        kw = dict(what=f"{self.role} FMU {self.path.name}", logging_on=logging_on, log_name=f"{self.role} FMU")
        interface = self.binding.interface if self.binding is not None else "cs"
        if interface == "me":
            solver = {"solver": self.options.get("solver", "cvode")}
            if self.options.get("rtol") is not None:
                solver["rtol"] = float(self.options["rtol"])
            if self.options.get("solver_step") is not None:
                solver["fixed_step"] = float(self.options["solver_step"])
            self.hosted = ModelExchangeFmu(self.md, self.unzip, self.role, **kw, **solver)
        elif self.fmi == 3:
            self.hosted = HostedFmu3(self.md, self.unzip, self.role, **kw)
        else:
            self.hosted = HostedFmu(self.md, self.unzip, self.role, **kw)
        self.fmu = self.hosted.fmu
        self._dll = self.hosted.dll
        self._c = self.hosted.c

    def check(self, status: int, what: str) -> None:
        self.hosted.check(status, what)

    def reset(self) -> None:
        self.check((self._dll.fmi3Reset if self.fmi == 3 else self._dll.fmi2Reset)(self._c), "reset")

    def setup(self, stop_time: float) -> None:
        """fmi2SetupExperiment (start 0, the stop time); FMI 3.0 takes both at initialisation."""
        self.stop_time = float(stop_time)
        if self.fmi == 2:
            self.check(self._dll.fmi2SetupExperiment(self._c, 0, ctypes.c_double(0.0), ctypes.c_double(0.0), 1,
                                                     ctypes.c_double(stop_time)), "setupExperiment")

    def enter_initialization(self) -> None:
        if self.fmi == 3:
            status = self._dll.fmi3EnterInitializationMode(self._c, False, ctypes.c_double(0.0), ctypes.c_double(0.0),
                                                           True, ctypes.c_double(self.stop_time))
        else:
            status = self._dll.fmi2EnterInitializationMode(self._c)
        self.check(status, "enterInitializationMode")

    def exit_initialization(self) -> None:
        fn = self._dll.fmi3ExitInitializationMode if self.fmi == 3 else self._dll.fmi2ExitInitializationMode
        self.check(fn(self._c), "exitInitializationMode")

    def terminate(self) -> int:
        return (self._dll.fmi3Terminate if self.fmi == 3 else self._dll.fmi2Terminate)(self._c)

    def free(self) -> None:
        if self.hosted is not None:
            if self.running:
                try:
                    self.fmu.terminate()
                except Exception:
                    pass
            try:
                self.hosted.free()
            except Exception as exc:
                logger.warning("%s FMU: freeInstance failed: %s", self.role, exc)
        shutil.rmtree(self.unzip, ignore_errors=True)

    # --- the functions of the step program ----------------------------------------------------------
    def getter(self, kind: str):
        if self.fmi == 3:
            return getattr(self._dll, {"Real": "fmi3GetFloat64", "Integer": "fmi3GetInt32",
                                       "Boolean": "fmi3GetBoolean"}[kind])
        return self._dll.fmi2GetReal if kind == "Real" else (
            self._dll.fmi2GetInteger if kind == "Integer" else self._dll.fmi2GetBoolean)

    def setter(self, kind: str):
        if self.fmi == 3:
            return getattr(self._dll, {"Real": "fmi3SetFloat64", "Integer": "fmi3SetInt32",
                                       "Boolean": "fmi3SetBoolean"}[kind])
        return self._dll.fmi2SetReal if kind == "Real" else (
            self._dll.fmi2SetInteger if kind == "Integer" else self._dll.fmi2SetBoolean)

    def stepper(self):
        return self._dll.fmi3DoStep if self.fmi == 3 else self._dll.fmi2DoStep

    # --- variables --------------------------------------------------------------------------------
    def variable(self, name: str):
        v = self.vars.get(name)
        if v is None:
            raise FmuError(f"{self.role} FMU {self.path.name} has no variable '{name}'")
        return v

    def set_start(self, name: str, value) -> None:
        """Set a parameter (or input) before initialisation to a value typed by
        :func:`gacpp.cosim.params.coerce_variable` (bool, int, float or str)."""
        v = self.variable(name)
        if v.causality not in ("parameter", "input"):
            raise FmuError(f"{self.role}.{name} is a variable of causality {v.causality}, not a parameter")
        vr = value_references([v])
        if self.fmi == 3:
            status = _set3(self._dll, self._c, v, vr, value)
        elif v.type == "Real":
            status = self._dll.fmi2SetReal(self._c, vr, 1, (ctypes.c_double * 1)(value))
        elif v.type in ("Integer", "Enumeration"):
            status = self._dll.fmi2SetInteger(self._c, vr, 1, (ctypes.c_int * 1)(value))
        elif v.type == "Boolean":
            status = self._dll.fmi2SetBoolean(self._c, vr, 1, (ctypes.c_int * 1)(int(value)))
        else:
            status = self._dll.fmi2SetString(self._c, vr, 1, (ctypes.c_char_p * 1)(str(value).encode("utf-8")))
        self.check(status, f"set{v.type}({name}={value!r})")


#: FMI 3.0 setters by variable type: (function, ctypes element type)
_SET3 = {"Float64": ("fmi3SetFloat64", ctypes.c_double), "Float32": ("fmi3SetFloat32", ctypes.c_float),
         "Int32": ("fmi3SetInt32", ctypes.c_int32), "Int64": ("fmi3SetInt64", ctypes.c_int64),
         "Enumeration": ("fmi3SetInt64", ctypes.c_int64), "Int16": ("fmi3SetInt16", ctypes.c_int16),
         "Int8": ("fmi3SetInt8", ctypes.c_int8), "UInt32": ("fmi3SetUInt32", ctypes.c_uint32),
         "UInt16": ("fmi3SetUInt16", ctypes.c_uint16), "UInt8": ("fmi3SetUInt8", ctypes.c_uint8),
         "UInt64": ("fmi3SetUInt64", ctypes.c_uint64), "Boolean": ("fmi3SetBoolean", ctypes.c_bool)}


def _set3(dll, c, v, vr, value) -> int:
    if v.type == "String":
        return dll.fmi3SetString(c, vr, 1, (ctypes.c_char_p * 1)(str(value).encode("utf-8")), 1)
    if v.type not in _SET3:
        raise FmuError(f"{v.name}: variables of type {v.type} cannot be set")
    name, ctype = _SET3[v.type]
    return getattr(dll, name)(c, vr, 1, (ctype * 1)(value), 1)


def value_references(variables):
    """The value references of ``variables`` as a ctypes array."""
    return (ctypes.c_uint * len(variables))(*[v.valueReference for v in variables])
