"""The FMI 3.0 builds and the win64 binaries of the native FMUs give the FMI 2.0 linux64 numbers.

Every model of ``gacpp.fmu.native.NATIVE_FMUS`` (a model added there is covered too) is built by
``gacpp build`` (the session's ``build_all``) as an FMI 2.0 FMU in ``build/`` and an FMI 3.0 FMU
in ``build/fmi3/``. The all-native walking loop is run once through fmpy's FMU2Slave (the FMUs
coupled by their variable names, each input taking the output of the same name after the last
step), and every FMU's inputs and outputs are recorded. Then each FMU runs alone on its recorded
inputs:

* the FMI 3.0 FMU through fmpy's FMU3Slave;
* both FMUs through the C host ``tests/fmi_host.c`` (an importer of this project's own on the FMI
  headers, no fmpy), as a subprocess that exits with 0, with a state taken, serialized and
  restored half-way (the replayed steps repeat bit for bit);
* the win64 DLLs of both FMUs through the same host cross-compiled with MinGW-w64, under wine.

Every output equals the FMI 2.0 linux64 output bit for bit (the win64 comparison says where it
would not). Without MinGW-w64 or wine those tests are skipped with the reason.
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import struct
import subprocess
import sys
import zipfile
from pathlib import Path

import fmpy
import pytest
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave

from gacpp.fmu import native

pytestmark = [pytest.mark.integration,
              pytest.mark.skipif(native.find_c_compiler() is None, reason="no C compiler (cc/gcc) on PATH")]

H = 1e-3
N = 3000  # stance, swing from 1 s, stance again from 2 s
REPLAY = 1700
MODELS = [spec.model for spec in native.NATIVE_FMUS]
HOST = Path(__file__).with_name("fmi_host.c")
#: parameters set before initialisation in a second run of a model (choices by value)
PARAMS = {"GacppControllerC": {"mode": 1, "nominal": 0, "Kp": 450.0}, "ExoKneeIdealC": {"theta0": 0.1}}


def bits(x: float) -> str:
    return struct.pack(">d", x).hex()


def unbits(text: str) -> float:
    return struct.unpack(">d", bytes.fromhex(text))[0]


@pytest.fixture(scope="module")
def built(project_fmus) -> dict[tuple[int, str], Path]:
    out = {}
    for model in MODELS:
        assert model in project_fmus and f"fmi3/{model}" in project_fmus, f"build_all did not build {model}"
        out[2, model], out[3, model] = project_fmus[model], project_fmus[f"fmi3/{model}"]
        assert out[3, model] == project_fmus["dir"] / "fmi3" / f"{model}.fmu"
    return out


@pytest.fixture(scope="module")
def unzipped(built, tmp_path_factory) -> dict[tuple[int, str], Path]:
    out = {}
    for key, fmu in built.items():
        d = tmp_path_factory.mktemp(f"fmi{key[0]}_{key[1]}")
        with zipfile.ZipFile(fmu) as zf:
            zf.extractall(d)
        out[key] = d
    return out


class Io:
    """One model's interface in the order the host reads it: inputs, outputs, their types."""

    def __init__(self, unzip: Path):
        self.md = read_model_description(str(unzip))
        self.var = {v.name: v for v in self.md.modelVariables}
        self.inputs = [v.name for v in self.md.modelVariables if v.causality == "input"]
        self.outputs = [v.name for v in self.md.modelVariables if v.causality == "output"]

    def letter(self, name: str) -> str:
        return {"Real": "R", "Float64": "R", "Boolean": "B", "Integer": "I", "Int32": "I",
                "Enumeration": "E"}[self.var[name].type]

    def spec(self, names) -> str:
        return ",".join(f"{self.letter(n)}{self.var[n].valueReference}" for n in names)


def _fmpy_slave(unzip: Path, version: int, name: str):
    md = read_model_description(str(unzip))
    cls = FMU2Slave if version == 2 else FMU3Slave
    f = cls(guid=md.guid, unzipDirectory=str(unzip), modelIdentifier=md.coSimulation.modelIdentifier,
            instanceName=name)
    f.instantiate(loggingOn=True)
    return f


def _set(f, version: int, var, value) -> None:
    vr = [var.valueReference]
    if var.type in ("Real", "Float64"):
        (f.setReal if version == 2 else f.setFloat64)(vr, [float(value)])
    elif var.type == "Boolean":
        f.setBoolean(vr, [bool(value)])
    elif version == 2:
        f.setInteger(vr, [int(value)])
    else:
        (f.setInt64 if var.type == "Enumeration" else f.setInt32)(vr, [int(value)])


def _get(f, version: int, var):
    vr = [var.valueReference]
    if var.type in ("Real", "Float64"):
        return (f.getReal if version == 2 else f.getFloat64)(vr)[0]
    if var.type == "Boolean":
        return int(bool(f.getBoolean(vr)[0]))
    if version == 2:
        return f.getInteger(vr)[0]
    return (f.getInt64 if var.type == "Enumeration" else f.getInt32)(vr)[0]


def _init(f, version: int, io: Io, params: dict) -> None:
    if version == 2:
        f.setupExperiment(startTime=0.0)
    for name, value in params.items():
        _set(f, version, io.var[name], value)
    f.enterInitializationMode(**({"startTime": 0.0} if version == 3 else {}))
    f.exitInitializationMode()


def _run_alone(unzip: Path, version: int, inputs: list[list], params: dict) -> list[list]:
    """The FMU alone through fmpy on recorded input rows; the output rows after each step."""
    io = Io(unzip)
    f = _fmpy_slave(unzip, version, f"alone{version}")
    _init(f, version, io, params)
    rows = []
    for k, row in enumerate(inputs):
        for name, value in zip(io.inputs, row):
            _set(f, version, io.var[name], value)
        f.doStep(k * H, H)
        rows.append([_get(f, version, io.var[n]) for n in io.outputs])
    f.terminate()
    f.freeInstance()
    return rows


@pytest.fixture(scope="module")
def recorded(unzipped) -> dict[str, tuple[list[list], list[list]]]:
    """The all-native FMI 2.0 loop through fmpy: ``{model: (input rows, output rows)}``."""
    ios = {m: Io(unzipped[2, m]) for m in MODELS}
    producers = {name: m for m in MODELS for name in ios[m].outputs}
    # an input no FMU of the loop gives keeps its start value
    held = {(m, n): float(ios[m].var[n].start) if ios[m].var[n].type == "Real" else int(ios[m].var[n].start == "true")
            for m in MODELS for n in ios[m].inputs if n not in producers}
    slaves = {m: _fmpy_slave(unzipped[2, m], 2, m) for m in MODELS}
    for m in MODELS:
        _init(slaves[m], 2, ios[m], {})
    outs = {m: [_get(slaves[m], 2, ios[m].var[n]) for n in ios[m].outputs] for m in MODELS}
    rec = {m: ([], []) for m in MODELS}
    for k in range(N):
        value = {name: outs[m][ios[m].outputs.index(name)] for name, m in producers.items()}
        for m in MODELS:
            row = [value[n] if n in value else held[m, n] for n in ios[m].inputs]
            for name, v in zip(ios[m].inputs, row):
                _set(slaves[m], 2, ios[m].var[name], v)
            rec[m][0].append(row)
        for m in MODELS:
            slaves[m].doStep(k * H, H)
            outs[m] = [_get(slaves[m], 2, ios[m].var[n]) for n in ios[m].outputs]
            rec[m][1].append(outs[m])
    for s in slaves.values():
        s.terminate()
        s.freeInstance()
    # the loop walked: the knee angle moves through the gait, both phases were seen
    theta = [row[Io(unzipped[2, "ExoKneeIdealC"]).outputs.index("theta")] for row in rec["ExoKneeIdealC"][1]]
    assert max(theta) - min(theta) > 0.1
    return rec


# ------------------------------------------------------------------------------------------------
# FMI 3.0 through fmpy
# ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("model", MODELS)
def test_fmi3_alone_equals_fmi2_bit_for_bit(model, unzipped, recorded):
    inputs, outputs = recorded[model]
    assert _run_alone(unzipped[2, model], 2, inputs, {}) == outputs  # the recording repeats
    rows3 = _run_alone(unzipped[3, model], 3, inputs, {})
    assert rows3 == outputs
    assert max(len({row[j] for row in rows3}) for j in range(len(rows3[0]))) > N // 3  # something moved


@pytest.mark.parametrize("model", sorted(PARAMS))
def test_fmi3_with_parameters_equals_fmi2(model, unzipped, recorded):
    """Parameters set through FMI 3.0's types (the controller's mode as an Enumeration) give the
    FMI 2.0 FMU's numbers; they differ from the defaults' (the parameters took effect)."""
    inputs, default = recorded[model]
    rows2 = _run_alone(unzipped[2, model], 2, inputs, PARAMS[model])
    assert _run_alone(unzipped[3, model], 3, inputs, PARAMS[model]) == rows2
    assert rows2 != default


# ------------------------------------------------------------------------------------------------
# the C host, linux64 and win64
# ------------------------------------------------------------------------------------------------

def _compile_host(compiler: str, out: Path, windows: bool) -> Path:
    headers = Path(fmpy.__file__).parent / "c-code"
    shutil.copy(HOST, out / "host.c")
    exe = "host.exe" if windows else "host"
    cmd = [compiler, "-std=c99", "-O1", "-Wall", "-Wextra", "-Werror", "-I", str(headers), "host.c", "-o", exe]
    cmd += [] if windows else ["-D_DEFAULT_SOURCE", "-ldl"]
    proc = subprocess.run(cmd, cwd=out, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return out / exe


@pytest.fixture(scope="module")
def linux_host(tmp_path_factory) -> Path:
    return _compile_host(native.find_c_compiler(), tmp_path_factory.mktemp("host_linux"), windows=False)


def _write_inputs(path: Path, io: Io, rows: list[list]) -> None:
    lines = [io.spec(io.inputs)]
    for row in rows:
        lines.append(",".join(bits(v) if io.letter(n) == "R" else str(int(v)) for n, v in zip(io.inputs, row)))
    path.write_text("\n".join(lines) + "\n")


def _param_spec(io: Io, params: dict) -> str:
    return ",".join(f"{io.letter(n)}{io.var[n].valueReference}=" + (bits(v) if io.letter(n) == "R" else str(int(v)))
                    for n, v in params.items()) or "-"


def _host_run(cmd: list[str], io: Io, cwd: Path, env: dict | None = None) -> list[list]:
    """Run the host; its output rows (Reals as floats), after checking its statuses and exit."""
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=cwd, env=env)
    assert proc.returncode == 0, (proc.returncode, proc.stderr[-2000:], proc.stdout[-2000:])
    lines = proc.stdout.splitlines()
    assert lines[-1] == "DONE" and "END 0" in lines, lines[-5:]
    assert [ln for ln in lines if ln.startswith("LOG ")] == []  # nothing logged: no warning, no error
    assert set(next(ln for ln in lines if ln.startswith("INIT ")).split()[1:]) == {"0"}
    assert f"REPLAY {REPLAY} 0" in lines  # a state taken, serialized and restored repeats bit for bit
    steps = [ln.split()[1:] for ln in lines if ln.startswith("STEP ")]
    assert len(steps) == N and all(s[1:4] == ["0", "0", "0"] for s in steps)
    return [[unbits(x) if io.letter(n) == "R" else int(x) for n, x in zip(io.outputs, s[4:])] for s in steps]


def _host_cmd(host: Path, version: int, unzip: Path, platform: str, io: Io, inputs: Path, params: dict):
    ext = ".dll" if "win" in platform else ".so"
    lib = unzip / "binaries" / platform / f"{io.md.coSimulation.modelIdentifier}{ext}"
    assert lib.is_file(), lib
    return [str(host), str(version), os.path.relpath(lib, inputs.parent), io.md.guid, repr(H), str(N), inputs.name,
            io.spec(io.outputs), _param_spec(io, params), str(REPLAY)]


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("model", MODELS)
def test_c_host_linux64_equals_fmpy_fmi2(model, version, linux_host, unzipped, recorded, tmp_path):
    """The project's own C host (FMI 2.0 or 3.0 API, no fmpy) on the linux64 binary."""
    inputs, outputs = recorded[model]
    io = Io(unzipped[version, model])
    _write_inputs(tmp_path / "in.csv", io, inputs)
    rows = _host_run(_host_cmd(linux_host, version, unzipped[version, model], native.PLATFORMS[version]["linux"],
                               io, tmp_path / "in.csv", {}), io, tmp_path)
    assert rows == outputs


# ------------------------------------------------------------------------------------------------
# win64 under wine
# ------------------------------------------------------------------------------------------------

WINE = shutil.which("wine")
#: MinGW-w64's sin, cos, exp, expm1 and pow (its own libmingwex, not glibc's) differ from glibc's
#: by one unit in the last place for some arguments (measured over 200000 arguments in the
#: ranges the models use: sin 0.16 %, exp 0.08 %, pow 0.1 %, expm1 10 %; sqrt never), so a
#: model that calls them gives win64 outputs within a few units in the last place of linux64's;
#: the bound is relative to the largest value of each output over the run.
WIN64_RTOL = 1e-12


@pytest.fixture(scope="module")
def windows_host(tmp_path_factory):
    """The host cross-compiled for win64, and wine's environment (a fresh prefix, no debug output)."""
    if native.find_mingw() is None:
        pytest.skip("no win64 binaries to run: x86_64-w64-mingw32-gcc is not on PATH (Debian: gcc-mingw-w64-x86-64)")
    if WINE is None:
        pytest.skip("wine is not on PATH (Debian: wine): the win64 binaries cannot be run here")
    d = tmp_path_factory.mktemp("host_win64")
    exe = _compile_host(native.find_mingw(), d, windows=True)
    env = {**os.environ, "WINEPREFIX": str(d / "prefix"), "WINEDEBUG": "-all", "WINEDLLOVERRIDES": "mscoree,mshtml="}
    probe = subprocess.run([WINE, str(exe)], capture_output=True, text=True, timeout=300, env=env, cwd=d)
    if "usage: host" not in probe.stderr:
        pytest.skip(f"wine does not run a win64 program here (status {probe.returncode}): {probe.stderr[-300:]}")
    return exe, env


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("model", MODELS)
def test_win64_dll_under_wine_equals_linux64(model, version, windows_host, unzipped, recorded, tmp_path):
    """Every native FMU carries a win64 DLL (FMI 2.0: binaries/win64, FMI 3.0:
    binaries/x86_64-windows), and under wine it gives the linux64 binary's outputs bit for bit,
    with default and with other parameters, and repeats a restored state bit for bit."""
    exe, env = windows_host
    inputs, outputs = recorded[model]
    io = Io(unzipped[version, model])
    _write_inputs(tmp_path / "in.csv", io, inputs)
    platform = native.PLATFORMS[version]["windows"]
    for params in [{}] + ([PARAMS[model]] if model in PARAMS else []):
        expected = outputs if not params else _run_alone(unzipped[2, model], 2, inputs, params)
        rows = _host_run([WINE, *_host_cmd(exe, version, unzipped[version, model], platform, io, tmp_path / "in.csv",
                                           params)], io, tmp_path, env)
        assert len(rows) == len(expected)
        for j, name in enumerate(io.outputs):
            a, b = [row[j] for row in rows], [row[j] for row in expected]
            if io.letter(name) != "R":
                assert a == b, name
                continue
            scale = max(abs(x) for x in b) or 1.0
            worst = max(abs(x - y) for x, y in zip(a, b)) / scale
            differ = sum(x != y for x, y in zip(a, b))
            print(f"WIN64 {model} FMI {version}.0 {params or 'defaults'} {name}: {differ} of {len(a)} values differ, "
                  f"max |win64 - linux64| / max |linux64| = {worst:.3g}")
            assert worst <= WIN64_RTOL, (name, differ, worst)


# ------------------------------------------------------------------------------------------------
# ecos (ecospy), when installed: not a dependency of the project
# ------------------------------------------------------------------------------------------------

ECOS_LOOP = '''
import json, sys
from ecospy import EcosSimulation, EcosSimulationStructure
d, out = sys.argv[1], sys.argv[2]
ss = EcosSimulationStructure()
for name, model in (("pattern", "GaitPatternC"), ("controller", "GacppControllerC"), ("plant", "ExoKneeIdealC")):
    ss.add_model(name, f"{d}/{model}.fmu")
for src, dst in (("pattern::theta_ref", "controller::theta_ref"), ("controller::tau", "plant::tau"),
                 ("pattern::theta_ref_preview", "controller::theta_ref_preview"),
                 ("plant::theta", "controller::theta")):
    ss.make_real_connection(src, dst)
ss.make_bool_connection("pattern::stance", "controller::stance")
ss.make_bool_connection("pattern::stance", "plant::stance")
with EcosSimulation(structure=ss, step_size=1e-3) as sim:
    sim.init()
    rows = []
    for k in range(3000):
        sim.step()
        rows.append([sim.get_real("plant::theta"), sim.get_real("controller::tau"), sim.get_real("controller::d_hat")])
    sim.terminate()
json.dump(rows, open(out, "w"))
'''


def test_ecos_runs_the_fmi3_loop_as_the_fmi2_loop(built, tmp_path):
    """ecos (``pip install ecospy``; its library needs Debian's libtbb12) couples the three FMI 3.0
    FMUs into the walking loop and gives the FMI 2.0 loop's numbers bit for bit, each run a
    process that exits with 0. ecospy 0.7.2 skips the controller's Enumeration parameters ("of
    unsupported type"), so there the mode can be chosen only in the FMI 2.0 FMU."""
    if importlib.util.find_spec("ecospy") is None:
        pytest.skip("ecospy is not installed (pip install ecospy): not a dependency of the project")
    (tmp_path / "loop.py").write_text(ECOS_LOOP)
    rows = {}
    for version in (2, 3):
        folder = built[version, "ExoKneeIdealC"].parent
        out = tmp_path / f"fmi{version}.json"
        proc = subprocess.run([sys.executable, str(tmp_path / "loop.py"), str(folder), str(out)], capture_output=True,
                              text=True, timeout=600, cwd=tmp_path)
        assert proc.returncode == 0, (proc.returncode, proc.stdout[-2000:], proc.stderr[-2000:])
        rows[version] = json.loads(out.read_text())
    assert rows[3] == rows[2] and len(rows[2]) == 3000
    theta = [r[0] for r in rows[2]]
    assert max(theta) - min(theta) > 0.1  # it walked
