"""CiA 402 drive profile constants: power state machine, controlword, statusword.

References are to CiA 402 part 2 (= IEC 61800-7-201), section "Device control":
the statusword decoding table, the controlword command table and the power drive
system finite state automaton ("FSA") with its transitions 0–16. The state table lives
here, as data, so it can be tested on its own (python-canopen leaves its own untested).
"""

from __future__ import annotations

import enum


class Cia402State(enum.Enum):
    """States of the CiA 402 power drive system FSA."""

    NOT_READY_TO_SWITCH_ON = "not_ready_to_switch_on"
    SWITCH_ON_DISABLED = "switch_on_disabled"
    READY_TO_SWITCH_ON = "ready_to_switch_on"
    SWITCHED_ON = "switched_on"
    OPERATION_ENABLED = "operation_enabled"
    QUICK_STOP_ACTIVE = "quick_stop_active"
    FAULT_REACTION_ACTIVE = "fault_reaction_active"
    FAULT = "fault"

    @classmethod
    def from_statusword(cls, statusword: int) -> Cia402State:
        """Decode the FSA state from a statusword (0x6041), per the CiA 402 table.

        The table masks bits 0–3, 5 and 6; the other bits are mode-specific.
        """
        for mask, value, state in _STATUSWORD_TABLE:
            if statusword & mask == value:
                return state
        # Every 16-bit word matches one of the rows above except patterns with bit 6
        # set and any of bits 0-3 set, which the spec leaves undefined; report them as
        # not ready, so nothing is ever enabled on a word we cannot read.
        return cls.NOT_READY_TO_SWITCH_ON


#: (mask, value, state) rows of the statusword table ("x" bits are masked out).
_STATUSWORD_TABLE: tuple[tuple[int, int, Cia402State], ...] = (
    (0x4F, 0x00, Cia402State.NOT_READY_TO_SWITCH_ON),  # xxxx xxxx x0xx 0000
    (0x4F, 0x40, Cia402State.SWITCH_ON_DISABLED),  # xxxx xxxx x1xx 0000
    (0x6F, 0x21, Cia402State.READY_TO_SWITCH_ON),  # xxxx xxxx x01x 0001
    (0x6F, 0x23, Cia402State.SWITCHED_ON),  # xxxx xxxx x01x 0011
    (0x6F, 0x27, Cia402State.OPERATION_ENABLED),  # xxxx xxxx x01x 0111
    (0x6F, 0x07, Cia402State.QUICK_STOP_ACTIVE),  # xxxx xxxx x00x 0111
    (0x4F, 0x0F, Cia402State.FAULT_REACTION_ACTIVE),  # xxxx xxxx x0xx 1111
    (0x4F, 0x08, Cia402State.FAULT),  # xxxx xxxx x0xx 1000
)


class Statusword(enum.IntFlag):
    """Bits of the statusword 0x6041."""

    READY_TO_SWITCH_ON = 1 << 0
    SWITCHED_ON = 1 << 1
    OPERATION_ENABLED = 1 << 2
    FAULT = 1 << 3
    VOLTAGE_ENABLED = 1 << 4
    QUICK_STOP = 1 << 5  #: active low: 0 means a quick stop is in progress
    SWITCH_ON_DISABLED = 1 << 6
    WARNING = 1 << 7
    REMOTE = 1 << 9
    TARGET_REACHED = 1 << 10
    INTERNAL_LIMIT_ACTIVE = 1 << 11
    #: Mode specific: homing attained (mode 6), setpoint acknowledge (mode 1),
    #: drive follows the command value (mode 8).
    OPERATION_MODE_SPECIFIC_12 = 1 << 12
    #: Mode specific: homing error (mode 6), following error (modes 1 and 8).
    OPERATION_MODE_SPECIFIC_13 = 1 << 13


#: Aliases of the mode-specific bits, named for the mode that gives them meaning.
HOMING_ATTAINED = Statusword.OPERATION_MODE_SPECIFIC_12
HOMING_ERROR = Statusword.OPERATION_MODE_SPECIFIC_13
SETPOINT_ACKNOWLEDGE = Statusword.OPERATION_MODE_SPECIFIC_12
FOLLOWING_ERROR = Statusword.OPERATION_MODE_SPECIFIC_13


class Controlword(enum.IntFlag):
    """Bits of the controlword 0x6040."""

    SWITCH_ON = 1 << 0
    ENABLE_VOLTAGE = 1 << 1
    QUICK_STOP = 1 << 2  #: active low: 0 commands a quick stop
    ENABLE_OPERATION = 1 << 3
    #: Mode specific: new setpoint (mode 1), homing operation start (mode 6).
    OPERATION_MODE_SPECIFIC_4 = 1 << 4
    #: Mode specific: change set immediately (mode 1).
    OPERATION_MODE_SPECIFIC_5 = 1 << 5
    #: Mode specific: relative target (mode 1).
    OPERATION_MODE_SPECIFIC_6 = 1 << 6
    FAULT_RESET = 1 << 7  #: acts on the rising edge
    HALT = 1 << 8


NEW_SETPOINT = Controlword.OPERATION_MODE_SPECIFIC_4
HOMING_START = Controlword.OPERATION_MODE_SPECIFIC_4
CHANGE_SET_IMMEDIATELY = Controlword.OPERATION_MODE_SPECIFIC_5


class Command(enum.IntEnum):
    """Device control commands: the low controlword bits of the CiA 402 command table."""

    SHUTDOWN = 0x06  #: transitions 2, 6, 8
    SWITCH_ON = 0x07  #: transition 3 (also "disable operation", transition 5)
    ENABLE_OPERATION = 0x0F  #: transitions 4, 16
    DISABLE_VOLTAGE = 0x00  #: transitions 7, 9, 10, 12
    QUICK_STOP = 0x02  #: transitions 7, 10, 11
    FAULT_RESET = 0x80  #: transition 15 (rising edge of bit 7)


def decode_command(controlword: int) -> Command | None:
    """The device control command a controlword encodes (bit 7 edge not considered).

    Mask/value pairs follow the command table; the order matters because the
    patterns overlap (fault reset wins, then disable voltage, quick stop, ...).
    """
    if controlword & 0x80:
        return Command.FAULT_RESET
    if controlword & 0x02 == 0:  # 0xx0x: disable voltage
        return Command.DISABLE_VOLTAGE
    if controlword & 0x06 == 0x02:  # 0x01x: quick stop
        return Command.QUICK_STOP
    if controlword & 0x07 == 0x06:  # 0xx110: shutdown
        return Command.SHUTDOWN
    if controlword & 0x0F == 0x07:  # 00111: switch on / disable operation
        return Command.SWITCH_ON
    if controlword & 0x0F == 0x0F:  # 01111: enable operation
        return Command.ENABLE_OPERATION
    return None


S = Cia402State
#: The FSA transitions commanded by the host: (from, to) -> (transition number, command).
#: Transitions 0, 1, 13 and 14 are taken by the drive on its own.
TRANSITIONS: dict[tuple[Cia402State, Cia402State], tuple[int, Command]] = {
    (S.SWITCH_ON_DISABLED, S.READY_TO_SWITCH_ON): (2, Command.SHUTDOWN),
    (S.READY_TO_SWITCH_ON, S.SWITCHED_ON): (3, Command.SWITCH_ON),
    (S.SWITCHED_ON, S.OPERATION_ENABLED): (4, Command.ENABLE_OPERATION),
    (S.OPERATION_ENABLED, S.SWITCHED_ON): (5, Command.SWITCH_ON),
    (S.SWITCHED_ON, S.READY_TO_SWITCH_ON): (6, Command.SHUTDOWN),
    (S.READY_TO_SWITCH_ON, S.SWITCH_ON_DISABLED): (7, Command.DISABLE_VOLTAGE),
    (S.OPERATION_ENABLED, S.READY_TO_SWITCH_ON): (8, Command.SHUTDOWN),
    (S.OPERATION_ENABLED, S.SWITCH_ON_DISABLED): (9, Command.DISABLE_VOLTAGE),
    (S.SWITCHED_ON, S.SWITCH_ON_DISABLED): (10, Command.DISABLE_VOLTAGE),
    (S.OPERATION_ENABLED, S.QUICK_STOP_ACTIVE): (11, Command.QUICK_STOP),
    (S.QUICK_STOP_ACTIVE, S.SWITCH_ON_DISABLED): (12, Command.DISABLE_VOLTAGE),
    (S.FAULT, S.SWITCH_ON_DISABLED): (15, Command.FAULT_RESET),
    (S.QUICK_STOP_ACTIVE, S.OPERATION_ENABLED): (16, Command.ENABLE_OPERATION),
}

#: Next hop on the way to OPERATION_ENABLED (enable) and to SWITCH_ON_DISABLED (disable).
#: Quick stop active goes through switch on disabled (12) rather than 16, because 16 is
#: only allowed for some quick stop option codes and we never re-enable silently.
_ROUTES: dict[Cia402State, dict[Cia402State, Cia402State]] = {
    S.OPERATION_ENABLED: {
        S.SWITCH_ON_DISABLED: S.READY_TO_SWITCH_ON,
        S.READY_TO_SWITCH_ON: S.SWITCHED_ON,
        S.SWITCHED_ON: S.OPERATION_ENABLED,
        S.QUICK_STOP_ACTIVE: S.SWITCH_ON_DISABLED,
        S.FAULT: S.SWITCH_ON_DISABLED,
    },
    S.SWITCH_ON_DISABLED: {
        S.READY_TO_SWITCH_ON: S.SWITCH_ON_DISABLED,
        S.SWITCHED_ON: S.SWITCH_ON_DISABLED,
        S.OPERATION_ENABLED: S.SWITCH_ON_DISABLED,
        S.QUICK_STOP_ACTIVE: S.SWITCH_ON_DISABLED,
        S.FAULT: S.SWITCH_ON_DISABLED,
    },
}
del S


def next_transition(current: Cia402State, target: Cia402State) -> tuple[int, Command, Cia402State] | None:
    """The next host-commanded transition from ``current`` towards ``target``.

    Parameters
    ----------
    current, target : Cia402State
        ``target`` is OPERATION_ENABLED or SWITCH_ON_DISABLED.

    Returns
    -------
    (transition number, command, next state), or ``None`` when ``current`` is the
    target or no commanded transition leaves it (not ready to switch on, fault
    reaction active: the drive moves on by itself).
    """
    if current == target:
        return None
    route = _ROUTES.get(target)
    if route is None:
        raise ValueError(f"no route to {target}; targets are {[s.value for s in _ROUTES]}")
    nxt = route.get(current)
    if nxt is None:
        return None
    number, command = TRANSITIONS[(current, nxt)]
    return number, command, nxt


class OperationMode(enum.IntEnum):
    """Modes of operation 0x6060 / 0x6061 used by VeniBot."""

    PROFILE_POSITION = 1
    HOMING = 6
    CYCLIC_SYNCHRONOUS_POSITION = 8


class Od(enum.IntEnum):
    """Object dictionary indices the backend reads or writes (CiA 301 and CiA 402)."""

    DEVICE_TYPE = 0x1000
    ERROR_REGISTER = 0x1001
    COB_ID_SYNC = 0x1005
    COMMUNICATION_CYCLE_PERIOD = 0x1006
    PRODUCER_HEARTBEAT_TIME = 0x1017
    RPDO1_COMMUNICATION = 0x1400
    RPDO1_MAPPING = 0x1600
    TPDO1_COMMUNICATION = 0x1800
    TPDO1_MAPPING = 0x1A00
    ERROR_CODE = 0x603F
    CONTROLWORD = 0x6040
    STATUSWORD = 0x6041
    QUICK_STOP_OPTION_CODE = 0x605A
    MODES_OF_OPERATION = 0x6060
    MODES_OF_OPERATION_DISPLAY = 0x6061
    POSITION_ACTUAL_VALUE = 0x6064
    FOLLOWING_ERROR_WINDOW = 0x6065
    FOLLOWING_ERROR_TIMEOUT = 0x6066
    TARGET_POSITION = 0x607A
    HOME_OFFSET = 0x607C
    SOFTWARE_POSITION_LIMIT = 0x607D
    MAX_PROFILE_VELOCITY = 0x607F
    PROFILE_VELOCITY = 0x6081
    PROFILE_ACCELERATION = 0x6083
    PROFILE_DECELERATION = 0x6084
    QUICK_STOP_DECELERATION = 0x6085
    HOMING_METHOD = 0x6098
    HOMING_SPEEDS = 0x6099
    HOMING_ACCELERATION = 0x609A
    INTERPOLATION_TIME_PERIOD = 0x60C2


def pdo_map_entry(index: int, subindex: int, bits: int) -> int:
    """A PDO mapping entry (CiA 301): index << 16 | subindex << 8 | length in bits."""
    return (index << 16) | (subindex << 8) | bits


#: Bit 31 of a PDO COB-ID entry: set = PDO not valid (disabled).
PDO_COB_ID_INVALID = 1 << 31

#: SDO abort codes (CiA 301) the backend reports by name.
SDO_ABORT_NAMES: dict[int, str] = {
    0x05040000: "SDO protocol timed out",
    0x06010000: "unsupported access to an object",
    0x06010002: "attempt to write a read only object",
    0x06020000: "object does not exist in the object dictionary",
    0x06040041: "object cannot be mapped to the PDO",
    0x06040042: "the number and length of the objects to be mapped would exceed PDO length",
    0x06040043: "general parameter incompatibility",
    0x06060000: "access failed due to a hardware error",
    0x06070010: "data type does not match, length of service parameter does not match",
    0x06090011: "sub-index does not exist",
    0x06090030: "invalid value for parameter",
    0x06090031: "value of parameter written too high",
    0x06090032: "value of parameter written too low",
    0x08000000: "general error",
    0x08000020: "data cannot be transferred or stored to the application",
    0x08000021: "data cannot be transferred because of local control",
    0x08000022: "data cannot be transferred because of the present device state",
}
