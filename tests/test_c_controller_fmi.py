"""GacppControllerC as an FMU: it refuses what the Python controller FMU refuses with the same
reasons, keeps complete FMU states that refuse garbage, and runs in the importers of the
project's other FMUs (gacpp check, fmpy simulate, a C host, libcosim).
"""

from __future__ import annotations

import ctypes
import json
import math
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import zipfile
from ctypes import byref
from pathlib import Path

import fmpy
import numpy as np
import pytest
from c_controller_support import OUTPUTS, H, Slave, run_inputs
from fmpy.fmi2 import fmi2FMUstate, fmi2Terminated

from gacpp.cosim import ssp as ssp_tools
from gacpp.cosim.roles import connections_of
from gacpp.fmu import native
from gacpp.fmu.packaging import build_ssp

pytestmark = [pytest.mark.integration,
              pytest.mark.skipif(native.find_c_compiler() is None, reason="no C compiler (cc/gcc) on PATH")]



# --------------------------------------------------------------------------------------------
# refusals: the same as the Python controller FMU's, with the same reasons
# --------------------------------------------------------------------------------------------

REFUSED = {
    # case: (parameters, the call that is refused: "set" the last parameter, or "init" at exit)
    "Ts <= 0": ({"Ts": -1e-3}, "set"),
    "NaN gain": ({"Kp": float("nan")}, "set"),
    "negative Kd": ({"Kd": -0.1}, "set"),
    "q_order 9": ({"q_order": 9}, "set"),
    "mode code 4": ({"mode": 4}, "set"),
    "infinite inertia": ({"J_swing": float("inf")}, "set"),
    "zero damping": ({"B_stance": 0.0}, "set"),
    "dither_hold 0": ({"dither_hold": 0}, "set"),
    "cut-off above Nyquist": ({"q_cutoff_hz": 600.0}, "init"),
    "cut-off above Nyquist at 0.5 ms": ({"Ts": 5e-4, "q_cutoff_hz": 1000.0}, "init"),
    "rel degree above order": ({"q_order": 2, "q_rel_degree": 3}, "init"),
    "rel degree 0": ({"q_rel_degree": 0}, "init"),
    "tustin": ({"q_discretization": "tustin"}, "init"),
    "Kp = Kd = 0": ({"Kp": 0.0, "Kd": 0.0}, "init"),
    "dither above tau_max": ({"dither_amplitude": 200.0}, "init"),
    "paper alpha0 = -3": ({"allowance": "paper", "alpha0": -3.0}, "init"),
    "degenerate Q": ({"Ts": 2.5e-4, "q_cutoff_hz": 0.2, "q_order": 8, "q_rel_degree": 8}, "init"),
}


@pytest.mark.parametrize("case", list(REFUSED))
def test_bad_parameters_are_refused_like_the_python_fmu(make_slave, case):
    params, where = REFUSED[case]
    c, p = make_slave("GacppControllerC", "c"), make_slave("GacppController", "p")
    for s in (c, p):
        statuses = s.init(**params)
        assert statuses[-1 if where == "init" else -3] == 3, (case, s.md.modelName, s.logs)
        assert s.do_step(0.0) == 3  # the error state
    assert c.errors()[0] == p.errors()[0], (c.errors(), p.errors())
    assert c.errors()[-1] == p.errors()[-1]
    assert c.get("tau") == (0, [0.0])
    assert c.dll.fmi2Reset(c.c) == 0 and c.init() == [0, 0, 0] and c.do_step(0.0) == 0


def _stepped(s, n=1):
    s.init()
    for k in range(n):
        assert s.do_step(k * H) == 0


ILLEGAL = {
    "get an output before initialisation": (lambda s: None, lambda s: s.get("tau")[0], True),
    "get with the wrong type": (lambda s: s.init(), lambda s: s.dll.fmi2GetReal(
        s.c, (ctypes.c_uint * 1)(s.var["stance"].valueReference), 1, (ctypes.c_double * 1)()), True),
    "unknown value reference": (lambda s: s.init(), lambda s: s.dll.fmi2GetReal(
        s.c, (ctypes.c_uint * 1)(999), 1, (ctypes.c_double * 1)()), True),
    "set an output": (lambda s: s.init(), lambda s: s.set("tau", 1.0), True),
    "NaN input": (lambda s: s.init(), lambda s: s.set("theta", float("nan")), True),
    "fixed parameter after initialisation": (lambda s: s.init(), lambda s: s.set("Kp", 10.0), True),
    "doStep before initialisation": (lambda s: None, lambda s: s.do_step(0.0), True),
    "doStep with h != Ts": (lambda s: s.init(), lambda s: s.do_step(0.0, 2e-3), True),
    "doStep with h = 0": (lambda s: s.init(), lambda s: s.do_step(0.0, 0.0), True),
    "doStep with a gap": (lambda s: _stepped(s, 3), lambda s: s.do_step(7 * H), True),
    "doStep after terminate": (lambda s: (_stepped(s), s.dll.fmi2Terminate(s.c)), lambda s: s.do_step(H), True),
    "set an input after terminate": (lambda s: (_stepped(s), s.dll.fmi2Terminate(s.c)),
                                     lambda s: s.set("theta", 0.1), True),
    "exitInitializationMode twice": (lambda s: s.init(), lambda s: s.dll.fmi2ExitInitializationMode(s.c), True),
    "doStep with NaN t": (lambda s: s.init(), lambda s: s.do_step(float("nan")), False),
}


@pytest.mark.parametrize("case", list(ILLEGAL))
def test_illegal_calls_are_refused_like_the_python_fmu(make_slave, case):
    prepare, call, same_text = ILLEGAL[case]
    c, p = make_slave("GacppControllerC", "c"), make_slave("GacppController", "p")
    for s in (c, p):
        prepare(s)
        assert s.errors() == []
        assert call(s) == 3
        assert s.do_step(0.0) == 3 and s.set("theta", 0.0) == 3  # the error state is sticky
        assert "error state" in s.errors()[-1] and s.errors()[0] in s.errors()[-1]
    if same_text:
        assert c.errors()[0] == p.errors()[0]
    else:
        assert "must be finite" in c.errors()[0]
    assert c.dll.fmi2Reset(c.c) == 0 and c.init() == [0, 0, 0] and c.do_step(0.0) == 0


def test_no_finite_torque_is_a_failed_step_with_tau_zero(make_slave):
    c, p = make_slave("GacppControllerC", "c"), make_slave("GacppController", "p")

    for s in (c, p):
        s.init()
        assert s.do_step(0.0) == 0 and s.set("theta", 1e308) == 0
        assert s.do_step(H) == 2  # fmi2Discard
        assert s.get("tau") == (0, [0.0])
        flag = ctypes.c_int()
        assert s.dll.fmi2GetBooleanStatus(s.c, fmi2Terminated, byref(flag)) == 0 and flag.value == 1
        assert s.do_step(2 * H) == 3 and "the last step failed" in s.errors()[-1]
        assert s.dll.fmi2Terminate(s.c) == 0
    # "fmi2DoStep(t=0.001, h=0.001) failed: ControllerError: non-finite torque at sample 1 (...)"
    # (Python adds a traceback)
    assert c.errors()[0] == p.errors()[0].splitlines()[0]


# --------------------------------------------------------------------------------------------
# FMU state
# --------------------------------------------------------------------------------------------

def test_fmu_state_round_trips_bit_for_bit(make_slave):
    params = dict(dither_amplitude=3.0, dither_hold=3, switching="parallel")
    a = make_slave(name="a")
    a.init(**params)
    run_inputs(a, 0, 300)
    state = a.fmu.getFMUstate()
    first = run_inputs(a, 300, 400)
    assert a.do_step(99.0) == 3  # into the error state ...
    a.fmu.setFMUstate(state)  # ... and out of it
    assert run_inputs(a, 300, 400) == first
    blob = a.fmu.serializeFMUstate(state)
    a.fmu.freeFMUstate(state)
    b = make_slave(name="b")  # only instantiated
    restored = b.fmu.deSerializeFMUstate(blob)
    b.fmu.setFMUstate(restored)
    b.fmu.freeFMUstate(restored)
    assert run_inputs(b, 300, 400) == first
    fresh, again = make_slave(name="fresh"), make_slave(name="again")  # reset = fresh; two instances share nothing
    fresh.init(**params)
    again.init(**params)
    assert a.dll.fmi2Reset(a.c) == 0 and a.init(**params) == [0] * 6
    ra, rf, rg = [], [], []
    for k in range(300):
        ra += run_inputs(a, k, 1)
        rf += run_inputs(fresh, k, 1)
        rg += run_inputs(again, k, 1)
    assert ra == rf == rg


def _deserialize(s, data: bytes):
    out = fmi2FMUstate()
    buf = (ctypes.c_char * len(data)).from_buffer(bytearray(data))
    return s.dll.fmi2DeSerializeFMUstate(s.c, buf, len(data), byref(out)), out


def _fnv(data: bytes) -> int:
    h = 2166136261
    for byte in data:
        h = ((h ^ byte) * 16777619) & 0xFFFFFFFF
    return h


def test_garbage_and_bit_flips_of_a_serialized_state_are_refused(make_slave, unzipped_fmus):
    a = make_slave(name="a")
    a.init()
    run_inputs(a, 0, 50)
    blob = bytes(a.fmu.serializeFMUstate(a.fmu.getFMUstate()))
    c = make_slave(name="c")
    assert _deserialize(c, blob)[0] == 0
    refused = 0
    for i in range(len(blob)):  # every byte, one bit each
        bad = bytearray(blob)
        bad[i] ^= 1 << (i % 8)
        if i in range(20, 24):  # the spare word of the header is not read
            continue
        st, out = _deserialize(c, bytes(bad))
        assert st == 3 and out.value is None, i
        refused += 1
    assert refused == len(blob) - 4 and c.dll.fmi2Reset(c.c) == 0
    reasons = []
    rng = np.random.default_rng(3)
    header = blob[:64]
    payload = bytearray(blob[64:])
    payload[8 * 3: 8 * 4] = np.float64(np.nan).tobytes()  # t_next: a NaN behind a valid checksum
    nan_blob = header[:16] + _fnv(bytes(payload)).to_bytes(4, sys.byteorder) + header[20:] + bytes(payload)
    plant = make_slave("ExoKneeIdealC", "plant")
    plant.dll.fmi2SetupExperiment(plant.c, 0, ctypes.c_double(0), ctypes.c_double(0), 0, ctypes.c_double(0))
    plant_blob = bytes(plant.fmu.serializeFMUstate(plant.fmu.getFMUstate()))
    for data in (rng.bytes(len(blob)), blob[:-8], blob + b"\0" * 8, b"", b"\0" * 8, nan_blob, plant_blob,
                 blob[:8] + (99).to_bytes(4, sys.byteorder) + blob[12:]):
        c.logs.clear()
        st, out = _deserialize(c, data)
        assert st == 3 and out.value is None
        reasons.append(c.errors()[-1])
        assert c.dll.fmi2Reset(c.c) == 0
    assert "wrong magic number" in reasons[0] and "bytes" in reasons[1] and "bytes" in reasons[2]
    assert "not finite" in reasons[5] and "belongs to the model 'ExoKneeIdealC'" in reasons[6]
    assert "version 99" in reasons[7]


def _resealed(blob: bytes, payload: bytes) -> bytes:
    """``blob``'s header with ``payload`` and its checksum: a crafted state that passes the checksum."""
    header = blob[:64]
    return header[:16] + _fnv(payload).to_bytes(4, sys.byteorder) + header[20:] + payload


def test_a_crafted_state_that_could_not_be_restored_is_refused_at_deserialisation(make_slave):
    """A state past initialisation whose design was never set up, or whose parameters the design
    refuses (in their declared range, but the Q cut-off above Nyquist), behind a valid checksum:
    refused by fmi2DeSerializeFMUstate with the reason, not accepted and then run with an empty
    or foreign design (or wiping the instance at fmi2SetFMUstate)."""
    a, b = make_slave(name="a"), make_slave(name="b")
    a.init(q_cutoff_hz=60.0)
    b.init(q_cutoff_hz=61.0)
    blob_a = bytes(a.fmu.serializeFMUstate(a.fmu.getFMUstate()))
    blob_b = bytes(b.fmu.serializeFMUstate(b.fmu.getFMUstate()))
    diff = [i for i in range(64, len(blob_a)) if blob_a[i] != blob_b[i]]
    start = diff[0] - (diff[0] - 64) % 8  # the one double that differs: q_cutoff_hz
    assert diff and diff[-1] < start + 8
    assert struct.unpack("d", blob_b[start:start + 8])[0] == 61.0
    never_set_up = bytearray(blob_a[64:])
    assert struct.unpack_from("i", never_set_up, 48 + 5 * 4)[0] == 1  # cs_core.setup_done
    struct.pack_into("i", never_set_up, 48 + 5 * 4, 0)
    above_nyquist = bytearray(blob_a[64:])
    struct.pack_into("d", above_nyquist, start - 64, 600.0)
    c = make_slave(name="c")
    c.init()
    run_inputs(c, 0, 5)
    before = run_inputs(c, 5, 1)
    for payload, reason in ((never_set_up, "its design was never set up"),
                            (above_nyquist, "its parameters are refused: ")):
        c.logs.clear()
        st, out = _deserialize(c, _resealed(blob_a, bytes(payload)))
        assert st == 3 and out.value is None and reason in c.errors()[-1], c.errors()
        assert c.dll.fmi2Reset(c.c) == 0
    assert "Nyquist" in c.errors()[-1]
    assert c.init() == [0] * 3 and run_inputs(c, 0, 5) and run_inputs(c, 5, 1) == before  # the instance is intact
    assert _deserialize(c, _resealed(blob_a, blob_a[64:]))[0] == 0  # resealing alone changes nothing


# --------------------------------------------------------------------------------------------
# other importers
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("model", ["GacppControllerC", "GaitPatternC"])
def test_gacpp_check_role_passes(session_fmus, model):
    role = "controller" if model == "GacppControllerC" else "pattern"
    proc = subprocess.run([sys.executable, "-m", "gacpp.cli", "check", "--role", role, "--json",
                           str(session_fmus[model])],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    checks = json.loads(proc.stdout)
    assert all(c["ok"] and not c["warning"] for c in checks), checks


@pytest.mark.parametrize("model", ["GacppControllerC", "GaitPatternC"])
def test_fmpy_simulate_with_no_options(session_fmus, model, tmp_path):
    fmpy_cli = Path(sys.executable).with_name("fmpy")
    proc = subprocess.run([str(fmpy_cli), "simulate", str(session_fmus[model])], capture_output=True, text=True,
                          timeout=300, cwd=tmp_path)
    assert proc.returncode == 0 and proc.stderr == "", proc.stdout[-2000:] + proc.stderr[-2000:]


@pytest.fixture(scope="module")
def host(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("chost")
    shutil.copy(Path(__file__).with_name("fmi2_host.c"), d / "host.c")
    proc = subprocess.run([native.find_c_compiler(), "-std=c99", "-D_DEFAULT_SOURCE", "-O1", "-Wall", "-Wextra",
                           "-Werror", "-I", str(Path(fmpy.__file__).parent / "c-code"), "host.c", "-o", "host", "-ldl"],
                          cwd=d, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return d / "host"


def test_c_host_runs_it_bit_for_bit_and_exits_0(host, unzipped_fmus, make_slave, tmp_path):
    """tests/fmi2_host.c over the C controller: the same numbers as fmpy in this process, and the
    host, returning from main, exits with status 0 (five runs)."""
    s = make_slave()
    names_in = ["theta_ref", "theta_ref_preview", "theta", "stance"]
    rows = [(0.1 + 0.05 * math.sin(0.01 * k), 0.1 + 0.05 * math.sin(0.01 * (k + 2)),
             0.1 + 0.049 * math.sin(0.01 * k - 0.02), int((k // 400) % 2 == 0)) for k in range(1200)]
    csv = tmp_path / "in.csv"
    spec_in = ",".join(f"{s.var[n].type[0]}{s.var[n].valueReference}" for n in names_in)
    csv.write_text(spec_in + "\n" + "".join(",".join(repr(v) for v in r) + "\n" for r in rows))
    spec_out = ",".join(f"R{s.var[n].valueReference}" for n in OUTPUTS)
    binary = unzipped_fmus["GacppControllerC"] / "binaries" / "linux64" / "GacppControllerC.so"
    args = [str(host), str(binary), (unzipped_fmus["GacppControllerC"] / "resources").as_uri(), s.md.guid, repr(H),
            str(len(rows)), str(csv), spec_out, f"I{s.var['mode'].valueReference}=2"]
    for _ in range(5):
        proc = subprocess.run(args, capture_output=True, text=True, timeout=60, cwd=tmp_path)
        assert proc.returncode == 0 and proc.stdout.splitlines()[-1] == "DONE", proc.stderr
    steps = [ln.split()[1:] for ln in proc.stdout.splitlines() if ln.startswith("STEP ")]
    assert len(steps) == len(rows) and all(st[1:4] == ["0", "0", "0"] for st in steps)
    host_rows = [tuple(float(x) for x in st[4:]) for st in steps]
    assert s.init(mode="hybrid") == [0] * 4
    ref = []
    for k, r in enumerate(rows):
        for n, v in zip(names_in, r):
            assert s.set(n, v) == 0
        assert s.do_step(k * H) == 0
        ref.append(tuple(s.get(*OUTPUTS)[1]))
    assert host_rows == ref


def test_runs_in_libcosim(session_fmus, tmp_path):
    """An SSP of the three C FMUs under OSP libcosim: the same loop as the project's Jacobi master
    on libcosim's nanosecond clock."""
    pytest.importorskip("libcosimpy")
    roles = {role: session_fmus[name] for role, name in
             (("controller", "GacppControllerC"), ("plant", "ExoKneeIdealC"), ("pattern", "GaitPatternC"))}
    path = build_ssp(roles, tmp_path)
    n = 1500
    res = ssp_tools.run_ssp_libcosim(path, stop_time=n * H)
    ref = _jacobi(roles, n)
    for name in ("controller.tau", "plant.theta", "pattern.theta_ref"):
        assert np.array_equal(res[name], ref[name]), name
    assert np.ptp(res["plant.theta"]) > 0.1 and np.all(np.isfinite(res["controller.tau"]))


def _jacobi(roles, n):
    """The Jacobi loop libcosim runs: outputs after initialisation exchanged, then every FMU steps
    on the values at t_k (t_k on a nanosecond grid), outputs exchanged after each step."""
    s = {r: Slave(Path(_unzip(p)), r) for r, p in roles.items()}
    try:
        for x in s.values():
            assert x.setup() == 0 and x.dll.fmi2EnterInitializationMode(x.c) == 0
        links = connections_of({r: x.md for r, x in s.items()})

        def exchange():
            values = [(s[b], i, _value(s[a], o)) for a, o, b, i in links]
            for x, i, v in values:
                assert x.set(i, v) == 0

        exchange()
        for x in s.values():
            assert x.dll.fmi2ExitInitializationMode(x.c) == 0
        out = {f"{r}.{v.name}": [] for r, x in s.items() for v in x.md.modelVariables if v.causality == "output"}
        for k in range(n):
            t0, t1 = (k * 1_000_000) / 1e9, ((k + 1) * 1_000_000) / 1e9
            for x in s.values():
                assert x.do_step(t0, t1 - t0) == 0, x.errors()
            exchange()
            for key in out:
                r, name = key.split(".")
                out[key].append(_value(s[r], name))
        return {k: np.array(v) for k, v in out.items()}
    finally:
        for x in s.values():
            x.close()


def _value(x, name):
    if x.var[name].type == "Real":
        return x.get(name)[1][0]
    buf = (ctypes.c_int * 1)()
    assert x.dll.fmi2GetBoolean(x.c, (ctypes.c_uint * 1)(x.var[name].valueReference), 1, buf) == 0
    return bool(buf[0])


def _unzip(path) -> str:
    d = tempfile.mkdtemp(prefix="gacpp-test-")
    with zipfile.ZipFile(path) as zf:
        zf.extractall(d)
    return d


def test_no_python_inside(session_fmus):
    for model in ("GacppControllerC", "GaitPatternC"):
        names = zipfile.ZipFile(session_fmus[model]).namelist()
        assert not any(n.startswith("resources/") or n.endswith(".py") for n in names), names
        assert not any(n.endswith(".h") for n in names)  # one self-contained translation unit
    assert os.path.getsize(session_fmus["GacppControllerC"]) < 200_000

