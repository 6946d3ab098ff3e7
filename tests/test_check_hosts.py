"""`gacpp check` and `gacpp simulate` where the host refuses: an FMU its host will not
instantiate, the Model Exchange solver the user gives, a compiled loop asked for that cannot be
built. The FMUs are the third-party-style plants (tests/third_party), edited in tmp_path."""

import os
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from third_party.build import build_plant

from gacpp.cosim.check import check_fmu

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def plants(tmp_path_factory):
    out = tmp_path_factory.mktemp("plants")
    return {name: build_plant(name, out) for name in ("ContractKnee", "MeKnee")}


def _sequence(checks):
    (c,) = [c for c in checks if c.name == "sequence"]
    return c


def _with_guid(src: Path, dst: Path, guid: str) -> Path:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                text = data.decode()
                new = re.sub(r'guid="[^"]*"', f'guid="{guid}"', text, count=1)
                assert new != text
                data = new.encode()
            zout.writestr(item, data)
    return dst


@pytest.mark.parametrize("style", ["ContractKnee", "MeKnee"])
def test_an_fmu_that_refuses_to_instantiate_fails_the_sequence_with_its_reason(plants, tmp_path, style):
    """A model description whose GUID is not the binary's: the FMU's own reason, not a crash."""
    bad = _with_guid(plants[style], tmp_path / f"{style}.fmu", "{00000000-0000-0000-0000-000000000000}")
    c = _sequence(check_fmu(bad, "plant"))
    assert not c.ok and "importer crashed" not in c.detail
    assert c.detail.startswith("failed in the normal calling sequence: instantiation failed: fmi2Instantiate: GUID "
                               "{00000000-0000-0000-0000-000000000000} does not match the binary's"), c.detail


def test_a_model_exchange_fmu_is_checked_with_the_solver_given(plants):
    """solver_step = 1 ns needs a million RK4 steps per 1-ms step: past the host's work bound, so
    the sequence fails with that reason; CVode (the default) passes."""
    checks = check_fmu(plants["MeKnee"], "plant", options={"solver_step": "1e-9"})
    binary, sequence = (next(c for c in checks if c.name == n) for n in ("binary", "sequence"))
    assert "integrated by the host: rk4, step 1e-09 s" in binary.detail
    assert not sequence.ok and "RK4 steps of 1e-09 s" in sequence.detail, sequence.detail
    checks = check_fmu(plants["MeKnee"], "plant")
    assert all(c.ok for c in checks) and any("integrated by the host: cvode" in c.detail for c in checks)


def _no_compiler_env(tmp_path):
    """GACPP_MASTER_LOOP=c, no `cc` or `gcc` on PATH, an empty cache (nothing compiled before)."""
    return {**os.environ, "GACPP_MASTER_LOOP": "c", "PATH": str(Path(sys.executable).parent),
            "GACPP_CACHE_DIR": str(tmp_path / "cache")}


def test_a_compiled_loop_that_cannot_be_built_is_one_line_of_simulate_and_a_failed_check(plants, project_fmus,
                                                                                        tmp_path):
    if any(Path(sys.executable).parent.joinpath(c).exists() for c in ("cc", "gcc")):
        pytest.skip("a C compiler beside the interpreter")
    env = _no_compiler_env(tmp_path)
    r = subprocess.run([sys.executable, "-m", "gacpp", "simulate", "--plant", str(plants["MeKnee"]),
                        "--controller-fmu", str(project_fmus["GacppControllerC"]),
                        "--pattern", str(project_fmus["GaitPatternC"]), "--scenario", "ideal", "--duration", "0.1",
                        "--out", str(tmp_path / "out"), "--no-plot"],
                       capture_output=True, text=True, timeout=300, env=env, cwd=ROOT)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    (line,) = [s for s in r.stderr.splitlines() if s.startswith("gacpp simulate: error:")]
    assert "GACPP_MASTER_LOOP=c but the" in line and "no C compiler: neither `cc` nor `gcc` is on PATH" in line
    r = subprocess.run([sys.executable, "-m", "gacpp", "check", "--role", "plant", str(plants["MeKnee"])],
                       capture_output=True, text=True, timeout=300, env=env, cwd=ROOT)
    assert r.returncode == 1 and "importer crashed" not in r.stdout, r.stdout
    assert re.search(r"FAIL  MeKnee.fmu: sequence: failed in the normal calling sequence: GACPP_MASTER_LOOP=c but "
                     r"the compiled Model Exchange loops are unavailable: no C compiler", r.stdout), r.stdout


def test_an_fmi3_model_exchange_fmu_cannot_fill_a_role_and_is_not_run(project_fmus, tmp_path):
    """The project's FMI 3.0 ideal plant with its CoSimulation element made ModelExchange: with a
    role, it cannot fill it (the reason names both versions); without one, the runtime checks say
    why they are not run, instead of a missing FMI 2.0 binary."""
    src = project_fmus["fmi3/ExoKneeIdealC"]
    me3 = tmp_path / "Me3.fmu"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(me3, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                text = data.decode()
                new = re.sub(r'<CoSimulation modelIdentifier="(\w+)"[^>]*/>', r'<ModelExchange modelIdentifier="\1"/>',
                             text)
                assert new != text
                data = new.encode()
            zout.writestr(item, data)
    checks = check_fmu(me3, "plant")
    assert [c.name for c in checks if not c.ok] == ["role"] and "sequence" not in [c.name for c in checks]
    (role,) = [c for c in checks if c.name == "role" and not c.ok]
    assert "the host integrates FMI 2.0 Model Exchange FMUs only" in role.detail
    assert role.detail.endswith("found FMI 3.0, Model Exchange only")
    c = _sequence(check_fmu(me3))
    assert not c.ok and c.detail.startswith("not run: FMI 3.0 Model Exchange only"), c.detail
