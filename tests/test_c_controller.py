"""The controller FMU with no Python at run time: GacppControllerC (fmu_src/native, gacpp/fmu/native.py).

The Python design is the reference. These tests build the C FMUs with the machine's C compiler
(the session's ``build_all``) and check that the C controller has GacppController.fmu's contract,
designs the same filters (every coefficient, over a grid of parameters), closes the loop on the
ideal plant like the Python controller in every mode and switching, refuses what the Python FMU
refuses with the same reasons, keeps complete FMU states that refuse garbage, and runs in the
importers of the project's other FMUs (gacpp check, fmpy simulate, a C host, libcosim); and that
GaitPatternC equals plants.GaitPattern.
"""

from __future__ import annotations

import ctypes
import itertools
import json
import math
import os
import shutil
import struct
import subprocess
import sys
import zipfile
from ctypes import byref
from pathlib import Path

import numpy as np
import pytest

from gacpp.core.controller import CHOICES, ControllerConfig, GacppController, controller_design
from gacpp.core.filters import normalize
from gacpp.fmu import native

pytestmark = [pytest.mark.integration,
              pytest.mark.skipif(native.find_c_compiler() is None, reason="no C compiler (cc/gcc) on PATH")]

H = 1e-3
D = ControllerConfig()
FILTERS = ("q", "ff", "ff_preview", "f_theta", "f_u", "psi")  # the codes 0..5 of gacpp_controller_design


@pytest.fixture(scope="module")
def fmus(project_fmus):
    for name in ("GacppControllerC", "GaitPatternC", "ExoKneeIdealC"):
        assert name in project_fmus, f"build_all did not build {name}"
    return project_fmus


@pytest.fixture(scope="module")
def unzipped(fmus, tmp_path_factory):
    out = {}
    for name in ("GacppControllerC", "GacppController", "GaitPatternC", "ExoKneeIdealC"):
        d = tmp_path_factory.mktemp(name)
        with zipfile.ZipFile(fmus[name]) as zf:
            zf.extractall(d)
        out[name] = d
    return out


class Slave:
    """One instance through fmpy's FMU2Slave: raw calls return their status, log messages are
    captured by a plain ctypes callback."""

    def __init__(self, unzip: Path, name: str = "s", instantiate: bool = True):
        from fmpy import calloc, free, read_model_description
        from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)

        self.md = read_model_description(str(unzip))
        self.var = {v.name: v for v in self.md.modelVariables}
        self.logs: list[tuple[int, str]] = []

        def log(env, instance, status, category, message):
            self.logs.append((status, message.decode(errors="replace").replace("%%", "%")))

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(log)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self._keep = (cb, log)
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=str(unzip),
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        self.c = None
        if instantiate:
            self.fmu.instantiate(callbacks=cb, loggingOn=True)
            self.dll, self.c = self.fmu.dll, self.fmu.component

    def _vr(self, names):
        return (ctypes.c_uint * len(names))(*[self.var[n].valueReference for n in names])

    def set(self, name, value):
        t = self.var[name].type
        if t == "Real":
            return self.dll.fmi2SetReal(self.c, self._vr([name]), 1, (ctypes.c_double * 1)(value))
        fn = self.dll.fmi2SetInteger if t == "Integer" else self.dll.fmi2SetBoolean
        return fn(self.c, self._vr([name]), 1, (ctypes.c_int * 1)(int(value)))

    def get(self, *names):
        buf = (ctypes.c_double * len(names))()
        st = self.dll.fmi2GetReal(self.c, self._vr(names), len(names), buf)
        return st, list(buf)

    def do_step(self, t, h=H):
        return self.dll.fmi2DoStep(self.c, ctypes.c_double(t), ctypes.c_double(h), 1)

    def setup(self):
        return self.dll.fmi2SetupExperiment(self.c, 0, ctypes.c_double(0.0), ctypes.c_double(0.0), 0,
                                            ctypes.c_double(0.0))

    def init(self, **params):
        """setupExperiment, the parameters (codes or names of choices), enter/exit; the statuses."""
        out = [self.setup()]
        for k, v in params.items():
            out.append(self.set(k, CHOICES[k].index(v) if k in CHOICES and isinstance(v, str) else v))
        out.append(self.dll.fmi2EnterInitializationMode(self.c))
        out.append(self.dll.fmi2ExitInitializationMode(self.c))
        return out

    def errors(self):
        return [m for s, m in self.logs if s >= 2]

    def design(self, which: int, phase: int):
        fn = self.dll.gacpp_controller_design
        fn.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_int, ctypes.POINTER(ctypes.c_double),
                       ctypes.POINTER(ctypes.c_int), ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_int)]
        fn.restype = ctypes.c_int
        num, den = (ctypes.c_double * 16)(), (ctypes.c_double * 16)()
        nn, nd = ctypes.c_int(), ctypes.c_int()
        n = fn(self.c, which, phase, num, byref(nn), den, byref(nd))
        return n, tuple(num[:nn.value]), tuple(den[:nd.value])

    def close(self):
        if self.c is not None:
            self.fmu.freeInstance()
            self.c = None


@pytest.fixture
def make(unzipped):
    made = []

    def factory(model="GacppControllerC", name="s", **kw):
        s = Slave(unzipped[model], name, **kw)
        made.append(s)
        return s

    yield factory
    for s in made:
        s.close()


# --------------------------------------------------------------------------------------------
# the contract
# --------------------------------------------------------------------------------------------

def test_same_contract_as_the_python_controller_fmu(fmus):
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(fmus["GacppControllerC"])) == []
    c = read_model_description(str(fmus["GacppControllerC"]))
    p = read_model_description(str(fmus["GacppController"]))
    keys = ("name", "valueReference", "causality", "variability", "initial", "type", "unit", "start", "min", "max",
            "description")
    assert [[getattr(v, k) for k in keys] for v in c.modelVariables] == \
           [[getattr(v, k) for k in keys] for v in p.modelVariables]
    assert [(u.variable.name, [d.name for d in u.dependencies]) for u in c.outputs] == \
           [(u.variable.name, [d.name for d in u.dependencies]) for u in p.outputs]
    de_c, de_p = c.defaultExperiment, p.defaultExperiment
    assert (de_c.startTime, de_c.stopTime, de_c.stepSize) == (de_p.startTime, de_p.stopTime, de_p.stepSize)
    assert {u.name for u in c.unitDefinitions} == {u.name for u in p.unitDefinitions}
    assert c.coSimulation.canHandleVariableCommunicationStepSize is False
    assert c.coSimulation.needsExecutionTool is False and c.modelExchange is None
    assert c.buildConfigurations[0].sourceFileSets[0].sourceFiles == ["gacpp_controller.c"]
    # the defaults are ControllerConfig's
    starts = {v.name: v.start for v in c.modelVariables if v.causality == "parameter"}
    for name, value in D.to_dict().items():
        want = CHOICES[name].index(value) if name in CHOICES else value
        assert type(want)(starts[name] if not isinstance(want, bool) else starts[name] == "true") == want, name
    names = set(zipfile.ZipFile(fmus["GacppControllerC"]).namelist())
    assert not any(n.startswith("resources/") for n in names) and "sources/gacpp_controller.c" in names
    binary = zipfile.ZipFile(fmus["GacppControllerC"]).read("binaries/linux64/GacppControllerC.so")
    assert b"Py_" not in binary and c.guid.encode() in binary


def test_pattern_contract_is_the_python_patterns_less_csv_path(fmus):
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(fmus["GaitPatternC"])) == []
    c = read_model_description(str(fmus["GaitPatternC"]))
    p = read_model_description(str(fmus["GaitPattern"]))
    keys = ("name", "causality", "variability", "initial", "type", "unit", "start", "description")
    assert [[getattr(v, k) for k in keys] for v in c.modelVariables] == \
           [[getattr(v, k) for k in keys] for v in p.modelVariables if v.name != "csv_path"]
    assert [(u.variable.name, sorted(d.name for d in u.dependencies)) for u in c.initialUnknowns] == \
           [(u.variable.name, sorted(d.name for d in u.dependencies)) for u in p.initialUnknowns]


def test_a_model_file_that_does_not_implement_the_table_is_refused(fmus, tmp_path):
    from gacpp.errors import FmuBuildError

    spec = native.native_spec("GacppControllerC")
    src = tmp_path / "src"
    shutil.copytree(native.model_dir(spec), src)
    text = (src / spec.source).read_text().replace(" u_c dither */", " u_c */")
    (src / spec.source).write_text(text)
    with pytest.raises(FmuBuildError, match="implements the variables"):
        native.build_native(spec, tmp_path / "out", mirrored=fmus["GacppController"], source_dir=src)
    assert not (tmp_path / "out").exists()


def test_build_is_reproducible(fmus, tmp_path):
    again = native.build_native(native.native_spec("GacppControllerC"), tmp_path, mirrored=fmus["GacppController"])
    assert again.read_bytes() == fmus["GacppControllerC"].read_bytes()


# --------------------------------------------------------------------------------------------
# the design: every coefficient equals the Python design's
# --------------------------------------------------------------------------------------------

def _grid():
    """Parameter sets: every Q order and relative degree at several Ts and cut-offs, each mode,
    allowance, nominal model and extrapolation, and seeded random combinations of all."""
    out = []
    for Ts, fc in ((1e-3, 45.0), (5e-4, 120.0), (2e-3, 20.0), (2.5e-4, 300.0)):
        for n in range(1, 9):
            for r in range(1, n + 1):
                out.append(dict(Ts=Ts, q_cutoff_hz=fc, q_order=n, q_rel_degree=r))
    for mode, allowance, nominal in itertools.product(CHOICES["mode"], CHOICES["allowance"], CHOICES["nominal"]):
        out.append(dict(mode=mode, allowance=allowance, nominal=nominal))
    for e in range(-1, 7):
        out.append(dict(ff_extrapolation=e))
    rng = np.random.default_rng(17)
    for _ in range(150):
        n = int(rng.integers(1, 9))
        Ts = float(rng.choice([2.5e-4, 5e-4, 1e-3, 2e-3]))
        out.append(dict(
            mode=str(rng.choice(CHOICES["mode"][1:])), Ts=Ts, q_cutoff_hz=float(rng.uniform(10.0, 0.4 / Ts)),
            q_order=n, q_rel_degree=int(rng.integers(1, n + 1)), allowance=str(rng.choice(CHOICES["allowance"])),
            alpha0=float(rng.uniform(-1.8, 0.6)), nominal=str(rng.choice(CHOICES["nominal"])),
            ff_extrapolation=int(rng.integers(-1, 7)), Kp=float(rng.uniform(50.0, 2000.0)),
            Kd=float(rng.uniform(0.0, 3.0)), J_stance=D.J_stance * float(rng.uniform(0.3, 3.0)),
            B_stance=D.B_stance * float(rng.uniform(0.3, 3.0)), J_swing=D.J_swing * float(rng.uniform(0.3, 3.0)),
            B_swing=D.B_swing * float(rng.uniform(0.3, 3.0))))
    return out


def _rel(c, p):
    assert len(c) == len(p)
    return max([0.0] + [abs(a - b) / abs(b) if b != 0.0 else (0.0 if a == 0.0 else math.inf) for a, b in zip(c, p)])


def test_every_design_coefficient_equals_the_python_design(make):
    """Measured: the largest relative difference over the grid is printed; the Q filter and the
    models are the same operations in both (gacpp/core/design.py's q_filter was written for it)."""
    worst, compared, refused = 0.0, 0, 0
    s = make()
    for params in _grid():
        cfg = ControllerConfig(**{**D.to_dict(), **params})
        assert s.dll.fmi2Reset(s.c) == 0
        s.logs.clear()
        statuses = s.init(**params)
        try:
            design = controller_design(cfg)
            cfg.validate()
        except ValueError as exc:  # both refuse, with the same reason
            assert statuses[-1] == 3 and s.errors()[-1].endswith(f"ValueError: {exc}"), (params, s.errors())
            refused += 1
            continue
        assert statuses == [0] * len(statuses), (params, s.errors())
        phases = len(design.phases)
        for ph in range(3):  # the ZOH models of stance, swing and mean
            from gacpp.core.models import phase_models
            m = list(phase_models(cfg.Ts, J_stance=cfg.J_stance, B_stance=cfg.B_stance, J_swing=cfg.J_swing,
                                  B_swing=cfg.B_swing).values())[ph]
            if phases:
                worst = max(worst, _rel(s.design(6, ph)[1], (m.b1, m.b0, m.p)))
        for which, name in enumerate(FILTERS):
            for ph in range(phases):
                tf = design.q if name == "q" else getattr(design, name)[ph]
                n, num, den = s.design(which, ph)
                assert n == phases
                b, a = normalize(*tf)
                worst = max(worst, _rel(num, b), _rel(den, a))
                compared += len(b) + len(a)
    print(f"design: {compared} coefficients compared, {refused} parameter sets refused by both, "
          f"largest relative difference {worst:.3g}")
    assert compared > 10000 and refused > 0
    assert worst <= 1e-12


# --------------------------------------------------------------------------------------------
# the closed loop on the ideal plant: C controller = Python controller
# --------------------------------------------------------------------------------------------

CASES = {
    "pd": dict(mode="pd"),
    "dob mean": dict(mode="dob"),
    "dob stance": dict(mode="dob", nominal="stance"),
    "dob swing": dict(mode="dob", nominal="swing"),
    "hybrid serial": dict(mode="hybrid"),
    "hybrid parallel": dict(mode="hybrid", switching="parallel"),
    "gacpp dc serial": dict(),
    "gacpp dc parallel": dict(switching="parallel"),
    "gacpp paper serial": dict(allowance="paper", ff_preview=False),
    "gacpp paper parallel": dict(allowance="paper", switching="parallel", ff_preview=False),
    "gacpp paper alpha0=-0.5": dict(allowance="paper", alpha0=-0.5),
    "feedforward off": dict(feedforward=False),
    "extrapolation -1": dict(ff_preview=False, ff_extrapolation=-1),
    "extrapolation 6": dict(ff_preview=False, ff_extrapolation=6),
    "preview not connected": dict(),
    "dither": dict(dither_amplitude=4.0, dither_hold=7, dither_seed=12345),
    "Q order 5, rel 3, 60 Hz": dict(q_order=5, q_rel_degree=3, q_cutoff_hz=60.0),
}
OUTPUTS = ("tau", "d_hat", "r", "theta_hat", "u_c", "dither")


def _loops(s, params, n, preview=True):
    """n steps of the walking loop on two ideal plants, one under the C controller ``s``, one under
    GacppController; returns both rows of (theta, *OUTPUTS)."""
    from gacpp.plants import GaitPattern, KneePlant, scenario

    cfg = ControllerConfig(**{**D.to_dict(), **params})
    ctl = GacppController(cfg)
    plants = KneePlant(scenario("ideal")), KneePlant(scenario("ideal"))
    pattern = GaitPattern()
    assert s.init(**params) == [0] * (len(params) + 3), s.errors()
    vr_in = (ctypes.c_uint * 3)(*[s.var[n].valueReference for n in ("theta_ref", "theta_ref_preview", "theta")])
    vr_st = (ctypes.c_uint * 1)(s.var["stance"].valueReference)
    vr_out = (ctypes.c_uint * len(OUTPUTS))(*[s.var[n].valueReference for n in OUTPUTS])
    vals, out, st = (ctypes.c_double * 3)(), (ctypes.c_double * len(OUTPUTS))(), (ctypes.c_int * 1)()
    rows_c, rows_p = [], []
    for k in range(n):
        t = k * H
        theta_ref, stance = pattern.reference(t)
        ahead = pattern.reference(t + 2 * H)[0]
        vals[0], vals[1], vals[2] = theta_ref, ahead, plants[0].theta
        st[0] = int(stance)
        nin = 3 if preview else 1
        if not preview:
            vals[1] = vals[2]
            vr = (ctypes.c_uint * 2)(vr_in[0], vr_in[2])
            assert s.dll.fmi2SetReal(s.c, vr, 2, (ctypes.c_double * 2)(theta_ref, plants[0].theta)) == 0
        else:
            assert s.dll.fmi2SetReal(s.c, vr_in, nin, vals) == 0
        assert s.dll.fmi2SetBoolean(s.c, vr_st, 1, st) == 0
        assert s.do_step(t) == 0, s.errors()
        assert s.dll.fmi2GetReal(s.c, vr_out, len(OUTPUTS), out) == 0
        plants[0].step(out[0], stance, H)
        rows_c.append((plants[0].theta, *out))
        tau = ctl.step(theta_ref, plants[1].theta, stance, ahead if preview else None)
        plants[1].step(tau, stance, H)
        rows_p.append((plants[1].theta, ctl.tau, ctl.d_hat, ctl.r, ctl.theta_hat, ctl.u_c, ctl.dither))
    return np.array(rows_c), np.array(rows_p)


@pytest.mark.parametrize("case", list(CASES))
def test_closed_loop_equals_the_python_controller(make, case):
    """10 s of walking on the ideal plant: every output of the C controller equals the Python
    controller's and the knee angles agree to 1e-9 rad (measured: 0, bit for bit)."""
    c, p = _loops(make(), CASES[case], 10_000, preview=case != "preview not connected")
    diff = np.abs(c - p).max(axis=0)
    assert diff[0] <= 1e-9, f"theta differs by {diff[0]:.3g} rad"
    assert np.all(diff <= 1e-9 * np.maximum(1.0, np.abs(p).max(axis=0))), dict(zip(("theta",) + OUTPUTS, diff))
    assert np.array_equal(c, p), f"not bit for bit: largest differences {dict(zip(('theta',) + OUTPUTS, diff))}"
    assert np.all(np.isfinite(c)) and np.ptp(c[:, 0]) > 0.5  # it walked


def test_all_native_loop_equals_the_python_fmus_loop(fmus):
    """`gacpp simulate --controller-fmu GacppControllerC.fmu --plant ExoKneeIdealC.fmu --pattern
    GaitPatternC.fmu --scenario ideal` gives the loop of the Python controller and pattern FMUs
    on the same C plant, bit for bit."""
    from gacpp.cosim.fmu_engine import run_cosimulation

    c = run_cosimulation(mode="gacpp", scenario="ideal", duration=3.0, fmus={
        "controller": fmus["GacppControllerC"], "plant": fmus["ExoKneeIdealC"], "pattern": fmus["GaitPatternC"]})
    p = run_cosimulation(mode="gacpp", scenario="ideal", duration=3.0, fmus={
        "controller": fmus["GacppController"], "plant": fmus["ExoKneeIdealC"], "pattern": fmus["GaitPattern"]})
    assert c.summary["stable"] and not c.summary.get("error")
    for name in ("theta", "tau", "d_hat", "r", "theta_ref", "theta_ref_preview", "stance"):
        assert np.array_equal(c.data[name], p.data[name]), name


def test_gacpp_simulate_all_native(fmus, tmp_path):
    proc = subprocess.run([sys.executable, "-m", "gacpp.cli", "simulate", "--controller-fmu",
                           str(fmus["GacppControllerC"]), "--plant", str(fmus["ExoKneeIdealC"]), "--pattern",
                           str(fmus["GaitPatternC"]), "--scenario", "ideal", "--duration", "2", "--no-plot",
                           "--out", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["stable"] and summary["master_loop"] == "c"


def test_gait_pattern_equals_plants_gait_pattern(make):
    from gacpp.plants import GaitConfig, GaitPattern

    for params in ({}, dict(start_in_stance=False, stance_duration=0.7, swing_duration=1.3, base_angle=0.1,
                            stance_bump=0.2, swing_bump=0.9, preview_s=3e-3)):
        s = make("GaitPatternC")
        assert s.setup() == 0
        for k, v in params.items():
            assert s.set(k, v) == 0
        assert s.dll.fmi2EnterInitializationMode(s.c) == 0
        pattern = GaitPattern(GaitConfig(**{k: v for k, v in params.items() if k != "preview_s"}))
        ahead = params.get("preview_s", 2e-3)
        names = ("theta_ref", "theta_ref_preview")
        st = (ctypes.c_int * 1)()
        vr_st = (ctypes.c_uint * 1)(s.var["stance"].valueReference)
        assert s.get(*names) == (0, [pattern.reference(0.0)[0], pattern.reference(ahead)[0]])  # initialisation
        assert s.dll.fmi2ExitInitializationMode(s.c) == 0
        worst = 0.0
        for k in range(1, 8001):
            assert s.do_step((k - 1) * H) == 0
            _, (th, pv) = s.get(*names)
            assert s.dll.fmi2GetBoolean(s.c, vr_st, 1, st) == 0
            ref, stance = pattern.reference(0.0 + k * H)
            worst = max(worst, abs(th - ref), abs(pv - pattern.reference(k * H + ahead)[0]))
            assert bool(st[0]) == stance, k
        assert worst <= 1e-12 and worst == 0.0, worst


# --------------------------------------------------------------------------------------------
# refusals: the same as the Python controller FMU's, with the same reasons
# --------------------------------------------------------------------------------------------

REFUSED = {
    # case: (parameters, the call that is refused: "set" the last parameter, or "init" at exit)
    "Ts <= 0": ({"Ts": -1e-3}, "set"),
    "NaN gain": ({"Kp": float("nan")}, "set"),
    "negative Kd": ({"Kd": -0.1}, "set"),
    "q_order 9": ({"q_order": 9}, "set"),
    "mode code 4": ({"mode": 4}, "set"),
    "infinite inertia": ({"J_swing": float("inf")}, "set"),
    "zero damping": ({"B_stance": 0.0}, "set"),
    "dither_hold 0": ({"dither_hold": 0}, "set"),
    "cut-off above Nyquist": ({"q_cutoff_hz": 600.0}, "init"),
    "cut-off above Nyquist at 0.5 ms": ({"Ts": 5e-4, "q_cutoff_hz": 1000.0}, "init"),
    "rel degree above order": ({"q_order": 2, "q_rel_degree": 3}, "init"),
    "rel degree 0": ({"q_rel_degree": 0}, "init"),
    "tustin": ({"q_discretization": "tustin"}, "init"),
    "Kp = Kd = 0": ({"Kp": 0.0, "Kd": 0.0}, "init"),
    "dither above tau_max": ({"dither_amplitude": 200.0}, "init"),
    "paper alpha0 = -3": ({"allowance": "paper", "alpha0": -3.0}, "init"),
    "degenerate Q": ({"Ts": 2.5e-4, "q_cutoff_hz": 0.2, "q_order": 8, "q_rel_degree": 8}, "init"),
}


@pytest.mark.parametrize("case", list(REFUSED))
def test_bad_parameters_are_refused_like_the_python_fmu(make, case):
    params, where = REFUSED[case]
    c, p = make("GacppControllerC", "c"), make("GacppController", "p")
    for s in (c, p):
        statuses = s.init(**params)
        assert statuses[-1 if where == "init" else -3] == 3, (case, s.md.modelName, s.logs)
        assert s.do_step(0.0) == 3  # the error state
    assert c.errors()[0] == p.errors()[0], (c.errors(), p.errors())
    assert c.errors()[-1] == p.errors()[-1]
    assert c.get("tau") == (0, [0.0])
    assert c.dll.fmi2Reset(c.c) == 0 and c.init() == [0, 0, 0] and c.do_step(0.0) == 0


def _stepped(s, n=1):
    s.init()
    for k in range(n):
        assert s.do_step(k * H) == 0


ILLEGAL = {
    "get an output before initialisation": (lambda s: None, lambda s: s.get("tau")[0], True),
    "get with the wrong type": (lambda s: s.init(), lambda s: s.dll.fmi2GetReal(
        s.c, (ctypes.c_uint * 1)(s.var["stance"].valueReference), 1, (ctypes.c_double * 1)()), True),
    "unknown value reference": (lambda s: s.init(), lambda s: s.dll.fmi2GetReal(
        s.c, (ctypes.c_uint * 1)(999), 1, (ctypes.c_double * 1)()), True),
    "set an output": (lambda s: s.init(), lambda s: s.set("tau", 1.0), True),
    "NaN input": (lambda s: s.init(), lambda s: s.set("theta", float("nan")), True),
    "fixed parameter after initialisation": (lambda s: s.init(), lambda s: s.set("Kp", 10.0), True),
    "doStep before initialisation": (lambda s: None, lambda s: s.do_step(0.0), True),
    "doStep with h != Ts": (lambda s: s.init(), lambda s: s.do_step(0.0, 2e-3), True),
    "doStep with h = 0": (lambda s: s.init(), lambda s: s.do_step(0.0, 0.0), True),
    "doStep with a gap": (lambda s: _stepped(s, 3), lambda s: s.do_step(7 * H), True),
    "doStep after terminate": (lambda s: (_stepped(s), s.dll.fmi2Terminate(s.c)), lambda s: s.do_step(H), True),
    "set an input after terminate": (lambda s: (_stepped(s), s.dll.fmi2Terminate(s.c)),
                                     lambda s: s.set("theta", 0.1), True),
    "exitInitializationMode twice": (lambda s: s.init(), lambda s: s.dll.fmi2ExitInitializationMode(s.c), True),
    "doStep with NaN t": (lambda s: s.init(), lambda s: s.do_step(float("nan")), False),
}


@pytest.mark.parametrize("case", list(ILLEGAL))
def test_illegal_calls_are_refused_like_the_python_fmu(make, case):
    prepare, call, same_text = ILLEGAL[case]
    c, p = make("GacppControllerC", "c"), make("GacppController", "p")
    for s in (c, p):
        prepare(s)
        assert s.errors() == []
        assert call(s) == 3
        assert s.do_step(0.0) == 3 and s.set("theta", 0.0) == 3  # the error state is sticky
        assert "error state" in s.errors()[-1] and s.errors()[0] in s.errors()[-1]
    if same_text:
        assert c.errors()[0] == p.errors()[0]
    else:
        assert "must be finite" in c.errors()[0]
    assert c.dll.fmi2Reset(c.c) == 0 and c.init() == [0, 0, 0] and c.do_step(0.0) == 0


def test_no_finite_torque_is_a_failed_step_with_tau_zero(make):
    c, p = make("GacppControllerC", "c"), make("GacppController", "p")
    from fmpy.fmi2 import fmi2Terminated

    for s in (c, p):
        s.init()
        assert s.do_step(0.0) == 0 and s.set("theta", 1e308) == 0
        assert s.do_step(H) == 2  # fmi2Discard
        assert s.get("tau") == (0, [0.0])
        flag = ctypes.c_int()
        assert s.dll.fmi2GetBooleanStatus(s.c, fmi2Terminated, byref(flag)) == 0 and flag.value == 1
        assert s.do_step(2 * H) == 3 and "the last step failed" in s.errors()[-1]
        assert s.dll.fmi2Terminate(s.c) == 0
    # "fmi2DoStep(t=0.001, h=0.001) failed: ControllerError: non-finite torque at sample 1 (...)" (Python adds a traceback)
    assert c.errors()[0] == p.errors()[0].splitlines()[0]


# --------------------------------------------------------------------------------------------
# FMU state
# --------------------------------------------------------------------------------------------

def _run(s, k0, n):
    rows = []
    for k in range(k0, k0 + n):
        assert s.set("theta_ref", 0.1 + 0.05 * math.sin(0.01 * k)) == 0
        assert s.set("theta_ref_preview", 0.1 + 0.05 * math.sin(0.01 * (k + 2))) == 0
        assert s.set("theta", 0.1 + 0.049 * math.sin(0.01 * k - 0.02)) == 0
        assert s.set("stance", (k // 150) % 2 == 0) == 0
        assert s.do_step(k * H) == 0, s.errors()
        rows.append(tuple(s.get(*OUTPUTS)[1]))
    return rows


def test_fmu_state_round_trips_bit_for_bit(make):
    params = dict(dither_amplitude=3.0, dither_hold=3, switching="parallel")
    a = make(name="a")
    a.init(**params)
    _run(a, 0, 300)
    state = a.fmu.getFMUstate()
    first = _run(a, 300, 400)
    assert a.do_step(99.0) == 3  # into the error state ...
    a.fmu.setFMUstate(state)  # ... and out of it
    assert _run(a, 300, 400) == first
    blob = a.fmu.serializeFMUstate(state)
    a.fmu.freeFMUstate(state)
    b = make(name="b")  # only instantiated
    restored = b.fmu.deSerializeFMUstate(blob)
    b.fmu.setFMUstate(restored)
    b.fmu.freeFMUstate(restored)
    assert _run(b, 300, 400) == first
    fresh, again = make(name="fresh"), make(name="again")  # reset = fresh; two instances share nothing
    fresh.init(**params)
    again.init(**params)
    assert a.dll.fmi2Reset(a.c) == 0 and a.init(**params) == [0] * 6
    ra, rf, rg = [], [], []
    for k in range(300):
        ra += _run(a, k, 1)
        rf += _run(fresh, k, 1)
        rg += _run(again, k, 1)
    assert ra == rf == rg


def _deserialize(s, data: bytes):
    from fmpy.fmi2 import fmi2FMUstate

    out = fmi2FMUstate()
    buf = (ctypes.c_char * len(data)).from_buffer(bytearray(data))
    return s.dll.fmi2DeSerializeFMUstate(s.c, buf, len(data), byref(out)), out


def _fnv(data: bytes) -> int:
    h = 2166136261
    for byte in data:
        h = ((h ^ byte) * 16777619) & 0xFFFFFFFF
    return h


def test_garbage_and_bit_flips_of_a_serialized_state_are_refused(make, unzipped):
    a = make(name="a")
    a.init()
    _run(a, 0, 50)
    blob = bytes(a.fmu.serializeFMUstate(a.fmu.getFMUstate()))
    c = make(name="c")
    assert _deserialize(c, blob)[0] == 0
    refused = 0
    for i in range(len(blob)):  # every byte, one bit each
        bad = bytearray(blob)
        bad[i] ^= 1 << (i % 8)
        if i in range(20, 24):  # the spare word of the header is not read
            continue
        st, out = _deserialize(c, bytes(bad))
        assert st == 3 and out.value is None, i
        refused += 1
    assert refused == len(blob) - 4 and c.dll.fmi2Reset(c.c) == 0
    reasons = []
    rng = np.random.default_rng(3)
    header = blob[:64]
    payload = bytearray(blob[64:])
    payload[8 * 3: 8 * 4] = np.float64(np.nan).tobytes()  # t_next: a NaN behind a valid checksum
    nan_blob = header[:16] + _fnv(bytes(payload)).to_bytes(4, sys.byteorder) + header[20:] + bytes(payload)
    plant = make("ExoKneeIdealC", "plant")
    plant.dll.fmi2SetupExperiment(plant.c, 0, ctypes.c_double(0), ctypes.c_double(0), 0, ctypes.c_double(0))
    plant_blob = bytes(plant.fmu.serializeFMUstate(plant.fmu.getFMUstate()))
    for data in (rng.bytes(len(blob)), blob[:-8], blob + b"\0" * 8, b"", b"\0" * 8, nan_blob, plant_blob,
                 blob[:8] + (99).to_bytes(4, sys.byteorder) + blob[12:]):
        c.logs.clear()
        st, out = _deserialize(c, data)
        assert st == 3 and out.value is None
        reasons.append(c.errors()[-1])
        assert c.dll.fmi2Reset(c.c) == 0
    assert "wrong magic number" in reasons[0] and "bytes" in reasons[1] and "bytes" in reasons[2]
    assert "not finite" in reasons[5] and "belongs to the model 'ExoKneeIdealC'" in reasons[6]
    assert "version 99" in reasons[7]


def _resealed(blob: bytes, payload: bytes) -> bytes:
    """``blob``'s header with ``payload`` and its checksum: a crafted state that passes the checksum."""
    header = blob[:64]
    return header[:16] + _fnv(payload).to_bytes(4, sys.byteorder) + header[20:] + payload


def test_a_crafted_state_that_could_not_be_restored_is_refused_at_deserialisation(make):
    """A state past initialisation whose design was never set up, or whose parameters the design
    refuses (in their declared range, but the Q cut-off above Nyquist), behind a valid checksum:
    refused by fmi2DeSerializeFMUstate with the reason, not accepted and then run with an empty
    or foreign design (or wiping the instance at fmi2SetFMUstate)."""
    a, b = make(name="a"), make(name="b")
    a.init(q_cutoff_hz=60.0)
    b.init(q_cutoff_hz=61.0)
    blob_a = bytes(a.fmu.serializeFMUstate(a.fmu.getFMUstate()))
    blob_b = bytes(b.fmu.serializeFMUstate(b.fmu.getFMUstate()))
    diff = [i for i in range(64, len(blob_a)) if blob_a[i] != blob_b[i]]
    start = diff[0] - (diff[0] - 64) % 8  # the one double that differs: q_cutoff_hz
    assert diff and diff[-1] < start + 8
    assert struct.unpack("d", blob_b[start:start + 8])[0] == 61.0
    never_set_up = bytearray(blob_a[64:])
    assert struct.unpack_from("i", never_set_up, 48 + 5 * 4)[0] == 1  # cs_core.setup_done
    struct.pack_into("i", never_set_up, 48 + 5 * 4, 0)
    above_nyquist = bytearray(blob_a[64:])
    struct.pack_into("d", above_nyquist, start - 64, 600.0)
    c = make(name="c")
    c.init()
    _run(c, 0, 5)
    before = _run(c, 5, 1)
    for payload, reason in ((never_set_up, "its design was never set up"),
                            (above_nyquist, "its parameters are refused: ")):
        c.logs.clear()
        st, out = _deserialize(c, _resealed(blob_a, bytes(payload)))
        assert st == 3 and out.value is None and reason in c.errors()[-1], c.errors()
        assert c.dll.fmi2Reset(c.c) == 0
    assert "Nyquist" in c.errors()[-1]
    assert c.init() == [0] * 3 and _run(c, 0, 5) and _run(c, 5, 1) == before  # the instance is intact
    assert _deserialize(c, _resealed(blob_a, blob_a[64:]))[0] == 0  # resealing alone changes nothing


# --------------------------------------------------------------------------------------------
# other importers
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("model", ["GacppControllerC", "GaitPatternC"])
def test_gacpp_check_role_passes(fmus, model):
    role = "controller" if model == "GacppControllerC" else "pattern"
    proc = subprocess.run([sys.executable, "-m", "gacpp.cli", "check", "--role", role, "--json", str(fmus[model])],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    checks = json.loads(proc.stdout)
    assert all(c["ok"] and not c["warning"] for c in checks), checks


@pytest.mark.parametrize("model", ["GacppControllerC", "GaitPatternC"])
def test_fmpy_simulate_with_no_options(fmus, model, tmp_path):
    fmpy_cli = Path(sys.executable).with_name("fmpy")
    proc = subprocess.run([str(fmpy_cli), "simulate", str(fmus[model])], capture_output=True, text=True,
                          timeout=300, cwd=tmp_path)
    assert proc.returncode == 0 and proc.stderr == "", proc.stdout[-2000:] + proc.stderr[-2000:]


@pytest.fixture(scope="module")
def host(tmp_path_factory) -> Path:
    import fmpy

    d = tmp_path_factory.mktemp("chost")
    shutil.copy(Path(__file__).with_name("fmi2_host.c"), d / "host.c")
    proc = subprocess.run([native.find_c_compiler(), "-std=c99", "-D_DEFAULT_SOURCE", "-O1", "-Wall", "-Wextra",
                           "-Werror", "-I", str(Path(fmpy.__file__).parent / "c-code"), "host.c", "-o", "host", "-ldl"],
                          cwd=d, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return d / "host"


def test_c_host_runs_it_bit_for_bit_and_exits_0(host, unzipped, make, tmp_path):
    """tests/fmi2_host.c over the C controller: the same numbers as fmpy in this process, and the
    host, returning from main, exits with status 0 (five runs)."""
    s = make()
    names_in = ["theta_ref", "theta_ref_preview", "theta", "stance"]
    rows = [(0.1 + 0.05 * math.sin(0.01 * k), 0.1 + 0.05 * math.sin(0.01 * (k + 2)),
             0.1 + 0.049 * math.sin(0.01 * k - 0.02), int((k // 400) % 2 == 0)) for k in range(1200)]
    csv = tmp_path / "in.csv"
    spec_in = ",".join(f"{s.var[n].type[0]}{s.var[n].valueReference}" for n in names_in)
    csv.write_text(spec_in + "\n" + "".join(",".join(repr(v) for v in r) + "\n" for r in rows))
    spec_out = ",".join(f"R{s.var[n].valueReference}" for n in OUTPUTS)
    binary = unzipped["GacppControllerC"] / "binaries" / "linux64" / "GacppControllerC.so"
    args = [str(host), str(binary), (unzipped["GacppControllerC"] / "resources").as_uri(), s.md.guid, repr(H),
            str(len(rows)), str(csv), spec_out, f"I{s.var['mode'].valueReference}=2"]
    for _ in range(5):
        proc = subprocess.run(args, capture_output=True, text=True, timeout=60, cwd=tmp_path)
        assert proc.returncode == 0 and proc.stdout.splitlines()[-1] == "DONE", proc.stderr
    steps = [ln.split()[1:] for ln in proc.stdout.splitlines() if ln.startswith("STEP ")]
    assert len(steps) == len(rows) and all(st[1:4] == ["0", "0", "0"] for st in steps)
    host_rows = [tuple(float(x) for x in st[4:]) for st in steps]
    assert s.init(mode="hybrid") == [0] * 4
    ref = []
    for k, r in enumerate(rows):
        for n, v in zip(names_in, r):
            assert s.set(n, v) == 0
        assert s.do_step(k * H) == 0
        ref.append(tuple(s.get(*OUTPUTS)[1]))
    assert host_rows == ref


def test_runs_in_libcosim(fmus, tmp_path):
    """An SSP of the three C FMUs under OSP libcosim: the same loop as the project's Jacobi master
    on libcosim's nanosecond clock."""
    pytest.importorskip("libcosimpy")
    from gacpp.cosim import ssp as ssp_tools
    from gacpp.fmu.packaging import build_ssp

    roles = {"controller": fmus["GacppControllerC"], "plant": fmus["ExoKneeIdealC"], "pattern": fmus["GaitPatternC"]}
    path = build_ssp(roles, tmp_path)
    n = 1500
    res = ssp_tools.run_ssp_libcosim(path, stop_time=n * H)
    ref = _jacobi(roles, n)
    for name in ("controller.tau", "plant.theta", "pattern.theta_ref"):
        assert np.array_equal(res[name], ref[name]), name
    assert np.ptp(res["plant.theta"]) > 0.1 and np.all(np.isfinite(res["controller.tau"]))


def _jacobi(roles, n):
    """The Jacobi loop libcosim runs: outputs after initialisation exchanged, then every FMU steps
    on the values at t_k (t_k on a nanosecond grid), outputs exchanged after each step."""
    from gacpp.cosim.roles import connections_of

    s = {r: Slave(Path(_unzip(p)), r) for r, p in roles.items()}
    try:
        for x in s.values():
            assert x.setup() == 0 and x.dll.fmi2EnterInitializationMode(x.c) == 0
        links = connections_of({r: x.md for r, x in s.items()})

        def exchange():
            values = [(s[b], i, _value(s[a], o)) for a, o, b, i in links]
            for x, i, v in values:
                assert x.set(i, v) == 0

        exchange()
        for x in s.values():
            assert x.dll.fmi2ExitInitializationMode(x.c) == 0
        out = {f"{r}.{v.name}": [] for r, x in s.items() for v in x.md.modelVariables if v.causality == "output"}
        for k in range(n):
            t0, t1 = (k * 1_000_000) / 1e9, ((k + 1) * 1_000_000) / 1e9
            for x in s.values():
                assert x.do_step(t0, t1 - t0) == 0, x.errors()
            exchange()
            for key in out:
                r, name = key.split(".")
                out[key].append(_value(s[r], name))
        return {k: np.array(v) for k, v in out.items()}
    finally:
        for x in s.values():
            x.close()


def _value(x, name):
    if x.var[name].type == "Real":
        return x.get(name)[1][0]
    buf = (ctypes.c_int * 1)()
    assert x.dll.fmi2GetBoolean(x.c, (ctypes.c_uint * 1)(x.var[name].valueReference), 1, buf) == 0
    return bool(buf[0])


def _unzip(path) -> str:
    import tempfile

    d = tempfile.mkdtemp(prefix="gacpp-test-")
    with zipfile.ZipFile(path) as zf:
        zf.extractall(d)
    return d


def test_no_python_inside(fmus):
    for model in ("GacppControllerC", "GaitPatternC"):
        names = zipfile.ZipFile(fmus[model]).namelist()
        assert not any(n.startswith("resources/") or n.endswith(".py") for n in names), names
        assert not any(n.endswith(".h") for n in names)  # one self-contained translation unit
    assert os.path.getsize(fmus["GacppControllerC"]) < 200_000
