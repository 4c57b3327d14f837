"""``bench run`` audit (second round): --overwrite never destroys a live run or a user's files,
--quiet never hides an error or changes the exit code, clear errors instead of tracebacks, no
explicit value silently replaced, and warnings where a result must not be read as one."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from datetime import datetime, timezone

import pytest

from bench.cli.__main__ import main
from bench.daq import write_run_json
from test_run_cli import _limit_file_size, _realtime, _wait_for_row, small_tmpfs  # noqa: F401 (tests/ is on the path)

STEP = ["run", "step_up", "--duration", "0.5"]


def _bench(*args, cwd=None, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "bench.cli.__main__", *args], capture_output=True, text=True,
                          timeout=300, cwd=cwd, **kw)


def _meta(out) -> dict:
    return json.loads((out / "run.json").read_text())


# ---------------------------------------------------------------- 1. --overwrite

def test_overwrite_refuses_a_folder_whose_run_is_still_going(tmp_path, capsys):
    out = tmp_path / "live"
    out.mkdir()
    # run.json as a live run leaves it: outcome running, written by a process that is alive (this one)
    write_run_json(out, experiment="step_up", config={}, seed=1, start_time_utc=datetime.now(timezone.utc),
                   outcome="running")
    (out / "measurement.csv").write_text("time_s\n0\n")
    before = sorted(p.name for p in out.iterdir())
    assert main(STEP + ["--out", str(out), "--overwrite"]) == 2
    err = capsys.readouterr().err
    assert "still going" in err and f"pid {os.getpid()}" in err and "Traceback" not in err
    assert sorted(p.name for p in out.iterdir()) == before and _meta(out)["outcome"] == "running"
    write_run_json(out, experiment="step_up", config={}, seed=1, start_time_utc=datetime.now(timezone.utc),
                   outcome="completed")  # (ends the heartbeat record of this process)


def test_overwrite_refuses_to_remove_a_users_files(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(STEP + ["--out", str(out)]) == 0
    (out / "mynotes.txt").write_text("my notes")
    (out / "analysis").mkdir()
    (out / "analysis" / "plot.py").write_text("print(1)")
    first = _meta(out)["start_time_utc"]
    capsys.readouterr()
    assert main(STEP + ["--out", str(out), "--overwrite"]) == 2
    err = capsys.readouterr().err
    assert "analysis/" in err and "mynotes.txt" in err and "nothing was removed" in err
    assert (out / "mynotes.txt").read_text() == "my notes" and (out / "analysis" / "plot.py").is_file()
    assert _meta(out)["start_time_utc"] == first and (out / "measurement.mf4").is_file()
    # without them the earlier run is replaced
    (out / "mynotes.txt").unlink()
    (out / "analysis" / "plot.py").unlink()
    (out / "analysis").rmdir()
    assert main(STEP + ["--out", str(out), "--overwrite"]) == 0
    assert _meta(out)["start_time_utc"] != first or _meta(out)["outcome"] == "completed"


# ---------------------------------------------------------------- 2. --quiet

@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_quiet_keeps_the_signals_exit_code(tmp_path, sig):
    """On main --quiet mapped every interruption to 130."""
    out = tmp_path / "rt"
    proc = _realtime(out, "--quiet")
    _wait_for_row(proc, out, 0.5)
    proc.send_signal(sig)
    printed = proc.communicate(timeout=60)[0].decode()
    assert proc.returncode == 128 + int(sig), printed
    assert _meta(out)["reason"] == f"signal {signal.Signals(sig).name}"


def test_quiet_reports_a_failed_run_and_exits_1(tmp_path):
    """On main a --quiet run that failed (a write error) printed nothing and exited 0."""
    out = tmp_path / "full"
    proc = _bench("run", "stationary", "--duration", "60", "--out", str(out), "--quiet",
                  preexec_fn=_limit_file_size(100 * 1024))
    assert proc.returncode == 1, proc.stderr
    assert _meta(out)["outcome"] == "failed"
    assert "bench run: error:" in proc.stderr and "EFBIG" in proc.stderr and "Traceback" not in proc.stderr
    # the check before the run names the file-size limit, not a full disk
    assert "file-size limit (ulimit -f)" in proc.stderr and "when the file reaches that limit" in proc.stderr
    assert "disk is full" not in proc.stderr


# ---------------------------------------------------------------- 3. clear errors, not tracebacks

def test_an_unwritable_default_run_folder_is_a_clear_error(tmp_path):
    (tmp_path / "logs").write_text("not a folder")  # where bench run's default logs/ would go
    proc = _bench("run", "step_up", "--duration", "0.5", cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert "cannot create the run folder" in proc.stderr and "--out" in proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize("left_kib", [0, 40])
def test_a_full_disk_at_the_start_fails_cleanly(small_tmpfs, capsys, left_kib):
    """0 KiB: run.json could not be written (a traceback on main, the folder left holding the
    reserve); 40 KiB: no room for the reserve that keeps the end writable (on main the run went
    on and the end's write raised)."""
    with open(small_tmpfs / "filler", "wb") as fh:
        try:
            fh.write(b"\0" * (300 - left_kib) * 1024)
        except OSError:
            pass
    out = small_tmpfs / "run"
    assert main(STEP + ["--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "bench run: error: cannot write" in err and "No space left on device" in err
    assert not out.exists()  # nothing of the run that did not start is left


@pytest.mark.parametrize("args, words", [
    (["--dt", "1e-300"], "--dt 1e-300: must be at least 1e-06 s and at most 0.05 s"),
    (["--dt", "nan"], "--dt nan: must be at least"),
    (["--rate", "333"], r"--rate 333 Hz: .* 1/\(k\*dt\) Hz: 1000, 500, 333.333333333"),
    (["--duration", "1e300"], r"--duration 1e\+300: must be > 0 s and at most"),
    (["--out", ""], "--out '': an empty folder name"),
    (["--rate", "0.5"], "--rate 0.5 Hz: daq.rate_Hz=0.5 must be a whole multiple of analyzer_rate_Hz=1"),
    (["--speed", "1e-300"], "speed: '1e-300' is not allowed; .* from 0.001 to 1000"),
    (["--duration", "0.7", "--set", "experiment.duration_s=5"],  # (5 s: step_up's step at 2 s is in the run)
     "--duration 0.7 and --set experiment.duration_s=5 set the same parameter"),
    (["--rate", "10", "--set", "daq.rate_Hz=50"], "--rate 10 and --set daq.rate_Hz=50 set the same parameter"),
])
def test_bad_options_are_clear_errors_before_anything_is_written(tmp_path, capsys, args, words):
    import re

    out = tmp_path / "never"
    argv = ["run", "step_up", *args] + ([] if "--out" in args else ["--out", str(out)])
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert re.search(words, err), err
    assert not out.exists()


def test_an_option_conflicting_with_a_parameter_file_is_an_error(tmp_path, capsys):
    params = tmp_path / "p.toml"
    params.write_text("[experiment]\nduration_s = 7.0\n")  # (after step_up's step at 2 s)
    out = tmp_path / "never"
    assert main(STEP + ["--params", str(params), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"--duration 0.5 and --params {params} experiment.duration_s=7" in err
    assert not out.exists()


def test_rate_given_twice_with_the_same_value_is_fine(tmp_path):
    out = tmp_path / "run"
    assert main(STEP + ["--rate", "50", "--set", "daq.rate_Hz=50", "--out", str(out)]) == 0
    assert _meta(out)["configuration"]["daq"]["rate_Hz"] == 50


# (a corrupt --replay-calibration run.json: tests/test_xcp_calibration.py)


# ---------------------------------------------------------------- 6, 7. warnings

def test_a_run_beyond_the_maps_speed_range_says_so(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "step_up", "--set", "brake.mode=torque", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    (w,) = _meta(out)["warnings"]
    assert "speed range 700-6500 rpm" in w and "first at t = " in w and "extrapolated" in w
    assert w in printed


def test_a_tes_run_whose_valve_never_opens_warns_that_the_bag_is_empty(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "tes_rising", "--set", "engine.kind=diesel", "--duration", "10", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    (w,) = _meta(out)["warnings"]
    assert "bag is empty" in w and "never armed" in w and "tes.hysteresis_kPa" in w
    assert w in printed
