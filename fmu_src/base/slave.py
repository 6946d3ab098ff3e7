"""The shared base of the project's pythonfmu slaves: FMI 2.0 conformance in Python.

pythonfmu 0.7.0 accepts any calling sequence and turns every Python exception into
fmi2Fatal (after which the instance is freed and the host may crash). This base makes a slave
behave as the project's role contract (``gacpp.cosim.roles``, ``fmu_src/README.md``) requires:

* a compact, declarative variable table (:class:`Var`), with units, min/max and validators;
* the FMI 2.0 co-simulation state machine, enforced: an illegal call is logged with status
  fmi2Error and puts the instance in the FMI *error* state;
* no Python exception ever leaves the slave;
* designated outputs never read as NaN (``safe_outputs``);
* complete FMU state (variables, subclass memory, state machine) for get/set/serialize.

What pythonfmu lets a Python slave return is limited (measured, see ``fmu_src/README.md``):
only ``do_step`` can report a failure without a fatal error, as fmi2Discard. So the base reports
through the log. An illegal set/get/mode/step call logs the reason with status fmi2Error. A step
that fails (an exception in ``step()``, a non-finite output) logs it with status fmi2Discard,
and ``do_step`` returns False. Either way the instance stays in the error state until
``fmi2Reset`` or ``fmi2SetFMUstate``; after a failed step ``fmi2Terminate`` is legal too.
The FMI shim that ``gacpp.fmu.builder`` makes the FMU's binary (``fmu_src/shim/``) returns the
worst status logged during a call. The importer therefore gets fmi2Error for an illegal call and
fmi2Discard for a failed step. Without the shim, pythonfmu answers fmi2OK, and the failure shows
at the next ``fmi2DoStep`` (fmi2Discard).

A subclass declares ``variables``, optional ``safe_outputs``, and implements ``setup()`` and
``step(t, h)``; slaves with memory also implement ``_memory()`` and ``_restore(memory)``.

Over 600 lines: one cohesive class, :class:`FmuSlaveBase`; every FMI entry point shares its one
state machine and error state. Its parts live beside it: declarations (``declarations.py``),
the state encoding (``state.py``) and the value mirror shared with the FMI shim (``mirror.py``).
"""

from __future__ import annotations

import logging
import math
import sys
import traceback
import types
from abc import abstractmethod
from pathlib import Path
from typing import Any, ClassVar, Mapping, Optional, Sequence
from xml.etree.ElementTree import Element, SubElement

from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability
from pythonfmu.fmi2slave import Fmi2Slave

from gacpp.fmu_src.base.declarations import _STEP_MODE, _TYPES, XML_CHECKS, XML_TOOL, Mode, Var, _coerce, _Slot
from gacpp.fmu_src.base.mirror import _entry, _Mirror, _values_getter
from gacpp.fmu_src.base.state import conform, decode_envelope, encode, plain

__all__ = ["FmuSlaveBase", "COMM_POINT_RTOL", "STEP_SIZE_RTOL", "START_VALUES"]

#: a resource of the FMU with start values that replace the declared ones, one ``name = value``
#: line each (a number, or true/false): ``gacpp package`` bakes a system's parameters into its
#: FMUs this way, so that a tool that skips an SSP parameter set still runs the system as
#: packaged. The project's C FMUs read the same file (fmu_src/native).
START_VALUES = "gacpp_start_values.txt"

_pylog = logging.getLogger(__name__)

COMM_POINT_RTOL = 1e-9
"""Relative tolerance (of |t| and of h) when checking that t continues the previous step."""

STEP_SIZE_RTOL = 1e-6
"""Relative tolerance of the step size against ``step_size_parameter``."""


def _exc_text(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__


def _checked_time(time: Any) -> tuple:
    """The state's time fields (start, stop, tolerance, experiment set, expected t, steps)."""
    if not isinstance(time, list) or len(time) != 6:
        raise ValueError("the state's time fields are not a list of 6")
    start, stop, tol, experiment_set, t_expected, steps = time

    def number(x, what, optional=False):
        if x is None and optional:
            return None
        if type(x) not in (int, float) or not math.isfinite(x):
            raise ValueError(f"the state's {what} = {x!r} is not a finite number")
        return float(x)

    if type(experiment_set) is not bool or type(steps) is not int or steps < 0:
        raise ValueError("the state's experiment flag or step count is invalid")
    return (number(start, "start time"), number(stop, "stop time", True), number(tol, "tolerance", True),
            experiment_set, number(t_expected, "communication point"), steps)


def _checked_value(slot: _Slot, value: Any) -> Any:
    """A variable's value from a state, of the variable's type and, for a parameter or an input,
    within its range (ValueError naming the variable)."""
    where = f"the state's {slot.kind} {slot.name!r} = {value!r}"
    if slot.pytype is float:
        if type(value) not in (int, float) or not math.isfinite(value):
            raise ValueError(f"{where} is not a finite number")
        value = float(value)
    elif slot.pytype is int:
        if type(value) is not int or not -(2 ** 31) <= value < 2 ** 31:
            raise ValueError(f"{where} is not an FMI Integer")
    elif slot.pytype is bool:
        if type(value) is not bool:
            raise ValueError(f"{where} is not true or false")
    elif type(value) is not str:
        raise ValueError(f"{where} is not text")
    if slot.causality in ("parameter", "input"):
        reason = slot.refusal(value)
        if reason:
            raise ValueError(f"{where} refused: {reason}")
    return value


class FmuSlaveBase(Fmi2Slave):
    """Base of every project slave; see the module docstring and ``fmu_src/README.md``.

    Class attributes a subclass sets
    --------------------------------
    variables : tuple of Var
        The variable table, in value-reference order.
    safe_outputs : dict name -> value
        Outputs that must never read as NaN/inf; they take this value whenever the instance
        enters the error state or holds a non-finite value (e.g. ``{"tau": 0.0}``).
    step_size_parameter : str or None
        Name of a Real parameter the communication step size must equal (e.g. ``"Ts"``); the
        model description then says canHandleVariableCommunicationStepSize="false".
    model_name : str or None
        modelName/modelIdentifier (default: the class name).
    mirror_to_python_logging : bool
        Also send warnings and errors to ``logging.getLogger("gacpp.fmu_src.base.slave")``.
    value_mirror : bool
        Let the FMI shim answer get/set in step mode from its copy of the values (:class:`_Mirror`);
        set False in a slave that computes values when they are read (e.g. overrides ``get_real``).

    Subclass hooks
    --------------
    setup()                 at fmi2ExitInitializationMode, parameters validated: build the algorithm
                            object and set the outputs at the start time. Raise ValueError
                            naming parameter and value to refuse a parameter combination.
    step(t, h)              advance from t to t + h, reading inputs and writing outputs.
    _memory() -> dict       plain data of everything setup()/step() keep besides the variables.
    _restore(memory)        put that memory back (setup() has already run with the restored parameters).
    update_initial_outputs()   optional: outputs read in initialization mode.
    """

    variables: ClassVar[Sequence[Var]] = ()
    safe_outputs: ClassVar[Mapping[str, Any]] = {}
    step_size_parameter: ClassVar[Optional[str]] = None
    model_name: ClassVar[Optional[str]] = None
    mirror_to_python_logging: ClassVar[bool] = True
    value_mirror: ClassVar[bool] = True
    #: the FMI shim runs the common doStep itself, calling step() from C (_Mirror.arm); False
    #: keeps every doStep in Python (the same results: tests compare the two)
    shim_do_step: ClassVar[bool] = True

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        # CPython (3.11+) specialises attribute access inside a code object for the types it
        # sees. One do_step shared by the three slaves of a loop, called in turn, sees three
        # types and runs unspecialised: its per-step cost in the loop doubled. Each slave class
        # gets its own copy of the code (the same function, its own inline caches).
        if "do_step" not in cls.__dict__:
            f = FmuSlaveBase.do_step
            own = types.FunctionType(f.__code__.replace(), f.__globals__, f.__name__, f.__defaults__, f.__closure__)
            own.__qualname__, own.__doc__ = f"{cls.__qualname__}.do_step", f.__doc__
            cls.do_step = own

    def __init__(self, **kwargs: Any):
        # Messages logged before the first FMI call are held back (see log()).
        self._deferring = True
        self._deferred: list[tuple[str, Fmi2Status, Optional[str]]] = []
        super().__init__(**kwargs)
        if self.model_name:
            self.modelName = self.model_name
        self._xml_export = False
        self._slots: list[_Slot] = []
        self._slot_by_name: dict[str, _Slot] = {}
        self._mode = Mode.INSTANTIATED
        self._error: Optional[str] = None
        self._step_failed = False  # the error state began with a failed step (FMI "stepFailed")
        self._start_time = 0.0
        self._stop_time: Optional[float] = None
        self._tolerance: Optional[float] = None
        self._experiment_set = False
        self._t_expected = 0.0
        self._h_accepted = math.nan  # step size of the last accepted step (fast path of doStep)
        self._t_tol = 0.0  # the fast path's tolerance on t: COMM_POINT_RTOL * that step size
        self._t_last_free = -math.inf  # steps ending by this time need no stopTime check
        self._n_steps = 0
        self._setup_done = False
        self._init_dirty = True
        self._safe: dict[str, Any] = {}
        self._starts, why = self._start_values()
        for var in self.variables:
            self._declare(var)
        self._resolve_structure()
        self._real_outputs = tuple(s.name for s in self._slots if s.pytype is float and s.causality == "output")
        # their values as a tuple, in one call
        self._real_outputs_of = _values_getter(self._real_outputs)
        self._mirror: Optional[_Mirror] = None
        self._written: set[str] = set()  # variables the host set (through Python; the mirror keeps its own)
        # a baked start value is the system's choice, as if the host had set it
        self._written.update(name for name in self._starts if name in self._slot_by_name)
        self._check_origin()
        try:
            self._mirror = _Mirror.claim(self)
        except Exception as exc:  # never fatal: without the mirror every call goes through Python
            _pylog.debug("value mirror not used: %s", exc)
            self._mirror = None
        self._fast_out = self._mirror.fast_outputs() if self._mirror is not None else None
        if self._fast_out is not None and self.shim_do_step:
            self._mirror.arm(self)
        unknown = sorted(set(self._starts) - set(self._slot_by_name))
        if why or unknown:
            self._fail(f"resources/{START_VALUES}: " + (why or f"no such variable(s) {unknown}"))

    def _start_values(self) -> tuple[dict, Optional[str]]:
        """The start values of resources/START_VALUES (empty without the file), and a reason
        when it cannot be used (then the declared starts hold and the instance is in error)."""
        try:
            path = Path(self.resources) / START_VALUES if self.resources else None
            if path is None or not path.is_file():
                return {}, None
            if path.stat().st_size > 1 << 16:
                return {}, "larger than 64 KiB"
            text = path.read_text(encoding="utf-8")
        except (OSError, ValueError) as exc:
            return {}, f"cannot be read: {exc}"
        data = {}
        for number, line in enumerate(text.splitlines(), 1):
            line = line.split("#", 1)[0].strip()
            if not line:
                continue
            name, eq, value = (part.strip() for part in line.partition("="))
            if not eq or not name.isidentifier() or not value:
                return {}, f"line {number}: expected name = value, got {line!r}"
            low = value.lower()
            data[name] = True if low == "true" else False if low == "false" else value
        return data, None

    # ---------------------------------------------------------------- declaration
    def _declare(self, var: Var) -> None:
        """Register one variable (called by ``__init__`` for each entry of ``variables``)."""
        name = var.name
        if not isinstance(name, str) or not name.isidentifier() or name.startswith("_"):
            raise ValueError(f"variable name {name!r} must be a Python identifier not starting with '_'")
        if name in self._slot_by_name:
            raise ValueError(f"variable {name!r} is declared twice")
        if hasattr(type(self), name) or name in self.__dict__:
            raise ValueError(f"variable name {name!r} collides with an attribute of {type(self).__name__}")
        slot = _Slot(var, len(self._slots))
        if name in self._starts and slot.causality == "parameter":  # a start value baked into the FMU
            try:
                raw = self._starts[name]
                if slot.pytype is bool and raw in ("0", "1"):
                    raw = raw == "1"
                if slot.pytype is bool and not isinstance(raw, bool):
                    raise ValueError("expected true or false")
                baked = _coerce(slot.pytype, raw)
                reason = slot.refusal(baked)
            except (TypeError, ValueError) as exc:
                baked, reason = None, str(exc)
            if reason:
                raise ValueError(f"resources/{START_VALUES}: {name} = {self._starts[name]!r} refused: {reason}")
            slot.start = baked
        if slot.start is not None:
            reason = slot.refusal(slot.start) if slot.causality in ("parameter", "input") else None
            if reason:
                raise ValueError(f"{slot.kind} {name!r}: start value {slot.start!r} refused: {reason}")
            value = slot.start
        else:
            value = _TYPES[slot.type][2]
        setattr(self, name, value)
        cls_, _, _ = _TYPES[slot.type]
        sv = cls_(
            name,
            causality=Fmi2Causality[slot.causality],
            description=slot.description,
            initial=None if slot.initial is None else Fmi2Initial[slot.initial],
            variability=Fmi2Variability[slot.variability],
            getter=lambda n=name: getattr(self, n),
            setter=lambda v, n=name: setattr(self, n, v),
        )
        self.register_variable(sv)
        if sv.value_reference != slot.vr:
            raise RuntimeError(f"variable {name!r}: value reference {sv.value_reference} != {slot.vr}; "
                               "declare every variable in the class attribute `variables`")
        self._slots.append(slot)
        self._slot_by_name[name] = slot

    def _resolve_structure(self) -> None:
        by = self._slot_by_name
        for s in self._slots:
            for dep in s.depends_on or ():
                if dep not in by or by[dep].causality != "input":
                    raise ValueError(f"output {s.name!r}: depends_on {dep!r} is not an input")
            for dep in s.initial_depends_on or ():
                if dep not in by or by[dep].causality not in ("input", "parameter"):
                    raise ValueError(f"variable {s.name!r}: initial_depends_on {dep!r} is not an input or parameter")
        if self.step_size_parameter is not None:
            p = by.get(self.step_size_parameter)
            if p is None or p.causality != "parameter" or p.type != "Real":
                raise ValueError(f"step_size_parameter {self.step_size_parameter!r} is not a Real parameter")
        for name, value in self.safe_outputs.items():
            s = by.get(name)
            if s is None or s.causality != "output":
                raise ValueError(f"safe_outputs: {name!r} is not a declared output")
            value = _coerce(s.pytype, value)
            if s.pytype is float and not math.isfinite(value):
                raise ValueError(f"safe_outputs: the safe value of {name!r} must be finite")
            self._safe[name] = value
            if s.start is None:
                setattr(self, name, value)

    def _check_origin(self) -> None:
        """Refuse to run another FMU's code (pythonfmu issue 228: one module name, two FMUs).

        pythonfmu imports the slave module by name, so when a module of that name is already
        loaded (by another FMU, or by the host) this instance gets that module's class. Same
        source: harmless. Different source: the error state, with the reason.
        """
        try:
            if not self.resources:
                return
            module = type(self).__module__
            own = Path(self.resources) / f"{module}.py"
            loaded = getattr(sys.modules.get(module), "__file__", None)
            if not loaded or not own.is_file() or Path(loaded).resolve() == own.resolve():
                return
            if Path(loaded).read_bytes() != own.read_bytes():
                self._fail(f"this FMU's slave module {module!r} is already loaded in this process from "
                           f"{loaded}, with different code than {own}: two FMUs use the same script module "
                           "name (pythonfmu issue 228); give every slave script a unique file name")
        except OSError:
            pass

    # ---------------------------------------------------------------- public helpers
    @property
    def fmi_mode(self) -> Mode:
        """Current state of the FMI state machine."""
        return self._mode

    @property
    def error_message(self) -> Optional[str]:
        """The reason the instance entered the error state, or None."""
        return self._error

    @property
    def start_time(self) -> float:
        return self._start_time

    @property
    def stop_time(self) -> Optional[float]:
        return self._stop_time

    @property
    def current_time(self) -> float:
        """End of the last accepted communication step (start time before the first step)."""
        if self._mirror is not None:
            self._mirror.take_steps(self)
        return self._t_expected

    @property
    def step_count(self) -> int:
        if self._mirror is not None:
            self._mirror.take_steps(self)
        return self._n_steps

    def value_reference(self, name: str) -> int:
        """Value reference of a declared variable."""
        return self._slot_by_name[name].vr

    def was_set(self, name: str) -> bool:
        """Whether the host set the variable ``name`` since this instance was created (through
        the slave or the shim's mirror), or its start value was baked into the FMU
        (:data:`START_VALUES`): for an input, whether the master connected it."""
        mirror = self._mirror
        return name in self._written or (mirror is not None and mirror.written(self._slot_by_name[name].vr))

    def log(self, msg: str, status: Fmi2Status = Fmi2Status.ok, category: Optional[str] = None,
            debug: Any = None) -> None:
        """Queue a message for the FMI logger ('%' escaped: the importer treats it as a format).

        pythonfmu forwards the queue at the end of each FMI call; a message still queued when
        the importer frees the instance is sent through an already destroyed logger and crashes
        the host. So messages logged before the first FMI call (in ``__init__``) are held back
        and queued at the start of that call.
        """
        text = str(msg).replace("%", "%%")
        if self._deferring:
            self._deferred.append((text, status, category))
        else:
            super().log(text, status, category)
            mirror = self.__dict__.get("_mirror")
            if mirror is not None and mirror.armed:  # queued during the shim's fast doStep: sent after it
                mirror.header.logged = 1
        if self.mirror_to_python_logging and status >= Fmi2Status.warning:
            level = logging.ERROR if status >= Fmi2Status.discard else logging.WARNING
            _pylog.log(level, "%s: %s", self.instance_name, msg)

    def _flush_deferred(self) -> None:
        """Called first in every FMI entry point: queue the messages held back since __init__."""
        self._deferring = False
        deferred, self._deferred = self._deferred, []
        for text, status, category in deferred:
            Fmi2Slave.log(self, text, status, category)

    # ---------------------------------------------------------------- subclass hooks
    def setup(self) -> None:
        """Build the algorithm from the (validated) parameters; set outputs at the start time."""

    @abstractmethod
    def step(self, t: float, h: float) -> None:
        """Advance from ``t`` to ``t + h``: read inputs, update memory, write outputs."""

    def _memory(self) -> dict:
        """Plain data of the subclass memory (everything besides the declared variables)."""
        return {}

    def _restore(self, memory: dict) -> None:
        """Restore the data returned by :meth:`_memory` (setup() has already been called)."""

    def update_initial_outputs(self) -> None:
        """Compute outputs read in initialization mode (optional; default: keep their values)."""

    # ---------------------------------------------------------------- error handling
    def _fail(self, msg: str, exc: Optional[BaseException] = None, *, force: bool = False,
              status: Fmi2Status = Fmi2Status.error, log: bool = True) -> None:
        """Log ``msg`` with ``status`` and enter the error state.

        ``status`` is fmi2Error for an illegal or refused call and fmi2Discard for a step that
        failed. With the FMI shim, that status is what the importer's call returns.
        The first reason is kept as :attr:`error_message` unless ``force`` (used when the
        instance's memory may have been changed half-way, e.g. a failed fmi2SetFMUstate).
        A traceback is appended for unexpected exceptions. ``log=False``: the reason was logged
        already (a call the FMI shim refused).
        """
        if exc is not None and not isinstance(exc, ValueError):
            tb = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
            msg = f"{msg}\n{tb.rstrip()}"
        if self._mode is not Mode.ERROR or force:
            self._mode = Mode.ERROR
            self._error = msg.split("\n", 1)[0]
            self._step_failed = status == Fmi2Status.discard and not force
            self._apply_safe_outputs()
        if log:
            self.log(msg, status)

    def _fail_step(self, msg: str, exc: Optional[BaseException] = None) -> None:
        """A step could not be computed: fmi2Discard (FMI "stepFailed"; fmi2Terminate stays legal)."""
        self._fail(msg, exc, status=Fmi2Status.discard)

    def _refuse_in_error(self, call: str) -> None:
        if self._step_failed:
            self.log(f"{call} refused: the last step failed ({self._error}); call fmi2SetFMUstate, "
                     "fmi2Terminate or fmi2Reset", Fmi2Status.error)
        else:
            self.log(f"{call} refused: the instance is in the error state ({self._error}); "
                     "call fmi2Reset or fmi2SetFMUstate", Fmi2Status.error)

    def _apply_safe_outputs(self) -> None:
        for name, value in self._safe.items():
            setattr(self, name, value)

    def _check_outputs(self) -> Optional[str]:
        names = self._real_outputs
        if not names:
            return None
        values = self._real_outputs_of(self)
        try:
            if math.isfinite(math.fsum(values)):  # one C call on the common, all-finite path
                return None
        except (OverflowError, ValueError):
            pass
        bad = [f"{n}={v!r}" for n, v in zip(names, values) if not math.isfinite(v)]
        return ", ".join(bad) if bad else None

    def _illegal_mode(self, call: str, allowed: str) -> None:
        if self._mode is Mode.ERROR:
            self._refuse_in_error(call)
        else:
            self._fail(f"{call} is not allowed in the state {self._mode.value} (allowed: {allowed})")

    # ---------------------------------------------------------------- FMI mode calls
    @_entry
    def setup_experiment(self, start_time: float, stop_time: Optional[float], tolerance: Optional[float]) -> None:
        try:
            if self._deferring:
                self._flush_deferred()
            if self._mode is not Mode.INSTANTIATED:
                self._illegal_mode("fmi2SetupExperiment", "instantiated")
                return
            start_time = float(start_time)
            if not math.isfinite(start_time):
                self._fail(f"fmi2SetupExperiment: startTime = {start_time!r} is not finite")
                return
            if stop_time is not None:
                stop_time = float(stop_time)
                if not math.isfinite(stop_time) or stop_time < start_time:
                    self._fail(f"fmi2SetupExperiment: stopTime = {stop_time!r} must be finite and "
                               f">= startTime = {start_time!r}")
                    return
            if tolerance is not None:
                tolerance = float(tolerance)
                if not (math.isfinite(tolerance) and tolerance >= 0):
                    self._fail(f"fmi2SetupExperiment: tolerance = {tolerance!r} must be finite and >= 0")
                    return
            self._start_time = start_time
            self._stop_time = stop_time
            self._tolerance = tolerance
            self._t_expected = start_time
            self._experiment_set = True
        except Exception as exc:
            self._fail(f"fmi2SetupExperiment failed: {_exc_text(exc)}", exc)

    @_entry
    def enter_initialization_mode(self) -> None:
        try:
            if self._deferring:
                self._flush_deferred()
            if self._mode is not Mode.INSTANTIATED:
                self._illegal_mode("fmi2EnterInitializationMode", "instantiated")
                return
            if not self._experiment_set:
                self.log("fmi2EnterInitializationMode without fmi2SetupExperiment: startTime = 0 assumed",
                         Fmi2Status.warning)
                self._t_expected = self._start_time
            self._mode = Mode.INITIALIZATION
            self._init_dirty = True
        except Exception as exc:
            self._fail(f"fmi2EnterInitializationMode failed: {_exc_text(exc)}", exc)

    @_entry
    def exit_initialization_mode(self) -> None:
        try:
            if self._deferring:
                self._flush_deferred()
            if self._mode is not Mode.INITIALIZATION:
                self._illegal_mode("fmi2ExitInitializationMode", "initializationMode")
                return
            try:
                self.setup()
            except Exception as exc:
                self._fail(f"fmi2ExitInitializationMode: parameters refused or setup failed: "
                           f"{_exc_text(exc)}", exc)
                return
            self._setup_done = True
            bad = self._check_outputs()
            if bad:
                self._fail(f"fmi2ExitInitializationMode: setup left non-finite outputs: {bad}")
                return
            self._mode = Mode.STEP
        except Exception as exc:
            self._fail(f"fmi2ExitInitializationMode failed: {_exc_text(exc)}", exc)

    @_entry
    def terminate(self) -> None:
        try:
            if self._deferring:
                self._flush_deferred()
            if self._mode is Mode.ERROR and self._step_failed:  # FMI 2.0: legal after a failed step
                self._mode = Mode.TERMINATED
                return
            if self._mode is not Mode.STEP:
                self._illegal_mode("fmi2Terminate", "stepComplete, or after a failed step")
                return
            self._mode = Mode.TERMINATED
        except Exception as exc:
            self._fail(f"fmi2Terminate failed: {_exc_text(exc)}", exc)

    def do_step(self, current_time: float, step_size: float) -> bool:
        """FMI doStep; False is reported by pythonfmu as fmi2Discard.

        The common step is one straight path, since what the base adds to the slave's
        ``step()`` is the FMU's overhead at thousands of steps a second: in step mode, no input
        waiting in the mirror, the step size accepted last time, t on the expected point
        (within the absolute tolerance only, which is tighter than the full check) and the end
        before stopTime, it runs ``step()``, writes the outputs to the mirror and checks them
        finite with one sum of the same values. Anything else takes :meth:`_checked_step`.
        """
        t, h = current_time, step_size
        out = self._fast_out
        if out is None:
            return self._checked_step(t, h)
        try:
            header = self._mirror.header
            if header.steps:  # steps the shim ran itself (_Mirror.arm)
                self._mirror.take_steps(self)
            if header.dirty:  # the inputs the shim stored (or a call it refused)
                self._mirror.pull(self)
        except Exception as exc:
            return self._failed_step(t, h, f"fmi2DoStep(t={t!r}, h={h!r}) failed: {_exc_text(exc)}", exc)
        if (self._mode is _STEP_MODE and h == self._h_accepted
                and -self._t_tol <= t - self._t_expected <= self._t_tol and t + h <= self._t_last_free):
            try:
                self.step(t, h)
            except Exception as exc:
                return self._failed_step(t, h, f"fmi2DoStep(t={t!r}, h={h!r}) failed: {_exc_text(exc)}", exc)
            real, first, stop, values_of, ints = out
            try:
                values = values_of(self)
                real[first:stop] = values
                if ints is not None:
                    ints[0][ints[1]:ints[2]] = ints[3](self)
                total = sum(values)
            except Exception as exc:  # a value ctypes cannot store: the mirror off, the full check
                self._mirror.off(self, exc)
                total = math.nan
            # NaN or infinity anywhere makes the sum NaN or infinite (x - x is then NaN); finite
            # values whose sum overflows only cost the check of each value
            if total - total == 0.0:
                self._t_expected = t + h
                self._n_steps += 1
                mirror = self._mirror
                if not mirror.active:
                    mirror.activate()
                if mirror.armed:
                    mirror.sync(self)
                return True
            bad = self._check_outputs()
            if not bad:
                self._t_expected = t + h
                self._n_steps += 1
                self._mirror.push(self, self._mirror.step_slots)
                return True
            return self._failed_step(t, h, f"fmi2DoStep(t={t!r}, h={h!r}): the step produced non-finite outputs: {bad}")
        return self._checked_step(current_time, step_size)

    def _fast_problem(self, t: float, h: float, exc: Optional[BaseException]) -> bool:
        """Called by the shim's fast doStep (:meth:`_Mirror.arm`) when ``step()`` raised
        ``exc`` (or setting an input failed), or an output is not finite, or one could not be
        read as a number: the outcome do_step would have given (True: the step is done)."""
        try:
            mirror = self._mirror
            mirror.take_steps(self)
            if exc is not None:
                return self._failed_step(t, h, f"fmi2DoStep(t={t!r}, h={h!r}) failed: {_exc_text(exc)}", exc)
            bad = self._check_outputs()
            if bad:
                return self._failed_step(t, h, f"fmi2DoStep(t={t!r}, h={h!r}): the step produced non-finite "
                                               f"outputs: {bad}")
            self._t_expected = t + h  # finite after all: a value the shim could not read as a number
            self._n_steps += 1
            mirror.push(self, mirror.step_slots)
            return True
        except Exception as exc2:  # never into the shim
            return self._failed_step(t, h, f"fmi2DoStep(t={t!r}, h={h!r}) failed: {_exc_text(exc2)}", exc2)

    def _failed_step(self, t, h, message: str, exc: Optional[BaseException] = None) -> bool:
        """A step that failed (an exception in ``step()``, non-finite outputs): the error state
        and the safe outputs, also in the mirror; False."""
        try:
            self._fail_step(message, exc)
        finally:
            if self._mirror is not None:
                self._mirror.push(self, self._mirror.step_slots)
        return False

    def _checked_step(self, current_time: float, step_size: float) -> bool:
        """doStep off the fast path: inputs from the mirror, every check with its reason."""
        mirror = self._mirror
        t, h = current_time, step_size
        try:
            if mirror is not None:
                mirror.take_steps(self)
                if mirror.header.dirty:
                    mirror.pull(self)
            if self._mode is not _STEP_MODE:  # (in step mode no message is deferred any more)
                if self._deferring:
                    self._flush_deferred()
                self._illegal_mode("fmi2DoStep", "stepComplete, i.e. after fmi2ExitInitializationMode "
                                   "and before fmi2Terminate")
            elif not (h == self._h_accepted and abs(t - self._t_expected) <= self._t_tol
                      and t + h <= self._t_last_free) and not self._accept_step((t := float(t)), (h := float(h))):
                pass  # refused, with the reason
            else:
                self.step(t, h)
                finite = mirror.push_outputs(self) if mirror is not None else None
                bad = None if finite else self._check_outputs()
                if not bad:
                    self._t_expected = t + h
                    self._n_steps += 1
                    if mirror is not None and mirror.armed:
                        mirror.sync(self)
                    return True
                self._fail_step(f"fmi2DoStep(t={t!r}, h={h!r}): the step produced non-finite outputs: {bad}")
        except Exception as exc:
            self._fail_step(f"fmi2DoStep(t={current_time!r}, h={step_size!r}) failed: {_exc_text(exc)}", exc)
        if mirror is not None:  # a refused or failed step: its values (safe outputs) and state
            mirror.push(self, mirror.step_slots)
        return False

    def _accept_step(self, t: float, h: float) -> bool:
        """The full check of a doStep(t, h) off the fast path; False after refusing it."""
        reason = self._step_refusal(t, h)
        if reason is not None:
            self._fail(f"fmi2DoStep(t={t!r}, h={h!r}): {reason}")
            return False
        self._h_accepted = h
        self._t_tol = COMM_POINT_RTOL * h
        stop = self._stop_time
        self._t_last_free = math.inf if stop is None else stop
        return True

    def _step_refusal(self, t: float, h: float) -> Optional[str]:
        """Why a doStep(t, h) is illegal, or None."""
        if not (math.isfinite(t) and math.isfinite(h)):
            return "communication point and step size must be finite"
        if h <= 0.0:
            return f"the step size h = {h!r} must be > 0"
        expected = self._t_expected
        if t != expected and not math.isclose(t, expected, rel_tol=COMM_POINT_RTOL, abs_tol=COMM_POINT_RTOL * h):
            return f"the communication point t = {t!r} does not continue the last one (expected t = {expected!r})"
        stop = self._stop_time
        if stop is not None:
            end = t + h
            if end > stop and not math.isclose(end, stop, rel_tol=COMM_POINT_RTOL, abs_tol=COMM_POINT_RTOL * h):
                return f"t + h = {end!r} is beyond stopTime = {stop!r}"
        if self.step_size_parameter is not None:
            ts = getattr(self, self.step_size_parameter)
            if not math.isclose(h, ts, rel_tol=STEP_SIZE_RTOL):
                return f"the step size h = {h!r} differs from the sampling period {self.step_size_parameter} = {ts!r}"
        return None

    # ---------------------------------------------------------------- get / set
    def _slot(self, vr: int, type_name: str, call: str) -> Optional[_Slot]:
        if 0 <= vr < len(self._slots):
            s = self._slots[vr]
            if s.type == type_name:
                return s
            self._fail(f"{call}: value reference {vr} is the {s.type} {s.name!r}, not a {type_name}")
        else:
            self._fail(f"{call}: unknown value reference {vr}")
        return None

    @_entry
    def _get(self, vrs: Sequence[int], type_name: str) -> list:
        _, pytype, default = _TYPES[type_name]
        call = "fmi2Get" + type_name
        try:
            if self._deferring:
                self._flush_deferred()
            mode = self._mode
            if mode is Mode.INITIALIZATION and self._init_dirty:
                self._init_dirty = False
                self.update_initial_outputs()
            slots = self._slots
            n = len(slots)
            out = []
            for vr in vrs:
                s = slots[vr] if 0 <= vr < n else None
                if s is None or s.type != type_name:
                    self._slot(vr, type_name, call)  # logs the reason
                    out.append(default)
                    continue
                if mode not in s.get_modes and not self._xml_export:
                    self._fail(f"{call}: {s.kind} {s.name!r} has no value in the state {mode.value} "
                               "(outputs are defined from fmi2EnterInitializationMode on)")
                    out.append(self._safe.get(s.name, default))
                    continue
                v = pytype(getattr(self, s.name))
                if pytype is float and not math.isfinite(v):
                    if s.name in self._safe:
                        self._fail(f"{call}: {s.kind} {s.name!r} = {v!r} is not finite; "
                                   f"returning the safe value {self._safe[s.name]!r}")
                        v = self._safe[s.name]
                        setattr(self, s.name, v)
                    else:  # never a non-finite value with fmi2OK
                        self._fail(f"{call}: {s.kind} {s.name!r} = {v!r} is not finite")
                out.append(v)
            return out
        except Exception as exc:
            self._fail(f"{call} failed: {_exc_text(exc)}", exc)
            return [default] * len(list(vrs))

    @_entry
    def _set(self, vrs: Sequence[int], values: Sequence[Any], type_name: str) -> None:
        call = "fmi2Set" + type_name
        try:
            if self._deferring:
                self._flush_deferred()
            mode = self._mode
            slots = self._slots
            n = len(slots)
            for vr, value in zip(vrs, values):
                s = slots[vr] if 0 <= vr < n else None
                if s is None or s.type != type_name:
                    self._slot(vr, type_name, call)  # logs the reason
                    continue
                if mode not in s.set_modes:
                    if mode is Mode.ERROR:
                        self._refuse_in_error(f"{call} of {s.name!r}")
                    elif not s.set_modes:
                        self._fail(f"{call}: {s.kind} {s.name!r} cannot be set (value {value!r} refused)")
                    else:
                        allowed = ", ".join(m.value for m in Mode if m in s.set_modes)
                        self._fail(f"{call}: {s.variability} {s.kind} {s.name!r} cannot be set in the state "
                                   f"{mode.value} (value {value!r} refused; allowed in: {allowed})")
                    continue
                try:
                    value = _coerce(s.pytype, value)
                except (TypeError, ValueError) as exc:
                    self._fail(f"{call}: {s.kind} {s.name!r} = {value!r} refused: {_exc_text(exc)}")
                    continue
                reason = s.refusal(value)
                if reason:
                    self._fail(f"{call}: {s.kind} {s.name!r} = {value!r} refused: {reason}")
                    continue
                setattr(self, s.name, value)
                self._written.add(s.name)
                self._init_dirty = True
                self._h_accepted = math.nan  # a tunable step-size parameter may have changed
        except Exception as exc:
            self._fail(f"{call} failed: {_exc_text(exc)}", exc)

    def get_real(self, vrs: list[int]) -> list[float]:
        return self._get(vrs, "Real")

    def get_integer(self, vrs: list[int]) -> list[int]:
        return self._get(vrs, "Integer")

    def get_boolean(self, vrs: list[int]) -> list[bool]:
        return self._get(vrs, "Boolean")

    def get_string(self, vrs: list[int]) -> list[str]:
        return self._get(vrs, "String")

    def set_real(self, vrs: list[int], values: list[float]) -> None:
        self._set(vrs, values, "Real")

    def set_integer(self, vrs: list[int], values: list[int]) -> None:
        self._set(vrs, values, "Integer")

    def set_boolean(self, vrs: list[int], values: list[bool]) -> None:
        self._set(vrs, values, "Boolean")

    def set_string(self, vrs: list[int], values: list[str]) -> None:
        self._set(vrs, values, "String")

    # ---------------------------------------------------------------- FMU state
    def _state_id(self) -> str:
        cls = type(self)
        return f"{cls.__module__}.{cls.__qualname__}"

    @_entry
    def _get_fmu_state(self) -> bytes:
        """The complete state as immutable bytes (which are also its serialized form:
        :mod:`gacpp.fmu_src.base.state`)."""
        try:
            if self._deferring:
                self._flush_deferred()
            state = {
                "model": self._state_id(),
                "mode": self._mode.value,
                "error": self._error,
                "step_failed": self._step_failed,
                "time": [self._start_time, self._stop_time, self._tolerance, self._experiment_set,
                         self._t_expected, self._n_steps],
                "setup_done": self._setup_done,
                "variables": {s.name: s.pytype(getattr(self, s.name)) for s in self._slots},
                "memory": plain(self._memory(), "_memory()") if self._setup_done else None,
            }
            return encode(plain(state, "state"))
        except Exception as exc:
            self._fail(f"fmi2GetFMUstate failed: {_exc_text(exc)}", exc)
            return b""

    @_entry
    def _set_fmu_state(self, state: bytes) -> None:
        try:
            if self._deferring:
                self._flush_deferred()
            data = self._decode_state(state)
        except Exception as exc:  # nothing was changed: keep the current state, report the error
            self._fail(f"fmi2SetFMUstate refused: {_exc_text(exc)}")
            return
        try:
            (self._start_time, self._stop_time, self._tolerance, self._experiment_set,
             self._t_expected, self._n_steps) = data["time"]
            values = data["variables"]
            for s in self._slots:
                setattr(self, s.name, values[s.name])
            if data["setup_done"]:
                # rebuild the algorithm from the restored parameters, then put its memory back,
                # checked against the shape of the memory this configuration has
                self.setup()
                for s in self._slots:
                    setattr(self, s.name, values[s.name])
                self._restore(conform(self._memory(), data["memory"], "memory"))
            self._setup_done = data["setup_done"]
            self._mode = Mode(data["mode"])
            self._error = data["error"]
            self._step_failed = data["step_failed"]
            self._init_dirty = True
            self._h_accepted = math.nan  # the restored parameters and stopTime get the full check
        except Exception as exc:
            self._fail(f"fmi2SetFMUstate failed half-way, the instance is unusable: {_exc_text(exc)}",
                       exc, force=True)

    def _decode_state(self, state: Any) -> dict:
        """The state's data, checked but for the subclass memory (ValueError with the reason)."""
        data = decode_envelope(state)
        keys = {"model", "mode", "error", "step_failed", "time", "setup_done", "variables", "memory"}
        if set(data) != keys:
            raise ValueError(f"the state's fields are {sorted(data)}, expected {sorted(keys)}")
        if data["model"] != self._state_id():
            raise ValueError(f"the state belongs to {data['model']!r}, not to {self._state_id()!r}")
        try:
            Mode(data["mode"])
        except ValueError:
            raise ValueError(f"unknown state machine state {data['mode']!r}") from None
        if not (data["error"] is None or isinstance(data["error"], str)):
            raise ValueError("the state's error is neither text nor null")
        for key in ("step_failed", "setup_done"):
            if type(data[key]) is not bool:
                raise ValueError(f"the state's {key} is not true or false")
        data["time"] = _checked_time(data["time"])
        values = data["variables"]
        names = {s.name for s in self._slots}
        if not isinstance(values, dict) or set(values) != names:
            got = set(values) if isinstance(values, dict) else set()
            raise ValueError(f"the state's variables do not match this model (missing {sorted(names - got)}, "
                             f"unknown {sorted(got - names)})")
        for s in self._slots:
            values[s.name] = _checked_value(s, values[s.name])
        if data["setup_done"] != (data["memory"] is not None):
            raise ValueError("the state's memory does not match its setup_done")
        return data

    @staticmethod
    def _fmu_state_to_bytes(state: Any) -> bytes:
        # Called by pythonfmu on the class; the state already is bytes. Never raise.
        return bytes(state) if isinstance(state, (bytes, bytearray)) else b""

    @staticmethod
    def _fmu_state_from_bytes(state: Any) -> bytes:
        return bytes(state) if isinstance(state, (bytes, bytearray)) else b""

    # ---------------------------------------------------------------- model description
    def to_xml(self, model_options: Mapping[str, str] = {}) -> Element:  # noqa: B006 - pythonfmu's signature
        """pythonfmu's model description plus unit, min/max, exact Real starts, ModelStructure, and
        a variable's validator ``positive`` or ``nonnegative`` as the annotation
        ``<Annotations><Tool name="gacpp"><Refuse check="positive"/></Tool></Annotations>``."""
        self._xml_export = True  # pythonfmu reads start values through get_xxx here
        try:
            root = super().to_xml(dict(model_options))
        finally:
            self._xml_export = False
        if self.step_size_parameter is not None:  # the step size is fixed by a parameter
            root.find("CoSimulation").set("canHandleVariableCommunicationStepSize", "false")
        svs = root.find("ModelVariables").findall("ScalarVariable")
        for s, sv in zip(self._slots, svs):
            el = sv[0]
            if s.unit is not None:
                el.set("unit", s.unit)
            for key in ("min", "max"):
                bound = getattr(s, key)
                if bound is not None:
                    el.set(key, repr(float(bound)) if s.pytype is float else str(int(bound)))
            if s.pytype is float and el.get("start") is not None:
                el.set("start", repr(float(getattr(self, s.name))))
            check = XML_CHECKS.get(s.validator)
            if check is not None:  # the refusal min/max cannot say, for other tools (the C build reads it)
                tool = SubElement(SubElement(sv, "Annotations"), "Tool", {"name": XML_TOOL})
                SubElement(tool, "Refuse", {"check": check})
        old = root.find("ModelStructure")
        if old is not None:
            root.remove(old)
        structure = SubElement(root, "ModelStructure")
        index = {s.name: str(s.vr + 1) for s in self._slots}
        outputs = [s for s in self._slots if s.causality == "output"]
        if outputs:
            node = SubElement(structure, "Outputs")
            for s in outputs:
                attrib = {"index": index[s.name]}
                if s.depends_on is not None:
                    attrib["dependencies"] = " ".join(index[d] for d in s.depends_on)
                SubElement(node, "Unknown", attrib)
        initial = [s for s in self._slots
                   if (s.causality == "output" and s.initial in ("approx", "calculated"))
                   or s.causality == "calculatedParameter"]
        if initial:
            node = SubElement(structure, "InitialUnknowns")
            for s in initial:
                attrib = {"index": index[s.name]}
                if s.initial_depends_on is not None:
                    attrib["dependencies"] = " ".join(sorted((index[d] for d in s.initial_depends_on), key=int))
                SubElement(node, "Unknown", attrib)
        return root
