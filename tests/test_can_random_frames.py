"""Random traffic cannot command the bench (SPEC 14, 17): random frames with random ids in the
command range and random payloads go through the bench's whole receive path and none is applied;
every one is counted. (benchmarks/can_random_frames.py measures 1e6 and prints the layers.)"""

from __future__ import annotations

import random
import time

import can

from bench.can import CanBridge, CommandSender
from bench.can.commands import (
    BrakeCommand,
    CommandState,
    KeepAlive,
    SafeState,
    SignalGeneratorCommand,
    Synchronised,
    ThrottleSetpoint,
    Unconfirmed,
    ValveCommand,
    DATA_IDS,
    command_crc,
    decode_command,
)
from bench.can.dbc import COMMAND_IDS
from bench.can.interfaces import open_bus

CLIENT = (ThrottleSetpoint(20.0), KeepAlive("cmd_brake"), SignalGeneratorCommand("sine", 0.25, 4.0, 15.85),
          ValveCommand(False, "rising", 0.5, True), KeepAlive("cmd_run_control"), KeepAlive("cmd_fault"))


def _random(rng: random.Random, crc_right: bool = False) -> can.Message:
    fid, data = rng.randint(COMMAND_IDS.start, COMMAND_IDS.stop - 1), bytearray(rng.randbytes(8))
    if crc_right and fid in DATA_IDS:
        data[0:2] = command_crc(fid, data).to_bytes(2, "little")
    return can.Message(arbitration_id=fid, data=bytes(data), is_extended_id=False)


def _received(cmd):
    state = CommandState()
    return [decode_command(m, None, state) for m in CommandSender().frames(cmd)][-1]


def test_100k_random_frames_on_a_bench_without_a_client_apply_nothing():
    rng = random.Random(20240611)
    bridge = CanBridge("virtual:random-fresh")
    applied = []
    for k in range(100_000):
        applied += bridge.handle(_random(rng), k * 1e-4)
        assert not bridge.watchdog.check(k * 1e-4)
    st = bridge.stats()
    assert applied == [] and st["accepted"] == 0 and bridge.watchdog.state == "off"
    assert st["polled"] == 100_000 == bridge.received  # every frame has its verdict


def test_100k_random_frames_next_to_a_client_in_control_apply_nothing():
    rng = random.Random(7)
    bridge = CanBridge("virtual:random-client")
    sender = CommandSender()
    legit = [_received(c) for c in CLIENT]
    random_applied, legit_applied, n_legit = [], 0, 0
    for k in range(100_000):
        t = k * 1e-4
        if k % 20 == 0:  # the client's cyclic frames of every id, 1 in 20
            for m in sender.frames(CLIENT[(k // 20) % len(CLIENT)]):
                got = bridge.handle(m, t)
                assert all(c in legit for c in got)
                legit_applied += len(got)
                n_legit += 1
        random_applied += bridge.handle(_random(rng), t)
        assert not bridge.watchdog.check(t)
    assert random_applied == []
    # 5000 turns over the ids: throttle and signal generator each of theirs, the unchanged valve configuration
    # once, keep-alives nothing
    turns = [sum(1 for k in range(5000) if k % len(CLIENT) == i) for i in range(len(CLIENT))]
    assert legit_applied == turns[0] + turns[2] + 1
    assert bridge.received == 100_000 + n_legit


def test_random_frames_with_a_right_crc_are_stopped_by_plausibility_counter_and_confirmation():
    """A sender that computes the E2E CRC over garbage: the later layers alone stop it."""
    rng = random.Random(3)
    bridge = CanBridge("virtual:random-crc")
    sender = CommandSender()
    legit = [_received(c) for c in CLIENT]
    random_applied = []
    for k in range(20_000):
        t = k * 1e-4
        if k % 20 == 0:
            for m in sender.frames(CLIENT[(k // 20) % len(CLIENT)]):
                assert all(c in legit for c in bridge.handle(m, t))
        random_applied += [c for c in bridge.handle(_random(rng, crc_right=True), t) if not isinstance(c, SafeState)]
    st = bridge.stats()
    assert random_applied == []
    assert st["rx_rejected_out_of_range"] > 1000 and st["unconfirmed"] > 0  # those layers did the work


def test_a_changed_full_frame_command_applies_when_repeated():
    state = CommandState()
    snd = CommandSender()
    assert [type(decode_command(m, None, state)) for m in snd.frames(BrakeCommand("speed", 2000.0))] \
        == [Synchronised, BrakeCommand]  # the synchronising frame carries the same values: confirmed
    change = snd.frames(BrakeCommand("torque", 0.0, 120.0))
    assert len(change) == 2  # a change goes out twice
    assert isinstance(decode_command(change[0], None, state), Unconfirmed)
    assert decode_command(change[1], None, state) == BrakeCommand("torque", 0.0, 120.0, 0.0)
    again = snd.frames(BrakeCommand("torque", 0.0, 120.0))
    assert len(again) == 1 and decode_command(again[0], None, state) == BrakeCommand("torque", 0.0, 120.0, 0.0)
    assert state.unconfirmed == 1 and state.accepted == 3


def test_random_frames_over_the_loopback_bus_apply_nothing():
    rng = random.Random(99)
    spec = f"udp_multicast:239.74.163.2:{rng.randint(40000, 49999)}"
    applied = []
    with CanBridge(spec) as bridge, open_bus(spec) as tx:
        for k in range(10_000):
            tx.send(_random(rng))
            if k % 500 == 0:
                applied += bridge.poll(k * 1e-4)
        t0 = time.monotonic()
        while bridge.stats()["polled"] < 10_000 and time.monotonic() - t0 < 10:
            applied += bridge.poll(1.0)
            time.sleep(0.01)
        st = bridge.stats()
    assert applied == []
    assert st["polled"] + st["rx_dropped"] + st["rx_dropped_kernel"] == 10_000 and st["accepted"] == 0
