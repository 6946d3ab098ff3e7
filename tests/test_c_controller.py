"""The controller FMU with no Python at run time: GacppControllerC (fmu_src/native, gacpp/fmu/native.py).

The Python design is the reference. These tests build the C FMUs with the machine's C compiler
(the session's ``build_all``) and check that the C controller has GacppController.fmu's contract,
designs the same filters (every coefficient, over a grid of parameters) and closes the loop on the
ideal plant like the Python controller in every mode and switching; and that GaitPatternC equals
plants.GaitPattern. tests/test_c_controller_fmi.py has its refusals, FMU states and importers.
"""

from __future__ import annotations

import ctypes
import itertools
import json
import math
import shutil
import subprocess
import sys
import zipfile

import numpy as np
import pytest
from c_controller_support import FILTERS, OUTPUTS, D, H, walking_loops
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from gacpp.core.controller import CHOICES, ControllerConfig, controller_design
from gacpp.core.filters import normalize
from gacpp.core.models import phase_models
from gacpp.cosim.fmu_engine import run_cosimulation
from gacpp.errors import FmuBuildError
from gacpp.fmu import native
from gacpp.plants import GaitConfig, GaitPattern

pytestmark = [pytest.mark.integration,
              pytest.mark.skipif(native.find_c_compiler() is None, reason="no C compiler (cc/gcc) on PATH")]



# --------------------------------------------------------------------------------------------
# the contract
# --------------------------------------------------------------------------------------------

def test_same_contract_as_the_python_controller_fmu(session_fmus):
    assert validate_fmu(str(session_fmus["GacppControllerC"])) == []
    c = read_model_description(str(session_fmus["GacppControllerC"]))
    p = read_model_description(str(session_fmus["GacppController"]))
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
    names = set(zipfile.ZipFile(session_fmus["GacppControllerC"]).namelist())
    assert not any(n.startswith("resources/") for n in names) and "sources/gacpp_controller.c" in names
    binary = zipfile.ZipFile(session_fmus["GacppControllerC"]).read("binaries/linux64/GacppControllerC.so")
    assert b"Py_" not in binary and c.guid.encode() in binary


def test_pattern_contract_is_the_python_patterns_less_csv_path(session_fmus):
    assert validate_fmu(str(session_fmus["GaitPatternC"])) == []
    c = read_model_description(str(session_fmus["GaitPatternC"]))
    p = read_model_description(str(session_fmus["GaitPattern"]))
    keys = ("name", "causality", "variability", "initial", "type", "unit", "start", "description")
    assert [[getattr(v, k) for k in keys] for v in c.modelVariables] == \
           [[getattr(v, k) for k in keys] for v in p.modelVariables if v.name != "csv_path"]
    assert [(u.variable.name, sorted(d.name for d in u.dependencies)) for u in c.initialUnknowns] == \
           [(u.variable.name, sorted(d.name for d in u.dependencies)) for u in p.initialUnknowns]


def test_a_model_file_that_does_not_implement_the_table_is_refused(session_fmus, tmp_path):
    spec = native.native_spec("GacppControllerC")
    src = tmp_path / "src"
    shutil.copytree(native.model_dir(spec), src)
    text = (src / spec.source).read_text().replace(" B_swing_hat */", " */")
    (src / spec.source).write_text(text)
    with pytest.raises(FmuBuildError, match="implements the variables"):
        native.build_native(spec, tmp_path / "out", mirrored=session_fmus["GacppController"], source_dir=src)
    assert not (tmp_path / "out").exists()


def test_build_is_reproducible(session_fmus, tmp_path):
    again = native.build_native(native.native_spec("GacppControllerC"), tmp_path,
                                mirrored=session_fmus["GacppController"])
    assert again.read_bytes() == session_fmus["GacppControllerC"].read_bytes()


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
    for d, mode, allowance in itertools.product(range(1, 6), CHOICES["mode"], CHOICES["allowance"]):
        out.append(dict(loop_delay=d, mode=mode, allowance=allowance, ff_extrapolation=(d + 2) % 8 - 1))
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
            B_swing=D.B_swing * float(rng.uniform(0.3, 3.0)), loop_delay=int(rng.integers(0, 6))))
    return out


def _rel(c, p):
    assert len(c) == len(p)
    return max([0.0] + [abs(a - b) / abs(b) if b != 0.0 else (0.0 if a == 0.0 else math.inf) for a, b in zip(c, p)])


def test_every_design_coefficient_equals_the_python_design(make_slave):
    """Measured: the largest relative difference over the grid is printed; the Q filter and the
    models are the same operations in both (gacpp/core/design.py's q_filter was written for it)."""
    worst, compared, refused = 0.0, 0, 0
    s = make_slave()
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
    "loop delay 1": dict(loop_delay=1),
    "loop delay 2, paper, parallel, no preview": dict(loop_delay=2, allowance="paper", switching="parallel",
                                                      ff_preview=False),
    "loop delay 5, hybrid, extrapolation 6": dict(loop_delay=5, mode="hybrid", ff_extrapolation=6),
}

@pytest.mark.parametrize("case", list(CASES))
def test_closed_loop_equals_the_python_controller(make_slave, case):
    """10 s of walking on the ideal plant: every output of the C controller equals the Python
    controller's and the knee angles agree to 1e-9 rad (measured: 0, bit for bit)."""
    c, p = walking_loops(make_slave(), CASES[case], 10_000, preview=case != "preview not connected")
    diff = np.abs(c - p).max(axis=0)
    assert diff[0] <= 1e-9, f"theta differs by {diff[0]:.3g} rad"
    assert np.all(diff <= 1e-9 * np.maximum(1.0, np.abs(p).max(axis=0))), dict(zip(("theta",) + OUTPUTS, diff))
    assert np.array_equal(c, p), f"not bit for bit: largest differences {dict(zip(('theta',) + OUTPUTS, diff))}"
    assert np.all(np.isfinite(c)) and np.ptp(c[:, 0]) > 0.5  # it walked


def test_all_native_loop_equals_the_python_fmus_loop(session_fmus):
    """`gacpp simulate --controller-fmu GacppControllerC.fmu --plant ExoKneeIdealC.fmu --pattern
    GaitPatternC.fmu --scenario ideal` gives the loop of the Python controller and pattern FMUs
    on the same C plant, bit for bit."""
    f = session_fmus
    c = run_cosimulation(mode="gacpp", scenario="ideal", duration=3.0, fmus={
        "controller": f["GacppControllerC"], "plant": f["ExoKneeIdealC"], "pattern": f["GaitPatternC"]})
    p = run_cosimulation(mode="gacpp", scenario="ideal", duration=3.0, fmus={
        "controller": f["GacppController"], "plant": f["ExoKneeIdealC"], "pattern": f["GaitPattern"]})
    assert c.summary["stable"] and not c.summary.get("error")
    for name in ("theta", "tau", "d_hat", "r", "theta_ref", "theta_ref_preview", "stance"):
        assert np.array_equal(c.data[name], p.data[name]), name


def test_gacpp_simulate_all_native(session_fmus, tmp_path):
    f = session_fmus
    proc = subprocess.run([sys.executable, "-m", "gacpp.cli", "simulate", "--controller-fmu",
                           str(f["GacppControllerC"]), "--plant", str(f["ExoKneeIdealC"]), "--pattern",
                           str(f["GaitPatternC"]), "--scenario", "ideal", "--duration", "2", "--no-plot",
                           "--out", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["stable"] and summary["master_loop"] == "c"


def test_gait_pattern_equals_plants_gait_pattern(make_slave):
    for params in ({}, dict(start_in_stance=False, stance_duration=0.7, swing_duration=1.3, base_angle=0.1,
                            stance_bump=0.2, swing_bump=0.9, preview_s=3e-3)):
        s = make_slave("GaitPatternC")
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

