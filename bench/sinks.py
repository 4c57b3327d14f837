"""The sink interface: where the loop's outputs go (python-can's bus/listener split).

A sink receives samples ``(t_s, values)`` from the loop's sink thread. It never
sees the physics step directly and must not assume it runs on the loop thread.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Protocol, runtime_checkable


@dataclass
class RunInfo:
    """What a sink needs to know about the run it records."""

    run_dir: Path | None  # None: nothing is written to disk
    experiment: str
    seed: int
    dt_s: float
    rate_Hz: float  # logging rate of the measurement sinks
    channels: tuple[str, ...]  # signal names this run has (bench.signals names)
    config: Mapping[str, Any] = field(default_factory=dict)  # configuration after overrides
    meta: dict[str, Any] = field(default_factory=dict)  # free-form extras (start time, ...)


@runtime_checkable
class Sink(Protocol):
    name: str

    def open(self, run: RunInfo) -> None: ...

    def write(self, t_s: float, values: Mapping[str, float]) -> None: ...

    def close(self, outcome: str) -> None: ...
