"""A second process takes the throttle of a running bench over udp_multicast and sees the engine respond."""

from __future__ import annotations

import random
import subprocess
import sys
import time

import can
import pytest

from bench.can import CanBridge  # noqa: F401  (imports the package the bench uses)
from bench.can.commands import CommandSender, ThrottleSetpoint
from bench.can.dbc import load_dbc
from bench.can.interfaces import ensure_multicast_route, parse_interface

GROUP = "239.74.163.2"


def test_second_process_drives_throttle_and_engine_responds(tmp_path):
    reason = ensure_multicast_route(GROUP)
    if reason:
        pytest.skip(reason)
    iface = f"udp_multicast:{GROUP}:{random.randint(50001, 60000)}"
    run_dir = tmp_path / "run"
    bench_proc = subprocess.Popen(
        [sys.executable, "-m", "bench.cli.__main__", "run", "stationary", "--can", iface, "--speed", "realtime",
         "--duration", "25", "--out", str(run_dir)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    dbc = load_dbc()
    sender = CommandSender(dbc)
    bus = can.Bus(**parse_interface(iface))
    maps: list[tuple[float, float]] = []
    try:
        t0 = time.monotonic()
        sent_at = None
        last_tx = 0.0
        # a fresh clone compiles the numba cores first (tens of seconds on a busy 2-core machine):
        # wait up to 180 s for the first frame, then 20 s for the rest
        deadline = t0 + 180.0
        while time.monotonic() < deadline:
            if bench_proc.poll() is not None and not maps:
                break  # the bench ended without sending: its output says why
            if maps:
                deadline = min(deadline, maps[0][0] + 20.0)
            msg = bus.recv(timeout=0.05)
            if msg is not None and msg.arbitration_id in {m.frame_id for m in dbc.messages}:
                try:
                    m = dbc.get_message_by_frame_id(msg.arbitration_id)
                    d = m.decode(msg.data)
                except Exception:
                    d = {}
                if "engine_map_kPa" in d:
                    maps.append((time.monotonic(), float(d["engine_map_kPa"])))
            if maps and sent_at is None and time.monotonic() - maps[0][0] > 2.0:
                sent_at = time.monotonic()
            if sent_at is not None:  # hold the throttle wide open, as a keep-alive stream at ~20 Hz
                if time.monotonic() - last_tx > 0.05:
                    bus.send(sender.message(ThrottleSetpoint(angle_deg=60.0)))
                    last_tx = time.monotonic()
                if time.monotonic() - sent_at > 4.0:
                    break
    finally:
        bus.shutdown()
        bench_proc.terminate()
        out, _ = bench_proc.communicate(timeout=60)
    assert maps, f"no engine frames received from the bench:\n{out}"
    assert sent_at is not None
    before = [p for t, p in maps if t < sent_at]
    after = [p for t, p in maps if t > sent_at + 2.0]
    assert before and after, out
    # stationary 75 Nm at 2000 rpm sits near 53 kPa; a 60 deg throttle fills the manifold towards ambient
    assert max(before[-20:]) < 65.0
    assert min(after[-10:]) > 85.0, out
    assert (run_dir / "can.blf").exists()
