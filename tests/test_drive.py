"""The real-drive adapter (drive/): CiA 402 vocabulary, PDO layout, loopback-only transport, the
emulated drive and the client in lock-step, safety behaviour, and the emulator as a separate
process. The CanopenDrive FMU in the plant role: tests/test_drive_fmu.py."""

from __future__ import annotations

import math
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gacpp.core.controller import GacppController
from gacpp.cosim.inprocess import make_setup, simulate_inprocess
from gacpp.plants import GaitPattern

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # until `drive*` is in the package list of the editable install
    sys.path.insert(0, str(ROOT))

import can  # noqa: E402
import canopen  # noqa: E402

from gacpp.drive import (  # noqa: E402
    AdapterConfig,
    Cia402Drive,
    DriveAdapter,
    DriveConfig,
    DriveConfigError,
    DriveFaultError,
    DriveNotFoundError,
    EmulatedDrive,
    EmulatorConfig,
    open_bus,
    parse_options,
)
from gacpp.drive import profile as P  # noqa: E402
from gacpp.drive.od import DEFAULT_EDS  # noqa: E402
from gacpp.drive.pdo import PdoLayout, mapping_entry, split_mapping_entry  # noqa: E402
from gacpp.drive.transport import LoopbackMulticastBus, parse_multicast_channel  # noqa: E402

S = P.DriveState
Q14 = 2 * math.pi / 16384  # one count of the walkon plant's 14-bit encoder
RES = 2 * math.pi / 2 ** 19  # one increment of the emulated drive


_PORTS = iter(range(43200 + (__import__("os").getpid() % 400) * 10, 65000))


def _port() -> int:
    """A UDP port (or channel suffix) no other test run is likely to use at the same time."""
    return next(_PORTS)


def _eventually(predicate, timeout=2.0) -> bool:
    """NMT commands are not confirmed: wait until the emulator has handled one."""
    end = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > end:
            return False
        time.sleep(0.005)
    return True


# ============================================================================================
# CiA 402 vocabulary, PDO layout, options
# ============================================================================================

@pytest.mark.parametrize("sw, state", [
    (0x0000, S.NOT_READY_TO_SWITCH_ON), (0x0250, S.SWITCH_ON_DISABLED), (0x0231, S.READY_TO_SWITCH_ON),
    (0x0233, S.SWITCHED_ON), (0x1237, S.OPERATION_ENABLED), (0x0217, S.QUICK_STOP_ACTIVE),
    (0x021F, S.FAULT_REACTION_ACTIVE), (0x0218, S.FAULT), (0x0208, S.FAULT), (0x0001, S.UNKNOWN),
])
def test_statusword_decoding(sw, state):
    assert P.decode_state(sw) is state


def test_controlword_sequence_to_operation_enabled():
    assert [P.next_controlword(s) for s in (S.SWITCH_ON_DISABLED, S.READY_TO_SWITCH_ON, S.SWITCHED_ON,
                                            S.OPERATION_ENABLED)] == [0x06, 0x07, 0x0F, 0x0F]
    assert P.next_controlword(S.FAULT) is None  # only an explicit reset leaves a fault
    assert P.describe_error(0x2310) == "0x2310 (continuous over-current)"
    assert P.describe_error(0x4399) == "0x4399 (temperature)"


def test_pdo_layout_packs_like_cia301():
    od = canopen.import_od(str(DEFAULT_EDS), 1)
    layout = PdoLayout([(0x6041, 0, 16), (0x6064, 0, 32)], od)
    data = layout.pack([0x1237, -5])
    assert data == struct.pack("<Hi", 0x1237, -5) and layout.unpack(data) == (0x1237, -5)
    assert split_mapping_entry(mapping_entry(0x606C, 0, 32)) == (0x606C, 0, 32)
    with pytest.raises(ValueError, match=r"0x6064:00 .* mapped with 16 bits"):
        PdoLayout([(0x6064, 0, 16)], od)
    with pytest.raises(ValueError, match=r"0x5FFF:00 is not in the object dictionary"):
        PdoLayout([(0x5FFF, 0, 8)], od)
    with pytest.raises(ValueError, match="exceeds the 8 bytes"):
        PdoLayout([(0x6064, 0, 32), (0x606C, 0, 32), (0x6041, 0, 16)], od)


def test_emulator_options_split_into_emulator_and_plant():
    emu, plant = parse_options("fault_at=0.5; fault_code=0x4310, seed=3; delay=false")
    assert emu == {"fault_at": 0.5, "fault_code": 0x4310} and plant == {"seed": 3, "delay": False}
    with pytest.raises(ValueError, match="expected NAME=VALUE"):
        parse_options("fault_at")
    with pytest.raises(ValueError, match="unknown override"):
        EmulatorConfig(plant={"J_stanse": 1.0}).validate()


# ============================================================================================
# transport: udp_multicast confined to loopback
# ============================================================================================

def test_loopback_multicast_delivers_to_peers_only():
    channel = f"239.74.163.2:{_port()}"
    a, b = open_bus("udp_multicast", channel), open_bus("udp_multicast", channel)
    try:
        assert isinstance(a, LoopbackMulticastBus) and "loopback only" in a.channel_info
        a.send(can.Message(arbitration_id=0x181, data=b"\x01\x02\x03", is_extended_id=False))
        got = b.recv(2.0)
        assert got is not None and got.arbitration_id == 0x181 and bytes(got.data) == b"\x01\x02\x03"
        assert a.recv(0.05) is None  # its own frame does not come back
        # the sockets are bound to the loopback interface only
        assert a._tx.getsockname()[0] == "127.0.0.1"
        ttl = a._tx.getsockopt(__import__("socket").IPPROTO_IP, __import__("socket").IP_MULTICAST_TTL)
        assert ttl == 0
    finally:
        a.shutdown()
        b.shutdown()


@pytest.mark.parametrize("channel, message", [
    ("10.0.0.1", "is not a multicast address"), ("ff15::1", "expected an IPv4 multicast group"),
    ("239.1.1.1:x", "is not an integer"), ("239.1.1.1:70000", "outside 1..65535"),
])
def test_multicast_channel_is_checked(channel, message):
    with pytest.raises(ValueError, match=message):
        parse_multicast_channel(channel)


# ============================================================================================
# emulated drive + client, lock-step on python-can's virtual bus
# ============================================================================================

def _adapter(**kw) -> DriveAdapter:
    drive = kw.pop("drive", {})
    emulator = kw.pop("emulator", {})
    a = DriveAdapter(AdapterConfig(drive=DriveConfig(**drive), emulator=EmulatorConfig(**emulator), **kw))
    a.connect()
    a.enable()
    return a


def _closed_loop(adapter, setup):
    """The in-process loop of gacpp.cosim.inprocess with the plant replaced by the drive."""
    ctrl, pattern = GacppController(setup.controller), GaitPattern(setup.gait)
    theta = adapter.sample().theta
    n = setup.n_steps
    out = {k: np.empty(n) for k in ("theta", "tau", "omega", "tau_applied")}
    for k in range(n):
        t = k * setup.Ts
        ref, stance = pattern.reference(t)
        tau = ctrl.step(ref, theta, stance, pattern.reference(t + 2 * setup.Ts)[0])  # the preview, as in-process
        out["theta"][k], out["tau"][k] = theta, tau
        s = adapter.step(t, setup.Ts, tau, stance, False)
        assert not [e for e in adapter.events if e[0] != "info"], adapter.events
        theta = s.theta
        out["omega"][k], out["tau_applied"][k] = s.omega, s.tau_applied
    return out


def _plant_overrides(setup) -> dict:
    return {f: getattr(setup.plant, f) for f in ("actuator", "compliance", "quantization", "delay", "variation",
                                                 "disturbance", "seed", "encoder_counts")}


def test_lockstep_loop_equals_inprocess_simulation_count_for_count():
    setup = make_setup("gacpp", "walkon", 2.0)
    ref = simulate_inprocess(setup).data
    a = _adapter(emulator={"scenario": "walkon", "plant": _plant_overrides(setup)})
    try:
        out = _closed_loop(a, setup)
    finally:
        a.shutdown()
    # the 14-bit plant encoder is a divisor of the drive's 2**19 increments: the same counts
    assert np.array_equal(out["theta"], ref["theta"])
    assert np.array_equal(out["tau"], ref["tau"])
    # velocity and torque come back through the drive's units
    assert np.max(np.abs(out["omega"][:-1] - ref["omega"][1:])) <= 0.5 * RES
    assert np.max(np.abs(out["tau_applied"][:-1] - ref["tau_applied"][1:])) <= 0.5 * 4.0e-3 + 1e-12


def test_permille_torque_quantises_within_a_drive_increment_on_the_ideal_plant():
    """A real drive gets 0x6071 only (per mille of 4 N m here): the loop then differs from the CAN-free
    one by what that quantisation does to the plant."""
    sets = ["plant.quantization=true", "plant.encoder_counts=524288"]  # the plant's encoder = the drive's
    setup = make_setup("gacpp", "ideal", 2.0, sets)
    ref = simulate_inprocess(setup).data
    a = _adapter(drive={"fine_torque": False}, emulator={"scenario": "ideal", "plant": _plant_overrides(setup)})
    try:
        assert [cob for cob, _ in a.client._rpdos] == [0x201]  # RPDO 1 only: 0x2101 not mapped
        out = _closed_loop(a, setup)
    finally:
        a.shutdown()
    assert np.max(np.abs(out["tau"] - ref["tau"])) > 0  # the quantisation is there ...
    assert np.max(np.abs(out["theta"] - ref["theta"])) <= 16 * RES  # ... and stays within a few increments


def test_injected_fault_zeroes_torque_latches_and_resets_only_on_the_explicit_edge():
    a = _adapter(emulator={"scenario": "ideal", "fault_at": 0.02, "fault_code": 0x4310})
    try:
        samples = [a.step(k * 1e-3, 1e-3, 5.0, True, False) for k in range(20)]
        assert all(s.enabled and not s.fault for s in samples) and samples[-1].tau_applied == 5.0
        s = a.step(0.02, 1e-3, 5.0, True, False)
        assert s.fault and not s.enabled and s.error_code == 0x4310 and s.state == S.FAULT
        assert s.tau_applied == 0.0
        assert [lvl for lvl, _ in a.events] == ["error"] and "0x4310 (excess temperature" in a.events[0][1]
        assert a.emulator.plant.tau_command == 0.0  # no torque reached the plant in the faulted step
        # the fault stays: no automatic reset, nothing reported again, no torque
        for k in range(21, 60):
            s = a.step(k * 1e-3, 1e-3, 5.0, True, False)
            assert s.fault and s.tau_applied == 0.0 and not a.events
        # the rising edge at k = 60 resets the fault; the drive is re-enabled over the next cycles
        states = []
        for k in range(60, 70):
            s = a.step(k * 1e-3, 1e-3, 5.0, True, fault_reset=True)
            states.append(s.state)
        assert not s.fault and s.enabled and s.error_code == 0 and s.tau_applied == 5.0
        assert states[:4] == [S.SWITCH_ON_DISABLED, S.READY_TO_SWITCH_ON, S.SWITCHED_ON, S.OPERATION_ENABLED]
    finally:
        a.shutdown()


def test_emcy_alone_is_a_fault():
    a = _adapter(emulator={"scenario": "ideal"})
    try:
        a.step(0.0, 1e-3, 1.0, True, False)
        a.emulator.node.emcy.send(0x3210, 0x05)  # an EMCY without a statusword fault
        assert _eventually(lambda: len(a.client._emcy) > 0)
        s = a.step(1e-3, 1e-3, 1.0, True, False)
        assert s.fault and s.error_code == 0x3210 and "EMCY" in a.events[0][1]
        assert a.step(2e-3, 1e-3, 1.0, True, False).tau_applied == 0.0
    finally:
        a.shutdown()


def test_silent_drive_holds_values_then_is_an_error():
    a = _adapter(drive={"tpdo_timeout": 0.005, "allowed_misses": 2},
                 emulator={"scenario": "ideal", "silent_at": 0.01, "silent_cycles": 5})
    try:
        for k in range(10):
            last = a.step(k * 1e-3, 1e-3, 2.0, True, False)
        levels = []
        for k in range(10, 15):
            s = a.step(k * 1e-3, 1e-3, 2.0, True, False)
            levels.append([lvl for lvl, _ in a.events])
            assert not s.comm_ok and s.theta == last.theta and s.omega == last.omega  # held
        assert levels == [["warning"], ["warning"], ["error"], [], []]
        s = a.step(0.015, 1e-3, 2.0, True, False)  # talks again: values fresh, but still latched
        assert s.comm_ok and not s.enabled and s.theta != last.theta
        assert a.emulator.plant.tau_command == 0.0  # shutdown was sent: no torque in the plant
        for k in range(16, 22):
            s = a.step(k * 1e-3, 1e-3, 2.0, True, fault_reset=True)
        assert s.enabled and s.comm_ok and s.tau_applied == 2.0
    finally:
        a.shutdown()


def test_missing_drive_names_node_and_channel():
    c = Cia402Drive(DriveConfig(channel="nobody-home", node_id=9, boot_timeout=0.1, sdo_timeout=0.05))
    t0 = time.perf_counter()
    with pytest.raises(DriveNotFoundError, match=r"no CANopen drive answered as node 9 on interface 'virtual' "
                                                 r"channel 'nobody-home'"):
        c.connect()
    assert time.perf_counter() - t0 < 1.0
    with pytest.raises(DriveNotFoundError, match=r"node 3 on interface 'socketcan' channel 'can77'.*cannot be opened"):
        Cia402Drive(DriveConfig(interface="socketcan", channel="can77", node_id=3)).connect()


def test_drive_that_is_not_cst_capable_is_refused(tmp_path):
    eds = tmp_path / "no_cst.eds"
    text = DEFAULT_EDS.read_text()
    eds.write_text(text.replace("DefaultValue=0x00000200", "DefaultValue=0x00000001"))
    channel = "no-cst"
    emu = EmulatedDrive(open_bus("virtual", channel), 4, eds).start()
    try:
        with pytest.raises(DriveConfigError, match=r"node 4 .*0x6502 = 0x00000001 do not include cyclic synchronous"):
            Cia402Drive(DriveConfig(channel=channel, node_id=4)).connect()
    finally:
        emu.close()


def test_drive_in_fault_at_start_needs_an_explicit_reset():
    bus = open_bus("virtual", "faulty-at-start")
    emu = EmulatedDrive(bus, 1, config=EmulatorConfig(scenario="ideal")).start()
    try:
        emu.inject_fault(0x7121)
        c = Cia402Drive(DriveConfig(channel="faulty-at-start"))
        c.connect()
        with pytest.raises(DriveFaultError,
                           match=r"in fault 0x7121 \(motor blocked\).*never resets a fault on its own"):
            c.enable()
        assert emu.state is S.FAULT  # untouched
        c.enable(fault_reset=True)
        assert emu.state is S.OPERATION_ENABLED
        c.disable()
        assert emu.state is S.READY_TO_SWITCH_ON  # shut down (confirmed by SDO) ...
        assert _eventually(lambda: emu.nmt_state == 127)  # ... and pre-operational
        c.close()
    finally:
        emu.close()


def test_emulator_state_restores_bit_for_bit():
    a = _adapter(emulator={"scenario": "walkon", "plant": {"seed": 5}})
    try:
        for k in range(200):
            a.step(k * 1e-3, 1e-3, 20.0 * math.sin(k * 0.01), k % 300 < 150, False)
        memory = a.memory()
        first = [a.step(k * 1e-3, 1e-3, 15.0, True, False).theta for k in range(200, 400)]
        a.restore(memory)
        again = [a.step(k * 1e-3, 1e-3, 15.0, True, False).theta for k in range(200, 400)]
        assert first == again
    finally:
        a.shutdown()


def test_watchdog_applies_abort_connection_when_the_master_stalls():
    bus = open_bus("virtual", "watched")
    emu = EmulatedDrive(bus, 1, config=EmulatorConfig(scenario="ideal", watchdog=True)).start()
    try:
        c = Cia402Drive(DriveConfig(channel="watched"))
        c.connect()
        assert any("no watchdog of the master" in text for _, text in c.events)
        c.node.sdo.download(P.RPDO_COMM, 5, struct.pack("<H", 20))  # RPDO event timer 20 ms
        c.enable()
        for k in range(5):
            c.cycle(1.0, True)
        time.sleep(0.2)  # the master stalls
        assert emu.state is S.FAULT and emu._error_code == 0x8250
        s = c.cycle(1.0, True)
        assert s.fault and s.error_code == 0x8250 and s.tau_applied == 0.0
        c.disable()
        c.close()
    finally:
        emu.close()


def test_wallclock_pacing_sends_the_syncs_on_the_grid():
    a = _adapter(emulator={"scenario": "ideal"}, pacing="wallclock")
    try:
        a.client.timings = []
        t0 = time.perf_counter()
        for k in range(100):
            a.step(k * 1e-3, 1e-3, 0.0, True, False)
        wall = time.perf_counter() - t0
        syncs = np.array([t_sync for _, t_sync, _ in a.client.timings])
    finally:
        a.shutdown()
    assert 0.099 <= wall < 0.5
    intervals = np.diff(syncs)
    assert 0.97e-3 <= np.median(intervals) <= 1.05e-3  # one SYNC per millisecond of the wall clock ...
    assert syncs[-1] - syncs[0] >= 99e-3 - 1e-4  # ... never faster (a late cycle shifts the grid)


def test_two_adapters_in_one_process_do_not_hear_each_other():
    a = _adapter(emulator={"scenario": "ideal"})
    b = _adapter(emulator={"scenario": "ideal"})
    try:
        for k in range(50):
            sa = a.step(k * 1e-3, 1e-3, 10.0, False, False)  # swing: gravity is small
            sb = b.step(k * 1e-3, 1e-3, -10.0, False, False)
        assert sa.theta > 0.0873 > sb.theta
        assert a.emulator.sync_count == b.emulator.sync_count == 50
    finally:
        a.shutdown()
        b.shutdown()


# ============================================================================================
# the command line (as a user calls it)
# ============================================================================================

def _emulator_process(*args):
    cmd = [sys.executable, "-m", "gacpp.drive", "drive-emulator", *args]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    if "ready" not in line:
        proc.kill()
        raise AssertionError(f"the emulator did not start: {line!r} {proc.stderr.read()!r}")
    return proc, line


def _stop(proc) -> tuple[int, str, str]:
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=10)
    return proc.returncode, out, err


def test_cli_emulator_bad_arguments_give_one_line():
    out = subprocess.run([sys.executable, "-m", "gacpp.drive", "drive-emulator", "--channel", "10.1.1.1"], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and out.stderr.strip().count("\n") == 0
    assert "drive-emulator: error: udp_multicast channel '10.1.1.1'" in out.stderr
    help_text = subprocess.run([sys.executable, "-m", "gacpp.drive", "drive-emulator", "--help"], cwd=ROOT,
                               capture_output=True, text=True, timeout=60).stdout
    assert "examples:" in help_text and "--fault-at" in help_text


def test_cli_emulator_serves_a_client_in_another_process():
    channel = f"239.74.163.2:{_port()}"
    proc, line = _emulator_process("--channel", channel, "--scenario", "ideal", "--node-id", "6")
    try:
        assert "node 6 ready on udp_multicast" in line and "(loopback only)" in line
        a = DriveAdapter(AdapterConfig(emulate=False, pacing="lockstep",
                                       drive=DriveConfig(interface="udp_multicast", channel=channel, node_id=6,
                                                         tpdo_timeout=1.0)))
        a.connect()
        a.enable()
        for k in range(100):
            s = a.step(k * 1e-3, 1e-3, 3.0, True, False)
        assert s.comm_ok and s.enabled and s.tau_applied == 3.0
        a.shutdown()
    finally:
        code, out, err = _stop(proc)
    assert code == 0, err
    assert "100 SYNCs, plant time 0.100000 s, state 'ready_to_switch_on'" in out
