"""The three project FMUs: compliance, standalone runs, reference results, and the closed loop of
three FMUs driven by a plain fmpy FMU2Slave master (tests/support.py, FmuHost) against the
in-process simulation."""

import zipfile
from importlib import metadata

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.validation import validate_fmu
from support import FmuHost

from gacpp.cosim.inprocess import make_setup, simulate_inprocess
from gacpp.fmu.registry import PYTHON_FMUS

pytestmark = pytest.mark.integration

MODELS = ("GacppController", "ExoKneePlant", "GaitPattern")


@pytest.mark.parametrize("model", MODELS)
def test_validate_clean_and_documented(project_fmus, model):
    path = project_fmus[model]
    assert validate_fmu(str(path)) == []
    md = read_model_description(str(path))
    for v in md.modelVariables:
        assert v.description, v.name
        if v.type == "Real":
            assert v.unit, f"{model}.{v.name} has no unit"

    with zipfile.ZipFile(path) as z:
        names = z.namelist()
        assert "documentation/index.html" in names
        doc = z.read("documentation/index.html").decode()
    for v in md.modelVariables:
        if v.causality in ("input", "output", "parameter"):
            assert f"`{v.name}`" in doc


@pytest.mark.parametrize("model", [*MODELS, "CanopenDrive"])
def test_platforms_and_requirements(project_fmus, model):
    """A pythonfmu FMU carries the binaries of the platform the shim was built for and nothing
    else (no stock win64 DLL without the shim), and its requirements, pinned as installed."""

    with zipfile.ZipFile(project_fmus[model]) as z:
        names = z.namelist()
        requirements = z.read("resources/requirements.txt").decode()
    assert {n.split("/")[1] for n in names if n.startswith("binaries/") and n.count("/") >= 2} == {"linux64"}
    assert "binaries/linux64/pythonfmu-export.so" in names  # behind the shim
    pins = dict(line.split("==") for line in requirements.splitlines() if line and not line.startswith("#"))
    spec = next(f for f in PYTHON_FMUS if f.model == model)
    assert set(pins) == set(spec.requirements) and "numpy" in pins
    assert ("canopen" in pins) == (model == "CanopenDrive") and ("scipy" in pins) == (model == "GacppController")
    assert all(pins[name] == metadata.version(name) for name in pins)


def test_controller_default_experiment_step_is_Ts(project_fmus):
    md = read_model_description(str(project_fmus["GacppController"]))
    ts = next(v for v in md.modelVariables if v.name == "Ts")
    assert float(md.defaultExperiment.stepSize) == float(ts.start) == 1e-3
    assert md.coSimulation.canHandleVariableCommunicationStepSize is False


@pytest.mark.parametrize("model", MODELS)
def test_standalone_simulate_with_defaults(project_fmus, model):
    md = read_model_description(str(project_fmus[model]))
    res = simulate_fmu(str(project_fmus[model]))
    de = md.defaultExperiment
    assert res["time"][-1] == pytest.approx(float(de.stopTime))  # not cut short by an error
    for name in res.dtype.names:
        assert np.all(np.isfinite(res[name].astype(float))), name


@pytest.mark.parametrize("model", ["GacppController", "ExoKneePlant", "GaitPattern"])
def test_reference_results(project_fmus, model):
    """fmpy simulate with <Model>_in.csv reproduces <Model>_ref.csv (computed in-process)."""
    d = project_fmus["dir"]
    ref = np.genfromtxt(d / f"{model}_ref.csv", delimiter=",", names=True)
    opt = dict(line.split(",") for line in (d / f"{model}_ref.opt").read_text().splitlines())
    kw = {}
    if (d / f"{model}_in.csv").exists():
        kw["input"] = np.genfromtxt(d / f"{model}_in.csv", delimiter=",", names=True)
        kw["input"] = kw["input"].astype([(n, np.float64) if n != "stance" else (n, np.bool_)
                                          for n in kw["input"].dtype.names])
    res = simulate_fmu(str(project_fmus[model]), start_time=float(opt["StartTime"]), stop_time=float(opt["StopTime"]),
                       output_interval=float(opt["StepSize"]), **kw)
    assert len(res) == len(ref)
    for name in ref.dtype.names:
        np.testing.assert_allclose(res[name].astype(float), ref[name], rtol=float(opt["RelTol"]), atol=1e-9,
                                   err_msg=name)


def fmu_closed_loop(fmus, n, h=1e-3, controller_params=None, plant_params=None):
    """Plain FMU2Slave master in the order of interface.md (Gauss-Seidel)."""
    pat, ctl, pla = (FmuHost(fmus[m], m) for m in ("GaitPattern", "GacppController", "ExoKneePlant"))
    try:
        pat.init()
        ctl.init(**(controller_params or {}))
        pla.init(**(plant_params or {}))
        theta = []
        for k in range(n):
            t = k * h
            ref, stance = pat.get("theta_ref"), pat.get("stance")
            th = pla.get("theta")
            theta.append(th)
            ctl.set("theta_ref", ref)
            ctl.set("theta_ref_preview", pat.get("theta_ref_preview"))  # the optional preview, connected
            ctl.set("theta", th)
            ctl.set("stance", stance)
            ctl.fmu.doStep(t, h)
            pla.set("tau", ctl.get("tau"))
            pla.set("stance", stance)
            pla.fmu.doStep(t, h)
            pat.fmu.doStep(t, h)
        return np.array(theta)
    finally:
        for s in (pat, ctl, pla):
            s.close()


@pytest.mark.parametrize("mode, code, scenario, scode", [("gacpp", 3, "walkon", 1), ("hybrid", 2, "ideal", 0)])
def test_fmu_closed_loop_equals_inprocess(project_fmus, mode, code, scenario, scode):
    n = 3000
    fmu_theta = fmu_closed_loop(project_fmus, n, controller_params={"mode": code}, plant_params={"scenario": scode})
    ref = simulate_inprocess(make_setup(mode, scenario, n * 1e-3)).data["theta"]
    assert np.max(np.abs(fmu_theta - ref)) <= 1e-12
