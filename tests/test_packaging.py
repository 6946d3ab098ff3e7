"""The walking loop packaged for other tools (gacpp.fmu.packaging): the fmpy container FMU and the SSP,
run by fmpy (container, fmpy.ssp) and by OSP libcosim, each compared with the project's master.

How each tool schedules, as these tests establish bit for bit:

* all of them are Jacobi: the plant gets the torque one sample after the controller computed it;
* fmpy's container is exactly ``gacpp.cosim.master`` with ``master="jacobi"``; with ``plant.delay = 0`` it
  is exactly the contract's Gauss-Seidel loop with the walkon plant's one-sample delay;
* fmpy.ssp starts every connector at 0/False instead of the outputs after initialisation, and
  labels the values at t_{k+1} with t_k; with the exchange after initialisation it is the master's
  Jacobi run;
* libcosim exchanges after initialisation like the master, but passes the step sizes of its
  nanosecond clock, h_k = t_{k+1} - t_k (a few 1e-16 s off 1 ms); a loop given those step sizes
  repeats it bit for bit, and the master (h = 1 ms exactly) departs from it at rounding level,
  which the saturating, quantised loop amplifies.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi2 import FMU2Slave
from fmpy.ssp.ssd import read_ssd
from fmpy.validation import validate_fmu

from gacpp.cosim import roles
from gacpp.cosim import ssp as ssp_tools
from gacpp.cosim.fmu_engine import run_cosimulation
from gacpp.cosim.ssp import ecos_binary, run_ssp_ecos
from gacpp.fmu import packaging
from gacpp.fmu.registry import NATIVE_MODELS, NATIVE_SYSTEM, PACKAGED_PARAMETERS, build_all

pytestmark = pytest.mark.integration

H = 1e-3
SSP_STEPS = 2000  # 2 s: stance, then swing from 1 s


# ------------------------------------------------------------------------------------------------
# fixtures
# ------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def fmus(project_fmus):
    return packaging.role_paths(project_fmus)


@pytest.fixture(scope="module")
def container(project_fmus, tmp_path_factory):
    return packaging.build_container(project_fmus, tmp_path_factory.mktemp("container"))


@pytest.fixture(scope="module")
def ssp(project_fmus, tmp_path_factory):
    return packaging.build_ssp(project_fmus, tmp_path_factory.mktemp("ssp"))


@pytest.fixture(scope="module")
def master(fmus):
    """The project master's runs (4 s), by scheme; rows at t_k = k ms."""
    cache = {}

    def run(scheme):
        if scheme not in cache:
            cache[scheme] = run_cosimulation(duration=packaging.STOP_TIME + H, fmus=fmus, master=scheme).data
        return cache[scheme]

    return run


# ------------------------------------------------------------------------------------------------
# a plain Jacobi loop on fmpy's FMU2Slave, to reproduce each tool's scheme exactly
# ------------------------------------------------------------------------------------------------

class _Slave:
    def __init__(self, path, role):
        self.md = read_model_description(str(path))
        self.dir = extract(str(path))
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.dir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=role)
        self.fmu.instantiate()
        self.outputs = [v.name for v in self.md.modelVariables if v.causality == "output"]

    def get(self, name):
        v = self.vars[name]
        return (self.fmu.getBoolean if v.type == "Boolean" else self.fmu.getReal)([v.valueReference])[0]

    def set(self, name, value):
        v = self.vars[name]
        if v.type == "Boolean":
            self.fmu.setBoolean([v.valueReference], [bool(value)])
        elif v.type == "Integer":
            self.fmu.setInteger([v.valueReference], [int(value)])
        else:
            self.fmu.setReal([v.valueReference], [float(value)])

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()
        shutil.rmtree(self.dir, ignore_errors=True)


def _mds(fmus) -> dict:
    return {role: read_model_description(str(fmus[role])) for role in roles.ROLES}


def jacobi_loop(fmus, n, *, steps=None, zero_start=False, parameters=None):
    """n Jacobi steps of the three FMUs; returns ``{"role.output": values after each step}``.

    steps(k) -> (t_k, h_k); default (k h, h).  zero_start: the inputs of the first step are 0 /
    False (fmpy.ssp) instead of the outputs after initialisation (the master, libcosim).
    parameters: {role: {name: value}}."""
    steps = steps or (lambda k: (k * H, H))
    s = {role: _Slave(fmus[role], role) for role in roles.ROLES}
    try:
        for role, x in s.items():
            x.fmu.setupExperiment(startTime=0.0)
            for name, value in (parameters or {}).get(role, {}).items():
                x.set(name, value)
            x.fmu.enterInitializationMode()
        links = roles.connections_of(_mds(fmus))
        exchange = [(s[a], o, s[b], i) for a, o, b, i in links]
        if not zero_start:
            for a, o, b, i in exchange:
                b.set(i, a.get(o))
        for x in s.values():
            x.fmu.exitInitializationMode()
        if zero_start:
            for _, _, b, i in exchange:
                b.set(i, 0.0)
        out = {f"{r}.{name}": [] for r, x in s.items() for name in x.outputs}
        for k in range(n):
            t, h = steps(k)
            for x in s.values():
                x.fmu.doStep(t, h)
            values = [(b, i, a.get(o)) for a, o, b, i in exchange]
            for b, i, value in values:
                b.set(i, value)
            for r, x in s.items():
                for name in x.outputs:
                    out[f"{r}.{name}"].append(x.get(name))
        return {k: np.array(v) for k, v in out.items()}
    finally:
        for x in s.values():
            x.close()


def fmpy_ssp_steps():
    """fmpy.ssp's clock: t accumulated by t += h."""
    state = {"t": 0.0}

    def steps(k):
        t = state["t"]
        state["t"] = t + H
        return t, H

    return steps


def libcosim_steps(k):
    """libcosim's clock: integer nanoseconds, converted per step (cosim/time.hpp)."""
    t0, t1 = (k * 1_000_000) / 1e9, ((k + 1) * 1_000_000) / 1e9
    return t0, t1 - t0


def assert_walking(theta, tau, stance, theta_ref=None):
    for a in (theta, tau):
        assert np.all(np.isfinite(a))
    stance = np.asarray(stance).astype(bool)
    assert stance.any() and (~stance).any()
    assert np.count_nonzero(np.diff(stance.astype(int))) >= 1
    assert np.max(np.abs(tau)) > 1.0
    assert np.all(np.abs(theta) < 2.0)  # rad: a knee, not a runaway
    if theta_ref is not None:
        assert np.max(theta_ref) - np.min(theta_ref) > 0.5  # the swing bump was walked


# ------------------------------------------------------------------------------------------------
# container FMU
# ------------------------------------------------------------------------------------------------

def test_container_validates_and_is_documented(container, fmus):
    assert container.name == "GacppWalkOn.fmu"
    assert validate_fmu(str(container)) == []
    md = read_model_description(str(container))
    assert md.coSimulation.modelIdentifier == "container_fmu"
    de = md.defaultExperiment
    assert (float(de.startTime), float(de.stopTime), float(de.stepSize)) == (0.0, packaging.STOP_TIME, H)
    vs = {v.name: v for v in md.modelVariables}
    # the workaround of fmpy's value-reference shift: time first, at value reference 0
    assert md.modelVariables[0].name == "time" and md.modelVariables[0].valueReference == 0
    assert [v.valueReference for v in md.modelVariables] == list(range(len(md.modelVariables)))
    for name, unit in [("theta_ref", "rad"), ("theta", "rad"), ("tau", "N.m"), ("d_hat", "N.m"),
                       ("omega", "rad/s")]:
        assert vs[name].causality == "output" and vs[name].unit == unit, name
    assert vs["stance"].type == "Boolean" and vs["stance"].causality == "output"
    units = {u.name for u in md.unitDefinitions}
    assert {v.unit for v in md.modelVariables if v.unit} <= units
    # every component output is exposed
    for role, path in fmus.items():
        for v in read_model_description(str(path)).modelVariables:
            if v.causality == "output":
                assert v.name in vs, f"{role}.{v.name}"
    for p in ("controller.mode", "plant.scenario", "plant.delay"):
        assert vs[p].causality == "parameter"
    with zipfile.ZipFile(container) as z:
        names = z.namelist()
        config = json.loads(z.read("resources/container.json"))
    assert "Container.zip" not in names  # fmpy zips the archive into itself; dropped
    # only the platforms on which every component has a binary (pythonfmu: linux64, win64)
    platforms = {n.split("/")[1] for n in names if n.startswith("binaries/")}
    for path in fmus.values():
        with zipfile.ZipFile(path) as z:
            assert platforms <= {n.split("/")[1] for n in z.namelist() if n.startswith("binaries/")}
    assert "linux64" in platforms
    assert {c["variableType"] for c in config["connections"]} == {"Float64", "Boolean"}
    assert len(config["connections"]) == len(roles.connections_of(_mds(fmus)))
    assert config["fixedStepSize"] == H and config["parallelDoStep"] is False


def test_container_simulates_the_walking_loop_with_defaults(container):
    res = simulate_fmu(str(container))  # fmpy's defaults: stop 4 s, output interval 4 ms
    assert res["time"][-1] == pytest.approx(packaging.STOP_TIME)
    assert len(res) == 1001
    assert_walking(res["theta"], res["tau"], res["stance"], res["theta_ref"])
    # the gait switches at 1, 2, 3 and 4 s
    switches = res["time"][1:][np.diff(res["stance"].astype(int)) != 0]
    np.testing.assert_allclose(switches, [1.0, 2.0, 3.0, 4.0], atol=4e-3)


def test_container_is_the_masters_jacobi_run_bit_for_bit(container, master):
    ref = master("jacobi")
    every_ms = simulate_fmu(str(container), output_interval=H)
    default = simulate_fmu(str(container))
    n = int(round(packaging.STOP_TIME / H))
    assert len(every_ms) == n + 1
    for res, stride in ((every_ms, 1), (default, 4)):
        rows = np.arange(len(res)) * stride
        assert np.array_equal(res["time"], ref["time"][rows])
        for name in res.dtype.names:
            np.testing.assert_array_equal(res[name].astype(float), ref[name][rows].astype(float), err_msg=name)


def test_container_without_plant_delay_is_the_gauss_seidel_loop(container, master):
    """Jacobi adds one sample between controller and plant; the walkon plant's delay is one
    sample: with it off, the container repeats the contract's default loop exactly."""
    gs = master("gauss-seidel")
    res = simulate_fmu(str(container), start_values={"plant.delay": 0}, output_interval=H)
    n = len(res) - 1
    md = read_model_description(str(container))
    owner = {v.name: v.description.split(":")[0] for v in md.modelVariables if v.causality == "output"}
    for name in res.dtype.names:
        got = res[name].astype(float)
        if owner.get(name) == "controller":
            # a Gauss-Seidel row k holds the torque computed at t_k; the container shows it at t_k+1
            np.testing.assert_array_equal(got[1:], gs[name][:n], err_msg=name)
        else:
            np.testing.assert_array_equal(got, gs[name][:n + 1].astype(float), err_msg=name)


def test_container_parameters_are_baked_as_start_values(project_fmus, tmp_path, master):
    path = packaging.build_container(project_fmus, tmp_path, parameters={"plant": {"delay": 0}})
    md = read_model_description(str(path))
    assert next(v for v in md.modelVariables if v.name == "plant.delay").start == "0"
    assert validate_fmu(str(path)) == []
    res = simulate_fmu(str(path), stop_time=0.5, output_interval=H)
    np.testing.assert_array_equal(res["theta"], master("gauss-seidel")["theta"][:len(res)])
    with pytest.raises(ValueError, match="no parameter 'nope'"):
        packaging.build_container(project_fmus, tmp_path, parameters={"plant.nope": 1})


# ------------------------------------------------------------------------------------------------
# SSP
# ------------------------------------------------------------------------------------------------

def test_ssp_structure(ssp, fmus):
    assert ssp.name == "GacppWalkOn.ssp"
    ssd = read_ssd(str(ssp), validate=True)  # against the SSP 1.0 schema shipped with fmpy
    comps = {c.name: c for c in ssd.system.elements}
    assert set(comps) == set(roles.ROLES)
    with zipfile.ZipFile(ssp) as z:
        names = set(z.namelist())
        root = ET.fromstring(z.read("SystemStructure.ssd"))
    for role, c in comps.items():
        assert c.source == f"resources/{fmus[role].name}" and c.source in names
    ns = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
          "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon"}
    conns = root.findall(".//ssd:Connections/ssd:Connection", ns)
    assert len(conns) == len(roles.connections_of(_mds(fmus)))
    for c in conns:
        assert c.get("startElement") in comps and c.get("endElement") in comps
    connectors = {(comp.get("name"), c.get("name")): c
                  for comp in root.findall(".//ssd:Component", ns)
                  for c in comp.findall("ssd:Connectors/ssd:Connector", ns)}
    assert connectors[("plant", "theta")].find("ssc:Real", ns).get("unit") == "rad"
    assert connectors[("controller", "tau")].find("ssc:Real", ns).get("unit") == "N.m"
    assert connectors[("pattern", "stance")].find("ssc:Boolean", ns) is not None
    units = {u.name for u in ssd.units}
    assert {"rad", "N.m", "rad/s"} <= units
    exp = ssp_tools.read_ssp_experiment(ssp)
    assert (exp["start_time"], exp["stop_time"], exp["step_size"]) == (0.0, packaging.STOP_TIME, H)


def test_ssp_under_fmpy_is_jacobi_with_zero_start(ssp, fmus, master):
    res = ssp_tools.run_ssp_fmpy(ssp, stop_time=SSP_STEPS * H)
    assert len(res) == SSP_STEPS  # run_ssp_fmpy works around the extra step of `while t < stop`
    assert_walking(res["plant.theta"], res["controller.tau"], res["pattern.stance"])
    # the scheme, reproduced bit for bit: Jacobi, connectors start at 0/False, t accumulated
    ref = jacobi_loop(fmus, SSP_STEPS, steps=fmpy_ssp_steps(), zero_start=True)
    for name, values in ref.items():
        np.testing.assert_array_equal(res[name].astype(float), values.astype(float), err_msg=name)
    # ... labelled with the start of the step
    np.testing.assert_allclose(res["time"], np.arange(SSP_STEPS) * H, rtol=0, atol=1e-12)
    # the zero start is its only difference from the master's Jacobi run: the same loop with the
    # exchange after initialisation is that run (rows t_1..t_n), bit for bit
    jac = master("jacobi")
    same = jacobi_loop(fmus, SSP_STEPS, steps=fmpy_ssp_steps())
    for name in ("plant.theta", "controller.tau", "pattern.theta_ref", "plant.omega"):
        np.testing.assert_array_equal(same[name], jac[name.split(".")[1]][1:SSP_STEPS + 1], err_msg=name)
    # ... and the zero start changes the first step: the plant (stance = False) steps in swing
    assert res["plant.J"][0] < 0.5 * jac["J"][1]  # swing inertia where the master has stance
    assert np.max(np.abs(res["plant.theta"] - jac["theta"][1:SSP_STEPS + 1])) > 1e-6


def test_ssp_with_system_outputs_runs_in_fmpy_only(project_fmus, tmp_path):
    path = packaging.build_ssp(project_fmus, tmp_path, system_outputs=True)
    res = ssp_tools.run_ssp_fmpy(path, stop_time=0.05)
    for name in ("theta", "tau", "theta_ref", "stance", "d_hat"):
        role = {"theta": "plant", "tau": "controller", "theta_ref": "pattern", "stance": "pattern",
                "d_hat": "controller"}[name]
        np.testing.assert_array_equal(res[name], res[f"{role}.{name}"])
    pytest.importorskip("libcosimpy")
    with pytest.raises(RuntimeError, match="endElement"):
        ssp_tools.run_ssp_libcosim(path, stop_time=0.01)


def test_ssp_under_libcosim_is_jacobi_on_a_nanosecond_clock(ssp, fmus, master):
    pytest.importorskip("libcosimpy", reason=f"needs {ssp_tools.LIBCOSIMPY_REQUIREMENT}")
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level

    log_output_level(CosimLogLevel.ERROR)
    res = ssp_tools.run_ssp_libcosim(ssp, stop_time=SSP_STEPS * H)
    assert len(res["time"]) == SSP_STEPS
    np.testing.assert_allclose(res["time"], np.arange(1, SSP_STEPS + 1) * H, rtol=0, atol=1e-12)
    assert_walking(res["plant.theta"], res["controller.tau"], res["pattern.stance"])
    # the scheme, reproduced bit for bit: Jacobi from the exchange after initialisation, with
    # libcosim's step sizes
    ref = jacobi_loop(fmus, SSP_STEPS, steps=libcosim_steps)
    for name, values in ref.items():
        np.testing.assert_array_equal(res[name].astype(float), values.astype(float), err_msg=name)
    # those step sizes are all that separates it from the master's Jacobi run
    hs = np.array([libcosim_steps(k)[1] for k in range(SSP_STEPS)])
    assert np.count_nonzero(hs != H) > SSP_STEPS // 2 and np.max(np.abs(hs - H)) < 2e-16
    jac = master("jacobi")
    np.testing.assert_array_equal(res["pattern.stance"], jac["stance"][1:SSP_STEPS + 1])
    np.testing.assert_allclose(res["pattern.theta_ref"], jac["theta_ref"][1:SSP_STEPS + 1], rtol=0, atol=1e-14)
    first = int(np.argmax(res["controller.tau"] != jac["tau"][1:SSP_STEPS + 1]))
    assert first > 0  # identical at first, then the rounding of h shows
    np.testing.assert_array_equal(res["plant.theta"][:first], jac["theta"][1:first + 1])


def test_ssp_parameter_bindings_apply_in_both_tools(project_fmus, fmus, tmp_path):
    """build_ssp(parameters=...) writes inline parameter bindings: libcosim applies them itself,
    fmpy.ssp ignores them and gets them from run_ssp_fmpy as its parameter_set."""
    n, off = 300, {"plant": {"delay": 0}}
    path = packaging.build_ssp(project_fmus, tmp_path, parameters=off, stop_time=n * H)
    assert ssp_tools.read_ssp_experiment(path)["parameters"] == {"plant.delay": ("Integer", "0")}
    res = ssp_tools.run_ssp_fmpy(path)
    ref = jacobi_loop(fmus, n, steps=fmpy_ssp_steps(), zero_start=True, parameters=off)
    np.testing.assert_array_equal(res["plant.tau_applied"], ref["plant.tau_applied"])
    assert not np.array_equal(ref["plant.tau_applied"],
                              jacobi_loop(fmus, n, steps=fmpy_ssp_steps(), zero_start=True)["plant.tau_applied"])
    pytest.importorskip("libcosimpy", reason=f"needs {ssp_tools.LIBCOSIMPY_REQUIREMENT}")
    lc = ssp_tools.run_ssp_libcosim(path, variables=["plant.tau_applied", "plant.theta"])
    ref = jacobi_loop(fmus, n, steps=libcosim_steps, parameters=off)
    np.testing.assert_array_equal(lc["plant.tau_applied"], ref["plant.tau_applied"])
    np.testing.assert_array_equal(lc["plant.theta"], ref["plant.theta"])


def test_build_all_without_packages_builds_no_container(tmp_path):
    """``build_all(packages=False)`` leaves out the container and the SSP (the parameter was once
    overwritten by a list of folders, and both were always built)."""
    built = build_all(tmp_path, packages=False, references=False)
    assert "GacppWalkOn.fmu" not in built and "GacppWalkOn.ssp" not in built
    assert not (tmp_path / "GacppWalkOn.fmu").exists() and not (tmp_path / "GacppWalkOn.ssp").exists()
    assert (tmp_path / "GacppController.fmu").is_file() and not list(tmp_path.glob("*_ref.csv"))


def test_the_packaged_loop_as_built_is_the_projects_loop_in_the_container_and_libcosim(project_fmus, fmus,
                                                                                       master, tmp_path):
    """`gacpp build`'s container and SSP (the plant's one-sample delay off: the Jacobi exchange
    is that delay) give `gacpp simulate`'s trajectory: the container bit for bit, libcosim to
    1e-9 rad; fmpy.ssp differs by its zero start only (README, "The packaged systems in other
    tools")."""
    gs = master("gauss-seidel")
    n = SSP_STEPS
    container = packaging.build_container(project_fmus, tmp_path / "c", parameters=PACKAGED_PARAMETERS)
    res = simulate_fmu(str(container), stop_time=n * H, output_interval=H)
    np.testing.assert_array_equal(res["theta"], gs["theta"][:n + 1])
    path = packaging.build_ssp(project_fmus, tmp_path / "s", parameters=PACKAGED_PARAMETERS, stop_time=n * H)
    fm = ssp_tools.run_ssp_fmpy(path)
    assert 1e-4 < np.max(np.abs(fm["plant.theta"][:n] - gs["theta"][1:n + 1])) < 0.05
    pytest.importorskip("libcosimpy", reason=f"needs {ssp_tools.LIBCOSIMPY_REQUIREMENT}")
    lc = ssp_tools.run_ssp_libcosim(path, variables=["plant.theta"])
    np.testing.assert_allclose(lc["plant.theta"], gs["theta"][1:n + 1], rtol=0, atol=1e-9)


def test_ecos_runs_the_built_ssp_with_no_options_as_gacpp_simulate(project_fmus):
    """The Ecos engine applies an SSP parameter set only when it is named on its command line;
    the packaged plant has its delay off in its own start values, so ecos with no option gives the
    Gauss-Seidel loop of `gacpp simulate` (to its CSV's 6 decimals)."""
    if ecos_binary() is None:
        pytest.skip("ecospy is not installed")
    n = 2000
    try:
        data = run_ssp_ecos(project_fmus["GacppWalkOn.ssp"], stop_time=n * H, step_size=H)
    except RuntimeError as exc:
        if "libtbb" in str(exc):
            pytest.skip(f"ecos needs Debian's libtbb12: {exc}")
        raise
    ref = run_cosimulation(duration=n * H, build_dir=project_fmus["dir"])
    # ecos's row k holds the values at t_k; a Jacobi controller's torque at t_k is the one it
    # computed from the inputs at t_(k-1), the master's row k - 1
    np.testing.assert_allclose(data["plant.theta"][1:n], ref.data["theta"][1:n], rtol=0, atol=1e-6)
    np.testing.assert_allclose(data["controller.tau"][1:n], ref.data["tau"][:n - 1], rtol=0, atol=1e-5)


def test_the_all_native_container_runs_under_fmpy_simulate_with_no_python_inside(project_fmus, tmp_path):
    """build/GacppWalkOnC.fmu: the C FMUs of the three roles in one container; `fmpy simulate`
    runs it and exits 0, no inner FMU carries Python, and its walkon loop is `gacpp simulate`'s
    all-native loop (the packaged plant's delay effect off: the Jacobi exchange is that sample)."""

    if f"{NATIVE_SYSTEM}.fmu" not in project_fmus:
        pytest.skip("the C FMUs are not built here (no C compiler)")
    container = project_fmus[f"{NATIVE_SYSTEM}.fmu"]
    with zipfile.ZipFile(container) as z:
        names = z.namelist()
    inner = {n.split("/")[1] for n in names if n.count("/") >= 2 and n.startswith("resources/")}
    assert inner == set(NATIVE_MODELS.values())
    assert not any(n.endswith(".py") or "pythonfmu" in n or "libpython" in n for n in names)
    out = tmp_path / "walk.csv"
    fmpy_cli = Path(sys.executable).with_name("fmpy")
    r = subprocess.run([str(fmpy_cli), "simulate", str(container), "--output-interval", "0.001", "--output-file",
                        str(out)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    data = np.genfromtxt(out, delimiter=",", names=True)
    stop = packaging.STOP_TIME
    n = int(round(stop / H))
    ref = run_cosimulation(duration=stop + H, fmus={r_: project_fmus[m] for r_, m in NATIVE_MODELS.items()})
    np.testing.assert_allclose(data["theta"][1:n], ref.data["theta"][1:n], rtol=0, atol=1e-12)
