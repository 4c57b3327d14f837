"""The drive cycle's report as a run extension (bench.run_extension), asked for when the bench
has the part ``hybrid``: the cycle's figures in the run's summary (``cycle``) and in ``bench
run``'s summary, and ``cycle.png`` in the run folder from the logged samples of
:data:`bench.hybrid.report.PLOT_SIGNALS`."""

from __future__ import annotations

from bench.hybrid.report import PLOT_SIGNALS, format_cycle, plot_cycle
from bench.run_extension import Opened, Report, RunContext, RunExtension
from bench.sinks import SampleCollector


class CycleReport(RunExtension):
    name = "cycle"

    def __init__(self) -> None:
        self.samples: SampleCollector | None = None

    def open(self, run: RunContext) -> Opened | None:
        if run.run_dir is None:
            return None
        self.samples = SampleCollector(PLOT_SIGNALS)
        return Opened(sinks=[self.samples])

    def close(self, run: RunContext, outcome: str) -> Report:
        r = run.bench.parts["hybrid"].report()
        report = Report(summary={"cycle": r}, lines=[format_cycle(r)])
        if self.samples is not None:
            try:
                t, cols = self.samples.arrays()
                if len(t):
                    plot_cycle(run.run_dir / "cycle.png", t, cols, r)
            except Exception as exc:  # noqa: BLE001 - the run stays described without its plot
                report.sinks["cycle_plot"] = {"error": f"{type(exc).__name__}: {exc}"}
        return report
