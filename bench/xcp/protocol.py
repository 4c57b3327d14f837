"""ASAM MCD-1 XCP 1.x protocol layer of the bench's slave: command codes, error codes, packet
building. Transport-independent (bench.xcp.transport frames it for UDP and CAN); the slave's
behaviour is in bench.xcp.slave.

Byte order Intel (little-endian), address granularity BYTE, one CTO per packet.
"""

from __future__ import annotations

import struct
from enum import IntEnum


class Cmd(IntEnum):
    CONNECT = 0xFF
    DISCONNECT = 0xFE
    GET_STATUS = 0xFD
    SYNCH = 0xFC
    GET_COMM_MODE_INFO = 0xFB
    GET_ID = 0xFA
    SET_REQUEST = 0xF9
    GET_SEED = 0xF8
    UNLOCK = 0xF7
    SET_MTA = 0xF6
    UPLOAD = 0xF5
    SHORT_UPLOAD = 0xF4
    BUILD_CHECKSUM = 0xF3
    TRANSPORT_LAYER_CMD = 0xF2
    USER_CMD = 0xF1
    DOWNLOAD = 0xF0
    DOWNLOAD_NEXT = 0xEF
    DOWNLOAD_MAX = 0xEE
    SHORT_DOWNLOAD = 0xED
    MODIFY_BITS = 0xEC
    SET_CAL_PAGE = 0xEB
    GET_CAL_PAGE = 0xEA
    GET_PAG_PROCESSOR_INFO = 0xE9
    GET_SEGMENT_INFO = 0xE8
    GET_PAGE_INFO = 0xE7
    SET_SEGMENT_MODE = 0xE6
    GET_SEGMENT_MODE = 0xE5
    COPY_CAL_PAGE = 0xE4
    CLEAR_DAQ_LIST = 0xE3
    SET_DAQ_PTR = 0xE2
    WRITE_DAQ = 0xE1
    SET_DAQ_LIST_MODE = 0xE0
    GET_DAQ_LIST_MODE = 0xDF
    START_STOP_DAQ_LIST = 0xDE
    START_STOP_SYNCH = 0xDD
    GET_DAQ_CLOCK = 0xDC
    READ_DAQ = 0xDB
    GET_DAQ_PROCESSOR_INFO = 0xDA
    GET_DAQ_RESOLUTION_INFO = 0xD9
    GET_DAQ_LIST_INFO = 0xD8
    GET_DAQ_EVENT_INFO = 0xD7
    FREE_DAQ = 0xD6
    ALLOC_DAQ = 0xD5
    ALLOC_ODT = 0xD4
    ALLOC_ODT_ENTRY = 0xD3


class Err(IntEnum):
    CMD_SYNCH = 0x00
    CMD_BUSY = 0x10
    DAQ_ACTIVE = 0x11
    PGM_ACTIVE = 0x12
    CMD_UNKNOWN = 0x20
    CMD_SYNTAX = 0x21
    OUT_OF_RANGE = 0x22
    WRITE_PROTECTED = 0x23
    ACCESS_DENIED = 0x24
    ACCESS_LOCKED = 0x25
    PAGE_NOT_VALID = 0x26
    MODE_NOT_VALID = 0x27
    SEGMENT_NOT_VALID = 0x28
    SEQUENCE = 0x29
    DAQ_CONFIG = 0x2A
    MEMORY_OVERFLOW = 0x30
    GENERIC = 0x31
    VERIFY = 0x32
    RESOURCE_TEMPORARY_NOT_ACCESSIBLE = 0x33
    SUBCMD_UNKNOWN = 0x34


class Resource(IntEnum):
    """Resource bits (CONNECT's RESOURCE, GET_STATUS's protection, GET_SEED/UNLOCK)."""

    CAL_PAG = 0x01
    DAQ = 0x04
    STIM = 0x08
    PGM = 0x10


PID_RES, PID_ERR, PID_EV, PID_SERV = 0xFF, 0xFE, 0xFD, 0xFC

# GET_DAQ_RESOLUTION_INFO timestamp unit codes (DAQ_TIMESTAMP_UNIT_*)
TS_UNIT_1US = 0x3
# A2L/GET_DAQ_EVENT_INFO time unit codes: exponent of 10 from 1 ns
TIME_UNITS_S = {0: 1e-9, 1: 1e-8, 2: 1e-7, 3: 1e-6, 4: 1e-5, 5: 1e-4, 6: 1e-3, 7: 1e-2, 8: 1e-1, 9: 1.0}


class XcpError(Exception):
    """A command answered with an ERR packet (``code``: an :class:`Err`)."""

    def __init__(self, code: Err, text: str = "") -> None:
        super().__init__(f"{Err(code).name}: {text}" if text else Err(code).name)
        self.code = Err(code)


def res(*payload: bytes | int) -> bytes:
    out = bytearray([PID_RES])
    for p in payload:
        out += bytes([p]) if isinstance(p, int) else p
    return bytes(out)


def err(code: int) -> bytes:
    return bytes([PID_ERR, code])


def u16(v: int) -> bytes:
    return struct.pack("<H", v & 0xFFFF)


def u32(v: int) -> bytes:
    return struct.pack("<I", v & 0xFFFFFFFF)


def need(packet: bytes, n: int) -> None:
    """A command shorter than its layout is malformed (ERR_CMD_SYNTAX)."""
    if len(packet) < n:
        raise XcpError(Err.CMD_SYNTAX, f"{Cmd(packet[0]).name} needs {n} bytes, got {len(packet)}")


def time_cycle(period_s: float) -> tuple[int, int]:
    """(TIME_CYCLE, TIME_UNIT) for a period: the largest unit with a whole cycle count <= 255."""
    for unit in sorted(TIME_UNITS_S, reverse=True):
        n = period_s / TIME_UNITS_S[unit]
        if 1 <= round(n) <= 255 and abs(n - round(n)) < 1e-6 * n:
            return int(round(n)), unit
    raise ValueError(f"period {period_s!r} s cannot be expressed as an XCP event cycle")
