"""RerunSink / write_rrd: real .rrd files read back with rerun's own RrdReader; bench serve."""

from __future__ import annotations

import csv
import math
import socket
from pathlib import Path

import numpy as np
import pytest
import rerun as rr

from bench.config import ConfigError
from bench.rerun_sink import RerunSink, parse_mode, rrd_blueprint_views, write_rrd
from bench.review.logs import load_log
from bench.sinks import RunInfo, Sink

SIGNALS = ["engine.speed_rpm", "engine.map_kPa", "throttle.angle_deg", "dyno.engine_torque_calc_Nm",
           "lambda_meter.lambda", "analyzer.co_pct"]


def make_run_dir(tmp_path: Path, duration_s: float = 6.0, rate_Hz: float = 20.0) -> Path:
    """A run folder with measurement.csv (first column time_s; the 1 Hz analyser column is
    empty before its first reading, as the DAQ writes it)."""
    run = tmp_path / "20250101T000000Z-tes_rising"
    run.mkdir()
    t = np.arange(int(duration_s * rate_Hz)) / rate_Hz
    ph = 2 * np.pi * 0.5 * t
    cols = {
        "engine.speed_rpm": 2000 + 30 * np.sin(ph + 0.3),
        "engine.map_kPa": 60 + 25 * np.sin(ph),
        "throttle.angle_deg": 20 + 8 * np.sin(ph),
        "dyno.engine_torque_calc_Nm": 100 + 60 * np.sin(ph - 0.2),
        "lambda_meter.lambda": 1 + 0.04 * np.sin(3 * ph) + 1e-3 * np.arange(len(t)) / len(t),
        "analyzer.co_pct": np.where(t >= 1.0, 0.5 + 0.1 * np.floor(t), np.nan),
    }
    with open(run / "measurement.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time_s", *SIGNALS])
        for i, ti in enumerate(t):
            w.writerow([repr(float(ti))] + ["" if math.isnan(cols[s][i]) else repr(float(cols[s][i])) for s in SIGNALS])
    return run


def read_csv(path: Path) -> tuple[list[str], list[list[str]]]:
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], rows[1:]


def rrd_series(path: Path) -> dict[str, tuple[np.ndarray, list]]:
    """Every temporal entity of the first recording: (sim_time s, list of component values)."""
    out: dict[str, tuple[list, list]] = {}
    for ch in rr.chunk.RrdReader(str(path)).stream():
        if ch.is_static or "sim_time" not in ch.timeline_names:
            continue
        d = ch.to_record_batch().to_pydict()
        comp = next(k for k in d if k.endswith(":scalars") or k.endswith(":positions") or k.endswith(":text"))
        ts, vs = out.setdefault(ch.entity_path.lstrip("/"), ([], []))
        ts += [x.value * 1e-9 if hasattr(x, "value") else x / 1e9 for x in d["sim_time"]]
        vs += d[comp]
    res = {}
    for k, (ts, vs) in out.items():
        o = np.argsort(ts, kind="stable")
        res[k] = (np.asarray(ts)[o], [vs[i] for i in o])
    return res


def check_same_as_csv(rrd: Path, csv_path: Path) -> None:
    header, rows = read_csv(csv_path)
    series = rrd_series(rrd)
    for j, name in enumerate(header[1:], start=1):
        want_t = np.array([float(r[0]) for r in rows if r[j] != ""])
        want_v = np.array([float(r[j]) for r in rows if r[j] != ""])
        t, v = series[name.replace(".", "/")]
        assert len(t) == len(want_t), name
        np.testing.assert_allclose(t, want_t, rtol=0, atol=1e-9)  # ns time stamps
        assert np.array_equal(np.array([x[0] for x in v]), want_v), name  # bit-identical values


def test_sink_streams_the_same_values_as_measurement_csv(tmp_path):
    run_dir = make_run_dir(tmp_path)
    header, rows = read_csv(run_dir / "measurement.csv")
    sink = RerunSink("save", batch_s=0.5, min_wall_s=0.0)
    assert isinstance(sink, Sink) and sink.name == "rerun"
    info = RunInfo(run_dir=run_dir, experiment="tes_rising", seed=1, dt_s=1e-3, rate_Hz=20.0, channels=tuple(SIGNALS))
    sink.open(info)
    for r in rows:  # absent analyser cells are absent from the sample, as a 1 Hz channel is
        sink.write(float(r[0]), {n: float(x) for n, x in zip(header[1:], r[1:]) if x != ""})
    sink.close("completed")
    rrd = run_dir / "run.rrd"
    assert sink.status == f"saved {rrd}" and info.meta["rerun"] == sink.status
    assert sink.batches >= 10  # batched by ~0.5 s of simulated time, not one big send
    check_same_as_csv(rrd, run_dir / "measurement.csv")
    series = rrd_series(rrd)
    # the speed-torque loop of Fig. 6.1: points (speed, eq. 6.1 torque) at every sample
    t, pts = series["plots/speed_torque_loop"]
    spd = [float(r[1]) for r in rows]
    tq = [float(r[4]) for r in rows]
    assert np.array_equal(np.array(pts)[:, 0, :], np.c_[spd, tq].astype(np.float32))  # Vec2D is float32
    # lambda = 1 reference line spans the run
    t1, one = series["reference/lambda_one"]
    assert t1[0] == 0.0 and t1[-1] == pytest.approx(float(rows[-1][0])) and all(x == [1.0] for x in one)
    # the blueprint is in the file and lays out the panels of the signals the run has
    views = rrd_blueprint_views(rrd)
    assert "/lambda_meter/lambda" in views["lambda"]["contents"] and "/reference/lambda_one" in views["lambda"]["contents"]
    assert views["speed-torque loop (x rpm, y Nm)"]["class"] == "2D"
    assert "/engine/map_kPa" in views["manifold pressure"]["contents"]
    assert "/analyzer/co_pct" in views["gases %"]["contents"]
    assert "valve" not in views and "bag" not in views  # absent signals: absent views
    assert not any(k.startswith("valve") for k in series)
    reader = rr.chunk.RrdReader(str(rrd))
    assert reader.recordings()[0].recording_id == run_dir.name


def test_write_rrd_of_a_run_folder_matches_its_csv(tmp_path):
    run_dir = make_run_dir(tmp_path)
    log = load_log(run_dir)
    assert sorted(log.channels) == sorted(SIGNALS) and log.units["engine.map_kPa"] == "kPa"
    out = write_rrd(tmp_path / "review.rrd", log, recording_id="rev-1")
    check_same_as_csv(out, run_dir / "measurement.csv")
    assert rrd_blueprint_views(out)  # blueprint present
    both = write_rrd(tmp_path / "cmp.rrd", {"a": log, "b": log})
    s = rrd_series(both)
    assert "a/engine/speed_rpm" in s and "b/engine/speed_rpm" in s
    assert "/a/engine/speed_rpm" in rrd_blueprint_views(both)["speed"]["contents"]
    assert "/b/engine/speed_rpm" in rrd_blueprint_views(both)["speed"]["contents"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_unreachable_viewer_does_not_stop_the_run(tmp_path):
    url = f"rerun+http://127.0.0.1:{_free_port()}/proxy"  # nothing listens there
    run_dir = make_run_dir(tmp_path, duration_s=2.0)
    header, rows = read_csv(run_dir / "measurement.csv")
    sink = RerunSink(url)
    info = RunInfo(run_dir=run_dir, experiment="x", seed=0, dt_s=1e-3, rate_Hz=20.0, channels=tuple(SIGNALS))
    sink.open(info)
    assert sink.reachable is False and "viewer unreachable" in sink.status
    for r in rows:
        sink.write(float(r[0]), {n: float(x) for n, x in zip(header[1:], r[1:]) if x != ""})
    sink.close("completed")  # returns
    assert "viewer unreachable" in info.meta["rerun"]
    check_same_as_csv(run_dir / "run.rrd", run_dir / "measurement.csv")  # kept locally instead


def test_off_and_bad_modes(tmp_path):
    sink = RerunSink("off")
    sink.open(RunInfo(run_dir=tmp_path, experiment="x", seed=0, dt_s=1e-3, rate_Hz=20.0, channels=("engine.speed_rpm",)))
    sink.write(0.0, {"engine.speed_rpm": 1.0})
    sink.close("completed")
    assert not (tmp_path / "run.rrd").exists() and sink.status == "off"
    assert parse_mode("rerun+http://127.0.0.1:9876/proxy").startswith("rerun+http")
    for bad in ("sve", "http://127.0.0.1:9876/proxy", "rerun+http://:x/proxy"):
        with pytest.raises(ConfigError, match="--rerun"):
            RerunSink(bad)


def _listeners(port: int) -> list[str]:
    """Local addresses of LISTEN sockets on ``port`` from /proc/net/tcp{,6}."""
    found = []
    for f, width in (("/proc/net/tcp", 8), ("/proc/net/tcp6", 32)):
        try:
            lines = Path(f).read_text().splitlines()[1:]
        except FileNotFoundError:
            continue
        for ln in lines:
            parts = ln.split()
            addr, p = parts[1].split(":")
            if parts[3] == "0A" and int(p, 16) == port:
                if width == 8:
                    found.append(socket.inet_ntoa(bytes.fromhex(addr)[::-1]))
                else:
                    found.append("v6:" + addr)
    return found


def test_serve_binds_loopback_only_and_takes_a_live_run(tmp_path, monkeypatch):
    from bench.cli.serve import Server

    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.delenv("XDG_CONFIG_HOME", raising=False)
    port, web = _free_port(), _free_port()
    server = Server(port, web)
    try:
        assert _listeners(port) == ["127.0.0.1"] and _listeners(web) == ["127.0.0.1"]
        sink = RerunSink(server.url)
        sink.open(RunInfo(run_dir=None, experiment="live", seed=0, dt_s=1e-3, rate_Hz=20.0,
                          channels=("engine.speed_rpm",)))
        assert sink.reachable and sink.status == f"connected to {server.url}"
        for i in range(40):
            sink.write(i / 20, {"engine.speed_rpm": 2000.0 + i})
        sink.close("completed")
        assert not sink.errors
    finally:
        out = server.stop()
    assert server.proc.poll() is not None and _listeners(port) == []
    assert "127.0.0.1" in out
    assert list(home.iterdir()) == []  # analytics config kept out of the home folder


def test_sink_with_changing_signal_sets(tmp_path):
    """A 1 Hz channel present only in some samples: every entity gets exactly its samples, in time order."""
    sink = RerunSink("save", tmp_path / "x.rrd", batch_s=0.3, min_wall_s=0.0)
    sink.open(RunInfo(run_dir=None, experiment="x", seed=0, dt_s=1e-3, rate_Hz=20.0,
                      channels=("engine.speed_rpm",)))  # the analyser is not announced
    want_co = []
    for i in range(100):
        t = i / 20
        v = {"engine.speed_rpm": 1000.0 + i}
        if i % 20 == 0:
            v["analyzer.co_pct"] = 0.1 * i
            want_co.append((t, 0.1 * i))
        sink.write(t, v)
    sink.close("interrupted")
    s = rrd_series(tmp_path / "x.rrd")
    t, v = s["engine/speed_rpm"]
    assert np.allclose(t, np.arange(100) / 20, atol=1e-9) and [x[0] for x in v] == [1000.0 + i for i in range(100)]
    t, v = s["analyzer/co_pct"]
    assert np.allclose(t, [w[0] for w in want_co], atol=1e-9) and [x[0] for x in v] == [w[1] for w in want_co]
    assert "/analyzer/co_pct" in rrd_blueprint_views(tmp_path / "x.rrd")["gases %"]["contents"]  # laid out anyway
    texts = [x for x in s["run/events"][1]]
    assert texts[-1] == ["run ended: interrupted"]


def test_blocks_of_rows_give_the_recording_that_rows_one_by_one_give(tmp_path):
    """Fast mode hands the sink blocks of rows (``write_block``, an absent analyser value NaN):
    every entity holds exactly the CSV's values, the loop counters are 0, the blueprint is the
    one the same samples written one by one lay out."""
    run_dir = make_run_dir(tmp_path)
    header, rows = read_csv(run_dir / "measurement.csv")
    times = np.array([float(r[0]) for r in rows])
    table = np.array([[float(x) if x != "" else np.nan for x in r[1:]] for r in rows])
    info = dict(experiment="tes_rising", seed=1, dt_s=1e-3, rate_Hz=20.0, channels=tuple(SIGNALS))
    by_row = RerunSink("save", tmp_path / "rows.rrd", batch_s=0.5, min_wall_s=0.0)
    by_row.open(RunInfo(run_dir=None, **info))
    for r in rows:
        by_row.write(float(r[0]), {n: float(x) for n, x in zip(header[1:], r[1:]) if x != ""})
    by_row.close("completed")
    sink = RerunSink("save", run_dir / "run.rrd", batch_s=0.5, min_wall_s=0.0)
    sink.open(RunInfo(run_dir=run_dir, **info))
    for a in range(0, len(rows), 7):  # blocks that do not line up with the batches
        sink.write_block(times[a:a + 7], tuple(header[1:]), table[a:a + 7])
    sink.close("completed")
    assert sink.samples == len(rows) and sink.batches >= 8  # 0.5 s batches, rounded up to whole 0.35 s blocks
    check_same_as_csv(run_dir / "run.rrd", run_dir / "measurement.csv")
    series = rrd_series(run_dir / "run.rrd")
    for name in ("loop/jitter_us", "loop/overruns"):
        assert len(series[name][0]) == len(rows) and all(x == [0.0] for x in series[name][1])
    want = rrd_series(tmp_path / "rows.rrd")
    k = "plots/speed_torque_loop"
    assert np.array_equal(series[k][0], want[k][0]) and np.array_equal(np.array(series[k][1]), np.array(want[k][1]))
    t1, one = series["reference/lambda_one"]  # (its points fall at the batches' ends)
    assert t1[0] == 0.0 and t1[-1] == times[-1] and all(x == [1.0] for x in one)
    assert rrd_blueprint_views(run_dir / "run.rrd") == rrd_blueprint_views(tmp_path / "rows.rrd")
