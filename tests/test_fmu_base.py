"""Tests of the shared slave base (fmu_src/base/) and the FMU build (gacpp/fmu/).

Tiers: the slave object in-process (fast), the XML/reference-file helpers (fast), and FMUs built
from tests/toy_slave/gacpp_toy_slave.py and driven through fmpy (marked ``integration``).

The built FMUs use the FMI shim (``build_fmu``'s default when a C compiler is available): an
illegal call returns fmi2Error (3), a failed step fmi2Discard (2). One test keeps the plain
pythonfmu binary (``shim=False``: fmi2OK, then fmi2Discard at the next doStep); tests/test_shim.py
covers the shim itself.
"""

from __future__ import annotations

import hashlib
import json
import math
import pickle
import shutil
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
import zipfile
from ctypes import byref
from pathlib import Path

import numpy as np
import pytest

from gacpp.errors import FmuBuildError, FmuValidationError, MissingFileError, PythonFmuNotFoundError
from gacpp.fmu import builder as fmubuild
from gacpp.fmu.builder import build_fmu
from gacpp.fmu.description import SI_UNITS, finalize_model_description
from gacpp.fmu.references import write_reference_files
from gacpp.fmu.sources import stage_gacpp
from gacpp.fmu_src.base import FmuSlaveBase, Mode, Var, positive
from gacpp.toolchain import find_c_compiler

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
        import ctypes

        from gacpp.fmu_src.base.mirror import _Mirror, _MirrorHeader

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
        from gacpp.fmu_src.base.state import plain
        assert type(plain({"a": (np.float64(1.5),)}, "m")["a"][0]) is float
        with pytest.raises(TypeError, match=r"m\['b'\]\[0\] has type numpy.int64"):
            plain({"b": [np.int64(1)]}, "m")

    def test_foreign_or_malicious_state_refused(self):
        from gacpp.fmu_src.base import state as fmustate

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


class TestDeclarations:
    def test_xml_units_ranges_structure(self):
        root = make().to_xml()
        svs = {sv.get("name"): sv for sv in root.iter("ScalarVariable")}
        assert svs["T"][0].get("unit") == "s" and svs["T"][0].get("min") == "0.0"
        assert svs["fault"][0].get("max") == "5"
        assert svs["hold"].get("variability") == "discrete"
        assert svs["seed"].get("variability") == "fixed"
        assert svs["K"].get("variability") == "tunable"
        assert svs["y"][0].get("start") is None
        outputs = root.find("ModelStructure/Outputs")
        assert [u.get("dependencies") for u in outputs] == ["", "", "", None]
        iu = root.find("ModelStructure/InitialUnknowns")
        y0 = str(make().value_reference("y0") + 1)
        assert [(u.get("index"), u.get("dependencies")) for u in iu] == [("10", y0), ("11", y0)]

    def test_real_start_round_trips(self):
        class Exact(GacppToySlave):
            variables = GacppToySlave.variables + (Var.parameter("third", 1 / 3, unit="1"),)

        root = Exact(instance_name="e").to_xml()
        el = [sv for sv in root.iter("ScalarVariable") if sv.get("name") == "third"][0][0]
        assert float(el.get("start")) == 1 / 3

    @pytest.mark.parametrize("var, match", [
        (Var("p", "parameter"), "needs a start value"),
        (Var.output("o", start=None, initial="calculated"), None),
        (Var("o", "output", start=1.0, initial="calculated"), "must not have a start"),
        (Var.input("i", 0, type="Integer", unit="s"), "only Real variables carry a unit"),
        (Var.input("step", 0.0, unit="1"), "collides"),
        (Var.input("_x", 0.0, unit="1"), "identifier"),
        (Var.input("b", True, type="Boolean", variability="continuous"), "cannot be continuous"),
        (Var.parameter("T2", -1.0, unit="s", validator=positive), "start value -1.0 refused"),
        (Var.input("i", 0.0, unit="1", initial="exact"), "no initial"),
        (Var.output("o", unit="1", depends_on=("T",)), "not an input"),
        (Var("x", "state"), "causality"),
    ])
    def test_declaration_errors(self, var, match):
        class Bad(GacppToySlave):
            variables = GacppToySlave.variables + (var,)

        if match is None:
            Bad(instance_name="ok")
        else:
            with pytest.raises(ValueError, match=match):
                Bad(instance_name="bad")

    def test_safe_output_must_be_an_output(self):
        class Bad(GacppToySlave):
            safe_outputs = {"u": 0.0}

        with pytest.raises(ValueError, match="'u' is not a declared output"):
            Bad(instance_name="b")

    def test_calculated_parameter(self, tmp_path):
        class WithCalculated(GacppToySlave):
            variables = GacppToySlave.variables + (
                Var.calculated_parameter("bandwidth", unit="Hz", initial_depends_on=("T",)),)

            def update_initial_outputs(self):
                super().update_initial_outputs()
                self.bandwidth = 1.0 / (2.0 * math.pi * self.T)

            def setup(self):
                super().setup()
                self.update_initial_outputs()

        s = WithCalculated(instance_name="c")
        s.mirror_to_python_logging = False
        s.setup_experiment(0.0, None, None)
        s.enter_initialization_mode()
        setv(s, "T", 0.5)
        assert getv(s, "bandwidth") == pytest.approx(1 / math.pi)
        s.exit_initialization_mode()
        setv(s, "bandwidth", 3.0)
        assert "calculated parameter 'bandwidth' cannot be set" in errors(s)[0]
        out = finalize_model_description(ET.tostring(WithCalculated(instance_name="x").to_xml()))
        iu = ET.fromstring(out).find("ModelStructure/InitialUnknowns")
        assert [u.get("index") for u in iu] == ["10", "11", "14"] and iu[2].get("dependencies") == "1"
        from fmpy.validation import validate_fmu
        assert validate_fmu(str(write_md(tmp_path, out))) == []

    def test_base_is_abstract_for_the_builders(self):
        import inspect
        assert inspect.isabstract(FmuSlaveBase) and not inspect.isabstract(GacppToySlave)


# ============================================================================================
# fast: model description and reference files
# ============================================================================================

class AllUnits(GacppToySlave):
    variables = GacppToySlave.variables + tuple(
        Var.output(f"v{i}", unit=u, depends_on=()) for i, u in enumerate(
            ["rad", "rad/s", "N.m", "kg.m2", "N.m.s/rad", "kg", "m", "Hz"]))


def write_md(tmp_path, xml: bytes) -> Path:
    d = tmp_path / "md"
    d.mkdir(exist_ok=True)
    (d / "modelDescription.xml").write_bytes(xml)
    return d


class TestModelDescription:
    def test_si_base_units(self, tmp_path):
        xml = ET.tostring(AllUnits(instance_name="u").to_xml())
        out = finalize_model_description(xml, default_experiment={"start_time": 0, "stop_time": 2,
                                                                   "step_size": 1e-3})
        root = ET.fromstring(out)
        units = {u.get("name"): dict(u.find("BaseUnit").attrib) for u in root.iter("Unit")}
        assert units["rad"] == {"rad": "1"}
        assert units["rad/s"] == {"rad": "1", "s": "-1"}
        assert units["N.m"] == {"kg": "1", "m": "2", "s": "-2"}
        assert units["kg.m2"] == {"kg": "1", "m": "2"}
        assert units["N.m.s/rad"] == {"kg": "1", "m": "2", "s": "-1", "rad": "-1"}
        assert units["kg"] == {"kg": "1"} and units["m"] == {"m": "1"} and units["s"] == {"s": "1"}
        assert units["Hz"] == {"s": "-1"} and units["1"] == {}
        assert root.find("DefaultExperiment").attrib == {"startTime": "0.0", "stopTime": "2.0", "stepSize": "0.001"}
        order = [c.tag for c in root]
        assert order.index("CoSimulation") < order.index("UnitDefinitions") < order.index("LogCategories") \
            < order.index("DefaultExperiment") < order.index("ModelVariables") < order.index("ModelStructure")
        from fmpy.validation import validate_fmu
        assert validate_fmu(str(write_md(tmp_path, out))) == []
        assert finalize_model_description(out) == out  # idempotent

    def test_units_argument_and_errors(self):
        xml = ET.tostring(make().to_xml())
        out = finalize_model_description(xml, units={"y": "1"})
        assert b'unit="1"' in out
        with pytest.raises(FmuBuildError, match="declares unit '1', the build asked for 'rad'"):
            finalize_model_description(xml, units={"y": "rad"})
        with pytest.raises(FmuBuildError, match="no variable 'nope'"):
            finalize_model_description(xml, units={"nope": "rad"})
        with pytest.raises(FmuBuildError, match="'steps' is a Integer"):
            finalize_model_description(xml, units={"steps": "1"})
        bad = xml.replace(b'unit="s"', b'unit="furlong"')
        with pytest.raises(FmuBuildError, match=r"unknown unit\(s\) \['furlong'\]"):
            finalize_model_description(bad)
        assert b"furlong" in finalize_model_description(bad, unit_definitions={"furlong": {"m": 1, "factor": 201.168}})
        no_unit = xml.replace(b' unit="s"', b"")
        with pytest.raises(FmuBuildError, match=r"without a unit: \['T', 'fault_time'\]"):
            finalize_model_description(no_unit)

    def test_initial_unknowns_added_for_plain_pythonfmu_xml(self, tmp_path):
        root = make().to_xml()
        ms = root.find("ModelStructure")
        ms.remove(ms.find("InitialUnknowns"))
        out = finalize_model_description(ET.tostring(root))
        iu = ET.fromstring(out).find("ModelStructure/InitialUnknowns")
        assert [u.attrib for u in iu] == [{"index": "10"}, {"index": "11"}]
        from fmpy.validation import validate_fmu
        assert validate_fmu(str(write_md(tmp_path, out))) == []

    def test_known_units_are_consistent(self):
        assert SI_UNITS["N.m"] == {"kg": 1, "m": 2, "s": -2}


class TestReferenceFiles:
    def test_structured_array(self, tmp_path):
        res = np.zeros(3, dtype=[("time", float), ("theta", float), ("stance", bool), ("n", np.int32)])
        res["time"] = [0.0, 0.001, 0.002]
        res["theta"] = [0.1, 1 / 3, -2e-9]
        res["stance"] = [True, False, True]
        res["n"] = [1, 2, 3]
        paths = write_reference_files(tmp_path, "Plant", res, step_size=1e-3, rel_tol=1e-6,
                                      inputs={"time": [0.0, 0.002], "tau": [0.0, 1.5]})
        assert sorted(paths) == ["in", "opt", "ref"]
        text = paths["ref"].read_text().splitlines()
        assert text[0] == '"time","theta","stance","n"'
        assert text[2] == "0.001,0.3333333333333333,0,2"
        from fmpy.util import read_csv, read_ref_opt_file
        back = read_csv(paths["ref"])
        assert back["theta"].tolist() == res["theta"].tolist()
        assert read_ref_opt_file(paths["opt"]) == {"StartTime": 0.0, "StopTime": 0.002, "StepSize": 0.001,
                                                    "RelTol": 1e-6}
        assert paths["in"].read_text() == '"time","tau"\n0.0,0.0\n0.002,1.5\n'

    def test_dict_time_first_and_errors(self, tmp_path):
        p = write_reference_files(tmp_path, "M", {"y": [1, 2], "time": [0.0, 1.0]}, step_size=0.5)
        assert p["ref"].read_text().splitlines()[0] == '"time","y"'
        with pytest.raises(ValueError, match="'time' column is required"):
            write_reference_files(tmp_path, "M", {"y": [1, 2]}, step_size=0.5)
        with pytest.raises(ValueError, match="differ in length"):
            write_reference_files(tmp_path, "M", {"time": [0, 1], "y": [1]}, step_size=0.5)
        with pytest.raises(ValueError, match="not finite"):
            write_reference_files(tmp_path, "M", {"time": [0, 1], "y": [1, float("nan")]}, step_size=0.5)
        with pytest.raises(ValueError, match="step_size"):
            write_reference_files(tmp_path, "M", {"time": [0, 1], "y": [1, 2]}, step_size=2.0)


class TestBuildErrors:
    def test_missing_files(self, tmp_path):
        with pytest.raises(MissingFileError, match="slave script not found") as info:
            build_fmu(tmp_path / "nope.py", tmp_path)
        assert isinstance(info.value, FileNotFoundError) and isinstance(info.value, RuntimeError)
        with pytest.raises(MissingFileError, match="project file not found: .*missing_pkg"):
            build_fmu(TOY_SCRIPT, tmp_path, project_files=[tmp_path / "missing_pkg"])
        with pytest.raises(MissingFileError, match="readme not found"):
            build_fmu(TOY_SCRIPT, tmp_path, readme=tmp_path / "README.md")
        with pytest.raises(MissingFileError, match="extra resource not found"):
            build_fmu(TOY_SCRIPT, tmp_path, extra_resources=[tmp_path / "table.csv"])
        assert list(tmp_path.iterdir()) == []

    def test_missing_pythonfmu(self, tmp_path, monkeypatch):
        monkeypatch.setitem(sys.modules, "pythonfmu", None)
        with pytest.raises(PythonFmuNotFoundError, match="pythonfmu is not importable") as info:
            build_fmu(TOY_SCRIPT, tmp_path)
        assert isinstance(info.value, RuntimeError)

    @pytest.mark.parametrize("stem, match", [("control", "shadows the importable module"),
                                             ("gacpp", "equals a package"),
                                             ("my-slave", "identifier")])
    def test_module_name_rule(self, tmp_path, stem, match):
        script = tmp_path / f"{stem}.py"
        script.write_text(TOY_SCRIPT.read_text())
        with pytest.raises(FmuBuildError, match=match):
            build_fmu(script, tmp_path / "out", packages=PROJECT)

    def test_import_does_not_load_pythonfmu_or_fmu_src(self):
        code = ("import sys, gacpp.fmu.builder; print(sorted(m for m in sys.modules "
                "if m.split('.')[0] == 'pythonfmu' or m.startswith('gacpp.fmu_src')))")
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd="/")
        assert out.stdout.strip() == "[]"


# ============================================================================================
# integration: FMUs built and driven through fmpy
# ============================================================================================

class Host:
    """One FMU instance driven through fmpy's FMU2Slave, with the FMU log captured."""

    def __init__(self, fmu: Path, name: str = "inst", unzip: str | None = None, instantiate: bool = True):
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
        from fmpy import calloc, free
        from fmpy.logging import addLoggerProxy

        self.md = read_model_description(str(fmu))
        self.types = {v.name: v.type for v in self.md.modelVariables}
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self._owns_unzip = unzip is None
        self.unzip = unzip or extract(str(fmu))
        self.logs: list[tuple[int, str]] = []

        def log(env, instance, status, category, message):
            self.logs.append((status, message.decode("utf-8")))

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(log)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(byref(cb))
        self._keep = (cb, log)
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzip,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        if instantiate:
            self.instantiate()

    def instantiate(self):
        self.fmu.instantiate(callbacks=self._keep[0], loggingOn=True)

    def errors(self):
        """Messages of status fmi2Discard or worse."""
        return [m for s, m in self.logs if s >= 2]

    def status(self, function, *args) -> int:
        """Call a raw fmi2 function of the FMU (no exception) and return its status."""
        return self.fmu._functions[function](self.fmu.component, *args)

    def set(self, name, value) -> int:
        """Set one variable; returns the FMI status (fmpy raises FMICallException for status > warning)."""
        from fmpy.fmi1 import FMICallException
        try:
            getattr(self.fmu, f"set{self.types[name]}")([self.vr[name]], [value])
            return 0
        except FMICallException as exc:
            return exc.status

    def get(self, name):
        return getattr(self.fmu, f"get{self.types[name]}")([self.vr[name]])[0]

    def get_status(self, name) -> tuple[int, float]:
        """(status, value) of a Real variable, also when the call fails."""
        from ctypes import c_double, c_uint
        value = c_double()
        st = self.status("fmi2GetReal", (c_uint * 1)(self.vr[name]), 1, byref(value))
        return st, value.value

    def init(self, t0=0.0, stop=None, **params):
        for k, v in params.items():
            assert self.set(k, v) == 0, self.errors()
        self.fmu.setupExperiment(startTime=t0, stopTime=stop)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def step(self, t, h) -> int:
        """doStep; returns the FMI status (fmpy raises FMICallException for status > warning)."""
        from fmpy.fmi1 import FMICallException
        try:
            self.fmu.doStep(t, h)
            return 0
        except FMICallException as exc:
            return exc.status

    def run(self, t0, n, h=0.01, u=lambda k: 1.0 + 0.5 * math.sin(0.3 * k)):
        out = []
        for k in range(n):
            self.set("u", u(k))
            out.append((self.step(t0 + k * h, h), self.get("y"), self.get("y_meas"), self.get("steps")))
        return out

    def close(self):
        if self.fmu.component is not None:
            self.fmu.freeInstance()
        else:
            self.fmu.freeLibrary()
        if self._owns_unzip:
            shutil.rmtree(self.unzip, ignore_errors=True)


@pytest.fixture(scope="module")
def toy_fmu(tmp_path_factory) -> Path:
    if find_c_compiler() is None:
        pytest.skip("no C compiler (cc/gcc): the FMI shim cannot be built")
    out = tmp_path_factory.mktemp("fmu")
    return build_fmu(TOY_SCRIPT, out, packages=PROJECT, readme="# GacppToy\n\nfirst-order lag\n",
                     extra_resources={"data/table.csv": TOY_SCRIPT}, shim=True)


@pytest.fixture(scope="module")
def plain_toy_fmu(tmp_path_factory) -> Path:
    """The toy FMU with pythonfmu's own binary (no FMI shim)."""
    return build_fmu(TOY_SCRIPT, tmp_path_factory.mktemp("plain"), packages=PROJECT, shim=False)


@pytest.fixture
def host(toy_fmu):
    hosts = []

    def factory(name="inst"):
        h = Host(toy_fmu, name)
        hosts.append(h)
        return h

    yield factory
    for h in hosts:
        h.close()


@pytest.mark.integration
class TestBuiltFmu:
    def test_validates_clean_and_contents(self, toy_fmu):
        from fmpy.validation import validate_fmu
        assert validate_fmu(str(toy_fmu)) == []
        with zipfile.ZipFile(toy_fmu) as zf:
            names = set(zf.namelist())
            md = ET.fromstring(zf.read("modelDescription.xml"))
        assert {"documentation/index.html", "resources/gacpp/__init__.py", "resources/gacpp/plants/__init__.py",
                "resources/gacpp/fmu_src/base/slave.py", "resources/gacpp_toy_slave.py", "resources/data/table.csv",
                "binaries/linux64/GacppToy.so", "binaries/linux64/pythonfmu-export.so",
                "resources/gacpp_libpython.txt"} <= names
        assert not any("__pycache__" in n or n.endswith(".pyc") for n in names)
        assert md.find("CoSimulation").get("canGetAndSetFMUstate") == "true"
        assert md.find("CoSimulation").get("canSerializeFMUstate") == "true"
        assert {u.get("name") for u in md.iter("Unit")} == {"1", "s"}
        assert md.find("ModelStructure/InitialUnknowns") is not None
        assert md.find("DefaultExperiment").get("stepSize") == "0.01"

    def test_legal_run_and_simulate_fmu_defaults(self, toy_fmu):
        from fmpy import simulate_fmu
        res = simulate_fmu(str(toy_fmu))
        assert len(res) == 101 and res["time"][-1] == pytest.approx(1.0)
        for name in res.dtype.names:
            assert np.all(np.isfinite(res[name].astype(float)))
        res = simulate_fmu(str(toy_fmu), start_values={"u": 2.0, "T": 0.2})
        assert res["y"][-1] == pytest.approx(2.0 * (1 - math.exp(-1.0 / 0.2)), rel=1e-12)

    def test_get_output_before_initialization(self, host):
        h = host()
        assert h.get("T") == 0.1 and h.errors() == []
        assert h.get_status("y") == (3, 0.0)  # fmi2Error, the safe value
        assert "output 'y' has no value in the state instantiated" in h.errors()[0]
        assert h.status("fmi2EnterInitializationMode") == 3  # the instance is in the error state
        assert h.step(0.0, 0.01) == 3
        assert "error state" in h.errors()[-1]

    def test_do_step_before_initialization_and_after_terminate(self, host):
        h = host()
        assert h.step(0.0, 0.01) == 3
        assert "fmi2DoStep is not allowed in the state instantiated" in h.errors()[0]
        h = host()
        h.init()
        assert h.step(0.0, 0.01) == 0
        h.fmu.terminate()
        assert h.step(0.01, 0.01) == 3
        assert "state terminated" in h.errors()[0]

    @pytest.mark.parametrize("t, dt, match", [(0.03, 0.01, "does not continue the last one"),
                                              (0.01, 0.0, "must be > 0"),
                                              (0.01, -0.01, "must be > 0")])
    def test_bad_communication_point_or_step(self, host, t, dt, match):
        h = host()
        h.init()
        assert h.step(0.0, 0.01) == 0
        assert h.step(t, dt) == 3
        assert match in h.errors()[0]

    def test_set_output_and_fixed_parameter_refused(self, host):
        h = host()
        h.init()
        assert h.set("y", 5.0) == 3
        assert "output 'y' cannot be set (value 5.0 refused)" in h.errors()[0]
        assert h.step(0.0, 0.01) == 3
        h = host()
        h.init()
        assert h.set("K", 3.0) == 0  # tunable: fine
        assert h.step(0.0, 0.01) == 0 and h.errors() == []
        assert h.set("T", 1.0) == 3
        assert "fixed parameter 'T' cannot be set in the state stepComplete (value 1.0 refused" in h.errors()[0]
        assert h.step(0.01, 0.01) == 3

    @pytest.mark.parametrize("value, text", [(float("nan"), "nan"), (float("inf"), "inf"), (-float("inf"), "-inf")])
    def test_non_finite_input_refused(self, host, value, text):
        h = host()
        h.init()
        assert h.set("u", value) == 3
        assert f"input 'u' = {text} refused: the value is not finite" in h.errors()[0]
        assert h.step(0.0, 0.01) == 3  # the refused input also fails the next step
        assert math.isfinite(h.get("y"))

    def test_bad_parameter_refused(self, host):
        h = host()
        assert h.set("T", -2.0) == 3
        assert "parameter 'T' = -2.0 refused: below the minimum 0.0" in h.errors()[0]
        assert h.status("fmi2EnterInitializationMode") == 3
        assert h.step(0.0, 0.01) == 3

    def test_step_exception_is_an_error_not_fatal(self, host):
        h = host()
        h.init(fault=1)
        assert [h.step(0.0, 0.01) for _ in range(3)] == [2, 3, 3]  # Discard, then refused: Error
        assert "RuntimeError: toy fault at t=0.0" in h.errors()[0]
        assert h.get("y") == 0.0 and h.get("y_meas") == 0.0
        assert not any(s == 4 for s, _ in h.logs)
        h.fmu.terminate()  # legal after a failed step

    def test_percent_in_message_reaches_the_log_intact(self, host):
        h = host()
        h.init(fault=4)
        assert h.step(0.0, 0.01) == 2
        assert "100% broken: %s %d %n" in h.errors()[0]

    def test_reset_equals_fresh(self, host):
        params = dict(sigma=0.3, seed=11, T=0.05)
        a = host("a")
        a.init(**params)
        first = a.run(0.0, 30)
        a.fmu.reset()
        assert a.get("T") == 0.1  # back to the start value: __init__ re-ran
        a.init(**params)
        again = a.run(0.0, 30)
        b = host("b")
        b.init(**params)
        assert again == first == b.run(0.0, 30)

    def test_two_instances_independent(self, host):
        a, b = host("a"), host("b")
        a.init(sigma=0.1, seed=1)
        b.init(sigma=0.2, seed=2, T=0.3)
        ua = lambda k: math.cos(0.1 * k)  # noqa: E731
        ub = lambda k: 3.0  # noqa: E731
        ra, rb = [], []
        for k in range(20):
            a.set("u", ua(k))
            b.set("u", ub(k))
            assert a.step(k * 0.01, 0.01) == 0 and b.step(k * 0.01, 0.01) == 0
            ra.append((a.get("y"), a.get("y_meas")))
            rb.append((b.get("y"), b.get("y_meas")))
        sa, sb = host("sa"), host("sb")
        sa.init(sigma=0.1, seed=1)
        sb.init(sigma=0.2, seed=2, T=0.3)
        assert [r[1:3] for r in sa.run(0.0, 20, u=ua)] == ra
        assert [r[1:3] for r in sb.run(0.0, 20, u=ub)] == rb

    def test_get_set_state_bit_for_bit(self, host):
        h = host()
        h.init(sigma=0.2, seed=3)
        h.run(0.0, 15)
        state = h.fmu.getFMUstate()
        a = h.run(0.15, 15)
        assert h.step(9.0, 0.01) == 3  # into the error state ...
        h.fmu.setFMUstate(state)  # ... and back out
        b = h.run(0.15, 15)
        h.fmu.setFMUstate(state)
        c = h.run(0.15, 15)
        h.fmu.freeFMUstate(state)
        assert a == b == c
        assert all(s == 0 for s, *_ in a)

    def test_serialize_deserialize_into_another_instance(self, host):
        h = host("src")
        h.init(sigma=0.2, seed=3, T=0.07)
        h.run(0.0, 15)
        state = h.fmu.getFMUstate()
        blob = h.fmu.serializeFMUstate(state)
        h.fmu.freeFMUstate(state)
        a = h.run(0.15, 15)
        other = host("dst")  # only instantiated
        restored = other.fmu.deSerializeFMUstate(blob)
        other.fmu.setFMUstate(restored)
        other.fmu.freeFMUstate(restored)
        assert other.get("T") == 0.07
        assert other.run(0.15, 15) == a
        assert other.errors() == []

    def test_unserializable_memory_is_an_error_not_a_crash(self, host):
        h = host()
        h.init(fault=3)
        from fmpy.fmi2 import fmi2FMUstate
        state = fmi2FMUstate()
        assert h.status("fmi2GetFMUstate", byref(state)) == 3
        assert state.value is None  # the shim keeps the host's pointer when the call fails
        assert "FMU memory must be plain data" in h.errors()[0]
        assert h.step(0.0, 0.01) == 3


@pytest.mark.integration
def test_without_the_shim_illegal_calls_return_ok_and_the_next_step_discards(plain_toy_fmu):
    """The fallback (no C compiler, or shim=False): pythonfmu can only say fmi2OK, then fmi2Discard."""
    with zipfile.ZipFile(plain_toy_fmu) as zf:
        names = set(zf.namelist())
    assert "binaries/linux64/GacppToy.so" in names and "binaries/linux64/pythonfmu-export.so" not in names
    h = Host(plain_toy_fmu, "plain")
    try:
        assert h.get_status("y") == (0, 0.0)  # get before initialisation: OK, but logged ...
        assert "output 'y' has no value in the state instantiated" in h.errors()[0]
        h.init()  # ... and every mode call is refused in the log only
        assert h.set("u", float("nan")) == 0
        assert h.step(0.0, 0.01) == 2  # the failure shows at the next doStep
        assert "error state" in h.errors()[-1] and [s for s, _ in h.logs if s >= 2][0] == 3
    finally:
        h.close()
    h = Host(plain_toy_fmu, "plain2")
    try:
        h.init(fault=1)
        assert [h.step(0.0, 0.01), h.step(0.01, 0.01)] == [2, 2]
        assert "RuntimeError: toy fault at t=0.0" in h.errors()[0]
        h.fmu.terminate()
    finally:
        h.close()


FAULT_SCRIPT = textwrap.dedent("""
    import json, sys
    sys.path.insert(0, sys.argv[2])
    from test_fmu_base import Host
    h = Host(sys.argv[1])
    h.init(fault=1)
    statuses = [h.step(0.0, 0.01) for _ in range(5)]
    statuses.append(h.set("u", 1.0))
    statuses.append(h.get("y"))
    h.fmu.reset()
    h.init()
    statuses += [h.step(0.0, 0.01), h.step(0.01, 0.01)]
    h.fmu.terminate()
    h.close()
    print(json.dumps(statuses))
""")


@pytest.mark.integration
def test_repeated_faults_do_not_crash_the_host(toy_fmu, tmp_path):
    """pythonfmu frees the instance on each fatal and the host segfaults after 2-4: run in a subprocess."""
    script = tmp_path / "faults.py"
    script.write_text(FAULT_SCRIPT)
    out = subprocess.run([sys.executable, str(script), str(toy_fmu), str(Path(__file__).parent)],
                         capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.strip().splitlines()[-1]) == [2, 3, 3, 3, 3, 3, 0.0, 0, 0]


PACKAGING_SCRIPT = textwrap.dedent("""
    import json, sys
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    path = sys.argv[1]
    md = read_model_description(path)
    unzip = extract(path)
    f = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName="p")
    f.instantiate()
    vr = {v.name: v.valueReference for v in md.modelVariables}
    version = f.getString([vr["gacpp_version"]])[0].decode()
    origin = {m: sys.modules[m].__file__ for m in ("gacpp", "gacpp.fmu_src.base.slave", "pythonfmu", "gacpp_toy_slave")}
    f.freeInstance()
    print(json.dumps({"unzip": str(unzip), "version": version, "origin": origin}))
    import shutil
    shutil.rmtree(unzip, ignore_errors=True)
""")


@pytest.mark.integration
def test_project_packages_import_from_fmu_resources(toy_fmu, tmp_path):
    """In a fresh process the slave imports gacpp, fmu_src and pythonfmu from resources/."""
    script = tmp_path / "packaging.py"
    script.write_text(PACKAGING_SCRIPT)
    out = subprocess.run([sys.executable, str(script), str(toy_fmu)], capture_output=True, text=True,
                         timeout=120, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    info = json.loads(out.stdout.strip().splitlines()[-1])
    import gacpp
    assert info["version"] == gacpp.__version__
    resources = Path(info["unzip"]).resolve() / "resources"
    for module, origin in info["origin"].items():
        assert Path(origin).resolve().is_relative_to(resources), (module, origin)


@pytest.mark.integration
def test_two_fmus_with_different_module_names_in_one_process(toy_fmu, tmp_path):
    script = tmp_path / "gacpp_toy_slave_b.py"
    script.write_text(TOY_SCRIPT.read_text().replace('model_name = "GacppToy"', 'model_name = "GacppToyB"')
                      .replace("return self.y, self.y + self.sigma * noise",
                               "return self.y, -self.y"))
    fmu_b = build_fmu(script, tmp_path, packages=PROJECT)
    assert fmu_b.name == "GacppToyB.fmu"
    a, b = Host(toy_fmu, "a"), Host(fmu_b, "b")
    try:
        a.init()
        b.init()
        ra, rb = a.run(0.0, 5), b.run(0.0, 5)
        assert [r[1] for r in ra] == [r[1] for r in rb]  # same lag
        assert [r[2] for r in ra] == [r[1] for r in ra]  # A: y_meas = y (sigma = 0)
        assert [r[2] for r in rb] == [-r[1] for r in rb]  # B: its own module's code
        state = a.fmu.getFMUstate()
        assert b.status("fmi2SetFMUstate", state) == 3  # a state of another model is refused
        a.fmu.freeFMUstate(state)
        assert "belongs to 'gacpp_toy_slave.GacppToySlave'" in b.errors()[0]
    finally:
        a.close()
        b.close()


@pytest.mark.integration
def test_same_module_name_with_other_code_is_refused(tmp_path, monkeypatch):
    """A second FMU whose script has an already-loaded module name must not run the other code."""
    other = tmp_path / "src" / TOY_SCRIPT.name  # same stem, different code and model name
    other.parent.mkdir()
    other.write_text(TOY_SCRIPT.read_text().replace('model_name = "GacppToy"', 'model_name = "GacppToyC"'))
    monkeypatch.setattr(sys, "path", [p for p in sys.path if Path(p or ".").resolve() != TOY_DIR])
    fmu = build_fmu(other, tmp_path, packages=PROJECT)
    assert "gacpp_toy_slave" in sys.modules  # loaded by this test module from tests/toy_slave
    h = Host(fmu, "c", instantiate=False)
    try:
        # the base logs the refusal in __init__; the shim flushes it at once and refuses the instance
        with pytest.raises(Exception, match="Failed to instantiate model"):
            h.instantiate()
        assert "already loaded in this process" in h.errors()[0] and "issue 228" in h.errors()[0]
    finally:
        h.close()
    plain = build_fmu(other, tmp_path / "plain", packages=PROJECT, shim=False)
    h = Host(plain, "p")
    try:
        assert h.errors() == []  # held back until the first call (see FmuSlaveBase.log)
        h.get("T")
        assert "already loaded in this process" in h.errors()[0]
        h.init()
        assert h.step(0.0, 0.01) == 2
    finally:
        h.close()


FREE_SCRIPT = textwrap.dedent("""
    import sys
    sys.path.insert(0, sys.argv[2])
    import gacpp_toy_slave # the module name is taken: the FMU logs an error in __init__
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    md = read_model_description(sys.argv[1])
    unzip = extract(sys.argv[1])
    refused = 0
    for i in range(4):
        f = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="i")
        try:
            f.instantiate(loggingOn=bool(i % 2))
        except Exception:  # the shim refuses an instance that logged an error in __init__
            refused += 1
            f.freeLibrary()
            continue
        f.freeInstance()  # no FMI call in between: nothing may be queued
    print("ok", refused)
""")


@pytest.mark.integration
@pytest.mark.parametrize("shim", [True, False], ids=["shim", "plain"])
def test_free_right_after_instantiation_with_an_init_error(tmp_path, monkeypatch, shim):
    other = tmp_path / "src" / TOY_SCRIPT.name
    other.parent.mkdir()
    other.write_text(TOY_SCRIPT.read_text().replace('model_name = "GacppToy"', 'model_name = "GacppToyD"'))
    monkeypatch.setattr(sys, "path", [p for p in sys.path if Path(p or ".").resolve() != TOY_DIR])
    if shim and find_c_compiler() is None:
        pytest.skip("no C compiler for the FMI shim")
    fmu = build_fmu(other, tmp_path, packages=PROJECT, shim=shim)
    script = tmp_path / "free.py"
    script.write_text(FREE_SCRIPT)
    out = subprocess.run([sys.executable, str(script), str(fmu), str(TOY_DIR)], capture_output=True, text=True,
                         timeout=120, cwd=tmp_path)
    # with the shim every instantiation is refused (the error logged in __init__), without it none
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == ("ok 4" if shim else "ok 0")
    if shim:  # fmpy's default logger prints the reason when loggingOn is true (i = 1, 3)
        assert out.stdout.count("issue 228") == 2


@pytest.mark.integration
class TestBuildProperties:
    def test_repeatable_and_deterministic(self, tmp_path, monkeypatch):
        # a snapshot of the gacpp tree: the packages may be edited while the test runs
        project = [stage_gacpp(tmp_path / "src", PROJECT)]
        kw = dict(project_files=project, include_base=False, readme="# r\n")
        monkeypatch.setenv("SOURCE_DATE_EPOCH", "1700000000")
        one = build_fmu(TOY_SCRIPT, tmp_path / "one", **kw)
        two = build_fmu(TOY_SCRIPT, tmp_path / "two", **kw)
        assert one.read_bytes() == two.read_bytes()
        md = ET.fromstring(zipfile.ZipFile(one).read("modelDescription.xml"))
        assert md.get("generationDateAndTime") == "2023-11-14T22:13:20Z"
        monkeypatch.delenv("SOURCE_DATE_EPOCH")
        three = build_fmu(TOY_SCRIPT, tmp_path / "three", **kw)
        md3 = ET.fromstring(zipfile.ZipFile(three).read("modelDescription.xml"))
        assert md3.get("guid") == md.get("guid")  # the GUID follows the content, not the clock
        four = build_fmu(TOY_SCRIPT, tmp_path / "four", **{**kw, "readme": "# other\n"})
        md4 = ET.fromstring(zipfile.ZipFile(four).read("modelDescription.xml"))
        assert md4.get("guid") != md.get("guid")

    def test_failed_rebuild_leaves_the_old_fmu(self, tmp_path, monkeypatch):
        fmu = build_fmu(TOY_SCRIPT, tmp_path, packages=PROJECT)
        digest = hashlib.sha256(fmu.read_bytes()).hexdigest()
        monkeypatch.setattr(fmubuild, "_validate", lambda path: ["injected problem"])
        with pytest.raises(FmuValidationError, match="injected problem") as info:
            build_fmu(TOY_SCRIPT, tmp_path, packages=PROJECT)
        assert info.value.problems == ["injected problem"]
        script = tmp_path / "src" / "gacpp_badunit_slave.py"  # same model name, an unknown unit
        script.parent.mkdir()
        script.write_text(TOY_SCRIPT.read_text().replace('unit="s", min=0.0', 'unit="furlong", min=0.0'))
        with pytest.raises(FmuBuildError, match=r"unknown unit\(s\) \['furlong'\]"):
            build_fmu(script, tmp_path, packages=PROJECT)
        assert sorted(p.name for p in tmp_path.iterdir()) == ["GacppToy.fmu", "src"]  # no leftovers
        assert hashlib.sha256(fmu.read_bytes()).hexdigest() == digest

    def test_model_name_override_and_module_state_restored(self, tmp_path):
        before = sys.modules.get("gacpp_toy_slave")
        path_before = sys.path[:]
        fmu = build_fmu(TOY_SCRIPT, tmp_path, packages=PROJECT, model_name="RenamedToy")
        assert fmu.name == "RenamedToy.fmu"
        assert sys.modules.get("gacpp_toy_slave") is before and sys.path == path_before
        with zipfile.ZipFile(fmu) as zf:
            assert "binaries/linux64/RenamedToy.so" in zf.namelist()
        h = Host(fmu, "r")
        try:
            h.init()
            assert h.step(0.0, 0.01) == 0
        finally:
            h.close()

    def test_script_without_slave_class(self, tmp_path):
        script = tmp_path / "gacpp_empty_slave.py"
        script.write_text("X = 1\n")
        with pytest.raises(FmuBuildError, match="pythonfmu could not build gacpp_empty_slave.py"):
            build_fmu(script, tmp_path / "out", packages=PROJECT)
        assert not (tmp_path / "out").exists() or list((tmp_path / "out").iterdir()) == []

