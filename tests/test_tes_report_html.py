"""The HTML page of ``bench tes report``: one self-contained file whose embedded data are the run
folder's own (the bag table from bag.json, the loop from measurement.csv, the openings where the
valve opened), parsed here."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
from test_review_html import _Scripts, plotly_traces, values
from test_tes_report import cli, make_run

from bench.review.html import MAX_POINTS, loop_indices
from bench.review.tes_report import THESIS_TABLES, report


def _page(path):
    html = path.read_text(encoding="utf-8")
    p = _Scripts()
    p.feed(html)
    data = json.loads(next(s for a, s in p.scripts if a.get("id") == "bench-data"))
    return html, p, data


def _measurement(run):
    with open(run / "measurement.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    return {k: np.array([float(r[i]) for r in rows[1:]]) for i, k in enumerate(rows[0])}


def test_the_page_holds_the_bag_the_loop_and_the_openings(tmp_path, capsys):
    run = tmp_path / "20240101T000000Z-tes_rising"
    bag = make_run(run)
    args = cli(["tes", "report", str(run), "--out", str(tmp_path / "out")])
    assert args._main(args) == 0
    assert f"wrote {tmp_path / 'out' / 'tes_report.html'}" in capsys.readouterr().out
    html, p, data = _page(tmp_path / "out" / "tes_report.html")
    assert not any("src" in a for a, _ in p.scripts) and "Plotly" in html  # plotly inlined, nothing loaded
    assert data["kind"] == "tes_report" and data["bag"] == json.loads((run / "bag.json").read_text())
    table = {row[0]: row[1:] for row in data["table"]}
    assert table["CO [%]"] == [bag["transient"]["co_pct"], bag["stationary"]["co_pct"]]
    assert table["NOx [ppm]"] == [bag["transient"]["nox_ppm"], bag["stationary"]["nox_ppm"]]
    assert data["reference"] is None and "Compared with thesis" not in html
    m = _measurement(run)
    loop = data["loop"]
    assert loop["rows"] == len(m["time_s"]) <= MAX_POINTS  # a short run: every row plotted
    assert loop["torque_Nm"] == m["dyno.engine_torque_calc_Nm"].tolist()
    assert loop["map_kPa"] == m["engine.map_kPa"].tolist()
    assert loop["valve_open"] == (m["valve.position"] > 0.5).tolist()
    assert sum(loop["valve_open"]) > 0
    # each opening sits on the loop where MAP rose through the trigger level (55 kPa, rising edge)
    assert len(data["openings"]) == len(bag["openings"]) == 4
    for o, b in zip(data["openings"], bag["openings"], strict=True):
        assert o["open_s"] == b["open_s"]
        assert o["map_kPa"] == pytest.approx(np.interp(b["open_s"], m["time_s"], m["engine.map_kPa"]))
        assert o["map_kPa"] == pytest.approx(55.0, abs=1.0)
        # torque there: 75 + 50 sin(w) with MAP = 55 + 25 sin(w + 0.15) = 55, i.e. w = -0.15
        assert o["torque_Nm"] == pytest.approx(75.0 + 50.0 * math.sin(-0.15), abs=2.0)
    traces = {t["name"]: t for t in plotly_traces(html)}
    assert set(traces) == {"load cycle", "valve open", "valve opens (trigger)"}
    assert values(traces["load cycle"]["x"]).tolist() == loop["torque_Nm"]
    assert values(traces["valve opens (trigger)"]["y"]).tolist() == [o["map_kPa"] for o in data["openings"]]
    meta = data["metadata"]
    assert meta["edge"] == "rising" and meta["openings"] == 4 and meta["measurement rows"] == len(m["time_s"])


def test_the_page_sets_the_thesis_table_beside_the_run(tmp_path):
    run = tmp_path / "r"
    bag = make_run(run)
    _, files = report(run, reference="thesis")
    assert run / "tes_report.html" in files
    html, _, data = _page(run / "tes_report.html")
    ref = data["reference"]
    assert ref["title"].startswith("Compared with thesis Table 6.1") and "Compared with thesis Table 6.1" in html
    rows = {r[0]: dict(zip(ref["header"], r, strict=True)) for r in ref["rows"]}
    assert set(rows) == {"CO [%]", "HC [ppm]", "NOx [ppm]", "O2 [%]"}
    co = rows["CO [%]"]
    t_th, s_th = THESIS_TABLES["rising"]["values"]["co_pct"]
    tr, st = bag["transient"]["co_pct"], bag["stationary"]["co_pct"]
    assert (co["bench transient"], co["bench stationary"]) == (tr, st)
    assert co["bench ratio"] == pytest.approx(tr / st) and co["thesis ratio"] == pytest.approx(t_th / s_th)
    assert co["bench/thesis"] == pytest.approx((tr / st) / (t_th / s_th))
    assert co["within"] == ("yes" if 1 / 1.5 <= (tr / st) / (t_th / s_th) <= 1.5 else "no")


def test_no_plots_writes_no_page(tmp_path):
    run = tmp_path / "r"
    make_run(run, cycles=2.0)
    assert report(run, plots=False)[1] == []
    assert not (run / "tes_report.html").exists()


def test_a_long_loop_is_downsampled_with_its_peaks():
    n = 200_000
    t = np.arange(n) * 1e-3
    torque = 75 + 50 * np.sin(t)
    mp = 55 + 25 * np.sin(t + 0.15)
    torque[123_457] = 300.0  # one torque spike
    mp[7_777] = 5.0  # one MAP dip
    idx = loop_indices({"time_s": t, "dyno.engine_torque_calc_Nm": torque, "engine.map_kPa": mp})
    assert len(idx) <= MAX_POINTS + 4 and np.all(np.diff(idx) > 0)
    assert 123_457 in idx and 7_777 in idx and idx[0] == 0 and idx[-1] == n - 1
