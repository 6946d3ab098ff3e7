"""Tests of the FMI shim's build (gacpp.fmu.shim): the FMU it makes, the value mirror's layout
generated from one table for both sides, the build options, and a C host that loads the shim
without LD_PRELOAD. What an importer sees through fmpy: tests/test_shim.py.
"""

from __future__ import annotations

import ctypes
import inspect
import logging
import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import fmpy
import pytest
from fmpy import extract
from fmpy.fmi2 import FMU2Model, FMU2Slave
from fmpy.validation import validate_fmu
from support import FmuHost, fmi_status

from gacpp.errors import FmuBuildError
from gacpp.fmu import shim as fmushim
from gacpp.fmu.builder import build_fmu
from gacpp.fmu_src.base import mirror
from gacpp.toolchain import find_c_compiler

ROOT = Path(__file__).resolve().parents[1]
TOY_DIR = Path(__file__).resolve().parent / "toy_slave"
TOY_SCRIPT = TOY_DIR / "gacpp_toy_slave.py"
PROJECT = ("core", "plants")  # the gacpp subpackages the toy FMUs carry
H = 0.01
#: how the tests compile C: the project's C is C99 and free of warnings
CFLAGS = ("-std=c99", "-D_DEFAULT_SOURCE", "-O1", "-Wall", "-Wextra", "-Werror")

needs_cc = pytest.mark.skipif(find_c_compiler() is None, reason="no C compiler (cc/gcc) on PATH")
pytestmark = [pytest.mark.integration, needs_cc]


@pytest.fixture(scope="module")
def shim_fmu(tmp_path_factory) -> Path:
    return build_fmu(TOY_SCRIPT, tmp_path_factory.mktemp("shim"), packages=PROJECT, shim=True)


@pytest.fixture(scope="module")
def unzipped(shim_fmu, tmp_path_factory) -> Path:
    return Path(extract(str(shim_fmu), str(tmp_path_factory.mktemp("unzipped"))))


# --------------------------------------------------------------------------------------------
# the built FMU
# --------------------------------------------------------------------------------------------

def test_fmu_layout_and_validation(shim_fmu, unzipped):
    assert validate_fmu(str(shim_fmu)) == []
    binaries = unzipped / "binaries" / "linux64"
    assert {p.name for p in binaries.iterdir()} == {"GacppToy.so", fmushim.SHIM_INNER_BINARY}
    shim = (binaries / "GacppToy.so").read_bytes()
    inner = (binaries / fmushim.SHIM_INNER_BINARY).read_bytes()
    pythonfmu_binary = next((Path(__import__("pythonfmu").__file__).parent / "resources" / "binaries" /
                             "linux64").glob("*.so")).read_bytes()
    assert inner == pythonfmu_binary and shim != inner
    assert b"_Py_NoneStruct" not in shim  # the shim itself needs no Python symbols
    lines = (unzipped / "resources" / fmushim.SHIM_LIBPYTHON_RESOURCE).read_text().splitlines()
    candidates = [x for x in lines if x and not x.startswith("#")]
    assert candidates and any(Path(c).is_absolute() for c in candidates)
    assert any("libpython3" in c for c in candidates)
    lib = ctypes.CDLL(str(binaries / "GacppToy.so"))

    wanted = {n for cls in (FMU2Slave, FMU2Model) for n, _ in inspect.getmembers(cls) if n.startswith("fmi2")}
    assert len(wanted) >= 44
    for name in wanted:  # every co-simulation and model-exchange function fmpy looks up
        assert hasattr(lib, name), name


def test_shim_compiles_deterministically():
    toolchain = fmushim.shim_toolchain(True, TOY_SCRIPT)
    saved = dict(fmushim._SHIM_CACHE)
    try:
        fmushim._SHIM_CACHE.clear()
        one = fmushim.compile_shim(*toolchain)
        fmushim._SHIM_CACHE.clear()
        two = fmushim.compile_shim(*toolchain)
    finally:
        fmushim._SHIM_CACHE.clear()
        fmushim._SHIM_CACHE.update(saved)
    assert one == two and one[:4] == b"\x7fELF"


# --------------------------------------------------------------------------------------------
# the value mirror's layout: one table, both sides
# --------------------------------------------------------------------------------------------

LAYOUT_PROGRAM = """
#include <stddef.h>
#include <stdio.h>
#include "gacpp_shim_mirror.h"

#define FIELD(name) printf("field %s %zu %zu\\n", #name, offsetof(ShimMirror, name), sizeof(((ShimMirror *)0)->name));
#define CONSTANT(name) printf("constant %s %d\\n", #name, (int)(name));

int main(void)
{
    printf("size %zu\\n", sizeof(ShimMirror));
@LINES@
    return 0;
}
"""


def test_the_c_struct_and_the_ctypes_structure_have_one_layout(tmp_path):
    """The header the shim build writes, compiled: every field at the offset and of the size that
    the slave base's ctypes structure gives it, every constant with the value the base uses."""
    fields, constants = fmushim.mirror_tables()
    assert (fields, constants) == (mirror.MIRROR_FIELDS, mirror.MIRROR_CONSTANTS)  # read as a file = imported
    (tmp_path / fmushim.SHIM_MIRROR_HEADER).write_text(fmushim.mirror_header(fields, constants))
    lines = [f"    FIELD({name})" for name, _c, _w in fields] + [f"    CONSTANT({name})" for name, _v, _m in constants]
    (tmp_path / "layout.c").write_text(LAYOUT_PROGRAM.replace("@LINES@", "\n".join(lines)))
    subprocess.run([find_c_compiler(), *CFLAGS, "layout.c", "-o", "layout"], cwd=tmp_path, check=True,
                   capture_output=True, text=True, timeout=60)
    out = subprocess.run([str(tmp_path / "layout")], capture_output=True, text=True, check=True).stdout.split("\n")
    c_fields = {w[1]: (int(w[2]), int(w[3])) for w in (ln.split() for ln in out) if w and w[0] == "field"}
    c_constants = {w[1]: int(w[2]) for w in (ln.split() for ln in out) if w and w[0] == "constant"}
    header = mirror._MirrorHeader
    assert len(fields) == 28 and list(c_fields) == [name for name, _c, _w in fields]
    assert c_fields == {name: (getattr(header, name).offset, getattr(header, name).size) for name, _c, _w in fields}
    assert out[0] == f"size {ctypes.sizeof(header)}"
    assert c_constants == {name: value for name, value, _m in constants}
    assert (mirror._MIRROR_GET, mirror._MIRROR_SET, mirror._DIRTY_INPUTS, mirror._DIRTY_REFUSED) == (
        {"Real": 1, "Integer": 4, "Boolean": 16}, {"Real": 2, "Integer": 8, "Boolean": 32}, 1, 2)


def test_the_shim_source_has_no_layout_of_its_own():
    """The struct and the constants come from the generated header only."""
    source = (ROOT / "fmu_src" / "shim" / "gacpp_fmi2_shim.c").read_text()
    assert f'#include "{fmushim.SHIM_MIRROR_HEADER}"' in source
    assert "} ShimMirror;" not in source
    for name, _value, _meaning in mirror.MIRROR_CONSTANTS:
        assert f"#define {name} " not in source and f"{name} =" not in source, name


def test_a_layout_change_reaches_the_compiled_shim(monkeypatch):
    toolchain = fmushim.shim_toolchain(True, TOY_SCRIPT)
    plain = fmushim.compile_shim(*toolchain)
    fields, constants = fmushim.mirror_tables()
    smaller = tuple((n, 256 if n == "MIRROR_REASON_SIZE" else v, m) for n, v, m in constants)
    monkeypatch.setattr(fmushim, "mirror_tables", lambda: (fields, smaller))
    assert "#define MIRROR_REASON_SIZE 256 " in fmushim.mirror_header(fields, smaller)
    assert fmushim.compile_shim(*toolchain) != plain  # compiled again, not served from the cache


@pytest.mark.parametrize("table, message", [
    ("MIRROR_FIELDS = tuple(['x'])\nMIRROR_CONSTANTS = ()\n", "MIRROR_FIELDS must be a plain literal"),
    ("MIRROR_CONSTANTS = ()\n", "defines no MIRROR_FIELDS: the value mirror's layout is unknown"),
    ("MIRROR_FIELDS = (('a b', 'int', 'x'),)\nMIRROR_CONSTANTS = ()\n", "field name 'a b' is not a C identifier"),
    ("MIRROR_FIELDS = (('a', 'int', 'x */'),)\nMIRROR_CONSTANTS = ()\n", "contains '*/'"),
    ("MIRROR_FIELDS = ()\nMIRROR_CONSTANTS = (('N', 1.5, 'x'),)\n",
     "MIRROR_CONSTANTS row ('N', 1.5, 'x') is not (name, int, description)"),
    ("MIRROR_FIELDS = (('a', 'int'),)\nMIRROR_CONSTANTS = ()\n", "MIRROR_FIELDS row ('a', 'int') is not"),
    ("MIRROR_FIELDS = ()\nMIRROR_CONSTANTS = (('1N', 1, 'x'),)\n", "constant name '1N' is not a C identifier"),
], ids=["not a literal", "missing", "bad name", "comment end", "not an int", "short row", "bad constant name"])
def test_a_broken_layout_table_is_a_build_error(tmp_path, table, message):
    path = tmp_path / "mirror.py"
    path.write_text(table)
    with pytest.raises(FmuBuildError, match=re.escape(message)):
        fmushim.mirror_header(*fmushim.mirror_tables(path))


def test_an_unknown_c_type_is_refused_by_name():
    assert mirror.mirror_ctype("void *const *") is ctypes.c_void_p
    assert ctypes.sizeof(mirror.mirror_ctype("char[MIRROR_REASON_SIZE]")) == 512
    with pytest.raises(ValueError, match="C type 'float' is not a scalar"):
        mirror.mirror_ctype("float")
    with pytest.raises(ValueError, match="C type 'char\\[NO_SUCH\\]'"):
        mirror.mirror_ctype("char[NO_SUCH]")


# --------------------------------------------------------------------------------------------
# a C host, no LD_PRELOAD
# --------------------------------------------------------------------------------------------

C_HOST = r"""
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    char text[8192];
    char *p;
    va_list ap;
    (void)env; (void)category;
    va_start(ap, message);
    vsnprintf(text, sizeof text, message, ap);   /* a printf-style host, as FMI 2.0 says */
    va_end(ap);
    for (p = text; *p; p++) if (*p == '\n') *p = ' ';
    printf("LOG %d %s %s\n", (int)status, name, text);
}

#define LOAD(f) fmi2##f##TYPE *f = (fmi2##f##TYPE *)dlsym(lib, "fmi2" #f); \
    if (f == NULL) { fprintf(stderr, "missing fmi2" #f "\n"); return 3; }

int main(int argc, char **argv)
{
    if (argc != 9) { fprintf(stderr, "usage\n"); return 1; }
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (lib == NULL) { fprintf(stderr, "dlopen: %s\n", dlerror()); return 2; }
    LOAD(Instantiate) LOAD(SetupExperiment) LOAD(EnterInitializationMode) LOAD(ExitInitializationMode)
    LOAD(SetReal) LOAD(SetInteger) LOAD(GetReal) LOAD(GetInteger) LOAD(DoStep) LOAD(Terminate)
    LOAD(FreeInstance)
    const char *uri = argv[2], *guid = argv[3];
    fmi2ValueReference vr_u = (unsigned)atoi(argv[4]), vr_y = (unsigned)atoi(argv[5]);
    fmi2ValueReference vr_steps = (unsigned)atoi(argv[6]), vr_fault = (unsigned)atoi(argv[7]);
    int n = atoi(argv[8]), k, steps = 0;
    double h = 0.01, y = 0.0, u, bad = 1.0;
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};

    fmi2Component c = Instantiate("chost", fmi2CoSimulation, guid, uri, &cb, fmi2False, fmi2True);
    if (c == NULL) { fprintf(stderr, "fmi2Instantiate failed\n"); return 4; }
    int i1 = SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0);
    int i2 = EnterInitializationMode(c);
    int i3 = ExitInitializationMode(c);
    printf("STATUS init %d %d %d\n", i1, i2, i3);
    for (k = 0; k < n; k++) {
        int s1, s2, s3, s4;
        u = (k % 7) * 0.25 - 0.5;
        s1 = SetReal(c, &vr_u, 1, &u);
        s2 = DoStep(c, k * h, h, fmi2True);
        s3 = GetReal(c, &vr_y, 1, &y);
        s4 = GetInteger(c, &vr_steps, 1, &steps);
        printf("STEP %d %d %d %d %d %.17g %d\n", k, s1, s2, s3, s4, y, steps);
    }
    printf("STATUS set_output %d\n", SetReal(c, &vr_y, 1, &bad));
    printf("STATUS terminate %d\n", Terminate(c));
    FreeInstance(c);

    /* a second instance whose step fails with '%' conversions in the message */
    fmi2Integer four = 4;
    c = Instantiate("chost2", fmi2CoSimulation, guid, uri, &cb, fmi2False, fmi2True);
    if (c == NULL) { fprintf(stderr, "second fmi2Instantiate failed\n"); return 4; }
    printf("STATUS fault %d\n", SetInteger(c, &vr_fault, 1, &four));
    SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0);
    EnterInitializationMode(c);
    ExitInitializationMode(c);
    printf("STATUS faulty_step %d\n", DoStep(c, 0.0, h, fmi2True));
    printf("STATUS terminate2 %d\n", Terminate(c));
    FreeInstance(c);
    printf("DONE\n");
    return 0;
}
"""


def test_c_host_without_ld_preload(shim_fmu, unzipped, tmp_path, request):
    """A C program dlopens the FMU's binary: the shim loads libpython itself (no LD_PRELOAD).

    What a non-Python host needs: the embedded interpreter must find the packages the slave imports
    (numpy for gacpp), here by the venv's ``python3`` first on PATH (PYTHONHOME/PYTHONPATH also work).
    """
    source = tmp_path / "host.c"
    source.write_text(C_HOST)
    exe = tmp_path / "host"
    headers = Path(fmpy.__file__).parent / "c-code"
    subprocess.run([find_c_compiler(), *CFLAGS, "-I", str(headers), str(source), "-o", str(exe), "-ldl"],
                   check=True, capture_output=True, text=True, timeout=60)
    s = FmuHost(shim_fmu, "ref", unzipped)
    request.addfinalizer(s.close)
    n = 12
    env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "PYTHONHOME", "PYTHONPATH")}
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    out = subprocess.run([str(exe), str(unzipped / "binaries" / "linux64" / "GacppToy.so"),
                          (unzipped / "resources").as_uri(), s.md.guid, str(s.vr["u"]), str(s.vr["y"]),
                          str(s.vr["steps"]), str(s.vr["fault"]), str(n)],
                         capture_output=True, text=True, timeout=60, env=env, cwd=tmp_path)
    assert out.returncode == 0, out.stderr + out.stdout
    lines = out.stdout.splitlines()
    assert lines[-1] == "DONE"
    status = {ln.split()[1]: [int(x) for x in ln.split()[2:]] for ln in lines if ln.startswith("STATUS ")}
    steps = [ln.split()[1:] for ln in lines if ln.startswith("STEP ")]
    assert status == {"init": [0, 0, 0], "set_output": [3], "terminate": [3], "fault": [0], "faulty_step": [2],
                      "terminate2": [0]}
    assert all(row[1:5] == ["0", "0", "0", "0"] for row in steps)
    s.init()
    ref = []
    for k in range(n):  # the C host's inputs
        s.set("u", (k % 7) * 0.25 - 0.5)
        s.fmu.doStep(k * H, H)
        ref.append((s.get("y"), s.get("y_meas"), s.get("steps")))
    assert [float(row[5]) for row in steps] == [r[0] for r in ref]  # bit for bit (%.17g)
    assert [int(row[6]) for row in steps] == [r[2] for r in ref]
    logs = [ln for ln in lines if ln.startswith("LOG ")]
    assert any(ln.startswith("LOG 3 chost ") and "output 'y' cannot be set (value 1.0 refused)" in ln
               for ln in logs)
    assert any(ln.startswith("LOG 2 chost2 ") and "RuntimeError: 100% broken: %s %d %n" in ln for ln in logs)


# --------------------------------------------------------------------------------------------
# build options
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("shim", [None, True, False])
def test_build_without_a_compiler(tmp_path, monkeypatch, caplog, shim):
    monkeypatch.setattr(fmushim, "find_c_compiler", lambda: None)
    if shim:
        with pytest.raises(FmuBuildError, match=r"shim=True: no C compiler: neither `cc` nor `gcc` is on PATH"):
            build_fmu(TOY_SCRIPT, tmp_path, packages=PROJECT, shim=True)
        assert list(tmp_path.iterdir()) == []
        return
    with caplog.at_level(logging.WARNING, logger="gacpp.fmu.shim"):
        fmu = build_fmu(TOY_SCRIPT, tmp_path, packages=PROJECT, shim=shim)
    names = zipfile.ZipFile(fmu).namelist()
    assert "binaries/linux64/GacppToy.so" in names and "binaries/linux64/pythonfmu-export.so" not in names
    assert "resources/gacpp_libpython.txt" not in names
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    if shim is None:
        assert len(warnings) == 1 and "without the FMI shim" in warnings[0] and "fmi2OK" in warnings[0]
    else:
        assert warnings == []


def test_broken_shim_source_is_a_build_error(tmp_path, monkeypatch):
    bad = tmp_path / "gacpp_fmi2_shim.c"
    bad.write_text("#include \"fmi2Functions.h\"\nthis is not C;\n")
    monkeypatch.setattr(fmushim, "_locate_shim_source", lambda: bad)
    with pytest.raises(FmuBuildError, match="the FMI shim could not be compiled"):
        build_fmu(TOY_SCRIPT, tmp_path / "out", packages=PROJECT, shim=None)
    assert not (tmp_path / "out").exists() or list((tmp_path / "out").iterdir()) == []


def test_model_name_override_renames_the_shim(tmp_path):
    fmu = build_fmu(TOY_SCRIPT, tmp_path, packages=PROJECT, model_name="OtherToy", shim=True)
    unzip = Path(extract(str(fmu)))
    try:
        assert {p.name for p in (unzip / "binaries" / "linux64").iterdir()} == {"OtherToy.so", "pythonfmu-export.so"}
        s = FmuHost(fmu, "o", unzip)
        try:
            s.init()
            assert fmi_status(lambda: s.fmu.doStep(0.0, 0.0)) == 3
        finally:
            s.close()
    finally:
        shutil.rmtree(unzip, ignore_errors=True)


