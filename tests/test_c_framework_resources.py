"""Where the C FMU framework (fmu_src/native/cs_core.c) looks for the baked start values,
resources/gacpp_start_values.txt: FMI 2.0 gives a URI (a file URI is percent-decoded), FMI 3.0 a
native path (taken as it is, '%' included). A location too long for a path, or a start-values
file that is there but cannot be read, refuses the instantiation with the reason: the baked
values are never skipped silently. Driven through ctypes on GacppControllerC's two builds."""

from __future__ import annotations

import ctypes
import shutil
import zipfile
from pathlib import Path

import pytest
from fmpy import calloc, free, read_model_description
from fmpy.fmi2 import (
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)
from fmpy.fmi3 import fmi3LogMessageCallback

from gacpp.fmu import native

pytestmark = [pytest.mark.integration,
              pytest.mark.skipif(native.find_c_compiler() is None, reason="no C compiler (cc/gcc) on PATH")]

MODEL = "GacppControllerC"
BAKED = 123.5  # Kp in the start-values file (its start value is another)
PLATFORM = {2: "linux64", 3: "x86_64-linux"}


class _Lib:
    """One build of the model, unzipped into ``folder``, its instantiate and get through ctypes."""

    def __init__(self, fmu: Path, folder: Path, version: int):
        folder.mkdir(parents=True)
        with zipfile.ZipFile(fmu) as zf:
            zf.extractall(folder)
        self.folder, self.version = folder, version
        md = read_model_description(str(folder))
        self.guid = md.guid.encode()
        self.kp = {v.name: v for v in md.modelVariables}["Kp"]
        self.lib = ctypes.CDLL(str(folder / "binaries" / PLATFORM[version] / f"{MODEL}.so"))
        self.logs: list[str] = []
        if version == 2:
            self._logger = fmi2CallbackLoggerTYPE(lambda env, name, st, cat, msg: self.logs.append(msg.decode()))
            self._cb = fmi2CallbackFunctions(logger=self._logger,
                                             allocateMemory=fmi2CallbackAllocateMemoryTYPE(calloc),
                                             freeMemory=fmi2CallbackFreeMemoryTYPE(free))
            f = self.lib.fmi2Instantiate
            f.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p,
                          ctypes.POINTER(fmi2CallbackFunctions), ctypes.c_int, ctypes.c_int]
            self.lib.fmi2GetReal.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p]
            self.lib.fmi2FreeInstance.argtypes = [ctypes.c_void_p]
        else:
            self._logger = fmi3LogMessageCallback(lambda env, st, cat, msg: self.logs.append(msg.decode()))
            f = self.lib.fmi3InstantiateCoSimulation
            f.argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_char_p, ctypes.c_bool, ctypes.c_bool,
                          ctypes.c_bool, ctypes.c_bool, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p,
                          fmi3LogMessageCallback, ctypes.c_void_p]
            self.lib.fmi3GetFloat64.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p,
                                                ctypes.c_size_t]
            self.lib.fmi3FreeInstance.argtypes = [ctypes.c_void_p]
        f.restype = ctypes.c_void_p

    @property
    def resources(self) -> Path:
        return self.folder / "resources"

    def kp_at(self, location: str | bytes):
        """Kp of an instance made with this resource location, or None when it is refused."""
        where = location if isinstance(location, bytes) else location.encode()
        if self.version == 2:
            c = self.lib.fmi2Instantiate(b"x", 1, self.guid, where, ctypes.byref(self._cb), 0, 1)
        else:
            c = self.lib.fmi3InstantiateCoSimulation(b"x", self.guid, where, False, True, False, False, None, 0,
                                                     None, self._logger, None)
        if not c:
            return None
        vr, value = (ctypes.c_uint32 * 1)(self.kp.valueReference), (ctypes.c_double * 1)()
        try:
            if self.version == 2:
                assert self.lib.fmi2GetReal(c, vr, 1, value) == 0
            else:
                assert self.lib.fmi3GetFloat64(c, vr, 1, value, 1) == 0
        finally:
            (self.lib.fmi2FreeInstance if self.version == 2 else self.lib.fmi3FreeInstance)(c)
        return value[0]


@pytest.fixture(params=[2, 3], ids=["fmi2", "fmi3"])
def build(request, project_fmus, tmp_path):
    """The model's FMI 2.0 or 3.0 build, unzipped into a folder named ``res%41dir`` (no
    percent-escape: 'A' is not meant)."""
    fmu = project_fmus[MODEL if request.param == 2 else f"fmi3/{MODEL}"]
    lib = _Lib(fmu, tmp_path / "res%41dir", request.param)
    assert float(lib.kp.start) != BAKED
    lib.resources.mkdir(exist_ok=True)
    (lib.resources / "gacpp_start_values.txt").write_text(f"Kp = {BAKED!r}\n")
    return lib


def test_the_folder_with_a_percent_sign_is_found(build):
    """FMI 3.0: the native path with '%41' as it is; FMI 2.0: the file URI fmpy gives (Path.as_uri,
    '%' escaped as %25) decoded, and a plain path (not a URI) taken as it is."""
    if build.version == 3:
        assert build.kp_at(str(build.resources) + "/") == BAKED, build.logs
        assert build.kp_at(str(build.resources)) == BAKED, build.logs
    else:
        assert "%2541dir" in build.resources.as_uri()
        assert build.kp_at(build.resources.as_uri()) == BAKED, build.logs
        assert build.kp_at(str(build.resources)) == BAKED, build.logs
    assert build.logs == []


def test_a_folder_that_is_not_there_bakes_nothing(build, tmp_path):
    """No start-values file at the location: the model's own start values, no message."""
    elsewhere = tmp_path / "nothing_here"
    location = elsewhere.as_uri() if build.version == 2 else str(elsewhere)
    assert build.kp_at(location) == float(build.kp.start) and build.logs == []


def test_a_location_longer_than_a_path_is_refused(build):
    location = "/" + "a" * 5000
    if build.version == 2:
        location = "file://" + location
    assert build.kp_at(location) is None
    assert "longer than" in build.logs[-1] and "gacpp_start_values.txt" in build.logs[-1], build.logs


def test_a_start_values_file_that_cannot_be_read_is_refused(build):
    """The start-values 'file' is a folder: there, but not readable as a file."""
    values = build.resources / "gacpp_start_values.txt"
    values.unlink()
    values.mkdir()
    location = build.resources.as_uri() if build.version == 2 else str(build.resources)
    assert build.kp_at(location) is None
    assert "cannot be read" in build.logs[-1], build.logs
    shutil.rmtree(values)
    assert build.kp_at(location) == float(build.kp.start)
