"""Offline review: column maps, foreign logs (the real Megasquirt log), MDF4, summary, compare, CLI."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from bench.config import ConfigError
from bench.review import column_map as cm
from bench.review.logs import Log, load_log
from bench.review.summary import compare_logs, find_transients, lambda_excursions, summarize

MSQ = Path(__file__).parents[1] / ".." / "shared" / "data" / "msqdev_vw16v"
MSQ_LOG = MSQ / "rtdata-20110624.csv"
needs_msq = pytest.mark.skipif(not MSQ_LOG.is_file(), reason="../shared/data/msqdev_vw16v is absent")


def raw_columns(path: Path, *names: str) -> list[np.ndarray]:
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return [np.array([float(r[n]) for r in rows]) for n in names]


# ---------------------------------------------------------------- the Megasquirt log


@needs_msq
def test_megasquirt_log_converts_with_rows_and_units_intact():
    log = load_log(MSQ_LOG, "megasquirt")
    t, rpm, mp, tps, afr, pw = raw_columns(MSQ_LOG, "localtime", "rpm", "map", "tps", "afr1", "pulseWidth1")
    assert len(log) == 9408 == len(rpm)
    assert np.array_equal(log.time_s, t)
    assert np.array_equal(log.channels["engine.speed_rpm"], rpm)
    assert (log.channels["engine.speed_rpm"].min(), log.channels["engine.speed_rpm"].max()) == (668, 4695)
    assert 13 <= log.channels["engine.map_kPa"].min() < 14 and 93 <= log.channels["engine.map_kPa"].max() < 94
    np.testing.assert_allclose(log.channels["lambda_meter.lambda"], afr / 14.7, rtol=1e-15)  # AFR -> lambda
    assert np.array_equal(log.channels["throttle.position_pct"], tps)
    assert np.array_equal(log.channels["ecu.pulse_width_ms"], pw)
    assert log.units == {"engine.speed_rpm": "rpm", "engine.map_kPa": "kPa", "throttle.position_pct": "%",
                         "lambda_meter.lambda": "-", "ecu.pulse_width_ms": "ms", "ecu.ve_pct": "%",
                         "engine.manifold_temperature_K": "K"}
    mat = log.channels["engine.manifold_temperature_K"]  # the log's deg C + 273.15
    assert 37.0 + 273.15 < mat.min() and mat.max() < 52.0 + 273.15
    assert log.sample_rate_Hz == pytest.approx(50, rel=0.02)


@needs_msq
def test_megasquirt_review_finds_the_documented_tip_in(tmp_path):
    from bench.cli.review import run_review

    out, s = run_review(MSQ_LOG, "megasquirt", tmp_path / "rev")
    assert s["rows"] == 9408 and s["duration_s"] == pytest.approx(195, abs=0.5)
    assert s["channels"]["engine.speed_rpm"]["min"] == 668 and s["channels"]["engine.speed_rpm"]["unit"] == "rpm"
    # README: at t = 98.1-98.6 s tps 20 -> 61 %, MAP 44 -> 92 kPa, afr1 12.9 -> 14.6 (lean spike) -> 10.8
    tip = [d for d in s["transients"] if d["kind"] == "tip-in" and 97.5 < d["t_start_s"] < 98.5]
    assert len(tip) == 1
    d = tip[0]
    assert d["from"] < 25 and d["to"] > 58 and d["t_end_s"] < 99.2
    assert d["map_from_kPa"] < 50 and d["map_to_kPa"] > 85
    assert d["lambda"]["lean_peak"] > d["lambda"]["before"] + 0.05  # the lean spike
    assert d["lambda"]["rich_peak"] < d["lambda"]["before"]  # then richer than before
    assert any(x["kind"] == "tip-out" for x in s["transients"])
    assert {"review.rrd", "overview.png", "summary.json"} <= {p.name for p in out.iterdir()}
    assert json.loads((out / "summary.json").read_text())["rows"] == 9408


# ---------------------------------------------------------------- column maps and foreign CSVs


FOREIGN = """# exported by some logger
t_ms;engine speed;boost;lambda afr;load
ms;1/min;bar;AFR;%
0;800;0.5;14.7;10
20;810;0.6;13.23;12
40;820;0.7;16.17;14
"""


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def foreign_map(tmp_path: Path, extra: str = "", time: str = 'column = "t_ms"\nunit = "ms"') -> Path:
    return write(tmp_path / "m.toml", f"""
[file]
delimiter = ";"
skip_rows_after_header = 1
[time]
{time}
[channels."engine.speed_rpm"]
column = "engine speed"
[channels."engine.map_kPa"]
column = "boost"
unit = "bar"
[channels."lambda_meter.lambda"]
column = "lambda afr"
unit = "AFR"
afr_stoich = 14.7
[channels."throttle.position_pct"]
column = "load"
scale = 2.0
offset = -1.0
{extra}""")


def test_foreign_csv_through_a_map(tmp_path):
    log = load_log(write(tmp_path / "x.csv", FOREIGN), foreign_map(tmp_path))
    assert np.allclose(log.time_s, [0, 0.02, 0.04])
    assert np.allclose(log.channels["engine.map_kPa"], [50, 60, 70])  # bar -> kPa
    assert np.allclose(log.channels["lambda_meter.lambda"], [1.0, 0.9, 1.1])
    assert np.allclose(log.channels["throttle.position_pct"], [19, 23, 27])  # raw * scale + offset
    fixed = load_log(tmp_path / "x.csv", foreign_map(tmp_path, time="rate_Hz = 10.0"))
    assert np.allclose(fixed.time_s, [0, 0.1, 0.2])


def test_bad_maps_give_clear_errors(tmp_path):
    data = write(tmp_path / "x.csv", FOREIGN)
    bad = write(tmp_path / "bad.toml", "[file\ndelimiter = ';'")
    with pytest.raises(ConfigError, match=r"bad\.toml.*not valid TOML"):
        load_log(data, bad)
    typo = write(tmp_path / "typo.toml", '[file]\ndelimeter = ";"\n[time]\nrate_Hz = 1.0\n[channels."engine.speed_rpm"]\ncolumn = "x"\n')
    with pytest.raises(ConfigError, match=r"typo\.toml.*'file\.delimeter'.*nearest valid keys: file\.delimiter"):
        cm.load(typo)
    nocol = write(tmp_path / "nocol.toml", '[time]\nrate_Hz = 1.0\n[channels."engine.speed_rpm"]\nunit = "rpm"\n')
    with pytest.raises(ConfigError, match=r"nocol\.toml.*channels\.engine\.speed_rpm.*missing required key 'column'"):
        cm.load(nocol)
    sig = write(tmp_path / "sig.toml", '[time]\nrate_Hz = 1.0\n[channels."engine.sped_rpm"]\ncolumn = "x"\n')
    with pytest.raises(ConfigError, match=r"sig\.toml.*'engine\.sped_rpm'.*nearest valid: engine\.speed_rpm"):
        cm.load(sig)
    unit = write(tmp_path / "unit.toml", '[time]\nrate_Hz = 1.0\n[channels."engine.map_kPa"]\ncolumn = "x"\nunit = "furlong"\n')
    with pytest.raises(ConfigError, match=r"unit\.toml.*'furlong' cannot become 'kPa'; allowed: .*bar"):
        cm.load(unit)
    notime = write(tmp_path / "notime.toml", '[channels."engine.map_kPa"]\ncolumn = "x"\n')
    notime_map = cm.load(notime)  # (no [time]: an MDF4 log's own time base; a text log cannot do without)
    csv_log = tmp_path / "notime.csv"
    csv_log.write_text("x\n1\n2\n3\n")
    with pytest.raises(ConfigError, match=r"notime\.toml.*\[time\].*column.*rate_Hz.*no time base of its own"):
        load_log(csv_log, str(notime))
    assert notime_map.time.column == "" and notime_map.time.rate_Hz == 0
    missing = foreign_map(tmp_path, extra='[channels."ecu.pulse_width_ms"]\ncolumn = "pw1"\n')
    with pytest.raises(ConfigError) as e:
        load_log(data, missing)
    msg = str(e.value)
    assert "x.csv" in msg and "'pw1'" in msg and "m.toml" in msg and "engine speed, boost" in msg
    with pytest.raises(ConfigError, match="no shipped map.*megasquirt.*did you mean 'megasquirt'"):
        cm.resolve("megasquirtt")
    with pytest.raises(ConfigError, match="no 'time_s' column.*--map"):
        load_log(data)


def test_shipped_megasquirt_map_is_valid():
    m = cm.load("megasquirt")
    assert m.time.column == "localtime" and m.channels["lambda_meter.lambda"].afr_stoich == 14.7
    assert set(m.channels) == {"engine.speed_rpm", "engine.map_kPa", "throttle.position_pct",
                               "lambda_meter.lambda", "ecu.pulse_width_ms", "ecu.ve_pct", "engine.manifold_temperature_K"}


# ---------------------------------------------------------------- MDF4


def test_mdf4_file_with_a_1hz_group(tmp_path):
    from asammdf import MDF, Signal

    t = np.arange(0, 5, 0.05)
    ta = np.arange(1.0, 5.0, 1.0)
    mdf = MDF(version="4.10")
    mdf.append([Signal(2000 + t, t, name="engine.speed_rpm", unit="rpm"),
                Signal(50 + t, t, name="engine.map_kPa", unit="kPa")], comment="logger 20 Hz")
    mdf.append([Signal(0.1 * ta, ta, name="analyzer.co_pct", unit="%")], comment="analyzer 1 Hz")
    mdf.save(tmp_path / "measurement.mf4")
    mdf.close()
    log = load_log(tmp_path / "measurement.mf4")
    assert np.allclose(log.time_s, t) and np.array_equal(log.channels["engine.speed_rpm"], 2000 + t)
    co = log.channels["analyzer.co_pct"]
    assert np.all(np.isnan(co[t < 1.0]))  # before the first reading: absent, not zero
    held = np.floor(t[t >= 1.0] + 1e-9) * 0.1  # last reading at or before each time stamp
    assert np.allclose(co[t >= 1.0], held)
    assert log.units["analyzer.co_pct"] == "%"
    # an MDF4 with foreign channel names through a map: the file's own time base
    mdf = MDF(version="4.10")
    mdf.append([Signal(np.full(len(t), 1.2), t, name="P_MAN", unit="bar")])
    mdf.save(tmp_path / "foreign.mf4")
    mdf.close()
    m = write(tmp_path / "mdf.toml", '[time]\nrate_Hz = 1.0\n[channels."engine.map_kPa"]\ncolumn = "P_MAN"\nunit = "bar"\n')
    flog = load_log(tmp_path / "foreign.mf4", m)
    assert np.allclose(flog.time_s, t) and np.allclose(flog.channels["engine.map_kPa"], 120.0)


# ---------------------------------------------------------------- summary and compare


def synthetic(offset: float = 0.0, dt: float = 0.05, t_shift: float = 0.0) -> Log:
    t = np.arange(0, 20, dt) + t_shift
    thr = np.interp(t, [0, 5, 5.3, 10, 10.2, 20], [10, 10, 50, 50, 10, 10])  # tip-in at 5 s, tip-out at 10 s
    lam = 1.0 + 0.2 * np.exp(-((t - 5.6) / 0.2) ** 2) - 0.15 * np.exp(-((t - 10.6) / 0.2) ** 2)
    return Log("syn", t, {"throttle.angle_deg": thr + offset, "lambda_meter.lambda": lam,
                          "engine.speed_rpm": 2000 + 10 * t + offset})


def test_transients_and_lambda_excursions():
    log = synthetic()
    src, tr = find_transients(log)
    assert src == "throttle.angle_deg"
    assert [d["kind"] for d in tr] == ["tip-in", "tip-out"]
    assert tr[0]["t_start_s"] == pytest.approx(5.0, abs=0.15) and tr[0]["t_end_s"] == pytest.approx(5.3, abs=0.15)
    assert tr[0]["from"] == pytest.approx(10, abs=1) and tr[0]["to"] == pytest.approx(50, abs=1)
    assert tr[0]["lambda"]["lean_peak"] == pytest.approx(1.2, abs=0.01)
    assert tr[0]["lambda"]["lean_peak_t_s"] == pytest.approx(5.6, abs=0.05)
    assert tr[1]["lambda"]["rich_peak"] == pytest.approx(0.85, abs=0.01)
    ex = lambda_excursions(log)
    assert ex["lean_count"] == 1 and ex["rich_count"] == 1
    assert ex["lean_peak"]["lambda"] == pytest.approx(1.2, abs=0.01) and ex["rich_peak"]["t_s"] == pytest.approx(10.6, abs=0.05)
    holed = Log("holed", np.r_[np.arange(0, 5, 0.05), np.arange(6.5, 10, 0.05)], {"engine.map_kPa": np.zeros(170)})
    assert summarize(holed)["gaps"] == [{"t_s": pytest.approx(4.95), "gap_s": pytest.approx(1.55)}]
    flat = Log("flat", np.arange(100) * 0.05, {"throttle.angle_deg": np.full(100, 12.0)})
    assert find_transients(flat)[1] == [] and summarize(flat)["lambda_excursions"] is None


def test_compare_with_itself_and_with_an_offset_copy():
    a = synthetic()
    same = compare_logs(a, synthetic())
    assert set(same["signals"]) == {"throttle.angle_deg", "lambda_meter.lambda", "engine.speed_rpm"}
    assert all(s["rmse"] == 0 and s["bias"] == 0 and s["max_abs"] == 0 for s in same["signals"].values())
    off = compare_logs(a, synthetic(offset=2.5))
    for k in ("throttle.angle_deg", "engine.speed_rpm"):
        assert off["signals"][k]["bias"] == pytest.approx(2.5) and off["signals"][k]["rmse"] == pytest.approx(2.5)
        assert off["signals"][k]["max_abs"] == pytest.approx(2.5)
    assert off["signals"]["lambda_meter.lambda"]["rmse"] == 0
    # B on another time grid: resampled onto A over the common span only; a ramp resamples exactly
    shifted = compare_logs(a, synthetic(offset=1.0, dt=0.03, t_shift=3.0))
    sp = shifted["signals"]["engine.speed_rpm"]
    assert shifted["common_t_start_s"] == pytest.approx(3.0) and sp["bias"] == pytest.approx(1.0, abs=1e-9)
    assert sp["samples"] == int(np.sum((a.time_s >= 3.0) & (a.time_s <= a.time_s[-1])))


def cli(argv: list[str]) -> int:
    """Run a subcommand through its own add_parser/main, as bench.cli.__main__ does."""
    import argparse

    from bench.cli import compare, review

    sub = argparse.ArgumentParser(prog="bench").add_subparsers(dest="command")
    for mod in (review, compare):
        mod.add_parser(sub).set_defaults(_main=mod.main)
    args = sub._name_parser_map[argv[0]].parse_args(argv[1:])
    return args._main(args)


@needs_msq
def test_compare_of_an_excerpt_with_its_source_log_is_zero():
    """accel-4g-...-165149.csv is a stretch of rtdata-20110624.csv: on their common span they agree."""
    a = load_log(MSQ / "accel-4g-45-65mph-20110624-165149.csv", "megasquirt")
    b = load_log(MSQ_LOG, "megasquirt")
    c = compare_logs(a, b)
    assert c["common_t_start_s"] == pytest.approx(a.time_s[0]) and len(c["signals"]) == 7
    assert all(s["max_abs"] == 0 and s["samples"] > 300 for s in c["signals"].values())


def test_review_and_compare_cli_on_run_folders(tmp_path, capsys):
    from test_rerun_sink import make_run_dir  # tests/ is on sys.path (rootdir-relative imports)

    main = cli

    run = make_run_dir(tmp_path)
    assert main(["review", str(run), "--out", str(tmp_path / "rev")]) == 0
    out = capsys.readouterr().out
    assert "120 rows" in out and "engine.map_kPa" in out
    files = {p.name for p in (tmp_path / "rev").iterdir()}
    assert {"review.rrd", "overview.png", "speed_torque_loop.png", "summary.json"} <= files
    assert main(["compare", str(run), str(run), "--out", str(tmp_path / "cmp")]) == 0
    c = json.loads((tmp_path / "cmp" / "compare.json").read_text())
    assert c["signals"]["engine.speed_rpm"]["max_abs"] == 0
    assert {"compare.rrd", "compare.png", "compare.json"} <= {p.name for p in (tmp_path / "cmp").iterdir()}
    with pytest.raises(ConfigError, match="nope.csv: file not found"):
        main(["review", str(tmp_path / "nope.csv")])


# ---------------------------------------------------------------- implausible values in foreign logs


CODE = -2147483637  # the invalid-value code many ECU loggers write


def dirty_log(tmp_path: Path) -> Path:
    """20 Hz, 100 rows: rpm 1e12 in rows 10-14, +-1e308 in MAP rows 20-22, the logger's code in
    rpm rows 30-31 and lambda rows 40-42, text in throttle rows 50-51, 'inf' in row 60,
    time repeated in rows 70-72 (rows 71 and 72 repeat row 70's stamp), a time of 1e308 in row 80."""
    rows = []
    for i in range(100):
        t = i * 0.05
        rpm, mp, afr, tps = 2000.0 + i, 50.0 + 0.1 * i, 14.7, 10.0 + 0.2 * i
        if 10 <= i < 15:
            rpm = 1e12
        if 20 <= i < 23:
            mp = 1e308 if i % 2 else -1e308
        if i in (30, 31):
            rpm = CODE
        if 40 <= i < 43:
            afr = CODE
        if i in (71, 72):
            t = 70 * 0.05
        rows.append([repr(t) if i != 80 else "1e308", repr(rpm), repr(mp / 100.0), repr(afr),
                     "ERR" if i in (50, 51) else ("inf" if i == 60 else repr(tps))])
    p = tmp_path / "dirty.csv"
    p.write_text("t,rpm,map_bar,afr,tps\n" + "\n".join(",".join(r) for r in rows) + "\n")
    return p


def dirty_map(tmp_path: Path, extra: str = "") -> Path:
    return write(tmp_path / "dirty.toml", f"""
[file]
invalid_values = [{CODE}]
[time]
column = "t"
[channels."engine.speed_rpm"]
column = "rpm"
{extra}
[channels."engine.map_kPa"]
column = "map_bar"
unit = "bar"
[channels."lambda_meter.lambda"]
column = "afr"
unit = "AFR"
afr_stoich = 14.7
[channels."throttle.position_pct"]
column = "tps"
""")


def test_implausible_values_are_left_out_and_counted_per_column(tmp_path):
    log = load_log(dirty_log(tmp_path), dirty_map(tmp_path))
    assert len(log) == 97  # rows 71, 72 (repeated time) and 80 (time 1e308) are left out
    assert log.rejected["time"] == {"with a repeated time stamp (the first row of each stamp is kept)": 2,
                                    "with a time beyond +-1e+12 s": 1}
    assert log.rejected["engine.speed_rpm"] == {"outside the valid range 0 .. 10000 rpm": 5,
                                                f"equal to the logger's invalid-value code {CODE}": 2}
    assert log.rejected["engine.map_kPa"] == {"outside the valid range 0 .. 200 kPa": 3}
    assert log.rejected["lambda_meter.lambda"] == {f"equal to the logger's invalid-value code {CODE}": 3}
    assert log.rejected["throttle.position_pct"] == {"that are text, not numbers": 2, "that are infinite": 1}
    rpm = log.channels["engine.speed_rpm"]
    assert np.isnan(rpm).sum() == 7 and np.nanmax(rpm) < 2100  # nothing left of 1e12 or the code
    assert np.nanmax(np.abs(log.channels["engine.map_kPa"])) < 61
    assert np.all(np.diff(log.time_s) > 0)
    # the summary keeps the ranges of what is left and says what was left out
    s = summarize(log)
    assert s["channels"]["engine.speed_rpm"]["max"] < 2100 and s["channels"]["engine.speed_rpm"]["left_out"] == 7
    assert s["left_out"]["engine.map_kPa"] == {"outside the valid range 0 .. 200 kPa": 3}


def test_a_map_widens_a_valid_range_and_names_its_own_codes(tmp_path):
    log = load_log(dirty_log(tmp_path), dirty_map(tmp_path, extra="valid_max = 1e13\ninvalid_values = [2001.0]"))
    assert log.rejected["engine.speed_rpm"] == {f"equal to the logger's invalid-value code {CODE}": 2,
                                                "equal to the logger's invalid-value code 2001": 1}
    assert np.nanmax(log.channels["engine.speed_rpm"]) == 1e12
    with pytest.raises(ConfigError, match=r"valid_min 20 must be below valid_max 10"):
        cm.load(dirty_map(tmp_path, extra="valid_min = 20.0\nvalid_max = 10.0"))


def test_bench_csv_and_mdf4_are_checked_against_the_catalogue_ranges(tmp_path):
    from asammdf import MDF, Signal

    t = np.arange(0, 5, 0.05)
    rpm = np.where((t > 1) & (t < 1.5), 1e12, 2000.0)
    lam = np.where(t > 4, -1e308, 1.0)
    (tmp_path / "b.csv").write_text("time_s,engine.speed_rpm,lambda_meter.lambda,fault.x\n" + "\n".join(
        f"{a:.17g},{b:.17g},{c:.17g},{d:.17g}" for a, b, c, d in zip(t, rpm, lam, np.full(t.size, 1e30))) + "\n")
    b = load_log(tmp_path / "b.csv")
    n_rpm, n_lam = int(np.sum(rpm > 1e4)), int(np.sum(lam < 0))
    assert b.rejected == {"engine.speed_rpm": {"outside the valid range 0 .. 10000 rpm": n_rpm},
                          "lambda_meter.lambda": {"outside the valid range 0 .. 10": n_lam}}
    assert np.all(b.channels["fault.x"] == 1e30)  # not a catalogue signal: no range to check against
    mdf = MDF(version="4.10")
    mdf.append([Signal(rpm, t, name="engine.speed_rpm", unit="rpm"), Signal(lam, t, name="lambda_meter.lambda")])
    mdf.save(tmp_path / "m.mf4")
    mdf.close()
    m = load_log(tmp_path / "m.mf4")
    assert m.rejected == b.rejected
    # an MDF4 file under another name is read as MDF4 (its first bytes say so)
    (tmp_path / "m.csv").write_bytes((tmp_path / "m.mf4").read_bytes())
    assert load_log(tmp_path / "m.csv").rejected == b.rejected


def test_review_and_compare_print_what_was_left_out(tmp_path, capsys):
    log = dirty_log(tmp_path)
    m = dirty_map(tmp_path)
    assert cli(["review", str(log), "--map", str(m), "--out", str(tmp_path / "rev")]) == 0
    out = capsys.readouterr().out
    assert "left out of dirty (cannot be readings; the rest of the log is used):" in out
    assert "  engine.speed_rpm: 7 values (5 outside the valid range 0 .. 10000 rpm, 2 equal to the logger's " \
           f"invalid-value code {CODE})" in out
    assert "  time: 3 rows (2 with a repeated time stamp" in out
    assert "valid_min / valid_max" in out
    assert json.loads((tmp_path / "rev" / "summary.json").read_text())["left_out"]["engine.map_kPa"] == {
        "outside the valid range 0 .. 200 kPa": 3}
    assert cli(["compare", str(log), str(log), "--map-a", str(m), "--map-b", str(m), "--out", str(tmp_path / "c")]) == 0
    out = capsys.readouterr().out
    assert "left out of A = dirty" in out and "left out of B = dirty" in out
    c = json.loads((tmp_path / "c" / "compare.json").read_text())
    assert c["signals"]["engine.speed_rpm"]["max_abs"] == 0 and c["left_out"]["b"]["engine.map_kPa"]


def test_file_options_encoding_and_decimal_comma(tmp_path):
    text = "Zeit;Drehzahl;Temp\ns;1/min;°C\n0,00;800,5;40,1\n0,02;810,0;40,2\n0,04;820,5;40,3\n"
    (tmp_path / "de.csv").write_bytes(text.encode("cp1252"))
    m = write(tmp_path / "de.toml", """
[file]
delimiter = ";"
decimal = ","
encoding = "cp1252"
skip_rows_after_header = 1
[time]
column = "Zeit"
[channels."engine.speed_rpm"]
column = "Drehzahl"
[channels."engine.manifold_temperature_K"]
column = "Temp"
unit = "K"
offset = 273.15
""")
    log = load_log(tmp_path / "de.csv", m)
    assert np.allclose(log.time_s, [0, 0.02, 0.04]) and np.allclose(log.channels["engine.speed_rpm"], [800.5, 810, 820.5])
    assert np.allclose(log.channels["engine.manifold_temperature_K"], [313.25, 313.35, 313.45])
    with pytest.raises(ConfigError, match=r"de\.csv: not utf-8 text: byte b'\\xb0' at offset \d+ \(line 2\).*encoding"):
        load_log(tmp_path / "de.csv", write(tmp_path / "de8.toml", m.read_text().replace('encoding = "cp1252"', "")))


def test_pandas_reader_keeps_the_former_cell_rules(tmp_path):
    """Comment lines, a units row, ragged rows, blank cells, whitespace-only cells, blank rows
    and quoted fields read as the cell-by-cell reader did."""
    p = write(tmp_path / "r.csv", '# logger v1\ntime_s,engine.speed_rpm,engine.map_kPa,note\n'
                                  '# units below\n0.0,800,50,"a, b"\n0.1,  ,51\n\n,,,\n0.2,820,52,x,extra\n'
                                  '  0.3 , 830 ,  ,\n')
    log = load_log(p)
    assert np.allclose(log.time_s, [0, 0.1, 0.2, 0.3])
    assert np.allclose(log.channels["engine.speed_rpm"], [800, np.nan, 820, 830], equal_nan=True)
    assert np.allclose(log.channels["engine.map_kPa"], [50, 51, 52, np.nan], equal_nan=True)
    assert "note" not in log.channels and log.rejected == {}  # a text column holds no number: absent
