"""XCP on CAN (SPEC 23): the slave on the CAN bridge's python-can bus, pyxcp's CAN transport as the
master, both on python-can's ``virtual`` interface."""

from __future__ import annotations

import struct
import time

import pytest

from bench.params import load_params
from bench.xcp.memory import measurement_address

pytest.importorskip("pyxcp")


@pytest.fixture(scope="module")
def can_run():
    from bench.background import BackgroundRun

    run = BackgroundRun(load_params("sine_load"), xcp="can", can="virtual:bench_xcp_test", speed="2",
                        duration_s=600.0, write_files=False)
    yield run
    run.stop()
    run.join()


def can_master():
    from pyxcp.config import create_application_from_config
    from pyxcp.master import Master

    from bench.xcp.can import xcp_ids

    cmd_id, res_id = xcp_ids()
    app = create_application_from_config({
        "Transport": {"CAN": {"interface": "virtual", "channel": "bench_xcp_test", "can_id_master": cmd_id,
                              "can_id_slave": res_id}},
        "General": {"disable_error_handling": True}})
    return Master("can", config=app)


def test_xcp_on_can_ids_come_from_the_dbc():
    from bench.can.dbc import load_dbc
    from bench.xcp.can import xcp_ids

    db = load_dbc()
    assert xcp_ids() == (db.get_message_by_name("XCP_Master").frame_id, db.get_message_by_name("XCP_Slave").frame_id)


def test_pyxcp_over_can_connects_reads_and_calibrates(can_run):
    slave = can_run.server.slave
    tau = slave.characteristic_address("engine.wall_wetting.tau_s")
    with can_master() as x:
        r = x.connect()
        assert (r.maxCto, r.maxDto) == (8, 8)
        assert x.identifier(1) == "bench"  # 5 bytes: GET_ID, then UPLOAD through the MTA
        assert "XCP on CAN" in x.identifier(0)  # longer than one frame: several UPLOADs
        speed32 = struct.unpack("<f", x.shortUpload(4, measurement_address("engine.speed_rpm", float32=True)))[0]
        assert 1900 < speed32 < 2100
        x.setMta(measurement_address("engine.speed_rpm"))
        speed64 = struct.unpack("<d", x.upload(7)[:7] + x.upload(1)[:1])[0]
        assert 1900 < speed64 < 2100
        # a float64 is 8 bytes, a DOWNLOAD on CAN carries 6: the value takes effect once both have arrived
        x.setMta(tau)
        new = struct.pack("<d", 0.4)
        x.download(new[:6])
        assert not slave.calibration_log
        x.download(new[6:])
        deadline = time.monotonic() + 10
        while not slave.calibration_log and time.monotonic() < deadline:
            time.sleep(0.01)
        assert [(e["name"], e["new"], e["how"]) for e in slave.calibration_log] == [
            ("engine.wall_wetting.tau_s", 0.4, "DOWNLOAD")]
        assert float(can_run.server.slave.bench.parts["engine"].constants.film.tau_s) == 0.4
        from pyxcp.types import XcpResponseError

        x.setMta(tau)
        x.download(struct.pack("<d", 99.0)[:6])
        with pytest.raises(XcpResponseError, match="OUT_OF_RANGE"):
            x.download(struct.pack("<d", 99.0)[6:])
        x.disconnect()


def test_daq_over_can_float32_on_the_100Hz_event(can_run):
    from bench.xcp.pyxcp_master import DaqCollector

    collector = DaqCollector()
    x = can_master()
    x.transport.policy = collector
    with x:
        x.connect()
        x.freeDaq()
        x.allocDaq(1)
        x.allocOdt(0, 2)
        x.allocOdtEntry(0, 0, 1)
        x.allocOdtEntry(0, 1, 1)
        x.setDaqPtr(0, 0, 0)
        x.writeDaq(0xFF, 4, 0, measurement_address("engine.speed_rpm", float32=True))
        x.setDaqPtr(0, 1, 0)
        x.writeDaq(0xFF, 4, 0, measurement_address("engine.map_kPa", float32=True))
        x.setDaqListMode(0x00, 0, 1, 1, 0)  # no time stamp (it would leave 3 bytes), event 1: 100 Hz
        x.startStopDaqList(2, 0)
        c0 = x.getDaqClock().timestamp
        sent0 = can_run.server.slave.odts_sent
        x.startStopSynch(1)
        time.sleep(1.0)
        x.startStopSynch(0)
        c1 = x.getDaqClock().timestamp
        time.sleep(0.1)
        x.disconnect()
    frames = list(collector.frames)
    pids = [f[0] for f in frames]
    assert set(pids) == {0, 1} and abs(pids.count(0) - pids.count(1)) <= 1
    assert len(frames) == can_run.server.slave.odts_sent - sent0  # every ODT the slave sent arrived
    assert pids.count(0) <= (c1 - c0) / 10_000 + 1  # at most one list per 100 Hz event of simulated time
    speed = [struct.unpack_from("<f", f, 1)[0] for f in frames if f[0] == 0]
    assert 1900 < min(speed) and max(speed) < 2100
    assert can_run.server.slave.odts_lost == 0
