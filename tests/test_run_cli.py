"""``bench run`` as a user runs it: run folder contents, determinism, interruption."""

from __future__ import annotations

import csv
import json
import signal
import subprocess
import sys
import time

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


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_realtime_run_interrupted_leaves_readable_files(tmp_path, sig):
    out = tmp_path / "rt"
    proc = subprocess.Popen([sys.executable, "-m", "bench.cli.__main__", "run", "stationary", "--speed", "realtime",
                             "--duration", "60", "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (out / "measurement.csv").exists():
        time.sleep(0.2)
    time.sleep(2.0)
    proc.send_signal(sig)
    proc.communicate(timeout=60)
    meta = json.loads((out / "run.json").read_text())
    assert meta["outcome"] == "interrupted"
    with MDF(out / "measurement.mf4") as mdf:
        n = len(mdf.get("engine.speed_rpm").samples)
    rows = sum(1 for _ in open(out / "measurement.csv")) - 1
    assert n > 10 and rows == n
