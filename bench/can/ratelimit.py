"""Rate-limited warnings for the CAN receive path (SPEC 14: bad input is logged, never a flood).

``RateLimitedLog.warn(key, msg, *args)`` logs at WARNING at most once per ``interval_s`` per key
(wall-clock, ``time.monotonic``); the warnings held back in between are counted and named in the
next warning of that key (``... (+41 more since the last warning)``) and in ``summary()``, which
the bridge logs once when it closes. The counts of *what* was received are kept elsewhere
(``CommandState``, the bus); this only decides what reaches the log.
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from typing import Callable


class RateLimitedLog:
    def __init__(self, logger: logging.Logger, interval_s: float = 1.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not interval_s >= 0:
            raise ValueError(f"interval_s must be >= 0, got {interval_s!r}")
        self.logger = logger
        self.interval_s = float(interval_s)
        self.clock = clock
        self._last: dict[str, float] = {}
        self._held: Counter[str] = Counter()
        self.events: Counter[str] = Counter()  # every call, per key
        self.emitted: Counter[str] = Counter()  # warnings written, per key

    def warn(self, key: str, msg: str, *args: object) -> bool:
        """Log ``msg % args`` at WARNING unless ``key`` warned less than ``interval_s`` ago
        (then DEBUG); True when it went out as a warning."""
        self.events[key] += 1
        now = self.clock()
        last = self._last.get(key)
        if last is not None and now - last < self.interval_s:
            self._held[key] += 1
            if self.logger.isEnabledFor(logging.DEBUG):
                self.logger.debug(msg, *args)
            return False
        held = self._held.pop(key, 0)
        self._last[key] = now
        self.emitted[key] += 1
        if held:
            self.logger.warning(msg + " (+%d more since the last warning)", *args, held)
        else:
            self.logger.warning(msg, *args)
        return True

    @property
    def held_back(self) -> int:
        return sum(self.events.values()) - sum(self.emitted.values())

    def summary(self) -> str:
        """One line: events per key and how many warnings were held back."""
        if not self.events:
            return "none"
        parts = ", ".join(f"{k} {n}" for k, n in sorted(self.events.items()))
        return f"{parts} ({self.held_back} repeated warnings held back)"
