"""What `gacpp package` writes when a component is not an FMI 2.0 FMU for this platform: FMI 3.0
components (their platform tuples and types mapped to the container's and the SSP's), a
component without a binary for this platform (refused, naming it), a type neither format holds
(refused, naming it), and an error in either format, which leaves nothing of the call behind.
"""

import re
import zipfile

import numpy as np
import pytest
from fmpy import platform, simulate_fmu
from fmpy.ssp.ssd import read_ssd

from gacpp.errors import PackagingError
from gacpp.fmu import packaging

pytestmark = pytest.mark.integration


def _fmus(project_fmus, plant):
    return {"controller": project_fmus["GacppControllerC"], "pattern": project_fmus["GaitPatternC"], "plant": plant}


def edited(src, dst, edit, drop=lambda name: False):
    """A copy of the FMU ``src`` at ``dst`` with ``edit(text)`` as its model description, without
    the files ``drop`` selects."""
    with zipfile.ZipFile(src) as z, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as o:
        for info in z.infolist():
            if drop(info.filename):
                continue
            data = z.read(info)
            if info.filename == "modelDescription.xml":
                data = edit(data.decode()).encode()
            o.writestr(info, data)
    return dst


def _left(dest):
    return sorted(p.name for p in dest.iterdir()) if dest.exists() else []


def test_an_fmi3_plant_is_packaged_in_both_formats_and_the_container_runs_as_with_the_fmi2_plant(project_fmus,
                                                                                                 tmp_path):
    written = packaging.package_system(_fmus(project_fmus, project_fmus["fmi3/ExoKneeIdealC"]), tmp_path / "3")
    assert set(written) == {"container", "ssp"} and all(p.is_file() for p in written.values()), written
    names = zipfile.ZipFile(written["container"]).namelist()
    assert f"binaries/{platform}/container_fmu.so" in names
    assert "resources/ExoKneeIdealC/binaries/x86_64-linux/ExoKneeIdealC.so" in names
    fmi2 = packaging.package_system(_fmus(project_fmus, project_fmus["ExoKneeIdealC"]), tmp_path / "2",
                                    formats=("container",))
    r3, r2 = (simulate_fmu(str(w["container"]), stop_time=1.0) for w in (written, fmi2))
    for name in ("theta", "omega", "tau"):
        np.testing.assert_array_equal(r3[name], r2[name], err_msg=name)

    ssd = zipfile.ZipFile(written["ssp"]).read("SystemStructure.ssd").decode()
    assert "Float64" not in ssd and re.search(r'<ssd:Connector name="theta" kind="output"[^>]*>\s*<ssc:Real', ssd)
    assert {c.name for c in read_ssd(str(written["ssp"])).system.elements} == {"pattern", "controller", "plant"}


def test_a_component_without_a_binary_for_this_platform_is_refused_naming_it(project_fmus, tmp_path):
    nobin = edited(project_fmus["ExoKneeIdealC"], tmp_path / "NoBin.fmu", lambda t: t,
                   drop=lambda name: name.startswith("binaries/"))
    with pytest.raises(PackagingError, match=rf"runs on {platform} only.*plant FMU NoBin.fmu has binaries for "
                                             r"no platform"):
        packaging.build_container(_fmus(project_fmus, nobin), tmp_path / "out")
    assert _left(tmp_path / "out") == []


def test_a_type_the_ssp_cannot_hold_is_refused_naming_it(project_fmus, tmp_path):
    def add_float32(text):
        line = re.search(r"\s*<Float64 name=\"omega\"[^>]*/>", text).group(0)
        return text.replace(line, line + line.replace("Float64", "Float32").replace('name="omega"', 'name="omega32"'))

    plant = edited(project_fmus["fmi3/ExoKneeIdealC"], tmp_path / "ExoKneeIdealC.fmu", add_float32)
    with pytest.raises(PackagingError, match=r"plant\.omega32 is of type Float32"):
        packaging.package_system(_fmus(project_fmus, plant), tmp_path / "ssp", formats=("ssp",))
    assert _left(tmp_path / "ssp") == []


def test_an_error_in_one_format_leaves_no_package_behind(project_fmus, tmp_path, monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("the SSP writer failed")

    monkeypatch.setattr(packaging, "build_ssp", broken)
    dest = tmp_path / "out"
    dest.mkdir()
    (dest / "notes.txt").write_text("kept")
    with pytest.raises(RuntimeError, match="the SSP writer failed"):
        packaging.package_system(_fmus(project_fmus, project_fmus["ExoKneeIdealC"]), dest)
    assert _left(dest) == ["notes.txt"]
