"""A Model Exchange FMU hosted as an FMI 2.0 co-simulation slave.

:class:`ModelExchangeFmu` is a drop-in for :class:`~gacpp.cosim.hosting.HostedFmu`. The
master and ``gacpp check`` see a co-simulation FMU: ``dll`` holds C-callable functions with the
FMI 2.0 co-simulation signatures (the master's C loop calls them by address), ``c`` is the
handle they take, and ``fmu`` offers the fmpy ``FMU2Slave`` methods. Behind them, the Model
Exchange instance is integrated between communication points, the way fmpy's own ``simulateME``
drives one:

* ``doStep(t, h)`` integrates from t to t + h with the inputs held. A continuous Real input is
  set on the instance at once. A Boolean, Integer or discrete Real input set while running is
  kept and applied at the start of the next step, in event mode at t, with the event iteration.
* Time events (``nextEventTime``) end an integration piece exactly at the event time. State
  events (a sign change of an event indicator) are located by CVode's root finding, or by
  bisection on the step length, to 1e-12 s, for the fixed-step solver. Step events come from
  ``fmi2CompletedIntegratorStep``, called after every solver return (CVode) or sub-step (RK4).
  At each event: enterEventMode, then ``fmi2NewDiscreteStates`` until no new discrete states
  are needed, then enterContinuousTimeMode, and the solver starts again from the new state.
  ``terminateSimulation`` ends the step with fmi2Error, and the reason names it.
* Solvers: ``fmpy.sundials.CVodeSolver`` (BDF, dense Newton; default) with ``rtol``, and the
  absolute tolerance rtol times the states' nominals. It is restarted after every event and
  after every change of a continuous input, because the held input jumps there. Or classic RK4
  with sub-steps of ``fixed_step``, the last one shortened to land on t + h or on an event.
* Bounds per doStep: at most :data:`MAX_DERIVATIVE_EVALUATIONS` evaluations of the derivatives,
  :data:`MAX_EVENTS_PER_STEP` events, and :data:`MAX_EVENT_ITERATIONS` fmi2NewDiscreteStates
  calls per event. Beyond them the step ends with fmi2Error and the reason.
* The co-simulation contract: doStep before initialisation or after terminate, a t that does
  not continue the last communication point (relative tolerance 1e-9), h <= 0, or a non-finite
  t or h gets fmi2Error. A failed step leaves the instance in the error state, which only
  reset leaves. A get before initialisation gets fmi2Error too. Everything else (a set on an
  output, a parameter after initialisation) is left to the FMU's own checks.

No exception ever leaves a callback: a failure is a status above fmi2Warning, with its reason
last in ``messages`` (the FMU's own messages arrive there through
:func:`~gacpp.cosim.hosting.fmi2_callbacks`). The callbacks refuse a handle other than
``c``, and they refuse every call after :meth:`ModelExchangeFmu.free`.

The two integration loops run in C when ``csrc/me_steps.c`` compiles here (:func:`steps_library`):
CVode then calls compiled right-hand side and root functions, and RK4 runs its sub-steps and
bisection in C. Otherwise the same loops run in Python, with the same FMI calls and the same
arithmetic, so the results are the same bit for bit (tests/test_model_exchange.py), only slower.
``python benchmarks/model_exchange.py`` prints the cost of a step.

Over 600 lines: one instance's state machine, its two integrators (each in a compiled and in a
Python form) and its fmpy-style facade all work on that instance's private state. Split into
modules, each part would reach into the others' fields.
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import math
import os
import platform
import sys
import tempfile
import threading
from ctypes import CFUNCTYPE, POINTER, byref, c_char_p, c_double, c_int, c_long, c_size_t, c_uint, c_void_p
from pathlib import Path
from types import SimpleNamespace
from typing import Optional

from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Model, fmi2EventInfo

try:  # fmpy's SUNDIALS binaries: CVode is unavailable without them (the fixed-step solver still works)
    from fmpy.sundials import CV_NORMAL, CV_ROOT_RETURN, CVode, CVodeReInit, CVodeSolver, CVodeSVtolerances
    from fmpy.sundials.libraries import sundials_core, sundials_cvode, sundials_nvecserial
    from fmpy.sundials.nvector_serial import N_Vector
    from fmpy.sundials.sundials_context import SUNContext_PushErrHandler
except Exception as _exc:  # ImportError, OSError, or fmpy's plain Exception for a wrong SUNDIALS version
    CVodeSolver, _CVODE_MISSING = object, f"fmpy's CVode is unavailable: {_exc}"
else:
    _CVODE_MISSING = None
    _set_stop_time = sundials_cvode.CVodeSetStopTime
    _set_stop_time.argtypes, _set_stop_time.restype = [c_void_p, c_double], c_int
    _set_user_data = sundials_cvode.CVodeSetUserData
    _set_user_data.argtypes, _set_user_data.restype = [c_void_p, c_void_p], c_int
    _clear_handlers = getattr(sundials_core, "SUNContext_ClearErrHandlers", None)
    if _clear_handlers is not None:
        _clear_handlers.argtypes, _clear_handlers.restype = [c_void_p], c_int
    _data = sundials_nvecserial.N_VGetArrayPointer_Serial
    _data.argtypes, _data.restype = [N_Vector], POINTER(c_double)

from gacpp.cosim import cloop
from gacpp.cosim.binding import MAX_RTOL, SOLVERS
from gacpp.cosim.hosting import HostedFmu, binary_path, fmi2_callbacks, release_callbacks, status_name
from gacpp.errors import FmuBuildError, FmuError, LoopUnavailableError
from gacpp.toolchain import compile_shared_library, find_c_compiler, fmi2_header_dir

__all__ = ["ModelExchangeFmu", "SOLVERS", "MAX_DERIVATIVE_EVALUATIONS", "MAX_EVENTS_PER_STEP",
           "MAX_EVENT_ITERATIONS", "EVENT_TOLERANCE", "steps_library"]

logger = logging.getLogger(__name__)

#: evaluations of the derivatives (fmi2GetDerivatives) one doStep may make
MAX_DERIVATIVE_EVALUATIONS = 100_000
#: events (time, state and step events) one doStep may handle
MAX_EVENTS_PER_STEP = 1000
#: fmi2NewDiscreteStates calls of one event iteration
MAX_EVENT_ITERATIONS = 100
#: the fixed-step solver's state events are located to this width of time (s)
EVENT_TOLERANCE = 1e-12

_OK, _WARNING, _ERROR = 0, 1, 3
_COMM_RTOL = 1e-9
_INSTANTIATED, _INIT, _RUNNING, _TERMINATED, _FAILED, _FREED = range(6)
_STATE_NAMES = ("instantiated", "initialization mode", "running", "terminated", "error state", "freed")

# the co-simulation functions this host offers
_C = CFUNCTYPE(c_int, c_void_p)
_SETUP = CFUNCTYPE(c_int, c_void_p, c_int, c_double, c_double, c_int, c_double)
_REALS = CFUNCTYPE(c_int, c_void_p, POINTER(c_uint), c_size_t, POINTER(c_double))
_INTS = CFUNCTYPE(c_int, c_void_p, POINTER(c_uint), c_size_t, POINTER(c_int))
_STRINGS = CFUNCTYPE(c_int, c_void_p, POINTER(c_uint), c_size_t, POINTER(c_char_p))
_DO_STEP = CFUNCTYPE(c_int, c_void_p, c_double, c_double, c_int)
# the Model Exchange functions it calls (fmi2SetTime, the state vectors, events)
_TIME = CFUNCTYPE(c_int, c_void_p, c_double)
_VECTOR = CFUNCTYPE(c_int, c_void_p, POINTER(c_double), c_size_t)
_EVENTS = CFUNCTYPE(c_int, c_void_p, POINTER(fmi2EventInfo))
_COMPLETED = CFUNCTYPE(c_int, c_void_p, c_int, POINTER(c_int), POINTER(c_int))

_HOSTED = {  # name: (prototype, method)
    "fmi2SetupExperiment": (_SETUP, "_setup_experiment"), "fmi2EnterInitializationMode": (_C, "_enter_init"),
    "fmi2ExitInitializationMode": (_C, "_exit_init"), "fmi2GetReal": (_REALS, "_get_real"),
    "fmi2GetInteger": (_INTS, "_get_integer"), "fmi2GetBoolean": (_INTS, "_get_boolean"),
    "fmi2SetReal": (_REALS, "_set_real"), "fmi2SetInteger": (_INTS, "_set_integer"),
    "fmi2SetBoolean": (_INTS, "_set_boolean"), "fmi2SetString": (_STRINGS, "_set_string"),
    "fmi2DoStep": (_DO_STEP, "_do_step"), "fmi2Terminate": (_C, "_terminate"), "fmi2Reset": (_C, "_reset"),
}
_HOT = ("fmi2SetTime", "fmi2SetContinuousStates", "fmi2GetDerivatives", "fmi2GetEventIndicators")
_CALLED = {  # the Model Exchange instance's functions: name -> prototype
    "fmi2SetupExperiment": _SETUP, "fmi2EnterInitializationMode": _C, "fmi2ExitInitializationMode": _C,
    "fmi2Terminate": _C, "fmi2Reset": _C, "fmi2GetReal": _REALS, "fmi2GetInteger": _INTS, "fmi2GetBoolean": _INTS,
    "fmi2SetReal": _REALS, "fmi2SetInteger": _INTS, "fmi2SetBoolean": _INTS, "fmi2SetString": _STRINGS,
    "fmi2SetTime": _TIME, "fmi2SetContinuousStates": _VECTOR, "fmi2GetDerivatives": _VECTOR,
    "fmi2GetEventIndicators": _VECTOR, "fmi2GetContinuousStates": _VECTOR,
    "fmi2GetNominalsOfContinuousStates": _VECTOR, "fmi2EnterEventMode": _C, "fmi2NewDiscreteStates": _EVENTS,
    "fmi2EnterContinuousTimeMode": _C, "fmi2CompletedIntegratorStep": _COMPLETED,
}


# ------------------------------------------------------------------------------------------------
# the compiled loops (csrc/me_steps.c)
# ------------------------------------------------------------------------------------------------
_STEPS_SOURCE = Path(__file__).resolve().parent / "csrc" / "me_steps.c"
_STEPS_CFLAGS = ("-std=c99", "-O2", "-fPIC", "-shared", "-ffp-contract=off", "-Wall", "-Wextra")
_RK4_REACHED, _RK4_STATE_EVENT, _RK4_STEP_EVENT, _RK4_TERMINATE, _RK4_FAILED = 0, 1, 2, 3, -1
_FAULT_BUDGET = 2


class _Me(ctypes.Structure):
    """GacppMe of csrc/me_steps.c: the instance's functions and the loop's counters."""

    _fields_ = [("set_time", c_void_p), ("set_x", c_void_p), ("get_dx", c_void_p), ("get_z", c_void_p),
                ("completed", c_void_p), ("array", c_void_p), ("c", c_void_p), ("nx", c_size_t), ("nz", c_size_t),
                ("needs_completed", c_int), ("discrete", c_int), ("evaluations", c_long),
                ("max_evaluations", c_long), ("fault", c_int), ("status", c_int), ("fault_time", c_double)]


_steps_lock = threading.Lock()
_steps_loaded: dict[str, object] = {}


def steps_library() -> Optional[ctypes.CDLL]:
    """The compiled loops of ``csrc/me_steps.c`` (argument types set), or None when they cannot
    be built here (the host then runs the same loops in Python, with the same results).

    ``GACPP_MASTER_LOOP=python`` (:func:`gacpp.cosim.cloop.loop_choice`) asks for the Python
    loops, ``=c`` makes a failure to build an error. The library is cached like the master's
    C loop: in a directory of this user that no one else can write, under a name that carries
    the hash of its source, headers and compiler, and loaded only when its content matches.
    """
    choice = cloop.loop_choice()
    if choice == "python":
        return None
    with _steps_lock:
        if "lib" not in _steps_loaded:
            try:
                _steps_loaded["lib"] = _build_steps()
            except (OSError, FmuBuildError) as exc:
                logger.info("Model Exchange FMUs are integrated by the Python loops: %s", exc)
                _steps_loaded["lib"], _steps_loaded["why"] = None, str(exc)
        if _steps_loaded["lib"] is None and choice == "c":
            raise LoopUnavailableError(f"GACPP_MASTER_LOOP=c but the compiled Model Exchange loops are unavailable: "
                                       f"{_steps_loaded.get('why')} (unset GACPP_MASTER_LOOP, or set it to python, "
                                       "to run the same loops in Python)")
        return _steps_loaded["lib"]


def _build_steps() -> ctypes.CDLL:
    compiler, headers = find_c_compiler(), fmi2_header_dir()
    if os.name != "posix":
        raise OSError(f"not a POSIX system ({os.name})")
    if compiler is None:
        raise OSError("no C compiler: neither `cc` nor `gcc` is on PATH")
    if headers is None:
        raise OSError("no FMI 2.0 headers (fmpy's c-code folder)")
    digest = hashlib.sha256()
    for part in (_STEPS_SOURCE.read_bytes(), (headers / "fmi2FunctionTypes.h").read_bytes(), compiler.encode(),
                 " ".join(_STEPS_CFLAGS).encode(), f"{sys.platform} {platform.machine()}".encode()):
        digest.update(part)
    prefix, target, data = f"me_steps-{digest.hexdigest()[:16]}", None, None
    for directory in (cloop.cache_dir(), Path(tempfile.gettempdir()) / f"gacpp-cache-{os.getuid()}"):
        try:
            cloop._private_directory(directory)  # the cache rules of the master's loop
            target = cloop._cached(directory, prefix)
            if target is None:
                if data is None:
                    data = compile_shared_library(compiler, headers, _STEPS_SOURCE.name, _STEPS_SOURCE.read_bytes(),
                                                  _STEPS_CFLAGS, ("-lm",), what="the Model Exchange loops")
                target = directory / cloop.library_file(prefix, data)
                cloop._write_atomically(data, target)
            break
        except OSError as exc:
            logger.debug("cannot use %s for the Model Exchange loops: %s", directory, exc)
            target = None
    if target is None:
        raise OSError("no private, writable cache directory for the Model Exchange loops")
    lib = ctypes.CDLL(str(target))
    lib.gacpp_me_rk4.restype = c_int
    lib.gacpp_me_rk4.argtypes = [POINTER(_Me), POINTER(c_double), POINTER(c_double), c_double, c_double, c_double,
                                 c_int, c_int, POINTER(c_double), POINTER(c_double), POINTER(c_double)]
    return lib


class _Refused(Exception):
    """Ends a call with ``status`` and ``reason`` (raised inside this module only)."""

    def __init__(self, reason: str, status: int = _ERROR):
        super().__init__(reason)
        self.status = status


def _crossed(before, after) -> bool:
    """An event indicator changed sign (or reached zero from a nonzero value)."""
    return any((a < 0.0 <= b) or (a > 0.0 >= b) for a, b in zip(before, after))


class _Dll:
    """The co-simulation functions of one instance: ctypes function objects (``CFUNCTYPE``)
    that C can call by address; each checks the handle and never lets an exception out."""

    def __init__(self, host: "ModelExchangeFmu"):
        for name, (proto, method) in _HOSTED.items():
            setattr(self, name, proto(_guarded(host, name, getattr(host, method))))


def _guarded(host: "ModelExchangeFmu", name: str, method):
    def call(c, *args):
        try:
            if c != host.c or host._state == _FREED:
                return host._fail(f"{name}: the handle {c!r} is not a live instance of {host.what}", enter_error=False)
            return method(*args)
        except _Refused as exc:
            return host._fail(f"{name}: {exc}", exc.status)
        except BaseException as exc:  # nothing may escape into C (ctypes would answer fmi2OK)
            return host._fail(f"{name}: internal error of the host: {type(exc).__name__}: {exc}")
    return call


class ModelExchangeFmu(HostedFmu):
    """One Model Exchange instance behaving like an FMI 2.0 co-simulation FMU (module docstring).

    Parameters
    ----------
    md : fmpy ModelDescription
        With a ``ModelExchange`` interface.
    unzip : path
        The extracted FMU.
    instance_name : str
    what : str
        Names the FMU in messages.
    logging_on : bool
        Passed to fmi2Instantiate.
    log_name : str, optional
        Names the FMU in the log (default ``what``).
    solver : {"cvode", "rk4"}
        The integration method; ``fixed_step`` selects RK4 by itself.
    rtol : float
        CVode's relative tolerance, in (0, 0.1].
    fixed_step : float, optional
        The RK4 sub-step (s), > 0.

    Attributes
    ----------
    md, what, messages, c, dll, fmu
        As in :class:`~gacpp.cosim.hosting.HostedFmu`; ``dll`` holds only the co-simulation
        functions the master calls, and ``fmu`` is an ``FMU2Slave``-like object.
    evaluations : int
        Evaluations of the derivatives in the last doStep.
    events : int
        Events handled in the last doStep.
    """

    def __init__(self, md, unzip: str | os.PathLike, instance_name: str, *, what: str = "FMU",
                 logging_on: bool = True, log_name: Optional[str] = None, solver: str = "cvode", rtol: float = 1e-6,
                 fixed_step: Optional[float] = None):
        self.md, self.what = md, what
        self.messages: list[tuple[int, str]] = []
        self._state = _FREED
        self.c = None
        me = md.modelExchange
        if me is None:
            raise FmuError(f"{what} has no model exchange interface")
        if solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
        if fixed_step is not None:
            if not (isinstance(fixed_step, (int, float)) and math.isfinite(fixed_step) and fixed_step > 0):
                raise ValueError(f"fixed_step must be a finite number of seconds > 0, got {fixed_step!r}")
            solver = "rk4"
        elif solver == "rk4":
            raise ValueError("solver 'rk4' needs fixed_step (the sub-step in s)")
        if not (isinstance(rtol, (int, float)) and 0 < rtol <= MAX_RTOL):
            raise ValueError(f"rtol must be a number in (0, {MAX_RTOL:g}], got {rtol!r}")
        self.solver, self.rtol, self.fixed_step = solver, float(rtol), fixed_step
        binary_path(SimpleNamespace(coSimulation=me), unzip, what)  # the same refusals as for co-simulation
        self._name = log_name or what
        self._steps = steps_library()  # before fmi2Instantiate: a refusal here leaves nothing to free
        self._fmu_count, self._fmu_last = 0, ""  # the FMU's own messages: how many, the last error
        self._step_count = 0  # _fmu_count when the present doStep began
        self._callbacks, self._log_key = fmi2_callbacks(self._fmu_log)
        try:
            self._model = FMU2Model(guid=md.guid, unzipDirectory=str(unzip), modelIdentifier=me.modelIdentifier,
                                    instanceName=instance_name)
            self._model.instantiate(callbacks=self._callbacks, loggingOn=logging_on)
        except Exception as exc:
            release_callbacks(self._log_key)
            raise FmuError(f"{what}: instantiation failed: {self.last_message() or exc}") from None
        self._comp = self._model.component
        self._fd = {name: proto(ctypes.cast(getattr(self._model.dll, name), c_void_p).value)
                    for name, proto in _CALLED.items()}
        # the same functions without argument conversion, for the integration (prepared arguments)
        lib = ctypes.CDLL(me.modelIdentifier, handle=self._model.dll._handle)
        self._raw = SimpleNamespace(**{name: lib[name] for name in _HOT})
        self._cc = c_void_p(self._comp)
        self._nx = int(md.numberOfContinuousStates or 0)
        self._nz = int(md.numberOfEventIndicators or 0)
        self._needs_completed = bool(getattr(me, "needsCompletedIntegratorStep", True))
        self._xbuf = (c_double * max(self._nx, 1))()
        self._dxbuf = (c_double * max(self._nx, 1))()
        self._zbuf = (c_double * max(self._nz, 1))()
        self._cnx, self._cnz, self._tbuf = c_size_t(self._nx), c_size_t(self._nz), c_double()
        self._placed_t, self._placed_x = None, None
        self._info = fmi2EventInfo()
        self._enter, self._stop = c_int(), c_int()
        self._enter_p, self._stop_p = ctypes.pointer(self._enter), ctypes.pointer(self._stop)
        self._completed_fn = self._fd["fmi2CompletedIntegratorStep"]
        self._get_reals, self._set_reals = self._fd["fmi2GetReal"], self._fd["fmi2SetReal"]
        self._discrete = {kind: {v.valueReference for v in md.modelVariables if v.causality == "input"
                                 and v.type == kind and (kind != "Real" or v.variability == "discrete")}
                          for kind in ("Real", "Integer", "Boolean")}
        self._cvode = None
        if self._steps is not None:
            address = {name: ctypes.cast(getattr(self._model.dll, name), c_void_p).value for name in _CALLED}
            self._me = _Me(address["fmi2SetTime"], address["fmi2SetContinuousStates"], address["fmi2GetDerivatives"],
                           address["fmi2GetEventIndicators"], address["fmi2CompletedIntegratorStep"],
                           ctypes.cast(_data, c_void_p).value if _CVODE_MISSING is None else None, self._comp,
                           self._nx, self._nz, int(self._needs_completed), 0, 0, MAX_DERIVATIVE_EVALUATIONS)
            self._cx, self._cz = (c_double * max(self._nx, 1))(), (c_double * max(self._nz, 1))()
            self._work = (c_double * (7 * max(self._nx, 1) + 2 * max(self._nz, 1)))()
            self._ct, self._cat = c_double(), c_double()
        self._token = ctypes.create_string_buffer(1)  # its address is the handle
        self.c = ctypes.addressof(self._token)
        self.evaluations = self.events = 0
        self._clear()
        self.dll = _Dll(self)
        self.fmu = _Slave(self)

    # --- reporting ----------------------------------------------------------------------------------
    def _log(self, status, _category, text):
        self.messages.append((status, text))
        del self.messages[:-50]
        logger.log(logging.INFO if status >= 1 else logging.DEBUG, "%s [%s]: %s", self._name, status_name(status),
                   text)

    def _fmu_log(self, status, category, text):
        self._fmu_count += 1
        if status > _WARNING:
            self._fmu_last = text
        self._log(status, category, text)

    def _fail(self, reason: str, status: int = _ERROR, enter_error: bool = True) -> int:
        """Record ``reason`` as the last message and return ``status`` (never raises). From
        fmi2Error on, the instance is in the error state (FMI 2.0), which only reset leaves."""
        if enter_error and status >= _ERROR and self._state != _FREED:
            self._state = _FAILED
        try:
            self._log(status, "logStatusError", reason)
        except BaseException:  # a failing log handler must not turn a refusal into an exception
            pass
        return status

    def _call(self, name: str, *args) -> int:
        """Call the Model Exchange instance; _Refused above fmi2Warning, with the FMU's reason."""
        before = self._fmu_count
        st = self._fd[name](self._comp, *args)
        return st if st <= _WARNING else self._refused(name, st, before)

    def _require(self, *states) -> None:
        if self._state not in states:
            raise _Refused(f"not allowed in the {_STATE_NAMES[self._state]}")

    def _clear(self) -> None:
        self._state = _INSTANTIATED
        self._pending: dict[tuple[str, int], object] = {}  # discrete inputs set while running
        self._known: dict[tuple[str, int], object] = {}  # the discrete inputs' values the FMU holds
        self._changed = True
        self._time = self._t_next = self._start = 0.0
        self._next_event: Optional[float] = None
        self._x = [0.0] * self._nx
        self._z = [0.0] * self._nz
        self._placed_t = self._placed_x = None

    # --- life cycle ---------------------------------------------------------------------------------
    def _setup_experiment(self, tol_defined, tol, start, stop_defined, stop) -> int:
        self._require(_INSTANTIATED)
        st = self._call("fmi2SetupExperiment", tol_defined, tol, start, stop_defined, stop)
        self._start = float(start)
        return st

    def _enter_init(self) -> int:
        self._require(_INSTANTIATED)
        st = self._call("fmi2EnterInitializationMode")
        self._state = _INIT
        return st

    def _exit_init(self) -> int:
        self._require(_INIT)
        st = self._call("fmi2ExitInitializationMode")
        self._time = self._t_next = self._start
        self._iterate(initial=True)
        self._state = _RUNNING
        return st

    def _terminate(self) -> int:
        self._require(_RUNNING, _FAILED)
        st = self._call("fmi2Terminate")
        self._state = _TERMINATED
        return st

    def _reset(self) -> int:
        st = self._call("fmi2Reset")
        self._clear()
        return st

    def free(self) -> None:
        """fmi2FreeInstance (idempotent); every later call of ``dll`` gets fmi2Error."""
        if self._state == _FREED:
            return
        self._state = _FREED
        try:
            self._model.freeInstance()
        finally:
            self._cvode = None
            release_callbacks(self._log_key)

    # --- variables ----------------------------------------------------------------------------------
    def _get_real(self, vr, n, values) -> int:
        if self._state == _INSTANTIATED:
            raise _Refused("a get before initialisation is not allowed")
        before = self._fmu_count
        st = self._get_reals(self._comp, vr, n, values)
        if st > _WARNING:
            self._refused("fmi2GetReal", st, before)
        if self._pending:
            self._overlay("Real", vr, n, values)
        return st

    def _overlay(self, kind: str, vr, n, values) -> None:
        """Discrete inputs set while running read back as set, before the step applies them."""
        for i in range(n):
            key = (kind, vr[i])
            if key in self._pending:
                values[i] = self._pending[key]

    def _refused(self, name: str, st: int, before: int):
        """_Refused for the FMU's status ``st`` of ``name``, with the reason it logged since
        ``before`` (its message count then)."""
        said = self._fmu_last if self._fmu_count > before else ""
        raise _Refused(f"{name} returned fmi2{status_name(st)}" + (f": {said}" if said else ""), st)

    def _get_discrete(self, kind: str, name: str, vr, n, values) -> int:
        if self._state == _INSTANTIATED:
            raise _Refused("a get before initialisation is not allowed")
        st = self._call(name, vr, n, values)
        if self._pending:
            self._overlay(kind, vr, n, values)
        return st

    def _get_integer(self, vr, n, values) -> int:
        return self._get_discrete("Integer", "fmi2GetInteger", vr, n, values)

    def _get_boolean(self, vr, n, values) -> int:
        return self._get_discrete("Boolean", "fmi2GetBoolean", vr, n, values)

    def _set_real(self, vr, n, values) -> int:
        if self._state == _RUNNING:
            for i in range(n):
                if not math.isfinite(values[i]):
                    raise _Refused(f"value reference {vr[i]}: {values[i]!r} is not finite")
            discrete = self._discrete["Real"]
            if any(vr[i] not in discrete for i in range(n)):
                self._changed = True  # a held continuous input jumps: the solver starts again
            if any(vr[i] in discrete for i in range(n)):
                return self._set_later("Real", "fmi2SetReal", vr, n, values)
            before = self._fmu_count
            st = self._set_reals(self._comp, vr, n, values)
            return st if st <= _WARNING else self._refused("fmi2SetReal", st, before)
        self._require(_INSTANTIATED, _INIT)
        self._forget(vr, n)
        return self._call("fmi2SetReal", vr, n, values)

    def _forget(self, vr, n) -> None:
        if self._known:
            for i in range(n):
                for kind in ("Real", "Integer", "Boolean"):
                    self._known.pop((kind, vr[i]), None)

    def _set_later(self, kind: str, name: str, vr, n, values) -> int:
        """Discrete inputs while running: kept for the event at the next step's start (none when
        the value is the one the FMU holds); the other value references go to the FMU now (which
        refuses what it must)."""
        discrete = self._discrete[kind]
        now = [i for i in range(n) if vr[i] not in discrete]
        if now:
            arr = (c_uint * len(now))(*[vr[i] for i in now])
            vals = ((c_double if kind == "Real" else c_int) * len(now))(*[values[i] for i in now])
            self._call(name, arr, len(now), vals)
        for i in range(n):
            if vr[i] in discrete:
                key = (kind, vr[i])
                value = values[i] if kind != "Boolean" else int(values[i] != 0)
                if value == self._held(key):
                    self._pending.pop(key, None)
                else:
                    self._pending[key] = value
        return _OK

    def _held(self, key: tuple[str, int]):
        """The value of a discrete input the instance holds (read once, then kept)."""
        if key not in self._known:
            kind, vr = key
            buf = (c_double * 1)() if kind == "Real" else (c_int * 1)()
            self._call("fmi2Get" + kind, (c_uint * 1)(vr), 1, buf)
            self._known[key] = buf[0] if kind != "Boolean" else int(buf[0] != 0)
        return self._known[key]

    def _set_integer(self, vr, n, values) -> int:
        if self._state == _RUNNING:
            return self._set_later("Integer", "fmi2SetInteger", vr, n, values)
        self._require(_INSTANTIATED, _INIT)
        self._forget(vr, n)
        return self._call("fmi2SetInteger", vr, n, values)

    def _set_boolean(self, vr, n, values) -> int:
        if self._state == _RUNNING:
            return self._set_later("Boolean", "fmi2SetBoolean", vr, n, values)
        self._require(_INSTANTIATED, _INIT)
        self._forget(vr, n)
        return self._call("fmi2SetBoolean", vr, n, values)

    def _set_string(self, vr, n, values) -> int:
        self._require(_INSTANTIATED, _INIT)
        return self._call("fmi2SetString", vr, n, values)

    # --- events ---------------------------------------------------------------------------------------
    def _apply_pending(self) -> None:
        pending, self._pending = self._pending, {}
        for (kind, vr), value in sorted(pending.items()):
            buf = (c_double * 1)(value) if kind == "Real" else (c_int * 1)(value)
            self._call("fmi2Set" + kind, (c_uint * 1)(vr), 1, buf)
            self._known[(kind, vr)] = value

    def _iterate(self, initial: bool = False) -> None:
        """The event iteration at the present time (the instance in event mode), then
        continuous-time mode, the states read back and the solver due for a restart."""
        info = self._info
        for _ in range(MAX_EVENT_ITERATIONS):
            self._call("fmi2NewDiscreteStates", byref(info))
            if info.terminateSimulation:
                raise _Refused(f"the FMU asked to terminate the simulation (terminateSimulation) at t = "
                               f"{self._time!r} s{' (initial event iteration)' if initial else ''}")
            if not info.newDiscreteStatesNeeded:
                break
        else:
            raise _Refused(f"the event iteration at t = {self._time!r} s did not end within {MAX_EVENT_ITERATIONS} "
                           "fmi2NewDiscreteStates calls")
        self._next_event = info.nextEventTime if info.nextEventTimeDefined else None
        self._call("fmi2EnterContinuousTimeMode")
        if self._nx:
            self._call("fmi2GetContinuousStates", self._xbuf, self._nx)
            self._x = self._xbuf[:self._nx]
        self._placed_t, self._placed_x = self._time, self._x
        if self._nz:
            self._call("fmi2GetEventIndicators", self._zbuf, self._nz)
            self._z = self._zbuf[:self._nz]
        self._changed = True

    def _event(self) -> None:
        self.events += 1
        if self.events > MAX_EVENTS_PER_STEP:
            raise _Refused(f"more than {MAX_EVENTS_PER_STEP} events in one step (at t = {self._time!r} s)")
        self._call("fmi2SetTime", self._time)  # exactly the event's time (a sub-step may end an ulp off)
        self._call("fmi2EnterEventMode")
        self._apply_pending()
        self._iterate()

    def _completed(self, no_set) -> bool:
        """fmi2CompletedIntegratorStep; True when the FMU asks for a step event."""
        if not self._needs_completed:
            return False
        st = self._completed_fn(self._cc, no_set, self._enter_p, self._stop_p)
        if st > _WARNING:
            raise _Refused(f"fmi2CompletedIntegratorStep returned fmi2{status_name(st)}", st)
        if self._stop.value:
            raise _Refused(f"the FMU asked to terminate the simulation (terminateSimulation) at t = {self._time!r} s")
        return bool(self._enter.value)

    # --- doStep ---------------------------------------------------------------------------------------
    def _do_step(self, t, h, no_set) -> int:
        if self._state != _RUNNING:
            raise _Refused(f"doStep is not allowed in the {_STATE_NAMES[self._state]}")
        if not (math.isfinite(t) and math.isfinite(h)):
            raise _Refused(f"t = {t!r}, h = {h!r}: both must be finite")
        if not h > 0:
            raise _Refused(f"the step size h = {h!r} s must be > 0")
        if abs(t - self._t_next) > _COMM_RTOL * max(abs(t), abs(self._t_next), h):
            raise _Refused(f"the communication point t = {t!r} s does not continue the last one "
                           f"(expected t = {self._t_next!r} s)")
        self.evaluations = self.events = 0
        self._step_count = self._fmu_count
        self._advance(t + h, no_set)
        self._t_next = t + h
        return _OK

    def _advance(self, t_end: float, no_set) -> None:
        eps = 1e-12 * max(1.0, abs(t_end))
        if self._pending:
            self._event()
        while True:
            target, timed = t_end, False
            if self._next_event is not None and self._next_event <= t_end + eps:
                target, timed = max(self._next_event, self._time), True
            state_event = step_event = False
            if target - self._time > eps:
                if self.solver == "cvode":
                    state_event, step_event = self._cvode_to(target, no_set)
                else:
                    state_event, step_event = self._rk4_to(target, no_set)
            else:
                self._time = target
            if state_event or step_event or (timed and self._time >= target - eps):
                self._event()
            if self._time >= t_end - eps:
                return

    # --- fixed-step RK4 ---------------------------------------------------------------------------------
    def _rk4(self, t: float, x: list, dt: float) -> list:
        """One RK4 step from (t, x); the instance is left at (t + dt, result), its event
        indicators read into ``_zbuf``. The hot path: plain calls on prepared ctypes arguments,
        the instance's time and state set only where they change."""
        self.evaluations += 4
        if self.evaluations > MAX_DERIVATIVE_EVALUATIONS:
            raise _Refused(f"more than {MAX_DERIVATIVE_EVALUATIONS} evaluations of the derivatives in one step")
        r, c, n, nx = self._raw, self._cc, self._cnx, self._nx
        xb, db, tb = self._xbuf, self._dxbuf, self._tbuf
        set_time, set_x, get_dx = r.fmi2SetTime, r.fmi2SetContinuousStates, r.fmi2GetDerivatives
        bad = 0
        if not (self._placed_t == t and self._placed_x is x):
            tb.value = t
            xb[:nx] = x
            bad |= set_time(c, tb) | set_x(c, xb, n)
        bad |= get_dx(c, db, n)
        k1 = db[:nx]
        half = 0.5 * dt
        tb.value = t + half
        xb[:nx] = [a + half * b for a, b in zip(x, k1)]
        bad |= set_time(c, tb) | set_x(c, xb, n) | get_dx(c, db, n)
        k2 = db[:nx]
        xb[:nx] = [a + half * b for a, b in zip(x, k2)]
        bad |= set_x(c, xb, n) | get_dx(c, db, n)
        k3 = db[:nx]
        tb.value = t + dt
        xb[:nx] = [a + dt * b for a, b in zip(x, k3)]
        bad |= set_time(c, tb) | set_x(c, xb, n) | get_dx(c, db, n)
        sixth = dt / 6.0
        out = [a + sixth * (p + 2.0 * q + 2.0 * u + v) for a, p, q, u, v in zip(x, k1, k2, k3, db[:nx])]
        xb[:nx] = out
        bad |= set_x(c, xb, n)
        if self._nz:
            bad |= r.fmi2GetEventIndicators(c, self._zbuf, self._cnz)
        if bad > _WARNING:  # the statuses or-ed: above fmi2Warning when any one is
            raise _Refused(f"the derivatives between t = {t!r} s and {t + dt!r} s could not be evaluated")
        self._time, self._placed_t, self._placed_x = t + dt, t + dt, out
        return out

    def _place(self, t: float, x: list) -> None:
        """Put the instance at (t, x) and read its event indicators into ``_zbuf``."""
        r, c = self._raw, self._cc
        self._tbuf.value = t
        self._xbuf[:self._nx] = x
        bad = r.fmi2SetTime(c, self._tbuf)
        if self._nx:
            bad |= r.fmi2SetContinuousStates(c, self._xbuf, self._cnx)
        if self._nz:
            bad |= r.fmi2GetEventIndicators(c, self._zbuf, self._cnz)
        if bad > _WARNING:
            raise _Refused(f"the state at t = {t!r} s could not be set")
        self._time, self._placed_t, self._placed_x = t, t, x

    def _rk4_to(self, target: float, no_set) -> tuple[bool, bool]:
        """RK4 sub-steps to ``target`` or to the first state or step event; (state event, step event)."""
        if (target - self._time) / self.fixed_step > MAX_DERIVATIVE_EVALUATIONS / 4:
            raise _Refused(f"reaching t = {target!r} s from {self._time!r} s takes more than "
                           f"{MAX_DERIVATIVE_EVALUATIONS // 4} RK4 steps of {self.fixed_step!r} s")
        if self._steps is not None:
            return self._rk4_to_c(target, no_set)
        return self._rk4_to_python(target, no_set)

    def _rk4_to_c(self, target: float, no_set) -> tuple[bool, bool]:
        me, nx, nz = self._me, self._nx, self._nz
        me.evaluations = self.evaluations
        placed = int(self._placed_t == self._time and self._placed_x is self._x)
        self._cx[:nx], self._cz[:nz], self._ct.value = self._x, self._z, self._time
        outcome = self._steps.gacpp_me_rk4(byref(me), byref(self._ct), byref(self._cat), target, self.fixed_step,
                                           EVENT_TOLERANCE, int(no_set), placed, self._cx, self._cz, self._work)
        self.evaluations = me.evaluations
        self._time, self._x, self._z = self._ct.value, self._cx[:nx], self._cz[:nz]
        self._placed_t, self._placed_x = self._cat.value, self._x
        if outcome == _RK4_FAILED:
            raise _Refused(self._fault_reason(me))
        if outcome == _RK4_TERMINATE:
            raise _Refused(f"the FMU asked to terminate the simulation (terminateSimulation) at t = {self._time!r} s")
        return outcome == _RK4_STATE_EVENT, outcome == _RK4_STEP_EVENT

    def _fault_reason(self, me) -> str:
        """Why a compiled loop stopped (the FMU's own reason when it logged one in this step)."""
        if me.fault == _FAULT_BUDGET:
            return f"more than {MAX_DERIVATIVE_EVALUATIONS} evaluations of the derivatives in one step"
        said = f": {self._fmu_last}" if self._fmu_count > self._step_count and self._fmu_last else ""
        return f"an FMI call of the integration at t = {me.fault_time!r} s returned fmi2{status_name(me.status)}{said}"

    def _rk4_to_python(self, target: float, no_set) -> tuple[bool, bool]:
        step = self.fixed_step
        t, x, z = self._time, self._x, self._z
        while target - t > 1e-12 * max(1.0, abs(target)):
            dt = target - t if target - t <= step * (1 + 1e-9) else step
            x1 = self._rk4(t, x, dt)
            z1 = self._zbuf[:self._nz]
            if self._nz and _crossed(z, z1):
                self._locate(t, x, z, dt, x1, z1)
                return True, self._completed(no_set)
            t = t + dt if dt < target - t else target
            self._time, self._x, self._z = t, x1, z1
            x = x1
            z = z1
            if self._completed(no_set):
                return False, True
        return False, False

    def _locate(self, t, x, z, dt, x_hi, z_hi) -> None:
        """Bisection on the step length for the first sign change in (t, t + dt]; the instance
        ends just after it (the indicators have their new sign)."""
        lo, hi = 0.0, dt
        while hi - lo > EVENT_TOLERANCE:
            mid = 0.5 * (lo + hi)
            xm = self._rk4(t, x, mid)
            zm = self._zbuf[:self._nz]
            if _crossed(z, zm):
                hi, x_hi, z_hi = mid, xm, zm
            else:
                lo = mid
        self._place(t + hi, x_hi)
        self._x, self._z = x_hi, z_hi

    # --- CVode ------------------------------------------------------------------------------------------
    def _cvode_to(self, target: float, no_set) -> tuple[bool, bool]:
        if self._cvode is None:
            if _CVODE_MISSING:
                raise _Refused(_CVODE_MISSING)
            self._cvode = _CVode(self)
        return self._cvode.advance(target, no_set)


class _CVode(CVodeSolver):
    """fmpy's CVode solver on a :class:`ModelExchangeFmu`: its constructor sets CVode up (BDF,
    dense Newton, root finding on the event indicators, absolute tolerance rtol times the
    nominals); the right-hand side and root functions are this host's, which report a failure
    to CVode (return -1) instead of ignoring it, and :meth:`advance` stops exactly at the target
    (CVodeSetStopTime) so that no work is spent past a communication point or a time event."""

    def __init__(self, host: ModelExchangeFmu):
        self._host = host
        self._why = ""
        self._tret = c_double()
        steps = host._steps
        if steps is not None:  # CVode calls the compiled functions directly (user data: the host's GacppMe)
            self.f = ctypes.cast(steps.gacpp_me_rhs, c_void_p).value
            self.g = ctypes.cast(steps.gacpp_me_roots, c_void_p).value
        super().__init__(nx=host._nx, nz=host._nz, get_x=self._read_states, set_x=None, get_dx=None, get_z=None,
                         get_nominals=self._read_nominals, set_time=None, input=None, startTime=host._time,
                         maxStep=float("inf"), relativeTolerance=host.rtol, maxNumSteps=MAX_DERIVATIVE_EVALUATIONS)
        if steps is not None:
            host._me.discrete = int(self.discrete)
            if _set_user_data(self.cvode_mem, ctypes.addressof(host._me)) != 0:
                raise _Refused("CVodeSetUserData failed")
        if _clear_handlers is not None:  # CVode's reasons reach ``messages``, not stderr
            _clear_handlers(self.sunctx)
            SUNContext_PushErrHandler(self.sunctx, self.ehfun_, None)

    def _read_states(self, px, nx) -> None:
        for i in range(nx):
            px[i] = self._host._x[i]

    def _read_nominals(self, px, nx) -> None:
        if self._host._fd["fmi2GetNominalsOfContinuousStates"](self._host._comp, px, nx) > _WARNING:
            for i in range(nx):
                px[i] = 1.0

    def _fault(self, why: str) -> int:
        self._why = why
        return -1

    def f(self, t, y, ydot, user_data) -> int:
        """Right-hand side: the FMU's derivatives at (t, y)."""
        host = self._host
        try:
            host.evaluations += 1
            if host.evaluations > MAX_DERIVATIVE_EVALUATIONS:
                return self._fault(f"more than {MAX_DERIVATIVE_EVALUATIONS} evaluations of the derivatives in one step")
            r, c, tb = host._raw, host._cc, host._tbuf
            tb.value = t
            if self.discrete:
                _data(ydot)[0] = 0.0
                return 0 if r.fmi2SetTime(c, tb) <= _WARNING else self._fault(f"fmi2SetTime(t = {t!r}) failed")
            n = host._cnx
            if (r.fmi2SetTime(c, tb) | r.fmi2SetContinuousStates(c, _data(y), n) | r.fmi2GetDerivatives(
                    c, _data(ydot), n)) > _WARNING:
                return self._fault(f"the derivatives at t = {t!r} s could not be evaluated")
            return 0
        except BaseException as exc:  # nothing may escape into CVode
            return self._fault(f"internal error of the host: {type(exc).__name__}: {exc}")

    def g(self, t, y, gout, user_data) -> int:
        """Root function: the FMU's event indicators at (t, y)."""
        host = self._host
        try:
            r, c, tb = host._raw, host._cc, host._tbuf
            tb.value = t
            bad = r.fmi2SetTime(c, tb) | r.fmi2GetEventIndicators(c, gout, host._cnz) if self.discrete else \
                r.fmi2SetTime(c, tb) | r.fmi2SetContinuousStates(c, _data(y), host._cnx) | r.fmi2GetEventIndicators(
                    c, gout, host._cnz)
            if bad > _WARNING:
                return self._fault(f"the event indicators at t = {t!r} s could not be evaluated")
            return 0
        except BaseException as exc:
            return self._fault(f"internal error of the host: {type(exc).__name__}: {exc}")

    def restart(self) -> None:
        """Start again from the host's state and time (after an event or an input change)."""
        host = self._host
        if not self.discrete:
            self._read_states(self.px, self.nx)
            if host._info.nominalsOfContinuousStatesChanged:
                self._read_nominals(self.pabstol, self.nx)
                for i in range(self.nx):
                    self.pabstol[i] *= self.reltol
                CVodeSVtolerances(self.cvode_mem, self.reltol, self.abstol)
        if CVodeReInit(self.cvode_mem, host._time, self.x) != 0:
            raise _Refused(f"CVodeReInit failed at t = {host._time!r} s")
        host._changed = False

    def advance(self, target: float, no_set) -> tuple[bool, bool]:
        """Integrate to ``target`` or to the first root before it; (state event, step event)."""
        host = self._host
        if host._changed:
            self.restart()
        self._why = ""
        me = host._me if host._steps is not None else None
        if me is not None:
            me.evaluations, me.fault = host.evaluations, 0
        _set_stop_time(self.cvode_mem, target)
        flag = CVode(self.cvode_mem, target, self.x, byref(self._tret), CV_NORMAL)
        if me is not None:
            host.evaluations = me.evaluations
            if me.fault:
                self._why = host._fault_reason(me)
        if flag < 0:
            detail = self._why or (self.error_info[3] if self.error_info else "")
            raise _Refused(f"CVode failed (flag {flag}) integrating from t = {host._time!r} s to {target!r} s"
                           + (f": {detail}" if detail else ""))
        x = [self.px[i] for i in range(host._nx)]
        host._place(self._tret.value, x)
        host._x, host._z = x, host._zbuf[:host._nz]
        return flag == CV_ROOT_RETURN, host._completed(no_set)


# ------------------------------------------------------------------------------------------------
class _Slave:
    """The fmpy ``FMU2Slave`` methods ``gacpp check`` uses, on a :class:`ModelExchangeFmu`:
    the same calls as ``dll``, ``FMICallException`` for a status above fmi2Warning."""

    def __init__(self, host: ModelExchangeFmu):
        self._host = host
        self.component = host.c

    def _run(self, name: str, *args):
        method = getattr(self._host, _HOSTED[name][1])
        st = _guarded(self._host, name, method)(self._host.c, *args)
        if st > _WARNING:
            raise FMICallException(function=name, status=st)
        return st

    def setupExperiment(self, tolerance=None, startTime=0.0, stopTime=None):
        return self._run("fmi2SetupExperiment", int(tolerance is not None), float(tolerance or 0.0), float(startTime),
                         int(stopTime is not None), float(stopTime or 0.0))

    def enterInitializationMode(self):
        return self._run("fmi2EnterInitializationMode")

    def exitInitializationMode(self):
        return self._run("fmi2ExitInitializationMode")

    def doStep(self, currentCommunicationPoint, communicationStepSize, noSetFMUStatePriorToCurrentPoint=True):
        return self._run("fmi2DoStep", float(currentCommunicationPoint), float(communicationStepSize),
                         int(bool(noSetFMUStatePriorToCurrentPoint)))

    def _get(self, name, vr, kind):
        buf = (kind * len(vr))()
        self._run(name, (c_uint * len(vr))(*vr), len(vr), buf)
        return list(buf)

    def getReal(self, vr):
        return self._get("fmi2GetReal", vr, c_double)

    def getInteger(self, vr):
        return self._get("fmi2GetInteger", vr, c_int)

    def getBoolean(self, vr):
        return [v != 0 for v in self._get("fmi2GetBoolean", vr, c_int)]

    def setReal(self, vr, values):
        self._run("fmi2SetReal", (c_uint * len(vr))(*vr), len(vr), (c_double * len(vr))(*values))

    def setInteger(self, vr, values):
        self._run("fmi2SetInteger", (c_uint * len(vr))(*vr), len(vr), (c_int * len(vr))(*values))

    def setBoolean(self, vr, values):
        flags = [int(bool(v)) for v in values]
        self._run("fmi2SetBoolean", (c_uint * len(vr))(*vr), len(vr), (c_int * len(vr))(*flags))

    def terminate(self):
        return self._run("fmi2Terminate")

    def reset(self):
        return self._run("fmi2Reset")

    def freeInstance(self):
        self._host.free()
