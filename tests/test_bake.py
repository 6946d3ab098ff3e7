"""Start values baked into copies of the project's FMUs (gacpp.fmu.bake): the packaged systems do
not depend on a tool applying an SSP parameter set."""

import zipfile

import numpy as np
import pytest

from gacpp.cosim.fmu_engine import run_cosimulation
from gacpp.errors import FmuError, PackagingError
from gacpp.fmu.bake import START_VALUES, bake_start_values, can_bake
from gacpp.fmu_src.base import slave

pytestmark = pytest.mark.integration


def test_the_slave_base_reads_the_file_the_packager_writes():
    assert slave.START_VALUES == START_VALUES


def test_a_baked_plant_runs_the_loop_of_the_same_parameters_set_by_the_host(project_fmus, tmp_path):
    baked = bake_start_values(project_fmus["ExoKneePlant"], {"delay": 0, "seed": 3, "backlash_arcmin": 2.5},
                              tmp_path / "ExoKneePlant.fmu")
    with zipfile.ZipFile(baked) as z:
        text = z.read(f"resources/{START_VALUES}").decode()
        xml = z.read("modelDescription.xml").decode()
    assert "delay = 0" in text and "backlash_arcmin = 2.5" in text
    seg = xml[xml.index('name="seed"'):]
    assert 'start="3"' in seg[:seg.index("</ScalarVariable>")]
    fmus = {r: project_fmus[m] for r, m in (("controller", "GacppController"), ("pattern", "GaitPattern"))}
    a = run_cosimulation(duration=1.5, fmus={**fmus, "plant": baked})
    b = run_cosimulation(duration=1.5, fmus={**fmus, "plant": project_fmus["ExoKneePlant"]},
                         sets=["plant.delay=0", "plant.seed=3", "plant.backlash_arcmin=2.5"])
    for name in b.data:
        np.testing.assert_array_equal(a.data[name], b.data[name], err_msg=name)


def test_baking_refuses_what_the_fmu_would_refuse(project_fmus, tmp_path):
    plant = project_fmus["ExoKneePlant"]
    with pytest.raises(PackagingError, match="delay = 7 refused: above the maximum 1"):
        bake_start_values(plant, {"delay": 7}, tmp_path / "a.fmu")
    with pytest.raises(PackagingError, match="has no parameter 'theta'"):
        bake_start_values(plant, {"theta": 0.1}, tmp_path / "b.fmu")
    with pytest.raises(ValueError, match="seed"):
        bake_start_values(plant, {"seed": "many"}, tmp_path / "c.fmu")
    assert not (tmp_path / "a.fmu").exists()


def test_only_the_projects_fmus_can_be_baked(project_fmus, tmp_path):
    assert can_bake(project_fmus["ExoKneePlant"]) and can_bake(project_fmus["GacppController"])
    foreign = tmp_path / "foreign.fmu"
    with zipfile.ZipFile(project_fmus["ExoKneeIdealC"]) as z, zipfile.ZipFile(foreign, "w") as out:
        for info in z.infolist():
            if not info.filename.startswith("sources/"):
                out.writestr(info, z.read(info))
    assert not can_bake(foreign)
    with pytest.raises(PackagingError, match="holds its start values in its binary"):
        bake_start_values(foreign, {"J": 0.1}, tmp_path / "x.fmu")


def test_a_bad_baked_file_is_refused_at_instantiation_with_the_reason(project_fmus, tmp_path, caplog):
    baked = bake_start_values(project_fmus["ExoKneePlant"], {"seed": 3}, tmp_path / "ok.fmu")
    bad = tmp_path / "bad.fmu"
    with zipfile.ZipFile(baked) as z, zipfile.ZipFile(bad, "w") as out:
        for info in z.infolist():
            data = z.read(info)
            if info.filename.endswith(START_VALUES):
                data = b"seed = 3\nnot a line\n"
            out.writestr(info, data)

    with pytest.raises(FmuError, match="instantiation failed"):
        run_cosimulation(duration=0.01, fmus={"plant": bad})
    assert "line 2: expected name = value, got 'not a line'" in caplog.text


@pytest.mark.parametrize("model", ["GacppControllerC", "fmi3/GacppControllerC"])
def test_a_baked_c_controller_runs_the_loop_of_the_same_parameters_set_by_the_host(project_fmus, tmp_path, model):
    if model not in project_fmus:
        pytest.skip("the C FMUs are not built here (no C compiler)")
    baked = bake_start_values(project_fmus[model], {"Kp": 500.0, "mode": 2, "feedforward": False},
                              tmp_path / "GacppControllerC.fmu")
    a = run_cosimulation(mode=None, duration=1.0, fmus={"controller": baked}, build_dir=project_fmus["dir"])
    b = run_cosimulation(mode=None, duration=1.0, fmus={"controller": project_fmus[model]},
                         build_dir=project_fmus["dir"],
                         sets=["controller.Kp=500", "controller.mode=hybrid", "controller.feedforward=false"])
    for name in b.data:
        np.testing.assert_array_equal(a.data[name], b.data[name], err_msg=name)


@pytest.mark.parametrize("text, reason", [
    (b"Kp = 2e6\n", "line 1: Kp = 2e6 refused: above the maximum 1000000"),
    (b"# fine\nKd = 0.5\nnope = 1\n", "line 3: no parameter 'nope'"),
    (b"q_order = 2.5\n", "line 1: q_order = 2.5 is not an integer"),
    (b"Kp 600\n", "line 1: expected name = value"),
])
def test_a_bad_baked_file_refuses_the_c_fmus_instantiation_with_the_reason(project_fmus, tmp_path, text, reason):
    if "GacppControllerC" not in project_fmus:
        pytest.skip("the C FMUs are not built here (no C compiler)")
    baked = bake_start_values(project_fmus["GacppControllerC"], {"Kp": 500.0}, tmp_path / "ok.fmu")
    bad = tmp_path / "bad.fmu"
    with zipfile.ZipFile(baked) as z, zipfile.ZipFile(bad, "w") as out:
        for info in z.infolist():
            out.writestr(info, text if info.filename.endswith(START_VALUES) else z.read(info))
    with pytest.raises(FmuError, match="instantiation failed: .*" + reason.replace("(", r"\(")):
        run_cosimulation(duration=0.01, fmus={"controller": bad}, build_dir=project_fmus["dir"])
