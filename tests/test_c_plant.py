"""The plant FMU that is not made with Python: ExoKneeIdealC (fmu_src/native/ExoKneeIdealC/, gacpp/fmu/native.py).

It is the ``ideal`` scenario of the knee plant written in C (ETDRK4 with the damping as the
exact linear part, 16 sub-steps per ms).  These tests build it with the machine's C compiler, check it like any
FMU offered for the plant role, run the walking loop with it through the unchanged orchestrator
(only the ``fmus`` override) and compare with the Python plant's loop, and exercise its own FMI
state machine through fmpy's FMU2Slave.
"""

from __future__ import annotations

import ctypes
import json
import logging
import math
import shutil
import subprocess
import sys
import zipfile
from ctypes import byref
from pathlib import Path

import fmpy
import numpy as np
import pytest
from fmpy import calloc, free, read_model_description
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2FMUstate,
    fmi2Terminated,
)
from fmpy.validation import validate_fmu
from scipy.integrate import solve_ivp

from gacpp.cosim.fmu_engine import run_cosimulation
from gacpp.fmu import native as cplant
from gacpp.fmu.builder import FmuBuildError
from gacpp.plants import KneePlantConfig

pytestmark = [pytest.mark.integration,
              pytest.mark.skipif(cplant.find_c_compiler() is None, reason="no C compiler (cc/gcc) on PATH")]

IDEAL = cplant.native_spec("ExoKneeIdealC")
H = 1e-3
DURATION = 3.0  # stance, swing from 1 s, stance again from 2 s
SETS = ["controller.allowance=dc"]


@pytest.fixture(scope="module")
def c_fmu(tmp_path_factory) -> Path:
    fmu = cplant.build_native(IDEAL, tmp_path_factory.mktemp("cplant"))
    assert fmu is not None
    return fmu


@pytest.fixture(scope="module")
def unzipped(c_fmu, tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("cplant_unzipped")
    with zipfile.ZipFile(c_fmu) as zf:
        zf.extractall(d)
    return d


@pytest.fixture(scope="module")
def loops(c_fmu, project_fmus):
    """The walking loop with the C plant and with the Python plant (ideal scenario)."""
    roles = {"controller": project_fmus["GacppController"], "pattern": project_fmus["GaitPattern"]}
    py = run_cosimulation(mode="gacpp", scenario="ideal", duration=DURATION, sets=SETS,
                          fmus={**roles, "plant": project_fmus["ExoKneePlant"]})
    c = run_cosimulation(mode="gacpp", scenario="ideal", duration=DURATION, sets=SETS,
                         fmus={**roles, "plant": c_fmu})
    return py, c


class Plant:
    """One ExoKneeIdealC instance through fmpy's FMU2Slave, every status returned (no exception),
    log messages captured by a plain ctypes callback."""

    def __init__(self, unzip: Path, name: str = "p", logging_on: bool = True, guid: str | None = None,
                 instantiate: bool = True):
        self.md = read_model_description(str(unzip))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.logs: list[tuple[int, str, str]] = []

        def log(env, instance, status, category, message):
            self.logs.append((status, (category or b"").decode(), message.decode().replace("%%", "%")))

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(log)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self._keep = (cb, log)
        self.fmu = FMU2Slave(guid=guid or self.md.guid, unzipDirectory=str(unzip),
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        self.logging_on = logging_on
        self.c = None
        if instantiate:
            self.instantiate()

    def instantiate(self):
        self.fmu.instantiate(callbacks=self._keep[0], loggingOn=self.logging_on)
        self.dll, self.c = self.fmu.dll, self.fmu.component

    # raw calls: return the status
    def set_real(self, name, value):
        return self.dll.fmi2SetReal(self.c, (ctypes.c_uint * 1)(self.vr[name]), 1, (ctypes.c_double * 1)(value))

    def set_bool(self, name, value):
        return self.dll.fmi2SetBoolean(self.c, (ctypes.c_uint * 1)(self.vr[name]), 1, (ctypes.c_int * 1)(int(value)))

    def get_real(self, *names):
        buf = (ctypes.c_double * len(names))()
        st = self.dll.fmi2GetReal(self.c, (ctypes.c_uint * len(names))(*[self.vr[n] for n in names]), len(names), buf)
        return st, list(buf)

    def do_step(self, t, h):
        return self.dll.fmi2DoStep(self.c, ctypes.c_double(t), ctypes.c_double(h), 1)

    def setup(self, stop=None):
        return self.dll.fmi2SetupExperiment(self.c, 0, ctypes.c_double(0.0), ctypes.c_double(0.0),
                                            int(stop is not None), ctypes.c_double(stop or 0.0))

    def init(self, stop=None, **params):
        assert self.setup(stop) == 0
        for k, v in params.items():
            assert self.set_real(k, v) == 0
        assert self.dll.fmi2EnterInitializationMode(self.c) == 0
        assert self.dll.fmi2ExitInitializationMode(self.c) == 0

    def run(self, n, k0=0, h=H):
        """Closed loop with a PD law (stable in both phases); stance switches every 150 steps."""
        out = []
        for k in range(k0, k0 + n):
            st, (th, om) = self.get_real("theta", "omega")
            assert st == 0
            assert self.set_real("tau", -600.0 * (th - 0.3) - 0.6 * om - 20.0 * math.sin(0.01 * k)) == 0
            assert self.set_bool("stance", (k // 150) % 2 == 0) == 0
            assert self.do_step(k * h, h) == 0, self.logs
            out.append(tuple(self.get_real("theta", "omega")[1]))
        return out

    def errors(self):
        return [m for s, _, m in self.logs if s >= 2]

    def close(self):
        if self.c is not None:
            self.fmu.freeInstance()
            self.c = None
        else:
            self.fmu.freeLibrary()


@pytest.fixture
def plant(unzipped):
    made = []

    def factory(name="p", **kw):
        p = Plant(unzipped, name, **kw)
        made.append(p)
        return p

    yield factory
    for p in made:
        p.close()


# --------------------------------------------------------------------------------------------
# the FMU as a file
# --------------------------------------------------------------------------------------------

def test_validates_and_is_a_source_fmu(c_fmu, unzipped):
    assert validate_fmu(str(c_fmu)) == []
    names = set(zipfile.ZipFile(c_fmu).namelist())
    assert {"modelDescription.xml", "binaries/linux64/ExoKneeIdealC.so", "sources/exoknee_ideal.c",
            "documentation/index.html"} <= names
    assert not any(n.endswith(".h") for n in names)  # the FMI headers are the importer's
    md = read_model_description(str(c_fmu))
    assert md.modelName == "ExoKneeIdealC" and md.coSimulation.modelIdentifier == "ExoKneeIdealC"
    assert md.modelExchange is None
    assert md.buildConfigurations[0].sourceFileSets[0].sourceFiles == ["exoknee_ideal.c"]
    source = (unzipped / "sources" / "exoknee_ideal.c").read_text()
    assert f'#define EXOKNEE_GUID "{md.guid}"' in source and "@GUID@" not in source
    binary = (unzipped / "binaries" / "linux64" / "ExoKneeIdealC.so").read_bytes()
    assert b"Py_" not in binary and md.guid.encode() in binary
    # units, descriptions, DefaultExperiment, InitialUnknowns
    units = {u.name for u in md.unitDefinitions}
    for v in md.modelVariables:
        assert v.description, v.name
        if v.type == "Real":
            assert v.unit in units, v.name
    assert float(md.defaultExperiment.stepSize) == H
    assert [u.variable.name for u in md.initialUnknowns] == ["theta", "omega"]
    assert [u.variable.name for u in md.outputs] == ["theta", "omega"]
    headers = Path(fmpy.__file__).parent / "c-code"
    assert (headers / "fmi2Functions.h").is_file()
    repo_c_plant = cplant.model_dir(IDEAL)
    assert not list(repo_c_plant.glob("fmi2*.h"))  # never copied into the repository


def test_parameters_match_the_python_plant_ideal_scenario(unzipped):
    cfg = KneePlantConfig()
    md = read_model_description(str(unzipped))
    params = {v.name: v for v in md.modelVariables if v.causality == "parameter"}
    assert list(params) == ["J_stance", "B_stance", "m_stance", "l_stance", "J_swing", "B_swing", "m_swing",
                            "l_swing", "g", "tau_max", "theta0", "omega0"]
    for name, v in params.items():
        assert float(v.start) == getattr(cfg, name), name
    py = {"J_stance": "kg.m2", "B_stance": "N.m.s/rad", "m_stance": "kg", "l_stance": "m", "g": "m/s2",
          "tau_max": "N.m", "theta0": "rad", "omega0": "rad/s"}
    for name, unit in py.items():
        assert params[name].unit == unit


def test_xml_start_values_agree_with_the_binary(plant):
    p = plant()
    for v in p.md.modelVariables:
        if v.causality in ("parameter", "input") and v.type == "Real":
            st, (value,) = p.get_real(v.name)
            assert st == 0 and value == float(v.start), v.name
    buf = (ctypes.c_int * 1)()
    assert p.dll.fmi2GetBoolean(p.c, (ctypes.c_uint * 1)(p.vr["stance"]), 1, buf) == 0 and buf[0] == 1
    p.init()
    starts = {v.name: v.start for v in p.md.modelVariables}
    assert p.get_real("theta", "omega") == (0, [float(starts["theta0"]), float(starts["omega0"])])


def test_build_is_reproducible(c_fmu, tmp_path):
    again = cplant.build_native(IDEAL, tmp_path)
    assert again.read_bytes() == c_fmu.read_bytes()


def test_no_compiler_means_skip(tmp_path, monkeypatch, caplog):
    monkeypatch.setattr(cplant, "find_c_compiler", lambda: None)
    with caplog.at_level(logging.WARNING, logger="gacpp.fmu.native"):
        assert cplant.build_native(IDEAL, tmp_path / "out") is None
    assert any("no C compiler" in r.getMessage() and "ExoKneeIdealC.fmu" in r.getMessage() for r in caplog.records)
    assert not (tmp_path / "out").exists()


def test_compile_error_is_a_build_error(tmp_path):
    bad = tmp_path / "src"
    bad.mkdir()
    shutil.copy(cplant.model_dir(IDEAL) / cplant.TEMPLATE_NAME, bad)
    (bad / IDEAL.source).write_text('#define EXOKNEE_GUID "@GUID@"\nthis is not C;\n')
    with pytest.raises(FmuBuildError, match="could not be compiled"):
        cplant.build_native(IDEAL, tmp_path / "out", source_dir=bad)
    assert not list((tmp_path / "out").glob("*"))


def test_sources_compile_by_themselves(c_fmu, unzipped, tmp_path, plant):
    """The source FMU's sources/ alone (with fmpy's FMI 2.0 headers) build a binary that behaves
    exactly like the shipped one."""
    headers = Path(fmpy.__file__).parent / "c-code"
    cc = cplant.find_c_compiler()
    work = tmp_path / "fmu"
    shutil.copytree(unzipped, work)
    so = work / "binaries" / "linux64" / "ExoKneeIdealC.so"
    so.unlink()
    subprocess.run([cc, *cplant.compile_flags(), "-I", str(headers), str(work / "sources" / "exoknee_ideal.c"),
                    "-o", str(so), "-lm"], check=True, capture_output=True, timeout=120)
    a, b = plant("shipped"), Plant(work, "rebuilt")
    try:
        a.init()
        b.init()
        assert a.run(300) == b.run(300)
    finally:
        b.close()


def test_gacpp_check_role_plant_all_ok(c_fmu):
    """``gacpp check --role plant``: every check ok, none a warning (no embedded Python)."""
    proc = subprocess.run([sys.executable, "-m", "gacpp.cli", "check", "--role", "plant", "--json", str(c_fmu)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    checks = json.loads(proc.stdout)
    assert [c["name"] for c in checks] == ["model-description", "binary", "sequence", "illegal-calls",
                                           "finite-outputs", "role", "host"]
    assert all(c["ok"] and not c["warning"] for c in checks), checks


# --------------------------------------------------------------------------------------------
# the walking loop: the C plant in place of the Python plant
# --------------------------------------------------------------------------------------------

def test_walking_loop_matches_the_python_plant(loops):
    """Measured here: |theta| 1.4e-11 rad, |omega| 1.1e-8 rad/s, |tau| 6.5e-8 N m over 3 s.  The
    difference is the Python plant's integration error (ETDRK4 with one step per ms; the next
    test measures the C plant's own, 40-70 times smaller)."""
    py, c = loops
    assert c.summary["stable"] and py.summary["stable"] and not c.summary.get("error")
    assert len(c.data["time"]) == len(py.data["time"]) == round(DURATION / H)
    assert c.config["fmus"]["plant"].endswith("ExoKneeIdealC.fmu")
    assert np.array_equal(c.data["stance"], py.data["stance"]) and c.data["stance"].min() == 0
    assert np.max(np.abs(c.data["theta"] - py.data["theta"])) < 2e-10
    assert np.max(np.abs(c.data["omega"] - py.data["omega"])) < 1e-7
    assert np.max(np.abs(c.data["tau"] - py.data["tau"])) < 1e-6
    assert np.array_equal(c.data["theta_ref"], py.data["theta_ref"])
    assert "theta_true" in py.data and "theta_true" not in c.data  # only the C FMU's outputs are recorded


def test_c_plant_accuracy_against_dop853(loops):
    """The loop's held commands replayed through DOP853 (rtol 2.2e-14): the C plant's error over
    3 s is 4.9e-12 rad and 1.9e-10 rad/s (the Python plant: 3.6e-10 rad, 7.4e-9 rad/s)."""

    cfg = KneePlantConfig()
    _, c = loops
    d = c.data
    x = np.array([cfg.theta0, cfg.omega0])
    assert (d["theta"][0], d["omega"][0]) == tuple(x)
    err = np.zeros(2)
    for k in range(len(d["time"]) - 1):
        if d["stance"][k]:
            J, B, K = cfg.J_stance, cfg.B_stance, cfg.m_stance * cfg.g * cfg.l_stance
        else:
            J, B, K = cfg.J_swing, cfg.B_swing, -cfg.m_swing * cfg.g * cfg.l_swing
        u = min(cfg.tau_max, max(-cfg.tau_max, d["tau"][k]))
        x = solve_ivp(lambda t, y: (y[1], (u + K * math.sin(y[0]) - B * y[1]) / J), (0.0, H), x,
                      method="DOP853", rtol=2.3e-14, atol=1e-15).y[:, -1]
        err = np.maximum(err, np.abs(x - (d["theta"][k + 1], d["omega"][k + 1])))
    assert err[0] < 2e-11 and err[1] < 2e-9, err


def test_saturation_is_exact(plant):
    a, b = plant("a"), plant("b")
    a.init()
    b.init()
    for k in range(50):
        assert a.set_real("tau", 1e6 if k % 2 else -1e6) == 0
        assert b.set_real("tau", 115.0 if k % 2 else -115.0) == 0
        assert a.do_step(k * H, H) == 0 and b.do_step(k * H, H) == 0
    assert a.get_real("theta", "omega") == b.get_real("theta", "omega")


# --------------------------------------------------------------------------------------------
# the FMI state machine
# --------------------------------------------------------------------------------------------

def _init(p):
    p.init()


def _init_step(p):
    p.init()
    assert p.do_step(0.0, H) == 0


ILLEGAL = {
    # name: (legal preparation, the illegal call (returns its status), text of the logged reason)
    "get an output before initialisation": (
        lambda p: None, lambda p: p.get_real("theta")[0],
        "fmi2GetReal: output 'theta' has no value in the state instantiated"),
    "get an unknown value reference": (
        _init, lambda p: p.dll.fmi2GetReal(p.c, (ctypes.c_uint * 1)(99), 1, (ctypes.c_double * 1)()),
        "unknown value reference 99"),
    "get with the wrong type": (
        _init, lambda p: p.dll.fmi2GetReal(p.c, (ctypes.c_uint * 1)(p.vr["stance"]), 1, (ctypes.c_double * 1)()),
        "value reference 13 is the Boolean 'stance', not a Real"),
    "NULL array": (
        _init, lambda p: p.dll.fmi2GetReal(p.c, None, 1, None), "nvr = 1 but a NULL array was passed"),
    "set an output": (
        _init, lambda p: p.set_real("theta", 1.5), "fmi2SetReal: output 'theta' cannot be set (value 1.5 refused)"),
    "NaN input": (
        _init, lambda p: p.set_real("tau", float("nan")),
        "fmi2SetReal: input 'tau' = nan refused: the value is not finite"),
    "infinite input": (
        _init, lambda p: p.set_real("tau", float("-inf")), "input 'tau' = -inf refused: the value is not finite"),
    "Boolean neither true nor false": (
        _init, lambda p: p.dll.fmi2SetBoolean(p.c, (ctypes.c_uint * 1)(p.vr["stance"]), 1, (ctypes.c_int * 1)(7)),
        "input 'stance' = 7 refused"),
    "negative inertia": (
        lambda p: None, lambda p: p.set_real("J_stance", -1.0), "parameter 'J_stance' = -1.0 refused: it must be > 0"),
    "NaN parameter": (
        lambda p: None, lambda p: p.set_real("g", float("nan")),
        "parameter 'g' = nan refused: the value is not finite"),
    "zero torque limit": (
        lambda p: None, lambda p: p.set_real("tau_max", 0.0), "parameter 'tau_max' = 0.0 refused: it must be > 0"),
    "fixed parameter after initialisation": (
        _init, lambda p: p.set_real("B_swing", 5.0),
        "fixed parameter 'B_swing' cannot be set in the state stepComplete (value 5.0 refused"),
    "doStep before initialisation": (
        lambda p: None, lambda p: p.do_step(0.0, H), "fmi2DoStep is not allowed in the state instantiated"),
    "doStep with h = 0": (
        _init, lambda p: p.do_step(0.0, 0.0), "fmi2DoStep(t=0.0, h=0.0): the step size h = 0.0 must be > 0"),
    "doStep with h < 0": (
        _init, lambda p: p.do_step(0.0, -H), "the step size h = -0.001 must be > 0"),
    "doStep with NaN h": (
        _init, lambda p: p.do_step(0.0, float("nan")), "t and h must be finite"),
    "doStep with a gap": (
        _init_step, lambda p: p.do_step(5 * H, H),
        "the communication point t = 0.005 does not continue the last one (expected t = 0.001)"),
    "doStep past the stop time": (
        lambda p: (p.init(stop=2 * H), p.do_step(0.0, H), p.do_step(H, H)), lambda p: p.do_step(2 * H, H),
        "t + h is past the stop time 0.002"),
    "doStep after terminate": (
        lambda p: (_init_step(p), p.dll.fmi2Terminate(p.c)), lambda p: p.do_step(H, H),
        "fmi2DoStep is not allowed in the state terminated"),
    "set an input after terminate": (
        lambda p: (_init_step(p), p.dll.fmi2Terminate(p.c)), lambda p: p.set_real("tau", 1.0),
        "input 'tau' cannot be set in the state terminated"),
    "exitInitializationMode out of order": (
        lambda p: None, lambda p: p.dll.fmi2ExitInitializationMode(p.c),
        "fmi2ExitInitializationMode is not allowed in the state instantiated"),
    "setupExperiment twice": (
        _init, lambda p: p.setup(), "fmi2SetupExperiment is not allowed in the state stepComplete"),
    "terminate before initialisation": (
        lambda p: None, lambda p: p.dll.fmi2Terminate(p.c), "fmi2Terminate is not allowed in the state instantiated"),
    "unknown log category": (
        lambda p: None, lambda p: p.dll.fmi2SetDebugLogging(p.c, 1, 1, (ctypes.c_char_p * 1)(b"verbose")),
        "unknown log category 'verbose'"),
}


@pytest.mark.parametrize("case", list(ILLEGAL))
def test_illegal_call_is_an_error_with_the_reason(plant, case):
    prepare, illegal, text = ILLEGAL[case]
    p = plant()
    prepare(p)
    assert p.errors() == []
    assert illegal(p) == 3  # fmi2Error
    errors = p.errors()
    assert len(errors) == 1 and text in errors[0], p.logs
    assert p.logs[-1][1] == "logStatusError"
    # the error state is sticky: everything that changes something is refused, naming the reason
    assert p.do_step(0.0, H) == 3 and p.set_real("tau", 0.0) == 3
    assert text in p.errors()[-1] and "error state" in p.errors()[-1]
    assert p.dll.fmi2Reset(p.c) == 0  # reset leaves it: the instance is as new
    p.init()
    assert p.do_step(0.0, H) == 0


def test_refused_value_keeps_the_old_one(plant):
    p = plant()
    p.init()
    assert p.set_real("tau", 12.5) == 0
    assert p.set_real("tau", float("nan")) == 3
    assert p.get_real("tau") == (0, [12.5])


def test_setup_experiment_is_optional_with_a_warning(plant):
    p = plant()
    assert p.dll.fmi2EnterInitializationMode(p.c) == 1  # fmi2Warning
    assert "startTime = 0 assumed" in p.logs[-1][2] and p.logs[-1][:2] == (1, "logStatusWarning")
    assert p.get_real("theta") == (0, [math.radians(5.0)])
    assert p.dll.fmi2ExitInitializationMode(p.c) == 0 and p.do_step(0.0, H) == 0


def test_initial_outputs_follow_parameters_set_in_initialization_mode(plant):
    p = plant()
    assert p.setup() == 0 and p.dll.fmi2EnterInitializationMode(p.c) == 0
    assert p.set_real("theta0", 0.25) == 0 and p.set_real("omega0", -1.0) == 0
    assert p.get_real("theta", "omega") == (0, [0.25, -1.0])
    assert p.dll.fmi2ExitInitializationMode(p.c) == 0
    assert p.get_real("theta", "omega") == (0, [0.25, -1.0])


def test_failed_step_is_a_discard(plant):
    """A state that overflows (absurd but legal parameters) is a failed step, not garbage."""
    p = plant()
    p.init(J_stance=1e-10, tau_max=1e308)  # tau / J overflows
    assert p.set_real("tau", 1e308) == 0
    before = p.get_real("theta", "omega")
    assert p.do_step(0.0, H) == 2  # fmi2Discard
    assert "non-finite state" in p.logs[-1][2] and p.logs[-1][:2] == (2, "logStatusDiscard")
    assert p.get_real("theta", "omega") == before  # the outputs keep the values at t
    flag = ctypes.c_int()
    assert p.dll.fmi2GetBooleanStatus(p.c, fmi2Terminated, byref(flag)) == 0 and flag.value == 1
    assert p.do_step(H, H) == 3 and "the last step failed" in p.errors()[-1]
    assert p.dll.fmi2Terminate(p.c) == 0


def test_step_too_long_is_refused(plant):
    """At most 1e6 sub-steps per doStep (a bounded call: 1e8 took 10 s): 62.5 s with the defaults."""
    p = plant()
    p.init()
    assert p.do_step(0.0, 100.0) == 3
    assert "too long for the integrator (more than 1e6 sub-steps)" in p.errors()[-1]
    assert "the longest step for these parameters is 62.5 s" in p.errors()[-1], p.errors()
    q = plant("q")
    q.init()
    assert q.do_step(0.0, 60.0) == 0 and q.errors() == []


def test_wrong_guid_and_model_exchange_are_refused(unzipped, plant):
    p = plant("g", guid="00000000-0000-0000-0000-000000000001", instantiate=False)
    with pytest.raises(Exception, match="Failed to instantiate"):
        p.instantiate()
    assert "does not match this FMU's" in p.logs[-1][2]
    q = plant("me", instantiate=False)
    comp = q.fmu.fmi2Instantiate(b"me", 0, q.md.guid.encode(), unzipped.joinpath("resources").as_uri().encode(),
                                 byref(q._keep[0]), 0, 1)
    assert comp is None and "co-simulation FMU only" in q.logs[-1][2]


def test_logging_off_and_categories(plant):
    off = plant("off", logging_on=False)
    off.init()
    assert off.set_real("tau", float("nan")) == 3 and off.logs == []  # statuses stay right
    p = plant()
    assert p.dll.fmi2SetDebugLogging(p.c, 0, 0, None) == 0
    assert p.set_real("J_swing", 0.0) == 3 and p.logs == []
    assert p.dll.fmi2Reset(p.c) == 0
    assert p.dll.fmi2SetDebugLogging(p.c, 1, 1, (ctypes.c_char_p * 1)(b"logStatusWarning")) == 0
    assert p.dll.fmi2EnterInitializationMode(p.c) == 1  # the warning is logged ...
    assert p.set_real("theta", 0.0) == 3  # ... this error is not
    assert [(s, cat) for s, cat, _ in p.logs] == [(1, "logStatusWarning")]


def test_get_set_serialize_state_and_reset(plant):
    a = plant("a")
    a.init()
    a.run(100)
    state = a.fmu.getFMUstate()
    first = a.run(200, k0=100)
    assert a.do_step(7.0, H) == 3  # into the error state ...
    a.fmu.setFMUstate(state)  # ... and out of it
    assert a.run(200, k0=100) == first  # bit for bit
    blob = a.fmu.serializeFMUstate(state)
    a.fmu.freeFMUstate(state)
    assert state.value is None
    b = plant("b")  # only instantiated
    restored = b.fmu.deSerializeFMUstate(blob)
    b.fmu.setFMUstate(restored)
    b.fmu.freeFMUstate(restored)
    assert b.run(200, k0=100) == first
    # a corrupted or foreign blob is refused and nothing changes
    bad = bytearray(blob)
    bad[0] ^= 0xFF
    out = fmi2FMUstate()
    c = plant("c")
    buf = (ctypes.c_char * len(bad)).from_buffer(bad)
    assert c.dll.fmi2DeSerializeFMUstate(c.c, buf, len(bad), byref(out)) == 3 and out.value is None
    assert "not a serialized state of this FMU" in c.errors()[-1]
    inside = bytearray(blob)
    inside[100] ^= 0x01  # one bit of a parameter value
    buf = (ctypes.c_char * len(inside)).from_buffer(inside)
    assert c.dll.fmi2DeSerializeFMUstate(c.c, buf, len(inside), byref(out)) == 3 and out.value is None
    assert "the checksum does not match" in c.logs[-1][2]
    assert c.dll.fmi2DeSerializeFMUstate(c.c, (ctypes.c_char * 8)(), 8, byref(out)) == 3
    # reset = a fresh instance
    a.fmu.reset()
    assert a.get_real("J_stance") == (0, [0.036548])
    a.init()
    fresh = plant("fresh")
    fresh.init()
    assert a.run(300) == fresh.run(300)


def test_get_state_reuses_the_given_state(plant):
    p = plant()
    p.init()
    state = fmi2FMUstate()
    assert p.dll.fmi2GetFMUstate(p.c, byref(state)) == 0
    first = state.value
    p.run(10)
    assert p.dll.fmi2GetFMUstate(p.c, byref(state)) == 0 and state.value == first
    after = p.run(10, k0=10)
    assert p.dll.fmi2SetFMUstate(p.c, state) == 0 and p.run(10, k0=10) == after
    assert p.dll.fmi2FreeFMUstate(p.c, byref(state)) == 0 and state.value is None
    assert p.dll.fmi2SetFMUstate(p.c, None) == 3


def test_two_instances_do_not_share_state(plant):
    a, b = plant("a"), plant("b")
    a.init(theta0=0.2)
    b.init()
    ra, rb = [], []
    for k in range(200):
        ra += a.run(1, k0=k)
        rb += b.run(1, k0=k)
    assert a.set_real("theta", 0.0) == 3 and b.do_step(200 * H, H) == 0  # one's error leaves the other alone
    sa, sb = plant("sa"), plant("sb")
    sa.init(theta0=0.2)
    sb.init()
    assert sa.run(200) == ra and sb.run(200) == rb


def test_variable_step_sizes_agree_with_fixed_steps(plant):
    """Steps of 0.5, 1 and 1.5 ms with the torque held over 1.5 ms blocks: equal to 1.5 ms steps to
    integration accuracy (the sub-step count follows h)."""
    a, b = plant("a"), plant("b")
    a.init()
    b.init()
    t_a = 0.0
    for k in range(100):
        tau = 30.0 * math.sin(0.05 * k)
        stance = (k // 40) % 2 == 0
        for p in (a, b):
            assert p.set_real("tau", tau) == 0 and p.set_bool("stance", stance) == 0
        assert b.do_step(k * 1.5e-3, 1.5e-3) == 0
        for h in (0.5e-3, 1e-3):
            assert a.do_step(t_a, h) == 0
            t_a += h
    ta, tb = a.get_real("theta", "omega")[1], b.get_real("theta", "omega")[1]
    assert abs(ta[0] - tb[0]) < 1e-11 and abs(ta[1] - tb[1]) < 1e-8
