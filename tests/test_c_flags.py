"""The C the project compiles at build and run time (the FMI shim, the master's C loop) is C99 and
compiled with ``-Wall -Wextra -Werror``: a warning is a failed compile, never a logged message.
The C FMUs' flags are tested beside them (gacpp/fmu/native.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from gacpp.cosim import cloop
from gacpp.errors import FmuBuildError
from gacpp.fmu import shim as fmushim
from gacpp.toolchain import find_c_compiler, fmi2_header_dir

pytestmark = pytest.mark.skipif(find_c_compiler() is None or fmi2_header_dir() is None,
                                reason="needs a C compiler and fmpy's FMI headers")

WARNS = "static int unused_by_anyone(void) { int x; return x; }\n"  # -Wunused-function, -Wuninitialized


@pytest.mark.parametrize("flags", [fmushim._SHIM_CFLAGS, cloop._CFLAGS], ids=["shim", "cloop"])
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
