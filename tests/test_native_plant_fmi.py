"""ExoKneePlantC as an FMU: refusals, FMU states, bounded steps and other importers.

The C plant refuses what ExoKneePlant.fmu refuses, with the same texts (values outside a bound
when set; at fmi2ExitInitializationMode the checks of KneePlantConfig.validate: a range whose min
is above its max, backlash without compliance, a motor inertia not below the smallest J, a drift
that takes a factor out of its range, a start time outside t0's range). Its FMU state holds
everything (the random generators, the delay's queue, the disturbance events), restores bit for
bit, and refuses a mutated or truncated serialization; every doStep ends in bounded time; it
passes ``gacpp check --role plant`` and runs in a C host that exits 0.
"""

from __future__ import annotations

import ctypes
import json
import math
import shutil
import struct
import subprocess
import sys
import time
import zipfile
from ctypes import byref
from pathlib import Path

import fmpy
import pytest
from c_controller_support import Slave as ControllerSlave
from fmpy.fmi2 import (
    fmi2FMUstate,
)
from support import within

from gacpp.fmu import native

pytestmark = [pytest.mark.integration,
              pytest.mark.skipif(native.find_c_compiler() is None, reason="no C compiler (cc/gcc) on PATH")]

H = 1e-3
OUTPUTS = ("theta", "omega", "theta_true", "tau_applied", "d_human", "J", "B")


class Slave(ControllerSlave):
    """The C controller tests' host (raw calls return their status) on the plant: ``get`` asserts
    the call and returns the values, ``init`` takes a start time, ``step`` the inputs."""

    def __init__(self, unzip: Path, name: str = "s"):
        super().__init__(unzip, name)
        self.t = 0.0

    def get(self, *names):
        st, values = super().get(*names)
        assert st == 0
        return values

    def init(self, start=0.0, **params):
        out = [self.dll.fmi2SetupExperiment(self.c, 0, ctypes.c_double(0.0), ctypes.c_double(start), 0,
                                            ctypes.c_double(0.0))]
        out += [self.set(k, v) for k, v in params.items()]
        out.append(self.dll.fmi2EnterInitializationMode(self.c))
        out.append(self.dll.fmi2ExitInitializationMode(self.c))
        self.t = start
        return out

    def step(self, tau, stance, h=H):
        assert self.set("tau", tau) == 0 and self.set("stance", int(stance)) == 0
        st = self.dll.fmi2DoStep(self.c, ctypes.c_double(self.t), ctypes.c_double(h), 1)
        if st == 0:
            self.t += h
        return st

    def run(self, n, h=H):
        """n steps of a PD walk (the inputs a function of the step); the outputs after each."""
        rows = []
        for _ in range(n):
            k = round(self.t / h)
            stance = (k // 400) % 2 == 0
            theta = self.get("theta")[0]
            tau = 400.0 * (0.2 + 0.1 * math.sin(0.01 * k) - theta) + (-300.0 if stance else 20.0) * math.sin(theta)
            assert self.step(tau, stance, h) == 0, self.errors()
            rows.append(tuple(self.get(*OUTPUTS)))
        return rows



@pytest.fixture(scope="module")
def unzipped(project_fmus, tmp_path_factory):
    out = {}
    for name in ("ExoKneePlantC", "ExoKneePlant"):
        d = tmp_path_factory.mktemp(name)
        with zipfile.ZipFile(project_fmus[name]) as zf:
            zf.extractall(d)
        out[name] = d
    return out


@pytest.fixture
def make(unzipped):
    made = []

    def factory(model="ExoKneePlantC", name="s"):
        s = Slave(unzipped[model], name)
        made.append(s)
        return s
    yield factory
    for s in made:
        s.close()


# ------------------------------------------------------------------------------------ refusals

REFUSED = {
    "a range upside down": {"J_stance_max": 0.01, "J_stance_min": 0.02},
    "an integer range upside down": {"crutch_count_min": 3, "crutch_count_max": 2},
    "backlash without compliance (ideal)": {"scenario": 0, "backlash": 1},
    "backlash without compliance (backlash)": {"scenario": 2, "compliance": 0},
    "a motor inertia above the swing J": {"motor_inertia": 0.006},
    "a motor inertia above the smallest drawn J": {"motor_inertia": 0.004},
    "a factor that makes J too small": {"J_swing_factor": 0.3},
    "a drift that takes J's factor out of range": {"J_stance_drift": -0.95},
    "a drift that takes B's factor out of range": {"B_swing_factor": 4.0, "B_swing_drift": 7.0},
    "a value above its maximum": {"J_stance": 1000.0},
    "a value below its minimum": {"encoder_counts": 2},
    "a switch code out of range": {"delay": 2},
    "a wearer factor out of range": {"B_stance_factor": -0.5},
}


@pytest.mark.parametrize("case", list(REFUSED))
def test_refusals_are_the_python_plant_fmus(make, case):
    """Each refusal: fmi2Error from the same call, with the Python FMU's text."""
    got = {}
    for model in ("ExoKneePlantC", "ExoKneePlant"):
        s = make(model)
        got[model] = (s.init(**REFUSED[case]), s.errors()[:1])
    assert 3 in got["ExoKneePlantC"][0] and got["ExoKneePlantC"] == got["ExoKneePlant"], got


def test_a_start_time_outside_t0s_range_is_refused_like_python(make):
    got = [(s.init(start=2e9), s.errors()[:1]) for s in (make("ExoKneePlantC"), make("ExoKneePlant"))]
    assert got[0] == got[1] and "KneePlantConfig.t0 = 2000000000.0" in got[0][1][0], got


def test_a_delay_queue_beyond_its_capacity_is_refused(make):
    """delay_s = 1 s over steps of 0.5 ms would hold 2000 commands: the C plant keeps 1024 and
    refuses the step that would hold more (fmi2Error naming delay_s and h), before changing anything."""
    s = make()
    assert s.init(delay_s=1.0) == [0] * 4
    for k in range(1024):
        assert s.step(1.0, True, 5e-4) == 0, (k, s.errors())
    before = s.get(*OUTPUTS)
    assert s.step(1.0, True, 5e-4) == 3
    assert "1024 commands in flight" in s.errors()[-1] and "delay_s = 1.0" in s.errors()[-1]
    assert s.get(*OUTPUTS) == before


# ------------------------------------------------------------------------------------ FMU state

def test_fmu_state_restores_bit_for_bit(make):
    """walkon with a fractional delay (commands in flight), disturbance events and the random
    generators mid-stream (the buffered 32-bit half of a crutch count's draw): get/set in the same
    instance, serialize into an instance only instantiated, reset to a fresh one."""
    params = {"scenario": 2, "seed": 3, "delay_s": 0.0014, "friction": 1}
    a = make(name="a")
    assert a.init(**params) == [0] * 7
    a.run(500)  # one stance drawn: its crutch count took the low half of a 64-bit output
    state = a.fmu.getFMUstate()
    payload = bytes(a.fmu.serializeFMUstate(state))[64:]
    mem = _memory_offset(payload, a)
    assert struct.unpack_from("2I", payload, mem + _RNG + 40 + 32)[1] == 1  # rng_dist.has_uint32
    assert struct.unpack_from("i", payload, mem + _INTS + 5 * 4)[0] >= 1    # commands in flight
    t = a.t
    first = a.run(900)
    assert a.dll.fmi2DoStep(a.c, ctypes.c_double(99.0), ctypes.c_double(H), 1) == 3  # into the error state ...
    a.fmu.setFMUstate(state)  # ... and out of it
    a.t = t
    assert a.run(900) == first
    blob = a.fmu.serializeFMUstate(state)
    a.fmu.freeFMUstate(state)
    b = make(name="b")
    restored = b.fmu.deSerializeFMUstate(blob)
    b.fmu.setFMUstate(restored)
    b.fmu.freeFMUstate(restored)
    b.t = t
    assert b.run(900) == first
    fresh = make(name="fresh")
    assert fresh.init(**params) == [0] * 7 and a.dll.fmi2Reset(a.c) == 0 and a.init(**params) == [0] * 7
    assert a.run(600) == fresh.run(600)


def _deserialize(s, data: bytes):
    out = fmi2FMUstate()
    buf = (ctypes.c_char * len(data)).from_buffer(bytearray(data))
    return s.dll.fmi2DeSerializeFMUstate(s.c, buf, len(data), byref(out)), out


def _fnv(data: bytes) -> int:
    h = 2166136261
    for byte in data:
        h = ((h ^ byte) * 16777619) & 0xFFFFFFFF
    return h


def _resealed(blob: bytes, payload: bytes) -> bytes:
    header = blob[:64]
    return header[:16] + _fnv(payload).to_bytes(4, sys.byteorder) + header[20:] + payload


def test_mutated_and_truncated_states_are_refused(make):
    """Bit flips (one bit in each of 4000 bytes spread over the state), truncation, extension:
    refused by the checksum or the size; a resealed payload whose memory the plant could not work
    with (a NaN angle, a phase code 5, an even PCG increment, a queue beyond its capacity) refused
    with the reason."""
    a = make(name="a")
    a.init(scenario=1, seed=1)
    a.run(1100)
    blob = bytes(a.fmu.serializeFMUstate(a.fmu.getFMUstate()))
    c = make(name="c")
    assert _deserialize(c, blob)[0] == 0
    step = max(1, len(blob) // 4000)
    for i in list(range(0, 64)) + list(range(64, len(blob), step)):
        if i in range(20, 24):  # the spare word of the header is not read
            continue
        bad = bytearray(blob)
        bad[i] ^= 1 << (i % 8)
        st, out = _deserialize(c, bytes(bad))
        assert st == 3 and out.value is None, i
    for data in (blob[:-8], blob[:100], blob + b"\0" * 8, b""):
        assert _deserialize(c, data)[0] == 3
    payload = bytes(blob[64:])
    mem = _memory_offset(payload, a)
    crafted = {
        "not finite": _pack(payload, mem + 2 * 8, "d", float("nan")),                 # x[2]
        "the phase": _pack(payload, mem + _INTS, "i", 5),                             # stance
        "increment is even": _pack(payload, mem + _RNG + 24, "Q", 2),                # rng_var.inc_lo
        "the delay's queue": _pack(payload, mem + _INTS + 5 * 4, "i", 5000),          # pending_count
    }
    for reason, data in crafted.items():
        c.logs.clear()
        st, out = _deserialize(c, _resealed(blob, data))
        assert st == 3 and out.value is None and reason in c.errors()[-1], (reason, c.errors())
        assert c.dll.fmi2Reset(c.c) == 0
    assert _deserialize(c, _resealed(blob, payload))[0] == 0  # resealing alone changes nothing


# Memory layout of exoknee_plant.c: x[5], 11 doubles, slant[3], pulses[10][3], pending[1024][4],
# two Pcg64 (4 uint64 + 2 uint32), then 6 ints.
_RNG = 8 * (5 + 11 + 3 + 30 + 4 * 1024)
_INTS = _RNG + 2 * 40


def _memory_offset(payload: bytes, a: "Slave") -> int:
    """Where the plant's memory starts in the payload: the x vector, found by its value."""
    mem = ctypes.c_double * 13
    out = mem()
    fn = a.dll.exoknee_plant_memory
    fn.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_double)]
    assert fn(a.c, out) == 0
    pos = payload.find(struct.pack("5d", *out[:5]))
    assert pos > 0 and pos % 8 == 0
    return pos


def _pack(payload: bytes, offset: int, fmt: str, value) -> bytes:
    data = bytearray(payload)
    struct.pack_into(fmt, data, offset, value)
    return bytes(data)


# ------------------------------------------------------------------------------- bounded steps

@pytest.mark.parametrize("params", [
    {"scenario": 2, "friction": 1, "transmission_stiffness": 1e8, "motor_inertia": 1e-6, "friction_velocity": 1e-4},
    {"scenario": 1, "m_stance": 300.0, "l_stance": 2.0, "g": 30.0, "B_stance": 0.0, "J_stance": 1e-4,
     "J_stance_min": 1e-4, "compliance": 0, "crutch_count_max": 10, "crutch_count_min": 10},
    {"scenario": 1, "actuator_bandwidth_hz": 1e5, "delay_s": 0.37e-3, "encoder_counts": 4, "backlash": 1,
     "backlash_arcmin": 600.0, "friction": 1, "friction_torque": 1000.0, "friction_velocity": 10.0},
])
def test_every_step_ends_in_bounded_time(make, params):
    """Extreme parameters and hostile step sizes (1 ns to 1e6 s) and torques: each doStep returns
    within 5 s, fmi2OK or fmi2Discard (a state that is no longer finite), never a hang."""
    s = make()
    assert s.init(**params) == [0] * (len(params) + 3)
    worst = 0.0
    for h, tau in ((1e-3, 1e4), (1e-9, -1e4), (0.37, 50.0), (1e6, 1e4), (1e-3, 0.0)):
        t0 = time.perf_counter()
        with within(5.0):
            st = s.step(tau, h > 0.1, h)
        worst = max(worst, time.perf_counter() - t0)
        assert st in (0, 2), s.errors()
        if st == 2:
            break
    assert worst < 5.0


def test_a_queue_flushed_by_one_long_step_is_bounded(make):
    """1000 commands in flight (delay 1 s over 1-ms steps) released by a single 2-s step with
    backlash and friction on: at most 1024 sub-steps of at most 127 kernel calls each."""
    s = make()
    assert s.init(scenario=2, friction=1, delay_s=1.0) == [0] * 6
    s.run(1000)
    with within(30.0):
        assert s.step(5.0, True, 2.0) in (0, 2)


# -------------------------------------------------------------------------------- importers

def test_gacpp_check_role_plant_passes(project_fmus):
    proc = subprocess.run([sys.executable, "-m", "gacpp.cli", "check", "--role", "plant", "--json",
                           str(project_fmus["ExoKneePlantC"])], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    checks = json.loads(proc.stdout)
    assert checks and all(c["ok"] and not c["warning"] for c in checks), checks


@pytest.fixture(scope="module")
def host(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("chost")
    shutil.copy(Path(__file__).with_name("fmi2_host.c"), d / "host.c")
    proc = subprocess.run([native.find_c_compiler(), "-std=c99", "-D_DEFAULT_SOURCE", "-O1", "-Wall", "-Wextra",
                           "-I", str(Path(fmpy.__file__).parent / "c-code"), "host.c", "-o", "host", "-ldl"],
                          cwd=d, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return d / "host"


def test_c_host_runs_it_bit_for_bit_and_exits_0(host, unzipped, make, tmp_path):
    """tests/fmi2_host.c over the C plant (backlash scenario, seed 2, inputs from a CSV): the same
    numbers as fmpy in this process, and the host exits with status 0 (five runs)."""
    s = make()
    rows = [(60.0 * math.sin(0.013 * k) + (-20.0 if (k // 400) % 2 else 20.0), int((k // 400) % 2 == 0))
            for k in range(1500)]
    csv = tmp_path / "in.csv"
    csv.write_text(f"R{s.var['tau'].valueReference},B{s.var['stance'].valueReference}\n"
                   + "".join(f"{tau!r},{st}\n" for tau, st in rows))
    spec_out = ",".join(f"R{s.var[n].valueReference}" for n in OUTPUTS)
    binary = unzipped["ExoKneePlantC"] / "binaries" / "linux64" / "ExoKneePlantC.so"
    args = [str(host), str(binary), (unzipped["ExoKneePlantC"] / "resources").as_uri(), s.md.guid, repr(H),
            str(len(rows)), str(csv), spec_out,
            f"I{s.var['scenario'].valueReference}=2,I{s.var['seed'].valueReference}=2"]
    for _ in range(5):
        proc = subprocess.run(args, capture_output=True, text=True, timeout=60, cwd=tmp_path)
        assert proc.returncode == 0 and proc.stdout.splitlines()[-1] == "DONE", proc.stdout[-2000:] + proc.stderr
    steps = [ln.split()[1:] for ln in proc.stdout.splitlines() if ln.startswith("STEP ")]
    assert len(steps) == len(rows)
    host_rows = [tuple(float(x) for x in st[4:]) for st in steps]
    assert s.init(scenario=2, seed=2) == [0] * 5
    ref = []
    for tau, st in rows:
        assert s.step(tau, st) == 0
        ref.append(tuple(s.get(*OUTPUTS)))
    assert host_rows == ref
