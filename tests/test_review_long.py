"""Long logs: the CSV read in chunks gives what one read gives, the review's recording holds each
series' min/max buckets (its peaks kept), and a long fit says how far it is on stderr."""

from __future__ import annotations

import importlib
import re

import numpy as np
import pytest

from bench.params import load_params
from bench.rerun_sink import RRD_MAX_POINTS, read_rrd, write_rrd
from bench.review import column_map as cm
from bench.review import logs
from bench.review.logs import Log, load_log, read_csv_table
from bench.run_config import RunConfig
from bench.runner import run_experiment
from bench.validate.validation import ValidateOptions, run_validation

fit_mod = importlib.import_module("bench.validate.fit")  # (bench.validate exports the function fit)


def test_a_csv_read_in_chunks_is_the_csv_read_at_once(tmp_path, monkeypatch):
    rows = []
    for k in range(200):
        a = f"{k * 0.02:.2f}"
        b = "" if k % 17 == 0 else ("OVER" if k % 23 == 0 else f"{1000 + 3 * k}")
        c = f"{0.9 + 0.001 * k:.4f}"
        rows.append(f"{a},{b},{c}" if k % 31 else ",,")  # every 31st row empty (dropped)
    p = tmp_path / "l.csv"
    p.write_text("t,rpm,lam\n" + "\n".join(rows) + "\n9.99,12")  # the last row cut off
    whole = read_csv_table(p, cm.FileOptions())
    monkeypatch.setattr(logs, "CSV_CHUNK_ROWS", 7)
    chunked = read_csv_table(p, cm.FileOptions())
    assert list(chunked.columns) == list(whole.columns) == ["t", "rpm", "lam"]
    for k in whole.columns:
        np.testing.assert_array_equal(chunked.columns[k], whole.columns[k])
    assert set(chunked.text) == set(whole.text) == {"rpm"}
    np.testing.assert_array_equal(chunked.text["rpm"], whole.text["rpm"])
    assert chunked.example == whole.example == {"rpm": "OVER"}
    assert chunked.notes == whole.notes and "cut off" in whole.notes[0]
    # against the rows themselves: 200 rows less the 7 empty ones; rpm NaN where empty or text
    kept = [k for k in range(200) if k % 31]
    assert len(whole.columns["t"]) == len(kept)
    rpm = np.array([np.nan if k % 17 == 0 or k % 23 == 0 else 1000 + 3 * k for k in kept], float)
    np.testing.assert_array_equal(whole.columns["rpm"], rpm)


def test_the_recording_of_a_long_log_keeps_its_peaks(tmp_path):
    n = 3 * RRD_MAX_POINTS
    t = np.arange(n) * 0.01
    lam = 1.0 + 0.01 * np.sin(t)
    lam[123_457] = 1.6  # a lean spike
    lam[7] = 0.7
    speed = 2000 + 500 * np.sin(t / 30)
    log = Log("long", t, {"lambda_meter.lambda": lam, "engine.speed_rpm": speed})
    short = Log("short", t[:5000], {"lambda_meter.lambda": lam[:5000]})
    got = read_rrd(write_rrd(tmp_path / "long.rrd", log))
    tl, vl = got["bench/lambda_meter/lambda"] if "bench/lambda_meter/lambda" in got else next(
        v for k, v in got.items() if k.endswith("lambda_meter/lambda"))
    assert len(vl) <= RRD_MAX_POINTS + 2 < n
    assert vl.max() == 1.6 and vl.min() == 0.7 and tl[np.argmax(vl)] == pytest.approx(t[123_457])
    assert tl[0] == t[0] and tl[-1] == pytest.approx(t[-1])
    ts, vs = next(v for k, v in read_rrd(write_rrd(tmp_path / "short.rrd", short)).items()
                  if k.endswith("lambda_meter/lambda"))
    np.testing.assert_array_equal(vs, lam[:5000])  # a short log is sent whole


def test_a_long_fit_says_its_progress_on_stderr(tmp_path, monkeypatch, capsys):
    run = tmp_path / "run"
    run_experiment(load_params("tes_rising"), RunConfig(out=run, duration_s=12.0, rate_Hz=100.0))
    log = load_log(run)
    monkeypatch.setattr(fit_mod, "PROGRESS_MIN_SAMPLES", 0)  # this short log counts as long
    capsys.readouterr()
    v = run_validation(log, load_params("tes_rising"), ValidateOptions(), do_fit=True, fit_names=("tau_s", "x"))
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("validate: fitting")]
    assert lines, "no progress line"
    m = re.match(r"validate: fitting tau_s, x on (\d+) samples of .+: (\d+) model runs, RMSE ([0-9.e-]+), \d+ s$",
                 lines[0])
    assert m and int(m[2]) % fit_mod.PROGRESS_EVERY == 0 and 0 < int(m[1]) < len(log)
    assert v.fit is not None
