"""CanopenDrive: a CiA 402 CANopen servo drive in the plant role (or its emulation, by default).

Each communication step from t to t + h is one CANopen cycle: the torque command ``tau``
(clamped to ``max_torque``, in per mille of the rated torque 0x6076) and the controlword go to
the drive by RPDO, the SYNC marks t + h, and the drive's TPDOs bring the position 0x6064,
velocity 0x606C, torque 0x6077, statusword and error code 0x603F of t + h, scaled to rad, rad/s
and N m.  Initialisation: NMT reset communication, SDO checks of the device type (CiA 402) and of
the supported modes (cyclic synchronous torque), PDO mapping, mode 10, then the CiA 402 state
machine to 'operation enabled'; terminate: shutdown and NMT pre-operational.

``emulate = true`` (default) starts the emulated drive of the ``drive`` package in this process,
on a virtual bus private to the instance; it integrates the project's knee plant
(``plants.KneePlant``, parameters ``scenario``, the switches, ``seed``, ``theta0``, ``omega0``
and ``emulator_options``) by one ``sync_period`` per SYNC, so a co-simulation with it is
deterministic (lock-step).  With ``emulate = false`` the FMU talks to the drive at
``interface``/``channel`` (python-can: socketcan, pcan, kvaser, ...), paced by the wall clock.

Safety: a drive fault (statusword or EMCY), a drive that leaves 'operation enabled' on its own,
or more than ``allowed_misses`` cycles without TPDOs set the torque to zero, and the doStep in
which that happens returns fmi2Error with the reason and the drive's error code; the condition
is latched (``fault``, ``enabled`` = false) and the instance stays usable: only a rising edge
of the input ``fault_reset`` resets the drive and re-enables it.  A cycle without TPDOs holds
the last values with ``comm_ok`` = false (fmi2Warning).  No drive at start: initialisation fails
with a message naming node, interface and channel.  The algorithm is ``drive.DriveAdapter``;
see ``drive/README.md``.
"""

import weakref
from pathlib import Path

from pythonfmu import DefaultExperiment
from pythonfmu.enums import Fmi2Status

from gacpp.drive.adapter import AdapterConfig, DriveAdapter
from gacpp.drive.cia402 import DEFAULT_RESOLUTION, DriveConfig
from gacpp.drive.emulator import EmulatorConfig, parse_options
from gacpp.drive.od import DEFAULT_EDS
from gacpp.errors import DriveError, DriveUnavailable
from gacpp.fmu_src.base import FmuSlaveBase, Mode, Var, in_range, positive
from gacpp.plants import BOUNDS, DEFAULT_INITIAL_ANGLE, SCENARIOS, SWITCHES

PACING_CODES = ("auto", "lockstep", "wallclock")


def _close(holder: list) -> None:
    """Finaliser of a slave: release its bus, threads and emulator (never raises)."""
    adapter, holder[0] = holder[0], None
    if adapter is not None:
        try:
            adapter.shutdown()
        except Exception:  # pragma: no cover - interpreter shutdown
            pass


def _resolution(value: float):
    """A scale of 0x6064 / 0x606C: a sign (the drive's counting direction) and 1e-12 ... 1 in magnitude."""
    if 1e-12 <= abs(value) <= 1.0:
        return None
    return "must be between 1e-12 and 1 in magnitude (its sign sets the direction)"


#: the largest object dictionary (EDS/DCF) read [bytes]: real ones are well under 1 MB
MAX_EDS_BYTES = 4 << 20


class CanopenDriveSlave(FmuSlaveBase):
    author = "gacpp project"
    description = "CiA 402 CANopen drive (cyclic synchronous torque) in the plant role, or its emulation"
    model_name = "CanopenDrive"
    # 1 s = 1000 steps: fmpy simulate keeps stepSize as its communication step only up to 1000 steps,
    # and any other step than sync_period is refused
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=1.0, step_size=1e-3)
    step_size_parameter = "sync_period"

    variables = (
        # ---- connection
        Var.parameter("interface", "virtual", type="String",
                      description="python-can interface: socketcan, pcan, kvaser, ..., virtual, udp_multicast "
                                  "(loopback only)"),
        Var.parameter("channel", "gacpp-drive", type="String",
                      description="python-can channel (can0, PCAN_USBBUS1, 0, ...; udp_multicast: GROUP[:PORT])"),
        Var.parameter("bitrate", 1000000, type="Integer", min=10000, max=1000000, description="CAN bit rate in bit/s"),
        Var.parameter("node_id", 1, type="Integer", min=1, max=127, description="CANopen node id of the drive"),
        Var.parameter("object_dictionary", "", type="String",
                      description="EDS/DCF of the drive: a path, or a file in the FMU's resources; empty = the "
                                  "emulated knee drive (resources/drive/od/knee_drive.eds)"),
        Var.parameter("sync_period", 1e-3, unit="s", validator=in_range(1e-4, 1.0),
                      description="SYNC period = communication step (written to 0x1006 and 0x60C2)"),
        # ---- scaling
        Var.parameter("position_resolution", DEFAULT_RESOLUTION, unit="rad", min=-1.0, max=1.0,
                      validator=_resolution,
                      description="knee angle of one position unit of 0x6064 (2 pi / 524288 for the emulated drive)"),
        Var.parameter("velocity_resolution", DEFAULT_RESOLUTION, unit="rad/s", min=-1.0, max=1.0,
                      validator=_resolution,
                      description="knee velocity of one velocity unit of 0x606C"),
        Var.parameter("rated_torque", 0.0, unit="N.m", min=0.0, max=10000.0,
                      description="joint torque of 1000 per mille of 0x6071/0x6077; 0 = the drive's 0x6076 (mN m)"),
        Var.parameter("max_torque", DriveConfig.max_torque, unit="N.m", max=10000.0, validator=positive,
                      description="torque limit: tau is clamped to it and 0x6072 is set to it"),
        # ---- timing and supervision
        Var.parameter("tpdo_timeout", 0.05, unit="s", max=1.0, validator=positive,
                      description="wait for the TPDOs of a SYNC before the cycle counts as missed"),
        Var.parameter("allowed_misses", 3, type="Integer", min=0, max=1000000,
                      description="missed cycles in a row that hold the last values; one more is an error"),
        Var.parameter("boot_timeout", 1.0, unit="s", max=10.0, validator=positive,
                      description="wait for the boot-up after the NMT reset at initialisation"),
        Var.parameter("sdo_timeout", 0.3, unit="s", max=5.0, validator=positive,
                      description="wait for each SDO answer"),
        Var.parameter("pacing", 0, type="Integer", min=0, max=2,
                      description="SYNC timing (0 = auto, 1 = lockstep, 2 = wallclock): auto is lockstep with the "
                                  "emulator and wallclock with a real drive"),
        Var.parameter("fine_torque", True, type="Boolean",
                      description="also send tau unquantised (REAL64 0x2101, RPDO 2) if the object dictionary has "
                                  "0x2101 (the emulated drive only)"),
        # ---- the emulated drive
        Var.parameter("emulate", True, type="Boolean",
                      description="start the emulated drive in this process (a private virtual bus with interface "
                                  "virtual)"),
        Var.parameter("scenario", SCENARIOS.index("walkon"), type="Integer", min=0, max=len(SCENARIOS) - 1,
                      description="emulated plant: " + ", ".join(f"{i} = {n}" for i, n in enumerate(SCENARIOS))
                                  + " (plants.scenario)"),
        *(Var.parameter(s, -1, type="Integer", min=-1, max=1,
                        description=f"emulated plant's {s} effect: -1 = as the scenario says, 0 = off, 1 = on")
          for s in SWITCHES),
        Var.parameter("seed", 0, type="Integer", min=0, max=2147483647,
                      description="seed of the emulated plant's random effects"),
        Var.parameter("theta0", DEFAULT_INITIAL_ANGLE, unit="rad", min=BOUNDS["theta0"][0], max=BOUNDS["theta0"][1],
                      description="emulated plant's initial knee angle"),
        Var.parameter("omega0", 0.0, unit="rad/s", min=BOUNDS["omega0"][0], max=BOUNDS["omega0"][1],
                      description="emulated plant's initial knee velocity"),
        Var.parameter("emulator_options", "", type="String",
                      description="more emulator settings, NAME=VALUE separated by ';': a plants.KneePlantConfig "
                                  "field without a parameter here, fault_at (s), fault_code, silent_at (s), "
                                  "silent_cycles (0 = for good)"),
        # ---- inputs
        Var.input("tau", 0.0, unit="N.m",
                  description="joint torque command, held over the step (clamped to max_torque)"),
        Var.input("stance", True, type="Boolean",
                  description="load side: body (stance) or free shank (swing); sent to the emulated drive only"),
        Var.input("fault_reset", False, type="Boolean",
                  description="rising edge = explicit fault reset (and re-enable) of the drive"),
        # ---- outputs
        Var.output("theta", unit="rad", depends_on=(), description="knee angle: 0x6064 * position_resolution"),
        Var.output("omega", unit="rad/s", depends_on=(), description="knee velocity: 0x606C * velocity_resolution"),
        Var.output("tau_applied", unit="N.m", depends_on=(), description="torque the drive reports (0x6077)"),
        Var.output("fault", type="Boolean", depends_on=(),
                   description="drive fault (statusword or EMCY), latched until a fault reset"),
        Var.output("error_code", type="Integer", depends_on=(), description="the drive's error code (0x603F or EMCY)"),
        Var.output("comm_ok", type="Boolean", depends_on=(), description="the TPDOs of this cycle arrived"),
        Var.output("enabled", type="Boolean", depends_on=(),
                   description="torque reaches the drive: operation enabled and nothing latched"),
        Var.output("statusword", type="Integer", depends_on=(), description="CiA 402 statusword 0x6041"),
        Var.output("drive_state", type="Integer", depends_on=(),
                   description="CiA 402 state (-1 unknown, 0 not ready, 1 switch on disabled, 2 ready, 3 switched "
                               "on, 4 operation enabled, 5 quick stop, 6 fault reaction, 7 fault)"),
        Var.output("missed", type="Integer", depends_on=(), description="cycles in a row without the TPDOs"),
    )

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._holder = [None]          # the DriveAdapter; a list so that the finaliser needs no self
        self._adapter_key = None
        self._finalizer = weakref.finalize(self, _close, self._holder)

    # ------------------------------------------------------------------ configuration
    def _object_dictionary(self) -> str:
        text = self.object_dictionary.strip()
        if not text:
            # this FMU's own copy: the loaded `gacpp.drive` may come from another (extracted, maybe
            # already deleted) FMU, since every FMU in a process shares one interpreter
            own = Path(self.resources) / "gacpp" / "drive" / "od" / DEFAULT_EDS.name if self.resources else None
            return str(own if own is not None and own.is_file() else DEFAULT_EDS)
        path = Path(text)
        if not path.is_absolute() and self.resources:
            inside = Path(self.resources) / path
            if inside.is_file():
                return str(inside)
        if path.exists() and (not path.is_file() or path.stat().st_size > MAX_EDS_BYTES):
            raise ValueError(f"parameter 'object_dictionary' = {text!r}: not a regular file of at most "
                             f"{MAX_EDS_BYTES} bytes")
        if not path.is_file():
            raise ValueError(f"parameter 'object_dictionary' = {text!r}: no such EDS/DCF file (looked in the FMU's "
                             "resources and relative to the working directory)")
        return str(path.resolve())

    def _config(self) -> AdapterConfig:
        emu, plant = parse_options(self.emulator_options)
        own = sorted(set(plant) & {*SWITCHES, "seed", "theta0", "omega0", "scenario"})
        if own:
            raise ValueError(f"parameter 'emulator_options' = {self.emulator_options!r}: {own} have parameters of "
                             "their own; set those instead")
        for s in SWITCHES:
            if getattr(self, s) >= 0:
                plant[s] = bool(getattr(self, s))
        plant.update(seed=self.seed, theta0=self.theta0, omega0=self.omega0)
        drive = DriveConfig(
            interface=self.interface, channel=self.channel, bitrate=self.bitrate, node_id=self.node_id,
            object_dictionary=self._object_dictionary(), sync_period=self.sync_period,
            position_resolution=self.position_resolution, velocity_resolution=self.velocity_resolution,
            rated_torque=self.rated_torque, max_torque=self.max_torque, tpdo_timeout=self.tpdo_timeout,
            allowed_misses=self.allowed_misses, boot_timeout=self.boot_timeout, sdo_timeout=self.sdo_timeout,
            fine_torque=self.fine_torque)
        try:
            emulator = EmulatorConfig(scenario=SCENARIOS[self.scenario], plant=plant, t0=self.start_time, **emu)
        except TypeError as exc:
            raise ValueError(f"parameter 'emulator_options' = {self.emulator_options!r}: {exc}") from None
        config = AdapterConfig(drive=drive, emulate=self.emulate, emulator=emulator,
                               pacing=PACING_CODES[self.pacing])
        try:
            config.validate()
        except ValueError as exc:
            raise ValueError(f"parameter refused: {exc}") from None
        return config

    def _connected_adapter(self) -> DriveAdapter:
        """The adapter for the current parameters, connected (a new one if they changed)."""
        config = self._config()
        adapter = self._holder[0]
        if adapter is not None and config == self._adapter_key:
            return adapter
        _close(self._holder)
        self._adapter_key = None
        adapter = DriveAdapter(config)
        try:
            adapter.connect()
        except DriveError as exc:
            raise DriveUnavailable(str(exc)) from None
        self._holder[0] = adapter
        self._adapter_key = config
        self._log_events(adapter)
        return adapter

    # ------------------------------------------------------------------ outputs and messages
    def _publish(self, s) -> None:
        self.theta, self.omega, self.tau_applied = s.theta, s.omega, s.tau_applied
        self.fault, self.error_code, self.comm_ok, self.enabled = s.fault, s.error_code, s.comm_ok, s.enabled
        self.statusword, self.drive_state, self.missed = s.statusword, s.state, s.misses

    def _log_events(self, adapter: DriveAdapter) -> None:
        for level, text in adapter.events:
            status = {"error": Fmi2Status.error, "warning": Fmi2Status.warning}.get(level, Fmi2Status.ok)
            self.log(text, status)
        adapter.events.clear()

    # ------------------------------------------------------------------ hooks
    def update_initial_outputs(self):
        try:
            adapter = self._connected_adapter()
        except ValueError as exc:
            self._fail(f"initialisation: {exc}")
            return
        self._publish(adapter.sample())

    def setup(self):
        adapter = self._connected_adapter()
        if not adapter.enabled:
            try:
                adapter.enable(self.fault_reset)
            except DriveError as exc:
                raise DriveUnavailable(str(exc)) from None
            self._log_events(adapter)
        self._publish(adapter.sample())

    def step(self, t, h):
        adapter = self._holder[0]
        if adapter is None:
            raise RuntimeError("the drive connection was closed")
        try:
            sample = adapter.step(t, h, self.tau, self.stance, self.fault_reset)
        finally:
            self._log_events(adapter)
        self._publish(sample)

    def terminate(self):
        super().terminate()
        if self.fmi_mode is Mode.TERMINATED:
            adapter = self._holder[0]
            if adapter is not None:
                try:
                    adapter.shutdown()
                    self._log_events(adapter)
                except Exception as exc:  # the base's rule: nothing escapes
                    self.log(f"fmi2Terminate: disabling the drive failed: {exc}", Fmi2Status.warning)
                finally:
                    self._holder[0] = None
                    self._adapter_key = None

    def _apply_safe_outputs(self):
        """The error state begins: besides the safe outputs, stop the drive's torque and release
        the bus. A connection that never enabled the drive is released too: left to the
        finaliser, it would be closed whenever the garbage collector runs, in whatever thread,
        while another instance may be talking to the same drive."""
        super()._apply_safe_outputs()
        adapter = getattr(self, "_holder", [None])[0]
        if adapter is not None:
            try:
                adapter.shutdown()  # disables the drive only when it was enabled
            except Exception:  # pragma: no cover - best effort on the error path
                pass
            self._holder[0] = None
            self._adapter_key = None

    def _memory(self):
        adapter = self._holder[0]
        return adapter.memory() if adapter is not None else None

    def _restore(self, memory):
        adapter = self._holder[0]
        if adapter is None or memory is None:
            raise ValueError("fmi2SetFMUstate: no drive connection to restore into")
        adapter.restore(memory)
        self._publish(adapter.sample())
