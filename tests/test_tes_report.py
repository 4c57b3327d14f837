"""``bench tes report`` on a synthetic TES run folder made with the real TES components."""

from __future__ import annotations

import argparse
import csv
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from test_tes_bag import make_gas

from bench.cli import tes as tes_cli
from bench.config import ConfigError
from bench.instruments.analyzer import GASES, Analyzer, dry_composition
from bench.daq.bag_json import write_bag_json
from bench.instruments.analyzer import AnalyzerParams
from bench.tes_valve import TesParams, TesSampler
from bench.review.tes_report import format_report, report

T_S = 5.0  # load cycle (0.2 Hz sine on the throttle)
DT = 5e-3
LOG_EVERY = 10  # 20 Hz


def loop_point(t: float) -> dict[str, float]:
    """A plausible TES loop at 2000 rpm (brake in speed control): MAP 30..80 kPa, torque 25..125 Nm,
    speed sagging as torque rises (anticlockwise loop, Fig. 6.1), λ rich on rising load (acceleration
    enrichment, thesis 6.6) and lean on falling load."""
    w = 2 * math.pi * t / T_S
    map_kPa = 55.0 + 25.0 * math.sin(w + 0.15)
    return {
        "engine.map_kPa": map_kPa,
        "dyno.engine_torque_calc_Nm": 75.0 + 50.0 * math.sin(w),
        "engine.speed_rpm": 2000.0 + 25.0 * math.cos(w),
        "engine.lambda": 1.0 - 0.07 * math.cos(w),
        "air_gps": 0.377 * map_kPa,  # η_v V_d n/2 ρ_man at 2000 rpm (eq. 5.4-5.5), T_man 300 K
    }


def make_run(run_dir: Path, edge: str = "rising", cycles: float = 6.0) -> dict:
    run_dir.mkdir(parents=True, exist_ok=True)
    p = TesParams(edge=edge, openings_per_bag=4)
    tes = TesSampler(p, cycle_period_s=T_S, phase_of=lambda t: (t / T_S) % 1.0)
    an = Analyzer(AnalyzerParams(), rng=1)

    def port(t: float) -> tuple[dict, object]:
        lp = loop_point(t)
        fuel_gps = lp["air_gps"] / (14.6 * lp["engine.lambda"])
        return lp, make_gas(lp["engine.lambda"], made_s=t, mass_flow_gps=lp["air_gps"] + fuel_gps)

    lp, gas = port(0.0)
    tes.reset(gas)
    an.reset(dry_composition(gas))
    names = ["engine.speed_rpm", "dyno.engine_torque_calc_Nm", "engine.map_kPa", "engine.lambda",
             "valve.command", "valve.position", "valve.trigger_level_kPa", "valve.trigger_armed", "bag.volume_l"]
    names += [f"analyzer.{g}" for g in GASES]
    rows = []
    for k in range(round(cycles * T_S / DT)):
        t1 = (k + 1) * DT
        lp, gas = port(t1)
        tes.step(k * DT, DT, lp["engine.map_kPa"], gas)
        an.step(k * DT, DT, dry_composition(gas))
        if (k + 1) % LOG_EVERY == 0:
            v = {**lp, **tes.outputs(), **an.outputs()}
            rows.append([t1] + [v.get(n, float("nan")) for n in names])
    with open(run_dir / "measurement.csv", "w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(["time_s"] + names)
        wr.writerows(rows)
    # stationary reference: the mean operating point held still, read by the analyser once settled
    still = make_gas(1.0, mass_flow_gps=0.377 * 55.0 * (1 + 1 / 14.6))
    ref = Analyzer(AnalyzerParams(), rng=2)
    ref.reset(dry_composition(still))
    for k in range(round(5.0 / DT)):
        ref.step(k * DT, DT, dry_composition(still))
    stationary = {g: ref.outputs()[f"analyzer.{g}"] for g in GASES}
    return write_bag_json(run_dir / "bag.json", tes, transient=an.analyze_bag(tes.bag), stationary=stationary)


def cli(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="bench")
    sub = parser.add_subparsers(dest="command")
    p = tes_cli.add_parser(sub)
    p.set_defaults(_main=tes_cli.main)
    return parser.parse_args(argv)


@pytest.fixture(scope="module")
def rising_run(tmp_path_factory) -> tuple[Path, dict]:
    d = tmp_path_factory.mktemp("run") / "20240101T000000Z-tes_rising"
    return d, make_run(d)


def test_bag_json_has_the_contract_fields(rising_run):
    d, bag = rising_run
    data = json.loads((d / "bag.json").read_text())
    assert data == bag
    assert data["edge"] == "rising"
    assert len(data["openings"]) == 4  # openings_per_bag
    for o in data["openings"]:
        assert o["close_s"] - o["open_s"] == pytest.approx(0.5)
        assert ((o["open_s"] / T_S) % 1.0) == pytest.approx(1.0 - 0.15 / (2 * math.pi), abs=0.01)  # MAP rises through 55
    for col in ("transient", "stationary"):
        assert set(data[col]) == {"co_pct", "co2_pct", "hc_ppm", "nox_ppm", "o2_pct"}
    parcels = data["provenance"]["parcels"]
    assert parcels and set(parcels[0]) == {"made_s", "entered_s", "moles", "lambda", "phase"}
    assert sum(q["moles"] for q in parcels) == pytest.approx(data["bag"]["dry_mol"], rel=1e-9)
    # the first gas of each opening was made one transport delay before the valve opened, i.e.
    # before the trigger; the last gas up to (open time - transport delay) after it
    prov, p = data["provenance"], TesParams()
    lag, res = prov["lag_trigger_to_made_s"], prov["residence_s"]
    assert lag["max"] > 0
    assert lag["max"] == pytest.approx(res["min"] - p.open_delay_s, abs=p.provenance_bin_s + 2 * DT)
    assert lag["min"] == pytest.approx(-(p.open_duration_s + p.close_delay_s - res["max"]), abs=p.provenance_bin_s + 2 * DT)
    # rich at the rising crossing: the bag holds more CO than the stationary λ = 1 point
    assert data["transient"]["co_pct"] > data["stationary"]["co_pct"]


def test_report_prints_the_table_and_writes_the_pngs(rising_run, capsys, tmp_path):
    d, bag = rising_run
    args = cli(["tes", "report", str(d), "--out", str(tmp_path / "plots")])
    assert args._main(args) == 0
    out = capsys.readouterr().out
    assert "increasing torque (edge: rising)" in out
    assert "Transient operation" in out and "Stationary operation" in out
    for row in ("CO [%]", "HC [ppm]", "NOx [ppm]", "O2 [%]", "CO2 [%]"):
        assert row in out
    co_line = next(line for line in out.splitlines() if line.startswith("CO [%]"))
    assert f"{bag['transient']['co_pct']:.2f}" in co_line and f"{bag['stationary']['co_pct']:.2f}" in co_line
    assert "where in the load cycle" in out and "left the cylinders" in out and "its opening's trigger" in out
    for name in ("tes_loop.png", "tes_valve.png", "tes_provenance.png"):
        f = tmp_path / "plots" / name
        assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f.stat().st_size > 10_000


def test_phase_histogram_points_at_the_trigger_phase(rising_run):
    _, bag = rising_run
    hist = np.array(bag["provenance"]["phase_histogram"])
    assert hist.sum() == pytest.approx(1.0)
    # the valve opens at phase ~0.976 (MAP leads torque by 0.15 rad) and stays open 0.5 s = 0.1 cycle;
    # the gas is a transport delay (~0.04 s) older: all of it was made within phase 0.9 .. 0.1
    nb = len(hist)
    near = hist[: nb // 10].sum() + hist[-(nb // 10):].sum()
    assert near == pytest.approx(1.0, abs=1e-9)
    assert hist[nb // 4 : 3 * nb // 4].sum() == 0.0  # nothing from the far side of the loop


def test_both_edges_mix_rich_and_lean_and_the_report_says_so(tmp_path, capsys):
    d = tmp_path / "both"
    bag = make_run(d, edge="both", cycles=4.0)
    lam = [q["lambda"] for q in bag["provenance"]["parcels"]]
    assert min(lam) < 1.0 < max(lam)
    assert bag["transient"]["co_pct"] > bag["stationary"]["co_pct"]
    assert bag["transient"]["o2_pct"] > bag["stationary"]["o2_pct"]
    text, files = report(d, plots=False)
    assert "holds CO and O2 above the stationary values at once" in text and files == []


def test_missing_files_give_a_clear_error(tmp_path):
    (tmp_path / "measurement.csv").write_text("time_s,engine.map_kPa\n0.0,50\n")
    with pytest.raises(ConfigError, match="bag.json: file not found"):
        report(tmp_path)


def test_report_wording_reads_naturally(rising_run):
    """The title on its own line, the trigger lag without a minus sign, phase 0 named."""
    _, bag = rising_run
    text = format_report(bag, title="TES bag, tes_rising")
    lines = text.splitlines()
    assert lines[0] == "TES bag, tes_rising" and lines[1] == ""
    assert "(edge: rising)TES" not in text and lines[2].endswith("(edge: rising)")
    lag = bag["provenance"]["lag_trigger_to_made_s"]
    assert lag["mean"] < 0 < lag["max"]  # on average made after the trigger, the earliest gas before it
    line = next(ln for ln in lines if "its opening's trigger" in ln)
    assert f"{-lag['mean']:.3f} s after its opening's trigger on average" in line
    assert f"earliest {lag['max']:.3f} s before, latest {-lag['min']:.3f} s after the trigger" in line
    assert not re.search(r"-\d", line), line  # no negative durations
    assert "transport lag" not in text and "made_s" not in text
    flat = " ".join(lines)
    assert "phase 0 = the start of the signal generator's period: for a sine, the throttle set point rising " \
           "through its offset" in flat
    assert "time from the exhaust port to the bag: mean" in text


# --- --reference thesis: the run's table beside the thesis's ----------------------------
from bench.review.tes_report import compare_with_reference, format_reference  # noqa: E402

# thesis Tables 6.1 (increasing torque) and 6.2 (decreasing load), typed from the thesis, section 6.6
TABLE_6_1 = {"co_pct": (2.25, 0.4), "hc_ppm": (1200, 1880), "nox_ppm": (2200, 3500), "o2_pct": (2.0, 0.88)}
TABLE_6_2 = {"co_pct": (3.3, 0.8), "hc_ppm": (1000, 720), "nox_ppm": (1400, 2500), "o2_pct": (1.0, 0.72)}


def _bag(edge: str, transient: dict, stationary: dict | None) -> dict:
    return {"edge": edge, "openings": [], "transient": {"co2_pct": 14.0, **transient},
            "stationary": None if stationary is None else {"co2_pct": 14.0, **stationary}}


def _by_gas(rows):
    return {r.gas: r for r in rows}


def test_reference_tables_are_the_thesis_numbers():
    for edge, table, number in (("rising", TABLE_6_1, "6.1"), ("falling", TABLE_6_2, "6.2")):
        ref, rows = compare_with_reference(_bag(edge, {g: 1.0 for g in table}, {g: 1.0 for g in table}))
        assert ref["table"] == number
        assert [r.gas for r in rows] == ["co_pct", "hc_ppm", "nox_ppm", "o2_pct"]  # the thesis's order
        assert {r.gas: (r.ref_transient, r.ref_stationary) for r in rows} == table


def test_comparison_of_known_numbers():
    # the thesis's own numbers: every ratio the same, every direction right
    _, rows = compare_with_reference(_bag("rising", {k: v[0] for k, v in TABLE_6_1.items()},
                                          {k: v[1] for k, v in TABLE_6_1.items()}))
    for r in rows:
        assert r.quotient == pytest.approx(1.0) and r.direction_agrees and r.within
    # bench numbers worked out by hand (stationary point of its own, 2x the thesis's):
    transient = {"co_pct": 2.25 * 1.5 * 2, "hc_ppm": 1200 / 1.6 * 2, "nox_ppm": 3500 * 2 * 1.1, "o2_pct": 0.0}
    stationary = {"co_pct": 0.4 * 2, "hc_ppm": 1880 * 2, "nox_ppm": 3500 * 2, "o2_pct": 0.88 * 2}
    r = _by_gas(compare_with_reference(_bag("rising", transient, stationary))[1])
    assert r["co_pct"].ratio == pytest.approx(5.625 * 1.5) and r["co_pct"].ref_ratio == pytest.approx(5.625)
    assert r["co_pct"].quotient == pytest.approx(1.5) and r["co_pct"].within  # the factor itself is within
    assert r["co_pct"].direction == "up" and r["co_pct"].direction_agrees
    assert r["hc_ppm"].quotient == pytest.approx(1 / 1.6) and not r["hc_ppm"].within  # beyond 1/1.5
    assert r["hc_ppm"].direction == "down" and r["hc_ppm"].direction_agrees
    # NOx up 10 % where the thesis has it down 37 %: wrong direction, quotient 1.1 / 0.629 = 1.75
    assert r["nox_ppm"].direction == "up" and r["nox_ppm"].ref_direction == "down"
    assert not r["nox_ppm"].direction_agrees and r["nox_ppm"].quotient == pytest.approx(1.1 / (2200 / 3500))
    assert not r["nox_ppm"].within
    assert r["o2_pct"].ratio == 0.0 and r["o2_pct"].direction == "down" and not r["o2_pct"].within
    text = format_reference(*compare_with_reference(_bag("rising", transient, stationary)))
    assert "thesis Table 6.1" in text
    assert "direction right for 2 of 4; ratio within a factor 1.5 of the thesis's for 1 of 4" in text
    nox = next(line for line in text.splitlines() if line.startswith("NOx"))
    assert nox.split()[-5:] == ["1.75", "up", "(thesis", "down)", "no"]


def test_comparison_edge_cases():
    # falling edge: Table 6.2; a stationary 0 gives an infinite ratio: direction right, not "within"
    tr = {"co_pct": 3.3, "hc_ppm": 1000.0, "nox_ppm": 1400.0, "o2_pct": 1.0}
    st = {"co_pct": 0.0, "hc_ppm": 720.0, "nox_ppm": 2500.0, "o2_pct": 0.72}
    table, rows = compare_with_reference(_bag("falling", tr, st))
    r = _by_gas(rows)
    assert table["table"] == "6.2"
    assert math.isinf(r["co_pct"].ratio) and r["co_pct"].direction_agrees and not r["co_pct"].within
    assert all(r[g].within and r[g].direction_agrees for g in ("hc_ppm", "nox_ppm", "o2_pct"))
    # equal values: "same", which no thesis entry is
    r = _by_gas(compare_with_reference(_bag("falling", {**tr, "hc_ppm": 720.0}, st))[1])
    assert r["hc_ppm"].direction == "same" and not r["hc_ppm"].direction_agrees
    # a missing transient value (an analyser gas not read): no ratio, nothing agrees
    r = _by_gas(compare_with_reference(_bag("falling", {**tr, "o2_pct": None}, st))[1])
    assert r["o2_pct"].direction == "?" and not r["o2_pct"].direction_agrees and not r["o2_pct"].within
    with pytest.raises(ConfigError, match="no stationary reference"):
        compare_with_reference(_bag("rising", tr, None))
    with pytest.raises(ConfigError, match="edge 'both', which no thesis table matches"):
        compare_with_reference(_bag("both", tr, st))
    with pytest.raises(ConfigError, match="--reference 'paper': unknown; choose thesis"):
        compare_with_reference(_bag("rising", tr, st), reference="paper")


def test_report_reference_on_a_both_edge_run_is_a_clear_error(tmp_path, capsys):
    from bench.cli.__main__ import main

    d = tmp_path / "both"
    make_run(d, edge="both", cycles=3.0)
    assert main(["tes", "report", str(d), "--no-plots", "--reference", "thesis"]) == 2
    err = capsys.readouterr().err
    assert "no thesis table matches" in err and "Traceback" not in err
    with pytest.raises(SystemExit) as exc:  # argparse: only the references there are
        main(["tes", "report", str(d), "--reference", "paper"])
    assert exc.value.code == 2


def test_report_reference_end_to_end_on_a_shipped_run(tmp_path, capsys):
    """bench run table_6_2, then bench tes report RUN --reference thesis: the run's numbers and the
    thesis's, with the ratios and the checks worked out here from bag.json."""
    from bench.cli.__main__ import main

    run = tmp_path / "t62"
    assert main(["run", "table_6_2", "--out", str(run), "--quiet"]) == 0
    capsys.readouterr()
    assert main(["tes", "report", str(run), "--reference", "thesis", "--out", str(tmp_path / "png")]) == 0
    out = capsys.readouterr().out
    assert ("Compared with thesis Table 6.2 (TES measurement: before the catalyst, decreasing load), "
            "run table_6_2") in out
    bag = json.loads((run / "bag.json").read_text())
    section = out.split("Compared with thesis")[1].splitlines()
    lines = {ln.split()[0]: ln for ln in section if ln[:2] in ("CO", "HC", "NO", "O2")}
    for gas, name, digits in (("co_pct", "CO", 2), ("hc_ppm", "HC", 0), ("nox_ppm", "NOx", 0), ("o2_pct", "O2", 2)):
        tr, st = bag["transient"][gas], bag["stationary"][gas]
        t_th, s_th = TABLE_6_2[gas]
        q = (tr / st) / (t_th / s_th)
        cells = lines[name].split()
        assert cells[2:4] == [f"{tr:.{digits}f}", f"{st:.{digits}f}"], lines[name]
        assert float(cells[4]) == pytest.approx(tr / st, abs=0.006)
        assert float(cells[7]) == pytest.approx(t_th / s_th, abs=0.006)
        assert float(cells[8]) == pytest.approx(q, abs=0.006)
        assert cells[-1] == ("yes" if 1 / 1.5 <= q <= 1.5 else "no")
        assert ("right" in lines[name]) == ((tr > st) == (t_th > s_th))
    assert (tmp_path / "png" / "tes_loop.png").is_file()


def test_cut_off_last_row_is_read_up_to_it_and_said(rising_run, tmp_path, capsys):
    """SPEC 8: a measurement.csv cut off mid-row (a killed run) stays readable: the complete rows,
    and a note that the last was cut (also where the cut leaves every cell: a bench row ends its line)."""
    import shutil

    from bench.cli.__main__ import main
    from bench.review.tes_report import load_measurement

    src, _ = rising_run
    d = tmp_path / "cut"
    shutil.copytree(src, d)
    whole = (src / "measurement.csv").read_text()
    n_rows = whole.count("\n") - 1
    for cut in (whole[:-9], whole[:-2]):  # cells missing; the last number cut short
        (d / "measurement.csv").write_text(cut)
        cols, note = load_measurement(d / "measurement.csv")
        assert len(cols["time_s"]) == n_rows - 1 and "its last row was cut off while it was written" in note
    assert main(["tes", "report", str(d), "--no-plots"]) == 0
    out = capsys.readouterr().out
    assert "note: measurement.csv: its last row was cut off" in out and "the complete rows before it are read" in out


@pytest.mark.parametrize("bag, says", [
    (b"\xff\xfe{}", "bag.json: not a text JSON file (byte b'\\xff' at offset 0 is not UTF-8)"),
    (None, "bag.json: is a folder, not the run's bag.json"),
    (b"[1, 2]", "bag.json: not a bag report (a JSON object"),
])
def test_unreadable_bag_json_is_named_not_blamed_on_out(bag, says, rising_run, tmp_path, capsys):
    import shutil

    from bench.cli.__main__ import main

    d = tmp_path / "run"
    shutil.copytree(rising_run[0], d)
    (d / "bag.json").unlink()
    if bag is None:
        (d / "bag.json").mkdir()
    else:
        (d / "bag.json").write_bytes(bag)
    assert main(["tes", "report", str(d), "--out", str(tmp_path / "png")]) == 2
    err = capsys.readouterr().err
    assert says in err and "--out" not in err and "Traceback" not in err
    assert not (tmp_path / "png").exists()


def test_a_bag_the_valve_never_filled_is_reported_empty(tmp_path, capsys):
    """A TES run too short for the valve to open: the report says the bag is empty and compares
    nothing with the thesis (not "direction right for 0 of 4")."""
    from bench.cli.__main__ import main

    run = tmp_path / "short"
    assert main(["run", "tes_rising", "--duration", "3", "--out", str(run), "--quiet", "--rerun", "off"]) == 0
    assert json.loads((run / "bag.json").read_text())["openings"] == []
    capsys.readouterr()
    assert main(["tes", "report", str(run), "--no-plots", "--reference", "thesis"]) == 0
    out = capsys.readouterr().out
    assert "the bag is empty: the valve never opened in this run (openings: 0)" in out
    assert "not compared with the thesis's table: the bag is empty" in out
    assert "direction right" not in out


def test_empty_phase_bins_are_one_line_each_run():
    from bench.review.tes_report import format_report

    hist = [0.25, 0.75] + [0.0] * 17 + [0.0]
    bag = {"edge": "rising", "transient": {}, "openings": [{"t_s": 1.0}], "bag": {},
           "provenance": {"phase_histogram": hist}}
    text = format_report(bag)
    rows = [ln for ln in text.splitlines() if ln.startswith("  0.") or ln.startswith("  1.")]
    assert rows[0].startswith("  0.00-0.05  25.0 %") and rows[1].startswith("  0.05-0.10  75.0 %")
    assert rows[2].startswith("  0.10-1.00   0.0 %") and len(rows) == 3
