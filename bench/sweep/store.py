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

ROWS = "rows.jsonl"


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

    def clear(self) -> None:
        if self.path.exists():
            self.path.unlink()
