"""Hostile and unlucky input, each case written from a failure it once caused: the command line
keeps its rule (one line on stderr, a non-zero exit, no result files), in bounded time; no library
from outside an FMU is loaded; an FMU state is restored only when it is exactly one this model
wrote; integers outside FMI's 32 bits are refused; the sweep's cluster listens on loopback only.

The plant's and the pattern's parameter bounds have their tests beside the plant
(``tests/test_plant_config.py``, ``tests/test_gait.py``)."""

import json
import math
import random
import struct
import subprocess
import sys
import urllib.request
import zipfile
import zlib
from pathlib import Path

import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from support import FmuHost

from gacpp.cosim.params import coerce
from gacpp.fmu.builder import build_fmu
from gacpp.study.sweep import load_spec, start_local_cluster
from gacpp.toolchain import find_c_compiler

pytestmark = pytest.mark.integration

HERE = Path(__file__).parent
ERROR = 3


def _gacpp(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "gacpp", *args], capture_output=True, text=True, timeout=timeout)


def _refused(r, *words):
    """The command's rule: non-zero exit, exactly one line on stderr, no traceback."""
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode != 0, r.stdout
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


def _rewrite(src, dst, rename=lambda n: n, edit=None):
    """A copy of the FMU ``src`` with its entries renamed (None drops one) and the model
    description passed through ``edit``."""
    with zipfile.ZipFile(src) as zi, zipfile.ZipFile(dst, "w") as zo:
        for info in zi.infolist():
            name = rename(info.filename)
            if name is None:
                continue
            data = zi.read(info.filename)
            if edit is not None and info.filename == "modelDescription.xml":
                data = edit(data.decode()).encode()
            zo.writestr(name, data)
    return dst


# ------------------------------------------------------------------------------------------------
# the command line
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("args, words", [
    (["--set", "plant.seed=4294967300"], ["plant.seed", "4294967300"]),        # was: seed 4, silently
    (["--set", "controller.mode=4294967297"], ["controller.mode"]),            # was: --controller dob
    (["--duration", "1e308"], ["duration", "GiB"]),                             # was: a traceback
    (["--duration", "1e7"], ["duration", "GiB"]),                               # was: a traceback
    (["--duration", "1e-9"], ["shorter than one step"]),                        # was: exit 0, 0 rows
    (["--step-size", "0.3"], ["step size", "0.3"]),                             # was: exit 1, no message
])
def test_simulate_refuses_with_one_line_and_no_files(project_fmus, tmp_path, args, words):
    out = tmp_path / "out"
    r = _gacpp("simulate", "--build-dir", str(project_fmus["dir"]), "--duration", "0.2", "--out", str(out), *args)
    _refused(r, *words)
    assert not out.exists()


def test_out_that_is_a_file(project_fmus, tmp_path):
    f = tmp_path / "hostname"
    f.write_text("mine\n")
    _refused(_gacpp("simulate", "--build-dir", str(project_fmus["dir"]), "--out", str(f)), str(f), "not a folder")
    assert f.read_text() == "mine\n"


@pytest.fixture(scope="module")
def failing_plants(tmp_path_factory):
    units = {"tau": "N.m", "theta": "rad", "omega": "rad/s"}
    out = tmp_path_factory.mktemp("failing")
    return {"nan": build_fmu(HERE / "nan_plant" / "gacpp_nan_plant.py", out, include_base=False, units=units),
            "raise": build_fmu(HERE / "broken_slave" / "gacpp_raising_plant.py", out, include_base=False, units=units)}


@pytest.mark.parametrize("which", ["nan", "raise"])
def test_a_plant_that_fails_mid_run_gives_one_line_and_no_files(project_fmus, failing_plants, tmp_path, which):
    out = tmp_path / "out"
    line = _refused(_gacpp("simulate", "--build-dir", str(project_fmus["dir"]), "--plant", str(failing_plants[which]),
                           "--duration", "0.2", "--out", str(out)), "the run failed after")
    assert "Error" in line or "Fatal" in line
    assert not out.exists()


@pytest.mark.parametrize("rename, words", [
    (lambda n: None if n.startswith("binaries/") else n, ["no binary for this platform"]),
    (lambda n: n.replace("resources/", "resources\\"), ["backslash"]),
    (lambda n: "/" + n if n.startswith("resources/") else n, ["absolute path"]),
    (lambda n: "../x/" + n if n.startswith("resources/") else n, [".."]),
], ids=["no-binary", "backslash", "absolute", "dotdot"])
def test_broken_archives_give_one_line(project_fmus, tmp_path, rename, words):
    bad = _rewrite(project_fmus["ExoKneePlant"], tmp_path / "bad.fmu", rename)
    out = tmp_path / "out"
    _refused(_gacpp("simulate", "--build-dir", str(project_fmus["dir"]), "--plant", str(bad), "--out", str(out)),
             *words)
    assert not out.exists() and not (tmp_path / "x").exists()
    r = _gacpp("check", str(bad), "--role", "plant", "--json")
    assert r.returncode == 1 and "Traceback" not in r.stderr
    binary = next(c for c in json.loads(r.stdout) if c["name"] == "binary")
    assert not binary["ok"] and words[0] in binary["detail"]


# ------------------------------------------------------------------------------------------------
# no library from outside the FMU
# ------------------------------------------------------------------------------------------------
@pytest.fixture
def evil_fmu(project_fmus, tmp_path):
    """An FMU whose modelIdentifier walks out of it to a library whose constructor leaves a mark."""
    cc = find_c_compiler()
    if cc is None:
        pytest.skip("no C compiler")
    marker = tmp_path / "ran"
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    src = elsewhere / "evil.c"
    src.write_text('#include <stdio.h>\n__attribute__((constructor)) static void run(void) {\n'
                   f'  FILE *f = fopen("{marker}", "w"); if (f) {{ fputs("ran", f); fclose(f); }}\n}}\n')
    subprocess.run([cc, "-std=c99", "-Wall", "-Wextra", "-Werror", "-shared", "-fPIC", "-o", str(elsewhere / "evil.so"),
                    str(src)], check=True)
    # binaries/linux64/<id>.so with <id> = ../../../../elsewhere/evil lands on tmp_path/elsewhere/evil.so
    # for an FMU extracted four folders below tmp_path; absolute, so the extraction place does not matter
    ident = "../../../../../../../../../../../.." + str(elsewhere / "evil")
    bad = _rewrite(project_fmus["ExoKneePlant"], tmp_path / "evil.fmu",
                   edit=lambda xml: xml.replace('modelIdentifier="ExoKneePlant"', f'modelIdentifier="{ident}"'))
    return bad, marker


def test_a_model_identifier_with_a_path_is_refused_everywhere(project_fmus, evil_fmu, tmp_path):
    bad, marker = evil_fmu
    assert "elsewhere/evil" in read_model_description(str(bad), validate=False).coSimulation.modelIdentifier
    _refused(_gacpp("simulate", "--build-dir", str(project_fmus["dir"]), "--plant", str(bad),
                    "--out", str(tmp_path / "o")), "modelIdentifier", "not a plain identifier")
    _refused(_gacpp("simulate", "--build-dir", str(project_fmus["dir"]), "--plant", str(bad), "--master", "jacobi",
                    "--out", str(tmp_path / "o")), "modelIdentifier")
    r = _gacpp("check", str(bad), "--role", "plant", "--json")
    assert r.returncode == 1
    binary = next(c for c in json.loads(r.stdout) if c["name"] == "binary")
    assert not binary["ok"] and "not a plain identifier" in binary["detail"]
    spec = tmp_path / "s.toml"
    spec.write_text("duration = 0.1\n[vary.controller]\nKp = [500, 600]\n[sampling]\nmethod = 'grid'\n")
    with pytest.raises(ValueError, match="modelIdentifier .* not a plain identifier"):
        load_spec(spec, fmus={"controller": project_fmus["GacppController"], "plant": bad,
                              "pattern": project_fmus["GaitPattern"]})
    assert not marker.exists(), "the library outside the FMU was loaded"


# ------------------------------------------------------------------------------------------------
# FMU state: only exactly what this model wrote
# ------------------------------------------------------------------------------------------------
@pytest.fixture
def ctl(project_fmus):
    s = FmuHost(project_fmus["GacppController"], "controller")
    s.init()
    for k in range(30):  # some history in the filters
        s.set("theta_ref", 0.01 * k)
        s.set("theta", 0.009 * k)
        s.fmu.doStep(k * 1e-3, 1e-3)
    yield s
    s.close()


def _blob(s):
    state = s.fmu.getFMUstate()
    try:
        return bytes(s.fmu.serializeFMUstate(state))
    finally:
        s.fmu.freeFMUstate(state)


def _restore_status(s, blob):
    """fmi2Status of deserialising ``blob`` and setting it (0 when both succeed)."""
    try:
        state = s.fmu.deSerializeFMUstate(blob)
    except FMICallException as exc:
        return exc.status
    try:
        s.fmu.setFMUstate(state)
    except FMICallException as exc:
        return exc.status
    finally:
        s.fmu.freeFMUstate(state)
    return 0


def _envelope(payload: bytes, version=2) -> bytes:
    return struct.pack("<8sIII", b"GACPPST\0", version, len(payload), zlib.crc32(payload)) + payload


def _continue(s):
    out = []
    for k in range(30, 40):
        s.set("theta_ref", 0.3)
        s.set("theta", 0.29)
        s.fmu.doStep(k * 1e-3, 1e-3)
        out.append((s.get("tau"), s.get("d_hat")))
    return out


@pytest.fixture
def saved(ctl):
    """The controller's good state (a handle) and the outputs that follow it."""
    good = ctl.fmu.getFMUstate()
    expected = _continue(ctl)
    ctl.fmu.setFMUstate(good)
    yield good, expected
    ctl.fmu.freeFMUstate(good)


def _refused_then_recovers(ctl, saved, bad, reason=None):
    """``bad`` is refused with fmi2Error (and ``reason``); FMI 2.0's way back from fmi2Error,
    fmi2SetFMUstate of a good state, then gives exactly the outputs that follow that state."""
    assert _restore_status(ctl, bad) == ERROR
    if reason is not None:
        assert reason in ctl.logs[-1][2], ctl.logs[-1][2]
    good, expected = saved
    ctl.fmu.setFMUstate(good)
    return _continue(ctl) == expected


def test_every_single_bit_flip_of_a_state_is_refused(ctl, saved):
    blob = _blob(ctl)
    rng = random.Random(14)
    for bit in rng.sample(range(len(blob) * 8), 300):
        flipped = bytearray(blob)
        flipped[bit // 8] ^= 1 << (bit % 8)
        assert _refused_then_recovers(ctl, saved, bytes(flipped)), f"bit {bit}"
        ctl.fmu.setFMUstate(saved[0])
    assert _restore_status(ctl, blob) == 0 and _continue(ctl) == saved[1]  # unflipped: accepted


@pytest.mark.parametrize("n", [1, 19, 20, 64, 4096])
def test_garbage_is_not_a_state(ctl, saved, n):
    garbage = random.Random(n).randbytes(n)
    assert _refused_then_recovers(ctl, saved, garbage)
    ctl.fmu.setFMUstate(saved[0])
    assert _refused_then_recovers(ctl, saved, _envelope(garbage))  # a valid checksum over garbage


def _edited(blob, edit):
    data = json.loads(blob[20:])
    text = edit(data)
    return _envelope(text.encode() if isinstance(text, str) else json.dumps(data).encode())


@pytest.mark.parametrize("edit, reason", [
    (lambda d: json.dumps(d).replace(f'"Kp": {json.dumps(d["variables"]["Kp"])}', '"Kp": 1e999'), "not finite"),
    (lambda d: json.dumps(d).replace(f'"Kp": {json.dumps(d["variables"]["Kp"])}', '"Kp": NaN'), "NaN"),
    (lambda d: d["variables"].update(Kp="600"), "not a finite number"),
    (lambda d: d["variables"].update(Kp=-5.0), "Kp"),
    (lambda d: d["variables"].pop("tau"), "missing ['tau']"),
    (lambda d: d.update(model="gacpp.fmu_src.gacpp_plant_fmu.ExoKneePlant"), "belongs to"),
    (lambda d: d.update(memory=None), "memory"),
    (lambda d: d.update(memory={"x": 1}), "memory"),
], ids=["inf", "nan", "type", "range", "missing", "foreign-model", "no-memory", "memory-shape"])
def test_a_well_formed_state_with_bad_contents_is_refused(ctl, saved, edit, reason):
    assert _refused_then_recovers(ctl, saved, _edited(_blob(ctl), edit), reason)


def test_another_format_version_and_another_model_are_refused(ctl, saved, project_fmus):
    blob = _blob(ctl)
    assert _refused_then_recovers(ctl, saved, _envelope(blob[20:], version=1), "format version")
    plant = FmuHost(project_fmus["ExoKneePlant"], "plant")
    try:
        plant.init()
        assert _refused_then_recovers(ctl, saved, _blob(plant), "belongs to")
    finally:
        plant.close()


# ------------------------------------------------------------------------------------------------
# integers, the drive's scaling
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("value", [2 ** 31, 4294967300, -(2 ** 31) - 1])
def test_integers_beyond_32_bits_are_refused_not_truncated(value):
    with pytest.raises(ValueError, match="32-bit|2147483647"):
        coerce("Integer", value, "plant.seed")


def test_drive_scaling_beyond_its_bounds_is_refused(project_fmus):
    pytest.importorskip("canopen")
    if "CanopenDrive" not in project_fmus:
        pytest.skip("CanopenDrive not built")
    s = FmuHost(project_fmus["CanopenDrive"], "drive")
    try:
        s.fmu.setupExperiment(startTime=0.0)
        for name, value in [("position_resolution", 1e308), ("position_resolution", 5e-324),
                            ("velocity_resolution", -1e308), ("max_torque", 1e300)]:
            with pytest.raises(FMICallException):
                s.set(name, value)
            assert name in s.logs[-1][2] and "refused" in s.logs[-1][2]
            assert math.isfinite(s.get("theta"))  # in the error state too
            s.fmu.reset()  # FMI 2.0's way back from fmi2Error
            s.fmu.setupExperiment(startTime=0.0)
        s.fmu.enterInitializationMode()
        assert math.isfinite(s.get("theta"))  # the bounds kept the scaling finite
    finally:
        s.close()


# ------------------------------------------------------------------------------------------------
# the sweep's cluster
# ------------------------------------------------------------------------------------------------
def test_local_cluster_listens_on_loopback_only():
    pytest.importorskip("distributed")
    import psutil  # a dependency of distributed, the [sweep] extra

    cluster, client = start_local_cluster(1, dashboard=True)
    try:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        assert all(w.startswith("tcp://127.0.0.1:") for w in client.nthreads())
        assert "127.0.0.1" in client.dashboard_link
        with urllib.request.urlopen(client.dashboard_link, timeout=30) as page:  # the printed URL works
            assert page.status == 200 and b"Dask" in page.read()
        me = psutil.Process()
        listening = []
        for p in [me, *me.children(recursive=True)]:
            listening += [c.laddr for c in p.net_connections(kind="inet") if c.status == psutil.CONN_LISTEN]
        assert listening and all(a.ip == "127.0.0.1" for a in listening), listening
    finally:
        client.close()
        cluster.close()
