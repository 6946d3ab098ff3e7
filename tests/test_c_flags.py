"""The C the project compiles at build and run time (the FMI shim, the master's C loop, the C FMUs
of gacpp/fmu/native.py for linux64 and win64) is C99 and compiled with ``-Wall -Wextra -Werror``:
a warning is a failed compile, never a logged message."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from gacpp.cosim import cloop
from gacpp.errors import FmuBuildError
from gacpp.fmu import native
from gacpp.fmu import shim as fmushim
from gacpp.toolchain import compile_shared_library, find_c_compiler, find_mingw, fmi2_header_dir

pytestmark = pytest.mark.skipif(find_c_compiler() is None or fmi2_header_dir() is None,
                                reason="needs a C compiler and fmpy's FMI headers")

WARNS = "static int unused_by_anyone(void) { int x; return x; }\n"  # -Wunused-function, -Wuninitialized


@pytest.mark.parametrize("flags", [fmushim._SHIM_CFLAGS, cloop._CFLAGS, native.compile_flags(),
                                   native.windows_compile_flags()], ids=["shim", "cloop", "native", "native-win64"])
def test_the_flags_are_c99_and_strict(flags):
    assert "-std=c99" in flags and {"-Wall", "-Wextra", "-Werror"} <= set(flags)


def test_a_warning_in_the_shim_fails_its_build(tmp_path):
    source = tmp_path / "gacpp_fmi2_shim.c"
    source.write_text(fmushim._locate_shim_source().read_text() + WARNS)
    with pytest.raises(FmuBuildError, match=r"the FMI shim could not be compiled.*-Werror"):
        fmushim.compile_shim(find_c_compiler(), fmi2_header_dir(), source)


def test_a_warning_in_the_c_loop_fails_its_compile(tmp_path, monkeypatch):
    source = tmp_path / "cosim_steps.c"
    source.write_text(Path(cloop._SOURCE).read_text() + WARNS)
    monkeypatch.setattr(cloop, "_SOURCE", source)
    with pytest.raises(cloop._Unavailable, match="the master's C loop could not be compiled"):
        cloop._compile(find_c_compiler(), fmi2_header_dir())
    monkeypatch.undo()
    assert cloop._compile(find_c_compiler(), fmi2_header_dir())[:4] == b"\x7fELF"  # the real one compiles


def _ideal_plant_with_a_warning(tmp_path: Path) -> Path:
    """A copy of fmu_src/native/ExoKneeIdealC/ whose model file also has code that warns."""
    folder = tmp_path / "ExoKneeIdealC"
    shutil.copytree(native.model_dir(native.native_spec("ExoKneeIdealC")), folder)
    model = folder / "exoknee_ideal.c"
    model.write_text(model.read_text() + WARNS)
    return folder


def test_a_warning_in_a_c_fmu_fails_its_build(tmp_path):
    spec = native.native_spec("ExoKneeIdealC")
    with pytest.raises(FmuBuildError, match=r"ExoKneeIdealC .* could not be compiled.*-Werror"):
        native.build_native(spec, tmp_path / "out", source_dir=_ideal_plant_with_a_warning(tmp_path))
    assert not (tmp_path / "out" / "ExoKneeIdealC.fmu").exists()
    assert native.build_native(spec, tmp_path / "out") is not None  # the real one builds


@pytest.mark.skipif(find_mingw() is None, reason="needs x86_64-w64-mingw32-gcc")
def test_a_warning_in_a_c_fmu_fails_its_win64_compile(tmp_path):
    """The win64 compile of the same translation unit with the build's MinGW flags."""
    spec = native.native_spec("ExoKneeIdealC")
    model = native._model(spec, None, _ideal_plant_with_a_warning(tmp_path))
    _, unit = native._sources(model, 2)
    with pytest.raises(FmuBuildError, match=r"could not be compiled.*-Werror"):
        compile_shared_library(find_mingw(), fmi2_header_dir(), spec.source, unit.encode(),
                               native.windows_compile_flags(), ("-lm",), what="ExoKneeIdealC for win64")
    clean = native._sources(native._model(spec, None, native.model_dir(spec)), 2)[1]
    assert compile_shared_library(find_mingw(), fmi2_header_dir(), spec.source, clean.encode(),
                                  native.windows_compile_flags(), ("-lm",), what="ExoKneeIdealC")[:2] == b"MZ"
