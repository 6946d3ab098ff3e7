"""FMI 3.0 FMUs in every role of the loop, mixed with FMI 2.0 ones (gacpp/cosim/role_fmu.py,
the C loop's FMI 3.0 calls): the same trajectories as the FMI 2.0 builds of the same models."""

import subprocess
import sys
import zipfile

import numpy as np
import pytest

from gacpp.cosim.fmu_engine import run_cosimulation
from gacpp.errors import FmuError

pytestmark = pytest.mark.integration

NATIVE = {"controller": "GacppControllerC", "plant": "ExoKneeIdealC", "pattern": "GaitPatternC"}


def _fmus(project_fmus, fmi3_roles, native_roles=tuple(NATIVE)):
    out = {}
    for role, model in NATIVE.items():
        if role in fmi3_roles:
            out[role] = project_fmus[f"fmi3/{model}"]
        elif role in native_roles:
            out[role] = project_fmus[model]
    return out


@pytest.fixture(scope="module", autouse=True)
def _need_fmi3(project_fmus):
    if "fmi3/GacppControllerC" not in project_fmus:
        pytest.skip("the C FMUs are not built here (no C compiler)")


def _same(a, b):
    assert list(a.data) == list(b.data)
    for name in a.data:
        np.testing.assert_array_equal(a.data[name], b.data[name], err_msg=name)


def test_the_all_fmi3_ideal_loop_equals_the_fmi2_native_loop(project_fmus):
    a = run_cosimulation(scenario="ideal", duration=4.0, fmus=_fmus(project_fmus, tuple(NATIVE)))
    b = run_cosimulation(scenario="ideal", duration=4.0, fmus=_fmus(project_fmus, ()))
    assert a.summary["master_loop"] == "c" and a.summary["stable"]
    _same(a, b)


@pytest.mark.parametrize("role", tuple(NATIVE))
def test_one_fmi3_fmu_among_fmi2_ones(project_fmus, role):
    a = run_cosimulation(scenario="ideal", duration=2.0, fmus=_fmus(project_fmus, (role,)))
    b = run_cosimulation(scenario="ideal", duration=2.0, fmus=_fmus(project_fmus, ()))
    _same(a, b)


def test_an_fmi3_controller_runs_with_the_python_plant_and_pattern(project_fmus):
    a = run_cosimulation(duration=3.0, fmus={"controller": project_fmus["fmi3/GacppControllerC"]},
                         build_dir=project_fmus["dir"], sets=["controller.mode=hybrid", "plant.seed=2"])
    b = run_cosimulation(duration=3.0, fmus={"controller": project_fmus["GacppControllerC"]},
                         build_dir=project_fmus["dir"], sets=["controller.mode=hybrid", "plant.seed=2"])
    assert a.summary["stable"]
    _same(a, b)


def test_the_python_loop_drives_fmi3_fmus_as_the_c_loop(project_fmus, monkeypatch):
    fmus = _fmus(project_fmus, tuple(NATIVE))
    c = run_cosimulation(scenario="ideal", duration=1.0, fmus=fmus)
    monkeypatch.setenv("GACPP_MASTER_LOOP", "python")
    py = run_cosimulation(scenario="ideal", duration=1.0, fmus=fmus)
    assert py.summary["master_loop"] == "python"
    _same(c, py)


def test_an_fmi3_enumeration_parameter_takes_its_name(project_fmus):
    fmus = _fmus(project_fmus, ("controller",))
    a = run_cosimulation(mode="dob", scenario="ideal", duration=0.5, fmus=fmus, sets=["controller.nominal=swing"])
    b = run_cosimulation(mode="dob", scenario="ideal", duration=0.5, fmus=_fmus(project_fmus, ()),
                         sets=["controller.nominal=swing"])
    _same(a, b)


@pytest.mark.parametrize("role", tuple(NATIVE))
def test_check_role_passes_on_each_fmi3_fmu(project_fmus, role):
    r = subprocess.run([sys.executable, "-m", "gacpp", "check", "--strict", "--role", role,
                        str(project_fmus[f"fmi3/{NATIVE[role]}"])], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout
    assert "FMI 3.0 co-simulation" in r.stdout and f"fills the {role} role" in r.stdout


def _edited(fmu, out, replacements):
    """A copy of ``fmu`` whose modelDescription.xml has each ``old -> new`` replacement made."""
    with zipfile.ZipFile(fmu) as zin, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            data = zin.read(item)
            if item.filename == "modelDescription.xml":
                text = data.decode()
                for old, new in replacements:
                    assert old in text, old
                    text = text.replace(old, new, 1)
                data = text.encode()
            zout.writestr(item, data)
    return out


def test_an_fmi3_enumeration_input_fed_by_another_role_is_refused(project_fmus, tmp_path):
    """FMI 3.0 sets an Enumeration with fmi3SetInt64; the loop's integer blocks are Int32, so a
    linked Enumeration input is refused by name instead of being set with the wrong call."""
    pattern = _edited(project_fmus["fmi3/GaitPatternC"], tmp_path / "GaitPatternC.fmu", [
        ("  </ModelVariables>", '    <Int32 name="gear" valueReference="900" causality="output" '
                                'variability="discrete" initial="exact" start="1" />\n  </ModelVariables>'),
        ("  <ModelStructure>\n", '  <ModelStructure>\n    <Output valueReference="900" dependencies="" />\n')])
    plant = _edited(project_fmus["fmi3/ExoKneeIdealC"], tmp_path / "ExoKneeIdealC.fmu", [
        ("  </UnitDefinitions>\n", '  </UnitDefinitions>\n  <TypeDefinitions>\n    <EnumerationType name="Gear">'
                                   '<Item name="low" value="1" /><Item name="high" value="2" /></EnumerationType>\n'
                                   '  </TypeDefinitions>\n'),
        ("  </ModelVariables>", '    <Enumeration name="gear" valueReference="900" declaredType="Gear" '
                                'causality="input" variability="discrete" start="1" />\n  </ModelVariables>')])
    fmus = {**_fmus(project_fmus, ("controller",)), "pattern": pattern, "plant": plant}
    with pytest.raises(FmuError, match=r"plant\.gear is an FMI 3\.0 Enumeration input"):
        run_cosimulation(mode="gacpp", scenario="ideal", duration=0.1, fmus=fmus)
