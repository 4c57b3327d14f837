"""``bench run`` as a user runs it: run folder contents, determinism, interruption."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from asammdf import MDF

from bench.cli.__main__ import main


def _csv_columns(path):
    with open(path, newline="") as fh:
        return next(csv.reader(fh))


def test_run_writes_a_run_folder_with_mdf4_csv_and_run_json(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "step_up", "--duration", "3", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "lambda excursion" in printed and "torque" in printed
    meta = json.loads((out / "run.json").read_text())
    assert meta["outcome"] == "completed" and meta["seed"] == 1
    assert meta["configuration"]["engine"]["wall_wetting"]["tau_s"] == 1.0
    cols = _csv_columns(out / "measurement.csv")
    assert cols[0] == "time_s" and "engine.lambda" in cols and "dyno.engine_torque_calc_Nm" in cols
    with MDF(out / "measurement.mf4") as mdf:
        sig = mdf.get("engine.map_kPa")
        assert sig.unit == "kPa" and len(sig.samples) == 61  # 3 s at 20 Hz plus the t = 0 sample


def test_two_fast_runs_with_the_same_seed_are_identical(tmp_path):
    for name in ("a", "b"):
        assert main(["run", "step_down", "--duration", "2", "--out", str(tmp_path / name),
                     "--set", "daq.noise=true"]) == 0
    assert (tmp_path / "a" / "measurement.csv").read_bytes() == (tmp_path / "b" / "measurement.csv").read_bytes()
    # the MDF4 data are identical; only its header's start time (the wall-clock start) differs
    with MDF(tmp_path / "a" / "measurement.mf4") as a, MDF(tmp_path / "b" / "measurement.mf4") as b:
        names = sorted(a.channels_db)
        assert names == sorted(b.channels_db)
        for name in names:
            if name.startswith("time") or name == "t":
                continue
            assert a.get(name).samples.tobytes() == b.get(name).samples.tobytes(), name


def test_bad_input_fails_before_anything_is_written(tmp_path, capsys):
    out = tmp_path / "never"
    assert main(["run", "step_up", "--set", "engine.wall_wetting.tau=0.5", "--out", str(out)]) == 2
    assert "engine.wall_wetting.tau_s" in capsys.readouterr().err
    assert not out.exists()


def _realtime(out, *extra, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "bench.cli.__main__", "run", "stationary", "--speed", "realtime",
                             "--duration", "60", "--out", str(out), *extra], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, **kw)


def _csv_last_time(path) -> float:
    """The last whole row's time stamp of a CSV being written (-1 before the first row)."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        return -1.0
    lines = text.split("\n")[1:-1]  # the header, and whatever follows the last newline, left out
    return float(lines[-1].split(",", 1)[0]) if lines else -1.0


def _wait_for_row(proc: subprocess.Popen, out, t_s: float) -> None:
    """Until the run's CSV has a row at ``t_s`` or later (the run is in its loop)."""
    deadline = time.monotonic() + 60  # guards against a hung test, not a timing check
    while time.monotonic() < deadline and _csv_last_time(out / "measurement.csv") < t_s:
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.1)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP])
def test_realtime_run_interrupted_leaves_readable_files(tmp_path, sig):
    out = tmp_path / "rt"
    proc = _realtime(out)
    _wait_for_row(proc, out, 2.0)
    proc.send_signal(sig)
    printed = proc.communicate(timeout=60)[0].decode()
    # the shell's convention: 128 + the signal's number (130 SIGINT, 143 SIGTERM, 129 SIGHUP)
    assert proc.returncode == 128 + int(sig), printed
    meta = json.loads((out / "run.json").read_text())
    name = signal.Signals(sig).name
    assert meta["outcome"] == "interrupted" and meta["reason"] == f"signal {name}"
    assert f"interrupted (signal {name})" in printed
    with MDF(out / "measurement.mf4") as mdf:
        n = len(mdf.get("engine.speed_rpm").samples)
    rows = sum(1 for _ in open(out / "measurement.csv")) - 1
    assert n > 10 and rows == n
    assert not (out / ".run.json.reserve").exists()


def test_sigkill_keeps_the_last_second_and_the_folder_reads_as_killed(tmp_path):
    from bench.daq.run_folder import run_status

    out = tmp_path / "rt"
    proc = _realtime(out)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and _csv_last_time(out / "measurement.csv") < 5.0:
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    seen = _csv_last_time(out / "measurement.csv")  # simulated time is at least this at the kill
    running = json.loads((out / "run.json").read_text())
    proc.kill()
    proc.communicate(timeout=60)
    assert running["process"]["pid"] == proc.pid and running["heartbeat_utc"] > running["start_time_utc"]
    # the MDF4 on disk is complete and holds the samples up to about a second before the kill
    with MDF(out / "measurement.mf4") as mdf:
        t = mdf.get("engine.speed_rpm").timestamps
    assert seen >= 5.0 and t[-1] >= seen - 1.0 and np.allclose(t, np.arange(len(t)) * 0.05, rtol=0, atol=1e-9)
    rows = list(csv.reader(open(out / "measurement.csv")))
    assert all(len(r) == len(rows[0]) for r in rows) and float(rows[-1][0]) >= seen
    # run.json still says "running" on disk; every reader asks run_status
    assert json.loads((out / "run.json").read_text())["outcome"] == "running"
    outcome, reason = run_status(out)
    assert outcome == "killed" and f"pid {proc.pid}" in reason


def _limit_file_size(limit: int):
    def set_limit() -> None:
        import resource

        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return set_limit


def _check_failed_run(out, proc_out: str, code: int, file_words: tuple[str, ...]):
    meta = json.loads((out / "run.json").read_text())
    assert code == 1, proc_out
    assert meta["outcome"] == "failed" and "write error on" in meta["reason"], meta["reason"]
    assert all(w in meta["reason"] for w in file_words), meta["reason"]
    assert "Traceback" not in proc_out and "failed (daq: write error on" in proc_out
    # what was written stays readable: whole CSV rows, an MDF4 asammdf reads, the same time base
    rows = list(csv.reader(open(out / "measurement.csv")))
    assert len(rows) > 2 and all(len(r) == len(rows[0]) for r in rows)
    with MDF(out / "measurement.mf4") as mdf:
        t = mdf.get("engine.speed_rpm", raw=True).timestamps
    csv_t = [float(r[0]) for r in rows[1:]]
    n = min(len(t), len(csv_t))
    assert n > 0 and np.array_equal(t[:n], csv_t[:n])
    assert meta["loop"]["sim_time_s"] < 600
    return meta


def test_file_size_limit_fails_the_run_with_whole_rows_and_exit_1(tmp_path):
    """`ulimit -f 1000` (1,024,000 bytes a file): on main this run reported completed, exit 0."""
    assert main(["run", "stationary", "--duration", "0.1", "--out", str(tmp_path / "warm")]) == 0  # compile cache
    out = tmp_path / "full"
    proc = subprocess.run([sys.executable, "-m", "bench.cli.__main__", "run", "stationary", "--duration", "600",
                           "--out", str(out)], capture_output=True, text=True, timeout=300,
                          preexec_fn=_limit_file_size(1000 * 1024))
    printed = proc.stdout + proc.stderr
    meta = _check_failed_run(out, printed, proc.returncode, ("[Errno 27] EFBIG",))
    # the CSV and the MF4 grow at nearly the same rate (1.02 against 0.98 bytes per CSV byte): either
    # may reach the limit first, and the error names the one that did
    assert "measurement.csv" in meta["reason"] or "measurement.mf4" in meta["reason"], meta["reason"]
    assert "file-size limit (ulimit -f)" in proc.stderr  # the check before the run warned
    for name in ("measurement.csv", "measurement.mf4"):
        assert (out / name).stat().st_size <= 1000 * 1024


@pytest.fixture
def small_tmpfs(tmp_path):
    """A 300 KB tmpfs (root only: skipped where it cannot be mounted)."""
    import shutil

    mnt = tmp_path / "tmpfs"
    mnt.mkdir()
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a tmpfs needs root")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=300k", "tmpfs", str(mnt)], capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.decode().strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def test_full_disk_fails_the_run_and_run_json_is_still_written(tmp_path, small_tmpfs):
    assert main(["run", "stationary", "--duration", "0.1", "--out", str(tmp_path / "warm")]) == 0
    out = small_tmpfs / "run"
    proc = subprocess.run([sys.executable, "-m", "bench.cli.__main__", "run", "stationary", "--duration", "600",
                           "--out", str(out)], capture_output=True, text=True, timeout=300)
    printed = proc.stdout + proc.stderr
    _check_failed_run(out, printed, proc.returncode, ("[Errno 28] ENOSPC",))
    assert "free" in proc.stderr  # the check before the run warned
