"""The three sweep commands (bench sweep grid, bench sweep border, bench map) behave alike on bad
input, on an --out that holds an earlier sweep, on signals and on a --scheduler that is not Dask:
refused before any point runs (exit 2, a clear message, no traceback), and 128 + the signal's
number when a signal stops them (SPEC 15/17)."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from bench.cli.__main__ import main

BENCH = [sys.executable, "-m", "bench.cli.__main__"]

# small, fast sweeps of each kind (each a few tenths of a second)
GRID = ["sweep", "grid", "step_up", "engine.wall_wetting.tau_s=0.5,1", "--duration-s", "0.5", "--metric",
        "lambda_max", "--jobs", "1", "--quiet"]
BORDER = ["sweep", "border", "--tau-s", "1.0", "--freq-Hz", "0.5", "1.0", "--periods", "2", "--settle-s", "0",
          "--jobs", "1", "--quiet"]
MAP = ["map", "--speeds-rpm", "2000", "--throttles-deg", "20", "--settle-window-s", "0.5", "--settle-max-s", "1",
       "--average-s", "0.5", "--jobs", "1", "--no-plot", "--quiet"]
KINDS = {"grid": (GRID, "sweep.json"), "border": (BORDER, "sweep.json"), "map": (MAP, "map.json")}


def _no_traceback(err: str) -> None:
    assert "Traceback" not in err, err


@pytest.mark.parametrize("kind", KINDS)
def test_an_earlier_sweep_is_not_overwritten_without_overwrite(kind, tmp_path, capsys):
    args, marker = KINDS[kind]
    out = tmp_path / kind
    assert main([*args, "--out", str(out)]) in (0, 1)  # (a map of one point writes no map.csv: 1)
    rows = (out / "rows.jsonl").read_text()
    first = (out / marker).read_text()
    capsys.readouterr()
    # the same --out again: refused, exit 2, nothing of the earlier sweep lost
    assert main([*args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "holds an earlier" in err and "--resume" in err and "--overwrite" in err, err
    assert (out / "rows.jsonl").read_text() == rows and (out / marker).read_text() == first
    # --resume and --overwrite together: which one?
    assert main([*args, "--out", str(out), "--resume", "--overwrite"]) == 2
    assert "give one of them" in capsys.readouterr().err
    # --resume goes on (nothing left to run: the same rows)
    assert main([*args, "--out", str(out), "--resume"]) in (0, 1)
    assert (out / "rows.jsonl").read_text() == rows
    # --overwrite replaces it: a new sweep, its rows written afresh
    (out / "stray.txt").write_text("of the earlier sweep")
    assert main([*args, "--out", str(out), "--overwrite"]) in (0, 1)
    assert not (out / "stray.txt").exists() and (out / "rows.jsonl").read_text().count("\n") == rows.count("\n")


@pytest.mark.parametrize("kind", KINDS)
def test_overwrite_and_resume_only_take_a_folder_of_that_kind(kind, tmp_path, capsys):
    args, marker = KINDS[kind]
    out = tmp_path / "other"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    for extra in ([], ["--overwrite"], ["--resume"]):
        assert main([*args, "--out", str(out), *extra]) == 2
        err = capsys.readouterr().err
        assert f"holds no" in err and marker in err, err
    assert (out / "notes.txt").read_text() == "mine" and sorted(p.name for p in out.iterdir()) == ["notes.txt"]


@pytest.mark.parametrize("kind", KINDS)
def test_an_out_that_cannot_be_made_is_a_clear_error(kind, tmp_path):
    args, _ = KINDS[kind]
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    res = subprocess.run([*BENCH, *args, "--out", str(blocker / "sweep")], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 2, res.stderr
    _no_traceback(res.stderr)
    assert f"--out {blocker / 'sweep'}: cannot create or write" in res.stderr


@pytest.fixture
def not_dask():
    """A service on loopback that is not a Dask scheduler (it answers every connection in HTTP)."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen()
    srv.settimeout(0.2)
    stop = threading.Event()

    def serve():
        while not stop.is_set():
            try:
                c, _ = srv.accept()
            except OSError:
                continue
            with c:
                c.sendall(b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n")
    t = threading.Thread(target=serve, daemon=True)
    t.start()
    yield f"tcp://127.0.0.1:{srv.getsockname()[1]}"
    stop.set()
    t.join()
    srv.close()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("kind", KINDS)
def test_a_scheduler_that_is_not_dask_is_a_clear_error(kind, tmp_path, not_dask):
    pytest.importorskip("distributed")
    args = list(KINDS[kind][0])
    del args[args.index("--jobs"):args.index("--jobs") + 2]  # (the cluster's workers run the points)
    for address, message in ((not_dask, "is not a Dask scheduler (it answered 'HTTP/1.1'"),
                             (f"tcp://127.0.0.1:{_free_port()}", "connection refused")):
        out = tmp_path / f"{kind}-{address.rsplit(':', 1)[1]}"
        res = subprocess.run([*BENCH, *args, "--scheduler", address, "--out", str(out)], capture_output=True,
                             text=True, timeout=120)
        assert res.returncode == 2, res.stderr
        _no_traceback(res.stderr)
        assert f"--scheduler {address}: " in res.stderr and message in res.stderr, res.stderr
        assert not out.exists()  # nothing ran: nothing left behind


LONG = {  # sweeps that are still running when the signal comes
    "grid": ["sweep", "grid", "step_up", "engine.wall_wetting.tau_s=0.25:1:8", "--duration-s", "60", "--metric",
             "lambda_max", "--jobs", "1", "--quiet"],
    "border": ["sweep", "border", "--tau-s", "1.0", "0.5", "--jobs", "2", "--quiet"],
    "map": ["map", "--speeds-rpm", "1500", "2000", "2500", "3000", "--throttles-deg", "14", "18", "22", "--jobs", "2",
            "--no-plot", "--quiet"],
}


@pytest.mark.parametrize("kind, sig", [("grid", signal.SIGHUP), ("border", signal.SIGTERM), ("map", signal.SIGHUP)])
def test_a_signal_stops_a_sweep_with_128_plus_its_number(kind, sig, tmp_path):
    out = tmp_path / kind
    marker = out / KINDS[kind][1]
    proc = subprocess.Popen([*BENCH, *LONG[kind], "--out", str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    while proc.poll() is None and not marker.is_file():  # (written once the points are about to run)
        time.sleep(0.02)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + sig, err  # 129 SIGHUP, 143 SIGTERM
    _no_traceback(err)
    assert "interrupted" in err


def test_a_grid_axis_and_a_set_of_the_same_key_clash(tmp_path, capsys):
    out = tmp_path / "g"
    assert main(["sweep", "grid", "sine_load", "experiment.frequency_Hz=0.1,0.2", "--set",
                 "experiment.frequency_Hz=0.3", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "axis experiment.frequency_Hz and --set experiment.frequency_Hz=0.3" in err
    assert not out.exists()


def test_a_grid_seed_without_samples_is_refused(tmp_path, capsys):
    assert main([*GRID, "--seed", "5", "--out", str(tmp_path / "g")]) == 2
    assert "--seed 5: only a Latin hypercube (--samples N) is random; a grid does not read it" in \
        capsys.readouterr().err
    assert not (tmp_path / "g").exists()


def test_what_a_sweep_sets_per_point_is_not_also_taken_from_a_params_file(tmp_path, capsys):
    params = tmp_path / "p.toml"
    params.write_text("[engine.wall_wetting]\ntau_s = 0.3\n")
    assert main([*GRID, "--params", str(params), "--out", str(tmp_path / "g")]) == 2
    assert f"axis engine.wall_wetting.tau_s and --params {params}: both set engine.wall_wetting.tau_s" in \
        capsys.readouterr().err
    assert main([*BORDER, "--params", str(params), "--out", str(tmp_path / "b")]) == 2
    assert f"--params {params}: sets engine.wall_wetting.tau_s, which a border sweep sets per point; use --tau-s" \
        in capsys.readouterr().err
    assert not (tmp_path / "g").exists() and not (tmp_path / "b").exists()


def test_failed_border_points_show_their_reasons(tmp_path, capsys):
    # ignition off (every cycle misfires): the engine stalls, each point is a failed row
    misfire = ["--set", "faults.misfire.enabled=true", "--set", "faults.misfire.fraction=1.0", "--set",
               "faults.misfire.start_s=0.0", "--set", "faults.misfire.duration_s=1000000.0"]
    assert main([*BORDER, *misfire, "--out", str(tmp_path / "b")]) == 0
    err = capsys.readouterr().err
    assert "2 point(s) failed (points.csv: outcome, reason):" in err
    assert "tau 1 s, 0.5 Hz: RuntimeError: the engine stalled at 0.5 Hz" in err, err


@pytest.mark.parametrize("key", ["experiment.speed_rpm=3000", "experiment.throttle_deg=30"])
def test_a_map_set_of_what_each_point_sets_is_refused(key, tmp_path, capsys):
    assert main([*MAP, "--set", key, "--out", str(tmp_path / "m")]) == 2
    err = capsys.readouterr().err
    assert f"--set {key}: the mapping sets {key.split('=')[0]} at every point" in err
    assert not (tmp_path / "m").exists()


@pytest.mark.parametrize("value, message", [
    ("abc", "expected a number, got 'abc' (allowed: (0, 50])"),
    ("nan", "expected a finite number, got nan"),
    ("-1", "-1.0 is outside the allowed range (0, 50]"),
])
def test_grid_axis_values_are_checked_before_any_point(value, message, tmp_path, capsys):
    out = tmp_path / "g"
    assert main(["sweep", "grid", "sine_load", f"experiment.frequency_Hz={value},0.2", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"axis experiment.frequency_Hz: {message}" in err, err
    assert not out.exists()
    # a range's ends too
    assert main(["sweep", "grid", "sine_load", "experiment.frequency_Hz=0:1:3", "--out", str(out)]) == 2
    assert "0.0 is outside the allowed range (0, 50]" in capsys.readouterr().err


def test_a_failed_grid_point_shows_its_reason(tmp_path, capsys):
    # throttle_deg = 20 fixes the throttle, so torque_Nm is moot at that point only: a failed row
    assert main(["sweep", "grid", "stationary", "experiment.throttle_deg=-1,20", "experiment.torque_Nm=50",
                 "--duration-s", "0.5", "--metric", "torque_final_Nm", "--jobs", "1", "--quiet",
                 "--out", str(tmp_path / "g")]) == 0
    lines = capsys.readouterr().out.splitlines()
    failed = [ln for ln in lines if "failed:" in ln and ln.lstrip().startswith("1 ")]
    assert failed and "experiment.torque_Nm (--set): this run never reads it" in failed[0]
    assert "ConfigError" not in failed[0]  # the user's words, not a Python class name


def test_map_table_headers_and_settle_option_errors(tmp_path, capsys):
    assert main(["map", "--speeds-rpm", "2000", "--torques-Nm", "50", "--settle-window-s", "0.5", "--settle-max-s",
                 "1", "--average-s", "0.5", "--jobs", "1", "--no-plot", "--quiet", "--out", str(tmp_path / "m")]) == 1
    header = next(ln for ln in capsys.readouterr().out.splitlines() if ln.lstrip().startswith("speed_rpm"))
    names = header.split()
    assert "target_torque_Nm" in names and len(names) == len(set(names)), header
    assert main([*MAP, "--settle-window-s", "0", "--out", str(tmp_path / "m0")]) == 2
    assert "--settle-window-s 0.0: must be a number > 0 s" in capsys.readouterr().err
    assert main([*MAP, "--settle-window-s", "2", "--settle-max-s", "1", "--out", str(tmp_path / "m1")]) == 2
    assert "--settle-max-s 1: must be at least --settle-window-s (2 s)" in capsys.readouterr().err


def test_map_roundtrip_help_states_the_loaders_air_axis():
    from bench.engine.stationary_map import N_AIR

    script = Path(__file__).resolve().parents[1] / "scripts" / "map_roundtrip.py"
    res = subprocess.run([sys.executable, str(script), "--help"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0
    assert f"air axis of {N_AIR} points" in res.stdout and "48-point" not in res.stdout
    assert "--overwrite" in res.stdout
