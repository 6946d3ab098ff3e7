"""Tests of the slave base's declarations (fmu_src/base/declarations.py) and of the FMU build's
fast parts (gacpp/fmu/): the model description, the reference files and the build's errors.

The slave is tests/toy_slave/gacpp_toy_slave.py; the helpers on the slave object are those of
tests/test_fmu_base.py.
"""

from __future__ import annotations

import inspect
import math
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from fmpy.util import read_csv, read_ref_opt_file
from fmpy.validation import validate_fmu
from test_fmu_base import GacppToySlave, errors, getv, make, setv

from gacpp.errors import FmuBuildError, MissingFileError, PythonFmuNotFoundError
from gacpp.fmu.builder import build_fmu
from gacpp.fmu.description import SI_UNITS, finalize_model_description
from gacpp.fmu.references import write_reference_files
from gacpp.fmu_src.base import FmuSlaveBase, Var, positive

ROOT = Path(__file__).resolve().parents[1]
TOY_DIR = Path(__file__).resolve().parent / "toy_slave"
TOY_SCRIPT = TOY_DIR / "gacpp_toy_slave.py"
PROJECT = ("core", "plants")  # the gacpp subpackages the toy FMUs carry


class TestDeclarations:
    def test_xml_units_ranges_structure(self):
        root = make().to_xml()
        svs = {sv.get("name"): sv for sv in root.iter("ScalarVariable")}
        assert svs["T"][0].get("unit") == "s" and svs["T"][0].get("min") == "0.0"
        assert svs["fault"][0].get("max") == "5"
        assert svs["hold"].get("variability") == "discrete"
        assert svs["seed"].get("variability") == "fixed"
        assert svs["K"].get("variability") == "tunable"
        assert svs["y"][0].get("start") is None
        outputs = root.find("ModelStructure/Outputs")
        assert [u.get("dependencies") for u in outputs] == ["", "", "", None]
        iu = root.find("ModelStructure/InitialUnknowns")
        y0 = str(make().value_reference("y0") + 1)
        assert [(u.get("index"), u.get("dependencies")) for u in iu] == [("10", y0), ("11", y0)]

    def test_real_start_round_trips(self):
        class Exact(GacppToySlave):
            variables = GacppToySlave.variables + (Var.parameter("third", 1 / 3, unit="1"),)

        root = Exact(instance_name="e").to_xml()
        el = [sv for sv in root.iter("ScalarVariable") if sv.get("name") == "third"][0][0]
        assert float(el.get("start")) == 1 / 3

    @pytest.mark.parametrize("var, match", [
        (Var("p", "parameter"), "needs a start value"),
        (Var.output("o", start=None, initial="calculated"), None),
        (Var("o", "output", start=1.0, initial="calculated"), "must not have a start"),
        (Var.input("i", 0, type="Integer", unit="s"), "only Real variables carry a unit"),
        (Var.input("step", 0.0, unit="1"), "collides"),
        (Var.input("_x", 0.0, unit="1"), "identifier"),
        (Var.input("b", True, type="Boolean", variability="continuous"), "cannot be continuous"),
        (Var.parameter("T2", -1.0, unit="s", validator=positive), "start value -1.0 refused"),
        (Var.input("i", 0.0, unit="1", initial="exact"), "no initial"),
        (Var.output("o", unit="1", depends_on=("T",)), "not an input"),
        (Var("x", "state"), "causality"),
    ])
    def test_declaration_errors(self, var, match):
        class Bad(GacppToySlave):
            variables = GacppToySlave.variables + (var,)

        if match is None:
            Bad(instance_name="ok")
        else:
            with pytest.raises(ValueError, match=match):
                Bad(instance_name="bad")

    def test_safe_output_must_be_an_output(self):
        class Bad(GacppToySlave):
            safe_outputs = {"u": 0.0}

        with pytest.raises(ValueError, match="'u' is not a declared output"):
            Bad(instance_name="b")

    def test_calculated_parameter(self, tmp_path):
        class WithCalculated(GacppToySlave):
            variables = GacppToySlave.variables + (
                Var.calculated_parameter("bandwidth", unit="Hz", initial_depends_on=("T",)),)

            def update_initial_outputs(self):
                super().update_initial_outputs()
                self.bandwidth = 1.0 / (2.0 * math.pi * self.T)

            def setup(self):
                super().setup()
                self.update_initial_outputs()

        s = WithCalculated(instance_name="c")
        s.mirror_to_python_logging = False
        s.setup_experiment(0.0, None, None)
        s.enter_initialization_mode()
        setv(s, "T", 0.5)
        assert getv(s, "bandwidth") == pytest.approx(1 / math.pi)
        s.exit_initialization_mode()
        setv(s, "bandwidth", 3.0)
        assert "calculated parameter 'bandwidth' cannot be set" in errors(s)[0]
        out = finalize_model_description(ET.tostring(WithCalculated(instance_name="x").to_xml()))
        iu = ET.fromstring(out).find("ModelStructure/InitialUnknowns")
        assert [u.get("index") for u in iu] == ["10", "11", "14"] and iu[2].get("dependencies") == "1"
        assert validate_fmu(str(write_md(tmp_path, out))) == []

    def test_base_is_abstract_for_the_builders(self):
        assert inspect.isabstract(FmuSlaveBase) and not inspect.isabstract(GacppToySlave)


# ============================================================================================
# fast: model description and reference files
# ============================================================================================

class AllUnits(GacppToySlave):
    variables = GacppToySlave.variables + tuple(
        Var.output(f"v{i}", unit=u, depends_on=()) for i, u in enumerate(
            ["rad", "rad/s", "N.m", "kg.m2", "N.m.s/rad", "kg", "m", "Hz"]))


def write_md(tmp_path, xml: bytes) -> Path:
    d = tmp_path / "md"
    d.mkdir(exist_ok=True)
    (d / "modelDescription.xml").write_bytes(xml)
    return d


class TestModelDescription:
    def test_si_base_units(self, tmp_path):
        xml = ET.tostring(AllUnits(instance_name="u").to_xml())
        out = finalize_model_description(xml, default_experiment={"start_time": 0, "stop_time": 2,
                                                                   "step_size": 1e-3})
        root = ET.fromstring(out)
        units = {u.get("name"): dict(u.find("BaseUnit").attrib) for u in root.iter("Unit")}
        assert units["rad"] == {"rad": "1"}
        assert units["rad/s"] == {"rad": "1", "s": "-1"}
        assert units["N.m"] == {"kg": "1", "m": "2", "s": "-2"}
        assert units["kg.m2"] == {"kg": "1", "m": "2"}
        assert units["N.m.s/rad"] == {"kg": "1", "m": "2", "s": "-1", "rad": "-1"}
        assert units["kg"] == {"kg": "1"} and units["m"] == {"m": "1"} and units["s"] == {"s": "1"}
        assert units["Hz"] == {"s": "-1"} and units["1"] == {}
        assert root.find("DefaultExperiment").attrib == {"startTime": "0.0", "stopTime": "2.0", "stepSize": "0.001"}
        order = [c.tag for c in root]
        assert order.index("CoSimulation") < order.index("UnitDefinitions") < order.index("LogCategories") \
            < order.index("DefaultExperiment") < order.index("ModelVariables") < order.index("ModelStructure")
        assert validate_fmu(str(write_md(tmp_path, out))) == []
        assert finalize_model_description(out) == out  # idempotent

    def test_units_argument_and_errors(self):
        xml = ET.tostring(make().to_xml())
        out = finalize_model_description(xml, units={"y": "1"})
        assert b'unit="1"' in out
        with pytest.raises(FmuBuildError, match="declares unit '1', the build asked for 'rad'"):
            finalize_model_description(xml, units={"y": "rad"})
        with pytest.raises(FmuBuildError, match="no variable 'nope'"):
            finalize_model_description(xml, units={"nope": "rad"})
        with pytest.raises(FmuBuildError, match="'steps' is a Integer"):
            finalize_model_description(xml, units={"steps": "1"})
        bad = xml.replace(b'unit="s"', b'unit="furlong"')
        with pytest.raises(FmuBuildError, match=r"unknown unit\(s\) \['furlong'\]"):
            finalize_model_description(bad)
        assert b"furlong" in finalize_model_description(bad, unit_definitions={"furlong": {"m": 1, "factor": 201.168}})
        no_unit = xml.replace(b' unit="s"', b"")
        with pytest.raises(FmuBuildError, match=r"without a unit: \['T', 'fault_time'\]"):
            finalize_model_description(no_unit)

    def test_initial_unknowns_added_for_plain_pythonfmu_xml(self, tmp_path):
        root = make().to_xml()
        ms = root.find("ModelStructure")
        ms.remove(ms.find("InitialUnknowns"))
        out = finalize_model_description(ET.tostring(root))
        iu = ET.fromstring(out).find("ModelStructure/InitialUnknowns")
        assert [u.attrib for u in iu] == [{"index": "10"}, {"index": "11"}]
        assert validate_fmu(str(write_md(tmp_path, out))) == []

    def test_known_units_are_consistent(self):
        assert SI_UNITS["N.m"] == {"kg": 1, "m": 2, "s": -2}


class TestReferenceFiles:
    def test_structured_array(self, tmp_path):
        res = np.zeros(3, dtype=[("time", float), ("theta", float), ("stance", bool), ("n", np.int32)])
        res["time"] = [0.0, 0.001, 0.002]
        res["theta"] = [0.1, 1 / 3, -2e-9]
        res["stance"] = [True, False, True]
        res["n"] = [1, 2, 3]
        paths = write_reference_files(tmp_path, "Plant", res, step_size=1e-3, rel_tol=1e-6,
                                      inputs={"time": [0.0, 0.002], "tau": [0.0, 1.5]})
        assert sorted(paths) == ["in", "opt", "ref"]
        text = paths["ref"].read_text().splitlines()
        assert text[0] == '"time","theta","stance","n"'
        assert text[2] == "0.001,0.3333333333333333,0,2"
        back = read_csv(paths["ref"])
        assert back["theta"].tolist() == res["theta"].tolist()
        assert read_ref_opt_file(paths["opt"]) == {"StartTime": 0.0, "StopTime": 0.002, "StepSize": 0.001,
                                                    "RelTol": 1e-6}
        assert paths["in"].read_text() == '"time","tau"\n0.0,0.0\n0.002,1.5\n'

    def test_dict_time_first_and_errors(self, tmp_path):
        p = write_reference_files(tmp_path, "M", {"y": [1, 2], "time": [0.0, 1.0]}, step_size=0.5)
        assert p["ref"].read_text().splitlines()[0] == '"time","y"'
        with pytest.raises(ValueError, match="'time' column is required"):
            write_reference_files(tmp_path, "M", {"y": [1, 2]}, step_size=0.5)
        with pytest.raises(ValueError, match="differ in length"):
            write_reference_files(tmp_path, "M", {"time": [0, 1], "y": [1]}, step_size=0.5)
        with pytest.raises(ValueError, match="not finite"):
            write_reference_files(tmp_path, "M", {"time": [0, 1], "y": [1, float("nan")]}, step_size=0.5)
        with pytest.raises(ValueError, match="step_size"):
            write_reference_files(tmp_path, "M", {"time": [0, 1], "y": [1, 2]}, step_size=2.0)


class TestBuildErrors:
    def test_missing_files(self, tmp_path):
        with pytest.raises(MissingFileError, match="slave script not found") as info:
            build_fmu(tmp_path / "nope.py", tmp_path)
        assert isinstance(info.value, FileNotFoundError) and isinstance(info.value, RuntimeError)
        with pytest.raises(MissingFileError, match="project file not found: .*missing_pkg"):
            build_fmu(TOY_SCRIPT, tmp_path, project_files=[tmp_path / "missing_pkg"])
        with pytest.raises(MissingFileError, match="readme not found"):
            build_fmu(TOY_SCRIPT, tmp_path, readme=tmp_path / "README.md")
        with pytest.raises(MissingFileError, match="extra resource not found"):
            build_fmu(TOY_SCRIPT, tmp_path, extra_resources=[tmp_path / "table.csv"])
        assert list(tmp_path.iterdir()) == []

    def test_missing_pythonfmu(self, tmp_path, monkeypatch):
        monkeypatch.setitem(sys.modules, "pythonfmu", None)
        with pytest.raises(PythonFmuNotFoundError, match="pythonfmu is not importable") as info:
            build_fmu(TOY_SCRIPT, tmp_path)
        assert isinstance(info.value, RuntimeError)

    @pytest.mark.parametrize("stem, match", [("control", "shadows the importable module"),
                                             ("gacpp", "equals a package"),
                                             ("my-slave", "identifier")])
    def test_module_name_rule(self, tmp_path, stem, match):
        script = tmp_path / f"{stem}.py"
        script.write_text(TOY_SCRIPT.read_text())
        with pytest.raises(FmuBuildError, match=match):
            build_fmu(script, tmp_path / "out", packages=PROJECT)

    def test_import_does_not_load_pythonfmu_or_fmu_src(self):
        code = ("import sys, gacpp.fmu.builder; print(sorted(m for m in sys.modules "
                "if m.split('.')[0] == 'pythonfmu' or m.startswith('gacpp.fmu_src')))")
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd="/")
        assert out.stdout.strip() == "[]"
