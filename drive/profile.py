"""CiA 301 / CiA 402 vocabulary shared by the drive client and the emulated drive.

Object indices, the CiA 402 power state machine (statusword decoding, controlword commands),
modes of operation and emergency (EMCY) error codes.  Plain constants and small pure functions:
no bus, no threads.
"""

from __future__ import annotations

from enum import IntEnum

__all__ = [
    "DEVICE_TYPE", "ERROR_REGISTER", "PREDEFINED_ERRORS", "COB_ID_SYNC", "CYCLE_PERIOD", "COB_ID_EMCY",
    "CONSUMER_HEARTBEAT", "PRODUCER_HEARTBEAT", "RPDO_COMM", "RPDO_MAP", "TPDO_COMM", "TPDO_MAP",
    "LOAD_PHASE", "FINE_TORQUE", "ABORT_CONNECTION", "ERROR_CODE", "CONTROLWORD", "STATUSWORD", "QUICK_STOP_OPTION",
    "FAULT_REACTION", "MODES_OF_OPERATION", "MODES_DISPLAY", "POSITION_ACTUAL", "VELOCITY_ACTUAL",
    "TARGET_TORQUE", "MAX_TORQUE", "RATED_TORQUE", "TORQUE_ACTUAL", "ENCODER_RESOLUTION", "GEAR_RATIO",
    "INTERPOLATION_PERIOD", "SUPPORTED_MODES",
    "CIA402_PROFILE", "MODE_CST", "SUPPORTED_CST", "DriveState", "STATE_BITS", "decode_state",
    "CW_DISABLE_VOLTAGE", "CW_QUICK_STOP", "CW_SHUTDOWN", "CW_SWITCH_ON", "CW_ENABLE_OPERATION",
    "CW_FAULT_RESET", "next_controlword", "describe_error", "NMT_START", "NMT_STOP", "NMT_PRE_OPERATIONAL",
    "NMT_RESET_NODE", "NMT_RESET_COMMUNICATION",
]

# ---------------------------------------------------------------- CiA 301 communication objects
DEVICE_TYPE = 0x1000
ERROR_REGISTER = 0x1001
PREDEFINED_ERRORS = 0x1003
COB_ID_SYNC = 0x1005
CYCLE_PERIOD = 0x1006          # communication cycle period, microseconds
COB_ID_EMCY = 0x1014
CONSUMER_HEARTBEAT = 0x1016
PRODUCER_HEARTBEAT = 0x1017    # milliseconds
RPDO_COMM = 0x1400             # + n, sub 5 = event timer (RPDO deadline monitoring, ms)
RPDO_MAP = 0x1600
TPDO_COMM = 0x1800
TPDO_MAP = 0x1A00

# ---------------------------------------------------------------- manufacturer-specific
LOAD_PHASE = 0x2100            # emulated drive only: 1 = stance, 0 = swing (the plant role's `stance`)
FINE_TORQUE = 0x2101           # emulated drive only: target torque in N m, REAL64 (replaces 0x6071 when mapped)

# ---------------------------------------------------------------- CiA 402 drive profile
ABORT_CONNECTION = 0x6007      # reaction to a communication loss: 0 none, 1 fault, 2 disable voltage, 3 quick stop
ERROR_CODE = 0x603F
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
QUICK_STOP_OPTION = 0x605A
FAULT_REACTION = 0x605E
MODES_OF_OPERATION = 0x6060
MODES_DISPLAY = 0x6061
POSITION_ACTUAL = 0x6064       # INTEGER32, position units (increments)
VELOCITY_ACTUAL = 0x606C       # INTEGER32, velocity units
TARGET_TORQUE = 0x6071         # INTEGER16, per mille of the rated torque 0x6076
MAX_TORQUE = 0x6072            # UNSIGNED16, per mille of the rated torque
RATED_TORQUE = 0x6076          # UNSIGNED32, mN m
TORQUE_ACTUAL = 0x6077         # INTEGER16, per mille of the rated torque
ENCODER_RESOLUTION = 0x608F    # sub 1 increments, sub 2 motor revolutions
GEAR_RATIO = 0x6091            # sub 1 motor revolutions, sub 2 shaft revolutions
INTERPOLATION_PERIOD = 0x60C2  # sub 1 value, sub 2 exponent (s = value * 10**exponent)
SUPPORTED_MODES = 0x6502

CIA402_PROFILE = 402           # low 16 bits of the device type 0x1000
MODE_CST = 10                  # cyclic synchronous torque
SUPPORTED_CST = 1 << 9         # bit of 0x6502 for cyclic synchronous torque

# ---------------------------------------------------------------- NMT command specifiers
NMT_START = 0x01
NMT_STOP = 0x02
NMT_PRE_OPERATIONAL = 0x80
NMT_RESET_NODE = 0x81
NMT_RESET_COMMUNICATION = 0x82


class DriveState(IntEnum):
    """States of the CiA 402 power state machine (the code is the ``drive_state`` output)."""

    UNKNOWN = -1
    NOT_READY_TO_SWITCH_ON = 0
    SWITCH_ON_DISABLED = 1
    READY_TO_SWITCH_ON = 2
    SWITCHED_ON = 3
    OPERATION_ENABLED = 4
    QUICK_STOP_ACTIVE = 5
    FAULT_REACTION_ACTIVE = 6
    FAULT = 7


#: Statusword bits 0-3, 5, 6 of each state (what a drive reports; bit 4 'voltage enabled' and the
#: mode-specific bits are added by the emulator).
STATE_BITS = {
    DriveState.NOT_READY_TO_SWITCH_ON: 0x0000,
    DriveState.SWITCH_ON_DISABLED: 0x0040,
    DriveState.READY_TO_SWITCH_ON: 0x0021,
    DriveState.SWITCHED_ON: 0x0023,
    DriveState.OPERATION_ENABLED: 0x0027,
    DriveState.QUICK_STOP_ACTIVE: 0x0007,
    DriveState.FAULT_REACTION_ACTIVE: 0x000F,
    DriveState.FAULT: 0x0008,
}


def decode_state(statusword: int) -> DriveState:
    """The CiA 402 state a statusword reports (masks 0x4F and 0x6F of CiA 402 part 2)."""
    sw = int(statusword)
    low = sw & 0x4F
    if low == 0x00:
        return DriveState.NOT_READY_TO_SWITCH_ON
    if low == 0x40:
        return DriveState.SWITCH_ON_DISABLED
    if low == 0x0F:
        return DriveState.FAULT_REACTION_ACTIVE
    if low == 0x08:
        return DriveState.FAULT
    full = sw & 0x6F
    if full == 0x21:
        return DriveState.READY_TO_SWITCH_ON
    if full == 0x23:
        return DriveState.SWITCHED_ON
    if full == 0x27:
        return DriveState.OPERATION_ENABLED
    if full == 0x07:
        return DriveState.QUICK_STOP_ACTIVE
    return DriveState.UNKNOWN


# ---------------------------------------------------------------- controlword commands (bits 0-3, 7)
CW_DISABLE_VOLTAGE = 0x0000
CW_QUICK_STOP = 0x0002
CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007
CW_ENABLE_OPERATION = 0x000F
CW_FAULT_RESET = 0x0080        # acts on the rising edge of bit 7


def next_controlword(state: DriveState) -> int | None:
    """The controlword that moves a drive one transition towards 'operation enabled'.

    None for the fault states (only an explicit fault reset leaves them) and for states from
    which the drive itself must move on (not ready to switch on, quick stop active).
    """
    return {
        DriveState.SWITCH_ON_DISABLED: CW_SHUTDOWN,
        DriveState.READY_TO_SWITCH_ON: CW_SWITCH_ON,
        DriveState.SWITCHED_ON: CW_ENABLE_OPERATION,
        DriveState.OPERATION_ENABLED: CW_ENABLE_OPERATION,
    }.get(state)


_ERRORS = {
    0x0000: "no error",
    0x1000: "generic error",
    0x2310: "continuous over-current",
    0x2320: "short circuit at the motor side",
    0x3210: "DC-link over-voltage",
    0x3220: "DC-link under-voltage",
    0x4210: "excess temperature of the device",
    0x4310: "excess temperature of the drive",
    0x5441: "safe torque off input active",
    0x6100: "internal software error",
    0x7121: "motor blocked",
    0x7305: "incremental sensor 1 fault",
    0x8110: "CAN overrun",
    0x8120: "CAN in error passive mode",
    0x8130: "life guard or heartbeat error",
    0x8140: "recovered from bus off",
    0x8250: "RPDO timeout",
    0x8611: "following error",
    0xFF00: "device-specific error",
}
_CLASSES = ((0xF000, 0x2000, "current"), (0xF000, 0x3000, "voltage"), (0xF000, 0x4000, "temperature"),
            (0xFF00, 0x5000, "device hardware"), (0xF000, 0x6000, "device software"),
            (0xFF00, 0x7000, "additional modules"), (0xF000, 0x8000, "monitoring"),
            (0xFF00, 0x9000, "external error"), (0xFF00, 0xF000, "additional functions"),
            (0xFF00, 0xFF00, "device-specific"))


def describe_error(code: int) -> str:
    """Short text of a CiA 301/402 error code (0x603F or EMCY), e.g. ``0x2310 (continuous over-current)``."""
    code = int(code) & 0xFFFF
    text = _ERRORS.get(code)
    if text is None:
        text = next((name for mask, value, name in _CLASSES if code & mask == value), "unknown error class")
    return f"0x{code:04X} ({text})"


#: the loopback bus of the emulated drive (drive.transport): its multicast group and UDP port
DEFAULT_GROUP = "239.74.163.2"
DEFAULT_PORT = 43113
