"""MegaLogViewer text log (``.msl``: Megasquirt, Speeduino and rusEFI via TunerStudio).

Layout: a few quoted preamble lines (the firmware signature, ``"Capture Date: ..."``), then a
tab-separated header row that starts with ``Time``, a row of units, and the data rows
(tab-separated, decimal point). ``MARK`` lines (markers a user set while logging) are kept in
the metadata.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bench.review.formats import NativeTable, Reader, fail
from bench.review.formats._text import parse_body, text_of

FORMAT = "MegaLogViewer MSL"
#: the shipped column maps of this format's family (bench/review/maps/)
READER_MAPS = ("speeduino",)


def _header_at(lines: list[str]) -> int | None:
    for i, ln in enumerate(lines[:50]):
        cells = ln.split("\t")
        if len(cells) > 1 and cells[0].strip() == "Time":
            return i
        if ln.strip() and not ln.lstrip().startswith('"'):
            return None
    return None


def sniff(path: Path, head: bytes) -> bool:
    if not head.lstrip().startswith(b'"') and not head.startswith(b"Time\t"):
        return False
    return _header_at(head.decode("latin-1").splitlines()) is not None


def read(path: Path) -> NativeTable:
    path = Path(path)
    lines = text_of(path, FORMAT).splitlines()
    h = _header_at(lines)
    if h is None:
        raise fail(path, FORMAT, "no tab-separated header row starting with 'Time' after the quoted preamble")
    preamble = [ln.strip().strip('"') for ln in lines[:h] if ln.strip()]
    names = [c.strip() for c in lines[h].split("\t")]
    unit_cells = lines[h + 1].split("\t") if h + 1 < len(lines) else []
    units = {n: (unit_cells[i].strip() if i < len(unit_cells) else "") for i, n in enumerate(names)}
    data = [ln for ln in lines[h + 2:] if ln.strip() and not ln.startswith("MARK")]
    marks = [ln.strip() for ln in lines[h + 2:] if ln.startswith("MARK")]
    cols = parse_body(path, FORMAT, "\n".join(data), names, "\t")
    t = cols.pop(names[0])
    keep = np.isfinite(t)
    if not keep.any():
        raise fail(path, FORMAT, "no row has a number in Time")
    units.pop(names[0], None)
    meta = {f"preamble {i + 1}": p for i, p in enumerate(preamble)}
    if marks:
        meta["markers"] = "; ".join(marks[:20])
    return NativeTable(FORMAT, t[keep], {k: v[keep] for k, v in cols.items()}, units, meta, family_map=READER_MAPS)


READER = Reader("msl", "MegaLogViewer text log (.msl: quoted preamble, Time header, units row)", sniff, read, maps=READER_MAPS)
