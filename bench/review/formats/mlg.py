"""MegaLogViewer binary log (``.mlg``, versions 1 and 2): Speeduino, rusEFI, Megasquirt.

Layout (big-endian), after the MLG format description (EFI Analytics; UltraLog's
docs/FORMAT_SPECIFICATIONS.md):

* header: ``MLVLG`` + one byte, format version (u16), a time stamp (u32), the start of the info
  data (u16 in v1, u32 in v2), the start of the data (u32), the record length (u16), the
  number of fields (u16);
* one field definition per channel (55 bytes in v1, 89 in v2): type (u8), name (34 bytes),
  unit (10), display style (u8), scale (f32), transform (f32), digits (u8) [, category (34)];
* data blocks: block type (u8: 0 a record, 1 a marker), a counter (u8), a time stamp (u16,
  10 us), then the record (record length bytes) and a CRC byte; a marker block holds 50 bytes
  of text instead.

value = (raw + transform) * scale. The time base is the ``Time`` field when the log has one
(it is the ECU's own clock in s), else the blocks' 10-us stamps unwrapped.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from bench.review.formats import NativeTable, Reader, fail, read_all

FORMAT = "MegaLogViewer MLG"
#: the shipped column maps of this format's family (bench/review/maps/)
READER_MAPS = ("speeduino",)
MAGIC = b"MLVLG"
#: field type -> numpy big-endian dtype (0x10-0x12 bit fields, also written as decimal 10-12)
TYPES = {0: ">u1", 1: ">i1", 2: ">u2", 3: ">i2", 4: ">u4", 5: ">i4", 6: ">i8", 7: ">f4",
         0x10: ">u1", 0x11: ">u2", 0x12: ">u4", 10: ">u1", 11: ">u2", 12: ">u4"}
FIELD_BYTES = {1: 55, 2: 89}
MARKER_TEXT_BYTES = 50
TICK_S = 10e-6  # the block time stamp's unit


def sniff(path: Path, head: bytes) -> bool:
    return head.startswith(MAGIC)


def _cstr(b: bytes) -> str:
    return b.split(b"\x00", 1)[0].decode("latin-1").strip()


def read(path: Path) -> NativeTable:
    path = Path(path)
    d = read_all(path)
    if not d.startswith(MAGIC):
        raise fail(path, FORMAT, f"wrong magic {d[:5]!r} (an MLG file starts with {MAGIC!r})")
    if len(d) < 24:
        raise fail(path, FORMAT, f"truncated header ({len(d)} bytes)")
    version = struct.unpack_from(">H", d, 6)[0]
    if version not in FIELD_BYTES:
        raise fail(path, FORMAT, f"format version {version}; bench reads versions 1 and 2")
    if version == 1:
        _stamp, _info, data_start, rec_len, n_fields = struct.unpack_from(">IHIHH", d, 8)
        fields_at = 22
    else:
        _stamp, _info, data_start, rec_len, n_fields = struct.unpack_from(">IIIHH", d, 8)
        fields_at = 24
    fb = FIELD_BYTES[version]
    if fields_at + n_fields * fb > len(d):
        raise fail(path, FORMAT, f"truncated: the header declares {n_fields} fields "
                                 f"({fields_at + n_fields * fb} bytes) but the file has {len(d)} bytes")
    names, units, dtypes, scales, transforms = [], [], [], [], []
    for i in range(n_fields):
        o = fields_at + i * fb
        ftype = d[o]
        if ftype not in TYPES:
            raise fail(path, FORMAT, f"field {i} has unknown type {ftype}")
        names.append(_cstr(d[o + 1:o + 35]) or f"field{i}")
        units.append(_cstr(d[o + 35:o + 45]))
        scale, transform = struct.unpack_from(">ff", d, o + 46)
        dtypes.append(TYPES[ftype])
        scales.append(scale)
        transforms.append(transform)
    width = sum(np.dtype(t).itemsize for t in dtypes)
    if width != rec_len:
        raise fail(path, FORMAT, f"the {n_fields} field definitions add up to {width} bytes per record but the "
                                 f"header says {rec_len}: the channel list disagrees with the rows")
    if data_start > len(d):
        raise fail(path, FORMAT, f"truncated: data start at byte {data_start}, the file has {len(d)} bytes")
    # walk the blocks: records are fixed size, markers 4 + 50 bytes
    rec_block = 4 + rec_len + 1
    starts, stamps, markers, notes = [], [], [], []
    o = data_start
    while o < len(d):
        kind = d[o]
        if kind == 0:
            if o + rec_block > len(d):
                notes.append(f"its last record is cut off ({len(d) - o} of {rec_block} bytes): left out")
                break
            starts.append(o + 4)
            stamps.append(struct.unpack_from(">H", d, o + 2)[0])
            o += rec_block
        elif kind == 1:
            if o + 4 + MARKER_TEXT_BYTES > len(d):
                notes.append("its last marker is cut off: left out")
                break
            markers.append(_cstr(d[o + 4:o + 4 + MARKER_TEXT_BYTES]))
            o += 4 + MARKER_TEXT_BYTES
        else:
            raise fail(path, FORMAT, f"unknown block type {kind} at byte {o} (record {len(starts)}): "
                                     "the file is damaged or the channel list disagrees with the rows")
    if not starts:
        raise fail(path, FORMAT, f"no data records ({n_fields} channels declared, data would start at byte "
                                 f"{data_start} of {len(d)})")
    idx = np.asarray(starts, dtype=np.int64)
    rows = np.frombuffer(d, np.uint8)[idx[:, None] + np.arange(rec_len)]  # (n, rec_len) bytes
    rec = np.dtype([(f"f{i}", t) for i, t in enumerate(dtypes)])
    raw = np.frombuffer(rows.tobytes(), dtype=rec)
    cols: dict[str, np.ndarray] = {}
    unit_of: dict[str, str] = {}
    for i, n in enumerate(names):
        key = n if n not in cols else f"{n} ({i})"
        cols[key] = (raw[f"f{i}"].astype(float) + transforms[i]) * scales[i]
        unit_of[key] = units[i]
    if "Time" in cols and np.all(np.diff(cols["Time"]) >= 0):
        t = cols["Time"].copy()
    else:  # the 10-us block stamps, unwrapped at each u16 overflow
        s = np.asarray(stamps, dtype=float)
        t = (s + 65536.0 * np.r_[0, np.cumsum(np.diff(s) < 0)]) * TICK_S
    meta = {"format version": str(version), "fields": str(n_fields), "record bytes": str(rec_len)}
    if markers:
        meta["markers"] = "; ".join(markers[:20])
    return NativeTable(FORMAT, t, cols, unit_of, meta, family_map=READER_MAPS, notes=notes)


READER = Reader("mlg", "MegaLogViewer binary log (.mlg v1/v2: Speeduino, rusEFI, Megasquirt)", sniff, read, maps=READER_MAPS)
