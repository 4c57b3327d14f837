"""Command frames: CRC8, acceptance and rejection per reason, fuzzing, the watchdog."""

from __future__ import annotations

import logging

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bench.can.commands import (
    REASONS,
    BrakeCommand,
    CanParams,
    CommandSender,
    CommandState,
    Rejection,
    RunControl,
    SignalGeneratorCommand,
    ThrottleSetpoint,
    ValveCommand,
    Watchdog,
    command_crc,
    crc8,
    decode_command,
    encode_command,
)
from bench.can.dbc import load_dbc
from bench.config import ConfigError, build

DB = load_dbc()

COMMANDS = [
    ThrottleSetpoint(12.34),
    ThrottleSetpoint(90.0),
    BrakeCommand("speed", 2000.0, 0.0, 0.0),
    BrakeCommand("torque", 0.0, 180.0, 0.0),
    BrakeCommand("excitation", 0.0, 0.0, 0.4),
    SignalGeneratorCommand("sine", 0.5, 5.0, 15.0, 90.0),
    SignalGeneratorCommand("square", 20.0, 90.0, -90.0, -360.0),
    ValveCommand(True, "falling", 0.5, False),
    ValveCommand(False, "both", 10.0, True),
    RunControl("start"),
    RunControl("stop"),
    RunControl("reset"),
    RunControl("release"),
]


def test_crc8_sae_j1850_check_value():
    assert crc8(b"123456789") == 0x4B  # CRC-8/SAE-J1850 catalogue check value
    assert crc8(b"") == 0x00  # init 0xFF xor xorout 0xFF


def test_command_crc_covers_the_id_and_every_payload_bit():
    msg = encode_command(ThrottleSetpoint(20.0), 3)
    data = bytes(msg.data)
    assert data[0] == command_crc(0x100, data)
    assert command_crc(0x101, data) != data[0]  # same payload on another id is not valid
    for byte in range(1, 8):
        for bit in range(8):
            flipped = bytearray(data)
            flipped[byte] ^= 1 << bit
            assert command_crc(0x100, flipped) != data[0], (byte, bit)


def _close(a, b):
    for k, v in vars(a).items():
        w = getattr(b, k)
        assert w == pytest.approx(v, abs=0.1) if isinstance(v, float) else w == v, k


@pytest.mark.parametrize("cmd", COMMANDS, ids=repr)
def test_every_command_round_trips(cmd):
    state = CommandState()
    got = decode_command(encode_command(cmd, 5), DB, state)
    assert type(got) is type(cmd)
    _close(cmd, got)
    assert state.accepted == 1 and state.received == 1


def _fix_crc(fid: int, data: bytes) -> bytes:
    d = bytearray(data)
    d[0] = command_crc(fid, d)
    return bytes(d)


def _msg(fid, data, **kw):
    return can.Message(arbitration_id=fid, data=data, is_extended_id=kw.pop("ext", False), **kw)


def _reason(msg, state=None):
    r = decode_command(msg, DB, state or CommandState())
    return r.reason if isinstance(r, Rejection) else "accepted"


def test_rejections_by_reason(caplog):
    good = bytes(encode_command(ThrottleSetpoint(20.0), 1).data)
    caplog.set_level(logging.WARNING, logger="bench.can")
    assert _reason(_msg(0x100, good[:7])) == "wrong_length"
    assert _reason(_msg(0x100, None, is_remote_frame=True, dlc=8)) == "wrong_length"
    assert _reason(_msg(0x100, good, is_fd=True)) == "wrong_length"
    assert _reason(_msg(0x110, _fix_crc(0x110, good))) == "unknown_id"  # free id in the command range
    assert _reason(_msg(0x200, good)) == "unknown_id"  # a status id is not a command
    assert _reason(_msg(0x100, good, ext=True)) == "unknown_id"
    assert _reason(_msg(0x100, bytes([good[0] ^ 1]) + good[1:])) == "bad_crc"
    raw = bytearray(good)
    raw[1], raw[2], raw[3] = (raw[1] & 0x0F) | 0xF0, 0xFF, 0x0F  # set point raw 0xFFFF -> 655 deg > 90
    assert _reason(_msg(0x100, _fix_crc(0x100, raw))) == "out_of_range"
    shape = bytearray(encode_command(SignalGeneratorCommand("sine", 1.0, 1.0, 1.0), 0).data)
    shape[1] = (shape[1] & 0x0F) | 0x70  # shape code 7 is not defined
    assert _reason(_msg(0x102, _fix_crc(0x102, shape))) == "out_of_range"
    action = bytearray(encode_command(RunControl("start"), 0).data)
    action[1] &= 0x0F  # action 0
    assert _reason(_msg(0x104, _fix_crc(0x104, action))) == "out_of_range"
    shared = CommandState()
    assert _reason(_msg(0x100, good), shared) == "accepted"
    assert _reason(_msg(0x100, good), shared) == "stale_counter"  # the same frame again: replay
    logged = {m for r in caplog.records for m in REASONS if f"({m}," in r.getMessage()}
    assert logged == set(REASONS)  # every rejection is logged with its reason


def test_alive_counter_rule():
    state = CommandState(max_counter_jump=3)
    s = lambda k: _reason(encode_command(ThrottleSetpoint(10.0), k), state)  # noqa: E731
    assert s(9) == "accepted"  # first frame synchronises
    assert s(9) == "stale_counter"  # repeated
    assert s(10) == "accepted"  # +1
    assert s(13) == "accepted"  # +3: two frames lost, tolerated
    assert s(1) == "stale_counter"  # +4: too far
    assert s(12) == "stale_counter"  # backwards (replay)
    assert s(14) == "accepted"
    assert s(15) == "accepted" and s(0) == "accepted"  # wraps modulo 16
    # counters are per id: the brake frame synchronises on its own
    assert _reason(encode_command(BrakeCommand("speed", 1000.0), 0), state) == "accepted"
    assert state.accepted == 7 and state.rejected["stale_counter"] == 3 and state.received == 10


def test_sender_counts_up_per_id():
    snd = CommandSender()
    state = CommandState(max_counter_jump=1)
    for _ in range(40):  # 2.5 wraps, strict +1 rule
        assert _reason(snd.message(ThrottleSetpoint(5.0)), state) == "accepted"
        assert _reason(snd.message(ValveCommand(False)), state) == "accepted"


ids = st.one_of(st.integers(0, 0x7FF), st.sampled_from([0x100, 0x101, 0x102, 0x103, 0x104]))


@st.composite
def frames(draw):
    ext = draw(st.booleans()) and draw(st.booleans())
    fid = draw(st.integers(0, 0x1FFFFFFF)) if ext else draw(ids)
    data = draw(st.binary(min_size=0, max_size=8 if not draw(st.booleans()) else 8))
    if len(data) == 8 and draw(st.booleans()):
        data = _fix_crc(fid, data)  # get past the CRC into the counter and range checks
    return can.Message(arbitration_id=fid, is_extended_id=ext, data=data,
                       is_remote_frame=draw(st.booleans()) and draw(st.booleans()) and not data)


@settings(max_examples=300, deadline=None)
@given(st.lists(frames(), min_size=1, max_size=40))
def test_fuzzed_frames_never_raise_and_are_all_counted(msgs):
    state = CommandState()
    for m in msgs:
        r = decode_command(m, DB, state)
        assert isinstance(r, Rejection) and r.reason in REASONS or not isinstance(r, Rejection)
    assert state.accepted + sum(state.rejected.values()) == len(msgs) == state.received


def test_watchdog_trips_in_simulated_time_and_recovers_with_a_new_sequence():
    wd = Watchdog(0.5)
    assert wd.state == "off" and not wd.check(100.0)  # never trips before a client took control
    assert wd.accept(1.0, 0x100) and wd.state == "armed"
    assert not wd.check(1.5)  # exactly the timeout: not yet
    assert wd.accept(1.4, 0x100) and not wd.check(1.9)
    assert wd.check(1.901) and wd.state == "tripped" and wd.trips == 1
    assert not wd.check(5.0)  # the trip is reported once
    assert not wd.accept(5.0, 0x100)  # first frame of the new sequence: synchronises, not applied
    assert not wd.accept(5.1, 0x101)  # another id starts the sequence again
    assert not wd.accept(6.0, 0x101) and wd.state == "tripped"  # too late after its first: starts again
    assert wd.accept(6.1, 0x101) and wd.state == "armed"  # second frame in time: recovered, applied
    assert wd.check(6.7) and wd.trips == 2
    wd.release()
    assert wd.state == "off" and not wd.check(100.0)


def test_can_params_ranges_via_config():
    assert build(CanParams, {"watchdog_timeout_s": 0.2}).watchdog_timeout_s == 0.2
    with pytest.raises(ConfigError, match="watchdog_timeout_s"):
        build(CanParams, {"watchdog_timeout_s": 0.0})
    with pytest.raises(ConfigError, match="max_counter_jump"):
        build(CanParams, {"max_counter_jump": 16})
    with pytest.raises(ValueError):
        Watchdog(0.0)


def test_valve_command_sets_edge_duration_and_enable_on_a_running_bench():
    """A ValveCommand's trigger set-up is applied at run time, not only its manual open."""
    from bench.can.commands import ValveCommand
    from bench.dyno import Bench
    from bench.params import load_params

    b = Bench(load_params("tes_rising"))
    b.reset(0.0)
    b.apply_command(ValveCommand(open_now=False, edge="falling", duration_s=0.2, trigger_enabled=True), 0.0)
    assert b.tes.trigger.edge == "falling" and b.tes.valve.open_duration_s == 0.2
    dt = 1e-3
    t = 0.0
    for k in range(30000):
        b.step(t, dt)
        t = (k + 1) * dt
    ops = b.tes.valve.openings
    assert ops, "the falling-edge trigger never opened the valve"
    assert all(o["close_s"] - o["open_s"] == pytest.approx(0.2) for o in ops)
    n = len(ops)
    b.apply_command(ValveCommand(open_now=False, edge="falling", duration_s=0.2, trigger_enabled=False), t)
    for k in range(30000, 45000):
        b.step(t, dt)
        t = (k + 1) * dt
    assert len(b.tes.valve.openings) == n  # crossings no longer open it
