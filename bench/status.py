"""The status line of a running experiment (SPEC 17): elapsed and simulated time, real-time factor,
overruns, CAN frames received/sent, bag fill.

On a terminal it is one line rewritten in place about twice a second; otherwise (a log file, a
pipe, CI) a plain line every ``plain_every_s`` of wall time, so logs stay readable. ``--quiet``
turns it off. It writes to stderr: stdout keeps the run's summary.

:class:`StatusExtension` is the line as a run extension (bench.run_extension, ``RunConfig.status``):
a loop task updates it; the other extensions' ``status_values()`` (the CAN bridge's frame
counts) are shown in it.
"""

from __future__ import annotations

import sys
import time
from typing import Callable, Mapping, TextIO

from bench.loop import Task
from bench.run_extension import Opened, RunContext, RunExtension


class StatusLine:
    def __init__(self, duration_s: float, stream: TextIO | None = None, tty: bool | None = None,
                 every_s: float = 0.5, plain_every_s: float = 10.0,
                 extra: Callable[[], Mapping[str, float]] | None = None) -> None:
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty() if tty is None else tty
        self.every_s = every_s if self.tty else plain_every_s
        self.duration_s = duration_s
        self.extra = extra
        self._t0 = time.monotonic()
        self._last = self._t0  # the first line after a period: a short run prints none
        self.lines = 0

    def text(self, t_s: float, values: Mapping[str, float]) -> str:
        wall = time.monotonic() - self._t0
        rtf = t_s / wall if wall > 0 else 0.0
        parts = [f"sim {t_s:8.1f}/{self.duration_s:g} s", f"wall {wall:7.1f} s", f"{rtf:7.1f}x",
                 f"overruns {int(values.get('loop.overruns', 0))}"]
        x = dict(self.extra()) if self.extra else {}
        if "can.rx_accepted" in x:
            parts.append(f"CAN rx {int(x['can.rx_accepted'])} tx {int(x.get('can.tx_frames', 0))}")
        if "bag.fill" in values:
            parts.append(f"bag {100 * values['bag.fill']:.0f} %")
        return "  ".join(parts)

    def update(self, t_s: float, values: Mapping[str, float]) -> None:
        now = time.monotonic()
        if now - self._last < self.every_s:
            return
        self._last = now
        line = self.text(t_s, values)
        if self.tty:
            self.stream.write("\r" + line + "\x1b[K")
        else:
            self.stream.write(line + "\n")
        self.stream.flush()
        self.lines += 1

    def close(self) -> None:
        if self.tty and self.lines:
            self.stream.write("\n")
            self.stream.flush()


class StatusExtension(RunExtension):
    name = "status"

    def __init__(self) -> None:
        self.line: StatusLine | None = None

    def open(self, run: RunContext) -> Opened:
        sources = [e for e in run.extensions.values()
                   if type(e).status_values is not RunExtension.status_values]

        def extra() -> dict[str, float]:
            return {k: v for e in sources for k, v in e.status_values().items()}

        self.line = StatusLine(run.duration_s, extra=extra if sources else None)
        # at the log rate, at most 10 Hz of simulated time (a multiple of the step)
        every_s = max(1.0 / run.rate_Hz, run.dt_s * max(1, round(0.1 / run.dt_s)))
        return Opened(tasks=[Task("status", every_s, self.line.update)])

    def close(self, run: RunContext, outcome: str) -> None:
        if self.line is not None:
            self.line.close()
