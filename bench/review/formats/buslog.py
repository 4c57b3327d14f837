"""CAN bus logs decoded with a DBC: Vector BLF and ASC (python-can's readers), and MDF4 bus
logging (ASAM MDF ``CAN_DataFrame`` channels, decoded by asammdf's ``extract_bus_logging``).

Each frame whose id the DBC knows is decoded by cantools (scaling, offset and unit from the
DBC); each signal becomes a channel named as in the DBC. The time base is the union of the
decoded frames' time stamps, in s from the first decoded frame; a signal holds its last
decoded value between its frames (NaN before its first). Frames the DBC does not know are
counted in the notes; a DBC that decodes none of the log's frames is an error.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

from bench.config import ConfigError
from bench.review.formats import NativeTable, Reader, fail, hold_last

BLF_MAGIC = b"LOGG"
MDF_MAGIC = b"MDF     "


def load_database(path: Path, dbc: str | Path | None, fmt: str):
    import cantools  # noqa: PLC0415 - loaded only for bus logs

    if dbc is None:
        raise fail(path, fmt, "a CAN bus log: give the DBC that describes its frames with --dbc FILE.dbc")
    p = Path(dbc)
    if not p.is_file():
        raise ConfigError(f"--dbc {dbc}: file not found" if not p.exists() else f"--dbc {dbc}: not a file")
    try:
        return cantools.database.load_file(str(p))
    except Exception as exc:  # noqa: BLE001 - cantools raises many kinds for a bad DBC
        raise ConfigError(f"--dbc {dbc}: not a readable DBC file: {type(exc).__name__}: {exc}") from None


def _table(path: Path, fmt: str, dbc: str | Path, per_signal: dict[str, tuple[list, list]],
           units: dict[str, str], n_frames: int, unknown: dict[int, int]) -> NativeTable:
    if not per_signal:
        ids = ", ".join(f"0x{i:X}" for i in sorted(unknown)[:10])
        raise fail(path, fmt, f"the DBC {dbc} decodes none of its {n_frames} frames (frame ids in the log: "
                              f"{ids or 'none'}{', ...' if len(unknown) > 10 else ''}): wrong DBC?")
    stamps = [np.asarray(ts, dtype=float) for ts, _ in per_signal.values()]
    t0 = min(s[0] for s in stamps)
    t = np.unique(np.concatenate(stamps)) - t0
    cols = {n: hold_last(t, np.asarray(ts, float) - t0, np.asarray(vs, float)) for n, (ts, vs) in per_signal.items()}
    notes = []
    if unknown:
        notes.append(f"{sum(unknown.values())} frames with ids the DBC does not describe were skipped "
                     f"({', '.join(f'0x{i:X}' for i in sorted(unknown)[:8])})")
    meta = {"dbc": str(dbc), "frames": str(n_frames), "start (log time stamp, s)": f"{t0:.6f}"}
    return NativeTable(fmt, t, cols, units, meta, family_map=None, notes=notes)


def decode_frames(path: Path, fmt: str, frames, dbc: str | Path) -> NativeTable:
    """``frames``: python-can messages; decoded by the DBC into a table."""
    db = load_database(path, dbc, fmt)
    per_signal: dict[str, tuple[list, list]] = defaultdict(lambda: ([], []))
    units: dict[str, str] = {}
    unknown: dict[int, int] = defaultdict(int)
    n = 0
    try:
        for msg in frames:
            if msg.is_error_frame or msg.is_remote_frame:
                continue
            n += 1
            try:
                m = db.get_message_by_frame_id(msg.arbitration_id)
            except KeyError:
                unknown[msg.arbitration_id] += 1
                continue
            try:
                values = m.decode(bytes(msg.data), decode_choices=False, scaling=True)
            except Exception:  # noqa: BLE001 - a frame shorter than the DBC's message, a bad multiplexer
                unknown[msg.arbitration_id] += 1
                continue
            for k, v in values.items():
                ts, vs = per_signal[k]
                ts.append(msg.timestamp)
                vs.append(float(v))
                if k not in units:
                    units[k] = m.get_signal_by_name(k).unit or ""
    except ConfigError:
        raise
    except Exception as exc:  # noqa: BLE001 - python-can's readers raise struct/zlib/value errors on damage
        raise fail(path, fmt, f"damaged or truncated after {n} frames: {type(exc).__name__}: {exc}") from None
    if n == 0:
        raise fail(path, fmt, "no CAN frames in the log")
    return _table(path, fmt, dbc, per_signal, units, n, unknown)


# ---------------------------------------------------------------- BLF and ASC (python-can)


def sniff_blf(path: Path, head: bytes) -> bool:
    return head.startswith(BLF_MAGIC)


def read_blf(path: Path, dbc: str | Path | None = None) -> NativeTable:
    import can  # noqa: PLC0415 - loaded only for bus logs

    load_database(path, dbc, "Vector BLF")  # a missing --dbc before the frames are read
    try:
        reader = can.BLFReader(str(path))
    except Exception as exc:  # noqa: BLE001
        raise fail(path, "Vector BLF", f"not a readable BLF file: {type(exc).__name__}: {exc}") from None
    size = Path(path).stat().st_size
    if reader.file_size and size < reader.file_size:
        reader.stop()
        raise fail(path, "Vector BLF", f"truncated: the header says {reader.file_size} bytes "
                                       f"({reader.object_count} objects), the file has {size}")
    return decode_frames(path, "Vector BLF", reader, dbc)


def sniff_asc(path: Path, head: bytes) -> bool:
    text = head[:4096].decode("latin-1").lower()
    return text.lstrip().startswith("date ") and "base " in text and "timestamps" in text


def read_asc(path: Path, dbc: str | Path | None = None) -> NativeTable:
    import can  # noqa: PLC0415 - loaded only for bus logs

    load_database(path, dbc, "Vector ASC")
    return decode_frames(path, "Vector ASC", can.ASCReader(str(path)), dbc)


BLF = Reader("blf", "Vector BLF CAN log (decoded with --dbc)", sniff_blf, read_blf, options=("dbc",))
ASC = Reader("asc", "Vector ASC CAN log (decoded with --dbc)", sniff_asc, read_asc, options=("dbc",))


# ---------------------------------------------------------------- MDF4 bus logging (asammdf)


def sniff_mf4_bus(path: Path, head: bytes) -> bool:
    return head.startswith(MDF_MAGIC)


def read_mf4_bus(path: Path, dbc: str | Path | None = None) -> NativeTable:
    from asammdf import MDF  # noqa: PLC0415 - loaded only for MDF files

    fmt = "MDF4 CAN bus logging"
    load_database(path, dbc, fmt)
    try:
        mdf = MDF(str(path))
    except Exception as exc:  # noqa: BLE001
        raise fail(path, fmt, f"not a readable MDF file: {type(exc).__name__}: {exc}") from None
    try:
        if not any(ch.name.startswith("CAN_DataFrame") for g in mdf.groups for ch in g.channels):
            raise fail(path, fmt, "no CAN_DataFrame channels: not an MDF4 bus log (read it without --dbc)")
        ids = np.concatenate([np.asarray(mdf.get("CAN_DataFrame.ID", group=gi).samples, dtype=np.int64)
                              for gi, g in enumerate(mdf.groups)
                              if any(ch.name == "CAN_DataFrame.ID" for ch in g.channels)] or [np.zeros(0, np.int64)])
        n_frames = len(ids)
        if not n_frames:
            raise fail(path, fmt, "no CAN frames in the log")
        try:
            dec = mdf.extract_bus_logging({"CAN": [(str(dbc), 0)]}, ignore_value2text_conversion=True)
        except Exception as exc:  # noqa: BLE001
            raise fail(path, fmt, f"decoding with {dbc} failed: {type(exc).__name__}: {exc}") from None
        per_signal: dict[str, tuple[list, list]] = {}
        units: dict[str, str] = {}
        for gi, g in enumerate(dec.groups):
            for ci, ch in enumerate(g.channels):
                if ci == dec.masters_db.get(gi):
                    continue
                sig = dec.get(ch.name, group=gi, index=ci, raw=False)
                if sig.samples.dtype.kind not in "fiub" or sig.samples.ndim != 1:
                    continue
                name = ch.name.split(".")[-1]
                per_signal[name] = (sig.timestamps, sig.samples)
                units[name] = sig.unit or ""
        dec.close()
    finally:
        mdf.close()
    unknown = {} if per_signal else {int(i): int(c) for i, c in zip(*np.unique(ids & 0x1FFFFFFF, return_counts=True))}
    return _table(path, fmt, dbc, per_signal, units, n_frames, unknown)


MF4_BUS = Reader("mf4-bus", "MDF4 CAN bus logging (ASAM CAN_DataFrame, decoded with --dbc)", sniff_mf4_bus,
                 read_mf4_bus, options=("dbc",))
