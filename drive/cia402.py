"""CANopen master for one CiA 402 drive in cyclic synchronous torque mode.

:class:`Cia402Drive` is the client logic of the ``CanopenDrive`` FMU, usable on its own:

1. :meth:`~Cia402Drive.connect`: open the bus, NMT *reset communication* (listening for the
   boot-up first), then by SDO: device type 0x1000 must be a CiA 402 device, 0x6502 must offer
   cyclic synchronous torque, the rated torque 0x6076 is read, the maximum torque 0x6072, the
   cycle period 0x1006 and the interpolation period 0x60C2 are written; the PDOs are mapped
   (RPDO 1: controlword, target torque and, if the dictionary has it, the load phase 0x2100;
   RPDO 2: the fine target torque 0x2101 if the dictionary has it (the emulated drive);
   TPDO 1: statusword, position; TPDO 2: velocity, torque, error code; all synchronous, every SYNC;
   every other PDO disabled); mode of operation 10.  No boot-up and no SDO answer raises
   :class:`DriveNotFoundError` naming node, interface and channel.
2. :meth:`~Cia402Drive.enable`: the power state machine by SDO (shutdown, switch on, enable
   operation), then NMT start.  A drive found in fault is reset only if asked explicitly.
3. :meth:`~Cia402Drive.cycle` once per communication step: RPDO (controlword, torque clamped to
   the maximum and converted to per mille of the rated torque, load phase), SYNC, then the TPDOs
   of that SYNC, scaled to SI.  Safety logic, latched until an explicit fault reset (rising edge
   of ``fault_reset``): a drive fault (statusword, or any EMCY with an error code), a drive
   that leaves 'operation enabled' on its own, and more than ``allowed_misses`` cycles in a row
   without the TPDOs each zero the torque command and send *shutdown*.  A cycle without its TPDOs
   holds the last values and reports ``comm_ok = False``.  The fault reset sends the fault-reset
   command and then re-enables the drive over the following cycles (torque zero until it is
   back in 'operation enabled').
4. :meth:`~Cia402Drive.disable`: target torque 0 and *shutdown* by SDO, NMT pre-operational;
   :meth:`~Cia402Drive.close` releases the bus.

Over 600 lines: one cohesive class, the master's side of one drive (connection, PDO mapping,
power state machine, the cycle and its safety logic share the drive's state), with its small
configuration and sample types; splitting it would scatter one protocol over several files.
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import math
import struct
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional, Union

import can
import canopen
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from gacpp.core.paper import TAU_MAX
from gacpp.errors import DriveConfigError, DriveError, DriveFaultError, DriveNotFoundError

from . import profile as P
from .od import DEFAULT_EDS, has_entry
from .pdo import PdoLayout
from .transport import open_bus

__all__ = ["DriveConfig", "Cia402Drive", "Sample", "DriveError", "DriveNotFoundError", "DriveConfigError",
           "DriveFaultError", "DEFAULT_RESOLUTION"]

logger = logging.getLogger(__name__)

S = P.DriveState
DEFAULT_RESOLUTION = 2.0 * math.pi / (1 << 19)
"""rad per increment of the emulated drive (0x608F = 524288 increments per revolution)."""

_INT16 = (1 << 15) - 1
_FAULTS = (S.FAULT, S.FAULT_REACTION_ACTIVE)
_STATE_TIMEOUT = 0.5   # s for one transition of the state machine by SDO
_NOTIFIER_CYCLE = 0.02  # s: the receive thread's poll period (how long stopping it may take)
_MAX_PATIENCE = 10.0    # s: the longest wait for the TPDOs of a lock-step emulated drive


@dataclass
class DriveConfig:
    """Connection and scaling of one drive.

    Parameters
    ----------
    interface, channel, bitrate
        python-can interface (``socketcan``, ``pcan``, ``kvaser``, ``virtual``, ``udp_multicast``
        (loopback only), ...), its channel and the CAN bit rate (bit/s; ignored by virtual buses).
    node_id
        CANopen node id of the drive, 1..127.
    object_dictionary
        EDS/DCF of the drive; None: the emulated knee drive's EDS.
    sync_period
        Communication cycle (s): written to 0x1006 and 0x60C2; the SYNC period.
    position_resolution, velocity_resolution
        rad per position unit of 0x6064, rad/s per velocity unit of 0x606C (at the joint).
    rated_torque
        Joint torque (N m) of 1000 per mille of 0x6071/0x6077; 0: the drive's 0x6076 (mN m).
    max_torque
        Torque limit (N m): commands are clamped to it, and 0x6072 is set to it.
    tpdo_timeout
        Wait for a SYNC's TPDOs (s) before the cycle counts as missed.
    allowed_misses
        Missed cycles in a row that are tolerated (values held); one more is an error.
    boot_timeout, sdo_timeout
        Wait for the boot-up after the NMT reset, and for each SDO answer (s).
    check_watchdog
        Warn at connect when the drive has neither an RPDO event timer nor a heartbeat consumer.
    fine_torque
        Also send the torque unquantised, as REAL64 in N m by RPDO 2, when the dictionary has the
        emulated drive's object 0x2101 (real drives do not; they get 0x6071 only).
    """

    interface: str = "virtual"
    channel: str = "gacpp-drive"
    bitrate: int = 1_000_000
    node_id: int = 1
    object_dictionary: Union[str, Path, None] = None
    sync_period: float = 1e-3
    position_resolution: float = DEFAULT_RESOLUTION
    velocity_resolution: float = DEFAULT_RESOLUTION
    rated_torque: float = 0.0
    max_torque: float = TAU_MAX  # the WalkON Suit's knee limit (the paper's 115 N m)
    tpdo_timeout: float = 0.05
    allowed_misses: int = 3
    boot_timeout: float = 1.0
    sdo_timeout: float = 0.3
    check_watchdog: bool = True
    fine_torque: bool = True

    def where(self) -> str:
        """``node 1 on interface 'virtual' channel 'gacpp-drive'`` (for messages)."""
        return f"node {self.node_id} on interface {self.interface!r} channel {self.channel!r}"

    def validate(self) -> None:
        """ValueError naming the field and value."""
        if not 1 <= int(self.node_id) <= 127:
            raise ValueError(f"node_id = {self.node_id!r}: expected a CANopen node id 1..127")
        for name in ("sync_period", "tpdo_timeout", "boot_timeout", "sdo_timeout", "max_torque"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} = {v!r}: expected a finite value > 0")
        for name in ("position_resolution", "velocity_resolution"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v != 0):
                raise ValueError(f"{name} = {v!r}: expected a finite, non-zero resolution")
        if not (math.isfinite(self.rated_torque) and self.rated_torque >= 0):
            raise ValueError(f"rated_torque = {self.rated_torque!r}: expected >= 0 N m (0 = the drive's 0x6076)")
        if int(self.allowed_misses) < 0:
            raise ValueError(f"allowed_misses = {self.allowed_misses!r}: expected >= 0")
        if int(self.bitrate) <= 0:
            raise ValueError(f"bitrate = {self.bitrate!r}: expected > 0 bit/s")
        if not 1e-4 <= self.sync_period <= 4294.0:
            raise ValueError(f"sync_period = {self.sync_period!r}: expected 1e-4 .. 4294 s (0x1006 is in microseconds)")
        od = self.object_dictionary
        if od is not None and str(od) and not Path(od).is_file():
            raise ValueError(f"object_dictionary = {str(od)!r}: no such EDS/DCF file")


@dataclass
class Sample:
    """The drive's values after one cycle, in SI units."""

    theta: float = 0.0         # rad
    omega: float = 0.0         # rad/s
    tau_applied: float = 0.0   # N m
    statusword: int = 0
    state: int = int(S.UNKNOWN)
    error_code: int = 0
    comm_ok: bool = False
    fault: bool = False
    enabled: bool = False
    misses: int = 0


class Cia402Drive:
    """Master of one CiA 402 drive (see the module docstring).

    ``events`` holds ``(level, message)`` pairs (level ``"error"``, ``"warning"`` or ``"info"``)
    of the last call to :meth:`connect`, :meth:`enable`, :meth:`cycle` or :meth:`disable`; an
    ``"error"`` is the cycle in which a latched safety condition began.
    """

    def __init__(self, config: DriveConfig, *, bus: Optional[can.BusABC] = None) -> None:
        config.validate()
        self.config = dataclasses.replace(config)
        self._given_bus = bus
        self.network: Optional[canopen.Network] = None
        self.node: Optional[canopen.RemoteNode] = None
        self.events: list[tuple[str, str]] = []
        self.rated_torque = float(config.rated_torque)  # N m per 1000 per mille (set by connect)
        self.timings: Optional[list] = None             # set to [] to record (t_rpdo, t_sync, t_tpdo)
        self._emcy: collections.deque = collections.deque()
        self._rx: dict[int, bytes] = {}
        self._got: set = set()
        self._event = threading.Event()
        self._tpdos: list[tuple[int, PdoLayout]] = []
        self._rpdos: list[tuple[int, PdoLayout]] = []
        self._sync_cob = 0x80
        self._connected = False
        self._operational = False
        self._reset_memory()

    # ------------------------------------------------------------------ memory
    def _reset_memory(self) -> None:
        self._sw = 0
        self._pos = 0
        self._vel = 0
        self._tq = 0
        self._err = 0
        self._cw = P.CW_SHUTDOWN
        self._prev_reset = False
        self._fault = False
        self._fault_code = 0
        self._stopped = False
        self._comm_lost = False
        self._reenable = False
        self._resetting = False
        self._misses = 0
        self._comm_ok = False

    _MEMORY = ("_sw", "_pos", "_vel", "_tq", "_err", "_cw", "_prev_reset", "_fault", "_fault_code", "_stopped",
               "_comm_lost", "_reenable", "_resetting", "_misses", "_comm_ok")

    def memory(self) -> dict:
        """Plain data of the cyclic logic (last values, latches, counters)."""
        return {name[1:]: getattr(self, name) for name in self._MEMORY}

    def restore(self, memory: dict) -> None:
        for name in self._MEMORY:
            setattr(self, name, type(getattr(self, name))(memory[name[1:]]))

    # ------------------------------------------------------------------ helpers
    def _where(self) -> str:
        return self.config.where()

    def _sdo_read(self, index: int, sub: int, fmt: str) -> int:
        try:
            data = self.node.sdo.upload(index, sub)
        except SdoAbortedError as exc:
            raise DriveConfigError(f"drive {self._where()}: reading 0x{index:04X}:{sub:02X} was refused "
                                   f"({exc})") from None
        except SdoCommunicationError as exc:
            raise DriveNotFoundError(f"drive {self._where()}: no SDO answer for 0x{index:04X}:{sub:02X} "
                                     f"within {self.config.sdo_timeout} s ({exc})") from None
        size = struct.calcsize(fmt)
        return struct.unpack("<" + fmt, bytes(data[:size]).ljust(size, b"\0"))[0]

    def _sdo_write(self, index: int, sub: int, fmt: str, value: int) -> None:
        try:
            self.node.sdo.download(index, sub, struct.pack("<" + fmt, value))
        except SdoAbortedError as exc:
            raise DriveConfigError(f"drive {self._where()}: writing {value} to 0x{index:04X}:{sub:02X} was refused "
                                   f"({exc})") from None
        except SdoCommunicationError as exc:
            raise DriveNotFoundError(f"drive {self._where()}: no SDO answer for 0x{index:04X}:{sub:02X} "
                                     f"within {self.config.sdo_timeout} s ({exc})") from None

    def _has(self, index: int, sub: int = 0) -> bool:
        return has_entry(self.node.object_dictionary, index, sub)

    def _state(self) -> P.DriveState:
        self._sw = self._sdo_read(P.STATUSWORD, 0, "H")
        return P.decode_state(self._sw)

    # ------------------------------------------------------------------ connect
    def connect(self) -> None:
        """Bus, NMT reset communication, SDO checks, PDO mapping, CST mode (see module docstring)."""
        if self._connected:
            return
        self.events = []
        cfg = self.config
        od = cfg.object_dictionary if cfg.object_dictionary not in (None, "") else DEFAULT_EDS
        try:
            bus = self._given_bus if self._given_bus is not None else open_bus(cfg.interface, cfg.channel, cfg.bitrate)
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            raise DriveNotFoundError(f"drive {self._where()}: the CAN interface cannot be opened: {exc}") from None
        network = canopen.Network(bus)
        network.NOTIFIER_CYCLE = _NOTIFIER_CYCLE  # close() then returns within this time
        try:
            node = canopen.RemoteNode(int(cfg.node_id), str(od))
        except Exception as exc:
            bus.shutdown()
            raise DriveConfigError(f"drive {self._where()}: object dictionary {str(od)!r} cannot be read: "
                                   f"{exc}") from None
        network.add_node(node)
        node.sdo.RESPONSE_TIMEOUT = float(cfg.sdo_timeout)
        self.network, self.node = network, node
        try:
            network.connect()
            self._connect_node()
        except BaseException:
            self.close()
            raise
        self._connected = True

    def _connect_node(self) -> None:
        """Reset the node's communication, check that it is a CiA 402 drive with cyclic synchronous
        torque, configure its torque limit, timing and PDOs, and enter that mode."""
        self._await_boot()
        self.node.emcy.add_callback(self._on_emcy)
        self._check_profile()
        self._set_torque_limit()
        self._set_timing()
        self._map_pdos()
        self._enter_cst()
        self._check_scaling()
        if self.config.check_watchdog:
            self._check_watchdog()
        self._state()
        self._read_actual()
        self._comm_ok = True  # the drive answers

    def _await_boot(self) -> None:
        """NMT reset communication and wait for the boot-up; without one, an SDO answer will do (with a warning)."""
        cfg, node, network = self.config, self.node, self.network
        booted = threading.Event()

        def on_boot(can_id, data, timestamp):
            if len(data) >= 1 and data[0] == 0:
                booted.set()

        network.subscribe(0x700 + node.id, on_boot)  # listen before the reset: a fast drive boots at once
        node.nmt.send_command(P.NMT_RESET_COMMUNICATION)
        ok = booted.wait(cfg.boot_timeout)
        network.unsubscribe(0x700 + node.id, on_boot)
        if not ok:
            try:
                node.sdo.upload(P.DEVICE_TYPE, 0)
            except (SdoCommunicationError, SdoAbortedError):
                raise DriveNotFoundError(
                    f"no CANopen drive answered as {self._where()}: no boot-up within {cfg.boot_timeout} s after "
                    f"NMT reset communication and no SDO answer for 0x1000") from None
            self.events.append(("warning", f"drive {self._where()} sent no boot-up after NMT reset communication"))

    def _check_profile(self) -> None:
        """The device type is CiA 402, and its supported modes include cyclic synchronous torque."""
        device = self._sdo_read(P.DEVICE_TYPE, 0, "I")
        if device & 0xFFFF != P.CIA402_PROFILE:
            raise DriveConfigError(f"drive {self._where()}: device type 0x{device:08X} is not a CiA 402 drive "
                                   f"(profile {device & 0xFFFF}, expected 402)")
        modes = self._sdo_read(P.SUPPORTED_MODES, 0, "I")
        if not modes & P.SUPPORTED_CST:
            raise DriveConfigError(f"drive {self._where()}: supported drive modes 0x6502 = 0x{modes:08X} do not "
                                   "include cyclic synchronous torque (bit 9)")

    def _set_torque_limit(self) -> None:
        """The rated torque (the parameter, else 0x6076) and max_torque written to 0x6072 in per mille of it."""
        cfg = self.config
        rated_mnm = self._sdo_read(P.RATED_TORQUE, 0, "I")
        if cfg.rated_torque > 0:
            self.rated_torque = float(cfg.rated_torque)
        elif rated_mnm > 0:
            self.rated_torque = rated_mnm / 1000.0
        else:
            raise DriveConfigError(f"drive {self._where()}: the rated torque 0x6076 is 0; set the parameter "
                                   "rated_torque")
        permille = round(cfg.max_torque * 1000.0 / self.rated_torque)
        if not 1 <= permille <= 0xFFFF:
            raise DriveConfigError(f"drive {self._where()}: max_torque = {cfg.max_torque} N m is {permille} per mille "
                                   f"of the rated torque {self.rated_torque} N m, outside 0x6072's range 1..65535")
        if permille > _INT16:
            self.events.append(("warning", f"max_torque {cfg.max_torque} N m exceeds the target torque range "
                                           f"+-{_INT16 * self.rated_torque / 1000:.3f} N m of 0x6071"))
        self._sdo_write(P.MAX_TORQUE, 0, "H", permille)

    def _set_timing(self) -> None:
        """The SYNC period as the cycle and interpolation periods (where the drive has them), and the SYNC's COB-ID."""
        cfg = self.config
        self._write_optional(P.CYCLE_PERIOD, 0, "I", round(cfg.sync_period * 1e6))
        value, exponent = _interpolation_period(cfg.sync_period)
        if self._has(P.INTERPOLATION_PERIOD, 1) and self._has(P.INTERPOLATION_PERIOD, 2):
            self._write_optional(P.INTERPOLATION_PERIOD, 1, "B", value)
            self._write_optional(P.INTERPOLATION_PERIOD, 2, "b", exponent)
        if self._has(P.COB_ID_SYNC):
            self._sync_cob = self._sdo_read(P.COB_ID_SYNC, 0, "I") & 0x7FF

    def _enter_cst(self) -> None:
        """0x6060 = cyclic synchronous torque, and wait until 0x6061 shows it."""
        self._sdo_write(P.MODES_OF_OPERATION, 0, "b", P.MODE_CST)
        deadline = time.monotonic() + _STATE_TIMEOUT
        while self._sdo_read(P.MODES_DISPLAY, 0, "b") != P.MODE_CST:
            if time.monotonic() > deadline:
                raise DriveConfigError(f"drive {self._where()}: modes of operation display 0x6061 does not show 10 "
                                       "(cyclic synchronous torque) after 0x6060 = 10")
            time.sleep(0.005)

    def _write_optional(self, index: int, sub: int, fmt: str, value: int) -> None:
        if not self._has(index, sub):
            return
        try:
            self._sdo_write(index, sub, fmt, value)
        except DriveConfigError as exc:
            self.events.append(("warning", str(exc)))

    def _map_pdos(self) -> None:
        node = self.node
        od = node.object_dictionary
        self._rpdos = []
        rpdo_vars = [(P.CONTROLWORD, 0), (P.TARGET_TORQUE, 0)]
        if self._has(P.LOAD_PHASE):
            rpdo_vars.append((P.LOAD_PHASE, 0))
        plan = {("r", 1): rpdo_vars,
                **({("r", 2): [(P.FINE_TORQUE, 0)]} if self.config.fine_torque and self._has(P.FINE_TORQUE) else {}),
                ("t", 1): [(P.STATUSWORD, 0), (P.POSITION_ACTUAL, 0)],
                ("t", 2): [(P.VELOCITY_ACTUAL, 0), (P.TORQUE_ACTUAL, 0), (P.ERROR_CODE, 0)]}
        tpdos = []
        for kind, maps in (("r", node.rpdo), ("t", node.tpdo)):
            for n in sorted(maps.map):
                pdo = maps.map[n]
                wanted = plan.get((kind, n))
                try:
                    pdo.read()
                    if wanted is None:
                        if pdo.enabled:
                            pdo.enabled = False
                            pdo.save()
                        continue
                    pdo.clear()
                    for index, sub in wanted:
                        if index not in od:
                            raise DriveConfigError(f"drive {self._where()}: object 0x{index:04X} is not in the "
                                                   "object dictionary; it must be mapped into a PDO")
                        pdo.add_variable(index, sub)
                    pdo.trans_type = 1
                    pdo.enabled = True
                    pdo.save()
                except SdoAbortedError as exc:
                    raise DriveConfigError(f"drive {self._where()}: mapping {'R' if kind == 'r' else 'T'}PDO {n} was "
                                           f"refused ({exc})") from None
                except SdoCommunicationError as exc:
                    raise DriveNotFoundError(f"drive {self._where()}: no SDO answer while mapping the PDOs "
                                             f"({exc})") from None
                finally:
                    if pdo.cob_id is not None and pdo.cob_id in self.network.subscribers:
                        try:  # the cyclic data is handled below, not by canopen's PdoMap
                            self.network.unsubscribe(pdo.cob_id, pdo.on_message)
                        except (KeyError, ValueError):
                            pass
                layout = PdoLayout([(v.index, v.subindex, v.length) for v in pdo.map], od)
                if kind == "r":
                    self._rpdos.append((pdo.cob_id, layout))
                else:
                    tpdos.append((pdo.cob_id, layout))
        missing = [k for k in plan if k[0] == "t" and k[1] not in node.tpdo.map] + \
                  [k for k in plan if k[0] == "r" and k[1] not in node.rpdo.map]
        if missing or not self._rpdos:
            raise DriveConfigError(f"drive {self._where()}: the object dictionary lacks PDO(s) "
                                   f"{[f'{k[0].upper()}PDO{k[1]}' for k in missing]}")
        self._tpdos = tpdos
        for cob, _ in tpdos:
            self.network.subscribe(cob, self._on_tpdo)

    def _check_scaling(self) -> None:
        """Warn when 0x608F (and 0x6091) disagree with position_resolution."""
        if not (self._has(P.ENCODER_RESOLUTION, 1) and self._has(P.ENCODER_RESOLUTION, 2)):
            return
        try:
            incr = self._sdo_read(P.ENCODER_RESOLUTION, 1, "I")
            revs = self._sdo_read(P.ENCODER_RESOLUTION, 2, "I")
            motor, shaft = 1, 1
            if self._has(P.GEAR_RATIO, 1) and self._has(P.GEAR_RATIO, 2):
                motor = self._sdo_read(P.GEAR_RATIO, 1, "I")
                shaft = self._sdo_read(P.GEAR_RATIO, 2, "I")
        except DriveConfigError:
            return
        if not (incr and revs and motor and shaft):
            return
        expected = 2.0 * math.pi * revs * shaft / (incr * motor)
        if not math.isclose(abs(self.config.position_resolution), expected, rel_tol=1e-9):
            self.events.append(("warning", f"drive {self._where()}: position_resolution = "
                                           f"{self.config.position_resolution!r} rad, but 0x608F/0x6091 give "
                                           f"{expected!r} rad per increment at the joint"))

    def _check_watchdog(self) -> None:
        timer = heartbeat = 0
        if self._has(P.RPDO_COMM, 5):
            try:
                timer = self._sdo_read(P.RPDO_COMM, 5, "H")
            except DriveConfigError:
                pass
        if self._has(P.CONSUMER_HEARTBEAT, 1):
            try:
                heartbeat = self._sdo_read(P.CONSUMER_HEARTBEAT, 1, "I") & 0xFFFF
            except DriveConfigError:
                pass
        if not timer and not heartbeat:
            self.events.append(("warning", f"drive {self._where()} has no watchdog of the master (RPDO 1 event timer "
                                           "0x1400:05 and consumer heartbeat 0x1016 are 0): if this program stalls, "
                                           "the drive keeps the last torque; see drive/README.md"))

    def _read_actual(self) -> None:
        self._pos = self._sdo_read(P.POSITION_ACTUAL, 0, "i")
        self._vel = self._sdo_read(P.VELOCITY_ACTUAL, 0, "i")
        self._tq = self._sdo_read(P.TORQUE_ACTUAL, 0, "h")
        self._err = self._sdo_read(P.ERROR_CODE, 0, "H")

    # ------------------------------------------------------------------ enable
    def enable(self, fault_reset: bool = False) -> None:
        """Power state machine to 'operation enabled' by SDO, then NMT start.

        Raises
        ------
        DriveFaultError
            The drive is in fault and ``fault_reset`` is false (the adapter never resets a fault
            on its own).
        DriveConfigError
            The drive does not reach 'operation enabled'.
        """
        self.events = []
        st = self._state()
        if st in _FAULTS:
            code = self._sdo_read(P.ERROR_CODE, 0, "H")
            if not fault_reset:
                raise DriveFaultError(f"drive {self._where()} is in fault {P.describe_error(code)}; the adapter never "
                                      "resets a fault on its own: remove the cause and set fault_reset = true to "
                                      "reset it at the start")
            self.events.append(("info", f"explicit fault reset of {P.describe_error(code)} at the start"))
            self._sdo_write(P.CONTROLWORD, 0, "H", P.CW_DISABLE_VOLTAGE)
            self._sdo_write(P.CONTROLWORD, 0, "H", P.CW_FAULT_RESET)
        self._sdo_write(P.TARGET_TORQUE, 0, "h", 0)
        deadline = time.monotonic() + 4 * _STATE_TIMEOUT
        while True:
            st = self._state()
            if st is S.OPERATION_ENABLED:
                break
            if time.monotonic() > deadline:
                raise DriveConfigError(f"drive {self._where()} did not reach 'operation enabled' (stays in "
                                       f"'{st.name.lower()}', statusword 0x{self._sw:04X})")
            cw = P.next_controlword(st)
            if cw is None or st in _FAULTS:
                time.sleep(0.005)
                continue
            self._sdo_write(P.CONTROLWORD, 0, "H", cw)
            self._cw = cw
        self._cw = P.CW_ENABLE_OPERATION
        self._prev_reset = bool(fault_reset)
        self._fault = self._stopped = self._comm_lost = self._reenable = self._resetting = False
        self._fault_code = 0
        self._misses = 0
        self._comm_ok = True
        self._emcy.clear()
        self._read_actual()
        self.node.nmt.send_command(P.NMT_START)
        self._operational = True

    # ------------------------------------------------------------------ cyclic exchange
    def _on_tpdo(self, can_id: int, data, timestamp: float) -> None:
        self._rx[can_id] = bytes(data)
        got = self._got
        got.add(can_id)
        if len(got) >= len(self._tpdos):
            self._event.set()

    def _on_emcy(self, entry) -> None:
        self._emcy.append(int(entry.code))

    def quantize(self, tau: float) -> int:
        """Target torque 0x6071 (per mille of the rated torque) for a torque in N m, clamped."""
        limit = self.config.max_torque
        t = limit if tau > limit else -limit if tau < -limit else tau
        n = round(t * 1000.0 / self.rated_torque)
        return _INT16 if n > _INT16 else -_INT16 if n < -_INT16 else n

    def sample(self) -> Sample:
        """The current values (last received, or read at connect) in SI units."""
        cfg = self.config
        st = P.decode_state(self._sw)
        err = self._err or (self._fault_code if self._fault else 0)
        return Sample(theta=self._pos * cfg.position_resolution, omega=self._vel * cfg.velocity_resolution,
                      tau_applied=self._tq * self.rated_torque / 1000.0, statusword=self._sw, state=int(st),
                      error_code=err, comm_ok=self._comm_ok, fault=self._fault, enabled=self._torque_allowed(st),
                      misses=self._misses)

    def _latched(self) -> bool:
        return self._fault or self._stopped or self._comm_lost

    def _torque_allowed(self, st: P.DriveState) -> bool:
        return st is S.OPERATION_ENABLED and not self._latched() and not self._reenable

    def cycle(self, tau: float, stance: bool = True, fault_reset: bool = False,
              deadline: Optional[float] = None, keep_waiting: Optional[Callable[[], bool]] = None) -> Sample:
        """One communication cycle: RPDO, (wait for ``deadline``, a ``time.perf_counter`` value), SYNC, TPDOs.

        Parameters
        ----------
        tau : float
            Joint torque command (N m), clamped to ``max_torque``; sent as zero while a safety
            condition is latched or the drive is not in 'operation enabled'.
        stance : bool
            Load phase, sent when the dictionary has 0x2100 (the emulated drive).
        fault_reset : bool
            Its rising edge is the explicit fault reset.
        keep_waiting : callable, optional
            Asked when ``tpdo_timeout`` has passed without the TPDOs: True waits another
            ``tpdo_timeout`` (up to 10 s in all).  An in-process emulated drive in lock-step says
            whether it still answers SYNCs, so that a stall of this machine is not a missed cycle.
        """
        if not self._operational:
            raise DriveError(f"drive {self._where()}: cycle() before enable()")
        ev = self.events = []
        st = P.decode_state(self._sw)
        self._cw = cw = self._controlword(st, fault_reset, ev)
        self._send_command(cw, tau, stance, st)
        t_rpdo = time.perf_counter()
        if deadline is not None:
            _wait_until(deadline)
        self._got = set()
        self._event.clear()
        t_sync = time.perf_counter()
        self.network.send_message(self._sync_cob, b"")
        received = self._event.wait(self.config.tpdo_timeout)
        if not received and keep_waiting is not None:
            give_up = time.monotonic() + _MAX_PATIENCE
            while not received and keep_waiting() and time.monotonic() < give_up:
                received = self._event.wait(self.config.tpdo_timeout)
        t_tpdo = time.perf_counter() if received else math.nan
        if self.timings is not None:
            self.timings.append((t_rpdo, t_sync, t_tpdo))
        emcy = []
        while self._emcy:
            code = self._emcy.popleft()
            if code & 0xFF00:
                emcy.append(code)
        if received:
            self._on_answer(emcy, ev)
        else:
            self._on_miss(emcy, ev)
        return self.sample()

    def _controlword(self, st: P.DriveState, fault_reset: bool, ev: list) -> int:
        """The controlword of this cycle: a rising edge of ``fault_reset`` clears the latches (and
        resets a drive fault); a latch shuts down; after a reset the CiA 402 path back to
        'operation enabled'."""
        edge = bool(fault_reset) and not self._prev_reset
        self._prev_reset = bool(fault_reset)
        if edge:
            self._stopped = False
            self._comm_lost = False
            self._reenable = True
            ev.append(("info", f"explicit fault reset of drive {self._where()}"))
            if st in _FAULTS:
                self._resetting = True
                return P.CW_FAULT_RESET
            self._fault = False
            self._fault_code = 0
        if self._latched():
            return P.CW_SHUTDOWN
        if self._reenable:
            cw = P.next_controlword(st)
            if cw is None:
                cw = P.CW_SHUTDOWN if st is S.QUICK_STOP_ACTIVE else self._cw & ~P.CW_FAULT_RESET
            return cw
        return P.CW_ENABLE_OPERATION

    def _send_command(self, cw: int, tau: float, stance: bool, st: P.DriveState) -> None:
        """The RPDOs: controlword, target torque (zero unless torque is allowed), load phase and fine torque."""
        allowed = self._torque_allowed(st)
        torque = self.quantize(tau) if allowed else 0
        fine = 0.0
        if allowed:
            limit = self.config.max_torque
            fine = limit if tau > limit else -limit if tau < -limit else float(tau)
        values = {P.CONTROLWORD: cw, P.TARGET_TORQUE: torque, P.LOAD_PHASE: 1 if stance else 0, P.FINE_TORQUE: fine}
        network = self.network
        for cob, layout in self._rpdos:
            network.send_message(cob, layout.pack([values[i] for i, _ in layout.keys]))

    def _on_answer(self, emcy: list[int], ev: list) -> None:
        """The TPDOs came: decode them, end a fault reset, and latch a fault (statusword or EMCY) or
        a drive that left 'operation enabled' on its own."""
        self._decode()
        self._misses = 0
        self._comm_ok = True
        st = P.decode_state(self._sw)
        if self._resetting:
            self._resetting = False
            if st in _FAULTS:
                ev.append(("error", f"drive {self._where()} is still in fault {P.describe_error(self._err)} after "
                                    "the fault reset"))
            else:
                self._fault = False
                self._fault_code = 0
        if st in _FAULTS or emcy:
            if not self._fault:
                self._fault = True
                self._fault_code = self._err or (emcy[-1] if emcy else 0)
                source = "EMCY" if emcy and st not in _FAULTS else "statusword"
                ev.append(("error", f"drive {self._where()}: fault {P.describe_error(self._fault_code)} "
                                    f"({source}, state '{st.name.lower()}'); torque set to zero; a rising edge "
                                    "of fault_reset resets it"))
        elif st is S.OPERATION_ENABLED:
            if self._reenable and not self._latched():
                self._reenable = False
                ev.append(("info", f"drive {self._where()} is in 'operation enabled' again"))
        elif not (self._reenable or self._latched()):
            self._stopped = True
            ev.append(("error", f"drive {self._where()} left 'operation enabled' on its own (now "
                                f"'{st.name.lower()}', statusword 0x{self._sw:04X}, error code "
                                f"{P.describe_error(self._err)}); torque set to zero; a rising edge of "
                                "fault_reset re-enables it"))

    def _on_miss(self, emcy: list[int], ev: list) -> None:
        """No TPDOs: the last values are held, an EMCY latches a fault, and more than
        ``allowed_misses`` misses in a row latch the loss of communication."""
        self._misses += 1
        self._comm_ok = False
        allowed = int(self.config.allowed_misses)
        if emcy and not self._fault:
            self._fault = True
            self._fault_code = emcy[-1]
            ev.append(("error", f"drive {self._where()}: EMCY {P.describe_error(emcy[-1])}; torque set to zero"))
        if self._misses > allowed:
            if not self._comm_lost:
                self._comm_lost = True
                ev.append(("error", f"no TPDO from drive {self._where()} for {self._misses} cycles in a row "
                                    f"(allowed_misses = {allowed}, tpdo_timeout = {self.config.tpdo_timeout} s): "
                                    "torque set to zero; a rising edge of fault_reset resumes"))
        else:
            ev.append(("warning", f"no TPDO from drive {self._where()} within {self.config.tpdo_timeout} s "
                                  f"(miss {self._misses} of {allowed} allowed): last values held"))

    def _decode(self) -> None:
        for cob, layout in self._tpdos:
            data = self._rx.get(cob)
            if data is None:
                continue
            for (index, _), value in zip(layout.keys, layout.unpack(data)):
                if index == P.STATUSWORD:
                    self._sw = value
                elif index == P.POSITION_ACTUAL:
                    self._pos = value
                elif index == P.VELOCITY_ACTUAL:
                    self._vel = value
                elif index == P.TORQUE_ACTUAL:
                    self._tq = value
                elif index == P.ERROR_CODE:
                    self._err = value

    # ------------------------------------------------------------------ shut down
    def disable(self) -> None:
        """Target torque 0 and shutdown by SDO, then NMT pre-operational (warnings, never raises)."""
        self.events = []
        if self.node is None or self.network is None or self.network.bus is None:
            return
        try:
            self._sdo_write(P.TARGET_TORQUE, 0, "h", 0)
            self._sdo_write(P.CONTROLWORD, 0, "H", P.CW_SHUTDOWN)
            self._cw = P.CW_SHUTDOWN
            st = self._state()
            if st is S.OPERATION_ENABLED:
                self.events.append(("warning", f"drive {self._where()} is still in 'operation enabled' after shutdown"))
        except DriveError as exc:
            self.events.append(("warning", f"disabling the drive failed: {exc}"))
        try:
            self.node.nmt.send_command(P.NMT_PRE_OPERATIONAL)
        except Exception as exc:
            self.events.append(("warning", f"NMT pre-operational to drive {self._where()} failed: {exc}"))
        self._operational = False

    def close(self) -> None:
        """Release the bus and the receive thread (idempotent; never raises)."""
        network, self.network = self.network, None
        self._connected = self._operational = False
        if network is None:
            return
        try:
            if network.notifier is not None:
                network.notifier.stop(1.0)
                network.notifier = None
        except Exception as exc:  # pragma: no cover
            logger.debug("drive %s: stopping the notifier: %s", self._where(), exc)
        bus = network.bus
        network.bus = None
        if bus is not None:
            try:
                bus.shutdown()
            except Exception as exc:  # pragma: no cover
                logger.debug("drive %s: bus shutdown: %s", self._where(), exc)


def _interpolation_period(period: float) -> tuple[int, int]:
    """0x60C2 (value, exponent) with value * 10**exponent = period, value <= 255."""
    for exponent in range(-6, 1):
        value = period / 10.0 ** exponent
        if value <= 255 and math.isclose(value, round(value), rel_tol=1e-9):
            return int(round(value)), exponent
    return min(255, max(1, int(round(period * 1e3)))), -3


def _wait_until(deadline: float) -> None:
    """Sleep, then spin, until ``time.perf_counter() >= deadline``."""
    while True:
        left = deadline - time.perf_counter()
        if left <= 0:
            return
        if left > 0.002:
            time.sleep(left - 0.0015)
