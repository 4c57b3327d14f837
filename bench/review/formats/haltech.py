"""Haltech NSP CSV export.

Layout (Haltech NSP; UltraLog's docs/FORMAT_SPECIFICATIONS.md): a preamble that starts with
``%DataLog%`` and holds ``Key : Value`` lines (DataLogVersion, Software, Log Source, Log, ...)
and one block per channel (``Channel : RPM``, ``ID : 384``, ``Type : EngineSpeed``,
``DisplayMaxMin : 20000,0``), then comma-separated data rows: a clock time ``HH:MM:SS.mmm``
and one raw integer per channel, in the order of the channel blocks.

Each raw value is scaled by its channel's ``Type`` (``TYPES``, after the Haltech CAN broadcast
protocol's conversions): value = raw * scale + offset, in the type's unit. A type that is not
in the table is kept raw, and the table's notes say which. Time is the clock time in s from the
first row; a clock that wraps at midnight continues past 24 h.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from bench.review.formats import NativeTable, Reader, fail
from bench.review.formats._text import parse_body, text_of

FORMAT = "Haltech NSP CSV"
#: the shipped column maps of this format's family (bench/review/maps/)
READER_MAPS = ("haltech",)
MARKER = "%DataLog%"
# Type: (scale, offset, unit)
TYPES: dict[str, tuple[float, float, str]] = {
    "EngineSpeed": (1.0, 0.0, "rpm"),
    "AbsPressure": (0.1, 0.0, "kPa"),
    "Pressure": (0.1, -101.3, "kPa"),  # gauge pressure: raw / 10 - 101.3 (kPa above atmosphere)
    "Percentage": (0.1, 0.0, "%"),
    "Angle": (0.1, 0.0, "deg"),
    "BatteryVoltage": (0.001, 0.0, "V"),
    "Temperature": (0.1, 0.0, "K"),
    "Speed": (0.1, 0.0, "km/h"),
    "AFR": (0.001, 0.0, "-"),  # Haltech's "AFR" type is lambda x 1000
    "Flow": (1.0, 0.0, "cc/min"),
    "Time_us": (0.001, 0.0, "ms"),  # injector times: us -> ms
    "Time_ms": (1.0, 0.0, "ms"),
    "Time_ms_as_s": (0.001, 0.0, "s"),
    "Time_s": (1.0, 0.0, "s"),
    "Decibel": (0.01, 0.0, "dB"),
    "Gear": (1.0, 0.0, ""),
    "Raw": (1.0, 0.0, ""),
}
CLOCK = re.compile(r"^\s*\d{1,2}:\d{2}:\d{2}(\.\d+)?\s*(,|$)")
KEY_VALUE = re.compile(r"^\s*([^:]+?)\s*:\s*(.*?)\s*$")
DAY_S = 86400.0


def sniff(path: Path, head: bytes) -> bool:
    return head.lstrip(b"\xef\xbb\xbf \r\n\t").startswith(MARKER.encode())


def read(path: Path) -> NativeTable:
    path = Path(path)
    text = text_of(path, FORMAT)
    lines = text.splitlines()
    meta: dict[str, str] = {}
    chans: list[dict[str, str]] = []
    first = None
    for i, ln in enumerate(lines):
        s = ln.strip()
        if not s or s == MARKER:
            continue
        if CLOCK.match(s):
            first = i
            break
        m = KEY_VALUE.match(s)
        if not m:
            raise fail(path, FORMAT, f"line {i + 1} {s[:60]!r} is neither 'Key : Value' nor a data row (HH:MM:SS.mmm,...)")
        key, value = m.group(1), m.group(2)
        if key == "Channel":
            chans.append({"Channel": value})
        elif chans and key in ("ID", "Type", "DisplayMaxMin"):
            chans[-1][key] = value
        else:
            meta[key] = value
    if not chans:
        raise fail(path, FORMAT, "the preamble names no channel (no 'Channel : NAME' lines)")
    names = [c["Channel"] for c in chans]
    if first is None:
        raise fail(path, FORMAT, f"a preamble with {len(chans)} channels ({', '.join(names[:6])}) but no data rows")
    cols = parse_body(path, FORMAT, "\n".join(lines[first:]), ["time"] + names, ",", text_cols=(0,))
    clock = cols.pop("time")
    try:
        hms = np.array([c.split(":") for c in clock], dtype=float)
    except ValueError:
        bad = next(c for c in clock if not CLOCK.match(c + ","))
        raise fail(path, FORMAT, f"a data row's time {bad!r} is not a clock time HH:MM:SS.mmm") from None
    t = hms[:, 0] * 3600 + hms[:, 1] * 60 + hms[:, 2]
    t = t + DAY_S * np.r_[0, np.cumsum(np.diff(t) < -1.0)]  # past midnight
    t = t - t[0]
    units: dict[str, str] = {}
    unknown = []
    for c, key in zip(chans, list(cols), strict=True):
        typ = c.get("Type", "Raw")
        scale, offset, unit = TYPES.get(typ, (1.0, 0.0, ""))
        if typ not in TYPES:
            unknown.append(f"{key} ({typ})")
        cols[key] = cols[key] * scale + offset
        units[key] = unit
    notes = ["channel types bench does not know, kept raw: " + ", ".join(unknown)] if unknown else []
    meta["channels"] = str(len(chans))
    return NativeTable(FORMAT, t, cols, units, meta, family_map=READER_MAPS, notes=notes)


READER = Reader("haltech", "Haltech NSP CSV export (%DataLog% preamble, clock times, raw values scaled by Type)",
                sniff, read, maps=READER_MAPS)
