"""The master's compiled stepping loop and the shim's value mirror: both change how fast a step
is, never what it computes."""

import ctypes
import gc
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from gacpp.cosim import cloop
from gacpp.cosim.master import CoSimulation
from gacpp.fmu.builder import build_fmu
from gacpp.toolchain import find_c_compiler, fmi2_header_dir

pytestmark = [pytest.mark.integration,
              pytest.mark.skipif(find_c_compiler() is None, reason="needs a C compiler")]

HERE = Path(__file__).parent



def _roles(p):
    return {"controller": p["GacppController"], "plant": p["ExoKneePlant"], "pattern": p["GaitPattern"]}


def _run(roles, loop, monkeypatch, master="gauss-seidel", duration=1.5, parameters=None):
    monkeypatch.setenv("GACPP_MASTER_LOOP", loop)
    cs = CoSimulation(roles, parameters if parameters is not None else {"controller": {"mode": 3},
                                                                         "plant": {"scenario": 1}},
                      master=master)
    return cs.run(duration)


@pytest.mark.parametrize("master", ["gauss-seidel", "jacobi"])
def test_c_loop_equals_python_loop_bit_for_bit(project_fmus, monkeypatch, master):
    data_c, _, info_c = _run(_roles(project_fmus), "c", monkeypatch, master)
    data_py, _, info_py = _run(_roles(project_fmus), "python", monkeypatch, master)
    assert (info_c["loop"], info_py["loop"]) == ("c", "python")
    assert info_c["steps"] == info_py["steps"] == 1500 and info_c["error"] is None
    assert data_c.keys() == data_py.keys()
    for name in data_c:
        assert np.array_equal(data_c[name], data_py[name]), name
    # the run is not trivial: the knee walks and the stance flag switches
    assert np.ptp(data_c["theta"]) > 0.3 and 0 < data_c["stance"].mean() < 1


@pytest.fixture(scope="module")
def nan_plant(tmp_path_factory):
    out = tmp_path_factory.mktemp("nan_plant")
    return build_fmu(HERE / "nan_plant" / "gacpp_nan_plant.py", out, include_base=False,
                     units={"tau": "N.m", "theta": "rad", "omega": "rad/s"})


def test_failure_mid_run_stops_both_loops_at_the_same_call(project_fmus, nan_plant, monkeypatch):
    roles = {**_roles(project_fmus), "plant": nan_plant}
    params = {"controller": {"mode": 3}}
    out = {}
    for loop in ("c", "python"):
        out[loop] = _run(roles, loop, monkeypatch, duration=0.2, parameters=params)
    (dc, _, ic), (dp, _, ip) = out["c"], out["python"]
    # the plant's angle is NaN after the step ending at 0.05 s; the controller refuses it by name
    assert ic["steps"] == ip["steps"] == 50
    assert ic["error"] == ip["error"]
    assert "controller FMU" in ic["error"] and "setReal returned Error" in ic["error"] and "'theta'" in ic["error"]
    for name in dc:
        assert np.array_equal(dc[name], dp[name]), name


def test_bad_loop_choice_is_refused(monkeypatch):
    monkeypatch.setenv("GACPP_MASTER_LOOP", "fortran")
    with pytest.raises(ValueError, match="GACPP_MASTER_LOOP='fortran'"):
        cloop.loop_choice()


def test_compiled_loop_is_cached_per_source(tmp_path, monkeypatch):
    monkeypatch.setenv("GACPP_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(cloop, "_loaded", {})
    assert cloop.load() is not None
    built = sorted(p.name for p in tmp_path.iterdir())
    assert len(built) == 1 and built[0].startswith("cosim_steps-") and built[0].endswith(".so")
    inode = (tmp_path / built[0]).stat().st_ino
    monkeypatch.setattr(cloop, "_loaded", {})
    assert cloop.load() is not None
    assert sorted(p.name for p in tmp_path.iterdir()) == built  # no temporary left
    assert (tmp_path / built[0]).stat().st_ino == inode  # not compiled and replaced again


# --------------------------------------------------------------------------------------------
# the value mirror of the shim (get/set in step mode without calling Python)
# --------------------------------------------------------------------------------------------

def _slaves(cls_name):
    return [o for o in gc.get_objects() if type(o).__name__ == cls_name]


class _Fmu:
    """A raw fmpy instance of one project FMU, in step mode."""

    count = 0

    def __init__(self, path, tmp):
        _Fmu.count += 1
        self.name = f"mirror-test-{_Fmu.count}"
        self.md = read_model_description(path)
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        unzip = extract(path, unzipdir=str(tmp))
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=unzip,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=self.name)
        self.fmu.instantiate()
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def set_real(self, name, value):
        vr = (ctypes.c_uint * 1)(self.vr[name])
        return self.fmu.dll.fmi2SetReal(self.fmu.component, vr, 1, (ctypes.c_double * 1)(value))

    def get_real(self, name):
        vr = (ctypes.c_uint * 1)(self.vr[name])
        out = (ctypes.c_double * 1)()
        st = self.fmu.dll.fmi2GetReal(self.fmu.component, vr, 1, out)
        return st, out[0]


def test_mirror_is_used_and_agrees_with_the_slave(project_fmus, tmp_path):
    f = _Fmu(project_fmus["GacppController"], tmp_path)
    try:
        slave = [s for s in _slaves("GacppControllerSlave") if s.instance_name == f.name]
        assert len(slave) == 1, "the controller slave did not claim the shim's mirror"
        slave = slave[0]
        assert slave._mirror.header.active == 1  # step mode: the shim serves get/set
        assert f.set_real("theta", 0.25) == 0
        # stored by the shim: the slave takes it at its next call, not before
        assert slave.theta != 0.25 and slave._mirror.header.dirty == 1
        assert f.get_real("theta") == (0, 0.25)
        f.fmu.doStep(0.0, 1e-3)
        assert slave.theta == 0.25 and slave._mirror.header.dirty == 0
        st, tau = f.get_real("tau")
        assert st == 0 and tau == slave.tau != 0.0
        # a NaN is never stored by the shim: the slave refuses it by name with fmi2Error
        assert f.set_real("theta", float("nan")) == 3
        assert slave.fmi_mode.value == "error" and slave._mirror.header.active == 0
        # from the error state on every call reaches the slave: the safe torque, then refusals
        assert f.get_real("tau") == (0, 0.0)
        assert f.set_real("theta", 0.1) == 3
    finally:
        f.fmu.freeInstance()


def test_mirror_refuses_what_the_slave_refuses(project_fmus, tmp_path):
    f = _Fmu(project_fmus["GacppController"], tmp_path)
    try:
        assert f.set_real("tau", 1.0) == 3          # an output
        f.fmu.reset()                                 # the error state ends; a fresh instance
        f.fmu.setupExperiment(startTime=0.0)
        f.fmu.enterInitializationMode()
        f.fmu.exitInitializationMode()
        assert f.set_real("Kp", 1.0) == 3           # a fixed parameter in step mode
        f.fmu.reset()
        f.fmu.setupExperiment(startTime=0.0)
        f.fmu.enterInitializationMode()
        f.fmu.exitInitializationMode()
        assert f.set_real("theta", 0.3) == 0 and f.get_real("theta") == (0, 0.3)
        f.fmu.terminate()                             # not step mode: the slave answers again
        assert f.set_real("theta", 0.4) == 3
        assert f.get_real("theta") == (0, 0.3)
    finally:
        f.fmu.freeInstance()


def test_state_saved_after_a_mirrored_set_holds_that_input(project_fmus, tmp_path):
    f = _Fmu(project_fmus["ExoKneePlant"], tmp_path)
    try:
        assert f.set_real("tau", 7.5) == 0
        state = f.fmu.getFMUstate()   # takes the input the shim stored
        assert f.set_real("tau", -3.0) == 0
        f.fmu.doStep(0.0, 1e-3)
        f.fmu.setFMUstate(state)
        assert f.get_real("tau") == (0, 7.5)
        f.fmu.doStep(0.0, 1e-3)
        after_restore = f.get_real("theta")
        f.fmu.setFMUstate(state)
        f.fmu.doStep(0.0, 1e-3)
        assert f.get_real("theta") == after_restore
        f.fmu.freeFMUstate(state)
    finally:
        f.fmu.freeInstance()


def test_unloadable_cached_loop_falls_back_to_python(tmp_path, monkeypatch, caplog):
    # a file of the right name that is no library (e.g. a cache shared with another kind of
    # machine); never loaded in this process before, so dlopen really reads it
    monkeypatch.setenv("GACPP_CACHE_DIR", str(tmp_path))
    prefix = cloop.library_name(find_c_compiler(), fmi2_header_dir())
    (tmp_path / cloop.library_file(prefix, b"not a library")).write_bytes(b"not a library")
    monkeypatch.setattr(cloop, "_loaded", {})
    with caplog.at_level("INFO", logger="gacpp.cosim.cloop"):
        assert cloop.load() is None
    assert "Python loop" in caplog.text and "cannot load" in caplog.text
    monkeypatch.setenv("GACPP_MASTER_LOOP", "c")
    with pytest.raises(RuntimeError, match="GACPP_MASTER_LOOP=c but the C loop is unavailable: cannot load"):
        cloop.load()  # the failure remembered under "auto"
    monkeypatch.setattr(cloop, "_loaded", {})
    with pytest.raises(RuntimeError, match="GACPP_MASTER_LOOP=c but the C loop is unavailable"):
        cloop.load()


def test_unwritable_cache_uses_the_temporary_directory(tmp_path, monkeypatch):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv("GACPP_CACHE_DIR", str(blocker / "cache"))  # mkdir fails: not a directory
    monkeypatch.setenv("TMPDIR", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    monkeypatch.setattr(cloop.tempfile, "tempdir", None)  # re-read TMPDIR
    monkeypatch.setattr(cloop, "_loaded", {})
    assert cloop.load() is not None
    built = list((tmp_path / "tmp").glob("gacpp-cache-*/cosim_steps-*.so"))
    assert len(built) == 1


def test_shared_temporary_cache_must_be_private(tmp_path, monkeypatch):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv("GACPP_CACHE_DIR", str(blocker / "cache"))
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    monkeypatch.setattr(cloop.tempfile, "tempdir", None)
    shared = tmp_path / f"gacpp-cache-{os.getuid()}"
    shared.mkdir()
    shared.chmod(0o777)  # anyone could have put a library there
    monkeypatch.setattr(cloop, "_loaded", {})
    assert cloop.load() is None  # the Python loop, not a library from that directory
    assert list(shared.iterdir()) == []


def test_ctrl_c_is_raised_between_blocks_not_inside_an_fmu(project_fmus, monkeypatch):
    if signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        pytest.skip("SIGINT has a handler other than Python's default here")
    monkeypatch.setenv("GACPP_MASTER_LOOP", "c")
    cs = CoSimulation(_roles(project_fmus), {"controller": {"mode": 3}, "plant": {"scenario": 1}})
    timer = threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGINT))
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            cs.run(600.0)  # far longer than the timer
    finally:
        timer.cancel()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    # no FMU saw the interrupt (pythonfmu would have made it fmi2Fatal): the same FMUs run on
    _, _, info = cs.run(0.2)
    assert info["error"] is None and info["steps"] == 200


def test_cli_ctrl_c_exits_130(project_fmus, tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "gacpp.cli", "simulate", "--duration", "900", "--no-plot",
                             "--build-dir", str(project_fmus["dir"]), "--out", str(tmp_path / "out")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(6.0)  # the command starts in about 2 s; the loop of 900 s then takes about 30 s
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, (out, err)
    assert "interrupted" in err and "Fatal" not in err + out


def test_a_library_planted_in_the_cache_is_never_loaded(tmp_path, monkeypatch):
    """A shared cache (XDG_CACHE_HOME writable by others) is not used; in a private one a file
    whose content does not match the hash in its name, or that another user owns, is not loaded."""
    prefix = cloop.library_name(find_c_compiler(), fmi2_header_dir())
    evil = b"\x7fELF planted"
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o777)
    (shared / cloop.library_file(prefix, evil)).write_bytes(evil)
    monkeypatch.setenv("GACPP_CACHE_DIR", str(shared))
    monkeypatch.setenv("TMPDIR", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    monkeypatch.setattr(cloop.tempfile, "tempdir", None)
    monkeypatch.setattr(cloop, "_loaded", {})
    lib = cloop.load()
    assert lib is not None and Path(lib._name).parent.name.startswith("gacpp-cache-")  # the private one
    private = tmp_path / "cache"
    private.mkdir(mode=0o700)
    wrong = private / f"{prefix}-0000000000000000.so"  # a name whose hash its content does not have
    wrong.write_bytes(Path(lib._name).read_bytes())
    monkeypatch.setenv("GACPP_CACHE_DIR", str(private))
    monkeypatch.setattr(cloop, "_loaded", {})
    lib2 = cloop.load()
    assert lib2 is not None and Path(lib2._name) != wrong and not wrong.exists()  # removed and rebuilt
    if os.getuid() == 0:  # root can give a file to another user: it is left alone and not loaded
        other = private / Path(lib2._name).name
        os.chown(other, 12345, 12345)
        monkeypatch.setattr(cloop, "_loaded", {})
        assert cloop._cached(private, prefix) is None and other.exists()
