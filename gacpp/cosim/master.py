"""Co-simulation master on fmpy's ``FMU2Slave``: one FMU per role, connected by variable name.

Order at each communication point ``t_k = k h`` (Gauss-Seidel, the default of the role contract):
the controller reads the pattern's and plant's outputs at ``t_k`` and steps; then the plant, with
the new torque, and the pattern step to ``t_k + h``.  Jacobi: every FMU steps on the values at
``t_k``; the plant then sees the torque one step later (one sample of extra delay).

Row ``k`` of the result holds every output of every FMU at ``t_k``; the controller's outputs are
the ones the plant receives for ``[t_k, t_k + h]``: after the controller's step at ``t_k``
(Gauss-Seidel, the same rows as the in-process engine) or before it (Jacobi).

fmpy loads, instantiates and initialises the FMUs (``FMU2Slave``). A communication step is then
a fixed program of FMI calls: one get/set per variable type and FMU (an input block only when a
value changed), the three doSteps, and the recording of a row. The C loop of
``gacpp/cosim/csrc/cosim_steps.c`` (:mod:`gacpp.cosim.cloop`) runs that program on the FMUs' own function
pointers, 500 steps per call from Python, with the GIL held (PyDLL), so that a pythonfmu FMU does
not release and re-take it around every call. Without a C compiler the same program runs in
Python (``info["loop"]`` says which); both make the same calls in the same order and give the
same result bit for bit (tests/test_master_loop.py). Ctrl-C is raised between two blocks of
steps (see _interrupt_between_blocks).
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import math
import shutil
import signal
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from gacpp.cosim import cloop
from gacpp.cosim.hosting import HostedFmu, extract_fmu, load_model_description
from gacpp.cosim.params import coerce_variable
from gacpp.cosim.results import steps_of
from gacpp.cosim.roles import ROLES, ContractError, check_role, connections_of, variable_unit
from gacpp.errors import FmuError

__all__ = ["MASTERS", "CoSimulation", "FmuError", "load_model_description", "RoleFmu"]

logger = logging.getLogger(__name__)

MASTERS = ("gauss-seidel", "jacobi")


@dataclass
class RoleFmu:
    """One loaded FMU instance in a role (a :class:`~gacpp.cosim.hosting.HostedFmu`)."""

    role: str
    path: Path
    md: object
    unzip: Path
    hosted: HostedFmu | None = None
    vars: dict = field(default_factory=dict)
    running: bool = False  # set up and not yet terminated

    # --- life cycle -----------------------------------------------------------------------------
    def instantiate(self, logging_on: bool = True) -> None:
        """Instantiate with logging on by default: pythonfmu drops every message otherwise."""
        self.hosted = HostedFmu(self.md, self.unzip, self.role, what=f"{self.role} FMU {self.path.name}",
                                logging_on=logging_on, log_name=f"{self.role} FMU")
        self.fmu = self.hosted.fmu
        self._dll = self.hosted.dll
        self._c = self.hosted.c

    def check(self, status: int, what: str) -> None:
        self.hosted.check(status, what)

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
        t = v.type
        if t == "Real":
            status = self._dll.fmi2SetReal(self._c, _vr([v]), 1, (ctypes.c_double * 1)(value))
        elif t in ("Integer", "Enumeration"):
            status = self._dll.fmi2SetInteger(self._c, _vr([v]), 1, (ctypes.c_int * 1)(value))
        elif t == "Boolean":
            status = self._dll.fmi2SetBoolean(self._c, _vr([v]), 1, (ctypes.c_int * 1)(int(value)))
        else:
            status = self._dll.fmi2SetString(self._c, _vr([v]), 1, (ctypes.c_char_p * 1)(str(value).encode("utf-8")))
        self.check(status, f"set{t}({name}={value!r})")


def _getter(dll, kind):
    return dll.fmi2GetReal if kind == "Real" else dll.fmi2GetInteger if kind == "Integer" else dll.fmi2GetBoolean


def _setter(dll, kind):
    return dll.fmi2SetReal if kind == "Real" else dll.fmi2SetInteger if kind == "Integer" else dll.fmi2SetBoolean


def _vr(variables):
    return (ctypes.c_uint * len(variables))(*[v.valueReference for v in variables])


class _Exchange:
    """Pre-built arrays for one typed block of variables of one FMU."""

    __slots__ = ("names", "vr", "buf", "n", "kind")

    def __init__(self, variables, kind: str):
        self.names = [v.name for v in variables]
        self.vr = _vr(variables)
        self.n = len(variables)
        self.kind = kind
        self.buf = (ctypes.c_double * self.n)() if kind == "Real" else (ctypes.c_int * self.n)()


class CoSimulation:
    """The walking closed loop of three FMUs.

    Parameters
    ----------
    fmus : dict
        ``{"pattern": path, "controller": path, "plant": path}``.
    parameters : dict, optional
        ``{role: {name: value}}`` set before initialisation (values as text or numbers).
    step_size : float, optional
        Communication step [s]; default: the controller's DefaultExperiment stepSize.
    master : {"gauss-seidel", "jacobi"}
    """

    def __init__(self, fmus: dict, parameters: dict | None = None, *, step_size: float | None = None,
                 master: str = "gauss-seidel", logging_on: bool = True, workdir: str | Path | None = None) -> None:
        if master not in MASTERS:
            raise ValueError(f"master must be one of {MASTERS}, got {master!r}")
        missing = [r for r in ROLES if r not in fmus]
        if missing:
            raise ValueError(f"no FMU given for role(s) {missing}")
        self.paths = {r: Path(fmus[r]) for r in ROLES}
        self.parameters = {r: dict((parameters or {}).get(r, {})) for r in ROLES}
        self.master = master
        self.logging_on = logging_on
        self.workdir = None if workdir is None else Path(workdir)  # where the FMUs are extracted (default: a temp dir)
        self.mds = {}
        for role in ROLES:
            md = load_model_description(self.paths[role], role)
            problems = check_role(md, role)
            if problems:
                raise ContractError(f"{role} FMU {self.paths[role].name}", problems)
            self.mds[role] = md
        self.parameters = {role: self._typed(role, params) for role, params in self.parameters.items()}
        if step_size is None:
            de = self.mds["controller"].defaultExperiment
            if de is None or de.stepSize is None:
                raise FmuError("the controller FMU has no DefaultExperiment stepSize; give the step size explicitly")
            step_size = float(de.stepSize)
        if not (math.isfinite(step_size) and step_size > 0):
            raise ValueError(f"step_size must be a finite number > 0, got {step_size!r}")
        self.h = float(step_size)

    def _typed(self, role: str, params: dict) -> dict:
        """``params`` of one role checked against its model description and typed by the one
        coercion (:func:`gacpp.cosim.params.coerce_variable`; typed values pass unchanged), so
        that text or numbers given here fail with the parameter's name, not in ctypes."""
        names = {v.name: v for v in self.mds[role].modelVariables}
        out = {}
        for name, value in params.items():
            if name not in names:
                raise FmuError(f"{role} FMU {self.paths[role].name} has no parameter '{name}'")
            if names[name].causality != "parameter":
                raise FmuError(f"{role}.{name} has causality {names[name].causality}; only parameters can be set")
            out[name] = coerce_variable(names[name], value, f"{role}.{name}")
        return out

    def units(self) -> dict[str, str]:
        out = {"time": "s"}
        for role in ROLES:
            md = self.mds[role]
            for v in md.modelVariables:
                if v.causality == "output":
                    out.setdefault(v.name, variable_unit(v) or "1")
        return out

    # --- life cycle: one run frees everything; open()/close() keep instances for many runs ----------
    def open(self) -> "CoSimulation":
        """Extract and instantiate the FMUs once, so that :meth:`run` can be called many times
        (each run after the first starts with fmi2Reset).  Use as a context manager."""
        if getattr(self, "_open", None):
            return self
        fmus: dict[str, RoleFmu] = {}
        try:
            for role in ROLES:
                if self.workdir is None:
                    unzip = extract_fmu(self.paths[role], prefix=f"gacpp-{role}-")
                else:
                    self.workdir.mkdir(parents=True, exist_ok=True)
                    unzip = extract_fmu(self.paths[role], tempfile.mkdtemp(prefix=f"{role}-", dir=self.workdir))
                rf = RoleFmu(role, self.paths[role], self.mds[role], unzip)
                fmus[role] = rf
                rf.vars = {v.name: v for v in rf.md.modelVariables}
                rf.instantiate(self.logging_on)
        except BaseException:
            for rf in fmus.values():
                rf.free()
            raise
        self._open = fmus
        self._used = False
        return self

    def close(self) -> None:
        """Terminate and free every instance (idempotent)."""
        fmus, self._open = getattr(self, "_open", None), None
        for rf in (fmus or {}).values():
            rf.free()

    def __enter__(self) -> "CoSimulation":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    def run(self, duration: float, *, parameters: dict | None = None,
            progress: Callable[[int, int], None] | None = None):
        """Simulate ``duration`` seconds; returns ``(data, units, info)``.

        ``parameters`` (``{role: {name: value}}``) are applied on top of the constructor's for this
        run only.  Without :meth:`open` the instances are created for this run and always freed
        (also on error and on Ctrl-C); with it they are reset and reused.
        """
        columns = 1 + sum(1 for md in self.mds.values() for v in md.modelVariables if v.causality == "output")
        n = steps_of(duration, self.h, columns)
        h = self.h
        own = not getattr(self, "_open", None)
        if own:
            self.open()
        try:
            fmus = self._open
            for role in ROLES:
                rf = fmus[role]
                if self._used:
                    rf.check(rf._dll.fmi2Reset(rf._c), "reset")
                rf.check(rf._dll.fmi2SetupExperiment(rf._c, 0, ctypes.c_double(0.0), ctypes.c_double(0.0), 1,
                                                     ctypes.c_double(n * h)), "setupExperiment")
                extra = self._typed(role, (parameters or {}).get(role, {}))
                for name, value in {**self.parameters[role], **extra}.items():
                    rf.set_start(name, value)
            self._used = True
            result = self._loop(fmus, n, h, progress)
            for rf in fmus.values():
                st = rf._dll.fmi2Terminate(rf._c)
                rf.running = False
                if st > 1 and not result[2]["error"]:
                    rf.check(st, "terminate")
            return result
        except BaseException:
            if not own:  # an instance in an unknown state is not reused
                self.close()
            raise
        finally:
            if own:
                self.close()

    # ---------------------------------------------------------------------------------------------
    def _loop(self, fmus, n, h, progress):
        pat, ctl, pla = fmus["pattern"], fmus["controller"], fmus["plant"]
        # outputs of each FMU by type; inputs connected by name to the output of another role
        outs: dict[str, list[_Exchange]] = {}
        for role, rf in fmus.items():
            outs[role] = [_Exchange(vs, kind) for kind in ("Real", "Integer", "Boolean")
                          if (vs := [v for v in rf.md.modelVariables if v.causality == "output" and v.type == kind])]
        where = {(role, name): (ex, i) for role in ROLES for ex in outs[role] for i, name in enumerate(ex.names)}
        feeds = {(dst, inp): where[(src, out)] for src, out, dst, inp in connections_of(self.mds)}
        getters: dict[str, list] = {}
        setters: dict[str, list] = {}
        for role, rf in fmus.items():
            getters[role] = [_Op(cloop.OP_GET, rf, ex) for ex in outs[role]]
            blocks = []
            for kind in ("Real", "Integer", "Boolean"):
                src = [(v, *feeds[(role, v.name)]) for v in rf.md.modelVariables
                       if v.causality == "input" and v.type == kind and (role, v.name) in feeds]
                if src:
                    op = _Op(cloop.OP_SET, rf, _Exchange([v for v, _, _ in src], kind))
                    op.links = [(j, sb.buf, i) for j, (_, sb, i) in enumerate(src)]
                    blocks.append(op)
            setters[role] = blocks

        # initialisation: exchange the start values once so every input starts connected
        for rf in (pat, ctl, pla):
            rf.check(rf._dll.fmi2EnterInitializationMode(rf._c), "enterInitializationMode")
        for role in ("pattern", "plant", "controller"):
            for op in getters[role]:
                op.run_python(0, h)
        for role in ("controller", "plant"):
            for op in setters[role]:
                op.run_python(0, h)
        for rf in (pat, ctl, pla):
            rf.check(rf._dll.fmi2ExitInitializationMode(rf._c), "exitInitializationMode")
            rf.running = True  # from here on terminate is legal

        # one communication step as a program of FMI calls, run by the C loop or the Python loop
        step = {role: _Op(cloop.OP_STEP, fmus[role]) for role in ROLES}
        record = _Op(cloop.OP_RECORD, None)
        if self.master == "jacobi":  # every FMU steps on the values at t_k
            program = [*getters["pattern"], *getters["plant"], *getters["controller"], *setters["controller"],
                       *setters["plant"], step["controller"], record, step["plant"], step["pattern"]]
        else:
            program = [*getters["pattern"], *getters["plant"], *setters["controller"], step["controller"],
                       *getters["controller"], *setters["plant"], record, step["plant"], step["pattern"]]
        columns = [(ex.buf, j, ex.kind) for role in ROLES for ex in outs[role] for j in range(ex.n)]
        rows = np.zeros((n, len(columns)))
        lib = cloop.load()
        runner = _CLoop(lib, program, columns, rows) if lib is not None else _PythonLoop(program, columns, rows)
        error = None
        t0 = time.perf_counter()
        try:
            with _interrupt_between_blocks() as interrupted:
                chunk = 500
                for k0 in range(0, n, chunk):
                    k1 = min(k0 + chunk, n)
                    runner.run(k0, k1, h)
                    if interrupted():
                        raise KeyboardInterrupt
                    if progress is not None:
                        progress(k1, n)
        except FmuError as exc:
            error = str(exc)
        wall = time.perf_counter() - t0
        flat = rows[:runner.count]
        data = {"time": np.arange(runner.count) * h}
        seen = set()
        j = 0
        for role in ROLES:
            for ex in outs[role]:
                for name in ex.names:
                    col = name if name not in seen else f"{role}.{name}"
                    seen.add(name)
                    data[col] = flat[:, j].copy()
                    j += 1
        units = self.units()
        info = {"engine": "fmu", "master": self.master, "step_size": h, "wall_s": wall, "steps": runner.count,
                "error": error, "loop": runner.name}
        return data, {k2: units.get(k2.split(".")[-1], "1") for k2 in data}, info


@contextlib.contextmanager
def _interrupt_between_blocks():
    """Ctrl-C is raised between two blocks of steps, never inside an FMU.

    The slaves of pythonfmu FMUs run Python in this thread; a KeyboardInterrupt raised there
    would reach pythonfmu, which turns it into fmi2Fatal and frees the instance. So while the
    loop runs, SIGINT only sets a flag (when this is the main thread and SIGINT has Python's
    default handler; a host's own handler is left alone), and the loop raises KeyboardInterrupt
    itself after the block in which the signal came.
    """
    flag = []
    installed = False
    if threading.current_thread() is threading.main_thread() \
            and signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, lambda signum, frame: flag.append(signum))
        installed = True
    try:
        yield lambda: bool(flag)
    finally:
        if installed:
            signal.signal(signal.SIGINT, signal.default_int_handler)


class _Op:
    """One FMI call of the step program (or the recording of a row)."""

    __slots__ = ("op", "rf", "ex", "links", "last", "fn")

    def __init__(self, op: int, rf, ex: _Exchange | None = None):
        self.op, self.rf, self.ex = op, rf, ex
        self.links = []
        self.last = None
        if op == cloop.OP_GET:
            self.fn = _getter(rf._dll, ex.kind)
        elif op == cloop.OP_SET:
            self.fn = _setter(rf._dll, ex.kind)
        elif op == cloop.OP_STEP:
            self.fn = rf._dll.fmi2DoStep
        else:
            self.fn = None

    def what(self, t: float, h: float) -> str:
        if self.op == cloop.OP_GET:
            return f"get{self.ex.kind}"
        if self.op == cloop.OP_SET:
            return f"set{self.ex.kind}"
        return f"doStep(t={t:.6g}, h={h:g})"

    def run_python(self, t: float, h: float) -> None:
        """The call in Python (initialisation, and the loop without a C compiler)."""
        op = self.op
        if op == cloop.OP_GET:
            ex = self.ex
            st = self.fn(self.rf._c, ex.vr, ex.n, ex.buf)
        elif op == cloop.OP_SET:
            ex = self.ex
            buf = ex.buf
            for j, src, i in self.links:
                buf[j] = src[i]
            now = buf[:]
            if now == self.last:  # inputs keep their values: only changed ones are sent
                return
            st = self.fn(self.rf._c, ex.vr, ex.n, buf)
            if st > 1:
                self.rf.check(st, self.what(t, h))
            self.last = now
            return
        else:
            st = self.fn(self.rf._c, ctypes.c_double(t), ctypes.c_double(h), 1)
        if st > 1:
            self.rf.check(st, self.what(t, h))


class _PythonLoop:
    name = "python"

    def __init__(self, program, columns, rows):
        self.program, self.columns, self.rows = program, columns, rows
        self.count = 0

    def run(self, k0: int, k1: int, h: float) -> None:
        program, columns, rows = self.program, self.columns, self.rows
        for k in range(k0, k1):
            t = k * h
            for op in program:
                if op.op == cloop.OP_RECORD:
                    rows[self.count] = [buf[j] for buf, j, _ in columns]
                    self.count += 1
                else:
                    op.run_python(t, h)


class _CLoop:
    """The same program as C structures for ``gacpp_cosim_steps`` (gacpp/cosim/csrc/cosim_steps.c)."""

    name = "c"

    def __init__(self, lib, program, columns, rows):
        self._fn = lib.gacpp_cosim_steps
        self.program = program
        self._ops = (cloop.GacppOp * len(program))()
        self._keep = []  # arrays the C structures point into
        for i, op in enumerate(program):
            c = self._ops[i]
            c.op = op.op
            if op.op == cloop.OP_RECORD:
                continue
            c.fn = ctypes.cast(op.fn, ctypes.c_void_p).value
            c.c = op.rf._c
            if op.ex is not None:
                ex = op.ex
                c.kind = cloop.KIND_REAL if ex.kind == "Real" else cloop.KIND_INT
                c.vr = ctypes.addressof(ex.vr)
                c.n = ex.n
                c.buf = ctypes.addressof(ex.buf)
            if op.op == cloop.OP_SET:
                src = (ctypes.c_void_p * ex.n)(*[_element(buf, i) for _, buf, i in op.links])
                last = type(ex.buf)()
                if op.last is not None:  # the values sent at initialisation
                    last[:] = op.last
                    c.have_last = 1
                self._keep += [src, last]
                c.src = ctypes.addressof(src)
                c.last = ctypes.addressof(last)
        cols = (ctypes.c_void_p * max(len(columns), 1))(*[_element(buf, j) for buf, j, _ in columns])
        kinds = (ctypes.c_int * max(len(columns), 1))(
            *[cloop.KIND_REAL if kind == "Real" else cloop.KIND_INT for _, _, kind in columns])
        self._keep += [cols, kinds, rows]
        self._rec = cloop.GacppRecord(len(columns), ctypes.addressof(cols), ctypes.addressof(kinds),
                                      rows.ctypes.data, rows.shape[0], 0)
        self._k = ctypes.c_long()
        self._i = ctypes.c_size_t()
        self._st = ctypes.c_int()

    @property
    def count(self) -> int:
        return self._rec.count

    def run(self, k0: int, k1: int, h: float) -> None:
        why = self._fn(self._ops, len(self.program), ctypes.byref(self._rec), k0, k1, h,
                       ctypes.byref(self._k), ctypes.byref(self._i), ctypes.byref(self._st))
        if why == cloop.STOP_NONE:
            return
        if why != cloop.STOP_STATUS:  # a bug of the master, not of an FMU
            raise RuntimeError(f"gacpp_cosim_steps stopped with code {why} at step {self._k.value}")
        op = self.program[self._i.value]
        op.rf.check(self._st.value, op.what(self._k.value * h, h))


def _element(buf, i: int) -> int:
    """Address of element ``i`` of a ctypes array."""
    return ctypes.addressof(buf) + i * ctypes.sizeof(buf._type_)
