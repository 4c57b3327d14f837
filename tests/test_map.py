"""bench map: the engine-mapping experiment.

The round trip on a sub-grid of the shipped map's own grid (3 speeds x 3 MAP levels, short settle
and averaging windows): the produced map loads as engine.map_csv, and the bench with it reproduces
the shipped map's torque and air flow within 1 % at the grid points and 2 % between them
(scripts/map_roundtrip.py does the full grid). Failed points are rows, bad input a ConfigError."""

from __future__ import annotations

import csv
import json

import pytest

from bench.cli.__main__ import main as bench_main
from bench.config import ConfigError
from bench.engine.stationary_map import SHIPPED_MAP
from bench.sweep import Point, run_points
from bench.sweep import mapping as mp

QUICK = mp.Settle(window_s=1.0, average_s=1.0, max_s=10.0)


def shipped_rows() -> dict[tuple[float, float], dict[str, float]]:
    with open(SHIPPED_MAP, encoding="utf-8") as fh:
        rows = csv.DictReader(line for line in fh if not line.startswith("#"))
        return {(float(r["speed_rpm"]), float(r["map_kPa"])): {k: float(v) for k, v in r.items()} for r in rows}


@pytest.fixture(scope="module")
def mapped(tmp_path_factory):
    """The shipped engine mapped on 2000/2500/3000 rpm x 55/63/71 kPa (shipped grid points), with
    the motoring friction."""
    out = tmp_path_factory.mktemp("map")
    task = mp.MapTask(load="map", settle=QUICK, friction="motoring")
    res = mp.map_experiment(task, mp.plan_points(task, [2000, 2500, 3000], [55, 63, 71]), out, jobs=1)
    return task, res, out


def test_map_csv_is_the_loader_schema_and_matches_the_shipped_rows(mapped):
    task, res, out = mapped
    assert all(r["outcome"] == "completed" for r in res["rows"]), [r["reason"] for r in res["rows"]]
    text = (out / mp.MAP_CSV).read_text(encoding="utf-8").splitlines()
    assert text[0].startswith("# MEASURED by bench map")
    header = next(line for line in text if not line.startswith("#")).split(",")
    assert header == [*mp.MAP_COLUMNS, "friction_Nm"]
    m, _ = mp.engine_map([f"engine.map_csv={out / mp.MAP_CSV}"])  # loads as engine.map_csv does
    assert len(m.speed_rpm) == 9
    ref = shipped_rows()
    for i in range(9):
        r = ref[(m.speed_rpm[i], round(float(m.map_kPa[i]), 0))]
        assert m.torque_Nm[i] == pytest.approx(r["torque_Nm"], rel=0.005)
        assert m.air_flow_gps[i] == pytest.approx(r["air_flow_gps"], rel=0.001)
        assert m.friction_Nm[i] == pytest.approx(r["friction_Nm"], rel=0.005)  # motoring = friction + pumping
        assert m.nox_ppm[i] == pytest.approx(r["nox_ppm"], rel=0.02)
        assert m.co_pct[i] == pytest.approx(r["co_pct"], rel=0.02)
    results = list(csv.DictReader(line for line in (out / mp.RESULTS_CSV).open() if not line.startswith("#")))
    for col in ("settle_time_s", "lambda_cycles", "fuel_flow_gps", "lambda", "hc_ppm", "o2_pct", "co2_pct",
                "throttle_deg", "search_evaluations", "outcome", "reason"):
        assert col in results[0]
    assert float(results[0]["settle_time_s"]) >= QUICK.window_s
    assert (out / mp.MAP_PNG).stat().st_size > 10_000


def test_round_trip_within_1_percent_at_grid_points_and_2_between(mapped):
    task, res, out = mapped
    rt = mp.roundtrip(task, res["rows"], res["map_csv"])
    s = rt["summary"]
    assert s["table"]["n"] == 9 and s["grid"]["n"] == 9 and s["between"]["n"] == 16
    for kind, goal in (("table", 0.01), ("grid", 0.01), ("between", 0.02)):
        assert s[kind]["failed"] == 0
        assert s[kind]["torque_err"]["max"] <= goal, (kind, s[kind])
        assert s[kind]["air_err"]["max"] <= goal, (kind, s[kind])
    assert s["table"]["friction_err"]["max"] <= 0.005  # the motoring torque against the CSV's friction_Nm


def test_round_trip_sees_a_wrong_map(mapped, tmp_path):
    """The comparison is not blind: a map whose torque is 3 % high fails the 1 % goal."""
    task, res, out = mapped
    lines = (out / mp.MAP_CSV).read_text(encoding="utf-8").splitlines()
    rows = [ln for ln in lines if not ln.startswith("#")]
    head = rows[0].split(",")
    it = head.index("torque_Nm")
    bad = [rows[0]]
    for ln in rows[1:]:
        f = ln.split(",")
        f[it] = repr(float(f[it]) * 1.03)
        bad.append(",".join(f))
    path = tmp_path / "bad.csv"
    path.write_text("\n".join(bad) + "\n", encoding="utf-8")
    rt = mp.roundtrip(task, res["rows"], path, midpoints=False)
    assert rt["summary"]["grid"]["torque_err"]["max"] > 0.02


def test_throttle_grid_failed_points_are_rows_not_a_failed_map(tmp_path):
    """3000 rpm at 10 deg needs motoring (the eddy-current brake cannot): a failed row; the rest
    still make a map. A stall (ignition off from 0.5 s: the brake cannot hold it up) and a point
    that cannot settle are failed rows too."""
    task = mp.MapTask(load="throttle", settle=QUICK)
    res = mp.map_experiment(task, mp.plan_points(task, [1500, 3000], [10, 20, 30, 40]), tmp_path, jobs=1, plot=False)
    rows = res["rows"]
    bad = [r for r in rows if r["outcome"] == "failed"]
    assert [(r["speed_rpm"], r["throttle_deg"]) for r in bad] == [(3000.0, 10.0)]
    assert "motored" in bad[0]["reason"]
    assert res["map_csv"] is not None
    m, _ = mp.engine_map([f"engine.map_csv={res['map_csv']}"])
    assert len(m.speed_rpm) == 7
    tq = [r["torque_Nm"] for r in rows if r["speed_rpm"] == 1500.0]
    assert tq == sorted(tq)  # torque rises with the throttle

    stall = mp.MapTask(load="throttle", settle=QUICK, overrides=(
        "faults.misfire.enabled=true", "faults.misfire.fraction=1.0", "faults.misfire.start_s=0.5",
        "faults.misfire.duration_s=100.0"))
    row = run_points(stall, [Point(0, {"speed_rpm": 1500.0, "throttle_deg": 12.0})], jobs=1)[0]
    assert row["outcome"] == "failed" and row["reason"].startswith("Stalled:"), row["reason"]

    strict = mp.MapTask(load="throttle", settle=mp.Settle(window_s=1.0, max_s=2.0, lambda_abs=1e-9, average_s=1.0))
    row = run_points(strict, [Point(0, {"speed_rpm": 2000.0, "throttle_deg": 20.0})], jobs=1)[0]
    assert row["outcome"] == "failed" and row["reason"].startswith("NotSettled: not settled within 2 s"), row["reason"]
    assert "engine_lambda changed" in row["reason"]


def test_an_ideal_dyno_maps_what_needs_motoring():
    """With speed_control = ideal (a dyno that motors) the 3000 rpm / 10 deg point completes with the
    engine's negative torque (the brake has no load cell reading there: the shaft torque is used)."""
    task = mp.MapTask(load="throttle", settle=QUICK, overrides=("experiment.speed_control=ideal",))
    row = run_points(task, [Point(0, {"speed_rpm": 3000.0, "throttle_deg": 10.0})], jobs=1)[0]
    assert row["outcome"] == "completed", row["reason"]
    assert row["torque_Nm"] == pytest.approx(row["engine_torque_Nm"]) and -20.0 < row["torque_Nm"] < -12.0


def test_torque_search_reaches_the_target_or_names_the_range():
    task = mp.MapTask(load="torque", settle=QUICK)
    rows = run_points(task, mp.plan_points(task, [2000], [60.0, 300.0]), jobs=1)
    assert rows[0]["outcome"] == "completed"
    assert abs(rows[0]["measured_torque_Nm"] - 60.0) < 0.2
    assert rows[1]["outcome"] == "failed"
    assert "above what the open throttle (90 deg) gives at 2000 rpm" in rows[1]["reason"]


@pytest.mark.parametrize("argv, words", [
    (["--speeds-rpm", "7000", "--throttles-deg", "20"], ["7000", "700-6500 rpm"]),
    (["--speeds-rpm", "500", "--throttles-deg", "20"], ["500", "700-6500 rpm"]),
    (["--speeds-rpm", "2000", "--throttles-deg", "-5"], ["-5", "7-90 deg"]),
    (["--speeds-rpm", "--throttles-deg", "20"], ["--speeds-rpm: empty list", "700-6500"]),
    (["--speeds-rpm", "2000", "--throttles-deg"], ["--throttles-deg: empty list", "7-90"]),
    (["--speeds-rpm", "2000", "--maps-kPa", "120"], ["120", "ambient"]),
    (["--speeds-rpm", "2000", "2000", "--torques-Nm", "50"], ["listed twice"]),
    (["--speeds-rpm", "2000", "--torques-Nm", "50", "--set", "engine.nope=1"], ["engine.nope", "unknown key"]),
])
def test_bad_input_is_a_config_error_naming_what_is_allowed(argv, words, tmp_path, capsys):
    assert bench_main(["map", *argv, "--out", str(tmp_path), "--jobs", "1"]) == 2
    err = capsys.readouterr().err
    for w in words:
        assert w in err
    with pytest.raises(ConfigError):
        mp.Settle(window_s=0.0)


def test_cli_writes_the_files_and_resumes(tmp_path, capsys):
    out = tmp_path / "m"
    opts = ["--out", str(out), "--jobs", "1", "--settle-window-s", "1", "--average-s", "1", "--no-plot", "--quiet"]
    argv = ["map", "--speeds-rpm", "2000", "3000", "--throttles-deg", "16", "20", "25", *opts]
    assert bench_main(argv) == 0
    text = capsys.readouterr().out
    assert "6 of 6 points completed" in text and "--set engine.map_csv=" in text
    first = (out / mp.RESULTS_CSV).read_text()
    assert len((out / "rows.jsonl").read_text().splitlines()) == 6
    # --resume: nothing is run again (the rows come back as they were)
    assert bench_main([*argv, "--resume"]) == 0
    assert (out / mp.RESULTS_CSV).read_text() == first
    assert json.loads((out / mp.MAP_JSON).read_text())["task"]["load"] == "throttle"
    # another grid into the same folder with --resume: refused
    assert bench_main(["map", "--speeds-rpm", "2000", "--throttles-deg", "16", "20", "30", *opts, "--resume"]) == 2
    assert "different mapping" in capsys.readouterr().err


def test_two_jobs_give_the_rows_of_one_job(tmp_path, capsys):
    """The points are independent (each from the bench's steady start), so where they run does
    not change a digit of results.csv or map.csv."""
    files = {}
    for jobs in ("1", "2"):
        out = tmp_path / f"j{jobs}"
        assert bench_main(["map", "--speeds-rpm", "2000", "3000", "--throttles-deg", "16", "20", "25", "--out", str(out),
                           "--jobs", jobs, "--settle-window-s", "1", "--average-s", "1", "--no-plot", "--quiet"]) == 0
        files[jobs] = [(out / name).read_text() for name in (mp.RESULTS_CSV, "map.csv")]
    capsys.readouterr()
    assert files["1"] == files["2"]
    assert "exhaust_temperature_C" in files["1"][1].splitlines()[[not ln.startswith("#") for ln in
                                                                   files["1"][1].splitlines()].index(True)]


def test_sigterm_keeps_the_finished_points_and_resume_completes_the_map(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "m"
    args = [sys.executable, "-m", "bench.cli.__main__", "map", "--speeds-rpm", "1500", "2000", "2500", "3000", "--throttles-deg",
            "14", "18", "22", "--jobs", "1", "--settle-window-s", "1", "--average-s", "1", "--no-plot", "--out", str(out)]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    rows = out / "rows.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None and not (rows.is_file() and rows.read_text().count("\n") >= 2):
        time.sleep(0.02)
    assert proc.poll() is None, "the mapping ended before the signal"
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err  # 128 + SIGTERM (SPEC 15/17)
    kept = [ln for ln in rows.read_text().splitlines() if ln.strip()]
    assert 2 <= len(kept) < 12 and "--resume" in err
    res = subprocess.run([*args, "--resume", "--quiet"], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert "12 of 12 points completed" in res.stdout
    assert rows.read_text().splitlines()[:len(kept)] == kept  # the kept points were not run again
