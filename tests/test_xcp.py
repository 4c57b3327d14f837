"""XCP slave (SPEC 23): the protocol byte by byte, and pyxcp as the real master over UDP on loopback."""

from __future__ import annotations

import math
import struct

import pytest

from bench.assembly import Bench
from bench.params import load_params
from bench.xcp.memory import CALIBRATION_BASE, SLOT, measurement_address
from bench.xcp.protocol import Cmd, Err
from bench.xcp.slave import XcpSlave

pyxcp = pytest.importorskip("pyxcp")


# ------------------------------------------------------------------ the slave without a transport
@pytest.fixture(scope="module")
def bench():
    return Bench(load_params("sine_load"))


@pytest.fixture
def slave(bench):
    s = XcpSlave(bench, dt_s=1e-3, log_rate_Hz=20.0)
    s.on_step(0.0)
    assert s.handle(bytes([Cmd.CONNECT, 0]))[0][0] == 0xFF
    return s


def one(slave, *b) -> bytes:
    out = slave.handle(bytes(b))
    assert len(out) == 1
    return out[0]


def test_disconnected_slave_answers_only_connect(bench):
    s = XcpSlave(bench, dt_s=1e-3)
    assert s.handle(bytes([Cmd.GET_STATUS])) == []
    assert s.ignored_disconnected == 1
    r = one(s, Cmd.CONNECT, 0)
    # RES, resources CAL/PAG + DAQ, COMM_MODE_BASIC (Intel, byte granularity, optional info), MAX_CTO, MAX_DTO
    assert r[:4] == bytes([0xFF, 0x05, 0x80, 255]) and struct.unpack_from("<H", r, 4)[0] == 1024
    assert one(s, Cmd.DISCONNECT) == b"\xff"
    assert s.handle(bytes([Cmd.GET_STATUS])) == []


@pytest.mark.parametrize("packet, code", [
    (bytes([0xC9]), Err.CMD_UNKNOWN),  # not a command
    (bytes([Cmd.MODIFY_BITS, 0, 0, 0]), Err.CMD_UNKNOWN),  # a command this slave has not
    (bytes([Cmd.SET_MTA, 0, 0]), Err.CMD_SYNTAX),  # too short
    (bytes([Cmd.SHORT_UPLOAD, 8]), Err.CMD_SYNTAX),
    (bytes([Cmd.UPLOAD, 0]), Err.OUT_OF_RANGE),  # 0 bytes
    (bytes([Cmd.SHORT_UPLOAD, 8, 0, 0]) + struct.pack("<I", 0x0500_0000), Err.ACCESS_DENIED),  # no memory there
    (bytes([Cmd.SHORT_UPLOAD, 8, 0, 1]) + struct.pack("<I", CALIBRATION_BASE), Err.OUT_OF_RANGE),  # address ext
    (bytes([Cmd.SHORT_DOWNLOAD, 8, 0, 0]) + struct.pack("<I", measurement_address("engine.speed_rpm"))
     + struct.pack("<d", 1.0), Err.WRITE_PROTECTED),  # a measurement is read-only
    (bytes([Cmd.SET_CAL_PAGE, 0x03, 0, 7]), Err.PAGE_NOT_VALID),
    (bytes([Cmd.SET_CAL_PAGE, 0x03, 4, 0]), Err.SEGMENT_NOT_VALID),
    (bytes([Cmd.SET_CAL_PAGE, 0x00, 0, 0]), Err.MODE_NOT_VALID),
    (bytes([Cmd.COPY_CAL_PAGE, 0, 0, 0, 1]), Err.WRITE_PROTECTED),  # onto the reference page
    (bytes([Cmd.ALLOC_ODT, 0, 0, 0, 1]), Err.SEQUENCE),  # before ALLOC_DAQ
    (bytes([Cmd.WRITE_DAQ, 0xFF, 8, 0, 0, 0, 0, 0]), Err.SEQUENCE),  # before SET_DAQ_PTR
    (bytes([Cmd.START_STOP_DAQ_LIST, 1, 0, 0]), Err.OUT_OF_RANGE),  # no DAQ list 0
    (bytes([Cmd.UNLOCK, 2, 1, 2]), Err.SEQUENCE),  # UNLOCK without GET_SEED
])
def test_error_packets_are_the_standards_and_counted(slave, packet, code):
    assert one(slave, *packet) == bytes([0xFE, code])
    assert slave.errors[Err(code).name] == 1
    assert one(slave, Cmd.GET_STATUS)[0] == 0xFF  # the slave goes on


def test_synch_answers_err_cmd_synch_not_counted_as_error(slave):
    assert one(slave, Cmd.SYNCH) == bytes([0xFE, 0x00])
    assert not slave.errors


def test_short_upload_and_mta_upload_read_the_last_step(slave, bench):
    a = measurement_address("engine.speed_rpm")
    r = one(slave, Cmd.SHORT_UPLOAD, 8, 0, 0, *struct.pack("<I", a))
    assert struct.unpack("<d", r[1:])[0] == pytest.approx(bench.last["engine.speed_rpm"])
    assert one(slave, Cmd.SET_MTA, 0, 0, 0, *struct.pack("<I", a)) == b"\xff"
    r1, r2 = one(slave, Cmd.UPLOAD, 4), one(slave, Cmd.UPLOAD, 4)  # the MTA moves on
    assert struct.unpack("<d", r1[1:] + r2[1:])[0] == pytest.approx(bench.last["engine.speed_rpm"])


def test_build_checksum_is_the_crc32_of_the_calibration_page(slave):
    """BUILD_CHECKSUM over the MTA block: XCP_CRC_32 (type 0x09) as pyxcp's checksum module computes
    it from the uploaded bytes; the MTA moves past the block; a written value changes it."""
    from pyxcp.checksum import check

    n = SLOT * len(slave.chars)

    def page() -> bytes:
        assert one(slave, Cmd.SET_MTA, 0, 0, 0, *struct.pack("<I", CALIBRATION_BASE)) == b"\xff"
        data = b""
        while len(data) < n:
            data += one(slave, Cmd.UPLOAD, min(248, n - len(data)))[1:]
        return data

    def checksum() -> tuple[int, int]:
        assert one(slave, Cmd.SET_MTA, 0, 0, 0, *struct.pack("<I", CALIBRATION_BASE)) == b"\xff"
        r = one(slave, Cmd.BUILD_CHECKSUM, 0, 0, 0, *struct.pack("<I", n))
        assert r[0] == 0xFF and len(r) == 8
        return r[1], struct.unpack_from("<I", r, 4)[0]

    kind, crc = checksum()
    before = page()
    assert kind == 0x09 and crc == check(before, "XCP_CRC_32")
    assert one(slave, Cmd.SET_MTA, 0, 0, 0, *struct.pack("<I", CALIBRATION_BASE)) == b"\xff"
    assert one(slave, Cmd.BUILD_CHECKSUM, 0, 0, 0, *struct.pack("<I", SLOT))[0] == 0xFF
    assert one(slave, Cmd.UPLOAD, SLOT)[1:] == before[SLOT:2 * SLOT]  # the MTA moved past the block
    _, a = _char(slave, "engine.wall_wetting.tau_s")
    assert one(slave, Cmd.SHORT_DOWNLOAD, 8, 0, 0, *struct.pack("<I", a), *struct.pack("<d", 0.3)) == b"\xff"
    kind2, crc2 = checksum()
    assert crc2 != crc and crc2 == check(page(), "XCP_CRC_32")
    # too big: ERR_OUT_OF_RANGE with the largest block in the packet; unreadable memory: ACCESS_DENIED
    from bench.xcp.slave import MAX_CHECKSUM_BLOCK

    r = one(slave, Cmd.BUILD_CHECKSUM, 0, 0, 0, *struct.pack("<I", MAX_CHECKSUM_BLOCK + 1))
    assert r[:2] == bytes([0xFE, Err.OUT_OF_RANGE]) and struct.unpack_from("<I", r, 4)[0] == MAX_CHECKSUM_BLOCK
    assert one(slave, Cmd.SET_MTA, 0, 0, 0, *struct.pack("<I", CALIBRATION_BASE)) == b"\xff"
    assert one(slave, Cmd.BUILD_CHECKSUM, 0, 0, 0, *struct.pack("<I", n + 1)) == bytes([0xFE, Err.ACCESS_DENIED])


def test_bench_signals_from_the_parameters_are_the_built_benchs(bench):
    """What the A2L lists from the parameters (bench xcp a2l) is what the running bench's bus has."""
    from bench.xcp.calibration import bench_signals

    assert bench_signals(bench.p) == bench_signals(bench)
    assert "engine.speed_rpm" in bench_signals(bench) and not any(
        n.startswith(("turbo.", "hybrid.")) for n in bench_signals(bench))


def _char(slave, name):
    i = [c.name for c in slave.chars].index(name)
    return i, CALIBRATION_BASE + SLOT * i


def test_download_is_range_checked_and_applied_at_the_next_step(slave, bench):
    i, a = _char(slave, "engine.wall_wetting.tau_s")
    tau0 = float(bench.parts["engine"].constants.film.tau_s)
    for bad in (0.0, -1.0, 61.0, math.nan):  # (0, 60]: refused, not clipped, nothing written
        assert one(slave, Cmd.SHORT_DOWNLOAD, 8, 0, 0, *struct.pack("<I", a), *struct.pack("<d", bad)) == \
            bytes([0xFE, Err.OUT_OF_RANGE])
    assert struct.unpack("<d", one(slave, Cmd.SHORT_UPLOAD, 8, 0, 0, *struct.pack("<I", a))[1:])[0] == tau0
    assert one(slave, Cmd.SHORT_DOWNLOAD, 8, 0, 0, *struct.pack("<I", a), *struct.pack("<d", 0.25)) == b"\xff"
    assert float(bench.parts["engine"].constants.film.tau_s) == tau0  # not yet: at the end of the current step
    slave.on_step(0.001)
    assert float(bench.parts["engine"].constants.film.tau_s) == 0.25
    assert slave.calibration_log == [{"t_s": 0.001, "name": "engine.wall_wetting.tau_s", "old": tau0, "new": 0.25,
                                      "how": "SHORT_DOWNLOAD", "by": "UDP master"}]
    # the reference page keeps the start value; the ECU on it restores it at the next step
    assert one(slave, Cmd.SET_CAL_PAGE, 0x01, 0, 1) == b"\xff"
    assert one(slave, Cmd.GET_CAL_PAGE, 0x01, 0) == bytes([0xFF, 0, 0, 1])
    assert one(slave, Cmd.GET_CAL_PAGE, 0x02, 0) == bytes([0xFF, 0, 0, 0])
    slave.on_step(0.002)
    assert float(bench.parts["engine"].constants.film.tau_s) == tau0
    assert one(slave, Cmd.SET_CAL_PAGE, 0x01, 0, 0) == b"\xff"  # back on the working page: 0.25 again
    slave.on_step(0.003)
    assert float(bench.parts["engine"].constants.film.tau_s) == 0.25
    assert one(slave, Cmd.COPY_CAL_PAGE, 0, 1, 0, 0) == b"\xff"  # reference -> working
    slave.on_step(0.004)
    assert float(bench.parts["engine"].constants.film.tau_s) == tau0
    assert [e["how"] for e in slave.calibration_log] == ["SHORT_DOWNLOAD", "SET_CAL_PAGE 1", "SET_CAL_PAGE 0",
                                                          "COPY_CAL_PAGE"]


def test_xcp_access_on_the_reference_page_is_read_only(slave):
    _, a = _char(slave, "brake.kp_per_rpm")
    assert one(slave, Cmd.SET_CAL_PAGE, 0x02, 0, 1) == b"\xff"
    assert one(slave, Cmd.SHORT_DOWNLOAD, 8, 0, 0, *struct.pack("<I", a), *struct.pack("<d", 0.001)) == \
        bytes([0xFE, Err.WRITE_PROTECTED])


# ------------------------------------------------------------------ pyxcp over UDP on loopback
@pytest.fixture(scope="module")
def live():
    """A sine_load bench paced at 2x real time with the slave on a free loopback port."""
    from bench.background import BackgroundRun

    run = BackgroundRun(load_params("sine_load", ["experiment.frequency_Hz=1.0"]), speed="2", duration_s=600.0,
                        write_files=False)
    yield {"server": run.server}
    run.stop()
    run.join()


def master(port: int, **kw):
    from bench.xcp.pyxcp_master import udp_master

    return udp_master(port, **kw)  # pyxcp's error handler off: the tests want each ERR itself


def test_pyxcp_connects_reads_speed_and_identifies_the_a2l(live):
    server = live["server"]
    assert server.address[0] == "127.0.0.1"
    with master(server.address[1]) as x:
        r = x.connect()
        assert r.maxCto == 255 and r.maxDto == 1024 and r.resource.calpag and r.resource.daq
        assert not x.getStatus().sessionStatus.daqRunning
        assert x.getCommModeInfo().xcpDriverVersionNumber == 0x10
        assert x.identifier(1) == "bench"
        assert "sine_load" in x.identifier(0)
        a2l = x.identifier(4)  # the A2L itself, uploaded (what bench xcp a2l writes for this run)
        assert a2l.startswith("ASAP2_VERSION 1 71") and f"0x0104 {server.address[1]} ADDRESS" in a2l
        from bench.xcp.calibration import bench_signals

        assert a2l.count("/begin MEASUREMENT ") == len(set(bench_signals(server.slave.bench))
                                                        & set(server.slave.image.names))
        speed = struct.unpack("<d", x.shortUpload(8, measurement_address("engine.speed_rpm")))[0]
        assert 1900.0 < speed < 2100.0
        x.setMta(measurement_address("engine.map_kPa"))
        assert 10.0 < struct.unpack("<d", x.upload(8))[0] < 110.0
        from pyxcp.types import XcpResponseError

        with pytest.raises(XcpResponseError):
            x.shortUpload(8, 0x0700_0000)  # nothing there: ERR_ACCESS_DENIED
        # BUILD_CHECKSUM with pyxcp: the CRC of the uploaded calibration page
        from pyxcp.checksum import check

        n = SLOT * len(server.slave.chars)
        x.setMta(CALIBRATION_BASE)
        page = x.pull(n) if hasattr(x, "pull") else b"".join(x.upload(min(248, n - i)) for i in range(0, n, 248))
        x.setMta(CALIBRATION_BASE)
        r = x.buildChecksum(n)
        assert str(r.checksumType).endswith("XCP_CRC_32") and r.checksum == check(page, "XCP_CRC_32")
        x.disconnect()
    assert server.slave.errors["ACCESS_DENIED"] >= 1


def test_wait_for_slave_connects_then_leaves_the_session_free(live):
    """What examples/xcp_tune.py does before pyxcp: a running slave answers at once, and after the
    probe's DISCONNECT a master connects as usual."""
    from bench.xcp.pyxcp_master import wait_for_slave

    server = live["server"]
    assert wait_for_slave(server.address[1], timeout_s=10.0) < 5.0
    with master(server.address[1]) as x:
        assert x.connect().maxCto == 255
        x.disconnect()


def test_wait_for_slave_names_the_address_when_nobody_answers():
    import socket

    from bench.xcp.pyxcp_master import wait_for_slave

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:  # a bound port that never answers
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        with pytest.raises(TimeoutError, match=f"udp 127.0.0.1:{port}"):
            wait_for_slave(port, timeout_s=1.0)


# ------------------------------------------------------------------ the A2L
def test_a2l_parses_with_pya2ldb_and_matches_the_slave(tmp_path, slave):
    pya2l = pytest.importorskip("pya2l")
    from pya2l import model
    from pya2l.api.validate import Validator

    from bench.cli.__main__ import main

    path = tmp_path / "bench.a2l"
    assert main(["xcp", "a2l", "sine_load", "-o", str(path)]) == 0
    s = pya2l.import_a2l(str(path), in_memory=True, progress_bar=False, loglevel="ERROR")
    errors = [d for d in Validator(s)() if d.type.name == "ERROR"]
    assert not errors
    meas = {m.name: m for m in s.query(model.Measurement).all()}
    chars = {c.name: c for c in s.query(model.Characteristic).all()}
    from bench.xcp.memory import measurement_names

    from bench.xcp.a2l import a2l_name
    from bench.xcp.calibration import bench_signals

    have = set(bench_signals(slave.bench))
    assert set(meas) == {a2l_name(n) for n in measurement_names() if n in have}  # the bench's signals only
    assert set(chars) == {a2l_name(c.name) for c in slave.chars}
    m = meas["engine.speed_rpm"]
    assert (m.datatype, m.ecu_address.address, m.lowerLimit, m.upperLimit) == (
        "FLOAT64_IEEE", measurement_address("engine.speed_rpm"), 0.0, 10000.0)
    _, a = _char(slave, "engine.wall_wetting.tau_s")
    c = chars["engine.wall_wetting.tau_s"]
    assert (c.type, c.address, c.upperLimit, c.deposit) == ("VALUE", a, 60.0, "RL_FLOAT64")
    assert 0.0 < c.lowerLimit < 1e-300  # (0, 60]: the open lower end as the next double
    units = {cm.name: cm.unit for cm in s.query(model.CompuMethod).all()}
    assert units[m.conversion] == "rpm" and units[c.conversion] == "s"
    text = path.read_text(encoding="latin-1")
    assert text.count("/begin EVENT ") == len(slave.events) == 3
    assert "XCP_ON_UDP_IP" in text and "0x0104 5555 ADDRESS \"127.0.0.1\"" in text
    # the EPK of the A2L is what the slave holds at ADDR_EPK
    from bench.xcp.memory import EPK_ADDRESS, epk

    assert f'EPK "{epk()}"' in text
    r = one(slave, Cmd.SHORT_UPLOAD, len(epk()), 0, 0, *struct.pack("<I", EPK_ADDRESS))
    assert r[1:].decode() == epk()


def test_a2l_of_a_tes_experiment_has_the_tes_characteristics(tmp_path):
    from bench.xcp.a2l import a2l_name, generate

    text = generate(load_params("tes_rising"))
    for name in ("tes.hysteresis_kPa", "tes.open_duration_s", "signal_generator.amplitude",
                 "signal_generator.frequency_Hz", "faults.misfire.switch", "brake.kp_per_rpm",
                 "engine.ecu.lambda_control.jump", "engine.ecu.lambda_control.ramp_per_s"):
        assert f"/begin CHARACTERISTIC {a2l_name(name)} " in text
    assert "/begin CHARACTERISTIC tes." not in generate(load_params("sine_load"))


# ------------------------------------------------------------------ DAQ with pyxcp
DAQ_SIGNALS = ("engine.speed_rpm", "engine.torque_Nm", "engine.map_kPa", "engine.air_flow_gps",
               "engine.throttle_air_flow_gps", "engine.fuel_injected_gps", "engine.fuel_cylinder_gps",
               "engine.film_mass_mg", "engine.lambda", "ecu.lambda_sensor", "ecu.fuel_correction", "exhaust.co_pct",
               "exhaust.co2_pct", "exhaust.hc_ppm", "exhaust.nox_ppm", "exhaust.o2_pct", "throttle.setpoint_deg",
               "throttle.angle_deg", "brake.torque_Nm", "lambda_meter.lambda")


def test_daq_20_signals_on_the_physics_event_loses_no_odt(live):
    import time

    from bench.xcp.pyxcp_master import DaqCollector, lost_by_timestamps, start_daq

    server = live["server"]
    policy = DaqCollector()
    with master(server.address[1], policy=policy) as x:
        x.connect()
        info = x.getDaqProcessorInfo()
        assert info.daqProperties.daqConfigType == "DYNAMIC" and info.maxEventChannel == 3
        res_info = x.getDaqResolutionInfo()
        assert res_info.timestampMode.size == "S4" and res_info.timestampTicks == 1
        ev = x.getDaqEventInfo(0)
        assert (ev.eventChannelTimeCycle, ev.eventChannelTimeUnit) == (1, "EVENT_CHANNEL_TIME_UNIT_1MS")
        c0 = x.getDaqClock()
        start_daq(x, DAQ_SIGNALS, event=0)  # ALLOC_DAQ/ODT/ODT_ENTRY, SET_DAQ_PTR, WRITE_DAQ x 20, mode, start
        assert x.getStatus().sessionStatus.daqRunning
        time.sleep(2.0)
        x.startStopSynch(0)
        c1 = x.getDaqClock()
        time.sleep(0.2)  # the last packets in flight
        x.disconnect()
    frames = list(policy.frames)
    n = len(DAQ_SIGNALS)
    assert len(frames) > 500
    assert all(len(f) == 1 + 4 + 8 * n and f[0] == 0 for f in frames)
    ts = [struct.unpack_from("<I", f, 1)[0] for f in frames]
    steps = [(b - a) % 2**32 for a, b in zip(ts, ts[1:])]
    assert set(steps) == {1000}, "a lost (or repeated) ODT: the 1 kHz time stamps must advance by 1000 us"
    assert lost_by_timestamps(ts, 1000) == 0
    assert c0.timestamp < ts[0] and ts[-1] <= c1.timestamp
    values = [struct.unpack_from(f"<{n}d", f, 5) for f in frames]
    speed = [v[0] for v in values]
    assert 1900 < min(speed) and max(speed) < 2100
    assert server.slave.odts_lost == 0


def test_daq_event_channels_are_the_loop_task_rates_with_prescaler(slave):
    sent: list[bytes] = []
    slave.send_dto = lambda packets: (sent.extend(packets), 0)[1]
    assert [(e.name, e.every) for e in slave.events] == [("physics_1kHz", 1), ("task_100Hz", 10), ("log_20Hz", 50)]
    a = measurement_address("engine.speed_rpm")
    for cmd in ([Cmd.FREE_DAQ], [Cmd.ALLOC_DAQ, 0, 2, 0], [Cmd.ALLOC_ODT, 0, 0, 0, 1], [Cmd.ALLOC_ODT, 0, 1, 0, 2],
                [Cmd.ALLOC_ODT_ENTRY, 0, 0, 0, 0, 1], [Cmd.ALLOC_ODT_ENTRY, 0, 1, 0, 0, 1],
                [Cmd.ALLOC_ODT_ENTRY, 0, 1, 0, 1, 1],
                [Cmd.SET_DAQ_PTR, 0, 0, 0, 0, 0], [Cmd.WRITE_DAQ, 0xFF, 8, 0, *struct.pack("<I", a)],
                [Cmd.SET_DAQ_PTR, 0, 1, 0, 0, 0], [Cmd.WRITE_DAQ, 0xFF, 8, 0, *struct.pack("<I", a)],
                [Cmd.SET_DAQ_PTR, 0, 1, 0, 1, 0], [Cmd.WRITE_DAQ, 0xFF, 4, 0, *struct.pack("<I", a + 4)],
                [Cmd.SET_DAQ_LIST_MODE, 0x10, 0, 0, 2, 0, 1, 0],  # list 0: 20 Hz, time stamps
                [Cmd.SET_DAQ_LIST_MODE, 0x00, 1, 0, 1, 0, 2, 0]):  # list 1: 100 Hz, prescaler 2, no time stamp
        assert one(slave, *cmd) == b"\xff", cmd
    assert one(slave, Cmd.START_STOP_DAQ_LIST, 2, 0, 0) == bytes([0xFF, 0])  # first PID 0
    assert one(slave, Cmd.START_STOP_DAQ_LIST, 2, 1, 0) == bytes([0xFF, 1])  # list 1: PIDs 1, 2
    assert one(slave, Cmd.SET_DAQ_LIST_MODE, 0x10, 0, 0, 9, 0, 1, 0) == bytes([0xFE, Err.OUT_OF_RANGE])  # event 9
    assert one(slave, Cmd.START_STOP_SYNCH, 1) == b"\xff"
    assert one(slave, Cmd.SET_DAQ_LIST_MODE, 0x10, 0, 0, 1, 0, 1, 0) == bytes([0xFE, Err.DAQ_ACTIVE])
    for k in range(1, 101):
        slave.on_step(k * 1e-3)
    stamped = [p for p in sent if p[0] == 0]
    assert [struct.unpack_from("<I", p, 1)[0] for p in stamped] == [50_000, 100_000]  # us of simulated time
    assert [p[0] for p in sent if p[0] != 0] == [1, 2] * 5  # every second 100 Hz event, both ODTs
    assert all(len(p) == 1 + 8 for p in sent if p[0] == 1) and all(len(p) == 1 + 4 for p in sent if p[0] == 2)
    speed = struct.unpack_from("<d", next(p for p in sent if p[0] == 0), 5)[0]
    assert speed == pytest.approx(slave.bench.last["engine.speed_rpm"])
    assert one(slave, Cmd.START_STOP_SYNCH, 0) == b"\xff"
    n = len(sent)
    slave.on_step(0.2)
    assert len(sent) == n


def test_daq_configuration_errors(slave):
    a = measurement_address("engine.speed_rpm")
    for cmd in ([Cmd.ALLOC_DAQ, 0, 1, 0], [Cmd.ALLOC_ODT, 0, 0, 0, 1], [Cmd.ALLOC_ODT_ENTRY, 0, 0, 0, 0, 200]):
        assert one(slave, *cmd) == b"\xff"
    assert one(slave, Cmd.ALLOC_DAQ, 0, 1, 0) == bytes([0xFE, Err.SEQUENCE])  # again without FREE_DAQ
    assert one(slave, Cmd.START_STOP_DAQ_LIST, 1, 0, 0) == bytes([0xFE, Err.DAQ_CONFIG])  # no event, entries unset
    assert one(slave, Cmd.SET_DAQ_PTR, 0, 0, 0, 0, 0) == b"\xff"
    assert one(slave, Cmd.WRITE_DAQ, 0xFF, 9, 0, *struct.pack("<I", a)) == bytes([0xFE, Err.OUT_OF_RANGE])
    assert one(slave, Cmd.WRITE_DAQ, 0x03, 1, 0, *struct.pack("<I", a)) == bytes([0xFE, Err.OUT_OF_RANGE])  # bits
    for _ in range(127):  # 127 x 8 = 1016 bytes fill the ODT of MAX_DTO 1024 (PID, time stamp)
        assert one(slave, Cmd.WRITE_DAQ, 0xFF, 8, 0, *struct.pack("<I", a)) == b"\xff"
    assert one(slave, Cmd.WRITE_DAQ, 0xFF, 8, 0, *struct.pack("<I", a)) == bytes([0xFE, Err.DAQ_CONFIG])
    assert one(slave, Cmd.ALLOC_DAQ, 0, 1, 0) == bytes([0xFE, Err.SEQUENCE])
    assert one(slave, Cmd.FREE_DAQ) == b"\xff"
    assert one(slave, Cmd.ALLOC_DAQ, 0, 0x00, 0x10) == bytes([0xFE, Err.MEMORY_OVERFLOW])  # 4096 lists


@pytest.mark.parametrize("experiment", ["sine_load", "tes_rising"])
def test_every_characteristic_reaches_the_step_and_reads_back(experiment):
    """Each setter writes into the records the compiled step reads (the next steps run on them)."""
    from bench.xcp.calibration import characteristics

    b = Bench(load_params(experiment))
    chars = characteristics(b)
    assert ("tes.open_duration_s" in [c.name for c in chars]) == (experiment == "tes_rising")
    for c in chars:
        hi = min(c.upper, max(c.lower, 0.0) + 1.0)
        v = 2.0 if c.kind == "u1" else (max(c.lower, 0.0) + hi) / 2 if c.name != "signal_generator.frequency_Hz" else 1.0
        c.set(b, c.check(v))
        assert c.get(b) == pytest.approx(v), c.name
    engine, brake = b.parts["engine"], b.parts["brake"]
    assert float(engine.constants.film.tau_s) == engine.params.wall_wetting.tau_s
    assert float(brake.constants.kp_per_rpm) == brake.params.kp_per_rpm
    b.advance(0, 50, 1e-3)  # the bench steps on the new values
    assert b.parts["faults"].active()  # forced on (2) by their switches


def test_pyxcps_own_daq_lists_run_on_the_slave(live):
    """pyxcp's high-level DAQ (DaqList + DaqOnlinePolicy: GET_DAQ_PROCESSOR_INFO etc., its own ODT
    packing) against the slave, on the 100 Hz event."""
    import time

    from pyxcp.daq_stim import DaqList, DaqOnlinePolicy

    class Keep(DaqOnlinePolicy):
        def __init__(self, lists):
            import logging

            # a logger of its own: without one pyxcp builds its application from sys.argv (pytest's
            # options make that exit); pyxcp 0.29 then leaves pid_off unset (it is off on UDP)
            super().__init__(lists, logger=logging.getLogger("pyxcp.daq"))
            self.pid_off = False
            self.rows = []

        def initialize(self):
            pass

        def finalize(self):
            pass

        def on_daq_list(self, daq_list, timestamp0, timestamp1, measurements):
            self.rows.append((timestamp1, measurements))

    names = ["engine.speed_rpm", "engine.map_kPa", "engine.lambda", "brake.torque_Nm", "throttle.angle_deg"]
    lists = [DaqList(name="task_100Hz", event_num=1, stim=False, enable_timestamps=True,
                     measurements=[(n, measurement_address(n), 0, "F64") for n in names], priority=0, prescaler=1)]
    policy = Keep(lists)
    with master(live["server"].address[1], policy=policy) as x:
        x.connect()
        policy.setup()
        policy.start()
        time.sleep(0.6)
        policy.stop()
        x.disconnect()
    rows = list(policy.rows)
    assert len(rows) > 20
    stamps = [t for t, _ in rows]
    assert {b - a for a, b in zip(stamps, stamps[1:])} == {10_000_000}  # ns: the 100 Hz event, none lost
    assert all(len(m) == len(names) for _, m in rows)
    assert any(1900 < v < 2100 for v in rows[-1][1])  # the speed is among them


@pytest.mark.parametrize("experiment, overrides, absent", [
    ("diesel_step", [], ["faults.misfire.switch", "faults.intake_leak.switch", "faults.lambda_sensor_stuck.switch",
                         "faults.map_sensor_offset.switch", "faults.valve_sticking.switch"]),
    ("tes_rising", ["experiment.speed_control=ideal"], ["brake.kp_per_rpm", "brake.ki_per_rpm_s"]),
    ("sine_load", [], ["signal_generator.amplitude", "faults.valve_sticking.switch", "tes.open_duration_s"]),
])
def test_only_characteristics_that_act_on_the_configured_bench_are_offered(experiment, overrides, absent):
    """A characteristic whose key the run never reads (what --set refuses) is neither in the A2L nor
    at an address of the slave: the Diesel offers no SI fault, an ideal dyno no brake gains."""
    from bench.params import check_explicit
    from bench.xcp.a2l import a2l_name, generate

    params = load_params(experiment, overrides)
    slave = XcpSlave(Bench(params), dt_s=1e-3, log_rate_Hz=20.0)
    names = [c.name for c in slave.chars]
    text = generate(params)
    for name in absent:
        assert name not in names
        assert f"/begin CHARACTERISTIC {a2l_name(name)} " not in text
    for c in slave.chars:  # every one offered is a setting this run reads, and in the A2L at its address
        check_explicit(params, {c.name.removesuffix(".switch"): "test"})
        assert f"/begin CHARACTERISTIC {a2l_name(c.name)} " in text
    slave.on_step(0.0)
    assert slave.handle(bytes([Cmd.CONNECT, 0]))[0][0] == 0xFF
    past = CALIBRATION_BASE + SLOT * len(names)  # beyond the last characteristic: refused
    assert one(slave, Cmd.SHORT_DOWNLOAD, 1, 0, 0, *struct.pack("<I", past), 2)[0] == 0xFE


@pytest.mark.parametrize("options, says", [
    (["--port", "70000"], "--port 70000: outside 1..65535"),
    (["--port", "-1"], "--port -1: outside 1..65535"),
    (["--dt", "0.003"], "the logging period must be a whole number k of physics steps (--dt 0.003 s)"),
    (["--dt", "0.06"], "--dt 0.06: must be at least 1e-06 s and at most 0.05 s"),
    (["--rate", "5000"], "--rate 5000 Hz: must be > 0 and at most the physics rate 1000 Hz"),
    (["--rate", "2.5"], "daq.rate_Hz=2.5 must be a whole multiple of analyzer_rate_Hz=1"),
    (["-o", "DIR"], "cannot write the A2L there (Is a directory)"),
    (["-o", "DIR/no/such/folder.a2l"], "cannot write the A2L there (No such file or directory)"),
])
def test_a2l_options_checked_as_bench_run_checks_them(options, says, tmp_path, capsys):
    """bench xcp a2l refuses what bench run --xcp refuses (exit 2, one line, no traceback), and an
    output path it cannot write."""
    from bench.cli.__main__ import main

    options = [o.replace("DIR", str(tmp_path)) for o in options]
    assert main(["xcp", "a2l", "sine_load", *options]) == 2
    err = capsys.readouterr().err
    assert says in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []
    assert main(["xcp", "a2l", "sine_load", "--dt", "0.004", "--rate", "25", "-o", str(tmp_path / "b.a2l")]) == 0
    assert "/begin EVENT \"log_25Hz\"" in (tmp_path / "b.a2l").read_text(encoding="latin-1")
