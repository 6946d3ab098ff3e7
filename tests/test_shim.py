"""Tests of the FMI shim (fmu_src/shim/gacpp_fmi2_shim.c) that gacpp.fmu.builder makes the FMU's binary:
what an importer sees through fmpy.

With the shim, a call the slave base refuses (it logs the reason with status fmi2Error) returns
fmi2Error to the importer, a failed step fmi2Discard; the shim runs the common doStep itself.
The FMUs are built from tests/toy_slave/gacpp_toy_slave.py. The build, the value mirror's
layout and a C host: tests/test_shim_build.py.
"""

from __future__ import annotations

import gc
import math
import shutil
import sys
import threading
from ctypes import byref
from pathlib import Path

import pytest
from fmpy import extract, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import fmi2FMUstate, fmi2LastSuccessfulTime, fmi2Terminated
from support import FmuHost, fmi_status

from gacpp.fmu.builder import build_fmu
from gacpp.toolchain import find_c_compiler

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
    return Path(extract(str(shim_fmu), str(tmp_path_factory.mktemp("unzipped"))))


@pytest.fixture
def slave(shim_fmu, unzipped):
    """``slave(name, **kw)``: an FmuHost of the toy FMU (shared extraction), freed after the test."""
    made = []

    def factory(name="s", **kw):
        s = FmuHost(shim_fmu, name, unzipped, **kw)
        made.append(s)
        return s

    yield factory
    for s in made:
        s.close()


def run(s, n, t0=0.0, u=lambda k: (k % 7) * 0.25 - 0.5):
    """n steps of the toy from t0, fmpy raising on a status above fmi2Warning: (y, y_meas, steps) each."""
    out = []
    for k in range(n):
        s.set("u", u(k))
        s.fmu.doStep(t0 + k * H, H)
        out.append((s.get("y"), s.get("y_meas"), s.get("steps")))
    return out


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
    res = run(s, 20)
    s.set("K", 1.5)  # tunable
    res += run(s, 5, t0=20 * H)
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
    s = slave()
    s.init(fault=fault, fault_time=0.02)
    run(s, 2)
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
    s = slave()
    s.init()
    run(s, 3)
    assert fmi_status(lambda: s.fmu.doStep(1e9, H)) == 3  # not the expected communication point
    assert "1e+09" in s.messages(3)[0] or "1000000000" in s.messages(3)[0], s.logs
    assert s.fmu.getRealStatus(fmi2LastSuccessfulTime) == 3 * H
    assert not s.fmu.getBooleanStatus(fmi2Terminated)


def test_simulate_fmu_ends_early_on_a_discard(shim_fmu):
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
    run(a, 10)
    state = a.fmu.getFMUstate()
    first = run(a, 10, t0=10 * H)
    assert fmi_status(lambda: a.fmu.doStep(9.0, H)) == 3  # into the error state ...
    a.fmu.setFMUstate(state)  # ... and out again
    assert run(a, 10, t0=10 * H) == first
    blob = a.fmu.serializeFMUstate(state)
    a.fmu.freeFMUstate(state)
    assert state.value is None  # fmi2FreeFMUstate returns a null pointer
    b = slave("b")  # only instantiated
    restored = b.fmu.deSerializeFMUstate(blob)
    b.fmu.setFMUstate(restored)
    b.fmu.freeFMUstate(restored)
    assert b.get("T") == 0.07 and run(b, 10, t0=10 * H) == first
    a.fmu.reset()
    assert a.get("T") == 0.1  # __init__ ran again
    a.init(sigma=0.3, seed=5, T=0.07)
    c = slave("c")
    c.init(sigma=0.3, seed=5, T=0.07)
    assert run(a, 20) == run(c, 20)
    assert [m for st, _, m in a.logs + b.logs + c.logs if st >= 2] == ["fmi2DoStep(t=9.0, h=0.01): the "
                                                                       "communication point t = 9.0 does not "
                                                                       "continue the last one (expected t = 0.2)"]


def test_failed_get_state_keeps_the_host_pointer(slave):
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
    assert [r[1] for r in run(sa, 20, u=lambda k: math.cos(0.1 * k))] == ra
    assert [r[1] for r in run(sb, 20, u=lambda k: 3.0)] == rb


def test_one_instance_per_thread(slave):
    slaves = [slave(f"t{i}") for i in range(3)]
    for i, s in enumerate(slaves):
        s.init(sigma=0.1, seed=i)
    results: dict[int, list] = {}
    statuses: dict[int, int] = {}

    def work(i):
        s = slaves[i]
        results[i] = run(s, 100)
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
        assert run(ref, 100) == results[i]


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
    comp = s.fmu.fmi2Instantiate(b"me", 0, s.md.guid.encode(), uri, byref(s.callbacks), 0, 1)  # ModelExchange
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
    fmu = chatty_fmu(tmp_path)
    unzip = extract(str(fmu))
    s = FmuHost(fmu, "c", unzip, formatted=False)  # a plain callback: the format as the shim sends it
    off = FmuHost(fmu, "off", unzip, logging_on=False)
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
    s = FmuHost(shim_fmu, "p", unzipped)  # fmpy's proxy runs vsnprintf on the message
    try:
        s.init(fault=4)
        assert fmi_status(lambda: s.fmu.doStep(0.0, H)) == 2
        assert "RuntimeError: 100% broken: %s %d %n" in s.messages(2)[0]
        assert fmi_status(lambda: s.set("u", float("nan"))) == 3
        assert "the last step failed" in s.messages(3)[0]
    finally:
        s.close()


# --------------------------------------------------------------------------------------------
# the shim's fast doStep (fmu_src/base/mirror.py, _Mirror.arm; the shim's fast_do_step)
# --------------------------------------------------------------------------------------------

def _toy_slaves():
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
    a = run(fast, 40)
    assert len(calls) == 1  # the first step goes through Python and arms the shim's path
    obj = next(o for o in _toy_slaves() if o.instance_name == "fast")
    assert obj.step_count == 40 and obj.current_time == pytest.approx(40 * H)
    assert fast.fmu.getRealStatus(fmi2LastSuccessfulTime) == pytest.approx(40 * H)
    monkeypatch.setattr(type(obj), "shim_do_step", False)
    slow = slave("slow")
    slow.init(sigma=0.2, seed=4, T=0.05)
    calls.clear()
    b = run(slow, 40)
    assert len(calls) == 40 and a == b  # bit for bit


def test_a_state_saved_between_fast_steps_holds_their_count_and_time(slave):
    s = slave()
    s.init(sigma=0.2, seed=4)
    run(s, 12)
    state = s.fmu.getFMUstate()
    first = run(s, 10, t0=12 * H)
    s.fmu.setFMUstate(state)
    assert run(s, 10, t0=12 * H) == first  # t continues from the restored point: no refusal
    assert s.messages(3) == []
    s.fmu.freeFMUstate(state)


def test_a_message_logged_in_a_fast_step_comes_with_that_step(slave):
    s = slave()
    s.init(fault=5, fault_time=0.03)
    run(s, 3)
    assert s.messages(1) == []
    c = s.fmu.component
    assert s.fmu.fmi2DoStep(c, 3 * H, H, 1) == 1  # fmi2Warning, with its message
    assert s.messages(1) == ["toy note at t=0.03"]
    assert s.fmu.fmi2DoStep(c, 4 * H, H, 1) == 1
    assert s.messages(1)[-1] == "toy note at t=0.04" and len(s.messages(1)) == 2
