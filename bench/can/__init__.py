"""Virtual CAN (SPEC 10): the shipped DBC, status frames, validated commands, watchdog, BLF log."""

from bench.can.bridge import CanBridge
from bench.can.commands import (
    REASONS,
    BrakeCommand,
    CanParams,
    Command,
    CommandSender,
    CommandState,
    Rejection,
    RunControl,
    SafeState,
    SignalGeneratorCommand,
    ThrottleSetpoint,
    ValveCommand,
    Watchdog,
    command_crc,
    crc8,
    decode_command,
    encode_command,
)
from bench.can.dbc import COMMAND_IDS, DBC_PATH, STATUS_IDS, build_database, dbc_text, load_dbc
from bench.can.frames import encode_status
from bench.can.interfaces import ensure_multicast_route, parse_interface

__all__ = [
    "REASONS", "BrakeCommand", "CanBridge", "CanParams", "Command", "CommandSender", "CommandState",
    "Rejection", "RunControl", "SafeState", "SignalGeneratorCommand", "ThrottleSetpoint", "ValveCommand",
    "Watchdog", "command_crc", "crc8", "decode_command", "encode_command", "COMMAND_IDS", "DBC_PATH",
    "STATUS_IDS", "build_database", "dbc_text", "load_dbc", "encode_status", "ensure_multicast_route",
    "parse_interface",
]
