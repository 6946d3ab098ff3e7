"""Tests of the shared slave base (fmu_src/base/) on the slave object in-process: the FMI 2.0
state machine, the value mirror it shares with the FMI shim, and the FMU state.

The slave is tests/toy_slave/gacpp_toy_slave.py. Its declarations, the model description and the
build's errors: tests/test_fmu_description.py; FMUs built from it and driven through fmpy:
tests/test_fmu_hosted.py.
"""

from __future__ import annotations

import ctypes
import math
import pickle
import sys
from pathlib import Path

import numpy as np
import pytest

from gacpp.fmu_src.base import FmuSlaveBase, Mode, Var, positive
from gacpp.fmu_src.base import state as fmustate
from gacpp.fmu_src.base.mirror import _Mirror, _MirrorHeader
from gacpp.fmu_src.base.state import plain

ROOT = Path(__file__).resolve().parents[1]
TOY_DIR = Path(__file__).resolve().parent / "toy_slave"
TOY_SCRIPT = TOY_DIR / "gacpp_toy_slave.py"
PROJECT = ("core", "plants")  # the gacpp subpackages the toy FMUs carry

if str(TOY_DIR) not in sys.path:
    sys.path.insert(0, str(TOY_DIR))
from gacpp_toy_slave import GacppToySlave  # noqa: E402


@pytest.fixture(autouse=True)
def _restore_sys_path():
    """Every pythonfmu instance prepends its resources/ to sys.path: undo it after each test."""
    saved = sys.path[:]
    yield
    sys.path[:] = saved


# ============================================================================================
# in-process: the slave object
# ============================================================================================

def make(**params) -> GacppToySlave:
    s = GacppToySlave(instance_name="toy", resources=None)
    s.mirror_to_python_logging = False
    for name, value in params.items():
        setv(s, name, value)
    return s


def vr(s, name):
    return s.value_reference(name)


def setv(s, name, value):
    t = s._slot_by_name[name].type
    getattr(s, f"set_{t.lower()}")([vr(s, name)], [value])


def getv(s, name):
    t = s._slot_by_name[name].type
    return getattr(s, f"get_{t.lower()}")([vr(s, name)])[0]


def errors(s):
    """Messages of status fmi2Discard or worse (a failed step logs Discard, a refused call Error)."""
    return [m.msg for m in s.log_queue if m.status >= 2]


def start(s, t0=0.0, stop=None):
    s.setup_experiment(t0, stop, None)
    s.enter_initialization_mode()
    s.exit_initialization_mode()
    assert s.fmi_mode is Mode.STEP, errors(s)


def run(s, t0, n, h=0.01, u=lambda k: 1.0 + 0.5 * math.sin(0.3 * k)):
    out = []
    for k in range(n):
        setv(s, "u", u(k))
        ok = s.do_step(t0 + k * h, h)
        out.append((ok, getv(s, "y"), getv(s, "y_meas"), getv(s, "steps")))
    return out


class TestInProcessStateMachine:
    def test_legal_sequence(self):
        s = make()
        start(s)
        res = run(s, 0.0, 5)
        assert all(ok for ok, *_ in res)
        assert s.step_count == 5 and s.current_time == pytest.approx(0.05)
        assert errors(s) == []

    def test_parameters_readable_after_instantiation_outputs_not(self):
        s = make()
        assert getv(s, "T") == 0.1  # parameter start value: served
        assert s.fmi_mode is Mode.INSTANTIATED and errors(s) == []
        assert getv(s, "y") == 0.0  # output (even one with a start value): refused, safe value returned
        assert s.fmi_mode is Mode.ERROR
        assert "output 'y'" in errors(s)[0] and "instantiated" in errors(s)[0]

    def test_error_state_is_sticky_until_restore(self):
        s = make()
        getv(s, "y")
        s.setup_experiment(0.0, None, None)
        s.enter_initialization_mode()
        s.exit_initialization_mode()
        assert s.do_step(0.0, 0.01) is False
        assert "error state" in errors(s)[-1] and "output 'y'" in errors(s)[-1]

    @pytest.mark.parametrize("when", ["instantiated", "terminated"])
    def test_do_step_outside_step_mode(self, when):
        s = make()
        if when == "terminated":
            start(s)
            s.terminate()
        assert s.do_step(0.0, 0.01) is False
        assert "fmi2DoStep is not allowed" in errors(s)[0] and when in errors(s)[0]

    @pytest.mark.parametrize("h", [0.0, -0.01, float("nan")])
    def test_bad_step_size(self, h):
        s = make()
        start(s)
        assert s.do_step(0.0, h) is False
        assert "h" in errors(s)[0]

    def test_communication_point_gap_and_overlap(self):
        for t in (0.03, 0.0):
            s = make()
            start(s)
            assert s.do_step(0.0, 0.01)
            assert s.do_step(t, 0.01) is False
            assert f"t = {t!r} does not continue" in errors(s)[0] and "expected t = 0.01" in errors(s)[0]

    def test_times_t0_plus_k_h_and_accumulated_both_pass(self):
        s1, s2 = make(), make()
        start(s1, t0=0.3)
        start(s2, t0=0.3)
        t = 0.3
        for k in range(1000):
            assert s1.do_step(0.3 + k * 1e-3, 1e-3)
            assert s2.do_step(t, 1e-3)
            t += 1e-3

    def test_start_time_honoured(self):
        s = make()
        start(s, t0=2.0)
        assert s.do_step(0.0, 0.01) is False
        assert "expected t = 2.0" in errors(s)[0]

    def test_beyond_stop_time(self):
        s = make()
        start(s, stop=0.02)
        assert s.do_step(0.0, 0.01) and s.do_step(0.01, 0.01)
        assert s.do_step(0.02, 0.01) is False
        assert "beyond stopTime" in errors(s)[0]

    def test_mode_calls_out_of_order(self):
        s = make()
        s.exit_initialization_mode()
        assert "fmi2ExitInitializationMode is not allowed in the state instantiated" in errors(s)[0]
        s = make()
        start(s)
        s.setup_experiment(0.0, None, None)
        assert "fmi2SetupExperiment is not allowed" in errors(s)[0]

    def test_enter_without_setup_experiment_warns(self):
        s = make()
        s.enter_initialization_mode()
        s.exit_initialization_mode()
        assert s.fmi_mode is Mode.STEP
        assert any(m.status == 1 and "startTime = 0" in m.msg for m in s.log_queue)

    def test_set_output_refused(self):
        s = make()
        start(s)
        setv(s, "y", 3.0)
        assert getv(s, "y") == 0.0
        assert "output 'y' cannot be set" in errors(s)[0] and "3.0" in errors(s)[0]

    def test_fixed_parameter_only_before_exit_initialization(self):
        s = make()
        s.setup_experiment(0.0, None, None)
        s.enter_initialization_mode()
        setv(s, "T", 0.2)  # initialization mode: legal
        s.exit_initialization_mode()
        assert errors(s) == [] and s.lag.T == 0.2
        setv(s, "K", 2.0)  # tunable: legal in step mode
        assert errors(s) == [] and getv(s, "K") == 2.0
        setv(s, "T", 0.5)
        assert getv(s, "T") == 0.2
        assert "fixed parameter 'T' cannot be set in the state stepComplete" in errors(s)[0]
        assert "0.5" in errors(s)[0]

    @pytest.mark.parametrize("value", [float("nan"), float("inf"), -float("inf")])
    def test_non_finite_input_refused(self, value):
        s = make()
        start(s)
        setv(s, "u", 1.0)
        setv(s, "u", value)
        assert getv(s, "u") == 1.0
        assert f"input 'u' = {value!r} refused" in errors(s)[0]
        assert s.do_step(0.0, 0.01) is False

    @pytest.mark.parametrize("name, value, reason", [
        ("T", -1.0, "below the minimum 0.0"),
        ("T", 0.0, "must be > 0"),
        ("K", 11.0, "must be in [-10.0, 10.0]"),
        ("sigma", -0.1, "must be >= 0"),
        ("fault", 9, "above the maximum 5"),
        ("T", float("nan"), "not finite"),
    ])
    def test_parameter_out_of_range_refused(self, name, value, reason):
        s = make()
        setv(s, name, value)
        msg = errors(s)[0]
        assert f"parameter '{name}' = {value!r} refused" in msg and reason in msg
        assert s.fmi_mode is Mode.ERROR

    def test_wrong_type_and_unknown_value_reference(self):
        s = make()
        start(s)
        assert s.get_real([vr(s, "steps")]) == [0.0]
        assert "is the Integer 'steps', not a Real" in errors(s)[0]
        s = make()
        start(s)
        assert s.get_real([999, vr(s, "T")]) == [0.0, 0.1]
        assert "unknown value reference 999" in errors(s)[0]

    def test_step_exception_becomes_error_with_safe_outputs(self):
        s = make(fault=1, fault_time=0.02)
        start(s)
        res = run(s, 0.0, 4)
        assert [ok for ok, *_ in res] == [True, True, False, False]
        assert res[1][1] != 0.0 and res[2][1] == 0.0 and res[2][2] == 0.0
        assert "RuntimeError: toy fault at t=0.02" in errors(s)[0]
        assert "Traceback" in errors(s)[0]
        assert [m.status for m in s.log_queue][:2] == [2, 3]  # the step: Discard; the next set: Error
        assert "the last step failed" in errors(s)[1]

    def test_terminate_is_legal_after_a_failed_step_only(self):
        s = make(fault=1)
        start(s)
        assert s.do_step(0.0, 0.01) is False
        s.terminate()
        assert s.fmi_mode is Mode.TERMINATED and [m.status for m in s.log_queue] == [2]
        s = make()
        start(s)
        setv(s, "y", 1.0)  # an illegal call: the error state proper
        s.terminate()
        assert s.fmi_mode is Mode.ERROR
        assert "fmi2Terminate refused: the instance is in the error state" in errors(s)[-1]

    def test_non_finite_output_refused(self):
        s = make(fault=2, fault_time=0.01)
        start(s)
        res = run(s, 0.0, 2)
        assert res[1][0] is False and res[1][1] == 0.0
        assert "non-finite outputs: y=nan" in errors(s)[0]

    def test_percent_is_escaped_for_the_importer(self):
        s = make(fault=4)
        start(s)
        assert s.do_step(0.0, 0.01) is False
        assert "100%% broken: %%s %%d %%n" in errors(s)[0]

    def test_messages_before_the_first_call_are_held_back(self):
        class Chatty(GacppToySlave):
            def __init__(self, **kwargs):
                super().__init__(**kwargs)
                self.log("hello from __init__ (100%)")

        s = Chatty(instance_name="c")
        assert s.log_queue == []  # pythonfmu would crash freeing an instance with queued messages
        assert getv(s, "T") == 0.1
        assert [m.msg for m in s.log_queue] == ["hello from __init__ (100%%)"]

    def test_setup_value_error_refuses_initialization(self):
        class Checked(GacppToySlave):
            def setup(self):
                if self.T > 1.0:
                    raise ValueError(f"T = {self.T!r} s is above 1 s")
                super().setup()

        s = Checked(instance_name="c")
        s.mirror_to_python_logging = False
        setv(s, "T", 2.0)
        s.setup_experiment(0.0, None, None)
        s.enter_initialization_mode()
        s.exit_initialization_mode()
        assert s.fmi_mode is Mode.ERROR
        assert "ValueError: T = 2.0 s is above 1 s" in errors(s)[0]

    def test_initial_outputs_in_initialization_mode(self):
        s = make()
        s.setup_experiment(0.0, None, None)
        s.enter_initialization_mode()
        setv(s, "y0", 2.5)
        assert getv(s, "y") == 2.5
        s.exit_initialization_mode()
        assert getv(s, "y") == 2.5 and errors(s) == []

    def test_step_size_parameter(self):
        class Sampled(GacppToySlave):
            variables = GacppToySlave.variables + (Var.parameter("Ts", 1e-3, unit="s", validator=positive),)
            step_size_parameter = "Ts"

        s = Sampled(instance_name="s")
        s.mirror_to_python_logging = False
        assert s.to_xml().find("CoSimulation").get("canHandleVariableCommunicationStepSize") == "false"
        start(s)
        assert s.do_step(0.0, 1e-3)
        assert s.do_step(1e-3, 1e-3 * (1 + 1e-12))  # rounding of t0 + k*h: accepted
        assert s.do_step(2e-3, 2e-3) is False
        assert "h = 0.002 differs from the sampling period Ts = 0.001" in errors(s)[0]


class TestValueMirror:
    """What the slave lets the FMI shim serve without calling Python (fmu_src/README.md)."""

    class Mixed(FmuSlaveBase):
        variables = (
            Var.parameter("k", 2.0),
            Var.input("u", 0.0),
            Var.input("u_limited", 0.0, min=-1.0, max=1.0),
            Var.input("on", True, type="Boolean"),
            Var.input("n", 0, type="Integer"),
            Var.output("y", start=0.0, depends_on=()),
            Var.output("y_direct", start=0.0),           # depends_on None: on every input
            Var.output("count", type="Integer", start=0, depends_on=()),
            Var.local("x", start=0.0),
        )

        def step(self, t, h):
            self.y = self.k * self.u + (1.0 if self.on else 0.0) + self.n
            self.count += 1

    @staticmethod
    def attach(slave):
        n = len(slave._slots)
        block = (ctypes.c_char * (ctypes.sizeof(_MirrorHeader) + n * 13))()
        header = _MirrorHeader.from_buffer(block)
        first = ctypes.addressof(block) + ctypes.sizeof(_MirrorHeader)
        header.n, header.real, header.ints, header.flags = n, first, first + 8 * n, first + 12 * n
        slave._mirror = _Mirror(ctypes.addressof(block), slave._slots)
        slave._block = block  # keep alive
        flags = (ctypes.c_ubyte * n).from_address(header.flags)
        return {s.name: flags[s.vr] for s in slave._slots}, slave._mirror

    def test_flags(self):
        flags, _ = self.attach(self.Mixed(instance_name="m"))
        get_real, set_real, get_int, set_int, get_bool, set_bool = 1, 2, 4, 8, 16, 32
        assert flags == {"k": get_real, "u": get_real | set_real, "u_limited": get_real,
                         "on": get_bool | set_bool, "n": get_int | set_int, "y": get_real,
                         "y_direct": 0, "count": get_int, "x": 0}

    def test_values_follow_the_slave_both_ways(self):
        s = self.Mixed(instance_name="m")
        s.mirror_to_python_logging = False
        _, m = self.attach(s)
        vr = {v.name: v.vr for v in s._slots}
        start(s)
        assert m.header.active == 1 and m.real[vr["k"]] == 2.0
        # what the shim does for a mirrored set: store and mark dirty
        m.real[vr["u"]], m.ints[vr["on"]], m.ints[vr["n"]] = 0.5, 0, 3
        m.header.dirty = 1
        assert s.do_step(0.0, 0.01)
        assert (s.u, s.on, s.n) == (0.5, False, 3) and type(s.on) is bool and m.header.dirty == 0
        assert m.real[vr["y"]] == s.y == 4.0 and m.ints[vr["count"]] == 1
        s.terminate()
        assert m.header.active == 0


class TestInProcessState:
    def test_get_set_state_bit_for_bit(self):
        s = make(sigma=0.2, seed=7)
        start(s)
        run(s, 0.0, 10)
        state = s._get_fmu_state()
        a = run(s, 0.1, 10)
        s.do_step(0.7, 0.01)  # error on purpose: restore must leave the error state
        assert s.fmi_mode is Mode.ERROR
        s._set_fmu_state(state)
        assert s.fmi_mode is Mode.STEP
        b = run(s, 0.1, 10)
        assert a == b

    def test_restored_stop_time_is_enforced_after_fast_steps(self):
        # doStep skips the full time check while t, h and stopTime allow it; a restored state
        # brings its own stopTime, which must be checked again
        a = make()
        start(a, stop=0.03)
        assert a.do_step(0.0, 0.01)
        state = a._get_fmu_state()
        b = make()
        start(b)
        assert all(b.do_step(k * 0.01, 0.01) for k in range(5))  # no stopTime: the fast path
        b._set_fmu_state(state)
        assert b.do_step(0.01, 0.01) and b.do_step(0.02, 0.01)
        assert b.do_step(0.03, 0.01) is False
        assert "beyond stopTime = 0.03" in errors(b)[0]

    def test_state_restores_into_fresh_instance(self):
        s = make(sigma=0.2, seed=7, T=0.3)
        start(s)
        run(s, 0.0, 10)
        state = s._get_fmu_state()
        a = run(s, 0.1, 10)
        fresh = make()
        fresh._set_fmu_state(FmuSlaveBase._fmu_state_from_bytes(FmuSlaveBase._fmu_state_to_bytes(state)))
        assert fresh.fmi_mode is Mode.STEP and getv(fresh, "T") == 0.3
        assert run(fresh, 0.1, 10) == a
        assert errors(fresh) == []

    def test_state_is_immutable_and_reusable(self):
        s = make(sigma=0.1)
        start(s)
        state = s._get_fmu_state()
        assert isinstance(state, bytes)
        first = run(s, 0.0, 5)
        for _ in range(3):
            s._set_fmu_state(state)
            assert run(s, 0.0, 5) == first

    def test_state_before_initialization(self):
        s = make(T=0.4)
        state = s._get_fmu_state()
        other = make()
        other._set_fmu_state(state)
        assert other.fmi_mode is Mode.INSTANTIATED and getv(other, "T") == 0.4
        start(other)

    def test_memory_must_be_plain_data(self):
        s = make(fault=3)
        start(s)
        assert s._get_fmu_state() == b""
        assert "_memory()['not_plain'] has type builtins.object" in errors(s)[0]
        s._set_fmu_state(b"")
        assert "empty or invalid" in errors(s)[-1]

    def test_numpy_float_memory_is_converted(self):
        assert type(plain({"a": (np.float64(1.5),)}, "m")["a"][0]) is float
        with pytest.raises(TypeError, match=r"m\['b'\]\[0\] has type numpy.int64"):
            plain({"b": [np.int64(1)]}, "m")

    def test_foreign_or_malicious_state_refused(self):
        s = make()
        start(s)
        s._set_fmu_state(pickle.dumps(math.sqrt))  # a pickle (the old format): never unpickled
        assert "not an FMU state of this project" in errors(s)[0]
        s = make()
        good = make()._get_fmu_state()
        data = fmustate.decode_envelope(good)
        data["model"] = "other.Model"
        s._set_fmu_state(fmustate.encode(data))
        assert "belongs to 'other.Model'" in errors(s)[0]
        s = make()
        data = fmustate.decode_envelope(good)
        del data["variables"]["T"]
        s._set_fmu_state(fmustate.encode(data))
        assert "missing ['T']" in errors(s)[0]

    def test_to_bytes_never_raises(self):
        assert FmuSlaveBase._fmu_state_to_bytes(None) == b""
        assert FmuSlaveBase._fmu_state_from_bytes(object()) == b""
