"""A sweep's rows on disk as they finish: ``rows.jsonl`` in the sweep's folder, one JSON object
per finished point, appended and flushed at once, so an interrupted sweep keeps every finished
point and ``--resume`` reads them back (:meth:`RowStore.load`)."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any, Mapping

from bench.config import ConfigError
from bench.runner import check_out

ROWS = "rows.jsonl"


def open_folder(out: Path | str, *, kind: str, marker: str, resume: bool = False, overwrite: bool = False) -> Path:
    """A sweep's ``--out`` (every sweep command: grid, border, map), checked before any point runs
    and created: a new or empty folder; the folder of an earlier sweep (``marker``, the file it
    writes first: sweep.json, map.json) only with ``resume`` (go on there: its rows are kept) or
    ``overwrite`` (cleared first, as ``bench run --overwrite`` clears a run folder). A folder that
    cannot be made or written is a ConfigError, not a traceback."""
    path = Path(out)
    if resume and overwrite:
        raise ConfigError("--resume and --overwrite: --resume keeps the finished points in --out, --overwrite "
                          "clears them; give one of them")
    if path.is_dir() and any(path.iterdir()):
        if not (path / marker).is_file():
            what = "--resume" if resume else "--overwrite" if overwrite else None
            raise ConfigError(f"--out {path}: the folder exists, is not empty and holds no {kind} (no {marker})"
                              + (f"; {what} only goes on with or replaces the folder of an earlier {kind}" if what else "")
                              + "; choose another folder")
        if overwrite:
            import shutil

            shutil.rmtree(path)  # (made again, empty, below)
        elif not resume:
            raise ConfigError(f"--out {path}: holds an earlier {kind} ({marker}); --resume to go on with it (its "
                              "finished points are kept), --overwrite to replace it, or choose another folder")
        elif not os.access(path, os.W_OK | os.X_OK):
            raise ConfigError(f"--out {path}: cannot write the {kind}'s folder (permission denied)")
    if not path.is_dir() or not any(path.iterdir()):
        check_out(path, overwrite=False)  # a new or empty folder: made, and checked that it can be written
    return path


def _plain(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if hasattr(v, "item") and not isinstance(v, (str, bytes)):  # numpy scalars
        return _plain(v.item())
    return v


class RowStore:
    def __init__(self, folder: Path | str) -> None:
        self.folder = Path(folder)
        self.path = self.folder / ROWS

    def load(self) -> list[dict[str, Any]]:
        """The rows an earlier run of this sweep finished (none without the file); a last line
        cut off by a kill is left out."""
        if not self.path.is_file():
            return []
        rows = []
        for n, line in enumerate(self.path.read_text(encoding="utf-8").splitlines(), 1):
            if not line.strip():
                continue
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                if n < len(self.path.read_text(encoding="utf-8").splitlines()):
                    raise ConfigError(f"{self.path}: line {n} is not a JSON row; the file is damaged") from None
        return rows

    def append(self, row: Mapping[str, Any]) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        line = json.dumps({k: _plain(v) for k, v in row.items() if k != "traceback"}, allow_nan=False)
        with open(self.path, "a", encoding="utf-8") as fh:
            fh.write(line + "\n")
            fh.flush()
            os.fsync(fh.fileno())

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
