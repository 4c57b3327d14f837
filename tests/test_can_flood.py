"""Floods cannot break real time unseen: per-step input budgets, the loop's overload state and
catch-up policy, CAN counts that survive the bridge's close. Real python-can buses (udp_multicast
on loopback, virtual); the loop's clock is injected where a stall must be exact."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
import warnings

import can
import pytest
from can.interfaces.udp_multicast.utils import pack_message

import bench.loop as loop_mod
from bench.can.bridge import RX_FRAMES_PER_S, CanBridge
from bench.can.commands import CommandSender, ThrottleSetpoint
from bench.can.frames import encode_status
from bench.can.interfaces import BitrateIgnored, open_check
from bench.assembly import Bench
from bench.loop import RealTimeLoop
from bench.params import load_params
from test_can_udp import _loopback_sender  # (a plain UDP socket sending to the group on loopback only)

GROUP = "239.74.163.2"


def _port() -> int:
    return random.Random(os.getpid() ^ time.monotonic_ns()).randint(40000, 49999)


def _until(cond, timeout_s: float = 10.0) -> None:
    t0 = time.monotonic()
    while not cond() and time.monotonic() - t0 < timeout_s:
        time.sleep(0.005)


# ------------------------------------------------------------------ per-step budgets
def test_a_poll_handles_at_most_its_budget_and_every_frame_is_accounted_for():
    port = _port()
    snd = CommandSender()
    frames = [pack_message(snd.message(ThrottleSetpoint(5.0 + (k % 100) * 0.1))) for k in range(3000)]
    tx = _loopback_sender()
    with CanBridge(f"udp_multicast:{GROUP}:{port}") as bridge:
        budget = round(RX_FRAMES_PER_S * 1e-3)
        assert budget == 8
        for d in frames:
            tx.sendto(d, (GROUP, port))
        _until(lambda: bridge.rx_pending >= bridge._rx.backlog)  # the RX thread waits there
        bridge.poll(0.0)
        assert bridge.stats()["polled"] == budget  # one step: its budget, not thousands
        t = 0.0
        for _ in range(100):  # a hundred 1 ms steps: never more than the budget each
            t += 1e-3
            before = bridge.stats()["polled"]
            bridge.poll(t)
            assert bridge.stats()["polled"] - before <= budget
        assert bridge.stats()["polled"] == 101 * budget or bridge.rx_pending == 0
        assert bridge.stats()["rx_deferred"] > 0
        # the rest: drained at a larger budget (a longer simulated span per poll) until nothing comes
        quiet = 0
        while quiet < 20:
            t += 0.05
            n = bridge.stats()["polled"]
            bridge.poll(t)
            quiet = quiet + 1 if bridge.stats()["polled"] == n and bridge.rx_pending == 0 else 0
            time.sleep(0.005)
        st = bridge.stats()
    # every datagram sent is counted: read and handled, or dropped by the kernel (its buffer is small)
    assert st["datagrams"] - st["own_echo"] == st["polled"] + st["rx_dropped"] + st["undecodable"]
    assert st["datagrams"] - st["own_echo"] + st["rx_dropped_kernel"] == len(frames)
    assert st["accepted"] + st["synchronised"] + st["unconfirmed"] + sum(
        v for k, v in st.items() if k.startswith("rx_rejected_")) == st["polled"]


def test_the_budget_follows_the_simulated_time_between_polls():
    with CanBridge("virtual:budget-span") as bridge:
        assert bridge.step_budget(0.0) == 8  # (the first poll: one 1 ms step)
        assert bridge.step_budget(0.001) == 8
        assert bridge.step_budget(0.011) == 80
        assert bridge.step_budget(0.011) == 8  # (the same instant again: one step)


def test_can_stats_survive_the_bridges_close():
    port = _port()
    snd = CommandSender()
    tx = _loopback_sender()
    bridge = CanBridge(f"udp_multicast:{GROUP}:{port}", rx_frames_per_s=1e6).open()
    frames = snd.frames(ThrottleSetpoint(12.0)) + [snd.message(ThrottleSetpoint(12.5)) for _ in range(9)]
    for m in frames:
        tx.sendto(pack_message(m), (GROUP, port))
    for _ in range(10):
        tx.sendto(b"", (GROUP, port))  # empty datagrams: undecodable
    _until(lambda: bridge.stats()["datagrams"] >= len(frames) + 10)
    bridge.poll(0.1)
    bridge.close()
    st = bridge.stats()  # what run.json reads, after the close
    assert st["datagrams"] == len(frames) + 10 and st["undecodable"] == 10 and st["polled"] == len(frames)


# ------------------------------------------------------------------ the loop's overload state
class FakeClock:
    """A monotonic clock in ns that advances only when read (1 us) or slept; ``stall_at`` steps."""

    def __init__(self) -> None:
        self.ns = 0

    def __call__(self) -> int:
        self.ns += 1_000
        return self.ns

    def sleep(self, s: float) -> None:
        self.ns += int(s * 1e9)


def _stalled_run(monkeypatch, catch_up: str, stall_s: float = 3.0, at_step: int = 100, steps: int = 5000):
    clock = FakeClock()
    monkeypatch.setattr(loop_mod.time, "sleep", clock.sleep)

    def step(t_s, dt):
        if round(t_s * 1000) == at_step:
            clock.ns += int(stall_s * 1e9)  # what SIGSTOP does to the loop's process
        return {"x": t_s}

    return RealTimeLoop(step, 1e-3, speed="realtime", duration_s=steps * 1e-3, clock_ns=clock,
                        catch_up=catch_up).run()


def test_a_stall_caught_up_by_burst_is_stated(monkeypatch):
    res = _stalled_run(monkeypatch, "burst")
    o = res.overload
    assert res.outcome == "completed" and res.steps == 5000
    assert o["catch_up"] == "burst" and o["late_spells"] == 1 and o["state"] == "overloaded"
    assert 2.99 < o["longest_stall_s"] < 3.01
    assert 2990 <= o["caught_up_steps"] <= 3010 and o["overruns"] == o["caught_up_steps"]
    assert o["behind_at_end_s"] == 0.0 and o["skipped_s"] == 0.0
    assert res.reason.startswith("overloaded: ") and "caught up by running" in res.reason
    assert res.as_dict()["overload"] == o  # (run.json's loop.overload)


def test_a_stall_skipped_moves_the_deadlines(monkeypatch):
    res = _stalled_run(monkeypatch, "skip")
    o = res.overload
    assert res.outcome == "completed" and res.steps == 5000  # no simulated step is lost
    assert o["catch_up"] == "skip" and o["overruns"] == 1 and o["late_spells"] == 1
    assert 2.99 < o["skipped_s"] < 3.01 and o["caught_up_steps"] == 1
    assert "of wall time skipped (catch-up: skip" in res.reason


def test_a_stall_the_run_ends_in_is_stated_as_behind(monkeypatch):
    res = _stalled_run(monkeypatch, "burst", stall_s=3.0, at_step=4990)
    assert res.overload["behind_at_end_s"] > 2.9 and "behind at the end" in res.reason


def test_an_unknown_catch_up_policy_is_refused():
    from bench.config import ConfigError

    with pytest.raises(ConfigError, match="burst, skip"):
        RealTimeLoop(lambda t, dt: {}, 1e-3, speed="realtime", catch_up="wait")


def test_input_over_its_budget_is_part_of_the_overload_state():
    snd = CommandSender()
    ch = f"flood-{os.getpid()}"
    with CanBridge(f"virtual:{ch}") as bridge, can.Bus(interface="virtual", channel=ch) as client:
        for k in range(300):
            client.send(snd.message(ThrottleSetpoint(5.0 + k * 0.01)))
        _until(lambda: bridge.rx_pending >= 300)

        def step(t_s, dt):
            bridge.poll(t_s)
            return {}

        res = RealTimeLoop(step, 1e-3, duration_s=0.01, inputs={"can": bridge}).run()
    can_in = res.overload["inputs"]["can"]
    assert can_in["handled"] == 10 * 8 and can_in["deferred"] > 0 and can_in["budget_per_step"] == 8
    assert res.outcome == "completed" and "can input over its budget of 8 per step" in res.reason


def test_sigstop_during_a_real_time_run_is_stated_in_run_json(tmp_path):
    out = tmp_path / "run"
    p = subprocess.Popen([sys.executable, "-m", "bench.cli", "run", "sine_load", "--speed", "realtime", "--duration",
                          "3", "--out", str(out), "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    csv = out / "measurement.csv"

    def logging_rows() -> int:  # the loop is stepping once the logger's rows reach the file
        return csv.read_text().count("\n") if csv.is_file() else 0

    _until(lambda: logging_rows() > 3, 180)
    os.kill(p.pid, signal.SIGSTOP)
    time.sleep(2.0)
    os.kill(p.pid, signal.SIGCONT)
    _, err = p.communicate(timeout=120)
    run = json.loads((out / "run.json").read_text())
    o = run["loop"]["overload"]
    assert p.returncode == 0 and run["outcome"] == "completed"
    assert o["longest_stall_s"] >= 1.5 and o["catch_up"] == "burst" and o["caught_up_steps"] >= 1
    # the 2 s stopped are made up by late steps run back to back, or still owed at the end (a loaded
    # machine bursts slower): together at least the stall the loop saw, less what normal steps absorb
    assert o["caught_up_steps"] * 1e-3 + o["behind_at_end_s"] >= 1.5, o
    assert run["reason"].startswith("overloaded: ") and "caught up" in run["reason"]


# ------------------------------------------------------------------ settings the bus cannot honour, frames it must not send
@pytest.mark.parametrize("spec", ["udp_multicast:239.74.163.2:40411", "virtual:bitrate"])
def test_bitrate_on_a_bus_without_bit_timing_is_a_named_warning(spec):
    with pytest.warns(BitrateIgnored, match="--can-bitrate 500000 is ignored: .* has no bit timing"):
        open_check(spec, 500000)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        open_check(spec)  # (without a bit rate: no warning)


def test_cli_prints_the_bitrate_warning(tmp_path, capsys):
    from bench.cli.__main__ import main

    code = main(["run", "step_up", "--duration", "0.05", "--can", "virtual:cli-bitrate", "--can-bitrate", "500000",
                 "--out", str(tmp_path / "r"), "--quiet"])
    assert code == 0 and "--can-bitrate 500000 is ignored" in capsys.readouterr().err


@pytest.mark.parametrize("experiment, sends", [("sine_load", False), ("diesel_step", True)])
def test_the_diesel_exhaust_frame_only_with_the_diesel(experiment, sends):
    b = Bench(load_params(experiment))
    ids = {m.arbitration_id for m in encode_status(b.last, 0.02)}
    assert (0x20E in ids) is sends and 0x200 in ids
