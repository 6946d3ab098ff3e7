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
import logging
import math
import signal
import tempfile
import threading
import time
from pathlib import Path
from typing import Callable

import numpy as np

from gacpp.cosim import cloop
from gacpp.cosim.binding import HOST_OPTIONS, Binding, bind_role, host_options, kind_of, links_of
from gacpp.cosim.hosting import extract_fmu, load_model_description
from gacpp.cosim.params import coerce_variable
from gacpp.cosim.program import EXCHANGED, CLoop, Exchange, Op, PythonLoop
from gacpp.cosim.results import steps_of
from gacpp.cosim.role_fmu import RoleFmu
from gacpp.cosim.roles import ROLES, ContractError, variable_unit
from gacpp.errors import FmuError

__all__ = ["MASTERS", "CoSimulation", "FmuError", "load_model_description", "RoleFmu"]

logger = logging.getLogger(__name__)

MASTERS = ("gauss-seidel", "jacobi")


class CoSimulation:
    """The walking closed loop of three FMUs.

    Parameters
    ----------
    fmus : dict
        ``{"pattern": path, "controller": path, "plant": path}``.
    parameters : dict, optional
        ``{role: {name: value}}`` set before initialisation (values as text or numbers); the host
        options of :data:`gacpp.cosim.binding.HOST_OPTIONS` (``substeps``, ``interface``, ``solver``,
        ``solver_step``, ``rtol``) go to the host when the FMU has no parameter of that name.
    maps : dict, optional
        ``{role: {contract name: FMU variable}}`` (``{"plant": {"theta": "inertia.phi"}}``).
    step_size : float, optional
        Communication step [s]; default: the controller's ``Ts`` when it is set, else its
        DefaultExperiment stepSize.
    master : {"gauss-seidel", "jacobi"}
    """

    def __init__(self, fmus: dict, parameters: dict | None = None, *, maps: dict | None = None,
                 step_size: float | None = None, master: str = "gauss-seidel", logging_on: bool = True,
                 workdir: str | Path | None = None) -> None:
        if master not in MASTERS:
            raise ValueError(f"master must be one of {MASTERS}, got {master!r}")
        missing = [r for r in ROLES if r not in fmus]
        if missing:
            raise ValueError(f"no FMU given for role(s) {missing}")
        self.paths = {r: Path(fmus[r]) for r in ROLES}
        self.master = master
        self.logging_on = logging_on
        self.workdir = None if workdir is None else Path(workdir)  # where the FMUs are extracted (default: a temp dir)
        self.mds = {role: load_model_description(self.paths[role], role) for role in ROLES}
        raw = {r: dict((parameters or {}).get(r, {})) for r in ROLES}
        self.options = {role: self._options(role, raw[role]) for role in ROLES}
        self.parameters = {role: self._typed(role, raw[role]) for role in ROLES}
        self.h = self._step_size(step_size)
        self.maps = {r: dict((maps or {}).get(r, {})) for r in ROLES}
        self.bindings: dict[str, Binding] = {}
        for role in ROLES:
            binding = bind_role(self.mds[role], role, self.maps[role], step_size=self.h, options=self.options[role])
            if binding.problems:
                raise ContractError(f"{role} FMU {self.paths[role].name}", binding.problems)
            for note in binding.notes:
                logger.info("%s FMU %s: %s", role, self.paths[role].name, note)
            self.bindings[role] = binding

    def _step_size(self, step_size: float | None) -> float:
        if step_size is None:
            ts = self.parameters["controller"].get("Ts")
            if ts is not None:
                step_size = float(ts)
            else:
                de = self.mds["controller"].defaultExperiment
                if de is None or de.stepSize is None:
                    raise FmuError("the controller FMU has no DefaultExperiment stepSize; give the step size "
                                   "explicitly")
                step_size = float(de.stepSize)
        if not (math.isfinite(step_size) and step_size > 0):
            raise ValueError(f"step_size must be a finite number > 0, got {step_size!r}")
        return float(step_size)

    def _options(self, role: str, params: dict) -> dict:
        """The host options among ``params`` (removed from it): names of HOST_OPTIONS that are not
        parameters of the FMU."""
        names = {v.name for v in self.mds[role].modelVariables}
        given = {n: params.pop(n) for n in [n for n in params if n in HOST_OPTIONS and n not in names]}
        return host_options(role, given)

    def _typed(self, role: str, params: dict) -> dict:
        """``params`` of one role checked against its model description and typed by the one
        coercion (:func:`gacpp.cosim.params.coerce_variable`; typed values pass unchanged), so
        that text or numbers given here fail with the parameter's name, not in ctypes."""
        names = {v.name: v for v in self.mds[role].modelVariables}
        out = {}
        for name, value in params.items():
            if name in HOST_OPTIONS and name not in names:  # given to run(): already split off in __init__
                raise FmuError(f"{role}.{name} is a host option: give it when the loop is made, not per run")
            if name not in names:
                raise FmuError(f"{role} FMU {self.paths[role].name} has no parameter '{name}'")
            if names[name].causality != "parameter":
                raise FmuError(f"{role}.{name} has causality {names[name].causality}; only parameters can be set")
            out[name] = coerce_variable(names[name], value, f"{role}.{name}")
        return out

    def _recorded(self, role: str) -> list[tuple[object, str, str]]:
        """``(variable, column name, unit)`` of every recorded value of a role: its outputs (and the
        local variables bound to output ports). A port is recorded under its contract name, in the
        contract's unit; any other variable whose name is the contract name of a bound output port
        (of any role) as ``role.name``, in its own unit, so that the contract's column is always the
        port's."""
        claimed = {p.name for b in self.bindings.values() for p in b.ports.values() if p.contract.causality == "output"}
        port_of = {p.variable.name: p for p in self.bindings[role].ports.values() if p.contract.causality == "output"}
        out = []
        for v in self.mds[role].modelVariables:
            port = port_of.get(v.name)
            if port is not None:
                out.append((v, port.name, port.contract.unit or "1"))
            elif v.causality == "output":
                out.append((v, f"{role}.{v.name}" if v.name in claimed else v.name, variable_unit(v) or "1"))
        return out

    def _units_of(self, role: str) -> dict[str, str]:
        """``{column name: unit}`` of a role's recorded values (a port in the contract's unit)."""
        return {name: unit for _, name, unit in self._recorded(role)}

    def units(self) -> dict[str, str]:
        out = {"time": "s"}
        for role in ROLES:
            for name, unit in self._units_of(role).items():
                out.setdefault(name, unit)
        return out

    # --- life cycle: one run frees everything; open()/close() keep instances for many runs ----------
    def open(self) -> "CoSimulation":
        """Extract and instantiate the FMUs once, so that :meth:`run` can be called many times
        (each run after the first starts with a reset).  Use as a context manager."""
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
                rf = RoleFmu(role, self.paths[role], self.mds[role], unzip, self.bindings[role], self.options[role])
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
        columns = 1 + sum(len(self._recorded(role)) for role in ROLES)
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
                    rf.reset()
                rf.setup(n * h)
                extra = self._typed(role, (parameters or {}).get(role, {}))
                for name, value in {**self.parameters[role], **extra}.items():
                    rf.set_start(name, value)
            self._used = True
            result = self._loop(fmus, n, h, progress)
            for rf in fmus.values():
                st = rf.terminate()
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
    def _exchanges(self, fmus):
        """The typed blocks of every role: outputs (with their column names and the conversions
        to the contract's units) and connected inputs (with their sources and the conversions to
        the FMU's units)."""
        outs: dict[str, list[Exchange]] = {}
        column: dict[tuple[str, str], str] = {}
        for role, rf in fmus.items():
            recorded = self._recorded(role)
            ports = self.bindings[role].ports
            outs[role] = []
            for kind, types2, types3 in EXCHANGED:
                types = types3 if rf.fmi == 3 else types2
                vs = [(v, name) for v, name, _ in recorded if v.type in types]
                if vs:
                    conv = {i: ports[name].conversion for i, (_, name) in enumerate(vs)
                            if name in ports and ports[name].conversion is not None}
                    outs[role].append(Exchange([v for v, _ in vs], kind, conv))
                    column.update({(role, v.name): name for v, name in vs})
        where = {(role, name): (ex, i) for role in ROLES for ex in outs[role] for i, name in enumerate(ex.names)}
        feeds = {(dst, dvar): where[(src, svar)] for src, svar, dst, dvar in links_of(self.bindings)
                 if (src, svar) in where}
        setters: dict[str, list] = {}
        for role, rf in fmus.items():
            by_var = {p.variable.name: p for p in self.bindings[role].ports.values()}
            blocks = []
            for v in rf.md.modelVariables:
                # FMI 3.0 sets an Enumeration with fmi3SetInt64, which the Int32 block does not do
                if rf.fmi == 3 and v.type == "Enumeration" and v.causality == "input" and (role, v.name) in feeds:
                    raise FmuError(f"{role}.{v.name} is an FMI 3.0 Enumeration input: the loop exchanges Int32 "
                                   "integers only; declare it Int32 or leave it unconnected")
            for kind, _, _ in EXCHANGED:
                src = [(v, *feeds[(role, v.name)]) for v in rf.md.modelVariables
                       if v.causality == "input" and kind_of(v) == kind and (role, v.name) in feeds]
                if src:
                    conv = {j: by_var[v.name].conversion for j, (v, _, _) in enumerate(src)
                            if v.name in by_var and by_var[v.name].conversion is not None}
                    op = Op(cloop.OP_SET, rf, Exchange([v for v, _, _ in src], kind, conv))
                    op.links = [(j, sb.buf, i) for j, (_, sb, i) in enumerate(src)]
                    blocks.append(op)
            setters[role] = blocks
        return outs, column, setters

    def _loop(self, fmus, n, h, progress):
        pat, ctl, pla = fmus["pattern"], fmus["controller"], fmus["plant"]
        outs, column, setters = self._exchanges(fmus)
        getters = {role: [Op(cloop.OP_GET, rf, ex) for ex in outs[role]] for role, rf in fmus.items()}

        # initialisation: exchange the start values once so every input starts connected
        for rf in (pat, ctl, pla):
            rf.enter_initialization()
        for role in ("pattern", "plant", "controller"):
            for op in getters[role]:
                op.run_python(0, h)
        for role in ("controller", "plant"):
            for op in setters[role]:
                op.run_python(0, h)
        for rf in (pat, ctl, pla):
            rf.exit_initialization()
            rf.running = True  # from here on terminate is legal

        # one communication step as a program of FMI calls, run by the C loop or the Python loop
        step = {role: Op(cloop.OP_STEP, fmus[role]) for role in ROLES}
        record = Op(cloop.OP_RECORD, None)
        if self.master == "jacobi":  # every FMU steps on the values at t_k
            program = [*getters["pattern"], *getters["plant"], *getters["controller"], *setters["controller"],
                       *setters["plant"], step["controller"], record, step["plant"], step["pattern"]]
        else:
            program = [*getters["pattern"], *getters["plant"], *setters["controller"], step["controller"],
                       *getters["controller"], *setters["plant"], record, step["plant"], step["pattern"]]
        columns = [(ex.buf, j, ex.kind) for role in ROLES for ex in outs[role] for j in range(ex.n)]
        rows = np.zeros((n, len(columns)))
        lib = cloop.load()
        runner = CLoop(lib, program, columns, rows) if lib is not None else PythonLoop(program, columns, rows)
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
        units = {"time": "s"}
        unit_of = {(role, name): unit for role in ROLES for name, unit in self._units_of(role).items()}
        j = 0
        for role in ROLES:
            for ex in outs[role]:
                for name in ex.names:
                    label = column[(role, name)]
                    col = label if label not in data else f"{role}.{label}"
                    data[col] = flat[:, j].copy()
                    units[col] = unit_of.get((role, label), "1")
                    j += 1
        info = {"engine": "fmu", "master": self.master, "step_size": h, "wall_s": wall, "steps": runner.count,
                "error": error, "loop": runner.name}
        return data, units, info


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


