"""An emulated CiA 402 knee drive: a canopen LocalNode that integrates the project's knee plant.

The emulator serves the same object dictionary as the client uses (``drive/od/knee_drive.eds``
by default).  canopen's LocalNode answers SDO and NMT, but neither applies RPDOs nor sends
TPDOs on SYNC, so the emulator does both itself:

* **NMT**: power-on and every reset send a boot-up message and enter pre-operational; reset
  communication restores the communication objects (0x1000-0x1FFF) to their defaults; reset node
  restores every object and the power state machine (this is the only reset that clears a
  fault besides the fault-reset command).  Start (operational) reads the PDO configuration from the
  object dictionary as the master left it.
* **SYNC** (in operational only): the latest RPDOs take effect (controlword, target torque
  0x6071 in per mille of 0x6076, the load phase 0x2100), the torque acts on
  :class:`plants.KneePlant` for one communication cycle period 0x1006, and then the TPDOs (of
  transmission type 1...240) send the actual values at the end of that period: position 0x6064 and
  velocity 0x606C in increments of 0x608F, torque 0x6077, statusword, error code.  When an RPDO
  maps the emulator's fine target torque 0x2101 (REAL64, N m), that value is the torque command
  instead of 0x6071, clamped to 0x6072 likewise: the controller's float64 torque then reaches
  the plant unquantised.  The plant's time
  advances only on SYNC, by exactly 0x1006, whatever the wall clock does: lock-step, so a run
  is deterministic and equals a CAN-free simulation of the same plant to the scaling's
  quantisation.
* **CiA 402 power state machine** driven by the controlword (by RPDO at SYNC, or by SDO at once),
  with fault reaction (torque off), fault reset on the rising edge of bit 7, quick stop.
  Torque acts only in 'operation enabled' with mode 10 (cyclic synchronous torque).
* **Faults** are injected (:meth:`EmulatedDrive.inject_fault`, or ``fault_at`` in the
  configuration): statusword fault, 0x603F, 0x1001, 0x1003, an EMCY.  **Silence**
  (:meth:`EmulatedDrive.set_silent`, ``silent_at``) stops every frame the drive sends while the
  plant keeps moving.
* **Watchdog** (``watchdog=True``, meant for the emulator as a separate process): when RPDO 1's
  event timer 0x1400:05 is non-zero and no RPDO arrived for that long (wall clock) in operation
  enabled, the abort connection option 0x6007 is applied (1 = fault 0x8250, 2 = disable
  voltage, 3 = quick stop).  Leaving operational (NMT stop, pre-operational, reset) in operation
  enabled applies 0x6007 too.

Over 600 lines: one cohesive class, the drive side of the same protocol (NMT, SYNC, PDOs, the
power state machine, faults and watchdog share the node's state), with its configuration.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import re
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional, Union

import canopen
from canopen.sdo import SdoAbortedError

from gacpp.plants import KneePlant, KneePlantConfig, scenario

from . import profile as P
from .od import DEFAULT_EDS, has_entry
from .pdo import PdoLayout, split_mapping_entry

__all__ = ["EmulatorConfig", "EmulatedDrive", "EMULATOR_OPTION_KEYS", "parse_options"]

logger = logging.getLogger(__name__)

S = P.DriveState
_INT32 = (-(1 << 31), (1 << 31) - 1)
_INT16 = (-(1 << 15), (1 << 15) - 1)
_VOLTAGE_ON = (S.READY_TO_SWITCH_ON, S.SWITCHED_ON, S.OPERATION_ENABLED, S.QUICK_STOP_ACTIVE)
_PROCESS = (P.CONTROLWORD, P.STATUSWORD, P.MODES_OF_OPERATION, P.MODES_DISPLAY, P.POSITION_ACTUAL,
            P.VELOCITY_ACTUAL, P.TARGET_TORQUE, P.TORQUE_ACTUAL, P.ERROR_CODE, P.ERROR_REGISTER, P.LOAD_PHASE,
            P.FINE_TORQUE)
_ABORT_FAULT_CODE = 0x8250      # RPDO timeout
_NMT_LOSS_CODE = 0x8100         # communication, generic (left operational while enabled)
_OPERATIONAL = 5


def _clamp(v: int, lo_hi: tuple[int, int]) -> int:
    lo, hi = lo_hi
    return lo if v < lo else hi if v > hi else v


@dataclass
class EmulatorConfig:
    """What the emulated drive does besides CiA 402.

    Parameters
    ----------
    scenario : str
        Plant scenario (``plants.SCENARIOS``: ``ideal`` or ``walkon``).
    plant : dict
        Overrides of :class:`plants.KneePlantConfig` fields (e.g. ``{"seed": 3, "delay": False}``).
    t0 : float
        Plant time at power-on (s).
    cycle_period : float
        Integration step per SYNC (s) while the communication cycle period 0x1006 is 0.
    fault_at : float or None
        Plant time (s) at which a drive fault with ``fault_code`` occurs (once).
    fault_code : int
        CiA 402 error code of that fault (0x603F and EMCY), default 0x2310 over-current.
    silent_at : float or None
        Plant time (s) from which the drive sends nothing for ``silent_cycles`` SYNCs.
    silent_cycles : int
        Length of that silence in SYNCs; 0 = for good.
    watchdog : bool
        Apply 0x6007 when the RPDOs stop for longer than the event timer 0x1400:05 (wall clock).
    """

    scenario: str = "walkon"
    plant: dict = field(default_factory=dict)
    t0: float = 0.0
    cycle_period: float = 1e-3
    fault_at: Optional[float] = None
    fault_code: int = 0x2310
    silent_at: Optional[float] = None
    silent_cycles: int = 0
    watchdog: bool = False

    def plant_config(self) -> KneePlantConfig:
        """The plant configuration (ValueError naming an unknown or invalid field)."""
        return scenario(self.scenario, t0=self.t0, **self.plant)

    def validate(self) -> None:
        if not (math.isfinite(self.cycle_period) and self.cycle_period > 0):
            raise ValueError(f"emulator cycle_period = {self.cycle_period!r}: expected a finite period > 0 s")
        if not 0 < int(self.fault_code) <= 0xFFFF:
            raise ValueError(f"emulator fault_code = {self.fault_code!r}: expected an error code 0x0001..0xFFFF")
        if int(self.silent_cycles) < 0:
            raise ValueError(f"emulator silent_cycles = {self.silent_cycles!r}: expected >= 0 (0 = for good)")
        for name in ("fault_at", "silent_at"):
            v = getattr(self, name)
            if v is not None and not math.isfinite(v):
                raise ValueError(f"emulator {name} = {v!r}: expected a finite time in s")
        self.plant_config()


#: Keys of :func:`parse_options` that configure the emulator itself (the rest go to the plant).
EMULATOR_OPTION_KEYS = ("fault_at", "fault_code", "silent_at", "silent_cycles", "cycle_period")


def _value(text: str) -> Any:
    low = text.strip().lower()
    if low in ("true", "on", "yes"):
        return True
    if low in ("false", "off", "no"):
        return False
    try:
        return int(low, 0)
    except ValueError:
        pass
    try:
        return float(low)
    except ValueError:
        return text.strip()


def parse_options(text: str) -> tuple[dict, dict]:
    """``"fault_at=0.5; fault_code=0x4310, seed=3"`` -> (emulator options, plant overrides).

    Separators are ``;`` or ``,``; values are integers (also hex), numbers or true/false.  Keys
    in :data:`EMULATOR_OPTION_KEYS` configure the emulator, every other key is a
    :class:`plants.KneePlantConfig` field (checked when the plant is built).
    """
    emu: dict = {}
    plant: dict = {}
    for item in re.split(r"[;,]", text or ""):
        item = item.strip()
        if not item:
            continue
        key, eq, value = item.partition("=")
        key = key.strip()
        if not eq or not key.isidentifier():
            raise ValueError(f"emulator option {item!r}: expected NAME=VALUE")
        (emu if key in EMULATOR_OPTION_KEYS else plant)[key] = _value(value)
    return emu, plant


class EmulatedDrive:
    """An emulated CiA 402 drive on a python-can bus (see the module docstring).

    Parameters
    ----------
    bus
        The python-can bus the drive is attached to (the caller keeps ownership of other buses;
        this one is shut down by :meth:`close`).
    node_id
        CANopen node id, 1..127.
    object_dictionary
        EDS/DCF path or a canopen ObjectDictionary; default the project's knee drive EDS.
    config
        :class:`EmulatorConfig`.

    Thread safety: the bus's notifier thread handles the frames; the public methods may be called
    from any thread (one lock).
    """

    def __init__(self, bus, node_id: int = 1, object_dictionary: Union[str, Path, Any, None] = None,
                 config: EmulatorConfig | None = None) -> None:
        if not 1 <= int(node_id) <= 127:
            raise ValueError(f"node_id = {node_id!r}: expected 1..127")
        self.config = dataclasses.replace(config) if config is not None else EmulatorConfig()
        self.config.validate()
        od = object_dictionary if object_dictionary is not None else DEFAULT_EDS
        self.node_id = int(node_id)
        self._lock = threading.RLock()
        self.network = canopen.Network(bus)
        self.network.NOTIFIER_CYCLE = 0.02  # close() returns within this time
        self.node = canopen.LocalNode(self.node_id, str(od) if isinstance(od, Path) else od)
        self.network.add_node(self.node)
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)
        self.network.subscribe(0, self._on_nmt)      # after the LocalNode's own NMT handler
        self._send_raw = self.network.send_message
        self.network.send_message = self._send        # every frame of the drive passes here (silence)
        self.plant = KneePlant(self.config.plant_config())
        self._state = S.NOT_READY_TO_SWITCH_ON
        self._reset_application()
        self._silent_left: Optional[int] = None       # None: talking; 0: silent for good; n: n SYNCs
        self._silent_started = False
        self._pending_faults: list[int] = []
        self._rpdos: dict[int, PdoLayout] = {}
        self._tpdos: list[tuple[int, int, PdoLayout]] = []
        self._latest: dict[int, bytes] = {}
        self._sync_cob = 0x80
        self._last_rx = time.monotonic()
        self._params: dict = {}
        self.sync_count = 0                           # SYNCs handled in operational
        self.last_tpdo_sync = 0                       # the last of them that got TPDOs
        self.error: Optional[str] = None              # an exception in a frame handler
        self._stop = threading.Event()
        self._watchdog: Optional[threading.Thread] = None
        self._started = False

    # ------------------------------------------------------------------ life cycle
    def start(self) -> "EmulatedDrive":
        """Connect to the bus (start the notifier), power on: boot-up, pre-operational."""
        with self._lock:
            if self._started:
                return self
            self._started = True
        self.network.connect()
        self.network.subscribe(self._sync_cob, self._on_sync)
        with self._lock:
            self._state = S.SWITCH_ON_DISABLED
            self._boot()
        if self.config.watchdog:
            self._watchdog = threading.Thread(target=self._watch, name=f"drive{self.node_id}-watchdog", daemon=True)
            self._watchdog.start()
        return self

    def close(self) -> None:
        """Stop the watchdog and the notifier, shut the bus down (idempotent)."""
        self._stop.set()
        if self._watchdog is not None:
            self._watchdog.join(1.0)
            self._watchdog = None
        bus = self.network.bus
        try:
            if self.network.notifier is not None:
                self.network.notifier.stop(1.0)
                self.network.notifier = None
            self.node.nmt.stop_heartbeat()
        except Exception as exc:  # pragma: no cover - shutdown is best effort
            logger.debug("emulated drive %d: stopping the notifier: %s", self.node_id, exc)
        if bus is not None:
            try:
                bus.shutdown()
            except Exception as exc:  # pragma: no cover
                logger.debug("emulated drive %d: bus shutdown: %s", self.node_id, exc)
            self.network.bus = None

    def __enter__(self) -> "EmulatedDrive":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ test and scenario hooks
    def inject_fault(self, code: int = 0x2310) -> None:
        """A drive fault with this error code at the next SYNC (or at once if not operational)."""
        code = int(code)
        if not 0 < code <= 0xFFFF:
            raise ValueError(f"fault code = {code!r}: expected 0x0001..0xFFFF")
        with self._lock:
            if self.nmt_state == _OPERATIONAL:
                self._pending_faults.append(code)
            else:
                self._fault(code)

    def set_silent(self, cycles: Optional[int] = 0) -> None:
        """Stop sending anything: for ``cycles`` SYNCs, or for good (0); None talks again."""
        with self._lock:
            self._silent_left = None if cycles is None else int(cycles)

    def will_answer(self, sync_number: int) -> bool:
        """Whether the TPDOs of the ``sync_number``-th SYNC (counted by :attr:`sync_count`) are still to
        come: the SYNC is not handled yet and the drive talks, or it was handled and answered.

        A master in lock-step with this drive in the same process asks this when its TPDO timeout
        has passed, to tell a stall of the machine from a silent drive.
        """
        with self._lock:  # not in the middle of a SYNC
            if self.error is not None or not self._started or self._stop.is_set():
                return False
            if self.sync_count >= sync_number:
                return self.last_tpdo_sync >= sync_number
            return self._rpdo_active and self.nmt_state == _OPERATIONAL and self._silent_left is None

    @property
    def nmt_state(self) -> int:
        return self.node.nmt._state

    @property
    def state(self) -> P.DriveState:
        return self._state

    @property
    def statusword(self) -> int:
        with self._lock:
            return self._statusword()

    @property
    def time(self) -> float:
        """Plant time (s)."""
        return self.plant.t

    # ------------------------------------------------------------------ state (for FMU get/set state)
    def get_state(self) -> dict:
        """Plain-data memory of the drive and its plant (restores bit for bit)."""
        with self._lock:
            return {
                "plant": self.plant.get_state(),
                "state": int(self._state), "cw": self._cw, "mode": self._mode, "target": self._target,
                "fine": self._fine,
                "stance": self._stance, "error_code": self._error_code, "error_register": self._error_register,
                "errors": list(self._errors), "fault_done": self._fault_done, "silent_left": self._silent_left,
                "silent_started": self._silent_started, "sync_count": self.sync_count,
                "last_tpdo_sync": self.last_tpdo_sync,
                "pending": list(self._pending_faults), "qs_pending": self._qs_pending,
            }

    def set_state(self, state: dict) -> None:
        with self._lock:
            self.plant.set_state(state["plant"])
            self._state = S(state["state"])
            self._cw, self._mode, self._target = int(state["cw"]), int(state["mode"]), int(state["target"])
            self._fine = None if state["fine"] is None else float(state["fine"])
            self._stance = bool(state["stance"])
            self._error_code, self._error_register = int(state["error_code"]), int(state["error_register"])
            self._errors = [int(e) for e in state["errors"]]
            self._fault_done = bool(state["fault_done"])
            self._silent_left = state["silent_left"]
            self._silent_started = bool(state["silent_started"])
            self.sync_count = int(state["sync_count"])
            self.last_tpdo_sync = int(state["last_tpdo_sync"])
            self._pending_faults = [int(c) for c in state["pending"]]
            self._qs_pending = bool(state["qs_pending"])

    # ------------------------------------------------------------------ frames out
    def _send(self, can_id: int, data, remote: bool = False) -> None:
        if self._silent_left is not None:
            return
        self._send_raw(can_id, data, remote)

    # ------------------------------------------------------------------ object dictionary
    def _reset_application(self) -> None:
        self._cw = 0
        self._mode = 0
        self._target = 0
        self._fine: Optional[float] = None   # 0x2101, used instead of 0x6071 while an RPDO maps it
        self._stance = True
        self._error_code = 0
        self._error_register = 0
        self._errors: list[int] = []
        self._fault_done = False
        self._qs_pending = False

    def _param(self, index: int, sub: int = 0) -> Any:
        """A configuration value as stored (SDO-written) or as the dictionary's default."""
        obj = self.node._find_object(index, sub)
        return obj.decode_raw(self.node.get_data(index, sub))

    def _has(self, index: int, sub: int = 0) -> bool:
        return has_entry(self.node.object_dictionary, index, sub)

    def _refresh_params(self) -> None:
        period_us = self._param(P.CYCLE_PERIOD) if self._has(P.CYCLE_PERIOD) else 0
        h = period_us * 1e-6 if period_us else self.config.cycle_period
        incr = self._param(P.ENCODER_RESOLUTION, 1) if self._has(P.ENCODER_RESOLUTION, 1) else 1 << 19
        revs = self._param(P.ENCODER_RESOLUTION, 2) if self._has(P.ENCODER_RESOLUTION, 2) else 1
        if not incr or not revs:
            raise ValueError("0x608F encoder resolution must not be 0")
        rated = self._param(P.RATED_TORQUE)
        if not rated:
            raise ValueError("0x6076 rated torque must not be 0")
        self._params = {
            "h": h,
            "res": 2.0 * math.pi * revs / incr,
            "rated": int(rated),
            "max": int(self._param(P.MAX_TORQUE)),
            "abort": int(self._param(P.ABORT_CONNECTION)) if self._has(P.ABORT_CONNECTION) else 1,
            "timer": (int(self._param(P.RPDO_COMM, 5)) if self._has(P.RPDO_COMM, 5) else 0) * 1e-3,
        }

    def _on_read(self, index: int, subindex: int, od) -> Any:
        if index not in _PROCESS:
            return None
        with self._lock:
            return self._process_value(index)

    def _process_value(self, index: int) -> int:
        if index == P.STATUSWORD:
            return self._statusword()
        if index == P.POSITION_ACTUAL:
            return self._counts(self.plant.theta)
        if index == P.VELOCITY_ACTUAL:
            return self._counts(self.plant.omega)
        if index == P.TORQUE_ACTUAL:
            p = self._params or self._refresh_or_default()
            return _clamp(round(self.plant.tau_applied * 1e6 / p["rated"]), _INT16)
        if index == P.CONTROLWORD:
            return self._cw
        if index == P.MODES_OF_OPERATION:
            return self._mode
        if index == P.MODES_DISPLAY:
            return self._mode
        if index == P.TARGET_TORQUE:
            return self._target
        if index == P.ERROR_CODE:
            return self._error_code
        if index == P.ERROR_REGISTER:
            return self._error_register
        if index == P.LOAD_PHASE:
            return int(self._stance)
        if index == P.FINE_TORQUE:
            return self._fine if self._fine is not None else 0.0
        raise KeyError(index)  # pragma: no cover

    def _refresh_or_default(self) -> dict:
        self._refresh_params()
        return self._params

    def _counts(self, value: float) -> int:
        p = self._params or self._refresh_or_default()
        return _clamp(math.floor(value / p["res"] + 0.5), _INT32)

    def _on_write(self, index: int, subindex: int, od, data: bytes) -> None:
        value = od.decode_raw(data)
        with self._lock:
            if index == P.MODES_OF_OPERATION:
                if value not in (0, P.MODE_CST):
                    raise SdoAbortedError(0x06090030)  # value range of parameter exceeded
                self._mode = int(value)
            elif index == P.CONTROLWORD:
                self._controlword(int(value))
            elif index == P.TARGET_TORQUE:
                self._target = int(value)
            elif index == P.LOAD_PHASE:
                self._stance = bool(value)
            elif index == P.FINE_TORQUE:
                self._fine = float(value) if math.isfinite(value) else None
            elif index == P.PREDEFINED_ERRORS and subindex == 0:
                if value != 0:
                    raise SdoAbortedError(0x06090030)
                self._errors = []
            self._params = {}  # re-read the configuration at the next use

    # ------------------------------------------------------------------ CiA 402 state machine
    def _statusword(self) -> int:
        st = self._state
        sw = P.STATE_BITS.get(st, 0) | 0x0200  # bit 9: remote (controlword processed)
        if st in _VOLTAGE_ON:
            sw |= 0x0010
        if st is S.OPERATION_ENABLED and self._mode == P.MODE_CST:
            sw |= 0x1000  # bit 12 in CST: the drive follows the target torque
        return sw

    def _controlword(self, cw: int) -> None:
        prev, self._cw = self._cw, cw
        st = self._state
        if st is S.FAULT:
            if cw & 0x80 and not prev & 0x80:
                self._clear_fault()
            return
        if st in (S.FAULT_REACTION_ACTIVE, S.NOT_READY_TO_SWITCH_ON) or cw & 0x80:
            return
        if not cw & 0x02:                                   # disable voltage
            self._state = S.SWITCH_ON_DISABLED
        elif not cw & 0x04:                                 # quick stop
            if st is S.OPERATION_ENABLED:
                self._state = S.QUICK_STOP_ACTIVE
                self._qs_pending = True
            elif st in (S.READY_TO_SWITCH_ON, S.SWITCHED_ON):
                self._state = S.SWITCH_ON_DISABLED
        elif not cw & 0x01:                                 # shutdown
            if st in (S.SWITCH_ON_DISABLED, S.SWITCHED_ON, S.OPERATION_ENABLED):
                self._state = S.READY_TO_SWITCH_ON
        elif not cw & 0x08:                                 # switch on / disable operation
            if st in (S.READY_TO_SWITCH_ON, S.OPERATION_ENABLED):
                self._state = S.SWITCHED_ON
        else:                                               # enable operation
            if st in (S.READY_TO_SWITCH_ON, S.SWITCHED_ON, S.QUICK_STOP_ACTIVE):
                self._state = S.OPERATION_ENABLED

    def _fault(self, code: int) -> None:
        """Fault reaction (torque off at once, 0x605E = 0) and the fault state; EMCY."""
        if self._state in (S.FAULT, S.FAULT_REACTION_ACTIVE):
            return
        self._state = S.FAULT_REACTION_ACTIVE
        self._error_code = code
        register = 0x01
        register |= {0x2: 0x02, 0x3: 0x04, 0x4: 0x08, 0x8: 0x10}.get(code >> 12, 0)
        if code >> 8 == 0xFF:
            register |= 0x80
        self._error_register = register
        self._errors = ([code] + self._errors)[:4]
        self._state = S.FAULT
        try:
            self.node.emcy.send(code, register)
        except Exception as exc:  # not connected
            logger.debug("emulated drive %d: EMCY 0x%04X not sent: %s", self.node_id, code, exc)
        logger.info("emulated drive %d: fault %s at t = %.6f s", self.node_id, P.describe_error(code), self.plant.t)

    def _clear_fault(self) -> None:
        self._state = S.SWITCH_ON_DISABLED
        self._error_code = 0
        self._error_register = 0
        try:
            self.node.emcy.reset()
        except Exception as exc:  # pragma: no cover
            logger.debug("emulated drive %d: EMCY reset not sent: %s", self.node_id, exc)

    def _abort_connection(self, code: int) -> None:
        """0x6007 on a loss of communication while the drive is enabled."""
        if self._state is not S.OPERATION_ENABLED:
            return
        option = (self._params or self._refresh_or_default())["abort"]
        if option == 1:
            self._fault(code)
        elif option == 2:
            self._state = S.SWITCH_ON_DISABLED
        elif option == 3:
            self._state = S.QUICK_STOP_ACTIVE
            self._qs_pending = True

    def _torque(self) -> float:
        if self._state is not S.OPERATION_ENABLED or self._mode != P.MODE_CST:
            return 0.0
        p = self._params
        limit = p["max"]
        if self._fine is not None and self._fine_mapped:
            tau_max = limit * p["rated"] / 1e6
            tau = self._fine
            return tau_max if tau > tau_max else -tau_max if tau < -tau_max else tau
        n = self._target
        n = limit if n > limit else -limit if n < -limit else n
        return n * p["rated"] / 1e6

    # ------------------------------------------------------------------ NMT
    def _boot(self) -> None:
        self.node.nmt.send_command(P.NMT_RESET_NODE)       # state 0, boot-up message
        self.node.nmt.send_command(P.NMT_PRE_OPERATIONAL)  # heartbeat per 0x1017
        self._params = {}

    def _on_nmt(self, can_id: int, data, timestamp: float) -> None:
        try:
            cmd, node = data[0], data[1]
        except IndexError:
            return
        if node not in (0, self.node_id):
            return
        with self._lock:
            try:
                was_operational = self._rpdo_active
                if cmd == P.NMT_START:
                    self._start_pdos()
                    return
                if cmd in (P.NMT_STOP, P.NMT_PRE_OPERATIONAL, P.NMT_RESET_NODE, P.NMT_RESET_COMMUNICATION):
                    self._stop_pdos()
                    if was_operational:
                        self._abort_connection(_NMT_LOSS_CODE)
                if cmd == P.NMT_RESET_COMMUNICATION:
                    for index in [i for i in self.node.data_store if i < 0x2000]:
                        del self.node.data_store[index]
                    self._boot()
                elif cmd == P.NMT_RESET_NODE:
                    self.node.data_store.clear()
                    self._reset_application()
                    self._state = S.SWITCH_ON_DISABLED
                    self._boot()
            except Exception as exc:
                self._crash("NMT", exc)

    _rpdo_active = False
    _fine_mapped = False

    def _start_pdos(self) -> None:
        self._stop_pdos()
        self._refresh_params()
        od = self.node.object_dictionary
        rpdos, tpdos = {}, []
        for n in range(512):
            for comm, mapping, out in ((P.RPDO_COMM + n, P.RPDO_MAP + n, False),
                                       (P.TPDO_COMM + n, P.TPDO_MAP + n, True)):
                if comm not in od or mapping not in od:
                    continue
                cob = self._param(comm, 1)
                if cob & 0x80000000:
                    continue
                count = self._param(mapping, 0)
                layout = PdoLayout([split_mapping_entry(self._param(mapping, i)) for i in range(1, count + 1)], od)
                if out:
                    ttype = self._param(comm, 2)
                    if 1 <= ttype <= 240:
                        tpdos.append((cob & 0x7FF, ttype, layout))
                else:
                    rpdos[cob & 0x7FF] = layout
        sync_cob = self._param(P.COB_ID_SYNC) & 0x7FF if self._has(P.COB_ID_SYNC) else 0x80
        if sync_cob != self._sync_cob:
            self.network.unsubscribe(self._sync_cob, self._on_sync)
            self._sync_cob = sync_cob
            self.network.subscribe(sync_cob, self._on_sync)
        self._rpdos, self._tpdos, self._latest = rpdos, tpdos, {}
        self._fine_mapped = any(P.FINE_TORQUE == i for layout in rpdos.values() for i, _ in layout.keys)
        for cob in rpdos:
            self.network.subscribe(cob, self._on_rpdo)
        self._rpdo_active = True
        self._last_rx = time.monotonic()

    def _stop_pdos(self) -> None:
        for cob in self._rpdos:
            try:
                self.network.unsubscribe(cob, self._on_rpdo)
            except (KeyError, ValueError):
                pass
        self._rpdos, self._tpdos, self._latest = {}, [], {}
        self._rpdo_active = False
        self._fine_mapped = False

    # ------------------------------------------------------------------ PDOs and SYNC
    def _on_rpdo(self, can_id: int, data, timestamp: float) -> None:
        self._latest[can_id] = bytes(data)
        self._last_rx = time.monotonic()

    def _on_sync(self, can_id: int, data, timestamp: float) -> None:
        with self._lock:
            if not self._rpdo_active or self.nmt_state != _OPERATIONAL:
                return
            try:
                self._cycle()
            except Exception as exc:
                self._crash("SYNC", exc)

    def _cycle(self) -> None:
        """One SYNC: the RPDOs received since the last one take effect, the injected faults and
        silences start, the plant integrates one period, and the TPDOs due are sent."""
        self.sync_count += 1
        self._last_rx = time.monotonic()
        if not self._params:
            self._refresh_params()
        self._apply_rpdos()
        if self._qs_pending and self._state is S.QUICK_STOP_ACTIVE:
            self._qs_pending = False  # a torque drive has nothing to ramp down: done at once
            self._state = S.SWITCH_ON_DISABLED
        p = self._params
        h = p["h"]
        cfg = self.config
        t = self.plant.t
        if cfg.fault_at is not None and not self._fault_done and t >= cfg.fault_at - 0.5 * h:
            self._fault_done = True
            self._pending_faults.append(int(cfg.fault_code))
        while self._pending_faults:
            self._fault(self._pending_faults.pop(0))
        if cfg.silent_at is not None and not self._silent_started and t >= cfg.silent_at - 0.5 * h:
            self._silent_started = True
            self._silent_left = int(cfg.silent_cycles)
        self.plant.step(self._torque(), self._stance, h)
        if self._silent_left is not None:
            if self._silent_left > 0:
                self._silent_left -= 1
                if self._silent_left == 0:
                    self._silent_left = None  # talks again from the next SYNC
            return
        count = self.sync_count
        for cob, ttype, layout in self._tpdos:
            if count % ttype == 0:
                self._send_raw(cob, layout.pack([self._process_value(i) if i in _PROCESS else self._param(i, s)
                                                 for i, s in layout.keys]))
        self.last_tpdo_sync = count

    def _apply_rpdos(self) -> None:
        """The values of the RPDOs received since the last SYNC (they take effect at the SYNC)."""
        for cob, layout in self._rpdos.items():
            data = self._latest.get(cob)
            if data is None:
                continue
            for (index, _sub), value in zip(layout.keys, layout.unpack(data)):
                if index == P.CONTROLWORD:
                    self._controlword(value)
                elif index == P.TARGET_TORQUE:
                    self._target = value
                elif index == P.LOAD_PHASE:
                    self._stance = bool(value)
                elif index == P.FINE_TORQUE:
                    self._fine = value if math.isfinite(value) else None
                elif index == P.MODES_OF_OPERATION and value in (0, P.MODE_CST):
                    self._mode = value

    def _crash(self, what: str, exc: BaseException) -> None:
        self.error = f"{what} handler failed: {type(exc).__name__}: {exc}"
        logger.exception("emulated drive %d: %s", self.node_id, self.error)

    # ------------------------------------------------------------------ watchdog (separate process)
    def _watch(self) -> None:
        while not self._stop.wait(0.002):
            with self._lock:
                if not self._rpdo_active or self._state is not S.OPERATION_ENABLED:
                    continue
                timer = (self._params or self._refresh_or_default())["timer"]
                if timer > 0 and time.monotonic() - self._last_rx > timer:
                    logger.warning("emulated drive %d: no RPDO/SYNC for %.0f ms: abort connection option %d",
                                   self.node_id, timer * 1e3, self._params["abort"])
                    self._abort_connection(_ABORT_FAULT_CODE)
