"""RomRaider logger CSV.

Layout (UltraLog's docs/FORMAT_SPECIFICATIONS.md, checked on a real log,
../shared/data/ecu_logs/romraiderlog_20251031_170713.csv): one header row, the first column
``Time`` (``Time (msec)`` in newer versions), every other column ``Name (unit)``; ','-separated
with a decimal point, or ';'-separated with a decimal comma. The units come from the names.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from bench.review.formats import NativeTable, Reader, fail
from bench.review.formats._text import parse_body, text_of

FORMAT = "RomRaider CSV"
#: the shipped column maps of this format's family (bench/review/maps/)
READER_MAPS = ("romraider", "romraider_plx")
NAME_UNIT = re.compile(r"^(.*?)\s*\(([^()]*)\)\s*$")
TIME_UNITS = {"msec": 1e-3, "ms": 1e-3, "sec": 1.0, "s": 1.0, "": 1e-3}  # "Time" alone: ms (RomRaider's clock)


def _cells(head: bytes) -> tuple[str, list[str]]:
    line = head.split(b"\n", 1)[0].decode("latin-1").lstrip("\ufeff\xef\xbb\xbf").rstrip("\r")
    sep = ";" if line.count(";") > line.count(",") else ","
    return sep, [c.strip() for c in line.split(sep)]


def sniff(path: Path, head: bytes) -> bool:
    _, cells = _cells(head)
    if len(cells) < 2 or not re.fullmatch(r"Time(\s*\((msec|ms|sec|s)\))?", cells[0]):
        return False
    return sum(bool(NAME_UNIT.match(c)) for c in cells[1:]) >= max(1, (len(cells) - 1) // 2)


def read(path: Path) -> NativeTable:
    path = Path(path)
    text = text_of(path, FORMAT)
    head, _, body = text.partition("\n")
    sep, cells = _cells(head.encode("latin-1", errors="replace"))
    names, units = [], {}
    for c in cells:
        m = NAME_UNIT.match(c)
        name, unit = (m.group(1), m.group(2).strip()) if m else (c, "")
        names.append(name)
        units[name] = unit
    decimal = "," if sep == ";" else "."
    cols = parse_body(path, FORMAT, body, names, sep, decimal)
    tname = names[0]
    t_unit = units.pop(tname)
    if t_unit.lower() not in TIME_UNITS:
        raise fail(path, FORMAT, f"time column unit {t_unit!r}; bench reads msec or sec")
    t = cols.pop(tname) * TIME_UNITS[t_unit.lower()]
    keep = np.isfinite(t)
    if not keep.any():
        raise fail(path, FORMAT, "no row has a number in the time column")
    return NativeTable(FORMAT, t[keep], {k: v[keep] for k, v in cols.items()}, units,
                       {"delimiter": repr(sep), "decimal": repr(decimal)}, family_map=READER_MAPS)


READER = Reader("romraider", "RomRaider logger CSV (Time + 'Name (unit)' columns)", sniff, read, maps=READER_MAPS)
