"""``gacpp check``: FMU compliance checks that go past ``fmpy validate``, and the role contract.

``fmpy validate`` reads the XML only; it never loads the binary or calls a function, which is
where pythonfmu FMUs go wrong.  For each FMU (FMI 2.0 or 3.0; co-simulation, or Model Exchange
integrated by the host as the loop does) this module checks:

1. ``model-description``: the checks of ``fmpy validate``;
2. ``binary``: a binary for this platform exists and loads;
3. ``sequence``: the calling sequence — instantiate, setup, initialisation, steps of equal size
   (and of varying size when the FMU allows it), terminate, reset and a second run that repeats
   the first, free, and two instances at once;
4. ``illegal-calls``: each illegal call of the role contract (docs/interface.md) is answered with
   an error status, not OK: get of an output before initialisation, a communication point that
   does not continue the last one, h <= 0, set on an output, doStep after terminate;
5. ``finite-outputs``: every output is finite over a short run with default values;
6. ``role`` (with ``role``): how the FMU fills the role (:func:`gacpp.cosim.binding.bind_role`:
   names or the map, types, units and their conversions, sub-steps), and what the host does for it;
7. ``host``: what a non-Python host needs to load the FMU.

The steps are those of the loop: with a role, the communication step is the controller's Ts
(the controller's own, or the project controller's default for the other roles), each split into
the FMU's sub-steps; without one, the FMU's DefaultExperiment stepSize.

The verdict separates *cannot* from *can, with warnings*: a check that fails (``ok`` False) means
the FMU cannot fill the role or breaks its host; a warning (``ok`` True, ``warning`` True) is
something the user should know: a unit converted, sub-steps, an optional input left out, illegal
calls the FMU does not refuse (many exports do not check the calling sequence; the loop never
makes those calls), problems ``fmpy validate`` reports on an FMU that still runs. ``strict``
makes those last two failures again (the project's own FMUs are checked so).

The runtime checks (2-5) run in a child process, so an FMU that crashes its importer is reported
as a failed check instead of taking the checker down.
"""

from __future__ import annotations

import ctypes
import json
import math
import os
import shutil
import subprocess
import sys
import zipfile
from dataclasses import asdict, dataclass
from pathlib import Path

from fmpy.fmi1 import FMICallException

from gacpp.core.controller import ControllerConfig
from gacpp.cosim.binding import bind_role
from gacpp.cosim.hosting import (
    HostedFmu,
    HostedFmu3,
    binary_path,
    extract_fmu,
    fmi_major,
    load_model_description,
    status_name,
)
from gacpp.cosim.model_exchange import ModelExchangeFmu
from gacpp.errors import FmuError, GacppError

__all__ = ["Check", "check_fmu", "format_report", "to_json", "verdict", "CHECKS", "LOOP_STEP"]

CHECKS = ("model-description", "binary", "sequence", "illegal-calls", "finite-outputs", "role", "host")

#: the loop's communication step [s] for the roles other than the controller: the project
#: controller's sampling period
LOOP_STEP = ControllerConfig().Ts


@dataclass
class Check:
    fmu: str
    name: str
    ok: bool
    detail: str
    warning: bool = False

    def line(self) -> str:
        status = "ok  " if self.ok else "FAIL"
        if self.ok and self.warning:
            status = "warn"
        return f"{status}  {Path(self.fmu).name}: {self.name}: {self.detail}"


# ------------------------------------------------------------------------------------------------
# static checks (in this process)
# ------------------------------------------------------------------------------------------------
def _model_description(path: Path, strict: bool) -> tuple[Check, object]:
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    try:
        problems = validate_fmu(str(path))
    except Exception as exc:  # not a zip, no XML, ...
        return Check(str(path), "model-description", False, f"cannot be read: {exc}"), None
    md = None
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as exc:
        if not problems:
            return Check(str(path), "model-description", False, f"cannot be read: {exc}"), None
    if problems:
        text = "; ".join(str(p).strip().replace("\n", " ") for p in problems[:5])
        more = f" (+{len(problems) - 5} more)" if len(problems) > 5 else ""
        ok = md is not None and not strict
        return Check(str(path), "model-description", ok, f"{len(problems)} problem(s): {text}{more}",
                     warning=ok), md
    kinds = [k for k, i in (("co-simulation", md.coSimulation), ("Model Exchange", md.modelExchange)) if i is not None]
    if not kinds:
        return Check(str(path), "model-description", False,
                     "neither a co-simulation nor a Model Exchange interface"), md
    return Check(str(path), "model-description", True,
                 f"FMI {md.fmiVersion} {' and '.join(kinds)}, no problems found"), md


def _role(path: Path, binding) -> list[Check]:
    role = binding.role
    if binding.problems:
        checks = [Check(str(path), "role", False, f"cannot fill the {role} role: {p.variable}: expected {p.expected}; "
                        f"found {p.found}") for p in binding.problems]
        checks += [Check(str(path), "role", True, note, warning=True) for note in binding.notes]
        if binding.suggested:
            maps = " ".join(f"--map {role}.{k}={v}" for k, v in binding.suggested.items())
            checks.append(Check(str(path), "role", True, f"to try: {maps}", warning=True))
        return checks
    ports = ", ".join(f"{p.name}={p.variable.name}" for p in binding.ports.values() if p.variable.name != p.name)
    detail = f"fills the {role} role" + (f" ({ports})" if ports else "")
    checks = [Check(str(path), "role", True, detail)]
    checks += [Check(str(path), "role", True, note, warning=True) for note in binding.notes]
    return checks


def _host(path: Path) -> Check:
    with zipfile.ZipFile(path) as z:
        names = z.namelist()
    python_slave = any(n.startswith("resources/") and n.endswith(".py") for n in names) and any(
        "pythonfmu" in n for n in names)
    if not python_slave:
        return Check(str(path), "host", True, "no embedded Python found: any FMI host can load it")
    shim = any(n.endswith("gacpp_libpython.txt") for n in names)
    needs = ("the packages of resources/requirements.txt (`pythonfmu deploy -f FMU` installs them)"
             if "resources/requirements.txt" in names else "the packages its slave imports")
    text = (f"pythonfmu FMU: the embedded interpreter imports {needs} from the `python3` on PATH (or "
            "PYTHONHOME/PYTHONPATH); a non-Python host (C master, OMSimulator, Simulink) ")
    if shim:
        text += "finds libpython by itself (the binary loads it globally)"
    else:
        text += "must load libpython globally first (LD_PRELOAD=libpython3.X.so)"
    return Check(str(path), "host", True, text, warning=True)


# ------------------------------------------------------------------------------------------------
# runtime checks (in a child process)
# ------------------------------------------------------------------------------------------------
def _runtime(path: Path, plan: dict) -> list[Check]:
    env = dict(os.environ)
    cmd = [sys.executable, "-m", "gacpp.cosim.check", "--child", str(path), json.dumps(plan)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    except subprocess.TimeoutExpired:
        return [Check(str(path), "sequence", False, "the FMU did not answer within 300 s")]
    results = []
    for line in proc.stdout.splitlines():
        if line.startswith("CHECK "):
            d = json.loads(line[6:])
            results.append(Check(str(path), d["name"], d["ok"], d["detail"], d.get("warning", False)))
    done = {c.name for c in results}
    if proc.returncode != 0:
        how = f"signal {-proc.returncode}" if proc.returncode < 0 else f"exit code {proc.returncode}"
        tail = (proc.stderr.strip().splitlines() or [""])[-1][:300]
        name = next((n for n in ("binary", "sequence", "illegal-calls", "finite-outputs") if n not in done), "sequence")
        results.append(Check(str(path), name, False, f"the importer crashed ({how}) during this check {tail}".rstrip()))
    return results


def _report(name: str, ok: bool, detail: str, warning: bool = False) -> None:
    print("CHECK " + json.dumps({"name": name, "ok": bool(ok), "detail": detail, "warning": bool(warning)}),
          flush=True)


def _child(path: Path, plan: dict) -> int:
    """Run the runtime checks in this (child) process; one ``CHECK {json}`` line per check."""
    interface = plan.get("interface", "cs")
    try:
        md = load_model_description(path)
        unzip = extract_fmu(path, prefix="gacpp-check-")
    except FmuError as exc:  # UnsafeFmuError too (a modelIdentifier with a path in it, an unsafe entry)
        _report("binary", False, str(exc))
        return 0
    try:
        try:
            binary = binary_path(md, unzip, path.name, interface)
            ctypes.CDLL(str(binary))
        except FmuError as exc:  # UnsafeFmuError too: refused before loading anything
            _report("binary", False, str(exc))
            return 0
        except OSError as exc:
            _report("binary", False, f"{binary.relative_to(unzip)} does not load: {exc}")
            return 0
        solver = plan.get("solver") or "cvode"
        if plan.get("solver_step") is not None:
            solver = f"rk4, step {float(plan['solver_step']):g} s"
        _report("binary", True, f"{binary.relative_to(unzip)} loads" +
                (f" (Model Exchange, integrated by the host: {solver})" if interface == "me" else ""))
        runtime = _RuntimeChecks(md, unzip, plan)
        if runtime.sequence():
            runtime.illegal_calls()
            runtime.finite_outputs()
        return 0
    finally:
        shutil.rmtree(unzip, ignore_errors=True)


class _RuntimeChecks:
    """The checks that call the FMU, one method each, on instances made by :meth:`new`. FMI 2.0
    co-simulation through fmpy's FMU2Slave, FMI 3.0 through FMU3Slave, Model Exchange through the
    master's host of it (the same methods as FMU2Slave)."""

    def __init__(self, md, unzip: Path, plan: dict):
        self.md, self.unzip, self.plan = md, unzip, plan
        de = md.defaultExperiment
        own = float(de.stepSize) if de is not None and de.stepSize else 1e-3
        self.h = float(plan.get("step") or own)  # one communication step
        self.k = int(plan.get("substeps") or 1)    # the FMU's steps in it
        self.fmi = fmi_major(md) if plan.get("interface", "cs") == "cs" else 2
        real = ("Float64",) if self.fmi == 3 else ("Real",)
        self.reals = [v for v in md.modelVariables if v.causality == "output" and v.type in real]
        self.count = 0
        self.last = None

    def new(self):
        self.count += 1
        name = f"check{self.count}"
        if self.plan.get("interface", "cs") == "me":
            self.last = ModelExchangeFmu(self.md, self.unzip, name, what="the FMU", **self.solver())
        elif self.fmi == 3:
            self.last = HostedFmu3(self.md, self.unzip, name, what="the FMU")
        else:
            self.last = HostedFmu(self.md, self.unzip, name, what="the FMU")
        return self.last.fmu

    def solver(self) -> dict:
        """The Model Exchange host's solver options of the plan, as the loop gives them."""
        kw = {"solver": self.plan.get("solver") or "cvode"}
        if self.plan.get("rtol") is not None:
            kw["rtol"] = float(self.plan["rtol"])
        if self.plan.get("solver_step") is not None:
            kw["fixed_step"] = float(self.plan["solver_step"])
        return kw

    def last_error(self) -> str:
        message = self.last.last_message() if self.last is not None else ""
        return f": {message.splitlines()[0][:200]}" if message else ""

    def read(self, f) -> list:
        if not self.reals:
            return []
        vrs = [v.valueReference for v in self.reals]
        return f.getFloat64(vrs) if self.fmi == 3 else f.getReal(vrs)

    def start(self, f) -> None:
        if self.fmi == 3:
            f.enterInitializationMode(startTime=0.0)
        else:
            f.setupExperiment(startTime=0.0)
            f.enterInitializationMode()
        f.exitInitializationMode()

    def step(self, f, t: float, h: float) -> None:
        """One step of the FMU (``h`` its own step)."""
        if self.fmi == 3:
            if f.doStep(t, h)[1]:
                raise FMICallException("fmi3DoStep (terminateSimulation)", 3)
        else:
            f.doStep(t, h)

    def initialised(self):
        f = self.new()
        self.start(f)
        return f

    def run(self, f, n: int, sizes=None) -> list:
        """``n`` communication steps (of ``sizes[k]``, or the loop's), each ``k`` steps of the FMU."""
        self.start(f)
        t, rows = 0.0, []
        for j in range(n):
            step = sizes[j] if sizes else self.h
            hs = step / self.k
            for i in range(self.k):
                self.step(f, t + i * hs, hs)
            t += step
            rows.append(self.read(f))
        return rows

    def sequence(self) -> bool:
        """Equal steps, terminate, reset and a repeated run, varying steps (when allowed), two
        instances at once, free. False when the normal sequence fails (nothing more is checked)."""
        cs, n = self.md.coSimulation, 200
        varying = self.plan.get("interface", "cs") == "me" or bool(cs and cs.canHandleVariableCommunicationStepSize)
        try:
            a = self.new()
            first = self.run(a, n)
            a.terminate()
            a.reset()
            second = self.run(a, n)
            a.terminate()
            if varying and self.k == 1:
                a.reset()
                self.run(a, 20, [self.h * (1 + 0.5 * (k % 3)) for k in range(20)])
                a.terminate()
            b, c = self.new(), self.new()
            rb, rc = self.run(b, 50), self.run(c, 50)
            for f in (b, c):
                f.terminate()
                f.freeInstance()
            a.freeInstance()
        except FMICallException as exc:
            _report("sequence", False, f"{exc.function} returned fmi{self.fmi}{status_name(exc.status)} in the "
                    f"normal calling sequence{self.last_error()}")
            return False
        except GacppError as exc:  # refused by the host: instantiation failed (a GUID that does not match, ...)
            said = str(exc).splitlines()[0][:300] if str(exc) else type(exc).__name__
            _report("sequence", False, f"failed in the normal calling sequence: {said.removeprefix('the FMU: ')}")
            return False
        if first != second:
            _report("sequence", False, "reset did not repeat the first run")
        elif rb != rc:
            _report("sequence", False, "two instances at once gave different results")
        else:
            steps = f"{n} steps of {self.h:g} s" + (f" ({self.k} of the FMU's each)" if self.k > 1 else "")
            vary = "varying steps" if varying and self.k == 1 else "no varying steps (not allowed by the FMU)"
            _report("sequence", True, f"{steps}, terminate, reset and a repeated run, {vary}, "
                    "two instances at once, free")
        return True

    def illegal_calls(self) -> None:
        """Each illegal call of the role contract is answered with an error status."""
        h = self.h / self.k
        cases = []  # (what, prepare() -> instance, the illegal call on it)
        if self.reals:
            vr = self.reals[0].valueReference
            cases.append(("get of an output before initialisation", self.new, lambda f: self.read(f)))
        cases += [
            ("doStep at a communication point that does not continue the last one",
             lambda: self._stepped(self.initialised(), h), lambda f: self.step(f, 5 * h, h)),
            ("doStep with h = 0", self.initialised, lambda f: self.step(f, 0.0, 0.0)),
            ("doStep with h < 0", self.initialised, lambda f: self.step(f, 0.0, -h)),
        ]
        if self.reals:
            def set_output(f):
                return f.setFloat64([vr], [1.0]) if self.fmi == 3 else f.setReal([vr], [1.0])

            cases.append(("set on an output", self.initialised, set_output))
        cases.append(("doStep after terminate", lambda: _terminated(self._stepped(self.initialised(), h)),
                      lambda f: self.step(f, h, h)))
        failures, passed, made = [], [], []
        for what, prepare, call in cases:
            f = prepare()
            made.append(f)
            try:
                call(f)
                failures.append(f"{what} answered OK")
            except FMICallException as exc:
                (passed if exc.status >= 2 else failures).append(what)
        for f in made:
            try:
                f.freeInstance()
            except Exception:
                pass
        if failures:
            strict = bool(self.plan.get("strict"))
            _report("illegal-calls", not strict, "; ".join(failures) + ("" if strict else
                    " (the FMU does not check its calling sequence; the loop never makes these calls)"),
                    warning=not strict)
        else:
            _report("illegal-calls", True, f"{len(passed)} illegal calls answered with an error status")

    def _stepped(self, f, h: float):
        self.step(f, 0.0, h)
        return f

    def finite_outputs(self) -> None:
        """Every Real output is finite over 200 steps with default values."""
        f = self.new()
        try:
            rows = self.run(f, 200)
            f.terminate()
        except FMICallException as exc:
            _report("finite-outputs", False, f"the default run failed: {exc}{self.last_error()}")
            return
        finally:
            f.freeInstance()
        bad = [v.name for j, v in enumerate(self.reals) if not all(math.isfinite(r[j]) for r in rows)]
        if bad:
            _report("finite-outputs", False, f"non-finite values of {', '.join(bad)} in 200 steps with default values")
        else:
            _report("finite-outputs", True,
                    f"{len(self.reals)} Real outputs finite over 200 steps of {self.h:g} s with default values")


def _terminated(f):
    f.terminate()
    return f


# ------------------------------------------------------------------------------------------------
def _loop_step(md, role: str | None, step_size: float | None) -> float | None:
    """The communication step the loop would use for this FMU in ``role`` (None without a role)."""
    if step_size is not None:
        return float(step_size)
    if role == "controller":
        de = md.defaultExperiment
        return float(de.stepSize) if de is not None and de.stepSize else LOOP_STEP
    return LOOP_STEP if role is not None else None


def check_fmu(path: str | os.PathLike, role: str | None = None, *, mapping: dict | None = None,
              step_size: float | None = None, options: dict | None = None, strict: bool = False) -> list[Check]:
    """Every check of one FMU (see the module docstring). ``mapping``, ``options``: the role's map
    and host options (:func:`gacpp.cosim.binding.bind_role`); ``step_size``: the loop's
    communication step (default: see :data:`LOOP_STEP`)."""
    path = Path(path)
    if not path.is_file():
        return [Check(str(path), "model-description", False, "file not found")]
    if not zipfile.is_zipfile(path):
        return [Check(str(path), "model-description", False, "not an FMU (not a zip archive)")]
    first, md = _model_description(path, strict)
    checks = [first]
    if md is None:
        return checks
    step = _loop_step(md, role, step_size)
    binding = None
    if role is not None:
        try:
            binding = bind_role(md, role, mapping, step_size=step, options=options)
        except ValueError as exc:  # a map or option that names nothing
            return checks + [Check(str(path), "role", False, str(exc))]
    plan = {"interface": binding.interface if binding is not None else ("cs" if md.coSimulation else "me"),
            "step": step, "substeps": binding.substeps if binding is not None else 1, "strict": strict}
    if binding is not None:  # the Model Exchange host's solver, as the loop sets it
        plan.update({k: binding.options[k] for k in ("solver", "solver_step", "rtol") if k in binding.options})
    if binding is None and plan["interface"] == "me" and fmi_major(md) == 3:
        checks.append(Check(str(path), "sequence", False, "not run: FMI 3.0 Model Exchange only; the host integrates "
                            "FMI 2.0 Model Exchange FMUs only (an FMI 3.0 FMU needs a co-simulation interface)"))
    elif binding is None or not _blocks_runtime(binding):
        checks += _runtime(path, plan)
    if binding is not None:
        checks += _role(path, binding)
    checks.append(_host(path))
    return checks


def _blocks_runtime(binding) -> bool:
    """Whether the binding's problems make the runtime checks meaningless (no interface to run)."""
    return any(p.variable in ("(model)", "(step)") for p in binding.problems)


def verdict(checks: list[Check]) -> tuple[int, int, int]:
    """``(ok, warnings, failed)`` counts."""
    failed = sum(1 for c in checks if not c.ok)
    warned = sum(1 for c in checks if c.ok and c.warning)
    return len(checks) - failed - warned, warned, failed


def format_report(checks: list[Check]) -> str:
    return "\n".join(c.line() for c in checks)


def to_json(checks: list[Check]) -> str:
    return json.dumps([asdict(c) for c in checks], indent=2)


if __name__ == "__main__":  # child process of the runtime checks
    if len(sys.argv) in (3, 4) and sys.argv[1] == "--child":
        sys.exit(_child(Path(sys.argv[2]), json.loads(sys.argv[3]) if len(sys.argv) == 4 else {}))
    print("usage: python -m gacpp.cosim.check --child FMU [PLAN] (internal; use `gacpp check`)", file=sys.stderr)
    sys.exit(2)
