"""A CAN client needs no bench package: the E2E CRC is cantools' AUTOSAR profile 5, the stock
python-can + cantools example takes control of a real ``bench run --can`` process, and the bench's
loopback bus is a python-can interface stock tools name (entry point ``can.interface``)."""

from __future__ import annotations

import ast
import json
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest
from cantools.autosar.end_to_end import compute_profile5_crc

from bench.can.commands import DATA_IDS, ThrottleSetpoint, command_crc, crc16, encode_command
from bench.can.dbc import load_dbc
from bench.can.interfaces import ensure_multicast_route
from bench.can.udp import BenchUdpMulticastBus

ROOT = Path(__file__).resolve().parents[1]
GROUP = "239.74.163.2"


def test_e2e_crc_is_cantools_autosar_profile5():
    r = random.Random(5)
    for fid, data_id in DATA_IDS.items():
        for _ in range(600):
            payload = bytes(r.getrandbits(8) for _ in range(8))
            assert command_crc(fid, payload) == compute_profile5_crc(payload, data_id)
    assert crc16(b"123456789") == 0x29B1  # CRC-16/CCITT-FALSE, the CRC of profile 5
    dbc = load_dbc()
    for fid, data_id in DATA_IDS.items():  # the DBC names each frame's data ID, as a client reads it
        assert dbc.get_message_by_frame_id(fid).dbc.attributes["E2E_DataID"].value == data_id
    msg = encode_command(ThrottleSetpoint(12.5), 3, dbc)  # what the bench's own encoder sends
    assert int.from_bytes(msg.data[0:2], "little") == compute_profile5_crc(bytes(msg.data), DATA_IDS[msg.arbitration_id])


def test_example_imports_no_bench():
    tree = ast.parse((ROOT / "examples" / "can_client.py").read_text())
    modules = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names} | {
        n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert modules and not any(m == "bench" or m.startswith("bench.") for m in modules), modules
    assert {"can", "cantools"} <= modules


def _port() -> int:
    return random.randint(50001, 60000)


def test_bench_bus_is_a_python_can_interface():
    port = _port()
    rx = can.Bus(interface="bench_udp_multicast", channel=GROUP, port=port)
    tx = can.Bus(interface="bench_udp_multicast", channel=GROUP, port=port)
    try:
        assert isinstance(rx, BenchUdpMulticastBus) and "loopback only" in rx.channel_info
        tx.send(can.Message(arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False))
        got = rx.recv(timeout=2.0)
        assert got is not None and got.arbitration_id == 0x123 and bytes(got.data) == b"\x01\x02"
    finally:
        rx.shutdown()
        tx.shutdown()
    viewer = subprocess.run([sys.executable, "-m", "can.viewer", "--help"], capture_output=True, text=True, timeout=60)
    assert "bench_udp_multicast" in viewer.stdout  # can.viewer -i bench_udp_multicast


def test_can_logger_logs_through_the_bench_interface(tmp_path):
    port = _port()
    log = tmp_path / "out.asc"
    proc = subprocess.Popen([sys.executable, "-m", "can.logger", "-i", "bench_udp_multicast", "-c", GROUP,
                             "--bus-kwargs", f"port={port}", "-f", str(log)], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    tx = can.Bus(interface="bench_udp_multicast", channel=GROUP, port=port)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not (log.is_file() and "1A5" in log.read_text().upper()):
            tx.send(can.Message(arbitration_id=0x1A5, data=b"\xAA", is_extended_id=False))
            time.sleep(0.2)
    finally:
        tx.shutdown()
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=30)
    assert "1A5" in log.read_text().upper(), out


def test_stock_client_takes_control_and_sets_the_throttle(tmp_path):
    reason = ensure_multicast_route(GROUP)
    if reason:
        pytest.skip(reason)  # stock udp_multicast joins on the routed interface
    port = _port()
    run_dir = tmp_path / "run"
    bench_proc = subprocess.Popen(
        [sys.executable, "-m", "bench.cli", "run", "stationary", "--can", f"udp_multicast:{GROUP}:{port}",
         "--speed", "realtime", "--duration", "300", "--out", str(run_dir), "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        client = subprocess.run([sys.executable, str(ROOT / "examples" / "can_client.py"), "--port", str(port),
                                 "--throttle-deg", "40", "--hold-s", "1.5"], capture_output=True, text=True,
                                timeout=400)
    finally:
        bench_proc.send_signal(signal.SIGINT)
        out, _ = bench_proc.communicate(timeout=120)
    assert client.returncode == 0, client.stdout + client.stderr + out
    seen = json.loads(client.stdout)
    assert seen["before"]["throttle"]["throttle_source"] == "experiment"
    held = seen["held"]
    assert held["throttle"]["throttle_source"] == "can"
    assert float(held["throttle"]["throttle_setpoint_deg"]) == pytest.approx(40.0, abs=0.01)
    assert float(held["throttle"]["throttle_angle_deg"]) == pytest.approx(40.0, abs=2.0)  # the servo followed
    assert held["health"]["can_control_owner"] == "can" and held["health"]["can_watchdog_state"] == "armed"
    released = seen["released"]
    assert released["throttle"]["throttle_source"] == "experiment"  # control taken back by the release frame
    assert released["health"]["can_control_owner"] == "local"
    doc = json.loads((run_dir / "run.json").read_text())
    stats = doc["sinks"]["can"]["stats"]
    assert not any(v for k, v in stats.items() if k.startswith("rx_rejected_")), stats  # every frame was valid
    assert stats["synchronised"] == 2 and stats["accepted"] >= 2 and stats["watchdog_trips"] == 0, stats
