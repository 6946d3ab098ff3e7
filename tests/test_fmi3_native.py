"""The FMI 3.0 builds of the native FMUs (build/fmi3, fmu_src/native/fmi3_layer.c): their files,
model descriptions made from the FMI 2.0 ones, the FMI 3.0 state machine's refusals, FMU states,
and random call sequences (tests/fmi3_fuzz.py). Their numbers are compared with the FMI 2.0
builds in tests/test_fmi_hosts.py; the generated constants (cs_facts.h) are checked here too.
"""

from __future__ import annotations

import ctypes
import logging
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave, fmi3LogMessageCallback
from fmpy.validation import validate_fmu

from gacpp.core import paper
from gacpp.core.controller import CHOICES
from gacpp.fmu import native
from gacpp.fmu_src.base.slave import COMM_POINT_RTOL, STEP_SIZE_RTOL

pytestmark = [pytest.mark.integration,
              pytest.mark.skipif(native.find_c_compiler() is None, reason="no C compiler (cc/gcc) on PATH")]

H = 1e-3
MODELS = [spec.model for spec in native.NATIVE_FMUS]
ERROR = 3  # fmi3Error
FUZZER = Path(__file__).with_name("fmi3_fuzz.py")


_BUILT: dict = {}


@pytest.fixture(scope="module")
def built(project_fmus):
    _BUILT.update({(v, m): project_fmus[m if v == 2 else f"fmi3/{m}"] for m in MODELS for v in (2, 3)})
    return dict(_BUILT)


@pytest.fixture(scope="module")
def unzipped(built, tmp_path_factory):
    out = {}
    for (v, m), fmu in built.items():
        if v == 3:
            d = tmp_path_factory.mktemp(f"fmi3_{m}")
            with zipfile.ZipFile(fmu) as zf:
                zf.extractall(d)
            out[m] = d
    return out


class Slave3:
    """One FMI 3.0 instance through fmpy's FMU3Slave; ``raw`` calls return their status, the
    log messages are kept."""

    def __init__(self, unzip: Path, name: str = "s"):
        self.md = read_model_description(str(unzip))
        self.var = {v.name: v for v in self.md.modelVariables}
        self.logs: list[tuple[int, str]] = []
        self.fmu = FMU3Slave(guid=self.md.guid, unzipDirectory=str(unzip),
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        self.fmu.instantiate(loggingOn=True, logMessage=self._log)
        self.dll, self.c = self.fmu.dll, self.fmu.component

    def _log(self, env, status, category, message):
        self.logs.append((status, message.decode(errors="replace")))

    def vr(self, *names):
        return (ctypes.c_uint32 * len(names))(*[self.var[n].valueReference for n in names])

    def set(self, name, value, fn=None, n_values=1):
        t = self.var[name].type
        fn = fn or {"Float64": "Float64", "Boolean": "Boolean", "Int32": "Int32", "Enumeration": "Int64"}[t]
        ctype = {"Float64": ctypes.c_double, "Boolean": ctypes.c_uint8, "Int32": ctypes.c_int32,
                 "Int64": ctypes.c_int64, "Float32": ctypes.c_float}[fn]
        return getattr(self.dll, f"fmi3Set{fn}")(self.c, self.vr(name), 1, (ctype * 1)(value), n_values)

    def get(self, *names):
        buf = (ctypes.c_double * len(names))()
        st = self.dll.fmi3GetFloat64(self.c, self.vr(*names), len(names), buf, len(names))
        return st, list(buf)

    def enter(self, start=0.0, stop=None):
        return self.dll.fmi3EnterInitializationMode(self.c, False, 0.0, start, stop is not None, stop or 0.0)

    def init(self, **params):
        out = [self.set(k, v) for k, v in params.items()]
        return out + [self.enter(), self.dll.fmi3ExitInitializationMode(self.c)]

    def step(self, t, h=H):
        flags = [ctypes.c_bool() for _ in range(3)]
        last = ctypes.c_double()
        st = self.dll.fmi3DoStep(self.c, t, h, True, *[ctypes.byref(x) for x in flags], ctypes.byref(last))
        self.flags, self.last_time = [f.value for f in flags], last.value
        return st

    def outputs(self):
        return self.get(*[v.name for v in self.md.modelVariables if v.causality == "output" and v.type == "Float64"])

    def errors(self):
        return [m for s, m in self.logs if s >= 2]

    def close(self):
        if self.c is not None:
            self.fmu.freeInstance()
            self.c = None


@pytest.fixture
def make(unzipped):
    made = []

    def factory(model, name="s"):
        s = Slave3(unzipped[model], name)
        made.append(s)
        return s

    yield factory
    for s in made:
        s.close()


# --------------------------------------------------------------------------------------------
# the files and the model description
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("model", MODELS)
def test_fmi3_files_and_validation(model, built):
    assert validate_fmu(str(built[3, model])) == []
    names3 = set(zipfile.ZipFile(built[3, model]).namelist())
    names2 = set(zipfile.ZipFile(built[2, model]).namelist())
    source = native.native_spec(model).source
    assert {"modelDescription.xml", f"binaries/x86_64-linux/{model}.so", f"sources/{source}",
            "sources/buildDescription.xml", "documentation/index.html"} <= names3
    assert {f"binaries/linux64/{model}.so", f"sources/{source}"} <= names2
    if native.find_mingw() is not None:  # the win64 binaries
        assert f"binaries/x86_64-windows/{model}.dll" in names3 and f"binaries/win64/{model}.dll" in names2
    assert not any(n.endswith(".h") or n.startswith("resources/") for n in names2 | names3)
    build = zipfile.ZipFile(built[3, model]).read("sources/buildDescription.xml").decode()
    assert f'modelIdentifier="{model}"' in build and f'<SourceFile name="{source}"' in build


@pytest.mark.parametrize("model", MODELS)
def test_fmi3_description_is_the_fmi2_description(model, built):
    d2, d3 = read_model_description(str(built[2, model])), read_model_description(str(built[3, model]))
    assert d3.fmiVersion == "3.0" and d3.modelName == d2.modelName == model and d3.guid != d2.guid
    assert d3.modelExchange is None and d3.scheduledExecution is None
    v3 = {v.name: v for v in d3.modelVariables}
    time = v3.pop("time")
    assert (time.causality, time.type, time.valueReference) == ("independent", "Float64", len(d2.modelVariables))
    assert list(v3) == [v.name for v in d2.modelVariables]
    types = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean"}
    enums = {}
    for v in d2.modelVariables:
        w = v3[v.name]
        for key in ("valueReference", "causality", "variability", "initial", "start", "unit", "min", "max",
                    "description"):
            assert getattr(w, key) == getattr(v, key), (v.name, key)
        if w.type == "Enumeration":
            enums[v.name] = [(item.name, int(item.value)) for item in w.declaredType.items]
        else:
            assert w.type == types[v.type], v.name
    listed = {v.name for v in d2.modelVariables if v.type == "Integer" and v.causality == "parameter"
              and re.search(r"\(0 = \w+(, \d+ = \w+)+\)", v.description or "")}
    assert set(enums) == listed  # the parameters whose description lists their choices, nothing else
    if model == "GacppControllerC":  # the controller's choices, as gacpp.core.controller names them
        assert set(enums) == set(CHOICES) & set(v3) and len(enums) == 5
        for name, items in enums.items():
            assert items == [(choice, i) for i, choice in enumerate(CHOICES[name])], name
    assert [(u.variable.name, sorted(d.name for d in u.dependencies)) for u in d3.outputs] == \
           [(u.variable.name, sorted(d.name for d in u.dependencies)) for u in d2.outputs]
    assert [(u.variable.name, sorted(d.name for d in u.dependencies)) for u in d3.initialUnknowns] == \
           [(u.variable.name, sorted(d.name for d in u.dependencies)) for u in d2.initialUnknowns]
    de2, de3 = d2.defaultExperiment, d3.defaultExperiment
    assert (de3.startTime, de3.stopTime, de3.stepSize) == (de2.startTime, de2.stopTime, de2.stepSize)
    cs2, cs3 = d2.coSimulation, d3.coSimulation
    assert cs3.canGetAndSetFMUstate and cs3.canSerializeFMUstate and not cs3.providesIntermediateUpdate
    assert not cs3.hasEventMode and cs3.maxOutputDerivativeOrder == 0
    assert cs3.canHandleVariableCommunicationStepSize == cs2.canHandleVariableCommunicationStepSize
    if model == "GacppControllerC":  # the controller declares its sample period
        assert not cs3.canHandleVariableCommunicationStepSize
        assert float(cs3.fixedInternalStepSize) == float(v3["Ts"].start)
    else:
        assert cs3.fixedInternalStepSize is None


def test_facts_come_from_their_python_homes(built):
    """cs_facts.h: the step tolerances of fmu_src/base/slave.py and the paper's Table 2, g and
    torque limit, as C constants in every FMU's source; the C plant's XML start values and its
    binary's defaults are the same numbers."""

    facts = native.facts()
    assert facts["CS_COMM_RTOL"] == COMM_POINT_RTOL and facts["CS_STEP_SIZE_RTOL"] == STEP_SIZE_RTOL
    assert facts["CS_TABLE2_J_STANCE"] == paper.TABLE2["stance"]["J"][paper.MEAN]
    assert facts["CS_TABLE2_B_SWING_MAX"] == paper.TABLE2["swing"]["B"][paper.MAX]
    assert facts["CS_PAPER_TAU_MAX"] == paper.TAU_MAX and facts["CS_PAPER_G"] == paper.G
    header = native.facts_header()
    for name, value in facts.items():
        assert f"#define {name} {value!r}\n" in header
    for (v, m), fmu in built.items():
        source = zipfile.ZipFile(fmu).read(f"sources/{native.native_spec(m).source}").decode()
        assert header in source, (v, m)
        if m == "ExoKneeIdealC":  # the hand-written model: no copy of Table 2 beside the facts
            assert "0.036548" not in source.split(header)[1] and "76.587" not in source.split(header)[1]
    md = read_model_description(str(built[2, "ExoKneeIdealC"]))
    start = {v.name: float(v.start) for v in md.modelVariables if v.causality == "parameter"}
    assert start["J_stance"] == facts["CS_TABLE2_J_STANCE"] and start["B_swing"] == facts["CS_TABLE2_B_SWING"]
    assert start["tau_max"] == paper.TAU_MAX and start["l_stance"] == paper.TABLE2["stance"]["l"]
    with pytest.raises(native.FmuBuildError, match="CS_NO_SUCH"):
        native.fill_facts('start="@CS_NO_SUCH@"')


# --------------------------------------------------------------------------------------------
# the state machine
# --------------------------------------------------------------------------------------------

def _first_output(s):
    return next(v.name for v in s.md.modelVariables if v.causality == "output" and v.type == "Float64")


def _variables(model):
    return read_model_description(str(_BUILT[3, model])).modelVariables


def _illegal_cases(model):
    """(what, prepare(s), the illegal call(s) -> status): the illegal-call probe of gacpp check in
    FMI 3.0 form, and the FMI 3.0 calls of features these FMUs do not have."""
    def inited(s):
        assert s.init()[-2:] == [0, 0]

    def stepped(s):
        inited(s)
        assert s.step(0.0) == 0

    def terminated(s):
        stepped(s)
        assert s.dll.fmi3Terminate(s.c) == 0

    def none(s):
        pass

    buf = (ctypes.c_double * 4)()
    cases = [
        ("get of an output before initialisation", none, lambda s: s.get(_first_output(s))[0]),
        ("doStep at a point that does not continue the last one", stepped, lambda s: s.step(5 * H)),
        ("doStep with h = 0", inited, lambda s: s.step(0.0, 0.0)),
        ("doStep with h < 0", inited, lambda s: s.step(0.0, -H)),
        ("set of an output", inited, lambda s: s.set(_first_output(s), 1.0)),
        ("doStep after terminate", terminated, lambda s: s.step(H)),
        ("doStep before initialisation", none, lambda s: s.step(0.0)),
        ("exit initialization in Instantiated", none, lambda s: s.dll.fmi3ExitInitializationMode(s.c)),
        ("enter initialization twice", lambda s: s.enter(), lambda s: s.enter()),
        ("terminate in Initialization Mode", lambda s: s.enter(), lambda s: s.dll.fmi3Terminate(s.c)),
        ("a non-finite start time", none, lambda s: s.enter(start=float("nan"))),
        ("a stop time before the start time", none, lambda s: s.enter(start=1.0, stop=0.5)),
        ("doStep past the stop time", lambda s: (s.enter(stop=0.0005), s.dll.fmi3ExitInitializationMode(s.c)),
         lambda s: s.step(0.0)),
        ("nValues other than nValueReferences", inited, lambda s: s.get_n(2)),
        ("Float32 access of a Float64", inited, lambda s: s.set(_first_output(s), 1.0, fn="Float32")),
        ("set of the independent variable", inited, lambda s: s.set("time", 1.0)),
        ("event mode", inited, lambda s: s.dll.fmi3EnterEventMode(s.c)),
        ("step mode (there is no event mode to leave)", inited, lambda s: s.dll.fmi3EnterStepMode(s.c)),
        ("configuration mode", none, lambda s: s.dll.fmi3EnterConfigurationMode(s.c)),
        ("a clock", inited, lambda s: s.dll.fmi3GetClock(s.c, s.vr(_first_output(s)), 1, (ctypes.c_bool * 1)())),
        ("a clock interval", inited, lambda s: s.dll.fmi3GetIntervalDecimal(s.c, s.vr(_first_output(s)), 1, buf,
                                                                            (ctypes.c_int * 1)())),
        ("output derivatives", stepped, lambda s: s.dll.fmi3GetOutputDerivatives(
            s.c, s.vr(_first_output(s)), 1, (ctypes.c_int32 * 1)(1), buf, 1)),
        ("directional derivatives", inited, lambda s: s.dll.fmi3GetDirectionalDerivative(
            s.c, s.vr(_first_output(s)), 1, s.vr(_first_output(s)), 1, buf, 1, buf, 1)),
        ("model exchange", inited, lambda s: s.dll.fmi3SetTime(s.c, 0.5)),
        ("an unknown log category", none, lambda s: s.dll.fmi3SetDebugLogging(
            s.c, True, 1, (ctypes.c_char_p * 1)(b"logNothing"))),
    ]
    if any(v.type == "Boolean" and v.causality != "output" for v in _variables(model)):
        cases.append(("a Boolean that is neither 0 nor 1", none, lambda s: s.set_raw_boolean(2)))
    if model == "GacppControllerC":
        cases += [
            ("a step other than the sample period", inited, lambda s: s.step(0.0, 2 * H)),
            ("Int32 access of an Enumeration", none, lambda s: s.set("mode", 1, fn="Int32")),
            ("Int64 access of an Int32", none, lambda s: s.set("q_order", 3, fn="Int64")),
            ("an Enumeration value that is not a choice", none, lambda s: s.set("mode", 7)),
            ("an Enumeration value beyond 32 bits", none, lambda s: s.set("mode", 2 ** 40)),
            ("a parameter refused by its check", none, lambda s: s.set("Ts", -0.001)),
            ("a fixed parameter after initialisation", inited, lambda s: s.set("Ts", 0.002)),
        ]
    return cases


def _with_helpers(s):
    def get_n(n_values):
        out = (ctypes.c_double * 4)()
        return s.dll.fmi3GetFloat64(s.c, s.vr(_first_output(s)), 1, out, n_values)

    def set_raw_boolean(byte):
        name = next(v.name for v in s.md.modelVariables if v.type == "Boolean" and v.causality != "output")
        return s.dll.fmi3SetBoolean(s.c, s.vr(name), 1, ctypes.cast((ctypes.c_uint8 * 1)(byte),
                                                                    ctypes.POINTER(ctypes.c_bool)), 1)
    s.get_n, s.set_raw_boolean = get_n, set_raw_boolean
    return s


@pytest.mark.parametrize("model", MODELS)
def test_fmi3_illegal_calls_are_errors_with_the_reason(model, make, built):
    """Each illegal call returns fmi3Error, logs why (logStatusError) and starts the error state,
    in which the next call that changes something is refused too; fmi3Reset leaves it."""
    cases = _illegal_cases(model)
    assert len(cases) >= 25
    for what, prepare, call in cases:
        s = _with_helpers(make(model, name=what[:20]))
        prepare(s)
        assert s.errors() == [], (what, s.errors())
        assert call(s) == ERROR, what
        assert len(s.errors()) == 1 and s.errors()[0], what
        assert s.step(0.0) == ERROR, what  # sticky
        assert "refused" in s.errors()[-1] or "not allowed" in s.errors()[-1], (what, s.errors()[-1])
        assert s.dll.fmi3Reset(s.c) == 0 and s.init()[-2:] == [0, 0] and s.step(0.0) == 0, what


def test_fmi3_refusal_texts(make):
    s = make("GacppControllerC")
    assert s.set("Ts", -0.001) == ERROR
    assert s.errors()[-1] == "fmi3SetFloat64: parameter 'Ts' = -0.001 refused: must be > 0"
    assert s.step(0.0) == ERROR
    assert s.errors()[-1].startswith("fmi3DoStep refused: the instance is in the error state (fmi3SetFloat64: "
                                     "parameter 'Ts' = -0.001 refused") and s.errors()[-1].endswith(
        "call fmi3Reset or fmi3SetFMUState")
    s.dll.fmi3Reset(s.c)
    assert s.set("mode", 1, fn="Int32") == ERROR
    assert s.errors()[-1] == "fmi3SetInt32: value reference 0 is the Enumeration 'mode', not a Int32"
    s.dll.fmi3Reset(s.c)
    assert s.set("mode", 9) == ERROR
    assert s.errors()[-1] == "fmi3SetInt64: parameter 'mode' = 9 refused: above the maximum 3"
    s.dll.fmi3Reset(s.c)
    assert s.init()[-2:] == [0, 0] and s.step(0.0, 2 * H) == ERROR
    assert s.errors()[-1] == ("fmi3DoStep(t=0.0, h=0.002): the step size h = 0.002 differs from the sampling period "
                              "Ts = 0.001")
    p = make("ExoKneeIdealC", "p")
    assert p.get("theta")[0] == ERROR
    assert p.errors()[-1] == ("fmi3GetFloat64: output 'theta' has no value in the state Instantiated (outputs are "
                              "defined from fmi3EnterInitializationMode on)")


@pytest.mark.parametrize("model", MODELS)
def test_fmi3_instantiation_refusals(model, unzipped):
    """A wrong instantiation token, event mode, required intermediate variables and the other
    interface types give NULL with the reason logged."""
    md = read_model_description(str(unzipped[model]))
    lib = ctypes.CDLL(str(unzipped[model] / "binaries" / "x86_64-linux" / f"{model}.so"))
    logs = []
    cb = fmi3LogMessageCallback(lambda env, status, cat, msg: logs.append((status, msg.decode())))
    inst = lib.fmi3InstantiateCoSimulation
    inst.restype = ctypes.c_void_p
    inst.argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_char_p, ctypes.c_bool, ctypes.c_bool,
                     ctypes.c_bool, ctypes.c_bool, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p,
                     fmi3LogMessageCallback, ctypes.c_void_p]
    token = md.guid.encode()
    one = (ctypes.c_uint32 * 1)(0)
    for args, text in (((b"x", b"wrong", None, False, True, False, False, None, 0), "does not match"),
                       ((b"x", token, None, False, True, True, False, None, 0), "hasEventMode = false"),
                       ((b"x", token, None, False, True, False, False, one, 1), "providesIntermediateUpdate"),
                       ((b"", token, None, False, True, False, False, None, 0), "instance name is missing")):
        assert inst(*args, None, cb, None) is None
        assert logs[-1][0] == ERROR and text in logs[-1][1], logs[-1]
    lib.fmi3InstantiateModelExchange.restype = ctypes.c_void_p
    lib.fmi3InstantiateModelExchange.argtypes = inst.argtypes[:5] + [ctypes.c_void_p, fmi3LogMessageCallback]
    assert lib.fmi3InstantiateModelExchange(b"x", token, None, False, True, None, cb) is None
    assert "co-simulation FMU only" in logs[-1][1]
    c = inst(b"ok", token, None, False, True, False, True, None, 0, None, cb, None)  # early return allowed: fine
    assert c
    lib.fmi3FreeInstance.argtypes = [ctypes.c_void_p]
    lib.fmi3FreeInstance(c)


# --------------------------------------------------------------------------------------------
# stepping, states
# --------------------------------------------------------------------------------------------

def test_fmi3_step_outputs_and_time(make):
    s = make("ExoKneeIdealC")
    assert s.get("time") == (0, [0.0])  # the independent variable before initialisation: the start time
    assert s.init(tau=3.0)[-2:] == [0, 0]
    for k in range(5):
        assert s.step(k * H) == 0
        assert s.flags == [False, False, False] and s.last_time == (k + 1) * H  # no event, no end, no early return
        assert s.get("time") == (0, [(k + 1) * H])
    buf = (ctypes.c_double * 1)()
    assert s.dll.fmi3GetOutputDerivatives(s.c, s.vr("theta"), 0, (ctypes.c_int32 * 1)(1), buf, 0) == 0


def test_fmi3_failed_step_is_a_discard_that_ends_the_run(make):
    """A state that overflows (absurd but legal parameters) is a failed step: fmi3Discard with
    terminateSimulation = true and lastSuccessfulTime = t; fmi3Terminate stays legal."""
    p = make("ExoKneeIdealC")
    assert p.init(J_stance=1e-10, tau_max=1e308)[-2:] == [0, 0]
    assert p.set("tau", 1e308) == 0
    assert p.step(0.0) == 2 and p.flags == [False, True, False] and p.last_time == 0.0
    assert "non-finite state" in p.logs[-1][1]
    assert p.step(H) == ERROR and "the last step failed" in p.errors()[-1]
    assert p.errors()[-1].endswith("call fmi3SetFMUState, fmi3Terminate or fmi3Reset")
    assert p.dll.fmi3Terminate(p.c) == 0


@pytest.mark.parametrize("model", MODELS)
def test_fmi3_states_repeat_bit_for_bit(model, make, built):
    """fmi3Get/SetFMUState and fmi3Serialize/DeserializeFMUState: a restored run repeats bit for
    bit, in the same instance and in another; the serialized form is the FMI 2.0 build's (a state
    serialized by the FMI 2.0 FMU continues in the FMI 3.0 FMU), corrupt bytes are refused."""
    a = make(model, "a")
    assert a.init()[-2:] == [0, 0]
    for k in range(300):
        assert a.step(k * H) == 0
    state = a.fmu.getFMUState()
    blob = a.fmu.serializeFMUState(state)
    first = []
    for k in range(300, 600):
        assert a.step(k * H) == 0
        first.append(a.outputs()[1])
    a.fmu.setFMUState(state)
    again = []
    for k in range(300, 600):
        assert a.step(k * H) == 0
        again.append(a.outputs()[1])
    assert again == first
    a.fmu.freeFMUState(state)
    b = make(model, "b")  # only instantiated
    b.fmu.setFMUState(b.fmu.deserializeFMUState(blob))
    other = []
    for k in range(300, 600):
        assert b.step(k * H) == 0
        other.append(b.outputs()[1])
    assert other == first
    # the FMI 2.0 FMU's serialized state, at the same point, is the same bytes and continues here
    md2 = read_model_description(str(built[2, model]))
    f2 = FMU2Slave(guid=md2.guid, unzipDirectory=_unzip(built[2, model], Path(a.fmu.unzipDirectory).parent),
                   modelIdentifier=model, instanceName="f2")
    f2.instantiate()
    f2.setupExperiment(startTime=0.0)
    f2.enterInitializationMode()
    f2.exitInitializationMode()
    for k in range(300):
        f2.doStep(k * H, H)
    blob2 = f2.serializeFMUstate(f2.getFMUstate())
    f2.terminate()
    f2.freeInstance()
    assert blob2 == blob
    # corrupt bytes: one flipped bit, a short blob
    c = _with_helpers(make(model, "c"))
    bad = bytearray(blob)
    bad[-9] ^= 4
    st = c.dll.fmi3DeserializeFMUState(c.c, (ctypes.c_uint8 * len(bad)).from_buffer(bad), len(bad),
                                       ctypes.byref(ctypes.c_void_p()))
    assert st == ERROR and "checksum" in c.errors()[-1]
    c.dll.fmi3Reset(c.c)
    short = (ctypes.c_uint8 * 10)(*blob[:10])
    assert c.dll.fmi3DeserializeFMUState(c.c, short, 10, ctypes.byref(ctypes.c_void_p())) == ERROR


def _unzip(fmu: Path, base: Path) -> str:
    d = base / f"{fmu.stem}_fmi2_states"
    if not d.exists():
        with zipfile.ZipFile(fmu) as zf:
            zf.extractall(d)
    return str(d)


def test_fmi3_state_of_another_model_is_refused(make):
    a, b = make("ExoKneeIdealC", "a"), make("GaitPatternC", "b")
    blob = a.fmu.serializeFMUState(a.fmu.getFMUState())
    st = b.dll.fmi3DeserializeFMUState(b.c, (ctypes.c_uint8 * len(blob))(*blob), len(blob),
                                       ctypes.byref(ctypes.c_void_p()))
    assert st == ERROR and "the state belongs to the model 'ExoKneeIdealC', not to 'GaitPatternC'" in b.errors()[-1]


# --------------------------------------------------------------------------------------------
# fuzzing
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("wide", [False, True])
@pytest.mark.parametrize("model", MODELS)
def test_fmi3_random_call_sequences(model, wide, built):
    """Random FMI 3.0 call sequences (tests/fmi3_fuzz.py): no fmi3Fatal, no crash, no call over
    5 s, no non-finite Float64 answered fmi3OK; ordinary work done and errors refused."""
    args = ["14", "30", "60", "--wide"] if wide else ["20261222", "40", "60"]
    proc = subprocess.run([sys.executable, str(FUZZER), str(built[3, model]), *args], capture_output=True, text=True,
                          timeout=600)
    last = (proc.stdout.strip().splitlines() or [""])[-1]
    assert proc.returncode == 0, f"exit {proc.returncode}: {last}\n{proc.stderr[-3000:]}"
    assert last.startswith("FUZZ OK"), last
    counts = dict(item.split(":") for item in last.split()[2:])
    assert int(counts.get("0", 0)) > 300 and int(counts.get("3", 0)) > 300, counts
    assert "4" not in counts


def test_without_mingw_the_build_is_linux64_only_and_says_so(tmp_path, monkeypatch, caplog):
    monkeypatch.setattr(native, "find_mingw", lambda: None)
    with caplog.at_level(logging.WARNING, logger="gacpp.fmu.native"):
        fmu = native.build_native(native.native_spec("ExoKneeIdealC"), tmp_path, fmi_version=3)
    names = zipfile.ZipFile(fmu).namelist()
    assert "binaries/x86_64-linux/ExoKneeIdealC.so" in names and not any("windows" in n for n in names)
    assert any("no win64 binary" in r.getMessage() and "x86_64-w64-mingw32-gcc" in r.getMessage()
               for r in caplog.records)


def test_fmi3_build_is_reproducible(built, tmp_path):
    """Two builds of the same sources are byte-identical, win64 DLLs included (no link time stamp)."""
    again = native.build_native(native.native_spec("ExoKneeIdealC"), tmp_path, fmi_version=3)
    assert again.read_bytes() == built[3, "ExoKneeIdealC"].read_bytes()
