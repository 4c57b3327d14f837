"""ECUMaster EMU Pro / EMU Black CSV export.

Layout (UltraLog's docs/FORMAT_SPECIFICATIONS.md, checked on a real export,
../shared/data/ecu_logs/2025_1218_1904.csv): a header row whose first column is ``TIME`` (s
since the log's start), the channels named by their paths (``engine/rpm``, ``sensors/tps1``),
';'-separated with a decimal comma or point, or tab-separated with a decimal point. Channels
of lower rates leave their cells empty between readings; each holds its last reading (NaN
before its first). The export has no units; the family's column map gives them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bench.review.formats import NativeTable, Reader, fail
from bench.review.formats._text import parse_body, text_of

FORMAT = "ECUMaster CSV"
#: the shipped column maps of this format's family (bench/review/maps/)
READER_MAPS = ("ecumaster",)


def _first_line(head: bytes) -> str:
    return head.split(b"\n", 1)[0].decode("latin-1").lstrip("\ufeff\xef\xbb\xbf").rstrip("\r")


def sniff(path: Path, head: bytes) -> bool:
    line = _first_line(head)
    for sep in (";", "\t"):
        cells = line.split(sep)
        if len(cells) > 1 and cells[0].strip() == "TIME" and any("/" in c for c in cells[1:]):
            return True
    return False


def _decimal(body: str, sep: str) -> str:
    if sep != ";":
        return "."
    sample = body[:1 << 16]
    return "," if sample.count(",") > sample.count(".") else "."


def fill_forward(v: np.ndarray) -> np.ndarray:
    """Each NaN takes the last finite value before it (NaN before the first)."""
    ok = np.isfinite(v)
    idx = np.where(ok, np.arange(len(v)), -1)
    np.maximum.accumulate(idx, out=idx)
    return np.where(idx >= 0, v[np.clip(idx, 0, None)], np.nan)


def read(path: Path) -> NativeTable:
    path = Path(path)
    text = text_of(path, FORMAT)
    head, _, body = text.partition("\n")
    head = head.rstrip("\r").lstrip("\ufeff")
    sep = ";" if ";" in head else "\t"
    names = [c.strip() for c in head.split(sep)]
    if names[0] != "TIME":
        raise fail(path, FORMAT, f"the first column is {names[0]!r}; an ECUMaster export starts with TIME")
    cols = parse_body(path, FORMAT, body, names, sep, _decimal(body, sep))
    t = cols.pop("TIME")
    keep = np.isfinite(t)
    if not keep.any():
        raise fail(path, FORMAT, "no row has a number in TIME")
    t = t[keep]
    cols = {k: fill_forward(v[keep]) for k, v in cols.items()}
    return NativeTable(FORMAT, t, cols, {k: "" for k in cols}, {"delimiter": repr(sep), "channels": str(len(cols))},
                       family_map=READER_MAPS)


READER = Reader("ecumaster", "ECUMaster EMU Pro/Black CSV export (TIME + channel paths)", sniff, read, maps=READER_MAPS)
