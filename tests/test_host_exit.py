"""Processes that load the project's FMUs and exit normally end with status 0.

A user's host does not end with ``os._exit``: it returns from main, and exit() runs the C++
exit handlers and the destructors of every loaded library. pythonfmu 0.7.0 corrupted the heap
there (fmu_src/README.md, "Exit"), so these hosts aborted after their work was done. Each test
runs a real host in a child process, several times, and requires exit status 0. The C host with
a plain return from main is in tests/test_c_host.py.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

BIN = Path(sys.executable).parent


def test_fmpy_simulate_of_the_container_exits_0(project_fmus, tmp_path):
    """`fmpy simulate build/GacppWalkOn.fmu` (the container keeps the three FMUs' libraries loaded
    until exit), eight runs, two at a time."""
    container = project_fmus["GacppWalkOn.fmu"]
    for pair in range(4):
        procs = []
        for j in range(2):
            out = tmp_path / f"r{pair}{j}.csv"
            cmd = [str(BIN / "fmpy"), "simulate", str(container), "--output-file", str(out)]
            procs.append((out, subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)))
        for out, p in procs:
            stdout, stderr = p.communicate(timeout=300)
            assert p.returncode == 0, (p.returncode, stderr[-2000:])
            assert len(out.read_text().splitlines()) == 1002  # header + 1001 rows: the whole 4 s


SCRIPT = r"""
import sys
from fmpy import read_model_description, simulate_fmu

for path in sys.argv[1:]:
    md = read_model_description(path)
    h = float(md.defaultExperiment.stepSize)
    result = simulate_fmu(path, stop_time=200 * h, step_size=h, output_interval=h)
    assert len(result) == 201, (path, len(result))
print("SIMULATED", len(sys.argv) - 1)
"""


def test_python_script_loading_every_fmu_exits_0(project_fmus, tmp_path):
    """A script that runs every project FMU with fmpy.simulate_fmu, one after the other, and
    returns normally: three runs."""
    names = ("GacppController", "ExoKneePlant", "GaitPattern", "CanopenDrive", "ExoKneeIdealC")
    fmus = [str(project_fmus[n]) for n in names if n in project_fmus]
    script = tmp_path / "load_all.py"
    script.write_text(SCRIPT)
    for _ in range(3):
        proc = subprocess.run([sys.executable, str(script), *fmus], capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, (proc.returncode, proc.stderr[-2000:])
        assert proc.stdout.strip().endswith(f"SIMULATED {len(fmus)}")


LIBCOSIM = r"""
import sys
from gacpp.cosim.ssp import run_ssp_libcosim

data = run_ssp_libcosim(sys.argv[1], stop_time=0.5)
assert len(data["time"]) == 500
print("LIBCOSIM OK")
"""


def test_libcosim_host_exits_0(project_fmus, tmp_path):
    pytest.importorskip("libcosimpy")
    script = tmp_path / "libcosim_run.py"
    script.write_text(LIBCOSIM)
    for _ in range(2):
        proc = subprocess.run([sys.executable, str(script), str(project_fmus["GacppWalkOn.ssp"])],
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, (proc.returncode, proc.stderr[-2000:])
        assert "LIBCOSIM OK" in proc.stdout


def test_console_script_exits_0(project_fmus, tmp_path):
    """`gacpp simulate` loads the three FMUs and returns from main (no os._exit any more)."""
    proc = subprocess.run([str(BIN / "gacpp"), "simulate", "--duration", "0.5", "--no-plot", "--build-dir",
                           str(project_fmus["dir"]), "--out", str(tmp_path / "out")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, (proc.returncode, proc.stderr[-2000:])
    assert (tmp_path / "out" / "summary.json").is_file()
