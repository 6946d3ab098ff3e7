"""The third-party-style knee plants of tests/third_party/ are sound FMUs (tests/third_party/README.md).

They stand in for plants exported by Modelica tools; the master's tests use them. Here: each one
validates with fmpy, runs 1 s under fmpy's own ``simulate_fmu``, its binary agrees with its model
description, the styles are the same physics under other names, units, phase sources and step
rules, and the strict ones refuse illegal calls while the lenient one answers them with fmi2OK.
"""

from __future__ import annotations

import ctypes
import math
import shutil

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Model
from fmpy.validation import validate_fmu
from third_party.build import STYLES, build_all, build_plant

from gacpp.cosim.check import check_fmu
from gacpp.cosim.hosting import HostedFmu, extract_fmu, fmi2_callbacks, release_callbacks
from gacpp.cosim.roles import variable_unit
from gacpp.fmu import native
from plants.gait import GaitPattern

pytestmark = pytest.mark.skipif(native.find_c_compiler() is None, reason="no C compiler (cc/gcc) on PATH")

H = 1e-3
CS_STYLES = [s for s, spec in STYLES.items() if spec.cs]


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    return build_all(tmp_path_factory.mktemp("third_party"))


class Slave:
    """One co-simulation instance through the project's HostedFmu, variables by name."""

    def __init__(self, path, name="p"):
        self.md = read_model_description(str(path))
        self.unzip = extract_fmu(path)
        self.hosted = HostedFmu(self.md, self.unzip, name)
        self.f = self.hosted.fmu
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}

    def start(self, **params):
        self.f.setupExperiment(startTime=0.0)
        for name, value in params.items():
            (self.f.setBoolean if isinstance(value, bool) else self.f.setReal)([self.vr[name]], [value])
        self.f.enterInitializationMode()
        self.f.exitInitializationMode()
        return self

    def get(self, *names):
        return self.f.getReal([self.vr[n] for n in names])

    def close(self):
        self.hosted.free()
        shutil.rmtree(self.unzip, ignore_errors=True)


def _pd(theta, omega, t):
    """A plain PD law with gravity compensation that keeps the knee near 10 deg (a bounded run)."""
    stance = math.fmod(t, 2.0) < 1.0
    ref = math.radians(10.0 + 5.0 * math.sin(2 * math.pi * t))
    mgl = 70.5 * 9.81 * 0.457 if stance else -(11.0 * 9.81 * 0.237)
    return 400.0 * (ref - theta) - 8.0 * omega - mgl * math.sin(theta), stance


def _closed_loop(slave, n, names=("theta", "omega"), tau="tau", stance="stance", scale=1.0, out_scale=1.0):
    """Drive ``slave`` with the PD law for n steps; the (theta, omega) rows in rad, rad/s."""
    rows = []
    t = 0.0
    for k in range(n):
        th, om = (x * out_scale for x in slave.get(*names))
        rows.append((th, om))
        u, st = _pd(th, om, k * H)
        slave.f.setReal([slave.vr[tau]], [u * scale])
        if stance:
            slave.f.setBoolean([slave.vr[stance]], [st])
        slave.f.doStep(t, H)
        t = (k + 1) * H
    return np.array(rows)


# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("style", list(STYLES))
def test_each_fmu_validates_with_fmpy(fmus, style):
    assert validate_fmu(str(fmus[style])) == []
    md = read_model_description(str(fmus[style]))
    assert md.generationTool.startswith("kneeforge")
    assert (md.coSimulation is not None) == STYLES[style].cs
    assert (md.modelExchange is not None) == STYLES[style].me
    assert md.unitDefinitions and float(md.defaultExperiment.stepSize) == STYLES[style].step_size


@pytest.mark.parametrize("style", CS_STYLES)
def test_each_co_simulation_fmu_runs_one_second_under_fmpy(fmus, style):
    step = STYLES[style].step_size
    result = simulate_fmu(str(fmus[style]), fmi_type="CoSimulation", stop_time=1.0, output_interval=step)
    assert len(result) == round(1.0 / step) + 1
    for name in result.dtype.names:
        assert np.all(np.isfinite(result[name])), name


@pytest.mark.parametrize("style", ["MeKnee", "BothKnee"])
def test_model_exchange_fmus_run_one_second_under_fmpy_with_cvode(fmus, style):
    result = simulate_fmu(str(fmus[style]), fmi_type="ModelExchange", stop_time=1.0, output_interval=H)
    for name in result.dtype.names:
        assert np.all(np.isfinite(result[name])), name


def test_the_binary_agrees_with_the_model_description(fmus):
    """Every start value of the XML is what the binary holds, in initialization mode."""
    for style in CS_STYLES:
        s = Slave(fmus[style])
        try:
            s.f.setupExperiment(startTime=0.0)
            s.f.enterInitializationMode()
            for v in s.md.modelVariables:
                if v.start is None:
                    continue
                got = (s.f.getBoolean if v.type == "Boolean" else s.f.getReal)([v.valueReference])[0]
                want = v.start in ("true", "1") if v.type == "Boolean" else float(v.start)
                assert got == want, (style, v.name)
            s.f.exitInitializationMode()
        finally:
            s.close()


def test_contract_knee_is_the_project_s_ideal_plant(fmus, tmp_path):
    """The same torques into ContractKnee and ExoKneeIdealC give the same knee to 1e-8 rad."""
    ideal = native.build_native(native.native_spec("ExoKneeIdealC"), tmp_path)
    a, b = Slave(fmus["ContractKnee"]).start(), Slave(ideal).start()
    try:
        t = 0.0
        worst = 0.0
        for k in range(3000):
            th, om = a.get("theta", "omega")
            worst = max(worst, abs(th - b.get("theta")[0]))
            u, st = _pd(th, om, t)
            for s in (a, b):
                s.f.setReal([s.vr["tau"]], [u])
                s.f.setBoolean([s.vr["stance"]], [st])
                s.f.doStep(t, H)
            t = (k + 1) * H
        assert worst < 1e-8
    finally:
        a.close()
        b.close()


def test_component_deg_fixed_step_and_both_are_the_same_physics(fmus):
    n = 2500
    ref = _closed_loop(Slave(fmus["ContractKnee"]).start(), n)
    comp = _closed_loop(Slave(fmus["ComponentKnee"]).start(), n, ("inertia.phi", "inertia.w"), "torque.tau",
                        "phase.stance")
    both = _closed_loop(Slave(fmus["BothKnee"]).start(), n, ("inertia.phi", "inertia.w"), "torque.tau",
                        "phase.stance")
    deg = _closed_loop(Slave(fmus["DegKnee"]).start(), n, scale=1e-3, out_scale=math.pi / 180)
    assert np.array_equal(comp, ref) and np.array_equal(both, ref)
    assert np.max(np.abs(deg - ref)) < 1e-12 * 100  # the conversions round
    fixed = Slave(fmus["FixedStepKnee"]).start()
    rows, t = [], 0.0
    for k in range(n):
        th, om = fixed.get("theta", "omega")
        rows.append((th, om))
        u, st = _pd(th, om, k * H)
        fixed.f.setReal([fixed.vr["tau"]], [u])
        fixed.f.setBoolean([fixed.vr["stance"]], [st])
        fixed.f.doStep(t, H / 2)
        fixed.f.doStep(t + H / 2, H / 2)
        t = (k + 1) * H
    assert np.max(np.abs(np.array(rows) - ref)) < 1e-12


def test_component_knee_has_one_rad_output_and_two_rad_per_s_outputs(fmus):
    md = read_model_description(str(fmus["ComponentKnee"]))
    outputs = [v for v in md.modelVariables if v.causality == "output"]
    assert [v.name for v in outputs if variable_unit(v) == "rad"] == ["inertia.phi"]
    assert [v.name for v in outputs if variable_unit(v) == "rad/s"] == ["inertia.w", "damper.w_rel"]
    assert any(v.causality == "local" and variable_unit(v) == "rad" for v in md.modelVariables)  # damper.phi_rel


def test_no_stance_knee_follows_the_default_gait_schedule(fmus):
    """NoStanceKnee without a stance input equals ContractKnee fed the default pattern's phase."""
    pattern = GaitPattern()
    a, b = Slave(fmus["NoStanceKnee"]).start(), Slave(fmus["ContractKnee"]).start()
    try:
        t, phases = 0.0, set()
        for k in range(4200):  # two cycles and a bit
            th, om = a.get("theta", "omega")
            assert (th, om) == tuple(b.get("theta", "omega"))
            u = 300.0 * (math.radians(8.0) - th) - 6.0 * om
            stance = pattern.reference(t)[1]
            phases.add(stance)
            a.f.setReal([a.vr["tau"]], [u])
            b.f.setReal([b.vr["tau"]], [u])
            b.f.setBoolean([b.vr["stance"]], [stance])
            a.f.doStep(t, H)
            b.f.doStep(t, H)
            assert a.f.getBoolean([a.vr["gait.stance"]])[0] == stance
            t = (k + 1) * H
        assert phases == {True, False}
    finally:
        a.close()
        b.close()


# ------------------------------------------------------------------------------------------------
# calling sequence
# ------------------------------------------------------------------------------------------------
def _illegal_calls(s):
    """The role contract's illegal calls, each on a fresh instance: (what, status)."""
    out = []
    vr = s.vr["theta"]
    cases = [
        ("get before initialisation", lambda f: f.getReal([vr]), False),
        ("h = 0", lambda f: f.doStep(0.0, 0.0), True),
        ("h < 0", lambda f: f.doStep(0.0, -H), True),
        ("t does not continue", lambda f: (f.doStep(0.0, H), f.doStep(5 * H, H)), True),
        ("set on an output", lambda f: f.setReal([vr], [1.0]), True),
        ("doStep after terminate", lambda f: (f.doStep(0.0, H), f.terminate(), f.doStep(H, H)), True),
    ]
    for what, call, initialised in cases:
        f = s.new()
        if initialised:
            f.setupExperiment(startTime=0.0)
            f.enterInitializationMode()
            f.exitInitializationMode()
        try:
            call(f)
            out.append((what, 0))
        except FMICallException as exc:
            out.append((what, exc.status))
    return out


class _Factory:
    def __init__(self, path):
        self.md = read_model_description(str(path))
        self.unzip = extract_fmu(path)
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.made = []

    def new(self):
        self.made.append(HostedFmu(self.md, self.unzip, f"i{len(self.made)}"))
        return self.made[-1].fmu

    def close(self):
        for h in self.made:
            h.free()
        shutil.rmtree(self.unzip, ignore_errors=True)


@pytest.mark.parametrize("style,expected", [("ContractKnee", 3), ("LenientKnee", 0)])
def test_strict_fmus_refuse_illegal_calls_and_the_lenient_one_answers_ok(fmus, style, expected):
    factory = _Factory(fmus[style])
    try:
        results = _illegal_calls(factory)
        assert all(status == expected for _, status in results), results
        if expected:
            assert all("not allowed" in h.last_message() or "must be" in h.last_message()
                       or "does not continue" in h.last_message() or "not an input" in h.last_message()
                       for h in factory.made), [h.last_message() for h in factory.made]
    finally:
        factory.close()


def test_fixed_step_knee_refuses_other_steps_with_a_formatted_reason(fmus):
    s = Slave(fmus["FixedStepKnee"]).start()
    try:
        s.f.doStep(0.0, 5e-4)
        with pytest.raises(FMICallException) as exc:
            s.f.doStep(5e-4, 1e-3)
        assert exc.value.status == 3
        assert s.hosted.last_message() == "doStep: h = 0.001 s refused: the solver steps at 0.0005 s only"
    finally:
        s.close()


def test_model_exchange_knee_has_no_co_simulation_and_keeps_the_event_mode_rules(fmus):
    """MeKnee refuses a co-simulation instance and a stance set in continuous-time mode."""
    path = fmus["MeKnee"]
    md = read_model_description(str(path))
    unzip = extract_fmu(path)
    messages = []
    cb, key = fmi2_callbacks(lambda status, category, text: messages.append(text))
    fmu = FMU2Model(guid=md.guid, unzipDirectory=str(unzip), modelIdentifier="MeKnee", instanceName="me")
    try:
        fmu.instantiate(callbacks=cb)
        vr = {v.name: v.valueReference for v in md.modelVariables}
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        info = fmu.newDiscreteStates()
        assert info[4] and info[5] == pytest.approx(0.0125)  # the next sample
        fmu.enterContinuousTimeMode()
        with pytest.raises(FMICallException):
            fmu.setBoolean([vr["stance"]], [False])
        assert "set it in event mode" in messages[-1]
        fmu.freeInstance()
        cs_messages = []
        cb2, key2 = fmi2_callbacks(lambda status, category, text: cs_messages.append(text))
        lib = ctypes.CDLL(str(unzip / "binaries" / "linux64" / "MeKnee.so"))
        lib.fmi2Instantiate.restype = ctypes.c_void_p
        c = lib.fmi2Instantiate(b"cs", 1, md.guid.encode(), b"", ctypes.byref(cb2), 0, 1)
        assert c is None and "has no co-simulation interface" in cs_messages[-1]
        release_callbacks(key2)
    finally:
        release_callbacks(key)
        shutil.rmtree(unzip, ignore_errors=True)


def test_a_single_style_builds_alone(tmp_path):
    path = build_plant("DegKnee", tmp_path)
    assert path.name == "DegKnee.fmu" and validate_fmu(str(path)) == []
    with pytest.raises(ValueError, match="style must be one of"):
        build_plant("NoSuchKnee", tmp_path)


@pytest.mark.parametrize("style", ["ContractKnee", "FixedStepKnee", "LenientKnee"])
def test_gacpp_check_runs_them_like_any_fmu(fmus, style):
    """The runtime checks of ``gacpp check`` pass; the lenient plant's illegal calls answered OK
    are a warning, and a failure under --strict."""
    checks = {c.name: c for c in check_fmu(fmus[style])}
    for name in ("model-description", "binary", "sequence", "finite-outputs", "illegal-calls"):
        assert checks[name].ok, checks[name].line()
    assert checks["illegal-calls"].warning == (style == "LenientKnee"), checks["illegal-calls"].line()
    strict = {c.name: c for c in check_fmu(fmus[style], strict=True)}
    assert strict["illegal-calls"].ok == (style != "LenientKnee"), strict["illegal-calls"].line()
