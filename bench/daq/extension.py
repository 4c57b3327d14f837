"""The DAQ files of a run as a run extension (bench.run_extension): the logger as the run's sink.

Asked for by every run that writes files (``RunConfig.write_files``): the DAQ logger
(bench.daq.logger) writes ``daq.files`` (measurement.mf4 / .csv) in the run folder.
"""

from __future__ import annotations

import warnings

from bench.daq.logger import DaqLogger
from bench.run_extension import Opened, RunContext, RunExtension


class DaqFiles(RunExtension):
    name = "daq"

    def open(self, run: RunContext) -> Opened:
        if not run.params.daq.files:
            warnings.warn("daq.files is empty: this run writes no measurement file (only run.json)",
                          UserWarning, stacklevel=3)  # (at run_experiment's caller)
        return Opened(sinks=[DaqLogger(run.params.daq)])
