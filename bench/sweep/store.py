"""A sweep's rows on disk as they finish: ``rows.jsonl`` in the sweep's folder, one JSON object
per finished point, appended as a whole line and fsync-ed at once, so an interrupted sweep (Ctrl-C,
SIGKILL, a full disk) keeps every finished point and ``--resume`` reads them back
(:meth:`RowStore.load`, which also repairs a last line cut off while it was written)."""

from __future__ import annotations

import json
import math
import os
import warnings
from pathlib import Path
from typing import Any, Mapping

from bench.claims import check_out_path, claim_dir, release_dir
from bench.config import ConfigError
from bench.sweep.points import RERUN_KEY

ROWS = "rows.jsonl"


def open_folder(out: Path | str, *, kind: str, marker: str, resume: bool = False, overwrite: bool = False) -> Path:
    """A sweep's ``--out`` (every sweep command: grid, border, map), checked before any point runs,
    created and claimed for this process (``bench.daq.run_folder.claim_dir``: a second sweep, run
    or review asking for it meanwhile gets an error): a new or empty folder; the folder of an
    earlier sweep (``marker``, the file it writes first: sweep.json, map.json) only with ``resume``
    (go on there: its rows are kept) or ``overwrite`` (cleared first, as ``bench run --overwrite``
    clears a run folder). A folder that cannot be made or written is a ConfigError, not a traceback."""
    path = Path(out)
    if resume and overwrite:
        raise ConfigError("--resume and --overwrite: --resume keeps the finished points in --out, --overwrite "
                          "clears them; give one of them")
    _check_folder(path, kind, marker, resume, overwrite)
    claim_dir(path)
    try:
        _check_folder(path, kind, marker, resume, overwrite)  # (again, now that no other process writes there)
        if overwrite and (path / marker).is_file():
            import shutil

            for child in path.iterdir():
                shutil.rmtree(child) if child.is_dir() and not child.is_symlink() else child.unlink()
        probe = path / f".write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        release_dir(path)
        raise ConfigError(f"--out {path}: cannot write the {kind}'s folder ({e.strerror or e})") from None
    except BaseException:
        release_dir(path)
        raise
    return path


def _check_folder(path: Path, kind: str, marker: str, resume: bool, overwrite: bool) -> None:
    check_out_path(path)  # (a name too long, a dangling link, a folder another process holds)
    if path.exists() and not path.is_dir():
        raise ConfigError(f"--out {path}: exists and is not a folder")
    if path.is_dir() and any(path.iterdir()):
        if not (path / marker).is_file():
            what = "--resume" if resume else "--overwrite" if overwrite else None
            raise ConfigError(f"--out {path}: the folder exists, is not empty and holds no {kind} (no {marker})"
                              + (f"; {what} only goes on with or replaces the folder of an earlier {kind}" if what else "")
                              + "; choose another folder")
        if not resume and not overwrite:
            raise ConfigError(f"--out {path}: holds an earlier {kind} ({marker}); --resume to go on with it (its "
                              "finished points are kept), --overwrite to replace it, or choose another folder")
        if resume and not os.access(path, os.W_OK | os.X_OK):
            raise ConfigError(f"--out {path}: cannot write the {kind}'s folder (permission denied)")


def _plain(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if hasattr(v, "item") and not isinstance(v, (str, bytes)):  # numpy scalars
        return _plain(v.item())
    return v


class RowsWriteError(OSError):
    """A finished row could not be appended to rows.jsonl (a full disk, a file-size limit): the
    rows before it are kept whole; the message names the file, the cause and how to go on."""


class RowStore:
    """``rows.jsonl``: appended durably (each row one ``os.write`` of a whole line, then fsync;
    a failed write is cut back so the file ends on its last whole row), read back by ``--resume``."""

    def __init__(self, folder: Path | str) -> None:
        self.folder = Path(folder)
        self.path = self.folder / ROWS
        self.repaired: str | None = None  # what load() cut off the file's end, said once

    def load(self) -> list[dict[str, Any]]:
        """The rows an earlier run of this sweep finished (none without the file). A last line cut
        off by a kill or a full disk is removed from the file (a warning says so), so the rows
        appended after it are whole lines; a row that failed for a reason of the machine (a full
        disk: ``RERUN_KEY``) is left out, so its point runs again. A damaged line before the last
        is a ConfigError naming it."""
        if not self.path.is_file():
            return []
        data = self.path.read_bytes()
        whole = data.rfind(b"\n") + 1
        tail = data[whole:]
        if tail.strip():
            try:
                json.loads(tail)
                cut = False
            except ValueError:
                cut = True
            self._repair(len(data), whole, tail, cut)
            data = data[:whole] if cut else data + b"\n"
        rows, machine = [], 0
        lines = data.decode("utf-8", "replace").splitlines()
        for n, line in enumerate(lines, 1):
            if not line.strip():
                continue
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                raise ConfigError(f"{self.path}: line {n} of {len(lines)} is not a JSON row ({line[:60]!r}...); the "
                                  "file is damaged there: remove that line (its point runs again with --resume), or "
                                  "start the sweep again in another --out") from None
            if not isinstance(row, dict):
                raise ConfigError(f"{self.path}: line {n} is not a row (a JSON object); the file is damaged there")
            if row.get(RERUN_KEY):
                machine += 1
                continue
            rows.append(row)
        if machine:
            warnings.warn(f"{self.path}: {machine} point(s) had failed for a reason of the machine (e.g. a full disk), "
                          "not of the point: they run again", UserWarning, stacklevel=2)
        return rows

    def _repair(self, size: int, whole: int, tail: bytes, cut: bool) -> None:
        """Make the file end on a whole line: cut a partial last line off, or end a whole last row
        that lacks its newline."""
        try:
            if cut:
                os.truncate(self.path, whole)
            else:
                with open(self.path, "ab") as fh:
                    fh.write(b"\n")
                    fh.flush()
                    os.fsync(fh.fileno())
        except OSError as e:
            raise RowsWriteError(e.errno, f"cannot repair the end of {self.path} ({e.strerror or e})",
                                 str(self.path)) from None
        if cut:
            self.repaired = (f"{self.path}: its last line was cut off ({size - whole} bytes, a sweep killed or out of "
                             "disk while writing it); removed, the point it belonged to runs again")
            warnings.warn(self.repaired, UserWarning, stacklevel=3)

    def append(self, row: Mapping[str, Any]) -> None:
        """Append one row as a whole line, durably (fsync); RowsWriteError when it cannot be, with
        the file cut back to its last whole row."""
        line = (json.dumps({k: _plain(v) for k, v in row.items() if k != "traceback"}, allow_nan=False)
                + "\n").encode("utf-8")
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            new = not self.path.exists()
            fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        except OSError as e:
            raise self._error(e, row) from None
        try:
            size = os.fstat(fd).st_size
            try:
                view = memoryview(line)
                while view:
                    view = view[os.write(fd, view):]
                os.fsync(fd)
            except OSError as e:
                try:
                    os.ftruncate(fd, size)  # (the file ends on its last whole row again)
                except OSError:
                    pass
                raise self._error(e, row) from None
        finally:
            os.close(fd)
        if new:  # the file's name itself durable too
            try:
                dfd = os.open(self.folder, os.O_RDONLY | os.O_DIRECTORY)
                try:
                    os.fsync(dfd)
                finally:
                    os.close(dfd)
            except OSError:
                pass

    def count(self) -> int:
        """The whole rows in the file now."""
        try:
            return self.path.read_bytes().count(b"\n")
        except OSError:
            return 0

    def _error(self, e: OSError, row: Mapping[str, Any]) -> RowsWriteError:
        return RowsWriteError(e.errno, f"cannot append the row of point {row.get('point')} to {self.path}: "
                                       f"{e.strerror or e}; the {self.count()} row(s) before it are kept",
                              str(self.path))

    def discard_unstarted(self, *written: Path) -> None:
        """When no point finished (no rows.jsonl; e.g. no Dask scheduler answered): remove the
        files this run wrote before its points (``written``) and the folder if it is empty then,
        so that nothing is left behind that a rerun would have to --overwrite."""
        if self.path.exists():
            return
        for f in written:
            Path(f).unlink(missing_ok=True)
        if self.folder.is_dir() and not any(self.folder.iterdir()):
            self.folder.rmdir()


def write_failed(command: str, exc: OSError, out: Path | str | None) -> int:
    """A sweep's file that could not be written (a full disk): one clear line on stderr naming the
    file, the cause and the rows kept, then exit code 1 (the command's own error, not a traceback)."""
    import sys

    if isinstance(exc, RowsWriteError):
        text = str(exc.strerror)
    else:
        where = Path(exc.filename) if exc.filename else None
        folder = where.parent if where is not None else (Path(out) if out is not None else None)
        kept = f"; the {RowStore(folder).count()} finished row(s) are kept in {folder / ROWS}" if folder else ""
        what = where or (f"the {command} files in {folder}" if folder else f"the {command} files")
        text = f"writing {what}: {exc.strerror or exc}{kept}"
    print(f"bench {command}: error: {text}; free some space (or fix the cause) and run the same command with "
          "--resume to go on", file=sys.stderr)
    return 1


def machine_failures(command: str, rows: list[Mapping[str, Any]], out: Path | str) -> int:
    """0, or 1 after a line on stderr when points failed for a reason of the machine (``RERUN_KEY``:
    a full disk while a point wrote its run): ``--resume`` runs them again."""
    import sys

    again = [r for r in rows if r.get(RERUN_KEY)]
    if not again:
        return 0
    print(f"bench {command}: error: {len(again)} point(s) failed for a reason of the machine, not of the point "
          f"(e.g. {again[0].get('reason')}); fix the cause (free some space) and run the same command with --resume "
          f"--out {out}: it runs those points again", file=sys.stderr)
    return 1
