"""Results of slow, deterministic set-up computations kept beside the compile cache.

An engine's steady states (a brentq solve each) and the inverse stationary map a torque-demand
experiment tabulates are the same in every process with the same parameters, map and code. A
:class:`Memo` keeps them, by a text key, in memory and in a JSON file in the cache folder of this
source version (``bench._jit``: a change of the code gives a fresh folder), named by a digest
of everything else they depend on (the caller's parameters and table). A memo that cannot be
read or written is simply empty: the values are computed again.

Floats are written with ``repr`` (JSON keeps them exact), so a value read back is the value that
was computed.
"""

from __future__ import annotations

import json
import os

from bench import _jit

MAX_ENTRIES = 20000  # a memo stops growing here (interactive use may ask for many points)


class Memo:
    def __init__(self, name: str, digest: str) -> None:
        self.path = _jit.CACHE_DIR / "memo" / f"{name}-{digest}.json" if _jit.CACHE_DIR is not None else None
        self._data: dict[str, object] = {}
        self._dirty = False
        if self.path is not None and self.path.exists():
            try:
                self._data = json.loads(self.path.read_text())
            except (OSError, ValueError):
                self._data = {}

    def get(self, key: str):
        return self._data.get(key)

    def put(self, key: str, value) -> None:
        if len(self._data) < MAX_ENTRIES:
            self._data[key] = value
            self._dirty = True

    def flush(self) -> None:
        if not self._dirty or self.path is None:
            return
        try:
            self.path.parent.mkdir(exist_ok=True)
            tmp = self.path.with_suffix(f".tmp{os.getpid()}")
            tmp.write_text(json.dumps(self._data))
            os.replace(tmp, self.path)
            self._dirty = False
        except OSError:
            pass
