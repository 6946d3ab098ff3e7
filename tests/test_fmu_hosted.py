"""Tests of FMUs built by the FMU build (gacpp/fmu/) from the shared slave base, driven through
fmpy's ctypes wrapper (tests/support.py, FmuHost): the guarantees of fmu_src/README.md as an
importer sees them, the build without the FMI shim, the packages an FMU imports, module names,
and the build's own properties.

The built FMUs use the FMI shim (``build_fmu``'s default when a C compiler is available): an
illegal call returns fmi2Error (3), a failed step fmi2Discard (2). One test keeps the plain
pythonfmu binary (``shim=False``: fmi2OK, then fmi2Discard at the next doStep); tests/test_shim.py
covers the shim itself. The FMUs are built from tests/toy_slave/gacpp_toy_slave.py.
"""

from __future__ import annotations

import hashlib
import json
import math
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
import zipfile
from ctypes import byref
from pathlib import Path

import numpy as np
import pytest
from fmpy import simulate_fmu
from fmpy.fmi2 import fmi2FMUstate
from fmpy.validation import validate_fmu
from support import FmuHost

import gacpp
from gacpp.errors import FmuBuildError, FmuValidationError
from gacpp.fmu import builder as fmubuild
from gacpp.fmu.builder import build_fmu
from gacpp.fmu.sources import stage_gacpp
from gacpp.toolchain import find_c_compiler

ROOT = Path(__file__).resolve().parents[1]
TOY_DIR = Path(__file__).resolve().parent / "toy_slave"
TOY_SCRIPT = TOY_DIR / "gacpp_toy_slave.py"
PROJECT = ("core", "plants")  # the gacpp subpackages the toy FMUs carry

if str(TOY_DIR) not in sys.path:
    sys.path.insert(0, str(TOY_DIR))
import gacpp_toy_slave  # noqa: E402, F401  (loaded, as test_same_module_name_with_other_code_is_refused needs)


@pytest.fixture(autouse=True)
def _restore_sys_path():
    """Every pythonfmu instance prepends its resources/ to sys.path: undo it after each test."""
    saved = sys.path[:]
    yield
    sys.path[:] = saved


pytestmark = pytest.mark.integration


def run(host, t0, n, h=0.01, u=lambda k: 1.0 + 0.5 * math.sin(0.3 * k)):
    """n steps of the toy from t0: (doStep status, y, y_meas, steps) each (no exception)."""
    out = []
    for k in range(n):
        host.try_set("u", u(k))
        out.append((host.step(t0 + k * h, h), host.get("y"), host.get("y_meas"), host.get("steps")))
    return out


@pytest.fixture(scope="module")
def toy_fmu(tmp_path_factory) -> Path:
    if find_c_compiler() is None:
        pytest.skip("no C compiler (cc/gcc): the FMI shim cannot be built")
    out = tmp_path_factory.mktemp("fmu")
    return build_fmu(TOY_SCRIPT, out, packages=PROJECT, readme="# GacppToy\n\nfirst-order lag\n",
                     extra_resources={"data/table.csv": TOY_SCRIPT}, shim=True)


@pytest.fixture(scope="module")
def plain_toy_fmu(tmp_path_factory) -> Path:
    """The toy FMU with pythonfmu's own binary (no FMI shim)."""
    return build_fmu(TOY_SCRIPT, tmp_path_factory.mktemp("plain"), packages=PROJECT, shim=False)


@pytest.fixture
def host(toy_fmu):
    hosts = []

    def factory(name="inst"):
        h = FmuHost(toy_fmu, name)
        hosts.append(h)
        return h

    yield factory
    for h in hosts:
        h.close()


class TestBuiltFmu:
    def test_validates_clean_and_contents(self, toy_fmu):
        assert validate_fmu(str(toy_fmu)) == []
        with zipfile.ZipFile(toy_fmu) as zf:
            names = set(zf.namelist())
            md = ET.fromstring(zf.read("modelDescription.xml"))
        assert {"documentation/index.html", "resources/gacpp/__init__.py", "resources/gacpp/plants/__init__.py",
                "resources/gacpp/fmu_src/base/slave.py", "resources/gacpp_toy_slave.py", "resources/data/table.csv",
                "binaries/linux64/GacppToy.so", "binaries/linux64/pythonfmu-export.so",
                "resources/gacpp_libpython.txt"} <= names
        assert not any("__pycache__" in n or n.endswith(".pyc") for n in names)
        assert md.find("CoSimulation").get("canGetAndSetFMUstate") == "true"
        assert md.find("CoSimulation").get("canSerializeFMUstate") == "true"
        assert {u.get("name") for u in md.iter("Unit")} == {"1", "s"}
        assert md.find("ModelStructure/InitialUnknowns") is not None
        assert md.find("DefaultExperiment").get("stepSize") == "0.01"

    def test_legal_run_and_simulate_fmu_defaults(self, toy_fmu):
        res = simulate_fmu(str(toy_fmu))
        assert len(res) == 101 and res["time"][-1] == pytest.approx(1.0)
        for name in res.dtype.names:
            assert np.all(np.isfinite(res[name].astype(float)))
        res = simulate_fmu(str(toy_fmu), start_values={"u": 2.0, "T": 0.2})
        assert res["y"][-1] == pytest.approx(2.0 * (1 - math.exp(-1.0 / 0.2)), rel=1e-12)

    def test_get_output_before_initialization(self, host):
        h = host()
        assert h.get("T") == 0.1 and h.errors() == []
        assert h.get_status("y") == (3, 0.0)  # fmi2Error, the safe value
        assert "output 'y' has no value in the state instantiated" in h.errors()[0]
        assert h.status("fmi2EnterInitializationMode") == 3  # the instance is in the error state
        assert h.step(0.0, 0.01) == 3
        assert "error state" in h.errors()[-1]

    def test_do_step_before_initialization_and_after_terminate(self, host):
        h = host()
        assert h.step(0.0, 0.01) == 3
        assert "fmi2DoStep is not allowed in the state instantiated" in h.errors()[0]
        h = host()
        h.init()
        assert h.step(0.0, 0.01) == 0
        h.fmu.terminate()
        assert h.step(0.01, 0.01) == 3
        assert "state terminated" in h.errors()[0]

    @pytest.mark.parametrize("t, dt, match", [(0.03, 0.01, "does not continue the last one"),
                                              (0.01, 0.0, "must be > 0"),
                                              (0.01, -0.01, "must be > 0")])
    def test_bad_communication_point_or_step(self, host, t, dt, match):
        h = host()
        h.init()
        assert h.step(0.0, 0.01) == 0
        assert h.step(t, dt) == 3
        assert match in h.errors()[0]

    def test_set_output_and_fixed_parameter_refused(self, host):
        h = host()
        h.init()
        assert h.try_set("y", 5.0) == 3
        assert "output 'y' cannot be set (value 5.0 refused)" in h.errors()[0]
        assert h.step(0.0, 0.01) == 3
        h = host()
        h.init()
        assert h.try_set("K", 3.0) == 0  # tunable: fine
        assert h.step(0.0, 0.01) == 0 and h.errors() == []
        assert h.try_set("T", 1.0) == 3
        assert "fixed parameter 'T' cannot be set in the state stepComplete (value 1.0 refused" in h.errors()[0]
        assert h.step(0.01, 0.01) == 3

    @pytest.mark.parametrize("value, text", [(float("nan"), "nan"), (float("inf"), "inf"), (-float("inf"), "-inf")])
    def test_non_finite_input_refused(self, host, value, text):
        h = host()
        h.init()
        assert h.try_set("u", value) == 3
        assert f"input 'u' = {text} refused: the value is not finite" in h.errors()[0]
        assert h.step(0.0, 0.01) == 3  # the refused input also fails the next step
        assert math.isfinite(h.get("y"))

    def test_bad_parameter_refused(self, host):
        h = host()
        assert h.try_set("T", -2.0) == 3
        assert "parameter 'T' = -2.0 refused: below the minimum 0.0" in h.errors()[0]
        assert h.status("fmi2EnterInitializationMode") == 3
        assert h.step(0.0, 0.01) == 3

    def test_step_exception_is_an_error_not_fatal(self, host):
        h = host()
        h.init(fault=1)
        assert [h.step(0.0, 0.01) for _ in range(3)] == [2, 3, 3]  # Discard, then refused: Error
        assert "RuntimeError: toy fault at t=0.0" in h.errors()[0]
        assert h.get("y") == 0.0 and h.get("y_meas") == 0.0
        assert not any(s == 4 for s, _, _ in h.logs)
        h.fmu.terminate()  # legal after a failed step

    def test_percent_in_message_reaches_the_log_intact(self, host):
        h = host()
        h.init(fault=4)
        assert h.step(0.0, 0.01) == 2
        assert "100% broken: %s %d %n" in h.errors()[0]

    def test_reset_equals_fresh(self, host):
        params = dict(sigma=0.3, seed=11, T=0.05)
        a = host("a")
        a.init(**params)
        first = run(a, 0.0, 30)
        a.fmu.reset()
        assert a.get("T") == 0.1  # back to the start value: __init__ re-ran
        a.init(**params)
        again = run(a, 0.0, 30)
        b = host("b")
        b.init(**params)
        assert again == first == run(b, 0.0, 30)

    def test_two_instances_independent(self, host):
        a, b = host("a"), host("b")
        a.init(sigma=0.1, seed=1)
        b.init(sigma=0.2, seed=2, T=0.3)
        ua = lambda k: math.cos(0.1 * k)  # noqa: E731
        ub = lambda k: 3.0  # noqa: E731
        ra, rb = [], []
        for k in range(20):
            a.try_set("u", ua(k))
            b.try_set("u", ub(k))
            assert a.step(k * 0.01, 0.01) == 0 and b.step(k * 0.01, 0.01) == 0
            ra.append((a.get("y"), a.get("y_meas")))
            rb.append((b.get("y"), b.get("y_meas")))
        sa, sb = host("sa"), host("sb")
        sa.init(sigma=0.1, seed=1)
        sb.init(sigma=0.2, seed=2, T=0.3)
        assert [r[1:3] for r in run(sa, 0.0, 20, u=ua)] == ra
        assert [r[1:3] for r in run(sb, 0.0, 20, u=ub)] == rb

    def test_get_set_state_bit_for_bit(self, host):
        h = host()
        h.init(sigma=0.2, seed=3)
        run(h, 0.0, 15)
        state = h.fmu.getFMUstate()
        a = run(h, 0.15, 15)
        assert h.step(9.0, 0.01) == 3  # into the error state ...
        h.fmu.setFMUstate(state)  # ... and back out
        b = run(h, 0.15, 15)
        h.fmu.setFMUstate(state)
        c = run(h, 0.15, 15)
        h.fmu.freeFMUstate(state)
        assert a == b == c
        assert all(s == 0 for s, *_ in a)

    def test_serialize_deserialize_into_another_instance(self, host):
        h = host("src")
        h.init(sigma=0.2, seed=3, T=0.07)
        run(h, 0.0, 15)
        state = h.fmu.getFMUstate()
        blob = h.fmu.serializeFMUstate(state)
        h.fmu.freeFMUstate(state)
        a = run(h, 0.15, 15)
        other = host("dst")  # only instantiated
        restored = other.fmu.deSerializeFMUstate(blob)
        other.fmu.setFMUstate(restored)
        other.fmu.freeFMUstate(restored)
        assert other.get("T") == 0.07
        assert run(other, 0.15, 15) == a
        assert other.errors() == []

    def test_unserializable_memory_is_an_error_not_a_crash(self, host):
        h = host()
        h.init(fault=3)
        state = fmi2FMUstate()
        assert h.status("fmi2GetFMUstate", byref(state)) == 3
        assert state.value is None  # the shim keeps the host's pointer when the call fails
        assert "FMU memory must be plain data" in h.errors()[0]
        assert h.step(0.0, 0.01) == 3


def test_without_the_shim_illegal_calls_return_ok_and_the_next_step_discards(plain_toy_fmu):
    """The fallback (no C compiler, or shim=False): pythonfmu can only say fmi2OK, then fmi2Discard."""
    with zipfile.ZipFile(plain_toy_fmu) as zf:
        names = set(zf.namelist())
    assert "binaries/linux64/GacppToy.so" in names and "binaries/linux64/pythonfmu-export.so" not in names
    h = FmuHost(plain_toy_fmu, "plain")
    try:
        assert h.get_status("y") == (0, 0.0)  # get before initialisation: OK, but logged ...
        assert "output 'y' has no value in the state instantiated" in h.errors()[0]
        h.init()  # ... and every mode call is refused in the log only
        assert h.try_set("u", float("nan")) == 0
        assert h.step(0.0, 0.01) == 2  # the failure shows at the next doStep
        assert "error state" in h.errors()[-1] and [s for s, _, _ in h.logs if s >= 2][0] == 3
    finally:
        h.close()
    h = FmuHost(plain_toy_fmu, "plain2")
    try:
        h.init(fault=1)
        assert [h.step(0.0, 0.01), h.step(0.01, 0.01)] == [2, 2]
        assert "RuntimeError: toy fault at t=0.0" in h.errors()[0]
        h.fmu.terminate()
    finally:
        h.close()


FAULT_SCRIPT = textwrap.dedent("""
    import json, sys
    sys.path.insert(0, sys.argv[2])
    from support import FmuHost
    h = FmuHost(sys.argv[1])
    h.init(fault=1)
    statuses = [h.step(0.0, 0.01) for _ in range(5)]
    statuses.append(h.try_set("u", 1.0))
    statuses.append(h.get("y"))
    h.fmu.reset()
    h.init()
    statuses += [h.step(0.0, 0.01), h.step(0.01, 0.01)]
    h.fmu.terminate()
    h.close()
    print(json.dumps(statuses))
""")


def test_repeated_faults_do_not_crash_the_host(toy_fmu, tmp_path):
    """pythonfmu frees the instance on each fatal and the host segfaults after 2-4: run in a subprocess."""
    script = tmp_path / "faults.py"
    script.write_text(FAULT_SCRIPT)
    out = subprocess.run([sys.executable, str(script), str(toy_fmu), str(Path(__file__).parent)],
                         capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.strip().splitlines()[-1]) == [2, 3, 3, 3, 3, 3, 0.0, 0, 0]


# fmpy's FMU2Slave as it comes, not FmuHost: nothing of gacpp may be imported before the FMU
# imports its own copies from resources/
PACKAGING_SCRIPT = textwrap.dedent("""
    import json, sys
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    path = sys.argv[1]
    md = read_model_description(path)
    unzip = extract(path)
    f = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName="p")
    f.instantiate()
    vr = {v.name: v.valueReference for v in md.modelVariables}
    version = f.getString([vr["gacpp_version"]])[0].decode()
    origin = {m: sys.modules[m].__file__ for m in ("gacpp", "gacpp.fmu_src.base.slave", "pythonfmu", "gacpp_toy_slave")}
    f.freeInstance()
    print(json.dumps({"unzip": str(unzip), "version": version, "origin": origin}))
    import shutil
    shutil.rmtree(unzip, ignore_errors=True)
""")


def test_project_packages_import_from_fmu_resources(toy_fmu, tmp_path):
    """In a fresh process the slave imports gacpp, fmu_src and pythonfmu from resources/."""
    script = tmp_path / "packaging.py"
    script.write_text(PACKAGING_SCRIPT)
    out = subprocess.run([sys.executable, str(script), str(toy_fmu)], capture_output=True, text=True,
                         timeout=120, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    info = json.loads(out.stdout.strip().splitlines()[-1])
    assert info["version"] == gacpp.__version__
    resources = Path(info["unzip"]).resolve() / "resources"
    for module, origin in info["origin"].items():
        assert Path(origin).resolve().is_relative_to(resources), (module, origin)


def test_two_fmus_with_different_module_names_in_one_process(toy_fmu, tmp_path):
    script = tmp_path / "gacpp_toy_slave_b.py"
    script.write_text(TOY_SCRIPT.read_text().replace('model_name = "GacppToy"', 'model_name = "GacppToyB"')
                      .replace("return self.y, self.y + self.sigma * noise",
                               "return self.y, -self.y"))
    fmu_b = build_fmu(script, tmp_path, packages=PROJECT)
    assert fmu_b.name == "GacppToyB.fmu"
    a, b = FmuHost(toy_fmu, "a"), FmuHost(fmu_b, "b")
    try:
        a.init()
        b.init()
        ra, rb = run(a, 0.0, 5), run(b, 0.0, 5)
        assert [r[1] for r in ra] == [r[1] for r in rb]  # same lag
        assert [r[2] for r in ra] == [r[1] for r in ra]  # A: y_meas = y (sigma = 0)
        assert [r[2] for r in rb] == [-r[1] for r in rb]  # B: its own module's code
        state = a.fmu.getFMUstate()
        assert b.status("fmi2SetFMUstate", state) == 3  # a state of another model is refused
        a.fmu.freeFMUstate(state)
        assert "belongs to 'gacpp_toy_slave.GacppToySlave'" in b.errors()[0]
    finally:
        a.close()
        b.close()


def test_same_module_name_with_other_code_is_refused(tmp_path, monkeypatch):
    """A second FMU whose script has an already-loaded module name must not run the other code."""
    other = tmp_path / "src" / TOY_SCRIPT.name  # same stem, different code and model name
    other.parent.mkdir()
    other.write_text(TOY_SCRIPT.read_text().replace('model_name = "GacppToy"', 'model_name = "GacppToyC"'))
    monkeypatch.setattr(sys, "path", [p for p in sys.path if Path(p or ".").resolve() != TOY_DIR])
    fmu = build_fmu(other, tmp_path, packages=PROJECT)
    assert "gacpp_toy_slave" in sys.modules  # loaded by this test module from tests/toy_slave
    h = FmuHost(fmu, "c", instantiate=False)
    try:
        # the base logs the refusal in __init__; the shim flushes it at once and refuses the instance
        with pytest.raises(Exception, match="Failed to instantiate model"):
            h.instantiate()
        assert "already loaded in this process" in h.errors()[0] and "issue 228" in h.errors()[0]
    finally:
        h.close()
    plain = build_fmu(other, tmp_path / "plain", packages=PROJECT, shim=False)
    h = FmuHost(plain, "p")
    try:
        assert h.errors() == []  # held back until the first call (see FmuSlaveBase.log)
        h.get("T")
        assert "already loaded in this process" in h.errors()[0]
        h.init()
        assert h.step(0.0, 0.01) == 2
    finally:
        h.close()


# fmpy's FMU2Slave with its default callbacks, not FmuHost: the test reads what fmpy's printer writes
FREE_SCRIPT = textwrap.dedent("""
    import sys
    sys.path.insert(0, sys.argv[2])
    import gacpp_toy_slave # the module name is taken: the FMU logs an error in __init__
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    md = read_model_description(sys.argv[1])
    unzip = extract(sys.argv[1])
    refused = 0
    for i in range(4):
        f = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="i")
        try:
            f.instantiate(loggingOn=bool(i % 2))
        except Exception:  # the shim refuses an instance that logged an error in __init__
            refused += 1
            f.freeLibrary()
            continue
        f.freeInstance()  # no FMI call in between: nothing may be queued
    print("ok", refused)
""")


@pytest.mark.parametrize("shim", [True, False], ids=["shim", "plain"])
def test_free_right_after_instantiation_with_an_init_error(tmp_path, monkeypatch, shim):
    other = tmp_path / "src" / TOY_SCRIPT.name
    other.parent.mkdir()
    other.write_text(TOY_SCRIPT.read_text().replace('model_name = "GacppToy"', 'model_name = "GacppToyD"'))
    monkeypatch.setattr(sys, "path", [p for p in sys.path if Path(p or ".").resolve() != TOY_DIR])
    if shim and find_c_compiler() is None:
        pytest.skip("no C compiler for the FMI shim")
    fmu = build_fmu(other, tmp_path, packages=PROJECT, shim=shim)
    script = tmp_path / "free.py"
    script.write_text(FREE_SCRIPT)
    out = subprocess.run([sys.executable, str(script), str(fmu), str(TOY_DIR)], capture_output=True, text=True,
                         timeout=120, cwd=tmp_path)
    # with the shim every instantiation is refused (the error logged in __init__), without it none
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == ("ok 4" if shim else "ok 0")
    if shim:  # fmpy's default logger prints the reason when loggingOn is true (i = 1, 3)
        assert out.stdout.count("issue 228") == 2


class TestBuildProperties:
    def test_repeatable_and_deterministic(self, tmp_path, monkeypatch):
        # a snapshot of the gacpp tree: the packages may be edited while the test runs
        project = [stage_gacpp(tmp_path / "src", PROJECT)]
        kw = dict(project_files=project, include_base=False, readme="# r\n")
        monkeypatch.setenv("SOURCE_DATE_EPOCH", "1700000000")
        one = build_fmu(TOY_SCRIPT, tmp_path / "one", **kw)
        two = build_fmu(TOY_SCRIPT, tmp_path / "two", **kw)
        assert one.read_bytes() == two.read_bytes()
        md = ET.fromstring(zipfile.ZipFile(one).read("modelDescription.xml"))
        assert md.get("generationDateAndTime") == "2023-11-14T22:13:20Z"
        monkeypatch.delenv("SOURCE_DATE_EPOCH")
        three = build_fmu(TOY_SCRIPT, tmp_path / "three", **kw)
        md3 = ET.fromstring(zipfile.ZipFile(three).read("modelDescription.xml"))
        assert md3.get("guid") == md.get("guid")  # the GUID follows the content, not the clock
        four = build_fmu(TOY_SCRIPT, tmp_path / "four", **{**kw, "readme": "# other\n"})
        md4 = ET.fromstring(zipfile.ZipFile(four).read("modelDescription.xml"))
        assert md4.get("guid") != md.get("guid")

    def test_failed_rebuild_leaves_the_old_fmu(self, tmp_path, monkeypatch):
        fmu = build_fmu(TOY_SCRIPT, tmp_path, packages=PROJECT)
        digest = hashlib.sha256(fmu.read_bytes()).hexdigest()
        monkeypatch.setattr(fmubuild, "_validate", lambda path: ["injected problem"])
        with pytest.raises(FmuValidationError, match="injected problem") as info:
            build_fmu(TOY_SCRIPT, tmp_path, packages=PROJECT)
        assert info.value.problems == ["injected problem"]
        script = tmp_path / "src" / "gacpp_badunit_slave.py"  # same model name, an unknown unit
        script.parent.mkdir()
        script.write_text(TOY_SCRIPT.read_text().replace('unit="s", min=0.0', 'unit="furlong", min=0.0'))
        with pytest.raises(FmuBuildError, match=r"unknown unit\(s\) \['furlong'\]"):
            build_fmu(script, tmp_path, packages=PROJECT)
        assert sorted(p.name for p in tmp_path.iterdir()) == ["GacppToy.fmu", "src"]  # no leftovers
        assert hashlib.sha256(fmu.read_bytes()).hexdigest() == digest

    def test_model_name_override_and_module_state_restored(self, tmp_path):
        before = sys.modules.get("gacpp_toy_slave")
        path_before = sys.path[:]
        fmu = build_fmu(TOY_SCRIPT, tmp_path, packages=PROJECT, model_name="RenamedToy")
        assert fmu.name == "RenamedToy.fmu"
        assert sys.modules.get("gacpp_toy_slave") is before and sys.path == path_before
        with zipfile.ZipFile(fmu) as zf:
            assert "binaries/linux64/RenamedToy.so" in zf.namelist()
        h = FmuHost(fmu, "r")
        try:
            h.init()
            assert h.step(0.0, 0.01) == 0
        finally:
            h.close()

    def test_script_without_slave_class(self, tmp_path):
        script = tmp_path / "gacpp_empty_slave.py"
        script.write_text("X = 1\n")
        with pytest.raises(FmuBuildError, match="pythonfmu could not build gacpp_empty_slave.py"):
            build_fmu(script, tmp_path / "out", packages=PROJECT)
        assert not (tmp_path / "out").exists() or list((tmp_path / "out").iterdir()) == []
