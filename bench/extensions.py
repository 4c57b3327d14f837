"""The registry of the run extensions: one line each (the protocol: bench.run_extension).

A run composes the extensions of this list that its configuration and its bench ask for
(``when(config, bench)``), in this order: they open in it and close in the reverse order, and
their reports (run.json entries, the lines ``bench run`` prints) follow it. An extension's module
is imported only when a run asks for it, so a run without CAN, XCP or Rerun loads none of them.

The order holds these needs: the calibration record closes after the DAQ files (it appends to
measurement.mf4), the MF4's CAN bus logging and events after both (they go into the same file);
the TES bag analysis closes before them (a failed analysis is the outcome the files record); XCP
opens after CAN (XCP on CAN uses the bridge's bus) and closes before it; the status line opens
last and closes first, as the loop ends.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Callable

from bench.run_config import RunConfig


@dataclass(frozen=True)
class Extension:
    name: str
    extension: str  # "module:Class" (a bench.run_extension.RunExtension)
    when: Callable[[RunConfig, object], bool]  # (config, bench): the run asks for it

    def cls(self):
        mod, _, name = self.extension.partition(":")
        return getattr(importlib.import_module(mod), name)


EXTENSIONS: tuple[Extension, ...] = (
    Extension("faults", "bench.faults.extension:FaultReport", lambda c, b: "faults" in b.parts),
    Extension("catalyst", "bench.catalyst.extension:CatalystReport", lambda c, b: "catalyst" in b.parts),
    Extension("mdf_bus", "bench.can.mdf:MdfBusLogging", lambda c, b: c.can is not None and c.write_files),
    Extension("calibration", "bench.xcp.record:CalibrationRecord",
              lambda c, b: c.xcp is not None or c.replay_calibration is not None),
    Extension("daq", "bench.daq.extension:DaqFiles", lambda c, b: c.write_files),
    Extension("rerun", "bench.rerun_sink:RerunRecording", lambda c, b: c.rerun != "off"),
    Extension("cycle", "bench.hybrid.extension:CycleReport", lambda c, b: "hybrid" in b.parts),
    Extension("tes", "bench.review.tes_extension:BagReport", lambda c, b: b.tes_sampler is not None),
    Extension("can", "bench.can.extension:CanBus", lambda c, b: c.can is not None),
    Extension("xcp", "bench.xcp.server:XcpExtension", lambda c, b: c.xcp is not None),
    Extension("ak", "bench.ak.server:AkExtension", lambda c, b: c.ak is not None),
    Extension("replay_calibration", "bench.xcp.record:ReplayCalibration", lambda c, b: c.replay_calibration is not None),
    Extension("status", "bench.status:StatusExtension", lambda c, b: c.status),
)


def asked(config: RunConfig, bench) -> list:
    """The registry's extensions this run asks for, made (each module imported now), in order."""
    out = []
    for e in EXTENSIONS:
        if e.when(config, bench):
            ext = e.cls()()
            ext.name = e.name
            out.append(ext)
    return out
