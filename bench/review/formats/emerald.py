"""Emerald ECU log (K6, M3D): a ``.lg1`` data file and its ``.lg2`` channel list.

Layout, from what UltraLog's Emerald parser shows of it, checked on a real log
(../shared/data/ecu_logs/emerald_idle_and_rev.lg1/.lg2):

* ``.lg2`` (text): ``[chan1]`` .. ``[chan8]`` sections, each followed by a line with the channel
  id logged in that slot; a ``[ValU]`` section whose second value is the pressure unit the
  logger was set to (1 = kPa, otherwise mbar);
* ``.lg1`` (binary, little-endian): 24-byte records: the time as an OLE date (f64, days since
  1899-12-30) and the eight slots as u16.

Channel ids -> name, unit, scale: ``CHANNELS`` (value = raw * scale + offset). The ids marked
confirmed were checked against EM Soft by UltraLog's authors; the others are their estimates
from observed data, and bench says so in the table's notes when a log uses one.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from bench.review.formats import NativeTable, Reader, fail, read_all

FORMAT = "Emerald LG1/LG2"
#: the shipped column maps of this format's family (bench/review/maps/)
READER_MAPS = ("emerald",)
RECORD = np.dtype([("ole_day", "<f8"), ("slot", "<u2", (8,))])
DAY_S = 86400.0
#: plausible OLE dates of a log (1995 .. 2050)
OLE_MIN, OLE_MAX = 35000.0, 55000.0
# id: (name, unit, scale, offset, confirmed)
CHANNELS: dict[int, tuple[str, str, float, float, bool]] = {
    1: ("Lambda Sensor", "V", 0.001, 0.0, True),  # the K6's own narrowband input, in mV
    2: ("Air Temp", "C", 1.0, 0.0, False),
    3: ("MAP", "kPa", 0.1, 0.0, False),
    4: ("Lambda", "-", 0.001, 0.0, False),
    7: ("Oil Temp", "C", 1.0, 0.0, False),
    12: ("Load", "%", 0.1, 0.0, False),
    15: ("Boost PWM", "%", 0.1, 0.0, True),
    16: ("Speed", "km/h", 0.1, 0.0, False),
    17: ("Battery", "V", 0.01, 0.0, False),
    18: ("AFR Target", "AFR", 0.1, 0.0, False),
    19: ("Coolant Temp", "C", 1.0, 0.0, False),
    20: ("RPM", "rpm", 1.0, 0.0, True),
    22: ("Inj Pulse Width", "ms", 0.01, 0.0, False),
    24: ("Ignition Advance", "deg", 0.1, -50.0, True),
    26: ("Inj Duration", "%", 0.1, 0.0, True),
    31: ("Load Site", "", 1.0, 0.0, True),
    32: ("MAP", "kPa", None, 0.0, True),  # scale from the [ValU] pressure unit
    33: ("Barometric Pressure", "kPa", 0.1, 0.0, False),
    41: ("TPS", "%", 0.1, 0.0, True),
    45: ("AFR", "AFR", 0.1, 0.0, False),
    46: ("AFR", "AFR", 0.1, 0.0, False),
    47: ("Lambda", "-", 0.01, 0.0, False),
}
PRESSURE_SCALE = {1: 1.0}  # [ValU] pressure unit code -> kPa per stored unit; default mbar (0.1)
MBAR_SCALE = 0.1


def _pair(path: Path) -> tuple[Path, Path]:
    return path.with_suffix(".lg1"), path.with_suffix(".lg2")


def _lg2_like(text: str) -> bool:
    return sum(f"[chan{i}]" in text for i in range(1, 9)) >= 4


def sniff(path: Path, head: bytes) -> bool:
    if head[:64].lstrip().startswith(b"[chan") and _lg2_like(head.decode("latin-1")):
        return True  # the channel list itself
    if len(head) < 24:
        return False
    day = np.frombuffer(head[:8], "<f8")[0]
    if not OLE_MIN <= day <= OLE_MAX:
        return False
    if len(head) >= 32:
        day2 = np.frombuffer(head[24:32], "<f8")[0]
        if not abs(day2 - day) < 1.0:
            return False
    return _pair(path)[1].is_file()


def parse_lg2(path: Path, text: str) -> tuple[list[int], int | None]:
    slots: dict[int, int] = {}
    lines = [ln.strip() for ln in text.splitlines()]
    pressure = None
    for i, ln in enumerate(lines):
        m = re.fullmatch(r"\[chan(\d+)\]", ln)
        if m and i + 1 < len(lines):
            try:
                slots[int(m.group(1))] = int(lines[i + 1])
            except ValueError:
                raise fail(path, FORMAT, f"[chan{m.group(1)}] is followed by {lines[i + 1]!r}, not a channel id") from None
        if ln == "[ValU]" and i + 2 < len(lines) and lines[i + 2].isdigit():
            pressure = int(lines[i + 2])
    if sorted(slots) != list(range(1, 9)):
        raise fail(path, FORMAT, f"the channel list names slots {sorted(slots)}; an Emerald log has slots 1-8")
    return [slots[i] for i in range(1, 9)], pressure


def read(path: Path) -> NativeTable:
    path = Path(path)
    lg1, lg2 = _pair(path)
    for p, what in ((lg1, "data"), (lg2, "channel list")):
        if not p.is_file():
            raise fail(path, FORMAT, f"the {what} file {p.name} is missing; an Emerald log is a .lg1 and a .lg2 "
                                     "side by side")
    ids, pcode = parse_lg2(lg2, read_all(lg2).decode("latin-1"))
    d = read_all(lg1)
    notes: list[str] = []
    if not d:
        raise fail(lg1, FORMAT, "no data records (an empty .lg1)")
    if len(d) % RECORD.itemsize:
        notes.append(f"its last record is cut off ({len(d) % RECORD.itemsize} of {RECORD.itemsize} bytes): left out")
        d = d[:len(d) - len(d) % RECORD.itemsize]
        if not d:
            raise fail(lg1, FORMAT, "truncated: not one whole 24-byte record")
    rec = np.frombuffer(d, RECORD)
    day = rec["ole_day"]
    if not (np.all((day >= OLE_MIN) & (day <= OLE_MAX))):
        i = int(np.argmax((day < OLE_MIN) | (day > OLE_MAX)))
        raise fail(lg1, FORMAT, f"record {i} has time {day[i]!r}, not an OLE date of 1995-2050: not an Emerald "
                                ".lg1, or damaged")
    t = (day - day[0]) * DAY_S
    cols, units, guessed = {}, {}, []
    for slot, cid in enumerate(ids):
        name, unit, scale, offset, confirmed = CHANNELS.get(cid, (f"channel {cid}", "", 1.0, 0.0, False))
        if scale is None:
            scale = PRESSURE_SCALE.get(pcode, MBAR_SCALE)
        key = name if name not in cols else f"{name} (slot {slot + 1})"
        cols[key] = rec["slot"][:, slot] * scale + offset
        units[key] = unit
        if not confirmed:
            guessed.append(f"{key} (id {cid})")
    if guessed:
        notes.append("channel scalings not confirmed against EM Soft (estimates): " + ", ".join(guessed))
    meta = {"channel ids": ", ".join(map(str, ids)), "pressure unit": "kPa" if pcode == 1 else "mbar",
            "start (OLE date)": f"{day[0]:.6f}"}
    return NativeTable(FORMAT, t, cols, units, meta, family_map=READER_MAPS, notes=notes)


READER = Reader("emerald", "Emerald ECU log (.lg1 data + .lg2 channel list)", sniff, read, maps=READER_MAPS)
