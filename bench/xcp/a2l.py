"""The A2L (ASAM MCD-2 MC, ASAP2 1.71) of the bench's XCP slave: ``bench xcp a2l [EXPERIMENT]``.

What it holds, all from the build (addresses as ``bench.xcp.memory`` lays them out):

* a MEASUREMENT per catalogue signal of the bench that is a number (FLOAT64_IEEE at its ECU_ADDRESS, or with
  ``float32`` its FLOAT32_IEEE copy; the catalogue's unit and range, read-only), with the DAQ event
  channels it may be measured on;
* a CHARACTERISTIC (VALUE) per calibratable parameter (``bench.xcp.calibration``) with its declared
  range as limits (a fault switch is a UBYTE with a verbal table);
* COMPU_METHODs (one identity RAT_FUNC per unit; TAB_VERB for the switches), RECORD_LAYOUTs;
* the calibration MEMORY_SEGMENT with its two pages (working, reference) in IF_DATA XCP;
* IF_DATA XCP: PROTOCOL_LAYER, DAQ (dynamic; TIMESTAMP_SUPPORTED 1 us; one EVENT per loop task
  rate), XCP_ON_UDP_IP or XCP_ON_TCP_IP (127.0.0.1 and the port) and XCP_ON_CAN (the DBC's XCP identifiers);
* GROUPs by part (engine, ecu, brake, ...) for the tools' browsers;
* the A2ML block that declares the IF_DATA XCP (bench.xcp.a2ml).

Only the configured bench: a MEASUREMENT for each signal the built bench has (its parts' outputs
and the loop's own signals; a Diesel's A2L has no SI-only signal, an SI bench's no ``turbo.*`` or
``hybrid.*``), at the address the build gives it (addresses do not move with the configuration),
and the characteristics of ``bench.xcp.calibration``.

Identifiers: at most ``MAX_IDENT`` (32) characters, the ASAP2 limit older tools keep
(:func:`a2l_name`). A longer dotted name has its leading components shortened, left to right, until
it fits: a component of several ``_`` words to their initials (``wall_wetting`` -> ``ww``), a
one-word component to its first three letters (``engine`` -> ``eng``); the last component is kept.
If that is not enough, the name is its first 25 characters, ``_`` and 6 hex digits of the full
name's CRC-32. The full name begins the LONG_IDENTIFIER of every shortened object. Two objects
with one identifier are an error at generation (none in the shipped build: tested).
"""

from __future__ import annotations

import math
import re
import zlib

from bench import signals as catalogue
from bench.version import __version__
from bench.xcp.a2ml import a2ml
from bench.xcp.calibration import SWITCH_TEXT, bench_signals, characteristics
from bench.xcp.memory import (CALIBRATION_BASE, EPK_ADDRESS, SLOT, epk, measurement_address,
                              measurement_names)
from bench.xcp.can import xcp_ids
from bench.xcp.protocol import time_cycle
from bench.xcp.slave import CHECKSUM_TYPE, MAX_CHECKSUM_BLOCK, MAX_DAQ, MAX_ODT_ENTRY_SIZE, default_events
from bench.xcp.transport import CAN_MAX, DEFAULT_UDP_PORT, UDP_MAX_CTO, UDP_MAX_DTO

OPTIONAL_CMDS = ("GET_COMM_MODE_INFO", "GET_ID", "GET_SEED", "UNLOCK", "SET_MTA", "UPLOAD", "SHORT_UPLOAD",
                 "BUILD_CHECKSUM", "DOWNLOAD", "SHORT_DOWNLOAD", "SET_CAL_PAGE", "GET_CAL_PAGE", "GET_PAG_PROCESSOR_INFO",
                 "COPY_CAL_PAGE", "SET_DAQ_PTR", "WRITE_DAQ", "SET_DAQ_LIST_MODE",
                 "GET_DAQ_LIST_MODE", "START_STOP_DAQ_LIST", "START_STOP_SYNCH", "GET_DAQ_CLOCK",
                 "GET_DAQ_PROCESSOR_INFO", "GET_DAQ_RESOLUTION_INFO", "GET_DAQ_EVENT_INFO", "FREE_DAQ",
                 "ALLOC_DAQ", "ALLOC_ODT", "ALLOC_ODT_ENTRY")
BIG = 1.0e12  # a limit the catalogue leaves open
MAX_IDENT = 32  # characters of an A2L identifier (ASAP2 1.5's limit, which older tools keep)


def _abbreviation(component: str) -> str:
    words = [w for w in component.split("_") if w]
    return "".join(w[0] for w in words) if len(words) > 1 else component[:3]


def a2l_name(name: str) -> str:
    """The A2L identifier of a signal or setting ``name`` (the rule in the module docstring)."""
    if len(name) <= MAX_IDENT:
        return name
    parts = name.split(".")
    for i in range(len(parts) - 1):
        parts[i] = _abbreviation(parts[i])
        short = ".".join(parts)
        if len(short) <= MAX_IDENT:
            return short
    return f"{name[:25]}_{zlib.crc32(name.encode()) & 0xFFFFFF:06X}"


def a2l_names(names) -> dict[str, str]:
    """``a2l_name`` of each of ``names``; ValueError naming both when two get one identifier."""
    out: dict[str, str] = {}
    seen: dict[str, str] = {}
    for n in names:
        short = a2l_name(n)
        if short in seen and seen[short] != n:
            raise ValueError(f"A2L identifier {short!r} for both {seen[short]!r} and {n!r}")
        seen[short] = n
        out[n] = short
    return out


def _long(name: str, short: str, description: str) -> str:
    return _q(description if short == name else f"{name}: {description}")


def _q(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _num(v: float) -> str:
    if not math.isfinite(v):
        v = BIG if v > 0 else -BIG
    return repr(float(v))


def _cm_name(unit: str) -> str:
    return "CM_" + (re.sub(r"[^A-Za-z0-9_]", lambda m: {"/": "_per_", "%": "pct", "-": "none"}.get(m.group(), "_"),
                           unit) or "none")


def can_ids() -> tuple[int, int] | None:
    """(master -> slave, slave -> master) CAN identifiers of XCP in the bench's DBC."""
    return xcp_ids()  # (None: the DBC has no XCP frames)


def if_data_xcp(events, *, udp_port: int, can: tuple[int, int] | None, max_cto: int = UDP_MAX_CTO,
                max_dto: int = UDP_MAX_DTO, tcp_port: int | None = None) -> str:
    ev = []
    for i, e in enumerate(events):
        cycle, unit = time_cycle(e.period_s)
        short = re.sub(r"[^A-Za-z0-9_]", "", e.name)[:8]
        ev.append(f"      /begin EVENT {_q(e.name)} {_q(short)} {i} DAQ 0xFF {cycle} {unit} {0xFF - i}\n"
                  "      /end EVENT")
    cmds = "\n".join(f"      OPTIONAL_CMD {c}" for c in OPTIONAL_CMDS)
    lines = [
        "    /begin IF_DATA XCP",
        "      /begin PROTOCOL_LAYER",
        f"        0x0104 1000 1000 0 0 0 0 0 {max_cto} {max_dto} BYTE_ORDER_MSB_LAST ADDRESS_GRANULARITY_BYTE",
        cmds,
        "      /end PROTOCOL_LAYER",
        "      /begin DAQ",
        f"        DYNAMIC {MAX_DAQ} {len(events)} 0 OPTIMISATION_TYPE_DEFAULT ADDRESS_EXTENSION_FREE "
        f"IDENTIFICATION_FIELD_TYPE_ABSOLUTE GRANULARITY_ODT_ENTRY_SIZE_DAQ_BYTE {MAX_ODT_ENTRY_SIZE} "
        "NO_OVERLOAD_INDICATION",
        "        PRESCALER_SUPPORTED",
        "        /begin TIMESTAMP_SUPPORTED",
        "          0x1 SIZE_DWORD UNIT_1US TIMESTAMP_FIXED",
        "        /end TIMESTAMP_SUPPORTED",
        *ev,
        "      /end DAQ",
        *(["      /begin XCP_ON_TCP_IP", f"        0x0104 {tcp_port} ADDRESS \"127.0.0.1\"", "      /end XCP_ON_TCP_IP"]
          if tcp_port is not None else
          ["      /begin XCP_ON_UDP_IP", f"        0x0104 {udp_port} ADDRESS \"127.0.0.1\"", "      /end XCP_ON_UDP_IP"]),
    ]
    if can is not None:
        lines += [
            "      /begin XCP_ON_CAN",
            f"        0x0104 CAN_ID_MASTER 0x{can[0]:X} CAN_ID_SLAVE 0x{can[1]:X} BAUDRATE 500000",
            "        /begin PROTOCOL_LAYER",
            f"          0x0104 1000 1000 0 0 0 0 0 {CAN_MAX} {CAN_MAX} BYTE_ORDER_MSB_LAST ADDRESS_GRANULARITY_BYTE",
            "        /end PROTOCOL_LAYER",
            "      /end XCP_ON_CAN",
        ]
    lines.append("    /end IF_DATA")
    return "\n".join(lines)


def generate(params, *, dt_s: float = 1e-3, udp_port: int = DEFAULT_UDP_PORT, log_rate_Hz: float | None = None,
             name: str = "bench", float32: bool = False, signals=None, tcp_port: int | None = None) -> str:
    """The A2L text for benches built from ``params`` (a ``BenchParams``); ``float32``: the
    measurements as their FLOAT32_IEEE copies (for XCP on CAN, whose ODTs hold 7 data bytes);
    ``signals``: the names of the signals the bench has (default: ``bench_signals(params)``);
    ``tcp_port``: the slave is on XCP on TCP there (IF_DATA XCP_ON_TCP_IP instead of UDP)."""
    mtype, msize = ("FLOAT32_IEEE", 4) if float32 else ("FLOAT64_IEEE", SLOT)
    rate = float(log_rate_Hz if log_rate_Hz is not None else params.daq.rate_Hz)
    events = default_events(dt_s, rate)
    chars = characteristics(params)
    layout = measurement_names()  # the addresses
    have = set(bench_signals(params) if signals is None else signals)
    names = tuple(n for n in layout if n in have)
    ident = a2l_names([*names, *(c.name for c in chars)])
    by = catalogue.BY_NAME
    units = sorted({by[n].unit for n in names} | {c.unit for c in chars if c.kind == "f8"})
    out: list[str] = [
        "ASAP2_VERSION 1 71",
        f"/begin PROJECT {name} {_q('engine dyno and TES bench emulator (bench ' + __version__ + ')')}",
        "  /begin HEADER " + _q(f"experiment {params.experiment.name}, kind {params.experiment.kind}"),
        f"    VERSION {_q(__version__)}",
        "  /end HEADER",
        f"  /begin MODULE {name} {_q('bench XCP slave: catalogue signals and calibratable parameters')}",
        a2ml(),
        "    /begin MOD_PAR " + _q("bench"),
        f"      EPK {_q(epk())}",
        f"      ADDR_EPK 0x{EPK_ADDRESS:X}",
        f"      /begin MEMORY_SEGMENT CalibrationPages {_q('characteristics: page 0 working, 1 reference')} "
        f"DATA RAM INTERN 0x{CALIBRATION_BASE:X} 0x{SLOT * len(chars):X} -1 -1 -1 -1 -1",
        "        /begin IF_DATA XCP",
        "          /begin SEGMENT 0 2 0 0 0",
        f"            /begin CHECKSUM {CHECKSUM_TYPE} MAX_BLOCK_SIZE 0x{MAX_CHECKSUM_BLOCK:X}",
        "            /end CHECKSUM",
        "            /begin PAGE 0 ECU_ACCESS_DONT_CARE XCP_READ_ACCESS_DONT_CARE XCP_WRITE_ACCESS_DONT_CARE",
        "            /end PAGE",
        "            /begin PAGE 1 ECU_ACCESS_DONT_CARE XCP_READ_ACCESS_DONT_CARE XCP_WRITE_ACCESS_NOT_ALLOWED",
        "            /end PAGE",
        "          /end SEGMENT",
        "        /end IF_DATA",
        "      /end MEMORY_SEGMENT",
        f"      /begin MEMORY_SEGMENT Measurements {_q('catalogue signals after the last physics step')} "
        f"VARIABLES RAM INTERN 0x{measurement_address(layout[0], layout, float32=float32):X} "
        f"0x{msize * len(layout):X} -1 -1 -1 -1 -1",
        "      /end MEMORY_SEGMENT",
        "    /end MOD_PAR",
        "    /begin MOD_COMMON " + _q("Intel byte order"),
        "      BYTE_ORDER MSB_LAST",
        *(f"      ALIGNMENT_{t} 1" for t in ("BYTE", "WORD", "LONG", "INT64", "FLOAT32_IEEE", "FLOAT64_IEEE")),
        "    /end MOD_COMMON",
        if_data_xcp(events, udp_port=udp_port, can=can_ids(), tcp_port=tcp_port),
    ]
    for u in units:
        out += [f"    /begin COMPU_METHOD {_cm_name(u)} {_q('identity, ' + u)} RAT_FUNC \"%12.6\" {_q(u)}",
                "      COEFFS 0 1 0 0 0 1",
                "    /end COMPU_METHOD"]
    vtab = " ".join(f"{k} {_q(v)}" for k, v in SWITCH_TEXT.items())
    out += [f"    /begin COMPU_METHOD CM_fault_switch {_q('fault switch')} TAB_VERB \"%3.0\" \"\"",
            "      COMPU_TAB_REF VT_fault_switch",
            "    /end COMPU_METHOD",
            f"    /begin COMPU_VTAB VT_fault_switch {_q('fault switch')} TAB_VERB {len(SWITCH_TEXT)} {vtab}",
            "    /end COMPU_VTAB",
            "    /begin RECORD_LAYOUT RL_FLOAT64 FNC_VALUES 1 FLOAT64_IEEE ROW_DIR DIRECT",
            "    /end RECORD_LAYOUT",
            "    /begin RECORD_LAYOUT RL_UBYTE FNC_VALUES 1 UBYTE ROW_DIR DIRECT",
            "    /end RECORD_LAYOUT"]
    event_list = " ".join(f"EVENT 0x{i:X}" for i in range(len(events)))
    for n in names:
        s = by[n]
        out += [f"    /begin MEASUREMENT {ident[n]} {_long(n, ident[n], s.description)} {mtype} {_cm_name(s.unit)} 0 0 "
                f"{_num(s.minimum)} {_num(s.maximum)}",
                f"      ECU_ADDRESS 0x{measurement_address(n, layout, float32=float32):X}",
                f"      PHYS_UNIT {_q(s.unit)}",
                "      /begin IF_DATA XCP",
                f"        /begin DAQ_EVENT VARIABLE /begin AVAILABLE_EVENT_LIST {event_list} /end AVAILABLE_EVENT_LIST "
                f"/begin DEFAULT_EVENT_LIST EVENT 0x{len(events) - 1:X} /end DEFAULT_EVENT_LIST /end DAQ_EVENT",
                "      /end IF_DATA",
                "    /end MEASUREMENT"]
    for i, c in enumerate(chars):
        address = CALIBRATION_BASE + SLOT * i
        lo = math.nextafter(c.lower, math.inf) if c.lower_open else c.lower
        if c.kind == "u1":
            rl, cm, unit = "RL_UBYTE", "CM_fault_switch", ""
        else:
            rl, cm, unit = "RL_FLOAT64", _cm_name(c.unit), c.unit
        out += [f"    /begin CHARACTERISTIC {ident[c.name]} {_long(c.name, ident[c.name], c.description)} VALUE 0x{address:X} {rl} 0 {cm} "
                f"{_num(lo)} {_num(c.upper)}",
                f"      PHYS_UNIT {_q(unit)}",
                "    /end CHARACTERISTIC"]
    groups: dict[str, tuple[list[str], list[str]]] = {}
    for n in names:
        groups.setdefault(n.split(".", 1)[0], ([], []))[0].append(n)
    for c in chars:
        groups.setdefault(c.name.split(".", 1)[0], ([], []))[1].append(c.name)
    for g, (meas, cal) in groups.items():
        out.append(f"    /begin GROUP {g} {_q(g)} ROOT")
        if cal:
            out += ["      /begin REF_CHARACTERISTIC", *(f"        {ident[c]}" for c in cal),
                    "      /end REF_CHARACTERISTIC"]
        if meas:
            out += ["      /begin REF_MEASUREMENT", *(f"        {ident[m]}" for m in meas), "      /end REF_MEASUREMENT"]
        out.append("    /end GROUP")
    out += ["  /end MODULE", "/end PROJECT", ""]
    return "\n".join(out)
