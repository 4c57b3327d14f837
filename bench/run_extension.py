"""The run-extension protocol: what a run is made of besides the bench, the loop and run.json.

A run (``bench.runner.run_experiment``) builds the bench, then composes the extensions it was
asked for (the registry ``bench.extensions``, and any given by the caller). Each extension is a
:class:`RunExtension` and takes part in the run in three steps:

``check(run)``
    Before anything is written: check its options (``run.config``) against the built bench,
    raising ``bench.config.ConfigError`` naming the option and what is allowed. It may take a
    resource that must exist before the run folder does (the XCP slave binds its UDP port);
    ``close`` releases it.
``open(run) -> Opened | None``
    Once the run folder and run.json (outcome ``running``) exist (``run.run_dir``; None for a
    run without files): loop tasks, sinks, hooks around each physics step, a ``start`` callback
    called just before the loop runs. Extensions open in the registry's order.
``close(run, outcome) -> Report | None``
    After the loop, in the reverse order (the sinks an extension gave are closed just before it,
    with the run's outcome so far): its entries for run.json, the lines ``bench run`` prints,
    warnings, the values of the run's summary; ``Report.failed`` makes the run fail.

An exception in ``check`` or ``open`` (or anything before the loop runs) closes every extension
checked so far, in reverse order, with outcome ``failed`` and nothing reported. Extensions find
each other by name through ``run.extension(name)`` (XCP on CAN uses the CAN bridge's bus).
See docs/run-extensions.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Mapping, Sequence

if TYPE_CHECKING:  # (annotations only: the CLI imports this module, and bench.loop loads numpy)
    from bench.loop import Task
    from bench.run_config import RunConfig
    from bench.sinks import RunInfo, Sink


@dataclass
class RunContext:
    """The run as its extensions see it; the runner fills ``run_dir`` and ``info`` before ``open``."""

    params: Any  # the BenchParams of the run (its daq.rate_Hz the run's logging rate)
    config: RunConfig
    bench: Any  # the built bench.assembly.Bench
    rate_Hz: float  # the logging rate
    duration_s: float  # the simulated seconds asked for
    run_record: dict[str, Any]  # run.json's configuration.run (an extension may add its entry)
    new_bench: Callable[[Any], Any]  # a fresh bench of other parameters (the TES stationary reference)
    run_dir: Path | None = None
    info: RunInfo | None = None
    extensions: dict[str, "RunExtension"] = field(default_factory=dict)  # by name, in opening order

    @property
    def dt_s(self) -> float:
        return self.config.dt_s

    def extension(self, name: str) -> "RunExtension | None":
        """The run's extension of that name (None when the run was not asked for it)."""
        return self.extensions.get(name)


@dataclass
class Opened:
    """What an opened extension adds to the run."""

    tasks: Sequence[Task] = ()  # loop tasks (bench.loop.Task), after the logging task
    sinks: Sequence[Sink] = ()  # fed with the logged samples on their own threads
    before_step: Callable[[float], None] | None = None  # (t_s) before each physics step (CAN commands)
    after_step: Callable[[float, Mapping[str, float]], None] | None = None  # (t_s, values) after each step
    per_step: bool = False  # the loop must step one physics step at a time (a task at the physics rate)
    start: Callable[[], None] | None = None  # just before the loop runs (the XCP slave starts serving)
    # inputs whose per-step budgets the loop's overload report reads (name -> an object with
    # ``input_stats()``: the CAN bridge, the XCP slave)
    inputs: Mapping[str, Any] = field(default_factory=dict)


@dataclass
class Report:
    """What a closed extension gives the run."""

    run_json: dict[str, Any] = field(default_factory=dict)  # top-level run.json entries ("faults", "catalyst")
    sinks: dict[str, Any] = field(default_factory=dict)  # entries of run.json's "sinks" ("can", "xcp")
    summary: dict[str, Any] = field(default_factory=dict)  # added to the run's summary ("cycle")
    lines: list[str] = field(default_factory=list)  # the lines `bench run` prints in its summary
    warnings: list[str] = field(default_factory=list)  # what a reader of the results must know
    results: dict[str, Any] = field(default_factory=dict)  # RunResult attributes ("bag")
    failed: str | None = None  # the run fails with this reason (the bag analysis raised)


def fmt(v: float | None, spec: str = ".3f") -> str:
    """A number of a summary line: ``n/a`` for none or a non-finite value."""
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)


class RunExtension:
    """Base of the run extensions: every step is optional (see the module docstring)."""

    name: str = "extension"

    def check(self, run: RunContext) -> None:
        """ConfigError for options this extension cannot run with; nothing may be written."""

    def open(self, run: RunContext) -> Opened | None:
        return None

    def close(self, run: RunContext, outcome: str) -> Report | None:
        return None

    def status_values(self) -> Mapping[str, float]:
        """Values for the status line (bench.status), read on the loop thread."""
        return {}


class ExtraSinks(RunExtension):
    """Sinks of the caller (``run_experiment(..., sinks=...)``): opened with the run's own."""

    name = "sinks"

    def __init__(self, sinks: Sequence[Sink]) -> None:
        self.sinks = tuple(sinks)

    def open(self, run: RunContext) -> Opened:
        return Opened(sinks=self.sinks)


class StepHook(RunExtension):
    """``fn(t_s, values)`` after every physics step (the run then steps one step at a time)."""

    name = "on_step"

    def __init__(self, fn: Callable[[float, Mapping[str, float]], None]) -> None:
        self.fn = fn

    def open(self, run: RunContext) -> Opened:
        return Opened(after_step=self.fn, per_step=True)
