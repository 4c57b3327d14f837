"""XCP slave (SPEC 23): the protocol byte by byte, and pyxcp as the real master over UDP on loopback."""

from __future__ import annotations

import math
import struct
import threading

import pytest

from bench.dyno import Bench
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
    (bytes([Cmd.BUILD_CHECKSUM, 0, 0, 0, 4, 0, 0, 0]), Err.CMD_UNKNOWN),  # a command this slave has not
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


def _char(slave, name):
    i = [c.name for c in slave.chars].index(name)
    return i, CALIBRATION_BASE + SLOT * i


def test_download_is_range_checked_and_applied_at_the_next_step(slave, bench):
    i, a = _char(slave, "engine.wall_wetting.tau_s")
    tau0 = float(bench.engine.constants.film.tau_s)
    for bad in (0.0, -1.0, 61.0, math.nan):  # (0, 60]: refused, not clipped, nothing written
        assert one(slave, Cmd.SHORT_DOWNLOAD, 8, 0, 0, *struct.pack("<I", a), *struct.pack("<d", bad)) == \
            bytes([0xFE, Err.OUT_OF_RANGE])
    assert struct.unpack("<d", one(slave, Cmd.SHORT_UPLOAD, 8, 0, 0, *struct.pack("<I", a))[1:])[0] == tau0
    assert one(slave, Cmd.SHORT_DOWNLOAD, 8, 0, 0, *struct.pack("<I", a), *struct.pack("<d", 0.25)) == b"\xff"
    assert float(bench.engine.constants.film.tau_s) == tau0  # not yet: at the end of the current step
    slave.on_step(0.001)
    assert float(bench.engine.constants.film.tau_s) == 0.25
    assert slave.calibration_log == [{"t_s": 0.001, "name": "engine.wall_wetting.tau_s", "old": tau0, "new": 0.25,
                                      "how": "SHORT_DOWNLOAD"}]
    # the reference page keeps the start value; the ECU on it restores it at the next step
    assert one(slave, Cmd.SET_CAL_PAGE, 0x01, 0, 1) == b"\xff"
    assert one(slave, Cmd.GET_CAL_PAGE, 0x01, 0) == bytes([0xFF, 0, 0, 1])
    assert one(slave, Cmd.GET_CAL_PAGE, 0x02, 0) == bytes([0xFF, 0, 0, 0])
    slave.on_step(0.002)
    assert float(bench.engine.constants.film.tau_s) == tau0
    assert one(slave, Cmd.SET_CAL_PAGE, 0x01, 0, 0) == b"\xff"  # back on the working page: 0.25 again
    slave.on_step(0.003)
    assert float(bench.engine.constants.film.tau_s) == 0.25
    assert one(slave, Cmd.COPY_CAL_PAGE, 0, 1, 0, 0) == b"\xff"  # reference -> working
    slave.on_step(0.004)
    assert float(bench.engine.constants.film.tau_s) == tau0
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
    from bench.runner import run_experiment

    params = load_params("sine_load", ["experiment.frequency_Hz=1.0"])
    ready, stop, box = threading.Event(), threading.Event(), {}

    def on_xcp(server):
        box["server"] = server
        ready.set()

    def run():
        try:
            box["result"] = run_experiment(params, speed="2", duration_s=600.0, xcp="udp:0", on_xcp=on_xcp,
                                           stop_event=stop, write_files=False)
        finally:
            ready.set()

    th = threading.Thread(target=run, daemon=True)
    th.start()
    assert ready.wait(120) and "server" in box, "the run did not start"
    yield box
    stop.set()
    th.join(30)


def master(port: int):
    from pyxcp.config import create_application_from_config
    from pyxcp.master import Master

    # pyxcp's error handler retries or exits on an ERR packet; the tests want the ERR itself
    app = create_application_from_config({"Transport": {"Eth": {"host": "127.0.0.1", "port": port,
                                                                "protocol": "UDP"}},
                                          "General": {"disable_error_handling": True}})
    return Master("eth", config=app)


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
        speed = struct.unpack("<d", x.shortUpload(8, measurement_address("engine.speed_rpm")))[0]
        assert 1900.0 < speed < 2100.0
        x.setMta(measurement_address("engine.map_kPa"))
        assert 10.0 < struct.unpack("<d", x.upload(8))[0] < 110.0
        from pyxcp.types import XcpResponseError

        with pytest.raises(XcpResponseError):
            x.shortUpload(8, 0x0700_0000)  # nothing there: ERR_ACCESS_DENIED
        x.disconnect()
    assert server.slave.errors["ACCESS_DENIED"] >= 1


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

    assert set(meas) == set(measurement_names())
    assert set(chars) == {c.name for c in slave.chars}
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
    from bench.xcp.a2l import generate

    text = generate(load_params("tes_rising"))
    for name in ("tes.hysteresis_kPa", "tes.open_duration_s", "signal_generator.amplitude",
                 "signal_generator.frequency_Hz", "faults.misfire.switch", "brake.kp_per_rpm",
                 "engine.ecu.lambda_control.jump"):
        assert f"/begin CHARACTERISTIC {name} " in text
    assert "/begin CHARACTERISTIC tes." not in generate(load_params("sine_load"))
