"""AiM XRK / XRZ log (MXP, MXG, MXL2, EVO5, MyChron5), read by the ``libxrk`` package.

libxrk returns each channel on its own time codes (ms) with its unit in the field metadata;
the table's time base is the union of them, in s from the first, and each channel holds its
last reading (NaN before its first). AiM channel names follow the logger's configuration, so
there is no family map: give ``--map`` (docs/log-formats.md). Detected by the ``<hCNF`` tag at
the file's start (XRK) or the ``.xrz`` suffix (zlib-compressed XRK).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bench.review.formats import NativeTable, Reader, fail, hold_last

FORMAT = "AiM XRK"
MAGIC = b"<hCNF"


def sniff(path: Path, head: bytes) -> bool:
    return head.startswith(MAGIC)


def read(path: Path) -> NativeTable:
    from libxrk import aim_xrk  # noqa: PLC0415 - a compiled parser; loaded only for AiM logs

    path = Path(path)
    if path.suffix.lower() != ".xrz" and not path.read_bytes()[:5] == MAGIC:
        raise fail(path, FORMAT, f"wrong magic {path.read_bytes()[:5]!r} (an XRK file starts with {MAGIC!r})")
    try:
        log = aim_xrk(str(path))
    except Exception as exc:  # noqa: BLE001 - libxrk raises many kinds for a damaged file
        raise fail(path, FORMAT, f"damaged or truncated: {type(exc).__name__}: {exc}") from None
    chans = []
    for name, table in log.channels.items():
        if table.num_rows == 0 or name not in table.column_names:
            continue
        tc = table.column("timecodes").to_numpy().astype(float) / 1000.0
        try:
            v = table.column(name).to_numpy(zero_copy_only=False).astype(float)
        except (TypeError, ValueError):
            continue
        meta = table.schema.field(name).metadata or {}
        chans.append((name, (meta.get(b"units") or b"").decode(errors="replace"), tc, v))
    if not chans:
        raise fail(path, FORMAT, "no channel holds samples")
    t = np.unique(np.concatenate([c[2] for c in chans]))
    t0 = t[0]
    cols = {n: hold_last(t, tc, v) for n, _, tc, v in chans}
    units = {n: u for n, u, _, _ in chans}
    meta = {str(k): str(v) for k, v in (log.metadata or {}).items()}
    return NativeTable(FORMAT, t - t0, cols, units, meta, family_map=None)


READER = Reader("xrk", "AiM XRK/XRZ log (libxrk)", sniff, read)
