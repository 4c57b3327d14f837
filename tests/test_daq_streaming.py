"""Streaming measurement files: flushed within a second, flat memory, write errors
cut back to the last whole state, value-to-text conversions, run.json heartbeat and run_status.

Real files on disk read back with asammdf; real processes for the PID checks.
"""

from __future__ import annotations

import csv
import io
import json
import os
import resource
import shutil
import socket
import subprocess
import sys
import threading
import time
import tracemalloc
from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np
import pytest
from asammdf import MDF

from bench.config import ConfigError
from bench.daq import DaqLogger, LoggerParams, read_run_json, write_run_json
from bench.daq import run_folder
from bench.daq.run_folder import heartbeat, run_status
from bench.daq import writers
from bench.daq.writers import Channel, CsvWriter, Layout, Mdf4Writer
from bench.loop import RealTimeLoop, SinkRunner, Task
from bench.sinks import RunInfo, SinkWriteError, is_write_error

START = datetime(2024, 1, 2, 3, 4, 5, tzinfo=timezone.utc)
N_LOG = 40  # logger channels of the synthetic layout


def _layout(n_log: int = N_LOG) -> Layout:
    return Layout(
        logger=tuple(Channel(f"c{i}", "-", f"channel {i}") for i in range(n_log)),
        analyzer=(Channel("analyzer.co_pct", "%", "CO"), Channel("analyzer.o2_pct", "%", "O2")),
        rate_Hz=1000.0, analyzer_rate_Hz=1.0, start_time_utc=START,
    )


def _rows(writer, k0: int, k1: int, n_log: int = N_LOG) -> None:
    for k in range(k0, k1):
        t = k / 1000
        if k % 1000 == 0:
            writer.write_analyzer(t, [0.1 * k, 0.2 * k])
        writer.write_logger(t, [t * (i + 1) + 0.1 for i in range(n_log)])


def _mdf_rows(path: Path) -> tuple[np.ndarray, np.ndarray]:
    with MDF(io.BytesIO(path.read_bytes())) as mdf:  # a snapshot: the writer may still be writing
        s = mdf.get("c1")
        return s.timestamps, s.samples


def test_mdf4_is_streamed_flush_by_flush_and_readable_in_between(tmp_path):
    w = Mdf4Writer(tmp_path / "m.mf4")
    w.open(_layout())
    t, _ = _mdf_rows(w.path)
    assert len(t) == 0  # a valid, empty measurement from the start
    _rows(w, 0, 1500)
    w.flush()
    size1 = w.path.stat().st_size
    t, v = _mdf_rows(w.path)
    assert len(t) == 1500 and t[-1] == 1.499 and v[10] == 0.01 * 2 + 0.1
    first = w.path.read_bytes()
    _rows(w, 1500, 3000)
    w.flush()
    second = w.path.read_bytes()
    t, v = _mdf_rows(w.path)
    assert len(t) == 3000 and np.array_equal(t, np.arange(3000) / 1000)
    # appended, not rewritten: only the counters in the header region changed, the records stay
    head = w._dt + 24
    assert second[head:size1] == first[head:size1] and len(second) > size1
    w.close("completed")
    with MDF(w.path) as mdf:
        assert len(mdf.get("c0").samples) == 3000
        assert list(mdf.get("analyzer.co_pct").timestamps) == [0.0, 1.0, 2.0]
        assert "outcome: completed" in mdf.file_history[-1].comment


def test_files_flush_within_a_second_of_wall_time_without_an_explicit_flush(tmp_path):
    lay = _layout(3)
    csv_w, mdf_w = CsvWriter(tmp_path / "m.csv"), Mdf4Writer(tmp_path / "m.mf4")
    for w in (csv_w, mdf_w):
        w.open(lay)
        _rows(w, 0, 10, 3)
    time.sleep(0.6)  # more than flush_s (0.5 s): the next tick() writes them out
    assert csv_w.tick() and mdf_w.tick()
    assert (tmp_path / "m.csv").read_text().count("\n") == 11
    assert len(_mdf_rows(tmp_path / "m.mf4")[0]) == 10


def test_memory_does_not_grow_with_the_number_of_rows(tmp_path):
    """200k rows x 41 channels (66 MB of float64) go through the writers in bounded buffers."""
    lay = _layout()
    peaks = []
    for n in (20_000, 200_000):
        ws = [CsvWriter(tmp_path / f"{n}.csv"), Mdf4Writer(tmp_path / f"{n}.mf4")]
        for w in ws:
            w.open(lay)
        row = [float(i) + 0.123456789 for i in range(N_LOG)]
        tracemalloc.start()
        for k in range(n):
            for w in ws:
                w.write_logger(k / 1000, row)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        for w in ws:
            w.close("completed")
        peaks.append(peak)
    with MDF(tmp_path / "200000.mf4") as mdf:
        assert len(mdf.get("c1").samples) == 200_000
    # bounded by the flush buffers (MAX_BUFFER_BYTES each, a few copies while flushing), not by
    # the 66 MB (CSV: ~150 MB) that went through
    assert peaks[1] < 6 * writers.MAX_BUFFER_BYTES and peaks[1] < 1.2 * peaks[0] + 2**20, peaks


def _fsize_child(limit: int, code: str) -> subprocess.CompletedProcess:
    def limit_fsize() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return subprocess.run([sys.executable, "-c", code], preexec_fn=limit_fsize, capture_output=True, text=True,
                          timeout=120, cwd=Path(__file__).resolve().parents[1])


WRITE_UNTIL_FULL = r"""
import sys
from datetime import datetime, timezone
from pathlib import Path
from bench.daq import writers
from bench.daq.writers import Channel, CsvWriter, Layout, Mdf4Writer
from bench.sinks import SinkWriteError
lay = Layout(logger=tuple(Channel(f"c{i}", "-", "") for i in range(40)), analyzer=(), rate_Hz=1000.0,
             analyzer_rate_Hz=1.0, start_time_utc=datetime(2024, 1, 2, tzinfo=timezone.utc))
w = {"csv": CsvWriter, "mf4": Mdf4Writer}[sys.argv[1]](Path(sys.argv[2]))
w.open(lay)
k = 0
try:
    while k < 10**6:
        w.write_logger(k / 1000, [k * 1.000001 + i for i in range(40)])
        k += 1
        if k % 997 == 0:
            w.flush()
    print("no error")
except SinkWriteError as e:
    print("ERROR", e.errno, e)
    w.close("failed")
    try:
        w.write_logger(0.0, [0.0] * 40)
    except SinkWriteError as e2:
        print("REFUSED", e2)
"""


@pytest.mark.parametrize("kind", ["csv", "mf4"])
def test_file_size_limit_cuts_back_to_the_last_whole_state(tmp_path, kind):
    """`ulimit -f`: the write error names the file and errno; the file ends on whole rows/records."""
    path = tmp_path / f"m.{kind}"
    out = _fsize_child(700_000, WRITE_UNTIL_FULL.replace("sys.argv[1]", repr(kind)).replace("sys.argv[2]", repr(str(path))))
    assert "ERROR 27" in out.stdout, out.stdout + out.stderr
    assert f"write error on {path}: [Errno 27] EFBIG" in out.stdout
    assert "REFUSED" in out.stdout
    assert path.stat().st_size <= 700_000
    if kind == "csv":
        text = path.read_text()
        assert text.endswith("\n")
        rows = list(csv.reader(io.StringIO(text)))
        assert len(rows) > 100 and all(len(r) == 41 for r in rows)
        assert [float(r[0]) for r in rows[1:]] == [k / 1000 for k in range(len(rows) - 1)]
    else:
        with MDF(path) as mdf:
            s = mdf.get("c5")
            assert len(s.samples) > 100 and np.array_equal(s.timestamps, np.arange(len(s.samples)) / 1000)
            assert s.samples[-1] == (len(s.samples) - 1) * 1.000001 + 5


def test_daq_logger_write_error_is_fatal_and_names_the_file(tmp_path):
    (tmp_path / "measurement.mf4").mkdir()  # the MDF4 cannot even be created: EISDIR
    logger = DaqLogger(LoggerParams())
    stop = threading.Event()
    runner = SinkRunner(logger, 100, stop_event=stop)
    runner.open(RunInfo(tmp_path, "demo", 1, 0.001, 20.0, ("engine.speed_rpm",), meta={"start_time_utc": START}))
    runner.put(0.0, {"engine.speed_rpm": 1.0})
    runner.close("interrupted")
    # a measurement file that cannot be written stops the run, at once
    assert stop.is_set() and runner.fatal == f"daq: write error on {tmp_path}/measurement.mf4: [Errno 21] EISDIR: Is a directory"
    assert runner.dropped == 1 and runner.written == 0
    assert (tmp_path / "measurement.csv").read_text().startswith("time_s,engine.speed_rpm\n")  # closed properly
    assert is_write_error(SinkWriteError("x", OSError(28, "No space left on device")))
    assert is_write_error(OSError(27, "File too large")) and not is_write_error(OSError(2, "No such file"))


def test_free_space_check_warns_before_the_run(tmp_path):
    info = RunInfo(tmp_path, "demo", 1, 0.001, 1000.0, ("engine.speed_rpm", "engine.map_kPa"),
                   config={"run": {"duration_s": 1e9}}, meta={"start_time_utc": START})
    logger = DaqLogger(LoggerParams())
    with pytest.warns(ResourceWarning, match=r"need about .* GB for 1e\+09 s at 1000 Hz, but .* free"):
        logger.open(info)
    assert logger.warnings
    logger.close("completed")
    small = RunInfo(tmp_path, "demo", 1, 0.001, 20.0, ("engine.speed_rpm",), config={"run": {"duration_s": 1.0}},
                    meta={"start_time_utc": START})
    import warnings as w

    with w.catch_warnings():
        w.simplefilter("error")
        logger.open(small)  # fits: no warning
    logger.close("completed")


def test_mdf4_value_to_text_conversions_and_header(tmp_path):
    channels = ("engine.speed_rpm", "brake.mode", "valve.command", "valve.trigger_armed", "engine.stalled",
                "ecu.fuel_cut", "bag.overfill", "can.watchdog_state", "can.control_owner", "analyzer.co_pct")
    values = {"engine.speed_rpm": 2000.0, "brake.mode": 1.0, "valve.command": 1.0, "valve.trigger_armed": 0.0,
              "engine.stalled": 0.0, "ecu.fuel_cut": 1.0, "bag.overfill": 0.0, "can.watchdog_state": 2.0,
              "can.control_owner": 1.0, "analyzer.co_pct": 0.5}
    logger = DaqLogger(LoggerParams())
    logger.open(RunInfo(tmp_path, "step_up", 1, 0.001, 20.0, channels, meta={"start_time_utc": START}))
    for k in range(3):
        logger.write(k * 0.05, dict(values, **{"brake.mode": float(k)}))
    logger.close("completed")
    with MDF(tmp_path / "measurement.mf4") as mdf:
        assert list(mdf.get("brake.mode").samples) == [b"excitation", b"speed", b"torque"]
        assert list(mdf.get("brake.mode", raw=True).samples) == [0.0, 1.0, 2.0]
        texts = {n: mdf.get(n).samples[0] for n in channels[2:-1]}
        assert texts == {"valve.command": b"open", "valve.trigger_armed": b"learning", "engine.stalled": b"running",
                         "ecu.fuel_cut": b"fuel cut", "bag.overfill": b"ok", "can.watchdog_state": b"tripped",
                         "can.control_owner": b"can"}
        conv = mdf.get("valve.command", raw=True).conversion
        assert conv is not None and conv.conversion_type == 7  # value to text (ASAM MDF4 CC type 7)
        assert mdf.get("engine.speed_rpm", raw=True).conversion is None
        assert mdf.header.project == "bench" and mdf.header.subject == "step_up"
        assert mdf.header.author and mdf.header.author == run_folder_user()
        assert mdf.header.start_time == START
    _, rows = list(csv.reader(open(tmp_path / "measurement.csv")))[0], list(csv.reader(open(tmp_path / "measurement.csv")))[1:]
    assert [r[2] for r in rows] == ["0.0", "1.0", "2.0"]  # the CSV keeps the numbers


def run_folder_user() -> str:
    import getpass

    return getpass.getuser()


def _running(tmp_path: Path, **process) -> Path:
    write_run_json(tmp_path, experiment="demo", config={}, seed=1, start_time_utc=START, outcome="running")
    doc = read_run_json(tmp_path)
    doc["process"].update(process)
    run_folder._RUNNING.pop(str(tmp_path.resolve()), None)  # as if another process had written it
    (tmp_path / "run.json").write_text(json.dumps(doc))
    return tmp_path


def test_run_json_names_the_process_and_gets_heartbeats(tmp_path):
    write_run_json(tmp_path, experiment="demo", config={}, seed=1, start_time_utc=START, outcome="running")
    doc = read_run_json(tmp_path)
    assert doc["process"]["pid"] == os.getpid() and doc["process"]["host"] == socket.gethostname()
    assert doc["process"]["start_ticks"] is not None
    first = doc["heartbeat_utc"]
    time.sleep(0.01)
    assert heartbeat(tmp_path, rows=5)
    doc = read_run_json(tmp_path)
    assert doc["heartbeat_utc"] > first and doc["heartbeat"] == {"rows": 5}
    assert (tmp_path / run_folder.RESERVE_NAME).stat().st_size == run_folder.RESERVE_BYTES
    assert run_status(tmp_path) == ("running", None)  # this process is alive
    write_run_json(tmp_path, experiment="demo", config={}, seed=1, start_time_utc=START, outcome="completed")
    assert not heartbeat(tmp_path, rows=6)  # the end is written: no more heartbeats
    assert read_run_json(tmp_path)["outcome"] == "completed"
    assert not (tmp_path / run_folder.RESERVE_NAME).exists()
    assert run_status(tmp_path) == ("completed", None)


def test_run_status_reports_a_dead_process_as_killed(tmp_path):
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    outcome, reason = run_status(_running(tmp_path, pid=proc.pid))
    assert outcome == "killed" and f"pid {proc.pid}" in reason and "last flush" in reason


def test_run_status_reused_pid_and_other_host(tmp_path):
    a, b, c = (tmp_path / n for n in "abc")
    for d in (a, b, c):
        d.mkdir()
    # our own PID with another start time: the PID was reused by another process
    assert run_status(_running(a, start_ticks=1))[0] == "killed"
    # a folder from another host: the heartbeat's age decides
    _running(b, host="elsewhere.invalid")
    assert run_status(b) == ("running", None)
    outcome, reason = run_status(b, now=datetime.now(timezone.utc) + timedelta(minutes=5))
    assert outcome == "killed" and "no heartbeat for more than 60 s" in reason and "elsewhere.invalid" in reason
    with pytest.raises(ConfigError, match="no run.json"):
        run_status(c)
    (c / "run.json").write_text("{not json")
    with pytest.raises(ConfigError, match="unreadable"):
        run_status(c)


def test_sink_runner_blocks_instead_of_dropping_in_fast_mode():
    got = []

    class Slow:
        name = "slow"

        def open(self, run):
            pass

        def write(self, t, v):
            time.sleep(0.001)
            got.append(t)

        def close(self, outcome):
            pass

    runner = SinkRunner(Slow(), maxsize=2, overflow="block")
    runner.open(RunInfo(None, "demo", 1, 0.001, 1000.0, ()))
    RealTimeLoop(lambda t, dt: {}, 0.001, "fast", [Task("s", 0.001, runner.put)], 0.2).run()
    runner.close("completed")
    assert runner.dropped == 0 and len(got) == 200 == runner.written


def test_review_reads_the_mdf4_enumerations_as_numbers(tmp_path):
    """Value-to-text channels come back as their numbers to `bench review` (same as the CSV)."""
    from bench.cli.__main__ import main
    from bench.review.logs import read_mdf_table

    assert main(["run", "step_up", "--duration", "1", "--out", str(tmp_path / "r")]) == 0
    table = read_mdf_table(tmp_path / "r" / "measurement.mf4").columns
    rows = list(csv.reader(open(tmp_path / "r" / "measurement.csv")))
    col = rows[0].index("brake.mode")
    assert list(table["brake.mode"]) == [float(r[col]) for r in rows[1:]]
    assert list(table["engine.stalled"]) == [0.0] * (len(rows) - 1)
