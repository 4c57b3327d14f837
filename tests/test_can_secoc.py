"""Authenticated CAN commands (``--can-key``): without the key a local process cannot command the
bench; a recorded frame cannot be replayed; the key file is checked. Real python-can buses."""

from __future__ import annotations

import os
import time

import can
import pytest

from bench.run_config import RunConfig
from bench.run_extension import StepHook

from bench.can.bridge import CanBridge
from bench.can.commands import CommandSender, ThrottleSetpoint
from bench.can.secoc import SECURED_BYTES, SecOcReceiver, SecOcSender, load_key
from bench.config import ConfigError

KEY = bytes(range(32))


def _wait(bridge, n, timeout_s=5.0):
    t0 = time.monotonic()
    while bridge.rx_pending < n and time.monotonic() - t0 < timeout_s:
        time.sleep(0.002)


@pytest.fixture
def secured(request):
    ch = f"secoc-{request.node.name}-{os.getpid()}"
    with CanBridge(f"virtual:{ch}", secoc=KEY) as bridge, can.Bus(interface="virtual", channel=ch) as client:
        yield bridge, client


def test_only_frames_with_the_keys_mac_command_the_bench(secured):
    bridge, client = secured
    snd = CommandSender()
    plain = snd.frames(ThrottleSetpoint(30.0))  # right CRC and counter, no MAC: what any local process can make
    for m in plain:
        client.send(m)
    wrong = SecOcSender(bytes(32))  # the right layout, another key
    for m in CommandSender().frames(ThrottleSetpoint(40.0)):
        client.send(wrong.secure(m))
    _wait(bridge, 4)
    assert bridge.poll(0.0) == []
    st = bridge.stats()
    assert st["rx_unauthenticated"] == 4 and st["accepted"] == 0
    assert st["secoc"]["rejected"] == {"not_secured": 2, "bad_mac": 2}
    assert bridge.watchdog.state == "off"  # unauthenticated frames do not even feed the watchdog
    # the key's holder commands it
    good = SecOcSender(KEY)
    for m in CommandSender().frames(ThrottleSetpoint(22.5)):
        s = good.secure(m)
        assert s.is_fd and len(s.data) == SECURED_BYTES
        client.send(s)
    _wait(bridge, 2)
    assert bridge.poll(0.001) == [ThrottleSetpoint(22.5)]
    assert bridge.stats()["secoc"]["accepted"] == 2


def test_a_recorded_frame_cannot_be_replayed(secured):
    bridge, client = secured
    good = SecOcSender(KEY)
    frames = [good.secure(m) for m in CommandSender().frames(ThrottleSetpoint(20.0))]
    for m in frames:
        client.send(m)
    _wait(bridge, 2)
    assert bridge.poll(0.0) == [ThrottleSetpoint(20.0)]
    for m in frames:  # the same frames again (a recording of the bus)
        client.send(m)
    _wait(bridge, 2)
    assert bridge.poll(0.001) == []
    assert bridge.stats()["secoc"]["rejected"] == {"replayed": 2}


def test_freshness_outside_the_window_is_refused():
    now = [1000.0]
    rx = SecOcReceiver(KEY, window_s=2.0, clock=lambda: now[0])
    old = SecOcSender(KEY, clock=lambda: 990.0)  # a frame made 10 s ago (another run's recording)
    m = CommandSender().message(ThrottleSetpoint(10.0))
    assert rx.verify(old.secure(m)) is None and rx.rejected == {"outside_window": 1}
    fresh = SecOcSender(KEY, clock=lambda: now[0])
    out = rx.verify(fresh.secure(m))
    assert out is not None and bytes(out.data) == bytes(m.data) and len(out.data) == 8
    # one millisecond, two frames: the sender keeps the freshness value increasing
    a, b = fresh.secure(m), fresh.secure(m)
    assert rx.verify(a) is not None and rx.verify(b) is not None


def test_a_flipped_bit_anywhere_fails():
    rx = SecOcReceiver(KEY)
    s = SecOcSender(KEY).secure(CommandSender().message(ThrottleSetpoint(10.0)))
    for i in range(SECURED_BYTES):
        data = bytearray(s.data)
        data[i] ^= 0x01
        assert rx.verify(can.Message(arbitration_id=s.arbitration_id, data=data, is_fd=True,
                                     is_extended_id=False)) is None
    other_id = can.Message(arbitration_id=0x101, data=s.data, is_fd=True, is_extended_id=False)
    assert rx.verify(other_id) is None  # the MAC covers the identifier
    assert rx.rejected["bad_mac"] == SECURED_BYTES + 1 and rx.accepted == 0  # (the MAC covers the freshness too)


def test_key_file_checks(tmp_path):
    hexkey = tmp_path / "bench.key"
    hexkey.write_text(KEY.hex() + "\n")
    hexkey.chmod(0o600)
    assert load_key(hexkey) == KEY
    raw = tmp_path / "raw.key"
    raw.write_bytes(b"\xff" * 24)
    raw.chmod(0o600)
    assert load_key(raw) == b"\xff" * 24
    with pytest.raises(ConfigError, match="chmod 600"):
        hexkey.chmod(0o644)
        load_key(hexkey)
    short = tmp_path / "short.key"
    short.write_text("abcd")
    short.chmod(0o600)
    with pytest.raises(ConfigError, match="2 bytes; use 16..64"):
        load_key(short)
    with pytest.raises(ConfigError, match="cannot read the key file"):
        load_key(tmp_path / "none.key")


def test_cli_can_key_needs_can_and_a_good_file(tmp_path, capsys):
    from bench.cli.__main__ import main

    key = tmp_path / "k"
    key.write_text(KEY.hex())
    key.chmod(0o600)
    assert main(["run", "step_up", "--can-key", str(key), "--out", str(tmp_path / "a"), "--duration", "0.05"]) == 2
    assert "--can-key: needs --can" in capsys.readouterr().err
    key.chmod(0o640)
    assert main(["run", "step_up", "--can", "virtual:k", "--can-key", str(key), "--out", str(tmp_path / "b"),
                 "--duration", "0.05"]) == 2
    assert "chmod 600" in capsys.readouterr().err and not (tmp_path / "b").exists()


def test_a_run_with_a_key_ignores_plain_commands(tmp_path):
    """A fast run with --can virtual and a key: a local process's plain throttle frames change
    nothing, run.json counts them; the key's holder's frames act."""
    import json
    import threading

    from bench.runner import run_experiment

    key = tmp_path / "k"
    key.write_text(KEY.hex())
    key.chmod(0o600)
    ch = f"secoc-run-{os.getpid()}"
    stop = threading.Event()
    seen = []

    def on_step(t_s, s):
        seen.append(s.get("throttle.setpoint_deg"))

    with can.Bus(interface="virtual", channel=ch) as other:
        plain, holder = CommandSender(), CommandSender()
        good = SecOcSender(KEY)

        def on_step(t_s, s):
            k = round(t_s * 1000)
            if k == 50:  # a local process without the key
                for m in plain.frames(ThrottleSetpoint(60.0)):
                    other.send(m)
            elif k == 100:  # the key's holder
                for m in holder.frames(ThrottleSetpoint(22.5)):
                    other.send(good.secure(m))
            seen.append(s.get("throttle.setpoint_deg"))

        res = run_experiment(load_params_step_up(), RunConfig.from_options(
            out=tmp_path / "run", can=f"virtual:{ch}", can_key=key, duration_s=0.3),
            extensions=(StepHook(on_step),), stop_event=stop)
    run = json.loads((tmp_path / "run" / "run.json").read_text())
    st = run["sinks"]["can"]["stats"]
    assert res.outcome == "completed" and st["rx_unauthenticated"] == 2 and st["accepted"] == 1
    assert st["secoc"]["rejected"] == {"not_secured": 2}
    assert 60.0 not in seen and seen[-1] == pytest.approx(22.5)


def load_params_step_up():
    from bench.params import load_params

    return load_params("step_up")
