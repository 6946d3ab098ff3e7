"""A contract name that is also the name of another FMU variable: the contract's column and the
container's output are the port's, the other variable is ``role.name`` in its own unit; a port bound
to a local variable is refused by the SSP, whose connectors are inputs and outputs only.

The plants are tests/third_party's ComponentKnee with one variable renamed in its model
description (the binary reads variables by value reference, so it runs unchanged).
"""

import zipfile
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from third_party.build import build_plant

from gacpp.cosim.fmu_engine import run_cosimulation
from gacpp.errors import PackagingError
from gacpp.fmu.packaging import build_container, build_ssp

pytestmark = pytest.mark.integration

#: ComponentKnee's ports by map, theta bound to a local variable (the damper's relative rotation,
#: equal to the knee angle: the damper's other flange is fixed)
LOCAL_THETA = {"tau": "torque.tau", "stance": "phase.stance", "theta": "damper.phi_rel", "omega": "inertia.w"}
COMPONENT_MAP = {**LOCAL_THETA, "theta": "inertia.phi"}


@pytest.fixture(scope="module")
def plants(tmp_path_factory):
    return {"ComponentKnee": build_plant("ComponentKnee", tmp_path_factory.mktemp("third_party"))}


def renamed(src, dst, old: str, new: str):
    """A copy of the FMU ``src`` at ``dst`` with the variable ``old`` called ``new``."""
    with zipfile.ZipFile(src) as z, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as o:
        for info in z.infolist():
            data = z.read(info)
            if info.filename == "modelDescription.xml":
                text = data.decode()
                assert f'name="{old}"' in text, old
                data = text.replace(f'name="{old}"', f'name="{new}"').encode()
            o.writestr(info, data)
    return dst


def _run(project_fmus, plant, maps):
    fmus = {"controller": project_fmus["GacppControllerC"], "pattern": project_fmus["GaitPatternC"], "plant": plant}
    return run_cosimulation(scenario="ideal", duration=2.0, fmus=fmus, maps={"plant": maps})


def _fmus(project_fmus, plant):
    return {"controller": project_fmus["GacppControllerC"], "pattern": project_fmus["GaitPatternC"], "plant": plant}


def test_the_contract_column_is_the_ports_when_another_output_has_its_name(project_fmus, plants, tmp_path):
    """The acceleration output called `theta` comes before the bound local variable in the
    model description: it is recorded as plant.theta in rad/s2, and theta, its unit and the
    summary are the port's (the same run as the unrenamed plant)."""
    clash = renamed(plants["ComponentKnee"], tmp_path / "Clash.fmu", "inertia.a", "theta")
    res = _run(project_fmus, clash, LOCAL_THETA)
    ref = _run(project_fmus, plants["ComponentKnee"], LOCAL_THETA)
    np.testing.assert_array_equal(res.data["theta"], ref.data["theta"])
    np.testing.assert_array_equal(res.data["plant.theta"], ref.data["inertia.a"])
    assert res.units["theta"] == "rad" and res.units["plant.theta"] == "rad/s2"
    assert res.summary["rms_error_deg"] == ref.summary["rms_error_deg"] and res.summary["stable"]


def test_an_output_after_the_port_with_its_name_keeps_its_own_unit(project_fmus, plants, tmp_path):
    clash = renamed(plants["ComponentKnee"], tmp_path / "Clash.fmu", "damper.tau", "theta")
    res = _run(project_fmus, clash, COMPONENT_MAP)
    ref = _run(project_fmus, plants["ComponentKnee"], COMPONENT_MAP)
    np.testing.assert_array_equal(res.data["theta"], ref.data["theta"])
    np.testing.assert_array_equal(res.data["plant.theta"], ref.data["damper.tau"])
    assert res.units["plant.theta"] == "N.m"


def _container_outputs(fmu) -> dict[str, str]:
    md = ET.fromstring(zipfile.ZipFile(fmu).read("modelDescription.xml"))
    return {v.get("name"): v.get("description") for v in md.iter("ScalarVariable") if v.get("causality") == "output"}


def test_the_container_exposes_the_port_under_its_contract_name_and_the_other_output_prefixed(project_fmus, plants,
                                                                                             tmp_path):
    clash = renamed(plants["ComponentKnee"], tmp_path / "Clash.fmu", "inertia.a", "omega")
    target = build_container(_fmus(project_fmus, clash), tmp_path / "out", maps={"plant": COMPONENT_MAP})
    md = ET.fromstring(zipfile.ZipFile(target).read("modelDescription.xml"))
    names = [v.get("name") for v in md.iter("ScalarVariable")]
    assert len(names) == len(set(names)), names
    outputs = _container_outputs(target)
    assert outputs["omega"] == "plant: absolute angular velocity"
    assert outputs["plant.omega"] == "plant: absolute angular acceleration"


def test_the_ssp_refuses_a_port_bound_to_a_local_variable(project_fmus, plants, tmp_path):
    with pytest.raises(PackagingError, match=r"plant\.theta.*damper\.phi_rel.*local.*inputs and outputs"):
        build_ssp(_fmus(project_fmus, plants["ComponentKnee"]), tmp_path / "out", maps={"plant": LOCAL_THETA})
    assert not (tmp_path / "out" / "GacppWalkOn.ssp").exists()
