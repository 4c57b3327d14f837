"""The real-time loop (SPEC 9): step counts, task rates, exact deadlines, overruns, sinks, signals."""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest

from bench.config import ConfigError
from bench.loop import RealTimeLoop, SinkRunner, Task, _Pacer, install_signal_handlers
from bench.sinks import RunInfo


def _counter_step(log: list):
    def step(t_s: float, dt_s: float) -> dict[str, float]:
        log.append(t_s)
        return {"engine.speed_rpm": 1000.0 + t_s}

    return step


def test_fast_run_steps_and_task_rates():
    steps: list[float] = []
    calls: dict[str, list] = {"phys": [], "log": [], "ana": []}

    def rec(name):
        return lambda t, v: calls[name].append((t, dict(v)))

    tasks = [Task("phys", 0.001, rec("phys")), Task("log", 0.05, rec("log")), Task("ana", 1.0, rec("ana"))]
    res = RealTimeLoop(_counter_step(steps), 0.001, "fast", tasks, duration_s=2.0).run()
    assert res.outcome == "completed" and res.reason is None
    assert res.steps == 2000 == len(steps)
    assert res.sim_time_s == 2.0
    assert steps == [k / 1000 for k in range(2000)]  # step k starts at t = k * dt
    assert [len(calls[n]) for n in ("phys", "log", "ana")] == [2000, 40, 2]
    assert res.task_calls == {"phys": 2000, "log": 40, "ana": 2}
    # a task sees the signals at the end of the step that reached its period
    assert [t for t, _ in calls["log"]] == [k / 20 for k in range(1, 41)]
    assert [t for t, _ in calls["ana"]] == [1.0, 2.0]
    t, v = calls["ana"][0]
    assert v["engine.speed_rpm"] == 1000.0 + 0.999
    # fast mode: no clock value in the signals (deterministic)
    assert all(v["loop.jitter_us"] == 0.0 and v["loop.overruns"] == 0.0 for _, v in calls["phys"])
    assert (res.overruns, res.jitter_p50_us, res.jitter_p99_us, res.jitter_max_us) == (0, 0.0, 0.0, 0.0)


def test_fast_runs_are_identical():
    def once():
        out = []
        RealTimeLoop(_counter_step([]), 0.001, "fast", [Task("t", 0.01, lambda t, v: out.append((t, v)))], 0.5).run()
        return out

    assert once() == once()


def test_bad_configuration_is_rejected():
    step = _counter_step([])
    with pytest.raises(ConfigError, match="multiple of the physics step"):
        RealTimeLoop(step, 0.001, "fast", [Task("log", 1 / 30, lambda t, v: None)], 1.0)
    with pytest.raises(ConfigError, match="multiple of the physics step"):
        RealTimeLoop(step, 0.001, "fast", [Task("half", 0.0005, lambda t, v: None)], 1.0)
    for speed in ("slow", 0.0, -2.0, float("nan")):
        with pytest.raises(ConfigError, match="speed"):
            RealTimeLoop(step, 0.001, speed, [], 1.0)
    with pytest.raises(ConfigError, match="dt_s"):
        RealTimeLoop(step, 0.0, "fast", [], 1.0)


def test_deadlines_are_exact_and_never_drift():
    p = _Pacer(0.001, 20.0, clock_ns=lambda: 123_456_789)
    p.start()
    assert p.period_ns == 50_000
    for k in (0, 1, 2, 999, 10**6, 10**9 + 7):  # 10^9 steps = 13.9 h of simulated time at 1 kHz
        assert p.deadline_ns(k) == 123_456_789 + k * 50_000
    # a period that is no whole number of ns: floor(k * 10^6 / 3), no accumulated error
    p3 = _Pacer(0.001, 3.0, clock_ns=lambda: 0)
    p3.start()
    assert [p3.deadline_ns(k) for k in range(4)] == [0, 333_333, 666_666, 1_000_000]
    assert p3.deadline_ns(3 * 10**9) == 10**15
    assert all(p3.deadline_ns(k + 1) - p3.deadline_ns(k) in (333_333, 333_334) for k in range(10**4))


def test_realtime_20x_starts_each_step_at_or_after_its_deadline():
    starts: list[int] = []
    seen: list[float] = []

    def step(t_s, dt_s):
        starts.append(time.perf_counter_ns())
        return {}

    loop = RealTimeLoop(step, 0.001, 20.0, [Task("j", 0.001, lambda t, v: seen.append(v["loop.jitter_us"]))], 0.2)
    res = loop.run()
    assert res.outcome == "completed" and res.steps == 200 and res.speed == "20x"
    assert all(s >= loop.pacer.deadline_ns(k) for k, s in enumerate(starts))  # never early
    assert len(seen) == 200 and min(seen) >= 0.0
    assert 0.0 <= res.jitter_p50_us <= res.jitter_p99_us <= res.jitter_max_us


@pytest.mark.parametrize("cost_periods, overruns", [(2.5, 9), (1.4, 7), (0.9, 0)])
def test_overruns_counted_with_a_fake_clock(cost_periods, overruns):
    # each step "takes" c periods on a fake monotonic clock; step k starts at max(k, c k) periods
    # against its deadline k, i.e. (c - 1) k periods late. An overrun is a start more than one
    # full period late: (c - 1) k > 1 -> k >= 1 for c = 2.5 (9 of 10), k >= 3 for c = 1.4 (7 of 10)
    period = 1_000_000
    now = [0]

    def clock():  # every read moves the fake clock on by 1 us (so the spin-wait ends)
        now[0] += 1000
        return now[0]

    def step(t_s, dt_s):
        now[0] += int(cost_periods * period)
        return {}

    res = RealTimeLoop(step, 0.001, "realtime", [], 0.010, clock_ns=clock).run()
    assert res.steps == 10
    assert res.overruns == overruns
    assert res.jitter_max_us == pytest.approx(max(0.0, cost_periods - 1) * 9 * 1000, abs=20)


def test_overruns_counted_with_a_slow_step():
    def step(t_s, dt_s):
        time.sleep(0.0025)  # longer than the 1 ms period
        return {}

    overruns: list[float] = []
    res = RealTimeLoop(step, 0.001, "realtime", [Task("o", 0.001, lambda t, v: overruns.append(v["loop.overruns"]))], 0.010).run()
    assert res.steps == 10
    assert 9 <= res.overruns <= 10  # every step after the first starts > 1 period late
    assert overruns[-1] == res.overruns and overruns == sorted(overruns)


def test_stop_event_interrupts():
    stop = threading.Event()

    def task(t, v):
        if t >= 0.5:
            stop.set()

    res = RealTimeLoop(_counter_step([]), 0.001, "fast", [Task("s", 0.1, task)], 10.0, stop).run()
    assert res.outcome == "interrupted" and res.steps == 500


def test_exception_in_step_fails_with_reason_and_is_kept():
    def step(t_s, dt_s):
        if t_s >= 0.25:
            raise ZeroDivisionError("boom")
        return {}

    res = RealTimeLoop(step, 0.001, "fast", [], 1.0).run()
    assert res.outcome == "failed" and res.steps == 250
    assert res.reason == "ZeroDivisionError: boom"
    assert "ZeroDivisionError" in res.traceback
    with pytest.raises(ZeroDivisionError):
        res.raise_if_failed()


def test_exception_in_task_fails():
    def task(t, v):
        raise RuntimeError("task broke")

    res = RealTimeLoop(_counter_step([]), 0.001, "fast", [Task("bad", 0.01, task)], 1.0).run()
    assert res.outcome == "failed" and res.steps == 10 and "task broke" in res.reason


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_handlers_set_the_stop_event_and_are_restored(sig):
    old = signal.getsignal(sig)
    stop = threading.Event()
    with install_signal_handlers(stop) as state:
        os.kill(os.getpid(), sig)
        time.sleep(0.01)  # the handler runs in the main thread between bytecodes
        assert stop.is_set() and state.signal == signal.Signals(sig).name
        res = RealTimeLoop(_counter_step([]), 0.001, "fast", [], 1.0, stop).run()
    assert res.outcome == "interrupted" and res.steps == 0
    assert signal.getsignal(sig) is old


class _BlockingSink:
    name = "blocking"

    def __init__(self):
        self.release = threading.Event()
        self.got: list[float] = []
        self.closed = None

    def open(self, run):
        pass

    def write(self, t_s, values):
        self.release.wait()
        self.got.append(t_s)

    def close(self, outcome):
        self.closed = outcome


class _RaisingSink(_BlockingSink):
    name = "raising"

    def write(self, t_s, values):
        if len(self.got) == 2:
            raise OSError(28, "No space left on device")
        self.got.append(t_s)


RUN = RunInfo(run_dir=None, experiment="t", seed=0, dt_s=0.001, rate_Hz=1000.0, channels=())


def test_blocking_sink_never_blocks_the_loop():
    sink = _BlockingSink()
    runner = SinkRunner(sink, maxsize=5)
    runner.open(RUN)
    res = RealTimeLoop(_counter_step([]), 0.001, "fast", [Task("sink", 0.001, runner.put)], 0.1).run()
    assert res.outcome == "completed" and res.steps == 100  # the loop finished while the sink was stuck
    assert runner.dropped >= 100 - 6  # queue of 5 + at most one sample inside write()
    sink.release.set()
    runner.close(res.outcome)
    assert runner.written == len(sink.got) and runner.written + runner.dropped == 100
    assert sink.got == sorted(sink.got) and sink.closed == "completed"


def test_raising_sink_is_recorded_and_never_stops_the_loop():
    sink = _RaisingSink()
    sink.release.set()
    runner = SinkRunner(sink, maxsize=1000)
    runner.open(RUN)
    res = RealTimeLoop(_counter_step([]), 0.001, "fast", [Task("sink", 0.001, runner.put)], 0.1).run()
    runner.close(res.outcome)
    assert res.outcome == "completed" and res.steps == 100
    assert runner.written == 2 and runner.dropped == 98
    assert "No space left" in runner.error
    assert sink.closed == "completed"
