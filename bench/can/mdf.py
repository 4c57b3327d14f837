"""The CAN frames and the run's events in measurement.mf4, as CANape and bus loggers write them.

A run with ``--can`` and an MF4 among ``daq.files`` gets, once the DAQ files are closed
(:class:`MdfBusLogging`, a run extension: bench.run_extension):

* **ASAM MDF bus logging**: a channel group (bus-event flag, source of type bus, bus type CAN;
  asammdf shows it as ``CAN``) whose one structure channel ``CAN_DataFrame`` holds, per frame the bench sent or
  received (those can.blf logs), ``BusChannel`` (1), ``ID``, ``IDE`` (1: 29-bit id), ``DLC``,
  ``DataLength``, ``DataBytes`` (64 bytes, the payload first), ``Dir`` (0 Rx, 1 Tx), ``EDL``,
  ``BRS``, ``ESI`` -- the layout python-can's MF4 writer and asammdf use. The master is the
  bench's simulated time, the same axis as the signals' groups. The DBC the bridge encodes with
  (the shipped ``bench.dbc``) is embedded as an attachment of the channel and named in the
  group's comment, so ``MDF(path).extract_bus_logging({"CAN": [(dbc, 0)]})`` decodes it, and
  asammdf, opening the file, decodes it with the attached DBC by itself (groups ``from CAN1
  message ID=0x200`` ... with the DBC's signal names, ``engine_speed_rpm``).
* **MDF events** (EV blocks, ``mdf.events`` in asammdf), time-synchronised (``sync_base`` 1,
  ``sync_factor`` the simulated time in s), what run.json and bag.json record:

  ===================  =====================================  ===============  ======
  event name           when                                   type / range     cause
  ===================  =====================================  ===============  ======
  ``valve open``       each TES valve opening (bag.json's      trigger, begin   tool
                       ``openings``: ``open_s``)
  ``valve close``      its end (``close_s``); links the open   trigger, end     tool
  ``fault FAULT on``   a fault switch (run.json ``faults.      trigger, point   error
  / ``off``            switches``: ``t_s``, ``by``)
  ``watchdog trip``    the CAN command watchdog tripped        trigger, point   error
                       (``sinks.can.stats.watchdog_trips_s``)
  ``calibration NAME`` a calibration write (run.json           marker, point    user
                       ``calibration``: ``t_s``, ``old``, ``new``)
  ===================  =====================================  ===============  ======

  Each event's comment says what happened in words (``by schedule``, ``12.5 -> 13``).

The file is read and rewritten with asammdf (as the calibration group is: bench.xcp.record); a
run without ``--can`` neither writes these nor imports asammdf. An error while rewriting leaves
the file as the DAQ logger closed it and goes to run.json (``sinks.mdf_bus.error``).
"""

from __future__ import annotations

from dataclasses import dataclass
from hashlib import md5
from pathlib import Path
from typing import Sequence

import numpy as np

from bench.can.bridge import FrameRecord
from bench.run_extension import Report, RunContext, RunExtension

GROUP = "CAN bus"
BUS_CHANNEL = 1  # the one CAN channel of the bench (BLF numbers it 1 too)
FRAME_DTYPE = np.dtype([
    ("CAN_DataFrame.BusChannel", "<u1"), ("CAN_DataFrame.ID", "<u4"), ("CAN_DataFrame.IDE", "<u1"),
    ("CAN_DataFrame.DLC", "<u1"), ("CAN_DataFrame.DataLength", "<u1"), ("CAN_DataFrame.DataBytes", "(64,)u1"),
    ("CAN_DataFrame.Dir", "<u1"), ("CAN_DataFrame.EDL", "<u1"), ("CAN_DataFrame.BRS", "<u1"),
    ("CAN_DataFrame.ESI", "<u1"),
])
_FD_DLC = {12: 9, 16: 10, 20: 11, 24: 12, 32: 13, 48: 14, 64: 15}  # CAN FD: payload length -> DLC code (ISO 11898-1)


@dataclass(frozen=True)
class Event:
    """One MDF event: ``kind`` picks type, range and cause (the module docstring's table)."""

    t_s: float
    name: str
    comment: str
    kind: str  # "open", "close", "fault", "watchdog", "calibration"


def frame_records(frames: FrameRecord) -> np.ndarray:
    """The frames as ``CAN_DataFrame`` records (FRAME_DTYPE)."""
    n = len(frames)
    rec = np.zeros(n, FRAME_DTYPE)
    flags = np.frombuffer(frames.flags, np.uint8) if n else np.zeros(0, np.uint8)
    lengths = np.frombuffer(frames.lengths, np.uint8) if n else np.zeros(0, np.uint8)
    rec["CAN_DataFrame.BusChannel"] = BUS_CHANNEL
    rec["CAN_DataFrame.ID"] = np.frombuffer(frames.ids, np.uint32) if n else 0
    rec["CAN_DataFrame.IDE"] = (flags & FrameRecord.EXTENDED) != 0
    rec["CAN_DataFrame.Dir"] = (flags & FrameRecord.RX) == 0  # 0 Rx, 1 Tx
    rec["CAN_DataFrame.EDL"] = (flags & FrameRecord.FD) != 0
    rec["CAN_DataFrame.BRS"] = (flags & FrameRecord.BRS) != 0
    rec["CAN_DataFrame.ESI"] = (flags & FrameRecord.ESI) != 0
    rec["CAN_DataFrame.DataLength"] = lengths
    rec["CAN_DataFrame.DLC"] = [_FD_DLC.get(int(n_), n_) if fd else n_
                                for n_, fd in zip(lengths.tolist(), rec["CAN_DataFrame.EDL"].tolist())]
    data = np.frombuffer(bytes(frames.data), np.uint8)
    # payload byte k of frame i at row i, column k: rows repeated by length, columns counted from each start
    rows = np.repeat(np.arange(n), lengths)
    starts = np.cumsum(lengths, dtype=np.int64) - lengths
    rec["CAN_DataFrame.DataBytes"][rows, np.arange(len(data)) - np.repeat(starts, lengths)] = data
    return rec


def run_events(run: RunContext) -> list[Event]:
    """The run's events in time order: valve openings, fault switches, watchdog trips, calibration writes."""
    out: list[Event] = []
    valve = run.bench.parts.get("valve")
    for i, o in enumerate(getattr(valve, "openings", ()) or ()):
        out.append(Event(o["open_s"], "valve open", f"TES valve opening {i + 1} (command open)", "open"))
        out.append(Event(o["close_s"], "valve close", f"TES valve opening {i + 1} (command close)", "close"))
    faults = run.bench.parts.get("faults")
    for sw in (faults.report()["switches"] if faults is not None else ()):
        state = "on" if sw["on"] else "off"
        out.append(Event(sw["t_s"], f"fault {sw['fault']} {state}", f"fault {sw['fault']} switched {state} by "
                         f"{sw['by']}", "fault"))
    can_ext = run.extension("can")
    bridge = getattr(can_ext, "bridge", None)
    for t in (bridge.watchdog.trip_times_s if bridge is not None else ()):
        out.append(Event(t, "watchdog trip", f"CAN command watchdog tripped (no valid command for "
                         f"{bridge.watchdog.timeout_s:g} s): safe state", "watchdog"))
    for c in getattr(run.extension("calibration"), "log", ()):  # (closed before this extension)
        out.append(Event(c["t_s"], f"calibration {c['name']}", f"{c['name']}: {c['old']!r} -> {c['new']!r} "
                         f"({c.get('how', 'write')})", "calibration"))
    out.sort(key=lambda e: e.t_s)  # (stable: an opening before its close at the same time)
    return out


def write_bus_logging(path: Path | str, frames: FrameRecord, dbc_path: Path | str, events: Sequence[Event]) -> None:
    """Add the ``CAN bus`` group (when there are frames) and the events to an MDF4 file (rewritten in place)."""
    # asammdf is imported here, at the close of a --can run only: it pulls in pandas (start-up time)
    from asammdf import MDF, Signal
    from asammdf.blocks import v4_constants as v4c
    from asammdf.blocks.v4_blocks import EventBlock, SourceInformation

    path, dbc_path = Path(path), Path(dbc_path)
    tmp = path.with_suffix(".bus.mf4")
    with MDF(path) as mdf:
        if len(frames):
            data = dbc_path.read_bytes()
            mdf.append(Signal(np.array(frame_records(frames)), np.array(frames.t_s, dtype=np.float64),
                              name="CAN_DataFrame", attachment=(data, dbc_path.name, md5(data).digest()),
                              source=SourceInformation(source_type=v4c.SOURCE_BUS, bus_type=v4c.BUS_TYPE_CAN),
                              comment=f"CAN frames sent and received by the bench; database {dbc_path.name}"),
                       comment=f"CAN bus logging (CAN_DataFrame); database: {dbc_path.name}", acq_name=GROUP)
        kinds = {  # kind -> (event type, range type, cause)
            "open": (v4c.EVENT_TYPE_TRIGGER, v4c.EVENT_RANGE_TYPE_BEGINNING, v4c.EVENT_CAUSE_TOOL),
            "close": (v4c.EVENT_TYPE_TRIGGER, v4c.EVENT_RANGE_TYPE_END, v4c.EVENT_CAUSE_TOOL),
            "fault": (v4c.EVENT_TYPE_TRIGGER, v4c.EVENT_RANGE_TYPE_POINT, v4c.EVENT_CAUSE_ERROR),
            "watchdog": (v4c.EVENT_TYPE_TRIGGER, v4c.EVENT_RANGE_TYPE_POINT, v4c.EVENT_CAUSE_ERROR),
            "calibration": (v4c.EVENT_TYPE_MARKER, v4c.EVENT_RANGE_TYPE_POINT, v4c.EVENT_CAUSE_USER),
        }
        last_open = None
        for e in events:
            ev_type, range_type, cause = kinds[e.kind]
            ev = EventBlock(event_type=ev_type, sync_type=v4c.EVENT_SYNC_TYPE_S, range_type=range_type, cause=cause,
                            flags=0, sync_base=1, sync_factor=float(e.t_s))
            ev.name, ev.comment = e.name, e.comment
            if e.kind == "open":
                last_open = len(mdf.events)
            elif e.kind == "close" and last_open is not None:
                ev.range_start, last_open = last_open, None  # the end links its beginning
            mdf.events.append(ev)
        mdf.save(tmp, overwrite=True)
    tmp.replace(path)


class MdfBusLogging(RunExtension):
    """The CAN frames and the run's events into measurement.mf4 once the DAQ files are closed (a
    run with ``--can``); the counts in run.json (``sinks.mdf_bus``)."""

    name = "mdf_bus"

    def close(self, run: RunContext, outcome: str) -> Report | None:
        bridge = getattr(run.extension("can"), "bridge", None)
        mf4 = run.run_dir / "measurement.mf4" if run.run_dir is not None else None
        if bridge is None or bridge.frames is None or mf4 is None or not mf4.is_file():
            return None
        events = run_events(run)
        entry: dict = {"file": mf4.name, "frames": len(bridge.frames), "events": len(events),
                       "database": bridge.dbc_path.name, "error": None}
        try:
            write_bus_logging(mf4, bridge.frames, bridge.dbc_path, events)
        except Exception as exc:  # noqa: BLE001 - the file stays as the DAQ logger closed it; run.json says why
            entry["error"] = f"{type(exc).__name__}: {exc}"
        return Report(sinks={"mdf_bus": entry})
