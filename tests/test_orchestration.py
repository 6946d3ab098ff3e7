"""The co-simulation master and `gacpp simulate` with FMUs: swapped roles, contract checks, CLI."""

import json
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from gacpp.cosim.fmu_engine import run_cosimulation
from gacpp.cosim.inprocess import make_setup, simulate_inprocess
from gacpp.cosim.master import CoSimulation, FmuError
from gacpp.cosim.roles import ContractError
from gacpp.fmu.builder import build_fmu

pytestmark = pytest.mark.integration

HERE = Path(__file__).parent


def _roles(p):
    return {"controller": p["GacppController"], "plant": p["ExoKneePlant"], "pattern": p["GaitPattern"]}


@pytest.fixture(scope="module")
def alien_plant(tmp_path_factory):
    out = tmp_path_factory.mktemp("alien")
    return build_fmu(HERE / "alien_plant" / "alien_knee_plant.py", out, include_base=False,
                     units={"tau": "N.m", "theta": "rad", "omega": "rad/s"})


@pytest.mark.parametrize("master", ["gauss-seidel", "jacobi"])
def test_orchestrator_equals_inprocess(project_fmus, master):
    res = run_cosimulation(mode="gacpp", scenario="walkon", duration=2.5, fmus=_roles(project_fmus), master=master)
    sets = [] if master == "gauss-seidel" else ["plant.delay_s=0.002"]  # Jacobi adds one sample of delay
    ref = simulate_inprocess(make_setup("gacpp", "walkon", 2.5, sets)).data
    for name in ("theta", "theta_ref", "omega"):
        assert np.max(np.abs(res.data[name] - ref[name])) <= 1e-12, name
    # a Jacobi row holds the controller outputs of the previous step (those the plant receives)
    lag = 0 if master == "gauss-seidel" else 1
    for name in ("tau", "d_hat", "r"):
        np.testing.assert_allclose(res.data[name][lag:], ref[name][:len(ref[name]) - lag], rtol=0, atol=1e-9)
    assert res.summary["engine"] == "fmu" and res.summary["master"] == master


def test_a_longer_sampling_period_keeps_the_preview_two_samples_ahead_in_both_engines(project_fmus):
    """controller.Ts = 2 ms sets the pattern's preview_s to 4 ms (unless set): the FMU engine then
    equals the in-process engine, whose preview is 2 Ts ahead (it was one sample, RMS 0.22 deg
    against 0.10)."""
    sets = ["controller.Ts=0.002", "plant.delay_s=0.002"]
    res = run_cosimulation(mode="gacpp", scenario="walkon", duration=2.0, fmus=_roles(project_fmus), sets=sets,
                           step_size=0.002)
    ref = simulate_inprocess(make_setup("gacpp", "walkon", 2.0, sets)).data
    assert res.config["parameters"]["pattern"]["preview_s"] == 0.004
    for name in ("theta_ref_preview", "theta", "tau"):
        assert np.max(np.abs(res.data[name] - ref[name])) <= 1e-9, name
    kept = run_cosimulation(mode="gacpp", scenario="ideal", duration=0.1, fmus=_roles(project_fmus),
                            sets=["controller.Ts=0.002", "pattern.preview_s=0.003"], step_size=0.002)
    assert kept.config["parameters"]["pattern"]["preview_s"] == 0.003  # a preview set by the user is kept


def test_cosimulation_takes_text_or_numbers_and_names_a_bad_value(project_fmus):
    """CoSimulation's parameters (constructor and per run) go through the one coercion: text or
    numbers give the same run, and a bad value is refused naming role and parameter (it was a
    ctypes TypeError)."""
    roles = _roles(project_fmus)
    text = CoSimulation(roles, {"controller": {"Kp": "600", "mode": "pd"}}).run(0.05)[0]
    typed = CoSimulation(roles, {"controller": {"Kp": 600.0, "mode": 0}}).run(0.05)[0]
    per_run = CoSimulation(roles).run(0.05, parameters={"controller": {"Kp": "600", "mode": "pd"}})[0]
    np.testing.assert_array_equal(text["tau"], typed["tau"])
    np.testing.assert_array_equal(per_run["tau"], typed["tau"])
    with pytest.raises(ValueError, match=r"controller\.Kp='abc': expected a number"):
        CoSimulation(roles, {"controller": {"Kp": "abc"}})
    with pytest.raises(ValueError, match=r"controller\.Kp"):
        CoSimulation(roles).run(0.05, parameters={"controller": {"Kp": "abc"}})


def test_plant_made_elsewhere_runs_unchanged(project_fmus, alien_plant):
    roles = {**_roles(project_fmus), "plant": alien_plant}
    res = run_cosimulation(mode="gacpp", scenario="ideal", duration=3.0, fmus=roles,
                           sets=["controller.allowance=dc"])
    ref = simulate_inprocess(make_setup("gacpp", "ideal", 3.0, ["controller.allowance=dc"])).data
    assert res.summary["stable"]
    # different integrators of the same equations: equal to integration accuracy
    assert np.max(np.abs(res.data["theta"] - ref["theta"])) < 1e-6
    assert "theta_true" not in res.data  # only the outputs that FMU has are recorded


def _tamper(src: Path, dst: Path, old: bytes, new: bytes):
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                assert old in data
                data = data.replace(old, new)
            zout.writestr(item, data)
    return dst


def test_contract_mismatch_is_refused_with_names(project_fmus, tmp_path):
    plant = project_fmus["ExoKneePlant"]
    bad_unit = _tamper(plant, tmp_path / "deg.fmu", b'name="theta" valueReference', b'name="theta" valueReference')
    # change the unit of theta to deg
    with zipfile.ZipFile(plant) as z:
        xml = z.read("modelDescription.xml").decode()
    start = xml.index('name="theta"')
    seg = xml[start:xml.index("</ScalarVariable>", start)]
    bad_unit = _tamper(plant, tmp_path / "deg.fmu", seg.encode(), seg.replace('unit="rad"', 'unit="deg"').encode())
    with pytest.raises(ContractError, match=r"variable 'theta': expected causality output, type Real, unit rad; "
                                            r"found unit deg, which has no entry"):
        CoSimulation({**_roles(project_fmus), "plant": bad_unit})
    renamed = _tamper(plant, tmp_path / "renamed.fmu", b'name="omega"', b'name="omega_knee"')
    with pytest.raises(ContractError, match="variable 'omega'.*no such variable"):
        CoSimulation({**_roles(project_fmus), "plant": renamed})
    with pytest.raises(FmuError, match="not an FMU"):
        (tmp_path / "x.fmu").write_text("hello")
        CoSimulation({**_roles(project_fmus), "plant": tmp_path / "x.fmu"})


def test_bad_parameters_are_refused(project_fmus):
    roles = _roles(project_fmus)
    with pytest.raises(ValueError, match="no parameter 'bogus'"):
        run_cosimulation(duration=0.1, fmus=roles, sets=["plant.bogus=1"])
    with pytest.raises(ValueError, match="causality output"):
        run_cosimulation(duration=0.1, fmus=roles, sets=["plant.theta=1"])
    with pytest.raises(ValueError, match="one of paper, dc"):
        run_cosimulation(duration=0.1, fmus=roles, sets=["controller.allowance=half"])


def test_fmu_error_during_run_is_reported_and_instances_freed(project_fmus):
    # a Q cut-off above Nyquist is refused by the controller at initialisation
    roles = _roles(project_fmus)
    with pytest.raises(FmuError, match="q_cutoff_hz"):
        run_cosimulation(duration=0.1, fmus=roles, sets=["controller.q_cutoff_hz=900"])
    # the instances were freed: the same FMUs run again in this process
    assert run_cosimulation(duration=0.2, fmus=roles).summary["engine"] == "fmu"


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "gacpp.cli", *args], capture_output=True, text=True, cwd=cwd)


def test_cli_simulate_fmu_engine_and_swaps(project_fmus, alien_plant, tmp_path):
    build = tmp_path / "build"
    shutil.copytree(project_fmus["dir"], build)
    r = _cli("simulate", "--duration", "2.5", "--out", "o", "--build-dir", str(build), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    for key in ("rms_error_deg", "max_abs_tau_nm", "saturation_fraction", "chatter_index", "stable", "engine",
                "master", "wall_s", "realtime_factor"):
        assert key in summary
    assert summary["engine"] == "fmu" and (tmp_path / "o" / "plot.png").exists()
    r = _cli("simulate", "--duration", "2.5", "--plant", str(alien_plant), "--scenario", "ideal", "--out", "o2",
             "--build-dir", str(build), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    bad = _cli("simulate", "--plant", str(project_fmus["GaitPattern"]), "--out", "o3", "--build-dir", str(build),
               cwd=tmp_path)
    assert bad.returncode != 0 and "cannot fill the plant role" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1
    missing = _cli("simulate", "--plant", "nope.fmu", "--out", "o4", "--build-dir", str(build), cwd=tmp_path)
    assert missing.returncode != 0 and "not found" in missing.stderr
    badset = _cli("simulate", "--set", "controller.Kp", "--out", "o5", "--build-dir", str(build), cwd=tmp_path)
    assert badset.returncode != 0 and "ROLE.NAME=VALUE" in badset.stderr


def test_cli_build_writes_fmus(tmp_path):
    r = _cli("build", "--out", "b", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    for name in ("GacppController.fmu", "ExoKneePlant.fmu", "GaitPattern.fmu", "GacppController_ref.csv",
                 "GacppController_in.csv", "GaitPattern_ref.opt"):
        assert (tmp_path / "b" / name).is_file(), name
    assert not list((tmp_path / "b").glob("*.tmp"))
