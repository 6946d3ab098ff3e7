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

from gacpp.cosim.hosting import HostedFmu, binary_path, extract_fmu, load_model_description, status_name
from gacpp.cosim.roles import check_role
from gacpp.errors import FmuError, UnsafeFmuError

__all__ = ["Check", "check_fmu", "format_report", "CHECKS"]

CHECKS = ("model-description", "binary", "sequence", "illegal-calls", "finite-outputs", "role", "host")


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
    problems = check_role(md, role)
    if problems:
        return Check(str(path), "role", False, f"cannot fill the {role} role: " + "; ".join(str(p) for p in problems))
    return Check(str(path), "role", True, f"meets the {role} role contract")


def _host(path: Path) -> Check:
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
def _runtime(path: Path) -> list[Check]:
    env = dict(os.environ)
    cmd = [sys.executable, "-m", "gacpp.cosim.check", "--child", str(path)]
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


def _report(name: str, ok: bool, detail: str) -> None:
    print("CHECK " + json.dumps({"name": name, "ok": bool(ok), "detail": detail}), flush=True)


def _child(path: Path) -> int:
    """Run the runtime checks in this (child) process; one ``CHECK {json}`` line per check."""
    try:
        md = load_model_description(path)
        unzip = extract_fmu(path, prefix="gacpp-check-")
    except FmuError as exc:  # UnsafeFmuError too (a modelIdentifier with a path in it, an unsafe entry)
        _report("binary", False, str(exc))
        return 0
    try:
        try:
            binary = binary_path(md, unzip, path.name)
            ctypes.CDLL(str(binary))
        except FmuError as exc:  # UnsafeFmuError too: refused before loading anything
            _report("binary", False, str(exc))
            return 0
        except OSError as exc:
            _report("binary", False, f"{binary.relative_to(unzip)} does not load: {exc}")
            return 0
        _report("binary", True, f"{binary.relative_to(unzip)} loads")
        runtime = _RuntimeChecks(md, unzip)
        if runtime.sequence():
            runtime.illegal_calls()
            runtime.finite_outputs()
        return 0
    finally:
        shutil.rmtree(unzip, ignore_errors=True)


class _RuntimeChecks:
    """The checks that call the FMU, one method each, on instances made by :meth:`new`."""

    def __init__(self, md, unzip: Path):
        self.md, self.unzip = md, unzip
        de = md.defaultExperiment
        self.h = float(de.stepSize) if de is not None and de.stepSize else 1e-3
        self.reals = [v for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
        self.count = 0
        self.last: HostedFmu | None = None

    def new(self):
        self.count += 1
        self.last = HostedFmu(self.md, self.unzip, f"check{self.count}", what="the FMU")
        return self.last.fmu

    def last_error(self) -> str:
        message = self.last.last_message() if self.last is not None else ""
        return f": {message.splitlines()[0][:200]}" if message else ""

    def read(self, f) -> list:
        return f.getReal([v.valueReference for v in self.reals]) if self.reals else []

    def initialised(self):
        f = self.new()
        f.setupExperiment(startTime=0.0)
        f.enterInitializationMode()
        f.exitInitializationMode()
        return f

    def run(self, f, n: int, sizes=None) -> list:
        f.setupExperiment(startTime=0.0)
        f.enterInitializationMode()
        f.exitInitializationMode()
        t, rows = 0.0, []
        for k in range(n):
            step = sizes[k] if sizes else self.h
            f.doStep(t, step)
            t += step
            rows.append(self.read(f))
        return rows

    def sequence(self) -> bool:
        """Equal steps, terminate, reset and a repeated run, varying steps (when allowed), two
        instances at once, free. False when the normal sequence fails (nothing more is checked)."""
        cs, n, h = self.md.coSimulation, 200, self.h
        try:
            a = self.new()
            first = self.run(a, n)
            a.terminate()
            a.reset()
            second = self.run(a, n)
            a.terminate()
            if cs.canHandleVariableCommunicationStepSize:
                a.reset()
                self.run(a, 20, [h * (1 + 0.5 * (k % 3)) for k in range(20)])
                a.terminate()
            b, c = self.new(), self.new()
            rb, rc = self.run(b, 50), self.run(c, 50)
            for f in (b, c):
                f.terminate()
                f.freeInstance()
            a.freeInstance()
        except FMICallException as exc:
            _report("sequence", False, f"{exc.function} returned fmi2{status_name(exc.status)} in the normal calling "
                    f"sequence{self.last_error()}")
            return False
        if first != second:
            _report("sequence", False, "reset did not repeat the first run")
        elif rb != rc:
            _report("sequence", False, "two instances at once gave different results")
        else:
            varying = "varying" if cs.canHandleVariableCommunicationStepSize else "no varying (not allowed by the FMU)"
            _report("sequence", True, f"{n} equal steps, terminate, reset and a repeated run, {varying} steps, "
                    "two instances at once, free")
        return True

    def illegal_calls(self) -> None:
        """Each illegal call of the role contract is answered with an error status."""
        h = self.h
        cases = []  # (what, prepare() -> instance, the illegal call on it)
        if self.reals:
            vr = self.reals[0].valueReference
            cases.append(("get of an output before initialisation", self.new, lambda f: f.getReal([vr])))
        cases += [
            ("doStep at a communication point that does not continue the last one",
             lambda: _stepped(self.initialised(), h), lambda f: f.doStep(5 * h, h)),
            ("doStep with h = 0", self.initialised, lambda f: f.doStep(0.0, 0.0)),
            ("doStep with h < 0", self.initialised, lambda f: f.doStep(0.0, -h)),
        ]
        if self.reals:
            cases.append(("set on an output", self.initialised, lambda f: f.setReal([vr], [1.0])))
        cases.append(("doStep after terminate", lambda: _terminated(_stepped(self.initialised(), h)),
                      lambda f: f.doStep(h, h)))
        failures, passed, made = [], [], []
        for what, prepare, call in cases:
            f = prepare()
            made.append(f)
            try:
                call(f)
                failures.append(f"{what} answered fmi2OK")
            except FMICallException as exc:
                (passed if exc.status >= 2 else failures).append(what)
        for f in made:
            try:
                f.freeInstance()
            except Exception:
                pass
        if failures:
            _report("illegal-calls", False, "; ".join(failures))
        else:
            _report("illegal-calls", True, f"{len(passed)} illegal calls answered with an error status")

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


def _stepped(f, h: float):
    f.doStep(0.0, h)
    return f


def _terminated(f):
    f.terminate()
    return f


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
        checks += _runtime(path)
    if role is not None:
        checks.append(_role(path, md, role))
    checks.append(_host(path))
    return checks


def format_report(checks: list[Check]) -> str:
    return "\n".join(c.line() for c in checks)


def to_json(checks: list[Check]) -> str:
    return json.dumps([asdict(c) for c in checks], indent=2)


if __name__ == "__main__":  # child process of the runtime checks
    if len(sys.argv) == 3 and sys.argv[1] == "--child":
        sys.exit(_child(Path(sys.argv[2])))
    print("usage: python -m gacpp.cosim.check --child FMU (internal; use `gacpp check`)", file=sys.stderr)
    sys.exit(2)
