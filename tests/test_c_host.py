"""A C host over the project's FMUs (and the C plant): the FMI C API, no Python importer.

The host below is compiled with the machine's C compiler in a temporary folder. It dlopens an
FMU's binary, instantiates it with a file:// resource URI, runs setupExperiment, sets parameters,
enters and exits initialisation, then makes N doSteps with inputs read from a CSV file the test
writes, reads the outputs after every step, terminates and frees the instance and returns from
main normally (so exit() runs every library destructor, as in a real host). It prints
every value with %.17g, so the text reads back as the same double. The test runs the same calling
sequence through fmpy's FMU2Slave in this process and requires the same numbers, bit for bit.

The project FMUs are pythonfmu FMUs behind the gacpp shim, which loads libpython itself, so no
LD_PRELOAD is used (it is removed from the environment). The embedded interpreter finds the
venv's packages through the venv's ``python3`` put first on PATH (fmu_src/README.md).
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import fmpy
import pytest
import pythonfmu
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave

from gacpp.fmu import native as cplant

pytestmark = [pytest.mark.integration,
              pytest.mark.skipif(cplant.find_c_compiler() is None, reason="no C compiler (cc/gcc) on PATH")]

H = 1e-3
N = 1200  # the pattern switches to swing at 1 s; the inputs below switch the phase every 0.4 s

HOST = Path(__file__).with_name("fmi2_host.c")  # the host's C source


@pytest.fixture(scope="module")
def host(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("chost")
    shutil.copy(HOST, d / "host.c")
    cc = cplant.find_c_compiler()
    proc = subprocess.run([cc, "-std=c99", "-D_DEFAULT_SOURCE", "-O1", "-Wall", "-Wextra", "-Werror",
                           "-I", str(Path(fmpy.__file__).parent / "c-code"),
                           "host.c", "-o", "host", "-ldl"], cwd=d, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return d / "host"


@pytest.fixture(scope="module")
def fmus(project_fmus, tmp_path_factory) -> dict[str, Path]:
    c_fmu = cplant.build_native(cplant.native_spec("ExoKneeIdealC"), tmp_path_factory.mktemp("cplant_for_host"))
    assert c_fmu is not None
    return {"GacppController": project_fmus["GacppController"], "ExoKneePlant": project_fmus["ExoKneePlant"],
            "GaitPattern": project_fmus["GaitPattern"], "ExoKneeIdealC": c_fmu}


def _inputs(model: str, k: int) -> dict:
    """Deterministic input rows (exact floats: written with repr, read back by strtod)."""
    stance = (k // 400) % 2 == 0
    if model == "GacppController":
        def ref(j):
            return math.radians(5.0) + 0.15 * math.sin(math.pi * j / 1000.0) ** 2
        return {"theta_ref": ref(k), "theta_ref_preview": ref(k + 2), "theta": ref(k) - 0.002 * math.sin(0.03 * k),
                "stance": stance}
    if model in ("ExoKneePlant", "ExoKneeIdealC"):
        return {"tau": -25.0 + 20.0 * math.sin(0.004 * k) + 3.0 * math.cos(0.05 * k), "stance": stance}
    return {}


# extra parameters set before initialisation (exercise the Integer and Real setters)
PARAMS = {"ExoKneePlant": {"seed": 3}, "ExoKneeIdealC": {"theta0": 0.1}, "GacppController": {}, "GaitPattern": {}}


def _fmpy_run(unzip: Path, md, inputs, outputs, params):
    vr = {v.name: v.valueReference for v in md.modelVariables}
    typ = {v.name: v.type for v in md.modelVariables}
    f = FMU2Slave(guid=md.guid, unzipDirectory=str(unzip), modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName="fmpy")
    f.instantiate(loggingOn=True)
    f.setupExperiment(startTime=0.0)
    for name, value in params.items():
        {"Real": f.setReal, "Integer": f.setInteger, "Boolean": f.setBoolean}[typ[name]]([vr[name]], [value])
    f.enterInitializationMode()
    f.exitInitializationMode()
    real_in = [n for n in inputs if typ[n] == "Real"]
    bool_in = [n for n in inputs if typ[n] == "Boolean"]
    real_out = [n for n in outputs if typ[n] == "Real"]
    bool_out = [n for n in outputs if typ[n] == "Boolean"]
    rows = []
    for k in range(N):
        row = _inputs(md.modelName, k)
        if real_in:
            f.setReal([vr[n] for n in real_in], [row[n] for n in real_in])
        if bool_in:
            f.setBoolean([vr[n] for n in bool_in], [row[n] for n in bool_in])
        f.doStep(k * H, H)
        values = list(f.getReal([vr[n] for n in real_out])) if real_out else []
        values += [int(bool(b)) for b in f.getBoolean([vr[n] for n in bool_out])] if bool_out else []
        rows.append(values)
    f.terminate()
    f.freeInstance()
    return rows


class HostRun:
    """One FMU extracted into ``tmp``, its inputs written to a CSV file, the C host run over it."""

    def __init__(self, fmu: Path, tmp: Path):
        self.unzip = tmp / "fmu"
        with zipfile.ZipFile(fmu) as zf:
            zf.extractall(self.unzip)
        self.md = md = read_model_description(str(self.unzip))
        self.model = md.modelName
        self.variables = {v.name: v for v in md.modelVariables}
        self.inputs = [v.name for v in md.modelVariables if v.causality == "input"]
        # outputs in the host's order: the Reals, then the Booleans
        self.outputs = [v.name for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
        self.outputs += [v.name for v in md.modelVariables if v.causality == "output" and v.type == "Boolean"]
        self.n_real = sum(self.variables[n].type == "Real" for n in self.outputs)
        self.params = PARAMS[self.model]
        self.csv = tmp / "inputs.csv"
        with self.csv.open("w") as fh:
            fh.write(self.spec(self.inputs) + "\n")
            for k in range(N):
                row = _inputs(self.model, k)
                fh.write(",".join(repr(row[n]) if isinstance(row[n], float) else str(int(row[n]))
                                  for n in self.inputs) + "\n")
        self.tmp = tmp

    def spec(self, names) -> str:
        return ",".join(f"{self.variables[n].type[0]}{self.variables[n].valueReference}" for n in names)

    def run(self, host: Path, n: int = N, python_bin: Path | None = None) -> subprocess.CompletedProcess:
        """The host over this FMU; the embedded interpreter finds its packages through the
        ``python3`` in ``python_bin`` (default: this test's venv), put first on PATH."""
        pspec = ",".join(f"{self.variables[k].type[0]}{self.variables[k].valueReference}={v!r}"
                         for k, v in self.params.items()) or "-"
        env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "PYTHONHOME", "PYTHONPATH")}
        env["PATH"] = str(python_bin or Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
        binary = self.unzip / "binaries" / "linux64" / f"{self.md.coSimulation.modelIdentifier}.so"
        return subprocess.run([str(host), str(binary), (self.unzip / "resources").as_uri(), self.md.guid, repr(H),
                               str(n), str(self.csv), self.spec(self.outputs), pspec],
                              capture_output=True, text=True, timeout=120, env=env, cwd=self.tmp)


@pytest.mark.parametrize("model", ["GacppController", "ExoKneePlant", "GaitPattern", "ExoKneeIdealC"])
def test_c_host_equals_fmpy_bit_for_bit(model, host, fmus, tmp_path):
    r = HostRun(fmus[model], tmp_path)
    assert r.model == model and set(r.inputs) == set(_inputs(model, 0)) and r.outputs
    proc = r.run(host)
    assert proc.returncode == 0, proc.stderr[-3000:] + proc.stdout[-3000:]
    lines = proc.stdout.splitlines()
    assert lines[-1] == "DONE"
    assert [ln for ln in lines if ln.startswith("LOG ") and int(ln.split()[1]) >= 1] == []  # no warning, no error
    init = next(ln for ln in lines if ln.startswith("INIT "))
    assert init.split()[1:] == ["0"] * (3 + len(r.params))
    assert next(ln for ln in lines if ln.startswith("END ")) == "END 0"
    steps = [ln.split()[1:] for ln in lines if ln.startswith("STEP ")]
    assert len(steps) == N and all(s[1:4] == ["0", "0", "0"] for s in steps)
    n_real = r.n_real
    c_rows = [[float(x) for x in s[4:4 + n_real]] + [int(x) for x in s[4 + n_real:]] for s in steps]

    ref = _fmpy_run(r.unzip, r.md, r.inputs, r.outputs, r.params)
    assert c_rows == ref  # bit for bit
    # the run did something: an output moves at (nearly) every step; the phase switches where it should
    assert max(len({row[j] for row in c_rows}) for j in range(n_real)) > N // 2
    if model == "GaitPattern":
        stance = [row[r.outputs.index("stance")] for row in c_rows]
        assert stance[998] == 1 and stance[1000] == 0


@pytest.mark.parametrize("model", ["GacppController", "ExoKneePlant", "GaitPattern", "ExoKneeIdealC"])
def test_normal_exit_of_the_host(model, host, fmus, tmp_path):
    """The host returns from main() after fmi2FreeInstance and keeps the library loaded: exit()
    runs the C++ exit handlers and then the ELF destructors of every library. Before the shim's
    exit handler (fmu_src/README.md, "Exit"), pythonfmu's destructor released its interpreter
    state a second time there, and the process aborted after its work was done ("free():
    corrupted unsorted chunks", status 134) in most runs. Five runs per FMU, each must end with 0."""
    r = HostRun(fmus[model], tmp_path)
    for _ in range(5):
        proc = r.run(host, n=10)
        assert proc.stdout.splitlines()[-1] == "DONE" and "END 0" in proc.stdout, proc.stderr[-2000:]
        assert proc.returncode == 0, (proc.returncode, proc.stderr[-2000:])


def test_host_environment_has_no_preload(fmus):
    """The project FMUs' shim needs no LD_PRELOAD: its libpython list is in the FMU."""
    for model in ("GacppController", "ExoKneePlant", "GaitPattern"):
        names = zipfile.ZipFile(fmus[model]).namelist()
        assert "resources/gacpp_libpython.txt" in names, model
    names = zipfile.ZipFile(fmus["ExoKneeIdealC"]).namelist()
    assert not any(n.startswith("resources/") for n in names)  # no Python inside at all
    assert shutil.which("cc") or shutil.which("gcc")


@pytest.mark.slow
def test_deployed_without_this_repository(host, fmus, tmp_path):
    """README's recipe for a machine where this repository was never installed: a fresh venv of
    the base interpreter with nothing but pythonfmu, `pythonfmu deploy -f FMU` (pip installs the
    FMU's resources/requirements.txt), and a C host whose embedded interpreter uses that venv.
    The results equal those of fmpy in the project's environment, bit for bit."""
    env_dir = tmp_path / "fresh"
    venv.EnvBuilder(with_pip=True).create(env_dir)
    py = env_dir / "bin" / "python"

    clean = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    pip = subprocess.run([str(py), "-m", "pip", "install", "-q", f"pythonfmu=={pythonfmu.__version__}"],
                         capture_output=True, text=True, timeout=600, env=clean)
    assert pip.returncode == 0, pip.stderr[-2000:]
    for model in ("GacppController", "ExoKneePlant", "GaitPattern"):
        deploy = subprocess.run([str(env_dir / "bin" / "pythonfmu"), "deploy", "-f", str(fmus[model])],
                                capture_output=True, text=True, timeout=900, env=clean)
        assert deploy.returncode == 0, deploy.stdout[-2000:] + deploy.stderr[-2000:]
    probe = subprocess.run([str(py), "-c", "import gacpp"], capture_output=True, text=True, env=clean, cwd=tmp_path)
    assert probe.returncode != 0  # nothing of this project in the fresh venv
    for model in ("GacppController", "ExoKneePlant", "GaitPattern"):
        (tmp_path / model).mkdir()
        r = HostRun(fmus[model], tmp_path / model)
        proc = r.run(host, n=300, python_bin=env_dir / "bin")
        assert proc.returncode == 0, proc.stderr[-2000:] + proc.stdout[-2000:]
        steps = [ln.split()[1:] for ln in proc.stdout.splitlines() if ln.startswith("STEP ")]
        assert len(steps) == 300 and all(st[1:4] == ["0", "0", "0"] for st in steps)
        rows = [[float(x) for x in st[4:4 + r.n_real]] + [int(x) for x in st[4 + r.n_real:]] for st in steps]
        ref = _fmpy_run(r.unzip, r.md, r.inputs, r.outputs, r.params)[:300]
        assert rows == ref, model
