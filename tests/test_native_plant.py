"""ExoKneePlantC (fmu_src/native/ExoKneePlantC) equals the Python plant, plants.KneePlant.

The Python plant is the code of record. The C plant takes ExoKneePlant.fmu's contract (its model
description and variable table are generated from that FMU's), resolves the same configuration
from a scenario, switches and set parameters, computes the same ETDRK4 coefficient sets (numpy's
matrix products as OpenBLAS computes them) and draws the same random numbers (tests/test_pcg64.py).
Here: the contract, the configuration of every scenario and switch, every coefficient of many
sets, and every output over 10 s of walking, for each scenario, seeds 1-3, each switch forced on
and off and the wearer's factors, bit for bit: driven with the same recorded torque and phase, in
the closed loop with the Python controller, and in the project's master against the pythonfmu
FMUs. ``pytest tests/test_native_plant.py -s`` prints the largest difference of each case;
``GACPP_FULL_EQUALITY=1`` runs every variant with each of the seeds 1-3 (four times longer).
"""

from __future__ import annotations

import ctypes
import math
import os
import random
import xml.etree.ElementTree as ET
import zipfile
from fractions import Fraction

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave

from gacpp.core.controller import GacppController
from gacpp.cosim.fmu_engine import run_cosimulation
from gacpp.fmu import native
from plants import SCENARIOS, SWITCHES, GaitPattern, KneePlant, KneePlantConfig, scenario
from plants.drivetrain import layout, linear_model
from plants.integrators import coefficients

pytestmark = [pytest.mark.integration,
              pytest.mark.skipif(native.find_c_compiler() is None, reason="no C compiler (cc/gcc) on PATH")]

H = 1e-3
N_STEPS = 10_000  # 10 s of walking
OUTPUTS = ("theta", "omega", "theta_true", "tau_applied", "d_human", "J", "B")
SEEDS = (1, 2, 3)
WEARERS = {"half of Table 2": {"J_stance_factor": 0.5, "B_stance_factor": 0.5, "J_swing_factor": 0.5,
                               "B_swing_factor": 0.5},
           "swing B drifting 1x to 2x": {"B_swing_drift": 1.0, "drift_duration": 6.0, "drift_start": 1.5}}


def _variants(name: str) -> dict[str, dict]:
    """The scenario as it is, each switch forced to the value the scenario does not give it
    (forcing the scenario's own value is the scenario as it is) where the configuration is valid
    (backlash needs compliance), and the wearers."""
    out = {"as defined": {}}
    for switch in SWITCHES:
        value = 0 if getattr(scenario(name), switch) else 1
        cfg = {**{s: getattr(scenario(name), s) for s in SWITCHES}, switch: bool(value)}
        if not (cfg["backlash"] and not cfg["compliance"]):
            out[f"{switch}={value}"] = {switch: value}
    return {**out, **WEARERS}


def _seeds(index: int, case: str) -> tuple[int, ...]:
    """Seeds 1-3 for the scenario as defined; one of them in turn for the other variants, unless
    GACPP_FULL_EQUALITY=1 asks for all three everywhere (the Python plant takes most of the time)."""
    if case == "as defined" or os.environ.get("GACPP_FULL_EQUALITY") == "1":
        return SEEDS
    return (SEEDS[index % len(SEEDS)],)


def _config(name: str, params: dict, seed: int = 0) -> KneePlantConfig:
    """plants.scenario for the FMU parameters ``params`` (switches as 0/1)."""
    return scenario(name, seed=seed, **{k: (bool(v) if k in SWITCHES else v) for k, v in params.items()})


class CPlant:
    """One ExoKneePlantC instance through fmpy's FMU2Slave, stepped with the raw FMI calls."""

    def __init__(self, unzip, md, name: str, params: dict, start: float = 0.0):
        self.var = {v.name: v for v in md.modelVariables}
        self.f = FMU2Slave(guid=md.guid, unzipDirectory=str(unzip), modelIdentifier="ExoKneePlantC",
                           instanceName="c")
        self.f.instantiate()
        self.dll, self.c = self.f.dll, self.f.component
        self.f.setupExperiment(startTime=start)
        for key, value in params.items():
            vr = [self.var[key].valueReference]
            (self.f.setReal if self.var[key].type == "Real" else self.f.setInteger)(vr, [value])
        self.f.enterInitializationMode()
        self.f.exitInitializationMode()
        self.vr_tau = (ctypes.c_uint * 1)(self.var["tau"].valueReference)
        self.vr_st = (ctypes.c_uint * 1)(self.var["stance"].valueReference)
        self.vr_out = (ctypes.c_uint * len(OUTPUTS))(*[self.var[n].valueReference for n in OUTPUTS])
        self.tau, self.st, self.out = (ctypes.c_double * 1)(), (ctypes.c_int * 1)(), (ctypes.c_double * 7)()
        self.t = start

    def step(self, tau: float, stance: bool) -> tuple:
        self.tau[0], self.st[0] = tau, int(stance)
        dll, c = self.dll, self.c
        assert dll.fmi2SetReal(c, self.vr_tau, 1, self.tau) == 0 and dll.fmi2SetBoolean(c, self.vr_st, 1, self.st) == 0
        assert dll.fmi2DoStep(c, ctypes.c_double(self.t), ctypes.c_double(H), 1) == 0
        self.t += H
        assert dll.fmi2GetReal(c, self.vr_out, 7, self.out) == 0
        return tuple(self.out)

    def theta(self) -> float:
        """The measured angle now (the initial output before the first step)."""
        return self.f.getReal([self.var["theta"].valueReference])[0]

    def close(self) -> None:
        self.f.terminate()
        self.f.freeInstance()


def _py_outputs(p: KneePlant) -> tuple:
    return p.theta, p.omega, p.theta_true, p.tau_applied, p.d_human, p.J, p.B


@pytest.fixture(scope="module")
def fmus(project_fmus, tmp_path_factory):
    assert "ExoKneePlantC" in project_fmus, "build_all did not build ExoKneePlantC"

    unzip = tmp_path_factory.mktemp("ExoKneePlantC")
    with zipfile.ZipFile(project_fmus["ExoKneePlantC"]) as zf:
        zf.extractall(unzip)
    return {**project_fmus, "unzip": unzip, "md": read_model_description(str(unzip))}


def make(fmus, params: dict, start: float = 0.0) -> CPlant:
    return CPlant(fmus["unzip"], fmus["md"], "c", params, start)


def _params(name: str, variant: dict, seed: int) -> dict:
    return {"scenario": SCENARIOS.index(name), "seed": seed, **variant}


# --------------------------------------------------------------------------------- the contract

def test_same_contract_as_the_python_plant_fmu(fmus):
    """Variables (names, causality, variability, type, start, min, max, unit, description) and
    the DefaultExperiment of ExoKneePlant.fmu; the wearer's parameters among them."""
    def read(path):
        with zipfile.ZipFile(path) as zf:
            root = ET.fromstring(zf.read("modelDescription.xml"))
        rows = [(sv.get("name"), sv.get("causality"), sv.get("variability"), sv.get("description"), sv[0].tag,
                 tuple(sorted(sv[0].attrib.items()))) for sv in root.find("ModelVariables")]
        return rows, root.find("DefaultExperiment").attrib
    c, p = read(fmus["ExoKneePlantC"]), read(fmus["ExoKneePlant"])
    assert c == p
    names = [r[0] for r in c[0]]
    assert {"J_stance_factor", "B_swing_drift", "drift_start", "drift_duration"} <= set(names)


@pytest.mark.parametrize("name", SCENARIOS)
def test_configuration_of_every_scenario_and_switch(fmus, name):
    """The configuration the C plant resolves (scenario, switches -1/0/1, set parameters, the
    start time as t0) equals plants.scenario's, field by field."""
    for variant in [{}, *({s: v} for s in SWITCHES for v in (0, 1)),
                    {"transmission_damping": 0.3, "backlash_arcmin": 5.0, "J_swing_factor": 0.7}]:
        try:
            want = _config(name, variant).to_dict()
        except ValueError:
            continue  # refused: tests/test_native_plant_fmi.py compares the refusals
        c = make(fmus, {"scenario": SCENARIOS.index(name), **variant}, start=0.25)
        get = c.dll.exoknee_plant_config
        get.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.POINTER(ctypes.c_double)]
        value = ctypes.c_double()
        want["t0"] = 0.25
        got = {}
        for key in want:
            assert get(c.c, key.encode(), ctypes.byref(value)) == 0, key
            got[key] = value.value
        c.close()
        assert got == {k: float(v) for k, v in want.items()}, (name, variant)


# ------------------------------------------------------------------------------- coefficients

def _flat(coef: tuple) -> list[float]:
    out: list[float] = []
    for part in coef:
        if isinstance(part, float):
            out.append(part)
        elif part and isinstance(part[0], tuple):
            for row in part:
                out.extend(row)
        else:
            out.extend(part)
    return out


@pytest.mark.parametrize("variant", [{"scenario": 0}, {"scenario": 0, "actuator": 1}, {"scenario": 0, "friction": 1},
                                     {"scenario": 1, "compliance": 0}, {"scenario": 1, "actuator": 0},
                                     {"scenario": 1}, {"scenario": 2, "friction": 1}, {"scenario": 2, "actuator": 0}])
def test_coefficient_sets_equal_the_python_integrator(fmus, variant):
    """E, E2, qg, qe, pg, f1, f2', f3, gc, qw, pw of plants.integrators.coefficients for random
    J, B, phase, cell, sub-step length and every mode of the layout (n = 2 ... 5): equal bit for
    bit. They come from numpy's matrix exponential: the C plant's matrix products follow
    OpenBLAS's (an FMA chain per element), its matrix-vector products OpenBLAS's dgemv lanes."""
    name = SCENARIOS[variant["scenario"]]
    cfg = _config(name, {k: v for k, v in variant.items() if k != "scenario"})
    lay = layout(cfg)
    c = make(fmus, variant)
    fn = c.dll.exoknee_plant_coefficients
    fn.argtypes = [ctypes.c_void_p] + [ctypes.c_double] * 5 + [ctypes.c_int] * 2 + [ctypes.POINTER(ctypes.c_double)]
    modes = [(b, f) for b in ((-1, 0, 1) if lay.backlash else (0,)) for f in ((-1, 0, 1) if lay.friction else (0,))]
    rng = random.Random(len(modes) * 7 + lay.n)
    sets = 0
    for _ in range(60):
        J, B = rng.uniform(0.0036, 0.04), rng.choice((0.0, rng.uniform(3.0, 90.0)))
        gk = rng.choice((316.0, -25.6, 0.0, rng.uniform(-900.0, 900.0)))
        cell, h = float(rng.randrange(-40, 40)), rng.choice((1e-3, 2.5e-4, 1e-3 / 64, 3.7e-4, 2e-3, 0.05))
        for bm, fm in modes:
            gc = gk * math.cos(cell * 0.05)
            want = _flat(coefficients(*linear_model(cfg, lay, J, B, gc, (bm, fm)), h, gc))
            out = (ctypes.c_double * len(want))()
            assert fn(c.c, J, B, gk, cell, h, bm, fm, out) == 0
            assert list(out) == want, (J, B, gk, cell, h, bm, fm)
            sets += 1
    c.close()
    assert sets >= 60


def test_the_fma_rounds_correctly(fmus):
    """The C plant's fma (the C library's when it passes the plant's check, else Boldo and
    Melquiond's emulation) and the emulation itself: each the exactly rounded a b + c (Python's
    Fraction arithmetic) on 20000 cases chosen to cancel, where a wrong fma shows."""
    lib = ctypes.CDLL(str(fmus["unzip"] / "binaries" / "linux64" / "ExoKneePlantC.so"))
    fma = lib.exoknee_fma
    fma.restype, fma.argtypes = ctypes.c_double, [ctypes.c_double] * 3 + [ctypes.c_int]
    rng = random.Random(8)
    wrong = {-1: 0, 1: 0}
    uses = 0 if lib.exoknee_fma_libm_exact() else 1  # the plant's choice: the C library's when it passed the check
    other_choice = 0
    for i in range(20000):
        a, b = (math.ldexp(rng.uniform(1, 2), rng.randint(-80, 80)) * rng.choice((1, -1)) for _ in range(2))
        c = (-(a * b), -(a * b) * (1 + 2.0 ** -rng.randint(20, 60)), -math.nextafter(a * b, 0.0),
             math.ldexp(rng.uniform(1, 2), rng.randint(-80, 80)))[i % 4]
        exact = float(Fraction(a) * Fraction(b) + Fraction(c))
        for which in wrong:
            wrong[which] += fma(a, b, c, which) != exact
        other_choice += fma(a, b, c, -1) != fma(a, b, c, uses)
    assert wrong == {-1: 0, 1: 0} and other_choice == 0


# ------------------------------------------------------------------------- walking, recorded

@pytest.fixture(scope="module")
def recorded():
    """Per scenario: torque and phase of 10 s of GACPP (defaults) walking the Python plant (seed 1)."""
    out = {}
    pattern = GaitPattern()
    for name in SCENARIOS:
        plant, ctl = KneePlant(scenario(name, seed=1)), GacppController()
        taus, phases = [], []
        for k in range(N_STEPS):
            ref, st = pattern.reference(k * H)
            tau = ctl.step(ref, plant.theta, st, pattern.reference((k + 2) * H)[0])
            plant.step(tau, st, H)
            taus.append(tau)
            phases.append(st)
        out[name] = taus, phases
    return out


def _report(case: str, c: np.ndarray, p: np.ndarray) -> None:
    diff = np.abs(c - p).max(axis=0)
    print(f"{case}: max |C - Python| " + " ".join(f"{n}={d:.3g}" for n, d in zip(OUTPUTS, diff)))


@pytest.mark.parametrize("name", SCENARIOS)
def test_recorded_walking_equals_the_python_plant(fmus, recorded, name):
    """Both plants driven by the same recorded torque and phase for 10 s, each variant of the
    scenario (every switch on and off, the wearers), seeds 1-3: every output at every step equal
    bit for bit."""
    taus, phases = recorded[name]
    for index, (case, variant) in enumerate(_variants(name).items()):
        for seed in _seeds(index, case):
            py, c = KneePlant(_config(name, variant, seed)), make(fmus, _params(name, variant, seed))
            rows_c, rows_p = [], []
            for tau, st in zip(taus, phases):
                rows_c.append(c.step(tau, st))
                py.step(tau, st, H)
                rows_p.append(_py_outputs(py))
            c.close()
            rc, rp = np.array(rows_c), np.array(rows_p)
            _report(f"{name} {case} seed {seed} (recorded)", rc, rp)
            assert np.array_equal(rc, rp), (case, seed, np.abs(rc - rp).max(axis=0))
            assert np.all(np.isfinite(rp)) and np.ptp(rp[:, 2]) > 0.05


@pytest.mark.parametrize("name", SCENARIOS)
def test_closed_loop_with_the_python_controller_equals(fmus, name):
    """GACPP (gacpp.core.controller, defaults, with preview) closing the loop on each plant for 10 s,
    the scenario as defined (seeds 1-3) and the wearers: every plant output and every torque equal."""
    pattern = GaitPattern()
    for index, case in enumerate(("as defined", *WEARERS)):
        variant = _variants(name)[case]
        for seed in _seeds(index, case):
            py, c = KneePlant(_config(name, variant, seed)), make(fmus, _params(name, variant, seed))
            ctl_p, ctl_c = GacppController(), GacppController()
            rows_c, rows_p, theta_c = [], [], c.theta()
            for k in range(N_STEPS):
                ref, st = pattern.reference(k * H)
                ahead = pattern.reference((k + 2) * H)[0]
                tau_c = ctl_c.step(ref, theta_c, st, ahead)
                out = c.step(tau_c, st)
                theta_c = out[0]
                rows_c.append((tau_c, *out))
                tau_p = ctl_p.step(ref, py.theta, st, ahead)
                py.step(tau_p, st, H)
                rows_p.append((tau_p, *_py_outputs(py)))
            c.close()
            rc, rp = np.array(rows_c), np.array(rows_p)
            _report(f"{name} {case} seed {seed} (closed loop)", rc[:, 1:], rp[:, 1:])
            assert np.array_equal(rc, rp), (case, seed)
            assert np.ptp(rp[:, 1]) > 0.5  # it walked


@pytest.mark.parametrize("name", SCENARIOS)
def test_all_native_master_loop_equals_the_pythonfmu_loop(fmus, name):
    """The project's master over GacppControllerC, ExoKneePlantC and GaitPatternC against the same
    loop over the pythonfmu FMUs (10 s, seed 2): every recorded signal equal bit for bit."""
    roles = {"native": ("GacppControllerC", "ExoKneePlantC", "GaitPatternC"),
             "python": ("GacppController", "ExoKneePlant", "GaitPattern")}
    res = {kind: run_cosimulation(mode="gacpp", scenario=name, duration=10.0, sets=["plant.seed=2"],
                                  fmus=dict(zip(("controller", "plant", "pattern"), (fmus[m] for m in models))))
           for kind, models in roles.items()}
    assert not res["native"].summary.get("error") and res["native"].summary["stable"]
    assert set(res["native"].data) == set(res["python"].data)
    for key in res["python"].data:
        assert np.array_equal(res["native"].data[key], res["python"].data[key]), key
    assert res["native"].summary["rms_error_deg"] == res["python"].summary["rms_error_deg"]
