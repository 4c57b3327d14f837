"""Link ECU log (``.llg``: G4, G4+, G4X).

Layout (little-endian), from UltraLog's docs/FORMAT_SPECIFICATIONS.md and checked block by
block on a real G4X log (../shared/data/ecu_logs/linklog.llg): the file is a chain of blocks,
each ``size (u32, the whole block) + a 3-letter tag + payload``: ``lf3`` (the file header,
"lf3" at offset 4), ``ld2`` (log metadata: ECU model, date, time, software version as UTF-16LE
text), ``lm1`` (markers), then one ``ds3`` block per channel. A ``ds3`` block holds the number of
samples (u32 at offset 7), the channel id (u32 at 0xD3), its name and unit (UTF-16LE, 200 bytes
each, from 0xD7) and is followed by that many ``(time f32 s, value f32)`` pairs.

Channels are logged on change, each on its own time stamps; the table's time base is the union
of them and each channel holds its last reading (NaN before its first). Units are the file's;
Link names a quantity where it uses the ECU's display unit ("Pressure": kPa, "Temperature":
deg C), and these are kept with that meaning spelt out (``UNIT_OF_QUANTITY``).
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from bench.review.formats import NativeTable, Reader, fail, hold_last, read_all

FORMAT = "Link LLG"
#: the shipped column maps of this format's family (bench/review/maps/)
READER_MAPS = ("link",)
MAGIC = b"lf3"
COUNT_AT, ID_AT, NAME_AT, TEXT_BYTES = 7, 0xD3, 0xD7, 200
#: Link's quantity names used as units -> the unit the ECU logs them in (its default display units)
UNIT_OF_QUANTITY = {"Pressure": "kPa", "Temperature": "C"}
#: ld2 metadata: (offset in the block, label), UTF-16LE text (the offsets the format description gives,
#: less the ld2 block's start at 0xD7)
META_AT = ((0x336 - 0xD7, "ECU model"), (0x1786 - 0xD7, "log date"), (0x184E - 0xD7, "log time"),
           (0x1916 - 0xD7, "software version"), (0x1AA6 - 0xD7, "source"))


def sniff(path: Path, head: bytes) -> bool:
    return len(head) >= 8 and head[4:7] == MAGIC


def _utf16(b: bytes) -> str:
    s = b.decode("utf-16-le", errors="replace").split("\x00", 1)[0]
    return s.strip()


def read(path: Path) -> NativeTable:
    path = Path(path)
    d = read_all(path)
    if d[4:7] != MAGIC:
        raise fail(path, FORMAT, f"wrong magic {d[4:7]!r} at offset 4 (a Link log has {MAGIC!r})")
    o, meta, chans, notes = 0, {}, [], []
    while o < len(d):
        if o + 11 > len(d):
            notes.append(f"{len(d) - o} bytes after the last block: left out")
            break
        size = struct.unpack_from("<I", d, o)[0]
        tag = d[o + 4:o + 7]
        if size < 11 or o + size > len(d):
            raise fail(path, FORMAT, f"truncated or damaged: block {tag!r} at byte {o} declares {size} bytes, "
                                     f"{len(d) - o} are left")
        if tag == b"ld2":
            for at, label in META_AT:
                if at + 64 <= size:
                    text = _utf16(d[o + at:o + at + 64])
                    if text:
                        meta[label] = text
        if tag == b"ds3":
            if size < NAME_AT + 2 * TEXT_BYTES:
                raise fail(path, FORMAT, f"channel block at byte {o} is {size} bytes; a channel header has "
                                         f"{NAME_AT + 2 * TEXT_BYTES}")
            n = struct.unpack_from("<I", d, o + COUNT_AT)[0]
            name = _utf16(d[o + NAME_AT:o + NAME_AT + TEXT_BYTES])
            unit = _utf16(d[o + NAME_AT + TEXT_BYTES:o + NAME_AT + 2 * TEXT_BYTES])
            start = o + size
            if start + 8 * n > len(d):
                raise fail(path, FORMAT, f"truncated: channel {name!r} declares {n} samples "
                                         f"({8 * n} bytes) at byte {start}, {len(d) - start} are left")
            pairs = np.frombuffer(d, "<f4", 2 * n, start).reshape(n, 2).astype(float)
            chans.append((name or f"channel {struct.unpack_from('<I', d, o + ID_AT)[0]}", unit, pairs))
            o = start + 8 * n
        else:
            o += size
    if not chans:
        raise fail(path, FORMAT, "no channel blocks (ds3): a header without data")
    if not any(len(p) for _, _, p in chans):
        raise fail(path, FORMAT, f"{len(chans)} channels but no samples")
    t = np.unique(np.concatenate([p[:, 0] for _, _, p in chans if len(p)]))
    t = t[np.isfinite(t)]
    cols, units = {}, {}
    for name, unit, p in chans:
        if len(p) and np.any(np.diff(p[:, 0]) < 0):
            raise fail(path, FORMAT, f"channel {name!r}: time goes backwards inside the channel (damaged)")
        key = name if name not in cols else f"{name} ({len(cols)})"
        cols[key] = hold_last(t, p[:, 0], p[:, 1])
        units[key] = UNIT_OF_QUANTITY.get(unit.strip(), unit.strip())
    meta["channels"] = str(len(chans))
    return NativeTable(FORMAT, t, cols, units, meta, family_map=READER_MAPS, notes=notes)


READER = Reader("llg", "Link ECU log (.llg: G4, G4+, G4X)", sniff, read, maps=READER_MAPS)
