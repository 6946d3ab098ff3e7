"""`gacpp check` on the project's FMUs and on deliberately broken copies."""

import json
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from gacpp.cosim.check import check_fmu
from gacpp.fmu.builder import build_fmu

pytestmark = pytest.mark.integration

HERE = Path(__file__).parent


def _copy(src: Path, dst: Path, *, drop=(), xml=None):
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            if any(item.filename.startswith(d) for d in drop):
                continue
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml" and xml is not None:
                text = data.decode()
                new = xml(text)
                assert new != text, "the tampering changed nothing"
                data = new.encode()
            zout.writestr(item, data)
    return dst


def _by_name(checks):
    """The check of each name; of several (the role's reasons and notes), the first that failed."""
    out = {}
    for c in checks:
        if c.name not in out or (out[c.name].ok and not c.ok):
            out[c.name] = c
    return out


@pytest.mark.parametrize("model, role", [("GacppController", "controller"), ("ExoKneePlant", "plant"),
                                         ("GaitPattern", "pattern")])
def test_project_fmus_pass_every_check(project_fmus, model, role):
    checks = check_fmu(project_fmus[model], role)
    assert [c.name for c in checks] == ["model-description", "binary", "sequence", "illegal-calls",
                                        "finite-outputs", "role", "host"]
    assert all(c.ok for c in checks), [c.line() for c in checks if not c.ok]


def test_binary_removed(project_fmus, tmp_path):
    bad = _copy(project_fmus["ExoKneePlant"], tmp_path / "nobin.fmu", drop=("binaries/linux64/",))
    c = _by_name(check_fmu(bad))
    assert not c["binary"].ok and "no binary for this platform" in c["binary"].detail
    assert c["model-description"].ok  # fmpy validate alone would not notice


def test_initial_unknowns_removed(project_fmus, tmp_path):
    def strip(text):
        i = text.index("<InitialUnknowns>")
        j = text.index("</InitialUnknowns>") + len("</InitialUnknowns>")
        return text[:i] + text[j:]

    bad = _copy(project_fmus["ExoKneePlant"], tmp_path / "noiu.fmu", xml=strip)
    c = _by_name(check_fmu(bad, strict=True))
    assert not c["model-description"].ok and "InitialUnknowns" in c["model-description"].detail
    # an FMU that fmpy validate faults but that still runs can fill a role: a warning, not a failure
    c = _by_name(check_fmu(bad))
    assert c["model-description"].ok and c["model-description"].warning
    assert "InitialUnknowns" in c["model-description"].detail


def _in_variable(text, name, old, new):
    i = text.index(f'name="{name}"')
    j = text.index("</ScalarVariable>", i)
    seg = text[i:j]
    assert old in seg
    return text[:i] + seg.replace(old, new, 1) + text[j:]


def test_unit_changed(project_fmus, tmp_path):
    bad = _copy(project_fmus["ExoKneePlant"], tmp_path / "deg.fmu",
                xml=lambda t: _in_variable(t, "theta", 'unit="rad"', 'unit="deg"'))
    c = _by_name(check_fmu(bad, "plant"))
    assert not c["role"].ok and "theta: expected" in c["role"].detail and "unit deg" in c["role"].detail


def test_contract_variable_renamed(project_fmus, tmp_path):
    bad = _copy(project_fmus["GacppController"], tmp_path / "renamed.fmu",
                xml=lambda t: t.replace('name="tau"', 'name="torque"'))
    c = _by_name(check_fmu(bad, "controller"))
    assert not c["role"].ok and "tau: expected" in c["role"].detail and "no such variable" in c["role"].detail


def test_output_given_a_start_value(project_fmus, tmp_path):
    # theta is a calculated output: a start value is not allowed on it
    bad = _copy(project_fmus["ExoKneePlant"], tmp_path / "start.fmu",
                xml=lambda t: _in_variable(t, "theta", 'unit="rad"', 'unit="rad" start="0.5"'))
    c = _by_name(check_fmu(bad, strict=True))
    assert not c["model-description"].ok and "start" in c["model-description"].detail


def test_slave_that_raises_in_do_step(tmp_path):
    fmu = build_fmu(HERE / "broken_slave" / "gacpp_raising_plant.py", tmp_path, include_base=False,
                    units={"tau": "N.m", "theta": "rad", "omega": "rad/s"}, shim=False)
    checks = check_fmu(fmu, "plant")
    c = _by_name(checks)
    assert c["model-description"].ok and c["binary"].ok and c["role"].ok
    assert not c["sequence"].ok
    assert "fmi2DoStep returned fmi2Fatal" in c["sequence"].detail or "crashed" in c["sequence"].detail


def test_cli_exit_codes_and_json(project_fmus, tmp_path):
    ok = subprocess.run([sys.executable, "-m", "gacpp.cli", "check", "--role", "pattern",
                         str(project_fmus["GaitPattern"])], capture_output=True, text=True)
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert "checks ok, 1 with warnings, 0 failed" in ok.stdout  # the host's needs of a pythonfmu FMU
    bad = _copy(project_fmus["GaitPattern"], tmp_path / "nobin.fmu", drop=("binaries/linux64/",))
    r = subprocess.run([sys.executable, "-m", "gacpp.cli", "check", "--json", str(bad)], capture_output=True, text=True)
    assert r.returncode == 1
    rows = json.loads(r.stdout)
    assert any(row["name"] == "binary" and not row["ok"] for row in rows)
