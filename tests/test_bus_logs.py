"""CAN bus logs decoded with a DBC: a BLF written by ``bench run --can virtual:...``, and the same
frames written as ASC and as an MDF4 bus log (ASAM CAN_DataFrame) by python-can's writers, are
reviewed with ``--dbc`` and give the values of the run's own measurement file, within the DBC's
resolution. Bad bus logs and DBCs: exit 2, a message naming file, format and cause."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from bench.cli.__main__ import main as bench_main
from bench.review.logs import load_log

DBC = Path(__import__("bench.can.dbc", fromlist=["x"]).__file__).with_name("bench.dbc")
#: bench signals of the bench's status frames checked against the measurement file
SIGNALS = ("engine.speed_rpm", "engine.map_kPa", "engine.torque_Nm", "engine.air_flow_gps", "engine.lambda",
           "ecu.lambda_sensor", "throttle.angle_deg")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("bus") / "run"
    r = subprocess.run([sys.executable, "-m", "bench.cli.__main__", "run", "stationary", "--can", "virtual:bench_bus_logs",
                        "--duration", "2", "--out", str(d), "--quiet", "--rerun", "off"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    frames = list(can.BLFReader(str(d / "can.blf")))
    for suffix in (".asc", ".mf4"):  # python-can picks the writer by the suffix
        with can.Logger(str(d / f"can{suffix}")) as w:
            for m in frames:
                w.on_message_received(m)
    return d


@pytest.mark.parametrize("name", ["can.blf", "can.asc", "can.mf4"])
def test_bus_log_gives_the_measurement_files_values(run_dir, name):
    meas = load_log(run_dir)  # measurement.csv of the same run
    bus = load_log(run_dir / name, dbc=DBC)
    assert bus.format in ("Vector BLF", "Vector ASC", "MDF4 CAN bus logging")
    db = cantools.database.load_file(str(DBC))
    params = __import__("json").loads((run_dir / "run.json").read_text())
    dt = float(params.get("dt_s", params.get("params", {}).get("dt", 0.001)) or 0.001)
    checked = 0
    for sig in SIGNALS:
        dbc_name = sig.replace(".", "_")
        msg = next(m for m in db.messages if any(s.name == dbc_name for s in m.signals))
        lsb = msg.get_signal_by_name(dbc_name).scale
        cycle_s = msg.cycle_time / 1000.0
        # the bus log's time starts at its first frame, sent at the first physics step (t = dt); a message
        # of cycle c goes out at the multiples of c: compare the measurement rows at those times
        rows = np.flatnonzero(np.isclose(np.mod(meas.time_s + 1e-9, cycle_s), 0.0, atol=1e-6) & (meas.time_s > 0))
        tb = meas.time_s[rows] - dt
        idx = np.searchsorted(bus.time_s, tb - 1e-6)
        assert np.allclose(bus.time_s[idx], tb, atol=1e-5), sig
        err = np.abs(bus.channels[sig][idx] - meas.channels[sig][rows])
        assert np.nanmax(err) <= lsb / 2 + 1e-9, (sig, np.nanmax(err), lsb)
        checked += len(rows)
    assert checked > 100


def test_bus_review_cli_writes_html(run_dir, tmp_path, capsys):
    rc = bench_main(["review", str(run_dir / "can.blf"), "--dbc", str(DBC), "--out", str(tmp_path / "r")])
    out = capsys.readouterr().out
    assert rc == 0 and "engine.speed_rpm" in out and (tmp_path / "r" / "review.html").is_file()


def _cli_error(argv, capsys) -> str:
    rc = bench_main(argv)
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err
    return err


def test_a_dbc_that_decodes_no_frame(run_dir, tmp_path, capsys):
    other = tmp_path / "other.dbc"
    other.write_text('VERSION ""\n\nBU_: a\n\nBO_ 1000 other: 8 a\n SG_ x : 0|8@1+ (1,0) [0|255] "" a\n')
    for name in ("can.blf", "can.asc", "can.mf4"):
        err = _cli_error(["review", str(run_dir / name), "--dbc", str(other), "--out", str(tmp_path / "o")], capsys)
        assert name in err and "decodes none of its" in err and "0x200" in err
        assert not (tmp_path / "o").exists()


def test_bus_log_without_dbc_and_a_bad_dbc(run_dir, tmp_path, capsys):
    err = _cli_error(["review", str(run_dir / "can.blf"), "--out", str(tmp_path / "o")], capsys)
    assert "Vector BLF" in err and "--dbc" in err
    bad = tmp_path / "bad.dbc"
    bad.write_text("this is not a DBC\n")
    err = _cli_error(["review", str(run_dir / "can.blf"), "--dbc", str(bad), "--out", str(tmp_path / "o")], capsys)
    assert "bad.dbc" in err and "not a readable DBC" in err
    err = _cli_error(["review", str(run_dir / "measurement.csv"), "--dbc", str(DBC), "--out", str(tmp_path / "o")], capsys)
    assert "not one" in err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("name", ["can.blf", "can.mf4"])
def test_truncated_bus_log(run_dir, tmp_path, capsys, name):
    data = (run_dir / name).read_bytes()
    p = tmp_path / name
    p.write_bytes(data[: len(data) // 3])
    err = _cli_error(["review", str(p), "--dbc", str(DBC), "--out", str(tmp_path / "o")], capsys)
    assert name in err and ("BLF" in err or "MDF" in err)
    assert not (tmp_path / "o").exists()
