"""measurement.mf4 of a run with --can, read with asammdf as a CANape user would: the CAN frames as
ASAM bus logging (CAN_DataFrame) that ``extract_bus_logging`` decodes with the shipped DBC to the
values of the bench's own channels in the same file, and MDF events for valve openings, fault
switches, watchdog trips and calibration writes that match run.json and bag.json."""

from __future__ import annotations

import json
import threading
import time

import can
import cantools
import numpy as np
import pytest
from asammdf import MDF
from asammdf.blocks import v4_constants as v4c

from bench.can.commands import CommandSender, ValveCommand
from bench.can.dbc import DBC_PATH, load_dbc
from bench.params import load_params
from bench.run_config import RunConfig
from bench.runner import run_experiment
from bench.xcp.calibration import by_name


@pytest.fixture(scope="module")
def stationary_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("mdfbus") / "run"
    res = run_experiment(load_params("stationary", []),
                         RunConfig.from_options(out=d, speed="fast", duration_s=2.0, can="virtual:mdf_bus_logging"))
    assert res.loop.outcome == "completed"
    return d


def _bus_group(mdf: MDF) -> int:
    groups = [i for i, g in enumerate(mdf.groups) if g.channel_group.flags & v4c.FLAG_CG_BUS_EVENT]
    assert len(groups) == 1
    return groups[0]


def test_the_frames_are_bus_logging_with_the_dbc_attached_and_counted(stationary_run):
    doc = json.loads((stationary_run / "run.json").read_text())
    blf = list(can.BLFReader(str(stationary_run / "can.blf")))
    with MDF(stationary_run / "measurement.mf4") as mdf:
        gi = _bus_group(mdf)
        g = mdf.groups[gi]
        assert g.channel_group.acq_source.bus_type == v4c.BUS_TYPE_CAN
        assert "bench.dbc" in g.channel_group.comment
        assert [a.file_name for a in mdf.attachments] == ["bench.dbc"]
        assert mdf.extract_attachment(0)[0] == DBC_PATH.read_bytes()
        ids = mdf.get("CAN_DataFrame.ID", group=gi)
        dirs = mdf.get("CAN_DataFrame.Dir", group=gi).samples
        length = mdf.get("CAN_DataFrame.DataLength", group=gi).samples
        data = mdf.get("CAN_DataFrame.DataBytes", group=gi).samples
        names = {ch.name for g2 in mdf.groups for ch in g2.channels}
    assert "engine.speed_rpm" in names  # the signals are still there, beside the frames
    assert "engine_speed_rpm" in names  # asammdf decoded the frames on opening, with the attached DBC
    st = doc["sinks"]["can"]["stats"]
    assert len(ids.samples) == len(blf) == st["tx_frames"] == doc["sinks"]["mdf_bus"]["frames"]
    assert (dirs == 1).all()  # all sent (no client in this run)
    # the same frames as can.blf, in order: id, payload; times the simulated time
    assert ids.samples.tolist() == [m.arbitration_id for m in blf]
    assert [bytes(d[:n]) for d, n in zip(data, length)] == [bytes(m.data) for m in blf]
    t0 = blf[0].timestamp - ids.timestamps[0]
    assert np.allclose([m.timestamp - t0 for m in blf], ids.timestamps, atol=2e-6)
    assert ids.timestamps[0] == pytest.approx(1e-3)  # the first physics step


def test_extract_bus_logging_with_the_shipped_dbc_gives_the_bench_channels(stationary_run):
    db = cantools.database.load_file(str(DBC_PATH))
    # (process_bus_logging=False: only the file's own groups, not those asammdf decodes on opening)
    with MDF(stationary_run / "measurement.mf4", process_bus_logging=False) as mdf:
        bench_names = {ch.name for g in mdf.groups for ch in g.channels}
        by_dbc = {n.replace(".", "_"): n for n in bench_names}
        dec = mdf.extract_bus_logging({"CAN": [(str(DBC_PATH), 0)]})
        checked = 0
        for msg in db.messages:
            for sig in msg.signals:
                name = by_dbc.get(sig.name)
                if name is None or sig.name not in dec.channels_db:
                    continue  # (not a logged bench signal, or a frame this bench does not send)
                got = dec.get(sig.name, raw=True)  # (the raw counts: a signal with a value table decodes to text)
                want = mdf.get(name, raw=True)  # (enumerations as their numbers, as the DBC sends them)
                # the frames sent at the logger's row times (the frame carries that step's value)
                j = np.searchsorted(got.timestamps, want.timestamps - 1e-9)
                ok = j < len(got.timestamps)
                j, wt, wv = j[ok], want.timestamps[ok], want.samples[ok].astype(float)
                same_t = np.abs(got.timestamps[j] - wt) < 1e-9
                gv = got.samples[j].astype(float) * sig.scale + sig.offset  # the DBC's scaling
                lo = sig.minimum if sig.minimum is not None else -np.inf
                hi = sig.maximum if sig.maximum is not None else np.inf
                inside = same_t & np.isfinite(wv) & (wv >= lo) & (wv <= hi)  # (outside: clamped, or not available)
                assert inside.sum() >= 2, sig.name  # (the analyser: 1 Hz rows)
                np.testing.assert_allclose(gv[inside], wv[inside], rtol=0, atol=abs(sig.scale) * 0.5 + 1e-9,
                                           err_msg=sig.name)
                checked += 1
    assert checked >= 20


class _Client(threading.Thread):
    """A CAN client on the run's virtual bus: valve commands for ``hold_s`` of wall time after the
    bench's first frame (from the tenth on with ``open_now``: one manual opening), then silence,
    so the watchdog trips."""

    def __init__(self, channel: str, hold_s: float):
        super().__init__(daemon=True)
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.hold_s = hold_s
        self.stop = threading.Event()
        self.sender = CommandSender(load_dbc())

    def run(self):
        first, sent = None, 0
        while not self.stop.is_set():
            msg = self.bus.recv(0.02)
            if first is None and msg is not None:
                first = time.monotonic()
            if first is not None and time.monotonic() - first < self.hold_s:
                self.bus.send(self.sender.message(ValveCommand(open_now=sent >= 10, duration_s=0.2)))
                sent += 1
                time.sleep(0.02)
        self.bus.shutdown()


def test_events_for_valve_openings_fault_switches_watchdog_trips_and_calibration_writes(tmp_path):
    params = load_params("tes_rising", ["faults.misfire.enabled=true", "faults.misfire.start_s=0.5",
                                        "faults.misfire.duration_s=1.0"])
    from bench.assembly import Bench

    char = by_name(Bench(params))["brake.kp_per_rpm"]
    new = char.check(char.get(Bench(params)) * 1.25)
    client = _Client("mdf_bus_events", hold_s=1.0)
    client.start()
    try:
        res = run_experiment(params, RunConfig.from_options(
            out=tmp_path / "run", speed="realtime", duration_s=3.0, can="virtual:mdf_bus_events",
            replay_calibration=[{"t_s": 2.0, "name": "brake.kp_per_rpm", "new": new}]))
    finally:
        client.stop.set()
        client.join(5)
    assert res.loop.outcome == "completed"
    run_dir = tmp_path / "run"
    doc = json.loads((run_dir / "run.json").read_text())
    bag = json.loads((run_dir / "bag.json").read_text())
    trips = doc["sinks"]["can"]["stats"]["watchdog_trips_s"]
    assert len(trips) == 1
    switches = doc["faults"]["switches"]
    assert [(s["fault"], s["on"]) for s in switches] == [("misfire", True), ("misfire", False)]
    assert len(bag["openings"]) == 1  # the client's
    with MDF(run_dir / "measurement.mf4") as mdf:
        events = [(e.name, e.sync_base * e.sync_factor, e.comment, e.cause, e.range_type, e.parent) for e in mdf.events]
        assert "calibration.parameter" in {ch.name for g in mdf.groups for ch in g.channels}
    by = {}
    for i, (name, t, comment, cause, rng, start) in enumerate(events):
        by.setdefault(name, []).append((i, t, comment, cause, rng, start))
    assert [t for _, t, *_ in by["watchdog trip"]] == pytest.approx(trips)
    assert by["watchdog trip"][0][3] == v4c.EVENT_CAUSE_ERROR
    assert [t for _, t, *_ in by["fault misfire on"] + by["fault misfire off"]] == pytest.approx(
        [s["t_s"] for s in switches])
    assert "by schedule" in by["fault misfire on"][0][2]
    opens, closes = by["valve open"], by["valve close"]
    assert [t for _, t, *_ in opens] == pytest.approx([o["open_s"] for o in bag["openings"]])
    assert [t for _, t, *_ in closes] == pytest.approx([o["close_s"] for o in bag["openings"]])
    assert all(o[4] == v4c.EVENT_RANGE_TYPE_BEGINNING for o in opens)
    assert all(c[4] == v4c.EVENT_RANGE_TYPE_END for c in closes)
    # each close links its open (asammdf reads the range-start link into ``parent``)
    assert [c[5] for c in closes] == [o[0] for o in opens]
    (cal,) = by["calibration brake.kp_per_rpm"]
    (rec,) = doc["calibration"]
    assert cal[1] == pytest.approx(rec["t_s"]) and cal[3] == v4c.EVENT_CAUSE_USER
    assert f"-> {rec['new']!r}" in cal[2]
    assert len(events) == doc["sinks"]["mdf_bus"]["events"] == len(trips) + len(switches) + 2 * len(
        bag["openings"]) + 1
    assert [t for _, t, *_ in events] == sorted(t for _, t, *_ in events)


def test_a_run_without_can_writes_no_bus_group_and_no_events(tmp_path):
    res = run_experiment(load_params("stationary", []),
                         RunConfig.from_options(out=tmp_path / "run", speed="fast", duration_s=0.5))
    assert res.loop.outcome == "completed"
    with MDF(tmp_path / "run" / "measurement.mf4") as mdf:
        assert not any(g.channel_group.flags & v4c.FLAG_CG_BUS_EVENT for g in mdf.groups)
        assert not mdf.events
    assert "mdf_bus" not in json.loads((tmp_path / "run" / "run.json").read_text())["sinks"]


def test_frame_records_keep_id_flags_and_payload_of_classic_extended_and_fd_frames():
    from bench.can.bridge import FrameRecord
    from bench.can.mdf import frame_records

    msgs = [can.Message(arbitration_id=0x100, data=b"", is_extended_id=False, is_rx=False),
            can.Message(arbitration_id=0x1ABCDEF, data=b"\x01\x02\x03", is_extended_id=True, is_rx=True),
            can.Message(arbitration_id=0x7FF, data=bytes(range(8)), is_extended_id=False, is_rx=False),
            can.Message(arbitration_id=0x200, data=bytes(range(64)), is_fd=True, bitrate_switch=True,
                        is_extended_id=False, is_rx=False)]
    rec = FrameRecord()
    for i, m in enumerate(msgs):
        rec.add(m, 0.1 * i)
    r = frame_records(rec)
    assert r["CAN_DataFrame.ID"].tolist() == [m.arbitration_id for m in msgs]
    assert r["CAN_DataFrame.IDE"].tolist() == [0, 1, 0, 0]
    assert r["CAN_DataFrame.Dir"].tolist() == [1, 0, 1, 1]  # 0 received, 1 sent
    assert r["CAN_DataFrame.DataLength"].tolist() == [0, 3, 8, 64]
    assert r["CAN_DataFrame.DLC"].tolist() == [0, 3, 8, 15]  # 64 bytes of CAN FD: DLC code 15
    assert r["CAN_DataFrame.EDL"].tolist() == [0, 0, 0, 1] and r["CAN_DataFrame.BRS"].tolist() == [0, 0, 0, 1]
    for row, m in zip(r["CAN_DataFrame.DataBytes"], msgs):
        assert bytes(row[:len(m.data)]) == bytes(m.data) and not row[len(m.data):].any()
