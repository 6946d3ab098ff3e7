"""The plant-role adapter: a :class:`~drive.cia402.Cia402Drive`, optionally with its emulated drive
in the same process, stepped on the co-simulation's communication grid.

This is what the ``CanopenDrive`` FMU calls; it has no FMI code.  One :meth:`DriveAdapter.step`
from ``t`` to ``t + h`` is one CANopen cycle: the torque command by RPDO, the SYNC at ``t + h``,
the TPDOs with the values at ``t + h``.

Pacing
------
``lockstep``: the SYNC is sent as soon as the step is asked for; the emulated drive integrates
exactly one cycle period per SYNC, so the co-simulation runs as fast as the machine allows and
is deterministic.  With the emulator in this process, the wait for the TPDOs goes on past
``tpdo_timeout`` as long as the emulator still answers SYNCs (a stall of this machine is not a
missed cycle; an emulated silence is); with a drive elsewhere, ``tpdo_timeout`` applies.

``wallclock``: the SYNC of the step ending at ``t + h`` waits for that instant of the wall clock
(counted from the first step), as a real drive needs.  A step that starts after its SYNC instant
sends the SYNC at once and shifts the grid by the delay (no burst of SYNCs to catch up); such
cycles (late by over a tenth of a period) are counted in :attr:`DriveAdapter.overruns`, and the
first one is reported as a warning.

``auto``: lock-step with the emulator, wall clock otherwise.
"""

from __future__ import annotations

import dataclasses
import time
import uuid
from dataclasses import dataclass, field
from typing import Optional

from .cia402 import Cia402Drive, DriveConfig, DriveError, Sample
from .emulator import EmulatedDrive, EmulatorConfig
from .transport import open_bus

__all__ = ["AdapterConfig", "DriveAdapter", "PACING"]

PACING = ("auto", "lockstep", "wallclock")


@dataclass
class AdapterConfig:
    """Drive connection, emulation and pacing (see the module docstring)."""

    drive: DriveConfig = field(default_factory=DriveConfig)
    emulate: bool = True
    emulator: EmulatorConfig = field(default_factory=EmulatorConfig)
    pacing: str = "auto"

    def validate(self) -> None:
        if self.pacing not in PACING:
            raise ValueError(f"pacing = {self.pacing!r}: expected one of {PACING}")
        self.drive.validate()
        if self.emulate:
            self.emulator.validate()

    @property
    def wallclock(self) -> bool:
        return self.pacing == "wallclock" or (self.pacing == "auto" and not self.emulate)


class DriveAdapter:
    """Emulator (if ``emulate``) and client of one drive; see the module docstring.

    With ``emulate`` on the ``virtual`` interface, the bus is private to this adapter (the
    channel name gets a unique suffix), so two adapters in one process never hear each other.
    """

    def __init__(self, config: AdapterConfig) -> None:
        config.validate()
        self.config = config
        drive_cfg = dataclasses.replace(config.drive)
        if config.emulate:
            drive_cfg.check_watchdog = False
            if drive_cfg.interface == "virtual":
                drive_cfg.channel = f"{drive_cfg.channel}#{uuid.uuid4().hex[:12]}"
        self.drive_config = drive_cfg
        self.emulator: Optional[EmulatedDrive] = None
        self.client = Cia402Drive(drive_cfg)
        self.overruns = 0                  # wall-clock cycles whose SYNC was more than a period late
        self._warned = False
        self._wall0: Optional[float] = None
        self._t_first = 0.0
        self.enabled = False

    @property
    def events(self) -> list[tuple[str, str]]:
        return self.client.events

    def connect(self) -> Sample:
        """Start the emulator (if any), connect the client; the values read by SDO."""
        if self.config.emulate and self.emulator is None:
            cfg = self.drive_config
            try:
                bus = open_bus(cfg.interface, cfg.channel, cfg.bitrate)
            except Exception as exc:
                raise DriveError(f"the emulated drive (node {cfg.node_id}) cannot open interface {cfg.interface!r} "
                                 f"channel {cfg.channel!r}: {exc}") from None
            self.emulator = EmulatedDrive(bus, cfg.node_id, cfg.object_dictionary or None, self.config.emulator)
            self.emulator.start()
        try:
            self.client.connect()
        except BaseException:
            self.close()
            raise
        return self.client.sample()

    def enable(self, fault_reset: bool = False) -> Sample:
        self.client.enable(fault_reset)
        self.enabled = True
        self._wall0 = None
        return self.client.sample()

    def step(self, t: float, h: float, tau: float, stance: bool, fault_reset: bool) -> Sample:
        deadline = None
        if self.config.wallclock:
            now = time.perf_counter()
            if self._wall0 is None:
                self._wall0, self._t_first = now, t
            deadline = self._wall0 + (t + h - self._t_first)
            late = now - deadline
            if late > 0.0:  # this SYNC cannot be on time: shift the grid rather than send a burst
                self._wall0 += late
                deadline = now
                if late > 0.1 * h:
                    self.overruns += 1
        # in lock-step with the in-process emulator, a stall of this machine is not a missed cycle
        patience = None
        if self.emulator is not None and deadline is None:
            emulator, number = self.emulator, self.emulator.sync_count + 1
            patience = lambda: emulator.will_answer(number)  # noqa: E731
        sample = self.client.cycle(tau, stance, fault_reset, deadline, patience)
        if deadline is not None and self.overruns and not self._warned:
            self._warned = True
            self.client.events.append(("warning", f"the master was late for the SYNC at t = {t + h:.6f} s "
                                                  f"(cycle {h * 1e3:g} ms); the wall-clock grid is shifted; the "
                                                  "drive's watchdog must cover such stalls (see drive/README.md)"))
        if self.emulator is not None and self.emulator.error:
            raise DriveError(f"the emulated drive failed: {self.emulator.error}")
        return sample

    def sample(self) -> Sample:
        return self.client.sample()

    def shutdown(self) -> None:
        """Disable the drive and return it to pre-operational, then close (never raises)."""
        try:
            if self.enabled:
                self.client.disable()
        finally:
            self.enabled = False
            self.close()

    def close(self) -> None:
        """Release client and emulator (idempotent, never raises)."""
        self.client.close()
        if self.emulator is not None:
            self.emulator.close()
            self.emulator = None

    # ------------------------------------------------------------------ state
    def memory(self) -> dict:
        return {"client": self.client.memory(),
                "emulator": self.emulator.get_state() if self.emulator is not None else None}

    def restore(self, memory: dict) -> None:
        """Put back a :meth:`memory`; ValueError for a real drive (its physical state cannot be set)."""
        if self.emulator is None:
            raise ValueError("the state of a real drive cannot be restored (fmi2SetFMUstate needs emulate = true)")
        if memory.get("emulator") is None:
            raise ValueError("the saved state holds no emulated drive")
        self.emulator.set_state(memory["emulator"])
        self.client.restore(memory["client"])
