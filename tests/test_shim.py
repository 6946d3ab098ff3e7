"""Tests of the FMI shim (fmu_src/shim/gacpp_fmi2_shim.c) that gacpp.fmu.builder makes the FMU's binary.

With the shim, a call the slave base refuses (it logs the reason with status fmi2Error) returns
fmi2Error to the importer, a failed step fmi2Discard, and a non-Python importer loads the FMU
without LD_PRELOAD. The FMUs are built from tests/toy_slave/gacpp_toy_slave.py.
"""

from __future__ import annotations

import ctypes
import logging
import math
import os
import shutil
import subprocess
import sys
import threading
import zipfile
from ctypes import byref
from pathlib import Path

import pytest

from gacpp.errors import FmuBuildError
from gacpp.fmu import shim as fmushim
from gacpp.fmu.builder import build_fmu
from gacpp.toolchain import find_c_compiler

ROOT = Path(__file__).resolve().parents[1]
TOY_DIR = Path(__file__).resolve().parent / "toy_slave"
TOY_SCRIPT = TOY_DIR / "gacpp_toy_slave.py"
PROJECT = ("core", "plants")  # the gacpp subpackages the toy FMUs carry
H = 0.01

needs_cc = pytest.mark.skipif(find_c_compiler() is None, reason="no C compiler (cc/gcc) on PATH")
pytestmark = [pytest.mark.integration, needs_cc]


@pytest.fixture(autouse=True)
def _restore_sys_path():
    """Every pythonfmu instance prepends its resources/ to sys.path: undo it after each test."""
    saved = sys.path[:]
    yield
    sys.path[:] = saved


@pytest.fixture(scope="module")
def shim_fmu(tmp_path_factory) -> Path:
    return build_fmu(TOY_SCRIPT, tmp_path_factory.mktemp("shim"), packages=PROJECT, shim=True)


@pytest.fixture(scope="module")
def unzipped(shim_fmu, tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("unzipped")
    with zipfile.ZipFile(shim_fmu) as zf:
        zf.extractall(d)
    return d


class Slave:
    """One instance through fmpy's FMU2Slave, loggingOn=True, messages captured.

    The logger is a plain ctypes callback: it gets the shim's message, a printf format that
    prints the text, and renders it as printf would (the shim's only conversions are "%%").
    ``proxy=True`` puts fmpy's native formatting proxy in front instead. That proxy delivers
    every proxied callback to the one registered last, so use it with one instance at a time.
    """

    def __init__(self, fmu: Path, unzip: Path, name: str = "s", logging_on: bool = True, proxy: bool = False,
                 guid: str | None = None, instantiate: bool = True):
        from fmpy import calloc, free, read_model_description
        from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
        from fmpy.logging import addLoggerProxy

        self.md = read_model_description(str(fmu))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.types = {v.name: v.type for v in self.md.modelVariables}
        self.logs: list[tuple[int, str, str]] = []
        self.raw: list[str] = []

        def log(env, instance, status, category, message):
            text = message.decode("utf-8")
            self.raw.append(text)
            self.logs.append((status, (category or b"").decode(), text if proxy else text.replace("%%", "%")))

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(log)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        if proxy:
            addLoggerProxy(byref(cb))
        self._keep = (cb, log)
        self.fmu = FMU2Slave(guid=guid or self.md.guid, unzipDirectory=str(unzip),
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        self.logging_on = logging_on
        if instantiate:
            self.instantiate()

    def instantiate(self):
        self.fmu.instantiate(callbacks=self._keep[0], loggingOn=self.logging_on)

    def messages(self, status: int) -> list[str]:
        return [m for s, _, m in self.logs if s == status]

    def set(self, name, value):
        getattr(self.fmu, f"set{self.types[name]}")([self.vr[name]], [value])

    def get(self, name):
        return getattr(self.fmu, f"get{self.types[name]}")([self.vr[name]])[0]

    def init(self, **params):
        for k, v in params.items():
            self.set(k, v)
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def run(self, n, t0=0.0, u=lambda k: (k % 7) * 0.25 - 0.5):
        out = []
        for k in range(n):
            self.set("u", u(k))
            self.fmu.doStep(t0 + k * H, H)
            out.append((self.get("y"), self.get("y_meas"), self.get("steps")))
        return out

    def close(self):
        if self.fmu.component is not None:
            self.fmu.freeInstance()
        else:
            self.fmu.freeLibrary()


@pytest.fixture
def slave(shim_fmu, unzipped):
    made = []

    def factory(name="s", **kw):
        s = Slave(shim_fmu, unzipped, name, **kw)
        made.append(s)
        return s

    yield factory
    for s in made:
        s.close()


def fmi_status(call) -> int:
    from fmpy.fmi1 import FMICallException
    try:
        call()
    except FMICallException as exc:
        return exc.status
    return 0


# --------------------------------------------------------------------------------------------
# the built FMU
# --------------------------------------------------------------------------------------------

def test_fmu_layout_and_validation(shim_fmu, unzipped):
    from fmpy.validation import validate_fmu
    assert validate_fmu(str(shim_fmu)) == []
    binaries = unzipped / "binaries" / "linux64"
    assert {p.name for p in binaries.iterdir()} == {"GacppToy.so", fmushim.SHIM_INNER_BINARY}
    shim = (binaries / "GacppToy.so").read_bytes()
    inner = (binaries / fmushim.SHIM_INNER_BINARY).read_bytes()
    pythonfmu_binary = next((Path(__import__("pythonfmu").__file__).parent / "resources" / "binaries" /
                             "linux64").glob("*.so")).read_bytes()
    assert inner == pythonfmu_binary and shim != inner
    assert b"_Py_NoneStruct" not in shim  # the shim itself needs no Python symbols
    lines = (unzipped / "resources" / fmushim.SHIM_LIBPYTHON_RESOURCE).read_text().splitlines()
    candidates = [x for x in lines if x and not x.startswith("#")]
    assert candidates and any(Path(c).is_absolute() for c in candidates)
    assert any("libpython3" in c for c in candidates)
    lib = ctypes.CDLL(str(binaries / "GacppToy.so"))
    import inspect
    from fmpy.fmi2 import FMU2Model, FMU2Slave
    wanted = {n for cls in (FMU2Slave, FMU2Model) for n, _ in inspect.getmembers(cls) if n.startswith("fmi2")}
    assert len(wanted) >= 44
    for name in wanted:  # every co-simulation and model-exchange function fmpy looks up
        assert hasattr(lib, name), name


def test_shim_compiles_deterministically():
    toolchain = fmushim.shim_toolchain(True, TOY_SCRIPT)
    saved = dict(fmushim._SHIM_CACHE)
    try:
        fmushim._SHIM_CACHE.clear()
        one = fmushim.compile_shim(*toolchain)
        fmushim._SHIM_CACHE.clear()
        two = fmushim.compile_shim(*toolchain)
    finally:
        fmushim._SHIM_CACHE.clear()
        fmushim._SHIM_CACHE.update(saved)
    assert one == two and one[:4] == b"\x7fELF"


# --------------------------------------------------------------------------------------------
# statuses through fmpy
# --------------------------------------------------------------------------------------------

ILLEGAL = {
    # name: (legal preparation, the illegal call, text the logged fmi2Error message must contain)
    "get output before initialisation": (
        lambda s: None, lambda s: s.get("y"), "output 'y' has no value in the state instantiated"),
    "get unknown value reference": (
        lambda s: s.init(), lambda s: s.fmu.getReal([999]), "unknown value reference 999"),
    "get with the wrong type": (
        lambda s: s.init(), lambda s: s.fmu.getReal([s.vr["steps"]]), "is the Integer 'steps', not a Real"),
    "set an output": (
        lambda s: s.init(), lambda s: s.set("y", 1.5), "output 'y' cannot be set (value 1.5 refused)"),
    "set a NaN input": (
        lambda s: s.init(), lambda s: s.set("u", float("nan")), "input 'u' = nan refused: the value is not finite"),
    "set an infinite input": (
        lambda s: s.init(), lambda s: s.set("u", float("inf")), "input 'u' = inf refused: the value is not finite"),
    "set a parameter below its minimum": (
        lambda s: None, lambda s: s.set("T", -1.0), "parameter 'T' = -1.0 refused: below the minimum 0.0"),
    "set a parameter its validator refuses": (
        lambda s: None, lambda s: s.set("K", 11.0), "parameter 'K' = 11.0 refused: must be in [-10.0, 10.0]"),
    "set a fixed parameter after initialisation": (
        lambda s: s.init(), lambda s: s.set("T", 0.2),
        "fixed parameter 'T' cannot be set in the state stepComplete (value 0.2 refused"),
    "doStep before initialisation": (
        lambda s: None, lambda s: s.fmu.doStep(0.0, H), "fmi2DoStep is not allowed in the state instantiated"),
    "doStep with h = 0": (
        lambda s: s.init(), lambda s: s.fmu.doStep(0.0, 0.0), "the step size h = 0.0 must be > 0"),
    "doStep with h < 0": (
        lambda s: s.init(), lambda s: s.fmu.doStep(0.0, -H), "the step size h = -0.01 must be > 0"),
    "doStep with a gap": (
        lambda s: (s.init(), s.fmu.doStep(0.0, H)), lambda s: s.fmu.doStep(0.05, H),
        "the communication point t = 0.05 does not continue the last one (expected t = 0.01)"),
    "doStep after terminate": (
        lambda s: (s.init(), s.fmu.terminate()), lambda s: s.fmu.doStep(0.0, H),
        "fmi2DoStep is not allowed in the state terminated"),
    "exitInitializationMode out of order": (
        lambda s: None, lambda s: s.fmu.exitInitializationMode(),
        "fmi2ExitInitializationMode is not allowed in the state instantiated"),
    "setupExperiment twice": (
        lambda s: s.init(), lambda s: s.fmu.setupExperiment(startTime=0.0),
        "fmi2SetupExperiment is not allowed in the state stepComplete"),
}


@pytest.mark.parametrize("case", list(ILLEGAL))
def test_illegal_call_returns_error_with_the_reason(slave, case):
    from fmpy.fmi1 import FMICallException
    prepare, illegal, text = ILLEGAL[case]
    s = slave()
    prepare(s)  # legal calls: fmpy would have raised for any status > warning
    assert [m for st, _, m in s.logs if st >= 2] == []
    with pytest.raises(FMICallException) as info:
        illegal(s)
    assert info.value.status == 3  # fmi2Error
    errors = s.messages(3)
    assert len(errors) == 1 and text in errors[0], s.logs
    if s.fmu.component is not None:  # the instance stays in the error state: doStep fails too
        assert fmi_status(lambda: s.fmu.doStep(0.0, H)) == 3


def test_legal_calls_stay_ok(slave):
    s = slave()
    assert s.get("T") == 0.1  # a parameter start value: legal before initialisation
    s.set("K", 2.0)
    s.init(T=0.2)
    res = s.run(20)
    s.set("K", 1.5)  # tunable
    res += s.run(5, t0=20 * H)
    s.fmu.terminate()
    assert s.get("y") == res[-1][0] and res[-1][2] == 25
    assert s.logs == []  # not even a warning


def test_warning_is_reported_as_warning(slave):
    s = slave()
    assert s.fmu.fmi2EnterInitializationMode(s.fmu.component) == 1  # no setupExperiment: fmi2Warning
    assert "startTime = 0 assumed" in s.messages(1)[0]
    s.fmu.exitInitializationMode()
    s.fmu.doStep(0.0, H)


@pytest.mark.parametrize("fault, text", [(1, "RuntimeError: toy fault at t=0.02"),
                                         (2, "the step produced non-finite outputs: y=nan"),
                                         (4, "RuntimeError: 100% broken: %s %d %n")])
def test_failed_step_is_a_discard(slave, fault, text):
    from fmpy.fmi2 import fmi2LastSuccessfulTime, fmi2Terminated
    s = slave()
    s.init(fault=fault, fault_time=0.02)
    s.run(2)
    assert fmi_status(lambda: s.fmu.doStep(2 * H, H)) == 2  # fmi2Discard
    assert [st for st, _, _ in s.logs] == [2] and text in s.messages(2)[0]
    assert s.fmu.getBooleanStatus(fmi2Terminated) and s.fmu.getRealStatus(fmi2LastSuccessfulTime) == 2 * H
    assert s.get("y") == 0.0 and s.get("y_meas") == 0.0  # safe outputs
    assert fmi_status(lambda: s.fmu.doStep(3 * H, H)) == 3  # stepping on after a failed step: illegal
    assert "the last step failed" in s.messages(3)[0]
    s.fmu.terminate()  # legal after a failed step


def test_a_refused_step_changes_neither_the_last_successful_time_nor_terminated(slave):
    """The slave base refuses a doStep by returning False, which pythonfmu reports as fmi2Discard;
    the shim settles it as fmi2Error, and the time bookkeeping follows the settled status."""
    from fmpy.fmi2 import fmi2LastSuccessfulTime, fmi2Terminated
    s = slave()
    s.init()
    s.run(3)
    assert fmi_status(lambda: s.fmu.doStep(1e9, H)) == 3  # not the expected communication point
    assert "1e+09" in s.messages(3)[0] or "1000000000" in s.messages(3)[0], s.logs
    assert s.fmu.getRealStatus(fmi2LastSuccessfulTime) == 3 * H
    assert not s.fmu.getBooleanStatus(fmi2Terminated)


def test_simulate_fmu_ends_early_on_a_discard(shim_fmu):
    from fmpy import simulate_fmu
    res = simulate_fmu(str(shim_fmu), start_values={"fault": 1, "fault_time": 0.5})
    assert res["time"][-1] == pytest.approx(0.5) and len(res) < 101
    res = simulate_fmu(str(shim_fmu), start_values={"u": 2.0, "T": 0.2})
    assert res["y"][-1] == pytest.approx(2.0 * (1 - math.exp(-1.0 / 0.2)), rel=1e-12)


# --------------------------------------------------------------------------------------------
# state, reset, instances
# --------------------------------------------------------------------------------------------

def test_get_set_serialize_state_and_reset(slave):
    a = slave("a")
    a.init(sigma=0.3, seed=5, T=0.07)
    a.run(10)
    state = a.fmu.getFMUstate()
    first = a.run(10, t0=10 * H)
    assert fmi_status(lambda: a.fmu.doStep(9.0, H)) == 3  # into the error state ...
    a.fmu.setFMUstate(state)  # ... and out again
    assert a.run(10, t0=10 * H) == first
    blob = a.fmu.serializeFMUstate(state)
    a.fmu.freeFMUstate(state)
    assert state.value is None  # fmi2FreeFMUstate returns a null pointer
    b = slave("b")  # only instantiated
    restored = b.fmu.deSerializeFMUstate(blob)
    b.fmu.setFMUstate(restored)
    b.fmu.freeFMUstate(restored)
    assert b.get("T") == 0.07 and b.run(10, t0=10 * H) == first
    a.fmu.reset()
    assert a.get("T") == 0.1  # __init__ ran again
    a.init(sigma=0.3, seed=5, T=0.07)
    c = slave("c")
    c.init(sigma=0.3, seed=5, T=0.07)
    assert a.run(20) == c.run(20)
    assert [m for st, _, m in a.logs + b.logs + c.logs if st >= 2] == ["fmi2DoStep(t=9.0, h=0.01): the "
                                                                       "communication point t = 9.0 does not "
                                                                       "continue the last one (expected t = 0.2)"]


def test_failed_get_state_keeps_the_host_pointer(slave):
    from fmpy.fmi2 import fmi2FMUstate
    s = slave()
    s.init(fault=3)  # memory that is not plain data
    state = fmi2FMUstate()
    assert s.fmu._functions["fmi2GetFMUstate"](s.fmu.component, byref(state)) == 3
    assert state.value is None and "FMU memory must be plain data" in s.messages(3)[0]


def test_two_instances_in_one_process(slave):
    a, b = slave("a"), slave("b")
    a.init(sigma=0.1, seed=1)
    b.init(sigma=0.2, seed=2, T=0.3)
    ra, rb = [], []
    for k in range(20):
        a.set("u", math.cos(0.1 * k))
        b.set("u", 3.0)
        a.fmu.doStep(k * H, H)
        b.fmu.doStep(k * H, H)
        ra.append(a.get("y_meas"))
        rb.append(b.get("y_meas"))
    assert fmi_status(lambda: a.set("y", 1.0)) == 3  # an error in one instance ...
    b.fmu.doStep(20 * H, H)  # ... leaves the other one alone
    assert b.logs == [] and len(a.messages(3)) == 1
    sa, sb = slave("sa"), slave("sb")
    sa.init(sigma=0.1, seed=1)
    sb.init(sigma=0.2, seed=2, T=0.3)
    assert [r[1] for r in sa.run(20, u=lambda k: math.cos(0.1 * k))] == ra
    assert [r[1] for r in sb.run(20, u=lambda k: 3.0)] == rb


def test_one_instance_per_thread(slave):
    slaves = [slave(f"t{i}") for i in range(3)]
    for i, s in enumerate(slaves):
        s.init(sigma=0.1, seed=i)
    results: dict[int, list] = {}
    statuses: dict[int, int] = {}

    def work(i):
        s = slaves[i]
        results[i] = s.run(100)
        statuses[i] = fmi_status(lambda: s.set("u", float("nan")))  # each thread's own error

    threads = [threading.Thread(target=work, args=(i,)) for i in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert statuses == {0: 3, 1: 3, 2: 3}
    for i, s in enumerate(slaves):
        assert len(s.messages(3)) == 1 and "input 'u' = nan refused" in s.messages(3)[0]
        ref = slave(f"r{i}")
        ref.init(sigma=0.1, seed=i)
        assert ref.run(100) == results[i]


# --------------------------------------------------------------------------------------------
# instantiation and logging
# --------------------------------------------------------------------------------------------

def test_wrong_guid_and_model_exchange_are_refused(slave, shim_fmu, unzipped):
    s = slave("g", guid="{00000000-0000-0000-0000-000000000001}", instantiate=False)
    with pytest.raises(Exception, match="Failed to instantiate model"):
        s.instantiate()
    assert "does not match this FMU's" in s.messages(3)[0]
    s = slave("me", instantiate=False)
    uri = unzipped.joinpath("resources").as_uri().encode()
    comp = s.fmu.fmi2Instantiate(b"me", 0, s.md.guid.encode(), uri, byref(s._keep[0]), 0, 1)  # ModelExchange
    assert comp is None and "co-simulation only" in s.messages(3)[0]


def test_null_arrays_are_refused_not_dereferenced(slave):
    s = slave()
    s.init()
    get_real = s.fmu._functions["fmi2GetReal"]
    assert get_real(s.fmu.component, None, 1, None) == 3
    assert "nvr = 1 but a NULL array was passed" in s.messages(3)[0]
    assert s.fmu._functions["fmi2SetFMUstate"](s.fmu.component, None) == 3
    # a refused call starts the error state, like every refusal of the slave; reset ends it
    assert s.fmu._functions["fmi2DoStep"](s.fmu.component, 0.0, H, 1) == 3
    assert "NULL array" in s.messages(3)[-1]
    s.fmu.reset()
    s.init()
    s.fmu.doStep(0.0, H)


def chatty_fmu(tmp_path) -> Path:
    script = tmp_path / "gacpp_chatty_slave.py"
    script.write_text(TOY_SCRIPT.read_text()
                      .replace('model_name = "GacppToy"', 'model_name = "GacppChatty"')
                      .replace("        self.steps += 1\n",
                               "        self.steps += 1\n        self.log(f'step {self.steps} done (100%)')\n"))
    return build_fmu(script, tmp_path / "out", packages=PROJECT, shim=True)


def test_logging_on_off_and_categories(tmp_path):
    from fmpy import extract
    fmu = chatty_fmu(tmp_path)
    unzip = extract(str(fmu))
    s = Slave(fmu, unzip, "c", logging_on=True)
    off = Slave(fmu, unzip, "off", logging_on=False)
    try:
        s.init()
        s.fmu.doStep(0.0, H)
        assert s.logs == [(0, "logAll", "step 1 done (100%)")]  # OK messages with logging on
        assert s.raw == ["step 1 done (100%%)"]
        s.fmu.setDebugLogging(False, [])
        s.fmu.doStep(H, H)
        assert fmi_status(lambda: s.fmu.doStep(0.5, H)) == 3  # fmi2Error although nothing was logged
        assert len(s.logs) == 1
        s.fmu.reset()
        s.fmu.setDebugLogging(True, ["logStatusError"])
        s.init()
        s.fmu.doStep(0.0, H)
        assert len(s.logs) == 1  # logAll is not selected
        assert fmi_status(lambda: s.set("y", 2.0)) == 3
        assert s.logs[-1][:2] == (3, "logStatusError") and "output 'y' cannot be set" in s.logs[-1][2]
        off.init()
        off.fmu.doStep(0.0, H)
        assert fmi_status(lambda: off.set("u", float("nan"))) == 3 and off.logs == []  # loggingOn = false
    finally:
        s.close()
        off.close()
        shutil.rmtree(unzip, ignore_errors=True)


def test_percent_through_fmpys_formatting_proxy(shim_fmu, unzipped):
    s = Slave(shim_fmu, unzipped, "p", proxy=True)  # fmpy's proxy runs vsnprintf on the message
    try:
        s.init(fault=4)
        assert fmi_status(lambda: s.fmu.doStep(0.0, H)) == 2
        assert "RuntimeError: 100% broken: %s %d %n" in s.messages(2)[0]
        assert fmi_status(lambda: s.set("u", float("nan"))) == 3
        assert "the last step failed" in s.messages(3)[0]
    finally:
        s.close()


# --------------------------------------------------------------------------------------------
# a C host, no LD_PRELOAD
# --------------------------------------------------------------------------------------------

C_HOST = r"""
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    char text[8192];
    char *p;
    va_list ap;
    (void)env; (void)category;
    va_start(ap, message);
    vsnprintf(text, sizeof text, message, ap);   /* a printf-style host, as FMI 2.0 says */
    va_end(ap);
    for (p = text; *p; p++) if (*p == '\n') *p = ' ';
    printf("LOG %d %s %s\n", (int)status, name, text);
}

#define LOAD(f) fmi2##f##TYPE *f = (fmi2##f##TYPE *)dlsym(lib, "fmi2" #f); \
    if (f == NULL) { fprintf(stderr, "missing fmi2" #f "\n"); return 3; }

int main(int argc, char **argv)
{
    if (argc != 9) { fprintf(stderr, "usage\n"); return 1; }
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (lib == NULL) { fprintf(stderr, "dlopen: %s\n", dlerror()); return 2; }
    LOAD(Instantiate) LOAD(SetupExperiment) LOAD(EnterInitializationMode) LOAD(ExitInitializationMode)
    LOAD(SetReal) LOAD(SetInteger) LOAD(GetReal) LOAD(GetInteger) LOAD(DoStep) LOAD(Terminate)
    LOAD(FreeInstance)
    const char *uri = argv[2], *guid = argv[3];
    fmi2ValueReference vr_u = (unsigned)atoi(argv[4]), vr_y = (unsigned)atoi(argv[5]);
    fmi2ValueReference vr_steps = (unsigned)atoi(argv[6]), vr_fault = (unsigned)atoi(argv[7]);
    int n = atoi(argv[8]), k, steps = 0;
    double h = 0.01, y = 0.0, u, bad = 1.0;
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};

    fmi2Component c = Instantiate("chost", fmi2CoSimulation, guid, uri, &cb, fmi2False, fmi2True);
    if (c == NULL) { fprintf(stderr, "fmi2Instantiate failed\n"); return 4; }
    int i1 = SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0);
    int i2 = EnterInitializationMode(c);
    int i3 = ExitInitializationMode(c);
    printf("STATUS init %d %d %d\n", i1, i2, i3);
    for (k = 0; k < n; k++) {
        int s1, s2, s3, s4;
        u = (k % 7) * 0.25 - 0.5;
        s1 = SetReal(c, &vr_u, 1, &u);
        s2 = DoStep(c, k * h, h, fmi2True);
        s3 = GetReal(c, &vr_y, 1, &y);
        s4 = GetInteger(c, &vr_steps, 1, &steps);
        printf("STEP %d %d %d %d %d %.17g %d\n", k, s1, s2, s3, s4, y, steps);
    }
    printf("STATUS set_output %d\n", SetReal(c, &vr_y, 1, &bad));
    printf("STATUS terminate %d\n", Terminate(c));
    FreeInstance(c);

    /* a second instance whose step fails with '%' conversions in the message */
    fmi2Integer four = 4;
    c = Instantiate("chost2", fmi2CoSimulation, guid, uri, &cb, fmi2False, fmi2True);
    if (c == NULL) { fprintf(stderr, "second fmi2Instantiate failed\n"); return 4; }
    printf("STATUS fault %d\n", SetInteger(c, &vr_fault, 1, &four));
    SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0);
    EnterInitializationMode(c);
    ExitInitializationMode(c);
    printf("STATUS faulty_step %d\n", DoStep(c, 0.0, h, fmi2True));
    printf("STATUS terminate2 %d\n", Terminate(c));
    FreeInstance(c);
    printf("DONE\n");
    return 0;
}
"""


def test_c_host_without_ld_preload(shim_fmu, unzipped, slave, tmp_path):
    """A C program dlopens the FMU's binary: the shim loads libpython itself (no LD_PRELOAD).

    What a non-Python host needs: the embedded interpreter must find the packages the slave imports
    (numpy for gacpp), here by the venv's ``python3`` first on PATH (PYTHONHOME/PYTHONPATH also work).
    """
    import fmpy
    source = tmp_path / "host.c"
    source.write_text(C_HOST)
    exe = tmp_path / "host"
    headers = Path(fmpy.__file__).parent / "c-code"
    subprocess.run([find_c_compiler(), "-O1", "-I", str(headers), str(source), "-o", str(exe), "-ldl"],
                   check=True, capture_output=True, text=True, timeout=60)
    s = slave("ref")
    n = 12
    env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "PYTHONHOME", "PYTHONPATH")}
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    out = subprocess.run([str(exe), str(unzipped / "binaries" / "linux64" / "GacppToy.so"),
                          (unzipped / "resources").as_uri(), s.md.guid, str(s.vr["u"]), str(s.vr["y"]),
                          str(s.vr["steps"]), str(s.vr["fault"]), str(n)],
                         capture_output=True, text=True, timeout=60, env=env, cwd=tmp_path)
    assert out.returncode == 0, out.stderr + out.stdout
    lines = out.stdout.splitlines()
    assert lines[-1] == "DONE"
    status = {ln.split()[1]: [int(x) for x in ln.split()[2:]] for ln in lines if ln.startswith("STATUS ")}
    steps = [ln.split()[1:] for ln in lines if ln.startswith("STEP ")]
    assert status == {"init": [0, 0, 0], "set_output": [3], "terminate": [3], "fault": [0], "faulty_step": [2],
                      "terminate2": [0]}
    assert all(row[1:5] == ["0", "0", "0", "0"] for row in steps)
    s.init()
    ref = s.run(n)
    assert [float(row[5]) for row in steps] == [r[0] for r in ref]  # bit for bit (%.17g)
    assert [int(row[6]) for row in steps] == [r[2] for r in ref]
    logs = [ln for ln in lines if ln.startswith("LOG ")]
    assert any(ln.startswith("LOG 3 chost ") and "output 'y' cannot be set (value 1.0 refused)" in ln
               for ln in logs)
    assert any(ln.startswith("LOG 2 chost2 ") and "RuntimeError: 100% broken: %s %d %n" in ln for ln in logs)


# --------------------------------------------------------------------------------------------
# build options
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("shim", [None, True, False])
def test_build_without_a_compiler(tmp_path, monkeypatch, caplog, shim):
    monkeypatch.setattr(fmushim, "find_c_compiler", lambda: None)
    if shim:
        with pytest.raises(FmuBuildError, match=r"shim=True: no C compiler: neither `cc` nor `gcc` is on PATH"):
            build_fmu(TOY_SCRIPT, tmp_path, packages=PROJECT, shim=True)
        assert list(tmp_path.iterdir()) == []
        return
    with caplog.at_level(logging.WARNING, logger="gacpp.fmu.shim"):
        fmu = build_fmu(TOY_SCRIPT, tmp_path, packages=PROJECT, shim=shim)
    names = zipfile.ZipFile(fmu).namelist()
    assert "binaries/linux64/GacppToy.so" in names and "binaries/linux64/pythonfmu-export.so" not in names
    assert "resources/gacpp_libpython.txt" not in names
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    if shim is None:
        assert len(warnings) == 1 and "without the FMI shim" in warnings[0] and "fmi2OK" in warnings[0]
    else:
        assert warnings == []


def test_broken_shim_source_is_a_build_error(tmp_path, monkeypatch):
    bad = tmp_path / "gacpp_fmi2_shim.c"
    bad.write_text("#include \"fmi2Functions.h\"\nthis is not C;\n")
    monkeypatch.setattr(fmushim, "_locate_shim_source", lambda: bad)
    with pytest.raises(FmuBuildError, match="the FMI shim could not be compiled"):
        build_fmu(TOY_SCRIPT, tmp_path / "out", packages=PROJECT, shim=None)
    assert not (tmp_path / "out").exists() or list((tmp_path / "out").iterdir()) == []


def test_model_name_override_renames_the_shim(tmp_path):
    fmu = build_fmu(TOY_SCRIPT, tmp_path, packages=PROJECT, model_name="OtherToy", shim=True)
    from fmpy import extract
    unzip = Path(extract(str(fmu)))
    try:
        assert {p.name for p in (unzip / "binaries" / "linux64").iterdir()} == {"OtherToy.so", "pythonfmu-export.so"}
        s = Slave(fmu, unzip, "o")
        try:
            s.init()
            assert fmi_status(lambda: s.fmu.doStep(0.0, 0.0)) == 3
        finally:
            s.close()
    finally:
        shutil.rmtree(unzip, ignore_errors=True)


# --------------------------------------------------------------------------------------------
# the shim's fast doStep (fmu_src/base/mirror.py, _Mirror.arm; the shim's fast_do_step)
# --------------------------------------------------------------------------------------------

def _toy_slaves():
    import gc
    return [o for o in gc.get_objects() if type(o).__name__ == "GacppToySlave"]


def _python_do_steps(monkeypatch):
    """Count the doSteps that reach the slave base's do_step (the others the shim ran itself)."""
    calls = []
    for cls in {type(o) for o in _toy_slaves()}:
        plain = cls.do_step

        def counted(self, t, h, _plain=plain):
            calls.append(t)
            return _plain(self, t, h)

        monkeypatch.setattr(cls, "do_step", counted)
    return calls


def test_the_shim_runs_the_common_step_and_the_results_are_the_python_paths(slave, monkeypatch):
    fast = slave("fast")
    fast.init(sigma=0.2, seed=4, T=0.05)
    calls = _python_do_steps(monkeypatch)
    a = fast.run(40)
    assert len(calls) == 1  # the first step goes through Python and arms the shim's path
    obj = next(o for o in _toy_slaves() if o.instance_name == "fast")
    assert obj.step_count == 40 and obj.current_time == pytest.approx(40 * H)
    from fmpy.fmi2 import fmi2LastSuccessfulTime
    assert fast.fmu.getRealStatus(fmi2LastSuccessfulTime) == pytest.approx(40 * H)
    monkeypatch.setattr(type(obj), "shim_do_step", False)
    slow = slave("slow")
    slow.init(sigma=0.2, seed=4, T=0.05)
    calls.clear()
    b = slow.run(40)
    assert len(calls) == 40 and a == b  # bit for bit


def test_a_state_saved_between_fast_steps_holds_their_count_and_time(slave):
    s = slave()
    s.init(sigma=0.2, seed=4)
    s.run(12)
    state = s.fmu.getFMUstate()
    first = s.run(10, t0=12 * H)
    s.fmu.setFMUstate(state)
    assert s.run(10, t0=12 * H) == first  # t continues from the restored point: no refusal
    assert s.messages(3) == []
    s.fmu.freeFMUstate(state)


def test_a_message_logged_in_a_fast_step_comes_with_that_step(slave):
    s = slave()
    s.init(fault=5, fault_time=0.03)
    s.run(3)
    assert s.messages(1) == []
    c = s.fmu.component
    assert s.fmu.fmi2DoStep(c, 3 * H, H, 1) == 1  # fmi2Warning, with its message
    assert s.messages(1) == ["toy note at t=0.03"]
    assert s.fmu.fmi2DoStep(c, 4 * H, H, 1) == 1
    assert s.messages(1)[-1] == "toy note at t=0.04" and len(s.messages(1)) == 2
