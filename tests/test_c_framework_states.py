"""The C FMU framework's FMU state restore (fmu_src/native/cs_core.c), on GacppControllerC: a state
that fmi2SetFMUstate refuses (its parameters refused by the design, a checksum that does not
match, a payload deserialisation would refuse) leaves the instance exactly as it was, usable,
with the reason logged; an in-memory state gets the same checks as a deserialized one."""

from __future__ import annotations

import ctypes
import struct
import sys

import pytest
from c_controller_support import OUTPUTS, H, run_inputs

from gacpp.fmu import native

pytestmark = [pytest.mark.integration,
              pytest.mark.skipif(native.find_c_compiler() is None, reason="no C compiler (cc/gcc) on PATH")]

HEADER = 64          # sizeof(cs_header); the payload follows
CHECKSUM = 16        # cs_header.checksum
T_NEXT = 3 * 8       # cs_core.t_next, in the payload
SETUP_DONE = 48 + 5 * 4  # cs_core.setup_done, in the payload
REFUSED = "the state is refused, the instance is unchanged"


def _fnv(data: bytes) -> int:
    h = 2166136261
    for byte in data:
        h = ((h ^ byte) * 16777619) & 0xFFFFFFFF
    return h


def _size(s, state) -> int:
    n = ctypes.c_size_t()
    assert s.dll.fmi2SerializedFMUstateSize(s.c, state, ctypes.byref(n)) == 0
    return n.value


def _snapshot(s) -> bytes:
    """The instance's whole FMU state now (header and payload), through a state of its own."""
    state = s.fmu.getFMUstate()
    try:
        return ctypes.string_at(state, _size(s, state))
    finally:
        s.fmu.freeFMUstate(state)


def _overwrite(state, data: bytes) -> None:
    """Put ``data`` into the memory of the in-memory FMU state ``state``."""
    ctypes.memmove(state, data, len(data))


def _sealed(blob: bytes, payload: bytes) -> bytes:
    """``blob``'s header with ``payload`` and its checksum (a crafted state the checksum passes)."""
    return blob[:CHECKSUM] + _fnv(payload).to_bytes(4, sys.byteorder) + blob[CHECKSUM + 4:HEADER] + payload


def test_a_state_whose_parameters_are_refused_leaves_the_instance_as_it_was(make_slave):
    """B_stance = 1e-300 (tunable, in its range) set in step mode, a state taken then: restoring it
    reruns the design, which refuses it. The instance keeps its own state (the same bytes), is
    not in the error state and goes on exactly as a twin that never saw the state."""
    a, twin = make_slave(name="a"), make_slave(name="twin")
    for s in (a, twin):
        assert s.init() == [0] * 3
        run_inputs(s, 0, 3)
        b_stance = s.get("B_stance")[1][0]
        assert s.set("B_stance", 1e-300) == 0
    refused = a.fmu.getFMUstate()
    try:
        before = _snapshot(a)
        assert ctypes.string_at(refused, _size(a, refused)) == before
        assert a.dll.fmi2SetFMUstate(a.c, refused) == 3
        assert REFUSED in a.errors()[-1] and "its parameters are refused" in a.errors()[-1], a.errors()
        assert _snapshot(a) == before
        fresh = make_slave(name="fresh")  # only instantiated: stays so, and initialises as usual
        assert fresh.dll.fmi2SetFMUstate(fresh.c, refused) == 3 and REFUSED in fresh.errors()[-1]
        assert fresh.init() == [0] * 3 and fresh.do_step(0.0) == 0
    finally:
        a.fmu.freeFMUstate(refused)
    for s in (a, twin):  # the tunable parameter back to its value: the design never changed
        assert s.set("B_stance", b_stance) == 0
    assert run_inputs(a, 3, 200) == run_inputs(twin, 3, 200)


def test_an_in_memory_state_gets_the_checks_of_a_deserialized_one(make_slave):
    """fmi2SetFMUstate of an in-memory state whose bytes were changed: a flipped bit (the checksum),
    and behind a valid checksum a NaN time, a state past initialisation never set up, a Q cut-off
    above Nyquist. Each is refused with its reason, the instance unchanged; an intact state then
    restores and repeats the run bit for bit."""
    a, b = make_slave(name="a"), make_slave(name="b")
    assert a.init(q_cutoff_hz=60.0) == [0] * 4 and b.init(q_cutoff_hz=61.0) == [0] * 4
    at_60, at_61 = _snapshot(a), _snapshot(b)
    diff = [i for i in range(HEADER, len(at_60)) if at_60[i] != at_61[i]]
    cut = diff[0] - (diff[0] - HEADER) % 8  # the one double that differs: q_cutoff_hz
    assert diff[-1] < cut + 8 and struct.unpack_from("d", at_61, cut)[0] == 61.0
    run_inputs(a, 0, 20)
    state = a.fmu.getFMUstate()
    try:
        good = ctypes.string_at(state, _size(a, state))
        first = run_inputs(a, 20, 50)
        k = 70
        flipped = bytearray(good)
        flipped[-9] ^= 4
        nan_time = bytearray(good[HEADER:])
        nan_time[T_NEXT:T_NEXT + 8] = struct.pack("d", float("nan"))
        never_set_up = bytearray(good[HEADER:])
        struct.pack_into("i", never_set_up, SETUP_DONE, 0)
        nyquist = bytearray(good[HEADER:])
        struct.pack_into("d", nyquist, cut - HEADER, 600.0)
        cases = ((bytes(flipped), "the checksum does not match"),
                 (_sealed(good, bytes(nan_time)), "a time is not finite"),
                 (_sealed(good, bytes(never_set_up)), "its design was never set up"),
                 (_sealed(good, bytes(nyquist)), "Nyquist"))
        for data, reason in cases:
            now = _snapshot(a)
            _overwrite(state, data)
            assert a.dll.fmi2SetFMUstate(a.c, state) == 3, reason
            assert REFUSED in a.errors()[-1] and reason in a.errors()[-1], a.errors()
            assert _snapshot(a) == now
            assert a.do_step(k * H) == 0 and a.get(*OUTPUTS)[0] == 0  # still usable (not the error state)
            k += 1
        _overwrite(state, good)
        assert a.dll.fmi2SetFMUstate(a.c, state) == 0
        assert run_inputs(a, 20, 50) == first
    finally:
        a.fmu.freeFMUstate(state)


def test_a_state_that_is_no_state_still_starts_the_error_state(make_slave):
    """A NULL pointer is an illegal call, not a refused state: fmi2Error and the error state."""
    a = make_slave(name="a")
    assert a.init() == [0] * 3
    assert a.dll.fmi2SetFMUstate(a.c, None) == 3
    assert a.do_step(0.0) == 3 and "error state" in a.errors()[-1]
