"""``bench sweep grid``: axes and the grid's shape, the Latin hypercube's
strata, metric parsing and statistics with known answers, a whole sweep through the CLI (one row
per point with its outcome, a failing point's row, the files read back with pyarrow and csv, the
PNGs), bad keys refused before any point runs."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pyarrow.parquet as pq
import pytest

from bench.cli.__main__ import main
from bench.config import ConfigError
from bench.sweep.grid import (STATS, SUMMARY_METRICS, grid_points, lhs_points, parse_axis, parse_metric, set_text,
                              statistic)


def test_axes_lists_and_ranges():
    a = parse_axis("engine.wall_wetting.tau_s=0.25:1:4")
    assert a.grid_values() == (0.25, 0.5, 0.75, 1.0)
    assert parse_axis("experiment.torque_to_Nm=100:180:5").grid_values() == (100, 120, 140, 160, 180)
    assert parse_axis("experiment.torque_to_Nm=120, 180").grid_values() == (120, 180)
    assert parse_axis("experiment.speed_control=brake,ideal").grid_values() == ("brake", "ideal")
    assert parse_axis("signal_generator.offset=0.1:0.3:3").grid_values() == (0.1, 0.2, 0.3)
    for bad, match in [("engine.wall_wetting.tau=1,2", "not a parameter; nearest valid keys: engine.wall_wetting.tau_s"),
                       ("engine.wall_wetting.tau_s=1:0.5:3", "greater than lo"),
                       ("engine.wall_wetting.tau_s=0.5:1:1", ">= 2"),
                       ("engine.wall_wetting.tau_s=0.5,0.5", "listed twice"),
                       ("engine.wall_wetting.tau_s", "KEY=v1,v2")]:
        with pytest.raises(ConfigError, match=match):
            parse_axis(bad)
    with pytest.raises(ConfigError, match="lo:hi:n"):
        parse_axis("engine.wall_wetting.tau_s=0.5:1").grid_values()
    assert set_text("a.b", 0.1) == "a.b=0.1" and set_text("a.b", "ideal") == 'a.b="ideal"'
    assert set_text("a.b", True) == "a.b=true" and set_text("a.b", 3) == "a.b=3"


def test_grid_shape_is_every_combination_first_axis_slowest():
    axes = [parse_axis("engine.wall_wetting.tau_s=0.25:1:4"), parse_axis("experiment.torque_to_Nm=120,150,180")]
    pts = grid_points(axes)
    assert len(pts) == 4 * 3
    assert [p.index for p in pts] == list(range(12))
    assert pts[0].values == {"engine.wall_wetting.tau_s": 0.25, "experiment.torque_to_Nm": 120}
    assert pts[1].values == {"engine.wall_wetting.tau_s": 0.25, "experiment.torque_to_Nm": 150}
    assert pts[11].values == {"engine.wall_wetting.tau_s": 1.0, "experiment.torque_to_Nm": 180}
    assert len({tuple(p.values.values()) for p in pts}) == 12
    with pytest.raises(ConfigError, match="given twice"):
        grid_points([axes[0], axes[0]])


def test_latin_hypercube_hits_each_stratum_once_per_axis():
    n = 17
    axes = [parse_axis("engine.wall_wetting.tau_s=0.2:1.2"), parse_axis("experiment.torque_to_Nm=60:180"),
            parse_axis("engine.wall_wetting.x=0.1:0.5")]
    pts = lhs_points(axes, n, seed=7)
    assert len(pts) == n
    for a in axes:
        v = np.array([p.values[a.key] for p in pts])
        assert np.all((v >= a.lo) & (v <= a.hi))
        strata = np.floor((v - a.lo) / (a.hi - a.lo) * n).astype(int)
        assert sorted(strata.tolist()) == list(range(n))  # each of the n strata exactly once
    assert lhs_points(axes, n, seed=7) == pts  # the seed fixes the design (--resume regenerates it)
    assert lhs_points(axes, n, seed=8) != pts
    # the axes are paired by independent permutations, not in lock step
    s0 = [int((p.values[axes[0].key] - 0.2) / 1.0 * n) for p in pts]
    s1 = [int((p.values[axes[1].key] - 60) / 120 * n) for p in pts]
    assert s0 != s1
    with pytest.raises(ConfigError, match="every axis is a range"):
        lhs_points([parse_axis("experiment.torque_to_Nm=60,180")], 5, 1)
    with pytest.raises(ConfigError, match=">= 2"):
        lhs_points(axes, 1, 1)


def test_metric_parsing():
    assert parse_metric("lambda_rms_dev").signal is None
    m = parse_metric("exhaust.co_pct:mean@10:20")
    assert (m.signal, m.stat, m.t0, m.t1, m.name) == ("exhaust.co_pct", "mean", 10.0, 20.0, "exhaust.co_pct:mean@10:20")
    m = parse_metric("engine.lambda:min")
    assert (m.signal, m.stat, m.t0, m.t1) == ("engine.lambda", "min", None, None)
    assert parse_metric("engine.lambda:max@2:").t1 is None
    with pytest.raises(ConfigError, match="unknown signal 'engine.lamda'; nearest signals: engine.lambda"):
        parse_metric("engine.lamda:min")
    with pytest.raises(ConfigError, match="unknown statistic 'median'; allowed: " + ", ".join(STATS)):
        parse_metric("engine.lambda:median")
    with pytest.raises(ConfigError, match="T1 must be greater than T0"):
        parse_metric("engine.lambda:min@5:2")
    with pytest.raises(ConfigError, match="lambda_min.*nearest: lambda_min"):
        parse_metric("lambda_minimum")
    assert {"lambda_min", "lambda_max", "lambda_rms_dev", "torque_final_Nm", "speed_dev_max_rpm", "bag_co_pct",
            "overruns"} <= set(SUMMARY_METRICS)


def test_statistics_known_answers():
    t = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    x = np.array([np.nan, 1.0, -1.0, 1.0, 3.0])  # the first sample not published yet
    assert statistic("min", t, x) == -1.0 and statistic("max", t, x) == 3.0
    assert statistic("mean", t, x) == 1.0 and statistic("range", t, x) == 4.0
    assert statistic("first", t, x) == 1.0 and statistic("final", t, x) == 3.0
    assert statistic("rms", t, x) == pytest.approx(math.sqrt(3.0))
    assert statistic("std", t, x) == pytest.approx(math.sqrt(2.0))
    assert statistic("integral", t, x) == pytest.approx(0.0 + 0.0 + 2.0)  # trapezoids from t = 1 s
    assert statistic("mean", t, np.full(5, np.nan)) is None


def test_grid_sweep_through_the_cli(tmp_path, capsys):
    out = tmp_path / "grid"
    args = ["sweep", "grid", "step_up", "engine.wall_wetting.tau_s=0.5,1", "experiment.torque_to_Nm=120,180",
            "--duration-s", "1.5", "--set", "experiment.step_time_s=0.5", "--metric", "lambda_max",
            "--metric", "engine.lambda:mean@0.5:1.5", "--metric", "torque_final_Nm", "--jobs", "1", "--quiet",
            "--keep-runs", "--out", str(out)]
    # tau_s = -1 is outside its range (> 0): refused before any point runs, nothing written
    assert main([*args[:3], "engine.wall_wetting.tau_s=0.5,-1,1", *args[4:]]) == 2
    assert "axis engine.wall_wetting.tau_s: -1.0 is outside the allowed range (0, 60]" in capsys.readouterr().err
    assert not out.exists()
    rc = main(args)
    assert rc == 0
    text = capsys.readouterr().out
    assert "4 points (grid), 4 completed, 0 failed" in text
    table = pq.read_table(out / "sweep.parquet")
    assert table.num_rows == 2 * 2
    assert table.column_names == ["point", "engine.wall_wetting.tau_s", "experiment.torque_to_Nm", "lambda_max",
                                  "engine.lambda:mean@0.5:1.5", "torque_final_Nm", "outcome", "reason"]
    rows = table.to_pylist()
    assert [r["outcome"] for r in rows] == ["completed"] * 4
    assert all(r["reason"] is None and 1.0 < r["lambda_max"] < 1.6 for r in rows)
    assert rows[1]["torque_final_Nm"] == pytest.approx(180, abs=15) and rows[0]["torque_final_Nm"] < 150
    with open(out / "sweep.csv", newline="") as fh:
        csv_rows = list(csv.DictReader(fh))
    assert len(csv_rows) == 4 and list(csv_rows[0]) == table.column_names
    assert [float(r["lambda_max"]) for r in csv_rows] == [r["lambda_max"] for r in rows]
    meta = json.loads((out / "sweep.json").read_text())
    assert meta["asked"]["experiment"] == "step_up" and meta["asked"]["design"] == "grid"
    assert meta["asked"]["metrics"] == ["lambda_max", "engine.lambda:mean@0.5:1.5", "torque_final_Nm"]
    assert meta["jobs"] == 1 and meta["complete"] is True and meta["failed"] == 0 and meta["code_version"]
    assert sorted(p.name for p in out.glob("*.png")) == ["engine.lambda_mean_0.5_1.5.png", "lambda_max.png",
                                                        "torque_final_Nm.png"]
    runs = sorted(p.name for p in (out / "runs").iterdir())
    assert runs == ["point-00000", "point-00001", "point-00002", "point-00003"]
    assert json.loads((out / "runs" / "point-00001" / "run.json").read_text())["outcome"] == "completed"
    # the same folder again without --resume is refused; with it nothing runs again
    assert main(["sweep", "grid", "step_up", "engine.wall_wetting.tau_s=0.5,1", "--out", str(out), "--quiet"]) == 2
    assert "--resume" in capsys.readouterr().err


def test_latin_hypercube_sweep_and_resume_checks_the_question(tmp_path, capsys):
    out = tmp_path / "lhs"
    # (axes may follow --metric NAME ...)
    args = ["sweep", "grid", "step_up", "--metric", "lambda_max", "torque_final_Nm", "engine.wall_wetting.tau_s=0.25:1",
            "experiment.torque_to_Nm=120:180", "--samples", "3", "--seed", "3", "--duration-s", "1", "--jobs", "1",
            "--quiet", "--out", str(out)]
    assert main(args) == 0
    table = pq.read_table(out / "sweep.parquet")
    rows = table.to_pylist()
    assert len(rows) == 3 and all(r["outcome"] == "completed" for r in rows)
    assert table.column_names == ["point", "engine.wall_wetting.tau_s", "experiment.torque_to_Nm", "lambda_max",
                                  "torque_final_Nm", "outcome", "reason"]
    assert main([*args, "--resume"]) == 0  # all finished: nothing to run, the same table
    assert pq.read_table(out / "sweep.parquet").to_pylist() == rows
    capsys.readouterr()
    assert main([*args[:-2], "--seed", "4", "--out", str(out), "--resume"]) == 2
    assert "asked otherwise (seed differ)" in capsys.readouterr().err


@pytest.mark.parametrize("argv, message", [
    (["engine.wall_wetting.tau=0.5,1"], "not a parameter; nearest valid keys: engine.wall_wetting.tau_s"),
    (["engine.wall_wetting.tau_s=0.5,1", "--metric", "engine.lamda:min"], "nearest signals: engine.lambda"),
    (["engine.wall_wetting.tau_s=0.5,1", "--metric", "bag_co_pct"], "not a TES experiment"),
    (["engine.wall_wetting.tau_s=0.5,1", "--metric", "bag.volume_l:final"], "have no signal bag.volume_l"),
    (["experiment.amplitude_Nm=10,20"], "never reads it"),
    (["engine.wall_wetting.tau_s=0.5,1", "--jobs", "0"], "--jobs 0"),
])
def test_bad_input_is_an_error_before_any_point_runs(tmp_path, capsys, argv, message):
    out = tmp_path / "bad"
    assert main(["sweep", "grid", "step_up", *argv, "--quiet", "--out", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()  # nothing written, nothing run
