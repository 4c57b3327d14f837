"""DAQ logger, MDF4/CSV writers and run folders (SPEC 8, 14, 15), on real asammdf files."""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pytest
from asammdf import MDF

from bench.config import ConfigError
from bench.daq import (
    DaqLogger,
    LoggerParams,
    make_run_dir,
    package_versions,
    read_run_json,
    write_run_json,
    writer_for,
)
from bench.daq.writers import CsvWriter, Mdf4Writer
from bench.loop import RealTimeLoop, SinkRunner, Task
from bench.signals import BY_NAME
from bench.sinks import RunInfo

ROOT = Path(__file__).resolve().parents[1]
START = datetime(2024, 1, 2, 3, 4, 5, tzinfo=timezone.utc)
CHANNELS = (
    "engine.speed_rpm",
    "engine.map_kPa",
    "lambda_meter.lambda",
    "valve.command",
    "analyzer.co_pct",
    "analyzer.o2_pct",
    "loop.jitter_us",
)


def _step(t_s: float, dt_s: float) -> dict[str, float]:
    t = t_s + dt_s
    return {
        "engine.speed_rpm": 2000.0 + 50.0 * math.sin(2 * math.pi * 0.5 * t),
        "engine.map_kPa": 60.0 + 20.0 * math.sin(2 * math.pi * 0.25 * t),
        "lambda_meter.lambda": 1.0 + 0.05 * math.cos(t),
        "valve.command": 1.0 if (t % 2.0) < 0.5 else 0.0,
        # a 1 Hz instrument: holds its reading, updated on whole seconds
        "analyzer.co_pct": 0.5 + 0.1 * math.floor(t + 1e-9),
        "analyzer.o2_pct": 1.0 - 0.1 * math.floor(t + 1e-9),
        "bag.volume_l": 3.0,  # a signal the run has, but not in RunInfo.channels for "list" tests
    }


def _record(run_dir: Path, params: LoggerParams, seed: int = 1, duration_s: float = 3.0, channels=CHANNELS):
    logger = DaqLogger(params)
    runner = SinkRunner(logger, maxsize=10_000)
    runner.open(RunInfo(run_dir, "demo", seed, 0.001, params.rate_Hz, channels, meta={"start_time_utc": START}))
    res = RealTimeLoop(_step, 0.001, "fast", [Task("daq", 1 / params.rate_Hz, runner.put)], duration_s).run()
    runner.close(res.outcome)
    assert runner.error is None and logger.errors == []
    return logger


def _read_csv(path: Path) -> tuple[list[str], list[list[str]]]:
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], rows[1:]


def test_mdf4_reads_back_with_names_units_rates_and_equals_csv(tmp_path):
    _record(tmp_path, LoggerParams())
    header, rows = _read_csv(tmp_path / "measurement.csv")
    logger_ch = [c for c in CHANNELS if not c.startswith("analyzer.")]
    analyzer_ch = [c for c in CHANNELS if c.startswith("analyzer.")]
    assert header == ["time_s", *logger_ch, *analyzer_ch]
    assert "bag.volume_l" not in header  # the run did not declare it: absent, not zero-filled
    with MDF(tmp_path / "measurement.mf4") as mdf:
        names = {n for n in mdf.channels_db if n not in ("time", "t")}
        assert names == set(CHANNELS)
        t_csv = np.array([float(r[0]) for r in rows])
        for i, name in enumerate(logger_ch):
            s = mdf.get(name, raw=True)  # raw: the numbers behind value-to-text conversions (valve.command)
            assert s.unit == BY_NAME[name].unit and s.comment == BY_NAME[name].description
            assert np.allclose(np.diff(s.timestamps), 0.05, rtol=0, atol=1e-12)  # 20 Hz
            assert len(s.samples) == 60
            assert np.array_equal(s.timestamps, t_csv)
            assert np.array_equal(s.samples, [float(r[1 + i]) for r in rows])  # exact: repr round trip
        for j, name in enumerate(analyzer_ch):
            s = mdf.get(name)
            assert s.unit == BY_NAME[name].unit
            assert list(s.timestamps) == [1.0, 2.0, 3.0]  # 1 Hz, own time stamps
            col = [r[1 + len(logger_ch) + j] for r in rows]
            for t, cell in zip(t_csv, col):  # CSV: last reading at or before t, empty before the first
                k = np.searchsorted(s.timestamps, t + 1e-12) - 1
                assert cell == ("" if k < 0 else repr(float(s.samples[k])))
        # the recorded analyser readings are the instrument's values at its time stamps
        assert np.allclose(mdf.get("analyzer.co_pct").samples, [0.6, 0.7, 0.8])
        assert mdf.header.start_time == START


def test_list_selection_keeps_only_listed_channels_the_run_has(tmp_path):
    params = LoggerParams(select="list", channels=("engine.speed_rpm", "brake.torque_Nm", "analyzer.co_pct"))
    logger = _record(tmp_path, params)
    assert logger.logger_channels == ("engine.speed_rpm",)  # brake.torque_Nm: not in this run
    assert logger.analyzer_channels == ("analyzer.co_pct",)
    header, _ = _read_csv(tmp_path / "measurement.csv")
    assert header == ["time_s", "engine.speed_rpm", "analyzer.co_pct"]


def test_quantisation_puts_values_on_the_16_bit_grid(tmp_path):
    logger = _record(tmp_path, LoggerParams(quantisation=True), duration_s=1.0)
    _, rows = _read_csv(tmp_path / "measurement.csv")
    i = logger.logger_channels.index("engine.map_kPa")
    s = BY_NAME["engine.map_kPa"]
    q = (s.maximum - s.minimum) / (2**16 - 1)
    for r in rows:
        v, t = float(r[1 + i]), float(r[0])
        n = (v - s.minimum) / q
        assert abs(n - round(n)) < 1e-6  # on the AD grid
        assert abs(v - _step(t - 0.001, 0.001)["engine.map_kPa"]) <= q / 2 + 1e-9  # within half a step
    j = logger.logger_channels.index("loop.jitter_us")
    assert all(float(r[1 + j]) == 0.0 for r in rows)  # loop statistics are not AD channels


def test_same_seed_identical_files_different_seed_differs(tmp_path):
    params = LoggerParams(noise=True, noise_fraction=1e-3, quantisation=True)
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    for d in (a, b, c):
        d.mkdir()
    _record(a, params, seed=5)
    _record(b, params, seed=5)
    _record(c, params, seed=6)
    for f in ("measurement.csv", "measurement.mf4"):
        assert (a / f).read_bytes() == (b / f).read_bytes()
        assert (a / f).read_bytes() != (c / f).read_bytes()
    # noise really is there: the noisy speed differs from the noise-free one
    clean = tmp_path / "clean"
    clean.mkdir()
    _record(clean, LoggerParams(), seed=5)
    with MDF(a / "measurement.mf4") as m1, MDF(clean / "measurement.mf4") as m0:
        d = m1.get("engine.speed_rpm").samples - m0.get("engine.speed_rpm").samples
        assert 0 < np.std(d) < 3 * 1e-3 * 10000.0


def test_full_disk_stops_the_run_and_keeps_what_was_written(tmp_path):
    os.symlink("/dev/full", tmp_path / "measurement.csv")  # every CSV write fails with ENOSPC
    logger = DaqLogger(LoggerParams())
    stop = threading.Event()
    runner = SinkRunner(logger, 1000, stop_event=stop)
    runner.open(RunInfo(tmp_path, "demo", 1, 0.001, 20.0, CHANNELS, meta={"start_time_utc": START}))
    res = RealTimeLoop(_step, 0.001, "fast", [Task("daq", 0.05, runner.put)], 1.0, stop).run()
    runner.close(res.outcome)
    # the write error stops the run (the runner then ends it "failed" with this reason)
    assert stop.is_set() and res.outcome == "interrupted" and res.steps < 1000
    assert runner.fatal is not None and "measurement.csv" in runner.fatal and "ENOSPC" in runner.fatal
    assert "[Errno 28]" in runner.fatal
    assert runner.fatal == f"daq: {logger.failure}" and logger.failure.startswith(f"write error on {tmp_path}")
    # the other file is closed properly and readable
    with MDF(tmp_path / "measurement.mf4") as mdf:
        assert len(mdf.get("engine.speed_rpm").samples) == 0
    assert not list(tmp_path.glob("*.tmp"))


def test_writer_for_chooses_by_suffix(tmp_path):
    assert isinstance(writer_for(tmp_path / "m.csv"), CsvWriter)
    assert isinstance(writer_for(tmp_path / "m.MF4"), Mdf4Writer)
    with pytest.raises(ConfigError, match="suffix"):
        writer_for(tmp_path / "m.xlsx")
    with pytest.raises(ConfigError, match="unknown signal"):
        LoggerParams(channels=("engine.sped_rpm",))
    with pytest.raises(ConfigError, match="whole multiple"):
        LoggerParams(rate_Hz=2.5)
    with pytest.raises(ConfigError, match="plain file name"):
        LoggerParams(files=("../x.csv",))


def test_run_dir_names_cannot_escape_logs(tmp_path):
    logs = tmp_path / "logs"
    d = make_run_dir(None, "tes_rising", logs_root=logs, now_utc=START)
    assert d == logs / "20240102T030405Z-tes_rising" and d.is_dir()
    assert make_run_dir(None, "tes_rising", logs_root=logs, now_utc=START) == logs / "20240102T030405Z-tes_rising-2"
    for bad in ("..", "../x", "a/b", "a\\b", "/etc", ".hidden", "", "a\0b", "~root", "x" * 65, "a..b", "a b"):
        with pytest.raises(ConfigError, match="run folder"):
            make_run_dir(None, bad, logs_root=logs, now_utc=START)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["logs"]
    assert len(list(logs.iterdir())) == 2
    out = tmp_path / "mine" / "run1"
    assert make_run_dir(out, "../ignored", logs_root=logs) == out and out.is_dir()


def test_run_json_is_complete_and_atomic(tmp_path):
    write_run_json(tmp_path, experiment="demo", config={"a": {"b": 1}}, seed=3, start_time_utc=START, outcome="running")
    assert read_run_json(tmp_path)["outcome"] == "running"
    write_run_json(
        tmp_path,
        experiment="demo",
        config={"a": {"b": 1}},
        seed=3,
        start_time_utc=START,
        outcome="failed",
        reason="RuntimeError: x",
        extra={"loop": {"steps": 5}},
    )
    doc = read_run_json(tmp_path)
    assert doc["experiment"] == "demo" and doc["configuration"] == {"a": {"b": 1}} and doc["seed"] == 3
    assert doc["start_time_utc"] == "2024-01-02T03:04:05Z"
    assert (doc["outcome"], doc["reason"], doc["loop"]) == ("failed", "RuntimeError: x", {"steps": 5})
    assert set(doc["versions"]) == {"bench", "numpy", "scipy", "python-can", "cantools", "asammdf", "rerun-sdk", "python"}
    assert doc["versions"]["numpy"] == np.__version__
    assert [p.name for p in tmp_path.iterdir()] == ["run.json"]  # no temp file left
    with pytest.raises(ValueError):
        write_run_json(tmp_path, experiment="d", config={}, seed=1, start_time_utc=START, outcome="weird")
    assert package_versions()["python"] == ".".join(map(str, sys.version_info[:3]))


# A real process: realtime loop + DaqLogger + run.json, as `bench run` wires them.
SCRIPT = r"""
import math, sys, threading
from datetime import datetime, timezone
from pathlib import Path
from bench.daq import DaqLogger, LoggerParams, write_run_json
from bench.loop import RealTimeLoop, SinkRunner, Task, install_signal_handlers
from bench.sinks import RunInfo

run_dir, mode = Path(sys.argv[1]), sys.argv[2]
start = datetime(2024, 1, 2, 3, 4, 5, tzinfo=timezone.utc)
channels = ("engine.speed_rpm", "engine.map_kPa", "analyzer.co_pct", "loop.jitter_us", "loop.overruns")
config = {"experiment": {"name": "demo"}}

def step(t_s, dt_s):
    if mode == "fail" and t_s >= 0.3:
        raise RuntimeError("sensor exploded")
    return {"engine.speed_rpm": 2000.0 + t_s, "engine.map_kPa": 50.0, "analyzer.co_pct": math.floor(t_s)}

write_run_json(run_dir, experiment="demo", config=config, seed=7, start_time_utc=start, outcome="running")
runner = SinkRunner(DaqLogger(LoggerParams()), maxsize=1000)
runner.open(RunInfo(run_dir, "demo", 7, 0.001, 20.0, channels, config, {"start_time_utc": start}))
stop, result = threading.Event(), None
with install_signal_handlers(stop) as sig:  # kept through close: a late SIGTERM cannot cut the save
    try:
        result = RealTimeLoop(step, 0.001, "realtime", [Task("daq", 0.05, runner.put)], 120.0, stop).run()
    finally:
        outcome = result.outcome if result else "failed"
        reason = f"signal {sig.signal}" if sig.signal else (result.reason if result else "aborted")
        runner.close(outcome)
        write_run_json(run_dir, experiment="demo", config=config, seed=7, start_time_utc=start,
                       outcome=outcome, reason=reason,
                       extra={"loop": result.as_dict() if result else None, "sinks": {"daq": runner.stats()}})
"""


def _spawn(run_dir: Path, mode: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, "-c", SCRIPT, str(run_dir), mode], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _check_files(run_dir: Path) -> int:
    header, rows = _read_csv(run_dir / "measurement.csv")
    assert header[0] == "time_s" and len(rows) > 0
    with MDF(run_dir / "measurement.mf4") as mdf:
        s = mdf.get("engine.speed_rpm")
        assert s.unit == "rpm" and len(s.samples) == len(rows)  # both files hold every logged row
        assert np.array_equal(s.timestamps, [float(r[0]) for r in rows])
    return len(rows)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_leaves_readable_files_and_interrupted_run_json(tmp_path, sig):
    proc = _spawn(tmp_path, "run")
    try:
        deadline = time.monotonic() + 60  # a guard against a hung test, not a timing check
        while time.monotonic() < deadline:
            p = tmp_path / "measurement.csv"
            if p.exists() and p.read_text().count("\n") >= 4:
                break
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.05)
        assert read_run_json(tmp_path)["outcome"] == "running"
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 0, err.decode()
    doc = read_run_json(tmp_path)
    assert doc["outcome"] == "interrupted" and doc["reason"] == f"signal {signal.Signals(sig).name}"
    n = _check_files(tmp_path)
    assert doc["loop"]["outcome"] == "interrupted"
    assert doc["sinks"]["daq"] == {"written": n, "dropped": 0, "error": None, "errors": []}
    assert not list(tmp_path.glob("*.tmp"))


def test_exception_in_step_leaves_readable_files_and_failed_run_json(tmp_path):
    proc = _spawn(tmp_path, "fail")
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err.decode()
    doc = read_run_json(tmp_path)
    assert doc["outcome"] == "failed" and doc["reason"] == "RuntimeError: sensor exploded"
    assert doc["loop"]["steps"] == 300
    assert _check_files(tmp_path) == 6  # 20 Hz over the 0.3 s before the failure
    assert json.loads((tmp_path / "run.json").read_text())["configuration"] == {"experiment": {"name": "demo"}}
