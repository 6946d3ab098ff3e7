"""``gacpp check``: FMU compliance checks that go past ``fmpy validate``.

``fmpy validate`` reads the XML only; it never loads the binary or calls a function, which is
where pythonfmu FMUs go wrong.  For each FMU this module checks:

1. ``model-description``: the checks of ``fmpy validate``;
2. ``binary``: a binary for this platform exists and loads;
3. ``sequence``: the FMI 2.0 co-simulation calling sequence — instantiate, setup, initialisation,
   steps of equal size (and of varying size when the FMU allows it), terminate, reset and a
   second run that repeats the first, free, and two instances at once;
4. ``illegal-calls``: each illegal call of the role contract (interface.md) is answered with an
   error status, not fmi2OK: get of an output before initialisation, a communication point that
   does not continue the last one, h <= 0, set on an output, doStep after terminate;
5. ``finite-outputs``: every output is finite over a short run with default values;
6. ``role`` (with ``--role``): the role contract (names, causality, type, unit);
7. ``host`` (a warning, never a failure): what a non-Python host needs to load the FMU.

The runtime checks (2-5) run in a child process, so an FMU that crashes its importer is reported
as a failed check instead of taking the checker down.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import zipfile
from dataclasses import asdict, dataclass
from pathlib import Path

__all__ = ["Check", "check_fmu", "format_report", "CHECKS"]

CHECKS = ("model-description", "binary", "sequence", "illegal-calls", "finite-outputs", "role", "host")
_PLATFORM = "linux64" if sys.platform.startswith("linux") else ("darwin64" if sys.platform == "darwin" else "win64")
_EXT = {"linux64": ".so", "darwin64": ".dylib", "win64": ".dll"}[_PLATFORM]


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
def _model_description(path: Path) -> tuple[Check, object]:
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    try:
        problems = validate_fmu(str(path))
    except Exception as exc:  # not a zip, no XML, ...
        return Check(str(path), "model-description", False, f"cannot be read: {exc}"), None
    if problems:
        text = "; ".join(str(p).strip().replace("\n", " ") for p in problems[:5])
        more = f" (+{len(problems) - 5} more)" if len(problems) > 5 else ""
        md = None
        try:
            md = read_model_description(str(path), validate=False)
        except Exception:
            pass
        return Check(str(path), "model-description", False, f"{len(problems)} problem(s): {text}{more}"), md
    md = read_model_description(str(path), validate=False)
    if md.coSimulation is None:
        return Check(str(path), "model-description", False, "no CoSimulation interface (FMI 2.0 co-simulation needed)"), md
    return Check(str(path), "model-description", True, f"FMI {md.fmiVersion} co-simulation, no problems found"), md


def _role(path: Path, md, role: str) -> Check:
    from .contract import check_role

    problems = check_role(md, role)
    if problems:
        return Check(str(path), "role", False, f"cannot fill the {role} role: " + "; ".join(str(p) for p in problems))
    return Check(str(path), "role", True, f"meets the {role} role contract")


def _host(path: Path, md) -> Check:
    with zipfile.ZipFile(path) as z:
        names = z.namelist()
    python_slave = any(n.startswith("resources/") and n.endswith(".py") for n in names) and any(
        "pythonfmu" in n for n in names)
    if not python_slave:
        return Check(str(path), "host", True, "no embedded Python found: any FMI 2.0 host can load it")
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
def _runtime(path: Path, md) -> list[Check]:
    env = dict(os.environ)
    cmd = [sys.executable, "-m", "gacpp.check", "--child", str(path)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    except subprocess.TimeoutExpired:
        return [Check(str(path), "sequence", False, "the FMU did not answer within 300 s")]
    results = []
    for line in proc.stdout.splitlines():
        if line.startswith("CHECK "):
            d = json.loads(line[6:])
            results.append(Check(str(path), d["name"], d["ok"], d["detail"]))
    done = {c.name for c in results}
    if proc.returncode != 0:
        how = f"signal {-proc.returncode}" if proc.returncode < 0 else f"exit code {proc.returncode}"
        tail = (proc.stderr.strip().splitlines() or [""])[-1][:300]
        name = next((n for n in ("binary", "sequence", "illegal-calls", "finite-outputs") if n not in done), "sequence")
        results.append(Check(str(path), name, False, f"the importer crashed ({how}) during this check {tail}".rstrip()))
    return results


class _Fail(Exception):
    pass


def _child(path: Path) -> int:
    """Run the runtime checks and print one ``CHECK {json}`` line per check."""
    from fmpy import extract, read_model_description
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(path), validate=False)

    def report(name, ok, detail):
        print("CHECK " + json.dumps({"name": name, "ok": bool(ok), "detail": detail}), flush=True)

    cs = md.coSimulation
    binary = f"binaries/{_PLATFORM}/{cs.modelIdentifier}{_EXT}"
    with zipfile.ZipFile(path) as z:
        if binary not in z.namelist():
            report("binary", False, f"no binary for this platform: {binary} is missing")
            return 0
    unzip = extract(str(path))
    try:
        import ctypes

        try:
            ctypes.CDLL(os.path.join(unzip, binary))
        except OSError as exc:
            report("binary", False, f"{binary} does not load: {exc}")
            return 0
        report("binary", True, f"{binary} loads")
        return _child_runtime(md, unzip, report, FMU2Slave, FMICallException)
    finally:
        shutil.rmtree(unzip, ignore_errors=True)


def _child_runtime(md, unzip, report, FMU2Slave, FMICallException) -> int:
    cs = md.coSimulation
    de = md.defaultExperiment
    h = float(de.stepSize) if de is not None and de.stepSize else 1e-3
    outputs = [v for v in md.modelVariables if v.causality == "output"]
    reals = [v for v in outputs if v.type == "Real"]
    counter = [0]

    from fmpy import calloc, free
    from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                           fmi2CallbackLoggerTYPE)

    messages = []

    def logger(_env, _name, status, _category, message):
        messages.append((status, message.decode("utf-8", "replace") if message else ""))
        del messages[:-20]

    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(logger)
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)

    def last_error():
        errs = [m for st, m in messages if st >= 2]
        return f": {errs[-1].splitlines()[0][:200]}" if errs else ""

    def new():
        counter[0] += 1
        f = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=cs.modelIdentifier,
                      instanceName=f"check{counter[0]}")
        f.instantiate(loggingOn=True, callbacks=callbacks)
        return f

    def read(f):
        return f.getReal([v.valueReference for v in reals]) if reals else []

    def run(f, n, sizes=None):
        f.setupExperiment(startTime=0.0)
        f.enterInitializationMode()
        f.exitInitializationMode()
        t, rows = 0.0, []
        for k in range(n):
            step = sizes[k] if sizes else h
            f.doStep(t, step)
            t += step
            rows.append(read(f))
        return rows

    # sequence: equal steps, terminate, reset + second run, varying steps, two instances
    n = 200
    try:
        a = new()
        first = run(a, n)
        a.terminate()
        a.reset()
        second = run(a, n)
        a.terminate()
        same = first == second
        if cs.canHandleVariableCommunicationStepSize:
            a.reset()
            run(a, 20, [h * (1 + 0.5 * (k % 3)) for k in range(20)])
            a.terminate()
        b, c = new(), new()
        ra, rb = run(b, 50), run(c, 50)
        b.terminate(), c.terminate()
        b.freeInstance(), c.freeInstance()
        a.freeInstance()
        if not same:
            report("sequence", False, "reset did not repeat the first run")
        elif ra != rb:
            report("sequence", False, "two instances at once gave different results")
        else:
            varying = "varying" if cs.canHandleVariableCommunicationStepSize else "no varying (not allowed by the FMU)"
            report("sequence", True, f"{n} equal steps, terminate, reset and a repeated run, {varying} steps, "
                   "two instances at once, free")
    except FMICallException as exc:
        label = ["OK", "Warning", "Discard", "Error", "Fatal", "Pending"][exc.status] if 0 <= exc.status < 6 else exc.status
        report("sequence", False, f"{exc.function} returned fmi2{label} in the normal calling sequence{last_error()}")
        return 0

    # illegal calls
    failures, passed = [], []

    def expect_error(what, fn):
        try:
            fn()
        except FMICallException as exc:
            if exc.status >= 2:
                passed.append(what)
                return
        failures.append(f"{what} answered fmi2OK")

    def fresh_step_mode():
        f = new()
        f.setupExperiment(startTime=0.0)
        f.enterInitializationMode()
        f.exitInitializationMode()
        return f

    insts = []
    if reals:
        f = new()
        insts.append(f)
        expect_error("get of an output before initialisation", lambda: f.getReal([reals[0].valueReference]))
    f = fresh_step_mode()
    insts.append(f)
    f.doStep(0.0, h)
    expect_error("doStep at a communication point that does not continue the last one", lambda: f.doStep(5 * h, h))
    f = fresh_step_mode()
    insts.append(f)
    expect_error("doStep with h = 0", lambda: f.doStep(0.0, 0.0))
    f = fresh_step_mode()
    insts.append(f)
    expect_error("doStep with h < 0", lambda: f.doStep(0.0, -h))
    if reals:
        f = fresh_step_mode()
        insts.append(f)
        expect_error("set on an output", lambda: f.setReal([reals[0].valueReference], [1.0]))
    f = fresh_step_mode()
    insts.append(f)
    f.doStep(0.0, h)
    f.terminate()
    expect_error("doStep after terminate", lambda: f.doStep(h, h))
    for f in insts:
        try:
            f.freeInstance()
        except Exception:
            pass
    if failures:
        report("illegal-calls", False, "; ".join(failures))
    else:
        report("illegal-calls", True, f"{len(passed)} illegal calls answered with an error status")

    # finite outputs with defaults
    f = new()
    try:
        rows = run(f, 200)
        bad = [reals[j].name for j in range(len(reals)) if not all(math.isfinite(r[j]) for r in rows)]
        f.terminate()
    except FMICallException as exc:
        report("finite-outputs", False, f"the default run failed: {exc}{last_error()}")
        return 0
    finally:
        f.freeInstance()
    if bad:
        report("finite-outputs", False, f"non-finite values of {', '.join(bad)} in 200 steps with default values")
    else:
        report("finite-outputs", True, f"{len(reals)} Real outputs finite over 200 steps of {h:g} s with default values")
    return 0


# ------------------------------------------------------------------------------------------------
def check_fmu(path: str | os.PathLike, role: str | None = None) -> list[Check]:
    """Every check of one FMU (see the module docstring)."""
    path = Path(path)
    if not path.is_file():
        return [Check(str(path), "model-description", False, "file not found")]
    if not zipfile.is_zipfile(path):
        return [Check(str(path), "model-description", False, "not an FMU (not a zip archive)")]
    first, md = _model_description(path)
    checks = [first]
    if md is None:
        return checks
    if md.coSimulation is not None:
        checks += _runtime(path, md)
    if role is not None:
        checks.append(_role(path, md, role))
    checks.append(_host(path, md))
    return checks


def format_report(checks: list[Check]) -> str:
    return "\n".join(c.line() for c in checks)


def to_json(checks: list[Check]) -> str:
    return json.dumps([asdict(c) for c in checks], indent=2)


if __name__ == "__main__":  # child process of the runtime checks
    if len(sys.argv) == 3 and sys.argv[1] == "--child":
        sys.exit(_child(Path(sys.argv[2])))
    print("usage: python -m gacpp.check --child FMU (internal; use `gacpp check`)", file=sys.stderr)
    sys.exit(2)
