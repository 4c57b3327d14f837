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

The MDF4 file is written once at open with every block but the data (the header, channel
groups, channels, units, comments and value-to-text conversions, written by
:class:`Mdf4Writer` itself, so a run does not import asammdf), as one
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


# MDF4 blocks (ASAM MDF 4.1): the ID block, then blocks of id[4], reserved[4], length u64, link
# count u64, the links (u64 file offsets), the data, padded to 8 bytes
_MDF_ID = b"MDF     4.10    bench   " + bytes(4) + struct.pack("<H", 410) + bytes(34)
_HD_LINKS = 6  # dg_first, fh_first, ch_first, at_first, ev_first, md_comment
_CG_LINKS = 6  # cg_next, cn_first, tx_acq_name, si_acq_source, sr_first, md_comment
_TIME_FLAGS_OFFSETS_VALID = 2  # hd/fh_time_flags: the time zone and DST offsets (both 0: UTC) are valid
_F8_LE = 4  # cn_data_type: IEEE 754 float, little endian
_CC_VALUE_TO_TEXT = 7


def _u64(v: int) -> bytes:
    return struct.pack("<Q", v)


def _ns(when: datetime) -> int:
    """Nanoseconds since 1970-01-01 UTC (exact for a datetime's microseconds)."""
    d = utc(when) - datetime(1970, 1, 1, tzinfo=timezone.utc)
    return (d.days * 86400 + d.seconds) * 10**9 + d.microseconds * 1000


class _Blocks:
    """MDF4 blocks laid out one after another from file offset ``start``; texts are written
    once and linked from every block that uses them."""

    def __init__(self, start: int):
        self.start = start
        self.buf = bytearray()
        self._texts: dict[tuple[bytes, str], int] = {}

    def add(self, block_id: bytes, links: Sequence[int], data: bytes = b"") -> int:
        addr = self.start + len(self.buf)
        body = struct.pack(f"<{len(links)}Q", *links) + data
        body += bytes(-len(body) % 8)
        self.buf += block_id + bytes(4) + struct.pack("<QQ", 24 + len(body), len(links)) + body
        return addr

    def text(self, s: str, block_id: bytes = b"##TX") -> int:
        """A TX (plain text) or MD (XML) block holding ``s``; 0 (no link) for an empty one."""
        if not s:
            return 0
        key = (block_id, s)
        if key not in self._texts:
            self._texts[key] = self.add(block_id, (), s.encode("utf-8") + b"\0")
        return self._texts[key]

    def link(self, addr: int, index: int, target: int) -> None:
        """Set link ``index`` of the block at ``addr``."""
        off = addr - self.start + 24 + 8 * index
        self.buf[off:off + 8] = _u64(target)

    def history(self, when: datetime, text: str) -> int:
        """A file-history entry (FH with its MD comment); its address."""
        md = self.text(f"<FHcomment><TX>{_xml(text)}</TX><tool_id>bench</tool_id><tool_vendor>bench</tool_vendor>"
                       f"<tool_version>{_xml(bench_version())}</tool_version></FHcomment>", b"##MD")
        return self.add(b"##FH", (0, md), struct.pack("<QhhB3x", _ns(when), 0, 0, _TIME_FLAGS_OFFSETS_VALID))


def _header_comment(lay: "Layout") -> str:
    """The HD block's XML comment (what asammdf writes and reads: the text, author, project, subject)."""
    props = "".join(f'<e name="{k}">{_xml(v)}</e>\n' if v else f'<e name="{k}"/>\n'
                    for k, v in (("author", lay.author), ("project", lay.project), ("subject", lay.subject)))
    return (f"<HDcomment>\n<TX>{_xml(f'bench measurement. {lay.comment}'.strip())}</TX>\n"
            f"<common_properties>\n{props}</common_properties>\n</HDcomment>")


class Mdf4Writer(_Streaming):
    """measurement.mf4: a logger group and a 1 Hz analyser group, streamed.

    Channel names are the signal names, units and comments (descriptions) from
    ``bench.signals``; enumerations and flags carry value-to-text conversions (read them as
    numbers with ``mdf.get(name, raw=True)``, as text with ``mdf.get(name)``). The header
    has the run's start time, author, project and subject; the file history's times are the
    run's start (written) and start + last time stamp (closed, with the outcome), so the same
    run gives byte-identical files. The blocks are written by this class (ASAM MDF 4.1, the
    subset asammdf writes for the same signals); asammdf, which reads them back, is not
    imported to write (it pulls in pandas: about 0.7 s of a run's start-up).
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

    def _channel(self, blk: _Blocks, nxt: int, ch: Channel | None, index: int) -> int:
        """A CN block: the master (time, ``ch`` None) or channel ``index`` (float64 at 8 x index)."""
        if ch is None:
            name, unit, comment, conv, cn_type, sync = "time", "s", "", 0, 2, 1  # master channel, time
        else:
            conv = 0
            if ch.values:  # value-to-text: refs text_0 .. text_n-1 and the default (none)
                refs = [blk.text(text) for _, text in ch.values]
                conv = blk.add(b"##CC", (0, 0, 0, 0, *refs, 0),
                               struct.pack(f"<BBHHHdd{len(ch.values)}d", _CC_VALUE_TO_TEXT, 0, 0, len(refs) + 1,
                                           len(ch.values), 0.0, 0.0, *(float(v) for v, _ in ch.values)))
            name, unit, comment, cn_type, sync = ch.name, ch.unit, ch.description, 0, 0
        links = (nxt, 0, blk.text(name), 0, conv, 0, blk.text(unit), blk.text(comment))
        data = struct.pack("<BBBBIIIIBBH6d", cn_type, sync, _F8_LE, 0, 8 * index, 64, 0, 0, 3, 0, 0, *([0.0] * 6))
        return blk.add(b"##CN", links, data)

    def open(self, layout: Layout) -> None:
        self._layout = layout
        groups = self._groups(layout)
        blk = _Blocks(len(_MDF_ID))
        hd = blk.add(b"##HD", (0,) * _HD_LINKS,
                     struct.pack("<QhhBBBBdd", _ns(layout.start_time_utc), 0, 0, _TIME_FLAGS_OFFSETS_VALID, 0, 0, 0,
                                 0.0, 0.0))
        blk.link(hd, 5, blk.text(_header_comment(layout), b"##MD"))
        self._fh_first = blk.history(layout.start_time_utc, "written by bench (outcome: running)")
        blk.link(hd, 1, self._fh_first)
        # one unsorted data group: CG(logger) -> CG(analyser) with record ids 1 and 2, each record
        # led by its id byte, the data one DT block at the end
        self._cycles: dict[int, int] = {}
        cg_next = 0
        dg = blk.add(b"##DG", (0, 0, 0, 0), struct.pack("<B7x", 1)) if groups else 0
        for rid, title, chans in reversed(groups):
            cn = 0
            for i in range(len(chans), -1, -1):  # built last first: each links the next
                cn = self._channel(blk, cn, chans[i - 1] if i else None, i)
            acq = blk.text(title)
            cg_next = blk.add(b"##CG", (cg_next, cn, acq, 0, 0, acq),
                              struct.pack("<QQHH4xII", rid, 0, 0, 0, 8 * (len(chans) + 1), 0))
            self._cycles[rid] = cg_next + 24 + 8 * _CG_LINKS + 8  # cg_cycle_count
        self._dt = blk.start + len(blk.buf)
        if groups:
            blk.link(hd, 0, dg)
            blk.link(dg, 1, cg_next)
            blk.link(dg, 2, self._dt)
            blk.add(b"##DT", ())
        skel = _MDF_ID + blk.buf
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
        blk = _Blocks(f.size + len(pad))
        fh = blk.history(lay.start_time_utc + timedelta(seconds=float(self._last_t)),
                         f"closed by bench (outcome: {outcome})")
        data = pad + blk.buf
        try:
            f.append(data)
            f.patch(self._fh_first + 24, _u64(fh))  # fh_fh_next of the first entry
        except SinkWriteError as e:
            raise self._fail(e) from e


def _xml(s: str) -> str:
    return s.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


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
