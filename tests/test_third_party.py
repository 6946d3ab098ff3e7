"""Third-party plants in the loop: every export style of tests/third_party takes the plant role
with a map and no wrapper, through `gacpp check`, `gacpp simulate` and the library.

The FMUs are knee plants with the physics of the project's `ideal` plant, written the way a
Modelica tool exports them (tests/third_party/README.md). The contract-named one is the
reference: every other style must give its loop.
"""

import csv
import json
import subprocess
import sys
import zipfile

import numpy as np
import pytest
from third_party.build import build_all

from gacpp.cosim.fmu_engine import run_cosimulation
from gacpp.cosim.master import CoSimulation
from gacpp.cosim.ssp import ecos_binary, run_ssp_ecos, run_ssp_libcosim
from gacpp.errors import ContractError
from gacpp.fmu.packaging import package_system

pytestmark = pytest.mark.integration

COMPONENT_MAP = {"tau": "torque.tau", "stance": "phase.stance", "theta": "inertia.phi", "omega": "inertia.w"}
MAPS = {"ComponentKnee": COMPONENT_MAP, "BothKnee": COMPONENT_MAP}
CS_STYLES = ("ContractKnee", "ComponentKnee", "NoStanceKnee", "DegKnee", "FixedStepKnee", "LenientKnee", "BothKnee")


@pytest.fixture(scope="module")
def plants(tmp_path_factory):
    return build_all(tmp_path_factory.mktemp("third_party"))


def _run(project_fmus, plant, style, duration=4.0, **kw):
    fmus = {"controller": project_fmus["GacppControllerC"], "pattern": project_fmus["GaitPatternC"], "plant": plant}
    return run_cosimulation(scenario="ideal", duration=duration, fmus=fmus, maps={"plant": MAPS.get(style, {})}, **kw)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "gacpp", *args], capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def reference(project_fmus, plants):
    return _run(project_fmus, plants["ContractKnee"], "ContractKnee")


@pytest.mark.parametrize("style", CS_STYLES[1:])
def test_every_style_gives_the_contract_plants_loop(project_fmus, plants, reference, style):
    """Names mapped, units converted (deg, deg/s, kN.m), no stance input, a 0.5-ms solver
    stepped twice per sample: the same loop as the contract-named plant. The columns keep the
    contract's names and SI units."""
    res = _run(project_fmus, plants[style], style)
    assert res.summary["stable"] and "error" not in res.summary
    assert res.units["theta"] == "rad" and res.units["omega"] == "rad/s"
    for name in ("theta", "omega", "tau"):
        np.testing.assert_allclose(res.data[name], reference.data[name], rtol=0, atol=1e-9, err_msg=f"{style} {name}")
    assert abs(res.summary["rms_error_deg"] - reference.summary["rms_error_deg"]) < 1e-6


def test_the_reference_loop_tracks_like_the_projects_ideal_plant(project_fmus, reference):
    ideal = _run(project_fmus, project_fmus["ExoKneeIdealC"], "ExoKneeIdealC")
    np.testing.assert_allclose(reference.data["theta"], ideal.data["theta"], rtol=0, atol=1e-8)
    assert reference.summary["rms_error_deg"] < 0.06


def test_a_plant_in_degrees_records_radians_and_its_own_extra_outputs_in_their_units(project_fmus, plants):
    res = _run(project_fmus, plants["ComponentKnee"], "ComponentKnee", duration=0.5)
    assert "inertia.phi" not in res.data and "theta" in res.data
    assert res.units["inertia.a"] == "rad/s2" and res.units["damper.w_rel"] == "rad/s"


def test_check_names_the_candidate_and_passes_with_the_map(plants):
    r = _cli("check", "--role", "plant", str(plants["ComponentKnee"]))
    assert r.returncode == 1, r.stdout
    assert "candidates: inertia.phi (output, rad)" in r.stdout and "cannot fill the plant role" in r.stdout
    assert "--map plant.theta=inertia.phi" in r.stdout
    maps = [f"--map=plant.{k}={v}" for k, v in COMPONENT_MAP.items()]
    r = _cli("check", "--role", "plant", str(plants["ComponentKnee"]), *maps)
    assert r.returncode == 0, r.stdout
    assert "fills the plant role (tau=torque.tau, theta=inertia.phi, omega=inertia.w, stance=phase.stance)" in r.stdout


@pytest.mark.parametrize("style, warning", [
    ("ContractKnee", None),
    ("NoStanceKnee", "no stance input: the plant decides its phase itself"),
    ("DegKnee", "theta: converted from deg (factor 0.0174533) to rad"),
    ("FixedStepKnee", "steps at 0.0005 s only: stepped 2 times per communication step of 0.001 s"),
    ("LenientKnee", "the FMU does not check its calling sequence"),
])
def test_check_exits_0_with_the_warnings_that_apply(plants, style, warning):
    r = _cli("check", "--role", "plant", "--json", str(plants[style]))
    assert r.returncode == 0, r.stdout
    checks = json.loads(r.stdout)
    assert all(c["ok"] for c in checks)
    warnings = [c["detail"] for c in checks if c["warning"] and c["name"] != "host"]
    if warning is None:
        assert warnings == []
    else:
        assert any(warning in w for w in warnings), warnings


def test_check_steps_at_the_loops_step_and_strict_fails_on_lenient(plants):
    r = _cli("check", "--role", "plant", "--json", str(plants["FixedStepKnee"]))
    seq = next(c for c in json.loads(r.stdout) if c["name"] == "sequence")
    assert "200 steps of 0.001 s (2 of the FMU's each)" in seq["detail"]
    r = _cli("check", "--role", "plant", "--strict", str(plants["LenientKnee"]))
    assert r.returncode == 1 and "FAIL  LenientKnee.fmu: illegal-calls" in r.stdout


def test_an_fmus_own_printf_reason_reaches_the_error(project_fmus, plants):
    """Forcing one step per sample on the 0.5-ms plant: its FMI-style message (a printf format
    with variadic arguments) arrives formatted, not as '%s'."""
    fmus = {"controller": project_fmus["GacppControllerC"], "pattern": project_fmus["GaitPatternC"],
            "plant": plants["FixedStepKnee"]}
    res = run_cosimulation(scenario="ideal", duration=0.01, fmus=fmus, sets=["plant.substeps=1"])
    assert "h = 0.001 s refused: the solver steps at 0.0005 s only" in res.summary["error"]
    assert "%" not in res.summary["error"]


def test_no_whole_number_of_substeps_is_refused_naming_both_steps(project_fmus, plants):
    fmus = {"controller": project_fmus["GacppControllerC"], "pattern": project_fmus["GaitPatternC"],
            "plant": plants["FixedStepKnee"]}
    with pytest.raises(ContractError, match=r"it steps at 0.0005 s only.*0.0007 s"):
        CoSimulation(fmus, {"controller": {"Ts": 0.0007}, "pattern": {"preview_s": 0.0014}})


def test_simulate_with_a_map_on_the_command_line(project_fmus, plants, tmp_path):
    args = ["simulate", "--plant", str(plants["ComponentKnee"]), "--scenario", "ideal", "--duration", "2",
            "--controller-fmu", str(project_fmus["GacppControllerC"]), "--pattern", str(project_fmus["GaitPatternC"]),
            "--out", str(tmp_path), "--no-plot"] + [f"--map=plant.{k}={v}" for k, v in COMPONENT_MAP.items()]
    r = _cli(*args)
    assert r.returncode == 0, r.stderr
    header = (tmp_path / "result.csv").read_text().splitlines()[0]
    assert "theta [rad]" in header and "omega [rad/s]" in header and "inertia.phi" not in header
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["stable"] is True


# ------------------------------------------------------------------------------------------------
# the packaged system: gacpp package, run by Jacobi engines with no options
# ------------------------------------------------------------------------------------------------
def _rms_deg(data, theta="plant.theta", convert=1.0):
    e = data["pattern.theta_ref"] - data[theta] * convert
    return float(np.degrees(np.sqrt(np.mean(e ** 2))))


@pytest.mark.parametrize("style", ["ContractKnee", "ComponentKnee", "NoStanceKnee", "DegKnee", "LenientKnee",
                                   "BothKnee"])
def test_the_packaged_ssp_runs_in_libcosim_within_2x_of_simulate(project_fmus, plants, reference, style, tmp_path):
    fmus = {"controller": project_fmus["GacppControllerC"], "pattern": project_fmus["GaitPatternC"],
            "plant": plants[style]}
    written = package_system(fmus, tmp_path, maps={"plant": MAPS.get(style, {})}, formats=("ssp",))
    data = run_ssp_libcosim(written["ssp"], stop_time=4.0)
    theta = f"plant.{MAPS.get(style, {}).get('theta', 'theta')}"
    rms = _rms_deg(data, theta, np.pi / 180 if style == "DegKnee" else 1.0)
    tau = data["controller.tau"]
    assert np.isfinite(rms) and np.abs(tau).max() < 115.0, (style, rms)
    assert rms <= 2 * reference.summary["rms_error_deg"], (style, rms, reference.summary["rms_error_deg"])


def test_the_package_command_writes_the_ssp_and_refuses_what_the_container_cannot_hold(project_fmus, plants,
                                                                                       tmp_path):
    r = _cli("package", "--plant", str(plants["DegKnee"]), "--out", str(tmp_path / "deg"),
             "--build-dir", str(project_fmus["dir"]))
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "deg" / "GacppWalkOn.ssp").is_file() and not (tmp_path / "deg" / "GacppWalkOn.fmu").exists()
    assert "container not written" in r.stderr and "need a unit conversion" in r.stderr
    assert "fmpy.ssp does not" in r.stderr  # it reads the LinearTransformation and never applies it

    ssd = zipfile.ZipFile(tmp_path / "deg" / "GacppWalkOn.ssp").read("SystemStructure.ssd").decode()
    assert ssd.count("LinearTransformation") == 2  # theta (deg -> rad) and tau (N.m -> kN.m)
    r = _cli("package", "--plant", str(plants["FixedStepKnee"]), "--out", str(tmp_path / "fx"),
             "--build-dir", str(project_fmus["dir"]))
    assert r.returncode == 1 and "steps at 0.0005 s only" in r.stderr
    assert not (tmp_path / "fx").exists() or not any((tmp_path / "fx").iterdir())


def test_the_packaged_ssp_runs_in_ecos_with_no_options(project_fmus, plants, reference, tmp_path):
    if ecos_binary() is None:
        pytest.skip("ecospy is not installed")
    fmus = {"controller": project_fmus["GacppControllerC"], "pattern": project_fmus["GaitPatternC"],
            "plant": plants["DegKnee"]}
    ssp = package_system(fmus, tmp_path, formats=("ssp",))["ssp"]
    try:
        data = run_ssp_ecos(ssp, stop_time=4.0, step_size=1e-3)
    except RuntimeError as exc:
        if "libtbb" in str(exc):
            pytest.skip(f"ecos needs Debian's libtbb12: {exc}")
        raise
    rms = _rms_deg(data, "plant.theta", np.pi / 180)
    assert np.abs(data["controller.tau"]).max() < 115.0
    assert rms <= 2 * reference.summary["rms_error_deg"], rms


# ------------------------------------------------------------------------------------------------
# Model Exchange plants in the loop
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("sets, atol", [((), 2e-4), (("plant.solver_step=1e-5",), 1e-9)])
def test_the_model_exchange_export_gives_the_co_simulation_exports_loop(project_fmus, plants, sets, atol):
    """MeKnee and MeKneeCS are one model (with friction state events and sample time events):
    hosted by the loop's ME integrator, CVode at rtol 1e-6 or RK4 at 10 us, it gives the CS
    export's closed loop within the stated tolerance."""
    cs = _run(project_fmus, plants["MeKneeCS"], "MeKneeCS", duration=3.0)
    me = _run(project_fmus, plants["MeKnee"], "MeKnee", duration=3.0, sets=list(sets))
    assert me.summary["stable"] and "error" not in me.summary
    np.testing.assert_allclose(me.data["theta"], cs.data["theta"], rtol=0, atol=atol)
    assert abs(me.summary["rms_error_deg"] - cs.summary["rms_error_deg"]) < 1e-3


def test_an_fmu_with_both_interfaces_gives_one_loop_through_either(project_fmus, plants):
    cs = _run(project_fmus, plants["BothKnee"], "BothKnee", duration=2.0)
    me = _run(project_fmus, plants["BothKnee"], "BothKnee", duration=2.0,
              sets=["plant.interface=me", "plant.solver_step=1e-5"])
    np.testing.assert_allclose(me.data["theta"], cs.data["theta"], rtol=0, atol=1e-9)


def test_check_accepts_a_model_exchange_plant(plants):
    r = _cli("check", "--role", "plant", str(plants["MeKnee"]))
    assert r.returncode == 0, r.stdout
    assert "FMI 2.0 Model Exchange" in r.stdout and "integrated by the host" in r.stdout


def test_a_model_exchange_plant_in_the_python_loop_equals_the_c_loop(project_fmus, plants, monkeypatch):
    c = _run(project_fmus, plants["MeKnee"], "MeKnee", duration=0.5, sets=["plant.solver_step=1e-4"])
    monkeypatch.setenv("GACPP_MASTER_LOOP", "python")
    py = _run(project_fmus, plants["MeKnee"], "MeKnee", duration=0.5, sets=["plant.solver_step=1e-4"])
    assert py.summary["master_loop"] == "python" and c.summary["master_loop"] == "c"
    for name in c.data:
        np.testing.assert_array_equal(py.data[name], c.data[name], err_msg=name)


def test_a_model_exchange_plant_in_the_packaged_ssp_and_not_in_the_container(project_fmus, plants, tmp_path):
    fmus = {"controller": project_fmus["GacppControllerC"], "pattern": project_fmus["GaitPatternC"],
            "plant": plants["MeKnee"]}
    written = package_system(fmus, tmp_path)
    assert "Model Exchange only" in written["container"]

    ssd = zipfile.ZipFile(written["ssp"]).read("SystemStructure.ssd").decode()
    assert 'name="plant"' in ssd and 'implementation="ModelExchange"' in ssd


# ------------------------------------------------------------------------------------------------
# a sweep over a third-party plant: the spec's [map.plant] table
# ------------------------------------------------------------------------------------------------
def _spec(tmp_path, plant, project_fmus, maps=None):
    lines = ['name = "third-party"', "duration = 1.0", "[fmus]", f'plant = "{plant}"',
             f'controller = "{project_fmus["GacppControllerC"]}"', f'pattern = "{project_fmus["GaitPatternC"]}"']
    if maps:
        lines += ["[map.plant]", *[f'{k} = "{v}"' for k, v in maps.items()]]
    lines += ["[sampling]", 'method = "grid"', '[vary."controller.q_cutoff_hz"]', "values = [40.0, 45.0]"]
    path = tmp_path / "spec.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("style", ["ComponentKnee", "DegKnee"])
def test_a_sweep_runs_a_third_party_plant_through_the_specs_map(project_fmus, plants, style, tmp_path):
    spec = _spec(tmp_path, plants[style], project_fmus, MAPS.get(style))
    r = _cli("sweep", str(spec), "--workers", "1", "--out", str(tmp_path / "out"))
    assert r.returncode == 0, r.stderr

    rows = list(csv.DictReader(open(tmp_path / "out" / "results.csv")))
    assert len(rows) == 2 and all(row["stable"] == "true" and not row["error"] for row in rows)
    ref = _run(project_fmus, plants["ContractKnee"], "ContractKnee", duration=1.0, sets=["controller.q_cutoff_hz=45"])
    assert abs(float(rows[1]["rms_error_deg"]) - ref.summary["rms_error_deg"]) < 1e-9


def test_a_sweep_without_the_map_is_refused_before_any_run(project_fmus, plants, tmp_path):
    spec = _spec(tmp_path, plants["ComponentKnee"], project_fmus)
    r = _cli("sweep", str(spec), "--workers", "1", "--out", str(tmp_path / "out"))
    assert r.returncode == 2 and "cannot fill the plant role" in r.stderr and "inertia.phi" in r.stderr
    assert not (tmp_path / "out" / "results.csv").exists()
