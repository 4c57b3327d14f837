"""Fast runs log in blocks (1 kHz logging >= 100x real time): the compiled loop records
the logged samples itself and the logger gets them as arrays. The files are the same as the
per-sample path gives (a run with a per-step hook takes that path)."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from asammdf import MDF

from bench.loop import SinkRunner
from bench.params import load_params
from bench.run_config import RunConfig
from bench.run_extension import StepHook
from bench.runner import run_experiment
from bench.sinks import RunInfo


def _both(tmp_path, name, sets=(), **kw):
    out = {}
    for path, hooks in (("block", ()), ("per_sample", (StepHook(lambda t, s: None),))):
        res = run_experiment(load_params(name, list(sets)), RunConfig(out=tmp_path / path, **kw), extensions=hooks)
        out[path] = (tmp_path / path, res)
    return out


def _mdf_equal(a, b):
    ma, mb = MDF(a), MDF(b)
    n = 0
    for gi, g in enumerate(ma.groups):
        for ch in g.channels:
            if ch.name == "time":
                continue
            sa, sb = ma.get(ch.name, group=gi, raw=True), mb.get(ch.name, group=gi, raw=True)
            assert np.array_equal(sa.timestamps, sb.timestamps), ch.name
            assert np.array_equal(np.asarray(sa.samples, float), np.asarray(sb.samples, float), equal_nan=True), ch.name
            n += 1
    return n


@pytest.mark.parametrize("name,sets,rate", [
    ("tes_rising", (), 1000.0),  # the analyser's 1 Hz rows and its absent values before the first one
    ("sine_load", ("daq.noise=true", "daq.quantisation=true"), None),  # the logger's AD effects
])
def test_block_and_per_sample_logging_write_the_same_files(tmp_path, name, sets, rate):
    runs = _both(tmp_path, name, sets, rate_Hz=rate, duration_s=6.0)
    (a, ra), (b, rb) = runs["block"], runs["per_sample"]
    assert ra.loop.task_calls["log"] == rb.loop.task_calls["log"] > 0
    assert (a / "measurement.csv").read_bytes() == (b / "measurement.csv").read_bytes()
    assert _mdf_equal(a / "measurement.mf4", b / "measurement.mf4") > 40


def test_a_run_that_fails_mid_block_logs_up_to_the_failing_step(tmp_path):
    sets = ("experiment.throttle_deg=90", 'brake.mode="excitation"', "brake.excitation_setpoint=0.0")
    runs = _both(tmp_path, "stationary", sets, duration_s=30.0)
    (a, ra), (b, rb) = runs["block"], runs["per_sample"]
    assert ra.outcome == rb.outcome == "failed"
    assert (a / "measurement.csv").read_bytes() == (b / "measurement.csv").read_bytes()


class _Slow:
    """A sink without write_block: it gets one write per sample (and is slow)."""

    name = "slow"

    def __init__(self):
        self.seen = []

    def open(self, run):
        pass

    def write(self, t_s, values):
        time.sleep(1e-4)
        self.seen.append((t_s, values))

    def close(self, outcome):
        pass


def test_a_sink_without_write_block_gets_every_sample_and_the_queue_stays_bounded():
    sink = _Slow()
    r = SinkRunner(sink, maxsize=50, overflow="block")
    r.open(RunInfo(run_dir=None, experiment="x", seed=0, dt_s=1e-3, rate_Hz=1000.0, channels=("a", "b")))
    peak = 0
    stop = threading.Event()

    def watch():
        nonlocal peak
        while not stop.is_set():
            peak = max(peak, r._block_rows)
            time.sleep(1e-4)

    w = threading.Thread(target=watch)
    w.start()
    for k in range(20):
        t = np.arange(k * 10, k * 10 + 10) * 1e-3
        r.put_block(t, ("a", "b"), np.column_stack([t, -t]))
    r.close("completed")
    stop.set()
    w.join()
    assert [s[0] for s in sink.seen] == pytest.approx(np.arange(200) * 1e-3)
    assert sink.seen[7][1] == {"a": 0.007, "b": -0.007, "loop.jitter_us": 0.0, "loop.overruns": 0.0}
    assert r.written == 200 and r.dropped == 0
    assert peak <= 50  # never more queued rows than maxsize (one block of 10 may wait for room)
