"""CAN (SPEC 10, 14, 17): the shipped DBC, status frames, E2E-protected commands, watchdog, BLF log,
any python-can interface (udp_multicast on loopback by default)."""

import importlib

# the names below, imported on first use (python-can and cantools cost ~0.6 s to import; a
# process that never touches CAN should not pay it)
_EXPORTS = {
    "CanBridge": "bench.can.bridge",
    "REASONS": "bench.can.commands",
    "BrakeCommand": "bench.can.commands",
    "CanParams": "bench.can.commands",
    "Command": "bench.can.commands",
    "FaultCommand": "bench.can.commands",
    "CommandSender": "bench.can.commands",
    "CommandState": "bench.can.commands",
    "Rejection": "bench.can.commands",
    "RunControl": "bench.can.commands",
    "SafeState": "bench.can.commands",
    "SetSetting": "bench.can.commands",
    "SignalGeneratorCommand": "bench.can.commands",
    "ThrottleSetpoint": "bench.can.commands",
    "ValveCommand": "bench.can.commands",
    "Watchdog": "bench.can.commands",
    "KeepAlive": "bench.can.commands",
    "Synchronised": "bench.can.commands",
    "Unconfirmed": "bench.can.commands",
    "command_crc": "bench.can.commands",
    "crc16": "bench.can.commands",
    "decode_command": "bench.can.commands",
    "encode_command": "bench.can.commands",
    "COMMAND_IDS": "bench.can.dbc",
    "DBC_PATH": "bench.can.dbc",
    "STATUS_IDS": "bench.can.dbc",
    "build_database": "bench.can.dbc",
    "dbc_text": "bench.can.dbc",
    "load_dbc": "bench.can.dbc",
    "encode_status": "bench.can.frames",
    "decode_status": "bench.can.frames",
    "NOT_AVAILABLE": "bench.can.dbc",
    "CanConfig": "bench.can.interfaces",
    "FROM_PYTHON_CAN_CONFIG": "bench.can.interfaces",
    "ensure_multicast_route": "bench.can.interfaces",
    "open_bus": "bench.can.interfaces",
    "open_check": "bench.can.interfaces",
    "parse_interface": "bench.can.interfaces",
    "parse_spec": "bench.can.interfaces",
    "BenchUdpMulticastBus": "bench.can.udp",
}


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'bench.can' has no attribute {name!r}")


__all__ = [
    "REASONS", "BrakeCommand", "CanBridge", "CanParams", "Command", "CommandSender", "CommandState", "FaultCommand",
    "Rejection", "RunControl", "SafeState", "SetSetting", "SignalGeneratorCommand", "ThrottleSetpoint", "ValveCommand",
    "Watchdog", "KeepAlive", "Synchronised", "Unconfirmed", "command_crc", "crc16", "decode_command", "encode_command",
    "COMMAND_IDS", "DBC_PATH", "STATUS_IDS", "build_database", "dbc_text", "load_dbc", "encode_status", "decode_status",
    "NOT_AVAILABLE",
    "CanConfig", "FROM_PYTHON_CAN_CONFIG", "ensure_multicast_route", "open_bus", "open_check", "parse_interface",
    "parse_spec", "BenchUdpMulticastBus",
]
