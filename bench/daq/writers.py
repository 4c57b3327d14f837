"""Measurement-file writers, chosen by file suffix (python-can style): ``.csv`` and ``.mf4``.

A writer receives a :class:`Layout` (two groups on one clock: the logger channels at the
logger rate and the analyser channels at 1 Hz with their own time stamps) and rows:

* ``write_analyzer(t_s, row)`` - one analyser reading (called before the logger row of the
  same time stamp);
* ``write_logger(t_s, row)`` - one logger row;
* ``flush()`` - put everything received so far into the file; ``due()`` tells whether
  ``flush_s`` of wall time (default ``FLUSH_EVERY_S``) have passed since the last flush;
  ``tick()`` flushes if due. Rows only flush by buffer size; the wall-time flushes come from
  ``tick()``, which the DAQ logger's sink runner calls at least every 0.2 s.

**How the 1 Hz analyser channels appear** (both files agree):

* ``measurement.mf4``: a channel group ``analyzer 1 Hz`` with its own master channel (the
  analyser time stamps), next to the ``logger <rate> Hz`` group;
* ``measurement.csv``: one table, first column ``time_s``, the logger channels, then the
  analyser channels merged by time stamp: each row holds the *last analyser reading at or
  before* ``time_s`` and is empty before the first reading.

CSV numbers are written as ``repr`` writes them (shortest exact round trip; compiled, see
``bench.numerics.float_repr``), so the CSV holds the same float64 values as the MDF4; a
missing value (NaN) is an empty cell.

**Streaming, flat memory, crash safety.** Both files are streams: rows are buffered in
memory for at most ``FLUSH_EVERY_S`` of wall time (0.5 s) or ``MAX_BUFFER_BYTES``, then
appended to the file, so memory does not grow with the run and a killed process (SIGKILL,
power cut after the page cache was written back: the file is fsync-ed at most every
``SYNC_EVERY_S``) leaves the rows up to about half a second before the kill.

The MDF4 file is written once at open with every block but the data (asammdf writes the
header, channel groups, channels, units, comments and value-to-text conversions), as one
*unsorted* data group: both channel groups' records, each led by its one-byte record id,
go into one DT block at the end of the file, in time order. A flush appends the new records
and then updates, in place, the DT block's length and the two cycle counters (records
first, so the file on disk is a complete MDF4 of the rows counted at every moment). The
file is deterministic: its bytes depend on the rows only, not on when the flushes fell.
Closing adds a file-history entry with the run's outcome.

**Write errors.** Any ``OSError`` while writing (a full disk, ``ulimit -f``) is raised as
:class:`bench.sinks.SinkWriteError` naming the file and the errno, after the file has been
cut back to its last complete state (the CSV to its last whole row, the MDF4 to its last
flushed records), so what was written stays readable. The writer then refuses further rows.
"""

from __future__ import annotations

import io
import math
import os
import struct
import time
from array import array
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import Callable, Protocol, Sequence

import numpy as np

from bench.config import ConfigError
from bench.daq.run_folder import bench_version
from bench.numerics import float_repr
from bench.sinks import SinkWriteError

FLUSH_EVERY_S = 0.5  # wall time between flushes (the issue asks for at least one a second)
SYNC_EVERY_S = 1.0  # wall time between fsyncs (durability against a power cut)
MAX_BUFFER_BYTES = 1 << 20  # a flush also once this much is buffered (bounded memory)


@dataclass(frozen=True)
class Channel:
    name: str
    unit: str
    description: str
    # value-to-text table for enumerations and flags: ((0, "off"), (1, "on"), ...)
    values: tuple[tuple[int, str], ...] = ()


@dataclass(frozen=True)
class Layout:
    logger: tuple[Channel, ...]
    analyzer: tuple[Channel, ...]
    rate_Hz: float
    analyzer_rate_Hz: float
    start_time_utc: datetime
    comment: str = ""
    author: str = ""
    project: str = ""
    subject: str = ""


class Writer(Protocol):
    path: Path

    def open(self, layout: Layout) -> None: ...

    def write_logger(self, t_s: float, row: Sequence[float]) -> None: ...

    def write_logger_block(self, times: np.ndarray, rows: np.ndarray) -> None:
        """Many logger rows at once (``rows[i]`` at ``times[i]``): the same file as
        ``write_logger`` for each."""

    def write_analyzer(self, t_s: float, row: Sequence[float]) -> None: ...

    def flush(self) -> None: ...

    def tick(self) -> bool: ...

    def close(self, outcome: str) -> None: ...


def _cell(v: float) -> str:
    return "" if math.isnan(v) else repr(float(v))


class _File:
    """An append-only file written with ``os.write``: what it holds always ends on a whole
    unit (row, records); a failed or short write is cut back to the last whole one."""

    def __init__(self, path: Path):
        self.path = path
        self.fd = -1
        self.size = 0  # bytes known to be in the file, ending on a whole unit
        self._synced = time.monotonic()

    def create(self) -> None:
        try:
            self.fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | getattr(os, "O_CLOEXEC", 0), 0o666)
        except OSError as e:
            raise SinkWriteError(self.path, e) from e
        self.size = 0

    def append(self, data: bytes | bytearray | memoryview, whole: Callable[[int], int] | None = None) -> int:
        """Write all of ``data`` at the end and return its length; on an error keep the whole
        units that made it (``whole(n)``: how many of the first n bytes end on a whole unit,
        default none), cut the file there and raise SinkWriteError (``.kept`` = those bytes)."""
        view = memoryview(data)
        done = 0
        try:
            while done < len(view):
                n = os.pwrite(self.fd, view[done:], self.size + done)
                if n <= 0:  # pragma: no cover - a regular file does not return 0 for a non-empty write
                    raise OSError(28, os.strerror(28))
                done += n
        except OSError as e:
            kept = whole(done) if whole is not None and done else 0
            self.size += kept
            self._cut()
            err = SinkWriteError(self.path, e)
            err.kept = kept  # type: ignore[attr-defined]
            raise err from e
        self.size += done
        return done

    def patch(self, offset: int, data: bytes) -> None:
        """Overwrite bytes inside what is already written (no growth: a full disk cannot refuse it)."""
        try:
            os.pwrite(self.fd, data, offset)
        except OSError as e:
            raise SinkWriteError(self.path, e) from e

    def sync(self, force: bool = False) -> None:
        now = time.monotonic()
        if force or now - self._synced >= SYNC_EVERY_S:
            self._synced = now
            try:
                os.fdatasync(self.fd)
            except OSError as e:
                raise SinkWriteError(self.path, e) from e

    def _cut(self) -> None:
        try:
            os.ftruncate(self.fd, self.size)
        except OSError:  # pragma: no cover - truncating frees space; nothing better to do
            pass

    def close(self) -> None:
        if self.fd >= 0:
            fd, self.fd = self.fd, -1
            os.close(fd)


class _Streaming:
    """Shared flush timing of the writers."""

    path: Path
    _file: _File
    failed: str | None = None

    flush_s: float = FLUSH_EVERY_S

    def _init_timing(self) -> None:
        self._flushed = time.monotonic()

    def due(self) -> bool:
        return time.monotonic() - self._flushed >= self.flush_s

    def tick(self) -> bool:
        """Flush if ``flush_s`` have passed since the last flush; True if it did."""
        if self.failed is None and self._file.fd >= 0 and self.due():
            self.flush()
            return True
        return False

    def _check(self) -> None:
        if self.failed is not None:
            raise SinkWriteError(self.path, message=f"not written after an earlier error ({self.failed})")

    def _fail(self, e: SinkWriteError) -> SinkWriteError:
        self.failed = e.reason
        return e


class CsvWriter(_Streaming):
    """measurement.csv: ``time_s``, logger channels, analyser channels (last reading).

    Rows are kept as float64 (``array('d')``, no per-cell objects) and turned into text at
    each flush by ``bench.numerics.float_repr.format_rows`` (``repr`` of each cell, compiled,
    without the GIL); with ``BENCH_NO_JIT=1`` by ``repr`` in Python, the same text.
    """

    def __init__(self, path: Path):
        self.path = Path(path)
        self._file = _File(self.path)
        self._last: list[float] = []
        self._buf = array("d")
        self._width = 1
        self.rows = 0  # rows in the file
        self._pending = 0
        self.failed = None
        self._init_timing()

    def open(self, layout: Layout) -> None:
        self._file.create()
        names = ["time_s"] + [c.name for c in layout.logger] + [c.name for c in layout.analyzer]
        self._last = [math.nan] * len(layout.analyzer)  # empty cells before the first reading
        self._width = len(names)
        self._max_rows = max(1, MAX_BUFFER_BYTES // (8 * self._width))
        self._buf, self.rows, self._pending = array("d"), 0, 0
        try:
            self._file.append((",".join(names) + "\n").encode("ascii"))
            self._file.sync(force=True)
        except SinkWriteError as e:
            raise self._fail(e) from e
        self._flushed = time.monotonic()

    def write_analyzer(self, t_s: float, row: Sequence[float]) -> None:
        self._last = [float(v) for v in row]

    def write_logger(self, t_s: float, row: Sequence[float]) -> None:
        self._check()
        buf = self._buf
        buf.append(t_s)
        buf.extend(row)
        buf.extend(self._last)
        self._pending += 1
        if self._pending >= self._max_rows:
            self.flush()

    def write_logger_block(self, times: np.ndarray, rows: np.ndarray) -> None:
        self._check()
        n = len(times)
        if not n:
            return
        table = np.empty((n, self._width))
        table[:, 0] = times
        k = rows.shape[1]
        table[:, 1:1 + k] = rows
        table[:, 1 + k:] = self._last
        self._buf.frombytes(table.tobytes())
        self._pending += n
        if self._pending >= self._max_rows:
            self.flush()

    def _text(self) -> bytes | memoryview:
        """The buffered rows as CSV text (every cell repr(), NaN empty)."""
        table = np.frombuffer(self._buf, dtype=np.float64).reshape(-1, self._width)
        if float_repr.COMPILED:
            out = np.empty(table.size * float_repr.MAX_CELL_BYTES + len(table), np.uint8)
            n = float_repr.format_rows(table.view(np.uint64), out)
            return memoryview(out)[:n]
        return "".join(",".join([_cell(v) for v in r]) + "\n" for r in table.tolist()).encode("ascii")

    def flush(self) -> None:
        self._check()
        self._flushed = time.monotonic()
        if self._pending:
            data = self._text()
            self._buf = array("d")
            try:  # on an error: the whole rows that made it stay, the part of a row is cut off
                self._file.append(data, lambda n: bytes(data[:n]).rfind(b"\n") + 1)
            except SinkWriteError as e:
                self.rows += bytes(data[:getattr(e, "kept", 0)]).count(b"\n")
                self._pending = 0
                raise self._fail(e) from e
            self.rows += self._pending
            self._pending = 0
        try:
            self._file.sync()
        except SinkWriteError as e:
            raise self._fail(e) from e

    def close(self, outcome: str) -> None:
        if self._file.fd < 0:
            return
        try:
            if self.failed is None:
                self.flush()
                self._file.sync(force=True)
        finally:
            self._file.close()


# MDF4 block offsets (ASAM MDF 4.1, every block: id[4], reserved[4], length u64, link count u64)
_HD_FH_FIRST = 24 + 8  # HD links: dg_first, fh_first, ...
_DG_NEXT, _DG_DATA, _DG_REC_ID_SIZE = 24, 24 + 2 * 8, 24 + 4 * 8
_CG_NEXT = 24


def _u64(v: int) -> bytes:
    return struct.pack("<Q", v)


class Mdf4Writer(_Streaming):
    """measurement.mf4 through asammdf: a logger group and a 1 Hz analyser group, streamed.

    Channel names are the signal names, units and comments (descriptions) from
    ``bench.signals``; enumerations and flags carry value-to-text conversions (read them as
    numbers with ``mdf.get(name, raw=True)``, as text with ``mdf.get(name)``). The header
    has the run's start time, author, project and subject; the file history's times are the
    run's start (written) and start + last time stamp (closed, with the outcome), so the same
    run gives byte-identical files.
    """

    def __init__(self, path: Path):
        self.path = Path(path)
        self._file = _File(self.path)
        self._layout: Layout | None = None
        self._pending = bytearray()
        self.rows = self.analyzer_rows = 0  # records in the file (counted in its header)
        self._p_rows = self._p_ana = 0  # records buffered
        self._last_t = 0.0
        self.failed = None
        self._init_timing()

    # -- the file's blocks --------------------------------------------------------------
    def _groups(self, lay: Layout) -> list[tuple[int, str, tuple[Channel, ...]]]:
        """(record id, title, channels) of the groups that have channels."""
        groups = [(1, f"logger {lay.rate_Hz:g} Hz", lay.logger),
                  (2, f"analyzer {lay.analyzer_rate_Hz:g} Hz", lay.analyzer)]
        return [g for g in groups if g[2]]

    def _skeleton(self, lay: Layout) -> bytes:
        """Every block but the data, from asammdf (sorted, one empty data group per group)."""
        from asammdf import MDF, Signal

        mdf = MDF(version="4.10")
        try:
            mdf.header.start_time = lay.start_time_utc
            mdf.header.comment = f"bench measurement. {lay.comment}".strip()
            mdf.header.author = lay.author
            mdf.header.project = lay.project
            mdf.header.subject = lay.subject
            mdf.file_history.append(self._history(lay.start_time_utc, "written by bench (outcome: running)"))
            empty = np.empty(0)
            for _, title, chans in self._groups(lay):
                sigs = [Signal(empty, empty, name=c.name, unit=c.unit, comment=c.description,
                               conversion=_value_to_text(c.values)) for c in chans]
                mdf.append(sigs, acq_name=title, comment=title, common_timebase=True)
            buf = io.BytesIO()
            mdf.save(buf, add_history_block=False)
            return buf.getvalue()
        finally:
            mdf.close()

    @staticmethod
    def _history(when: datetime, text: str):
        from asammdf.blocks.v4_blocks import FileHistory

        fh = FileHistory()
        fh.time_stamp = when
        fh.comment = (
            f"<FHcomment><TX>{_xml(text)}</TX><tool_id>bench</tool_id><tool_vendor>bench</tool_vendor>"
            f"<tool_version>{_xml(bench_version())}</tool_version></FHcomment>"
        )
        return fh

    def open(self, layout: Layout) -> None:
        from asammdf import MDF

        self._layout = layout
        groups = self._groups(layout)
        skel = bytearray(self._skeleton(layout))
        self._fh_first = struct.unpack_from("<Q", skel, 64 + _HD_FH_FIRST)[0]
        found = []
        with MDF(io.BytesIO(bytes(skel))) as mdf:  # where asammdf put the blocks, and the record layout
            for (_, title, chans), g in zip(groups, mdf.groups, strict=True):
                c = g.channel_group
                offs = [(ch.byte_offset, ch.data_type, ch.bit_count) for ch in g.channels]
                want = [(8 * i, 4, 64) for i in range(len(chans) + 1)]  # time + channels, float64 LE
                if offs != want or c.invalidation_bytes_nr or c.samples_byte_nr != 8 * len(want):
                    raise RuntimeError(f"asammdf laid out the group {title!r} unexpectedly: {offs}")
                found.append((g.data_group.address, c.address, c.links_nr))
        # one unsorted data group: the first DG holds CG(logger) -> CG(analyser) with record ids
        # 1 and 2, its data one DT block at the end; the other DG block becomes a gap (zeros)
        self._cycles: dict[int, int] = {}
        for i, ((rid, _, _), (dg, cg, links)) in enumerate(zip(groups, found)):
            rec = cg + 24 + 8 * links  # cg_record_id, then cg_cycle_count
            skel[rec:rec + 8] = _u64(rid)
            self._cycles[rid] = rec + 8
            nxt = found[i + 1][1] if i + 1 < len(found) else 0
            skel[cg + _CG_NEXT:cg + _CG_NEXT + 8] = _u64(nxt)
            if i:
                n = struct.unpack_from("<Q", skel, dg + 8)[0]
                skel[dg:dg + n] = bytes(n)
        skel += bytes(-len(skel) % 8)
        self._dt = len(skel)
        if found:
            dg0 = found[0][0]
            skel[dg0 + _DG_NEXT:dg0 + _DG_NEXT + 8] = _u64(0)
            skel[dg0 + _DG_REC_ID_SIZE] = 1
            skel[dg0 + _DG_DATA:dg0 + _DG_DATA + 8] = _u64(self._dt)
            skel += b"##DT" + bytes(4) + _u64(24) + _u64(0)
        self._size_log, self._size_ana = 1 + 8 * (len(layout.logger) + 1), 1 + 8 * (len(layout.analyzer) + 1)
        self._pack_log = struct.Struct("<B" + "d" * (len(layout.logger) + 1)).pack if layout.logger else None
        self._pack_ana = struct.Struct("<B" + "d" * (len(layout.analyzer) + 1)).pack if layout.analyzer else None
        self._pending = bytearray()
        self.rows = self.analyzer_rows = self._p_rows = self._p_ana = 0
        self._file.create()
        try:
            self._file.append(skel)
            self._file.sync(force=True)
        except SinkWriteError as e:
            raise self._fail(e) from e
        self._flushed = time.monotonic()

    # -- rows -----------------------------------------------------------------------------
    def write_analyzer(self, t_s: float, row: Sequence[float]) -> None:
        self._check()
        if self._pack_ana is not None:
            self._pending += self._pack_ana(2, t_s, *row)
            self._p_ana += 1

    def write_logger(self, t_s: float, row: Sequence[float]) -> None:
        self._check()
        if self._pack_log is not None:
            self._pending += self._pack_log(1, t_s, *row)
            self._p_rows += 1
        self._last_t = t_s
        if len(self._pending) >= MAX_BUFFER_BYTES:
            self.flush()

    def write_logger_block(self, times: np.ndarray, rows: np.ndarray) -> None:
        self._check()
        n = len(times)
        if not n:
            return
        if self._pack_log is not None:  # the records as _pack_log makes them: id byte, time, channels
            rec = np.empty(n, np.dtype([("id", "u1"), ("v", "<f8", (rows.shape[1] + 1,))]))
            rec["id"] = 1
            rec["v"][:, 0] = times
            rec["v"][:, 1:] = rows
            self._pending += rec.tobytes()
            self._p_rows += n
        self._last_t = float(times[-1])
        if len(self._pending) >= MAX_BUFFER_BYTES:
            self.flush()

    def flush(self) -> None:
        """Append the buffered records, then count them in the DT block and the channel groups."""
        self._check()
        self._flushed = time.monotonic()
        f = self._file
        try:
            if self._pending:
                data, self._pending = self._pending, bytearray()
                try:  # records first; on an error the whole records that made it are counted
                    f.append(data, lambda n: self._whole_records(data, n)[0])
                    n_log, n_ana = self._p_rows, self._p_ana
                except SinkWriteError as e:
                    _, n_log, n_ana = self._whole_records(data, getattr(e, "kept", 0))
                    self._count(n_log, n_ana)
                    raise
                self._count(n_log, n_ana)
            f.sync()
        except SinkWriteError as e:
            raise self._fail(e) from e

    def _count(self, n_log: int, n_ana: int) -> None:
        """The DT block's length and the groups' cycle counters, for what the file holds now."""
        f = self._file
        self.rows += n_log
        self.analyzer_rows += n_ana
        self._p_rows = self._p_ana = 0
        f.patch(self._dt + 8, _u64(f.size - self._dt))
        for rid, n in ((1, self.rows), (2, self.analyzer_rows)):
            if rid in self._cycles:
                f.patch(self._cycles[rid], _u64(n))

    def _whole_records(self, data: bytes | bytearray, n: int) -> tuple[int, int, int]:
        """(bytes, logger records, analyser records) of the whole records in data[:n]."""
        size = {1: self._size_log, 2: self._size_ana}
        off = n_log = n_ana = 0
        while off < n:
            rid = data[off]
            if off + size[rid] > n:
                break
            off += size[rid]
            n_log += rid == 1
            n_ana += rid == 2
        return off, n_log, n_ana

    def close(self, outcome: str) -> None:
        if self._file.fd < 0 or self._layout is None:
            return
        try:
            if self.failed is None:
                self.flush()
                self._close_history(outcome)
                self._file.sync(force=True)
        finally:
            self._file.close()
            self._layout = None

    def _close_history(self, outcome: str) -> None:
        """A second file-history entry (the outcome) after the data; the first one links to it."""
        lay = self._layout
        assert lay is not None
        f = self._file
        pad = bytes(-f.size % 8)
        fh = self._history(lay.start_time_utc + timedelta(seconds=float(self._last_t)),
                           f"closed by bench (outcome: {outcome})")
        blocks: list = []
        fh.next_fh_addr = 0
        fh.to_blocks(f.size + len(pad), blocks, {})
        data = bytearray(pad)
        for b in blocks:  # asammdf's block lengths are multiples of 8: each block stays aligned
            data += bytes(b)
        try:
            f.append(data)
            f.patch(self._fh_first + 24, _u64(fh.address))  # fh_fh_next of the first entry
        except SinkWriteError as e:
            raise self._fail(e) from e


def _xml(s: str) -> str:
    return s.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def _value_to_text(values: tuple[tuple[int, str], ...]) -> dict | None:
    """asammdf's value-to-text conversion (``val_i``/``text_i``) for a channel's table."""
    if not values:
        return None
    conv: dict = {}
    for i, (v, text) in enumerate(values):
        conv[f"val_{i}"] = float(v)
        conv[f"text_{i}"] = text
    return conv


WRITERS = {".csv": CsvWriter, ".mf4": Mdf4Writer}


def writer_for(path: Path | str) -> Writer:
    """The writer for a file name by its suffix: ``.csv`` -> CsvWriter, ``.mf4`` -> Mdf4Writer."""
    path = Path(path)
    cls = WRITERS.get(path.suffix.lower())
    if cls is None:
        raise ConfigError(
            f"measurement file {str(path)!r}: unknown suffix {path.suffix!r}; allowed: {', '.join(WRITERS)}"
        )
    return cls(path)


def utc(dt: datetime | str | None) -> datetime:
    """A timezone-aware UTC datetime from a datetime or an ISO string (``...Z`` allowed)."""
    if dt is None:
        return datetime.now(timezone.utc)
    if isinstance(dt, str):
        dt = datetime.fromisoformat(dt.replace("Z", "+00:00"))
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=timezone.utc)
    return dt.astimezone(timezone.utc)
