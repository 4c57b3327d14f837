"""Bad logs and log options for ``bench review``, ``compare``, ``validate`` and ``tes report``,
table-driven through the real CLI: each case asserts the exit code, that no Python
traceback is printed, the words of the message, and that no output folder was left behind."""

from __future__ import annotations

import os
from pathlib import Path
import numpy as np
import pytest

from bench.cli.__main__ import main as bench_main

H = "time_s,engine.speed_rpm,engine.map_kPa,lambda_meter.lambda"


def rows(n: int = 200, dt: float = 0.05, t0: float = 0.0, rpm=2000.0, lam=None) -> str:
    t = t0 + np.arange(n) * dt
    lam = 1.0 + 0.03 * np.sin(3 * t) if lam is None else np.full(n, lam)
    rpm = np.full(n, rpm) if np.isscalar(rpm) else rpm
    return "\n".join(f"{a:.6f},{b:.6g},{50 + 5 * np.sin(a):.6g},{c:.6g}" for a, b, c in zip(t, rpm, lam)) + "\n"


MAP_OK = '[time]\ncolumn = "time_s"\n[channels."engine.speed_rpm"]\ncolumn = "engine.speed_rpm"\n'


def build(d: Path, files: dict[str, str | bytes]) -> None:
    for name, body in files.items():
        p = d / name
        if name.endswith("/"):
            p.mkdir()
        else:
            p.write_bytes(body if isinstance(body, bytes) else body.encode())


GOOD = H + "\n" + rows()
# case id: (files, argv ({d} = the case folder), exit code, words of the message on stderr)
CASES: dict[str, tuple[dict, list[str], int, list[str]]] = {
    "empty file": ({"e.csv": ""}, ["review", "{d}/e.csv"], 2, ["e.csv", "empty file (0 bytes)"]),
    "blank lines only": ({"e.csv": "\n \n\n"}, ["review", "{d}/e.csv"], 2, ["empty file"]),
    "header only": ({"h.csv": H + "\n"}, ["review", "{d}/h.csv"], 2, ["h.csv", "header only", "4 columns", "no data rows"]),
    "header and empty rows": ({"h.csv": H + "\n,,,\n\n,,,\n"}, ["review", "{d}/h.csv"], 2, ["header only"]),
    "comment lines only": ({"c.csv": "# a\n# b\n"}, ["review", "{d}/c.csv"], 2, ["no header row 0", "only comment lines"]),
    "binary file": ({"b.csv": bytes(range(256)) * 8}, ["review", "{d}/b.csv"], 2,
                    ["b.csv", "not a text file", "binary data", "NUL byte"]),
    "non-UTF-8 text": ({"l.csv": (H + "\n" + rows(5)).encode() + "# réglage\n".encode("latin-1")},
                       ["review", "{d}/l.csv"], 2, ["l.csv", "not utf-8 text", "b'\\xe9'", "line 7", "encoding = \"cp1252\""]),
    "UTF-16 text": ({"u.csv": (H + "\n" + rows(5)).encode("utf-16")}, ["review", "{d}/u.csv"], 2,
                    ["u.csv", "UTF-16", "encoding = \"utf-16\""]),
    "constant time stamps": ({"k.csv": H + "\n" + "\n".join("0.0,2000,50,1.0" for _ in range(50)) + "\n"},
                             ["review", "{d}/k.csv"], 2, ["k.csv", "'time_s' is constant", "50 usable rows", "rate_Hz"]),
    "time goes backwards": ({"t.csv": H + "\n0.0,1,1,1\n0.1,1,1,1\n0.05,1,1,1\n"}, ["review", "{d}/t.csv"], 2,
                            ["t.csv", "time goes backwards at data row 3", "0.1 -> 0.05 s"]),
    "time all text": ({"x.csv": H + "\n" + "\n".join("n/a?,2000,50,1" for _ in range(9)) + "\n"},
                      ["review", "{d}/x.csv"], 2, ["no row has a usable time stamp", "9 whose time is text"]),
    "time all beyond 1e12 s": ({"x.csv": H + "\n1e308,1,1,1\n-1e308,1,1,1\n"}, ["review", "{d}/x.csv"], 2,
                               ["no row has a usable time stamp", "2 with a time beyond +-1e+12 s"]),
    "one data row": ({"o.csv": H + "\n0.0,2000,50,1\n"}, ["review", "{d}/o.csv"], 2,
                     ["one usable data row", "at least two time stamps"]),
    "only a time column": ({"t.csv": "time_s,engine.speed_rpm\n0,\n0.1,\n"}, ["review", "{d}/t.csv"], 2,
                           ["no column besides time_s holds a number"]),
    "wrong delimiter": ({"w.csv": "time_s;engine.speed_rpm\n0,1\n"}, ["review", "{d}/w.csv"], 2,
                        ["header has one column", "wrong delimiter?"]),
    "unterminated quote": ({"q.csv": H + '\n0,1,1,1\n0.1,"1,1,1\n'}, ["review", "{d}/q.csv"], 2,
                           ["q.csv", "cannot split the rows into columns"]),
    "file not found": ({}, ["review", "{d}/nope.csv"], 2, ["nope.csv: file not found"]),
    "folder that is not a run folder": ({"f/": ""}, ["review", "{d}/f"], 2,
                                        ["not a run folder", "neither measurement.csv nor measurement.mf4"]),
    "text file named .mf4": ({"m.mf4": GOOD}, ["review", "{d}/m.mf4"], 2, ["m.mf4", "not a readable MDF file"]),
    "map is binary": ({"l.csv": GOOD, "m.toml": bytes(range(256))}, ["review", "{d}/l.csv", "--map", "{d}/m.toml"], 2,
                      ["--map", "m.toml", "not a text TOML file", "UTF-8"]),
    "map is a folder": ({"l.csv": GOOD, "m.toml/": ""}, ["review", "{d}/l.csv", "--map", "{d}/m.toml"], 2,
                        ["--map", "is a folder"]),
    "map with valid_min above valid_max": (
        {"l.csv": GOOD, "m.toml": MAP_OK + "valid_min = 9000.0\nvalid_max = 100.0\n"},
        ["review", "{d}/l.csv", "--map", "{d}/m.toml"], 2, ["m.toml", "valid_min 9000 must be below valid_max 100"]),
    "map with an unknown encoding": ({"l.csv": GOOD, "m.toml": '[file]\nencoding = "klingon"\n' + MAP_OK},
                                     ["review", "{d}/l.csv", "--map", "{d}/m.toml"], 2,
                                     ["file.encoding", "'klingon' is not a known text encoding"]),
    "map with a text invalid value": ({"l.csv": GOOD, "m.toml": '[file]\ninvalid_values = ["n/a"]\n' + MAP_OK},
                                      ["review", "{d}/l.csv", "--map", "{d}/m.toml"], 2,
                                      ["file.invalid_values[0]", "expected a number"]),
    "map decimal equal to delimiter": ({"l.csv": GOOD, "m.toml": '[file]\ndecimal = ","\n' + MAP_OK},
                                       ["review", "{d}/l.csv", "--map", "{d}/m.toml"], 2,
                                       ["file.decimal ','", "also the delimiter"]),
    "map's time column never advances": (
        {"l.csv": "t,rpm\n" + "\n".join(f"{i // 50},{2000}" for i in range(40)) + "\n",
         "m.toml": '[time]\ncolumn = "t"\n[channels."engine.speed_rpm"]\ncolumn = "rpm"\n'},
        ["review", "{d}/l.csv", "--map", "{d}/m.toml"], 2, ["time column 't' is constant", "rate_Hz"]),
    "compare: no common time span": ({"a.csv": GOOD, "b.csv": H + "\n" + rows(t0=100.0)},
                                     ["compare", "{d}/a.csv", "{d}/b.csv"], 2,
                                     ["no common time span", "0.00 .. 9.95 s", "100.00 .. 109.95 s", "zero = true"]),
    "compare: spans touch at one instant": ({"a.csv": GOOD, "b.csv": H + "\n" + rows(t0=9.95)},
                                            ["compare", "{d}/a.csv", "{d}/b.csv"], 2, ["touch at one instant"]),
    "compare: no common signal": ({"a.csv": GOOD, "b.csv": "time_s,throttle.angle_deg\n0,1\n0.1,2\n"},
                                  ["compare", "{d}/a.csv", "{d}/b.csv"], 2,
                                  ["no signal in common", "B: throttle.angle_deg", "--map-a / --map-b"]),
    "compare: B header only": ({"a.csv": GOOD, "b.csv": H + "\n"}, ["compare", "{d}/a.csv", "{d}/b.csv"], 2,
                               ["b.csv", "header only"]),
    "compare: B binary": ({"a.csv": GOOD, "b.csv": b"\x00\x01" * 100}, ["compare", "{d}/a.csv", "{d}/b.csv"], 2,
                          ["b.csv", "not a text file"]),
    "validate: header only": ({"h.csv": H + "\n"}, ["validate", "{d}/h.csv"], 2, ["h.csv: header only"]),
    "validate: every lambda outside the range": (
        {"v.csv": H + "\n" + rows(lam=5.0)},
        ["validate", "{d}/v.csv", "--set", "validate.rail_fraction=0"], 2,
        ["no sample is left to compare", "of 200 samples, 200 were left out", "lambda outside [0.6, 1.6]: 200",
         "--set validate.lambda_min=... / validate.lambda_max=...", "[validate] table", "spans 5 .. 5"]),
    "validate: AFR logged as lambda": (
        {"v.csv": H + "\n" + rows(lam=14.5), "m.toml": MAP_OK + '[channels."engine.map_kPa"]\ncolumn = "engine.map_kPa"\n'
         '[channels."lambda_meter.lambda"]\ncolumn = "lambda_meter.lambda"\nvalid_max = 30.0\n'},
        ["validate", "{d}/v.csv", "--map", "{d}/m.toml"], 2,
        ["no sample is left", "lambda outside [0.6, 1.6]: 200", "an AFR logged as lambda?", "afr_stoich"]),
    "validate: engine never running": ({"v.csv": H + "\n" + rows(rpm=100.0)}, ["validate", "{d}/v.csv"], 2,
                                       ["engine not running (below 300 rpm): ", "--set validate.min_speed_rpm=...",
                                        "spans 100 .. 100 rpm"]),
    "validate: log inside the warm-up": ({"v.csv": H + "\n" + rows(n=30)}, ["validate", "{d}/v.csv"], 2,
                                         ["warm-up (first 2 s)", "--set validate.warmup_s=...", "1.45 s long"]),
    "validate: every rpm implausible": ({"v.csv": H + "\n" + rows(rpm=1e12)}, ["validate", "{d}/v.csv"], 2,
                                        ["engine.speed_rpm holds fewer than two usable numbers",
                                         "200 values outside the valid range 0 .. 10000 rpm", "valid_min / valid_max"]),
    "validate: every lambda implausible": (
        {"v.csv": H + "\n" + rows(lam=50.0)}, ["validate", "{d}/v.csv"], 2,
        ["lambda missing (empty, or left out by the log check): 200",
         "200 of its values were left out as not plausible"]),
    "validate: unknown --set validate key": ({"v.csv": GOOD}, ["validate", "{d}/v.csv", "--set", "validate.lambda_mx=2"],
                                             2, ["unknown key 'validate.lambda_mx'", "validate.lambda_max"]),
    "validate: --set validate value out of range": (
        {"v.csv": GOOD}, ["validate", "{d}/v.csv", "--set", "validate.lambda_min=2"], 2,
        ["validate.lambda_min: 2.0 is outside the allowed range"]),
    "validate: --set validate without a value": ({"v.csv": GOOD}, ["validate", "{d}/v.csv", "--set", "validate.warmup_s"],
                                                 2, ["expected validate.KEY=VALUE"]),
    "validate: too few held-out samples say why": (
        {"v.csv": H + "\n" + rows(n=200, rpm=np.r_[np.full(150, 2000.0), np.full(50, 100.0)])},
        ["validate", "{d}/v.csv", "--train-until", "8"], 2,
        ["0 usable samples after the split at 8.000 s", "need at least 10 held-out samples",
         "engine not running (below 300 rpm): ", "validate.min_speed_rpm"]),
    "time stamps as date text": ({"x.csv": "time_s,engine.speed_rpm\n2024-01-01 10:00:00,800\n2024-01-01 10:00:01,800\n"},
                                 ["review", "{d}/x.csv"], 2, ["2 whose time is text", "e.g. '2024-01-01 10:00:00'",
                                                              "[time] rate_Hz"]),
    "review --out is a file": ({"l.csv": GOOD, "f": "x"}, ["review", "{d}/l.csv", "--out", "{d}/f"], 2,
                               ["--out", "exists and is not a folder"]),
    "review --out cannot be made": ({"l.csv": GOOD, "f": "x"}, ["review", "{d}/l.csv", "--out", "{d}/f/sub"], 2,
                                    ["--out", "cannot create the folder: Not a directory"]),
    "compare --out is a file": ({"l.csv": GOOD, "f": "x"}, ["compare", "{d}/l.csv", "{d}/l.csv", "--out", "{d}/f"], 2,
                                ["bench compare: error: --out", "f: exists and is not a folder"]),
    "validate --params binary": ({"l.csv": GOOD, "p.toml": bytes(range(255, 0, -1))},
                                 ["validate", "{d}/l.csv", "--params", "{d}/p.toml"], 2,
                                 ["--params", "p.toml: not a text TOML file"]),
    "validate --params a folder": ({"l.csv": GOOD, "p/": ""}, ["validate", "{d}/l.csv", "--params", "{d}/p"], 2,
                                   ["--params", "is a folder; give a parameter file"]),
    "tes report --out is a file": ({"f": "x"}, ["tes", "report", "{d}", "--out", "{d}/f"], 2,
                                   ["bench tes: error: --out", "exists and is not a folder"]),
    "tes report: binary measurement.csv": ({"run/": "", "run/bag.json": '{"edge": "rising", "openings": [], '
                                            '"transient": {}}', "run/measurement.csv": b"\xff\xfe\x00\x81" * 50},
                                           ["tes", "report", "{d}/run"], 2, ["measurement.csv", "not a text CSV file"]),
}


@pytest.mark.parametrize("case", list(CASES), ids=list(CASES))
def test_bad_log_is_a_clear_error(case, tmp_path, capsys):
    files, argv, code, words = CASES[case]
    d = tmp_path / "in"
    d.mkdir()
    build(d, files)
    out_dir = tmp_path / "out"
    argv = [a.format(d=d) for a in argv]
    if argv[0] in ("review", "compare", "validate") and "--out" not in argv:
        argv += ["--out", str(out_dir)]
    cwd = os.getcwd()
    os.chdir(tmp_path)  # a default output folder would land here
    try:
        rc = bench_main(argv)
    finally:
        os.chdir(cwd)
    cap = capsys.readouterr()
    assert rc == code, (rc, cap.out, cap.err)
    assert "Traceback" not in cap.out + cap.err
    assert cap.err.startswith(f"bench {argv[0]}: error: "), cap.err
    for w in words:
        assert w in cap.err, (w, cap.err)
    assert not out_dir.exists() and not (tmp_path / "logs").exists()  # nothing half-made left behind


def test_the_table_has_at_least_twenty_distinct_cases():
    assert len(CASES) >= 20 and len({tuple(w) for *_, w in CASES.values()}) == len(CASES)
