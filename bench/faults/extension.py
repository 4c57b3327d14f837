"""The fault schedule's record as a run extension (bench.run_extension): what was injected and
when (``FaultSchedule.report``) in run.json (``faults``)."""

from __future__ import annotations

from bench.run_extension import Report, RunContext, RunExtension


class FaultReport(RunExtension):
    name = "faults"

    def close(self, run: RunContext, outcome: str) -> Report:
        return Report(run_json={"faults": run.bench.parts["faults"].report()})
