"""MoTeC i2 log (``.ld``: M1, M150, ADL, C1xx loggers).

Layout (little-endian), as MoTeC's ``.ld`` files are laid out (documented by the open-source
ldparser project's reading of i2 exports):

* the file header (1762 bytes): a marker u32 (0x40) at 0, the first channel's header pointer
  (u32 at 8), the data pointer (u32 at 12), the event pointer (u32 at 36), the device serial (u32
  at 70), type (8 bytes at 74), version (u16 at 82), the number of channels (u32 at 86), date and
  time (16 bytes each at 94 and 126), driver, vehicle (64 bytes at 158 and 222), venue (64 bytes
  at 350), a short comment (64 bytes at 1572);
* a linked list of channel headers (124 bytes each): previous and next header pointers, the data
  pointer, the number of samples (u32 x 4), a counter, the data type class (0x07 float; 0, 3, 5
  integer), the sample size (2 or 4 bytes), the sample rate in Hz (u16 x 4), shift, multiplier,
  scale, decimal places (i16 x 4), name (32 bytes), short name (8), unit (12);
* each channel's samples at its data pointer.

value = (raw / scale x 10^-decimals + shift) x multiplier; sample i is at i / rate s. Channels
of lower rates hold their last sample on the union time base (NaN before their first).
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from bench.review.formats import NativeTable, Reader, fail, hold_last, read_all

FORMAT = "MoTeC LD"
#: the shipped column maps of this format's family (bench/review/maps/)
READER_MAPS = ("motec",)
MARKER = 0x40
HEAD = struct.Struct("<I4xII20xI24xHHHI8sHHI4x16s16x16s16x64s64s64x64s64x1024xI66x64s126x")
CHAN = struct.Struct("<IIIIHHHHhhhh32s8s12s40x")
DTYPES = {(0x07, 2): "<f2", (0x07, 4): "<f4", (0x00, 2): "<i2", (0x00, 4): "<i4", (0x03, 2): "<i2",
          (0x03, 4): "<i4", (0x05, 2): "<i2", (0x05, 4): "<i4"}


def sniff(path: Path, head: bytes) -> bool:
    if len(head) < HEAD.size or struct.unpack_from("<I", head, 0)[0] != MARKER:
        return False
    meta_ptr, data_ptr = struct.unpack_from("<II", head, 8)
    return HEAD.size <= meta_ptr and HEAD.size <= data_ptr


def _s(b: bytes) -> str:
    return b.split(b"\0", 1)[0].decode("latin-1").strip()


def read(path: Path) -> NativeTable:
    path = Path(path)
    d = read_all(path)
    if len(d) < HEAD.size:
        raise fail(path, FORMAT, f"truncated header ({len(d)} of {HEAD.size} bytes)")
    h = HEAD.unpack_from(d, 0)
    if h[0] != MARKER:
        raise fail(path, FORMAT, f"wrong marker 0x{h[0]:X} at offset 0 (an .ld file starts with 0x{MARKER:X})")
    meta_ptr, n_declared = h[1], h[11]
    meta = {"device type": _s(h[8]), "device serial": str(h[7]), "device version": str(h[9]), "date": _s(h[12]),
            "time": _s(h[13]), "driver": _s(h[14]), "vehicle": _s(h[15]), "venue": _s(h[16]), "comment": _s(h[18])}
    meta = {k: v for k, v in meta.items() if v}
    chans = []
    seen = set()
    p = meta_ptr
    while p:
        if p in seen:
            raise fail(path, FORMAT, f"the channel list loops at byte {p} (damaged)")
        seen.add(p)
        if p + CHAN.size > len(d):
            raise fail(path, FORMAT, f"truncated: channel header {len(chans) + 1} at byte {p} runs past the end "
                                     f"({len(d)} bytes)")
        (_prev, nxt, data_ptr, n, _cnt, dtype_a, size, freq, shift, mul, scale, dec,
         name, _short, unit) = CHAN.unpack_from(d, p)
        name = _s(name) or f"channel {len(chans) + 1}"
        dt = DTYPES.get((dtype_a, size))
        if dt is None:
            raise fail(path, FORMAT, f"channel {name!r}: unknown sample type (class 0x{dtype_a:X}, {size} bytes)")
        if freq == 0:
            raise fail(path, FORMAT, f"channel {name!r}: sample rate 0 Hz")
        if data_ptr + n * size > len(d):
            raise fail(path, FORMAT, f"truncated: channel {name!r} declares {n} samples at byte {data_ptr}, "
                                     f"the file has {len(d)} bytes")
        raw = np.frombuffer(d, dt, n, data_ptr).astype(float)
        v = (raw / (scale or 1) * 10.0 ** -dec + shift) * mul
        chans.append((name, _s(unit), np.arange(n) / freq, v))
        p = nxt
    if not chans:
        raise fail(path, FORMAT, "no channels (an empty channel list)")
    notes = []
    if n_declared and n_declared != len(chans):
        notes.append(f"the header declares {n_declared} channels, the channel list holds {len(chans)}")
    if not any(len(c[2]) for c in chans):
        raise fail(path, FORMAT, f"{len(chans)} channels but no samples")
    t = np.unique(np.concatenate([c[2] for c in chans]))
    cols, units = {}, {}
    for name, unit, tc, v in chans:
        key = name if name not in cols else f"{name} ({len(cols)})"
        cols[key] = hold_last(t, tc, v)
        units[key] = unit
    meta["channels"] = str(len(chans))
    return NativeTable(FORMAT, t, cols, units, meta, family_map=READER_MAPS, notes=notes)


READER = Reader("motec", "MoTeC i2 log (.ld)", sniff, read, maps=READER_MAPS)
