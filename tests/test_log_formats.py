"""Native log formats (bench.review.formats): one test per format, on the real exports in
../shared/data/ecu_logs (skipped when absent) checked against an independent decoding of the same
bytes, and on synthetic files written here from the format descriptions (docs/log-formats.md),
whose values are known. Bad input per format: a clear error naming file, format and cause, exit 2,
nothing left behind."""

from __future__ import annotations

import csv
import os
import struct
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from bench.cli.__main__ import main as bench_main
from bench.config import ConfigError
from bench.review import formats
from bench.review.formats.motec import CHAN, HEAD
from bench.review.logs import load_log

# ../shared beside the repository (BENCH_SHARED names another place, e.g. from a git worktree)
SHARED = Path(os.environ.get("BENCH_SHARED", Path(__file__).resolve().parents[1].parent / "shared")) / "data"
ECU = SHARED / "ecu_logs"
MSQ = SHARED / "msqdev_vw16v"


def real(name: str) -> Path:
    p = (ECU if not name.startswith(("rtdata", "accel")) else MSQ) / name
    if not p.is_file():
        pytest.skip(f"{p} not present (../shared data)")
    return p


def cli(argv: list[str], capsys) -> tuple[int, str, str]:
    rc = bench_main(argv)
    out = capsys.readouterr()
    return rc, out.out, out.err


# ---------------------------------------------------------------- writers from the format descriptions


def mlg_bytes(version: int, fields: list[tuple[int, str, str, float, float]], rows: list[list], times_10us=None,
              marker: str | None = None) -> bytes:
    """An MLG file: fields (type, name, unit, scale, transform); rows of raw values."""
    dt = {0: ">u1", 1: ">i1", 2: ">u2", 3: ">i2", 4: ">u4", 5: ">i4", 7: ">f4"}
    rec_len = sum(np.dtype(dt[f[0]]).itemsize for f in fields)
    fb = 55 if version == 1 else 89
    fields_at = 22 if version == 1 else 24
    data_start = fields_at + fb * len(fields)
    if version == 1:
        head = b"MLVLG\x00" + struct.pack(">HIHIHH", 1, 0, data_start, data_start, rec_len, len(fields))
    else:
        head = b"MLVLG\x00" + struct.pack(">HIIIHH", 2, 0, data_start, data_start, rec_len, len(fields))
    fdef = b""
    for ftype, name, unit, scale, transform in fields:
        f = bytes([ftype]) + name.encode().ljust(34, b"\0") + unit.encode().ljust(10, b"\0") + b"\0" \
            + struct.pack(">ff", scale, transform) + b"\x02"
        fdef += f.ljust(fb, b"\0")
    body = b""
    for i, r in enumerate(rows):
        if marker is not None and i == 1:
            body += b"\x01\x00" + struct.pack(">H", 0) + marker.encode().ljust(50, b"\0")
        rec = b"".join(np.array([v], dtype=dt[f[0]]).tobytes() for v, f in zip(r, fields))
        stamp = (times_10us[i] if times_10us is not None else i * 100) % 65536
        body += b"\x00" + bytes([i % 256]) + struct.pack(">H", stamp) + rec + b"\x00"
    return head + fdef + body


def llg_bytes(channels: list[tuple[str, str, list[tuple[float, float]]]]) -> bytes:
    """A Link log: lf3 header block, ld2 metadata block (ECU model), then ds3 channel blocks."""
    lf3 = struct.pack("<I", 215) + b"lf3" + bytes(215 - 7)
    ld2 = bytearray(struct.pack("<I", 7207) + b"ld2" + bytes(7207 - 7))
    model = "G4X Test".encode("utf-16-le")
    ld2[0x336 - 0xD7:0x336 - 0xD7 + len(model)] = model
    out = lf3 + bytes(ld2)
    for i, (name, unit, pairs) in enumerate(channels):
        blk = bytearray(645)
        blk[0:4] = struct.pack("<I", 645)
        blk[4:7] = b"ds3"
        blk[7:11] = struct.pack("<I", len(pairs))
        blk[0xD3:0xD7] = struct.pack("<I", 1000 + i)
        n = name.encode("utf-16-le")
        u = unit.encode("utf-16-le")
        blk[0xD7:0xD7 + len(n)] = n
        blk[0xD7 + 200:0xD7 + 200 + len(u)] = u
        out += bytes(blk) + np.asarray(pairs, dtype="<f4").tobytes()
    return out


def emerald_files(d: Path, ids: list[int], rows: list[list[int]], pressure_code: int = 2, stem: str = "em"):
    lg2 = "".join(f"[chan{i + 1}]\r\n{cid}\r\n" for i, cid in enumerate(ids)) + f"[ValU]\r\n0\r\n{pressure_code}\r\n0\r\n"
    (d / f"{stem}.lg2").write_text(lg2)
    rec = np.zeros(len(rows), dtype=[("day", "<f8"), ("slot", "<u2", (8,))])
    rec["day"] = 46000.5 + np.arange(len(rows)) * 0.1 / 86400  # 10 Hz
    rec["slot"] = np.asarray(rows, dtype="<u2")
    (d / f"{stem}.lg1").write_bytes(rec.tobytes())
    return d / f"{stem}.lg1"


HALTECH = """%DataLog%
DataLogVersion : 1.1
Software : Haltech NSP
Log Source : Elite 2500
Log : 21/06/2024 23:59:59

Channel : RPM
ID : 384
Type : EngineSpeed
DisplayMaxMin : 20000,0
Channel : Manifold Pressure
ID : 224
Type : AbsPressure
DisplayMaxMin : 4000,0
Channel : Throttle Position
ID : 1
Type : Percentage
DisplayMaxMin : 1000,0
Channel : Wideband Sensor 1
ID : 4
Type : AFR
DisplayMaxMin : 2000,0
Channel : Injection Stage 1 Average Time
ID : 5
Type : Time_us
DisplayMaxMin : 50000,0
Channel : Air Temperature
ID : 6
Type : Temperature
DisplayMaxMin : 4000,2000
Channel : Fuel Pressure
ID : 7
Type : Pressure
DisplayMaxMin : 10000,0
"""


def haltech_rows(n: int = 20, start_s: float = 23 * 3600 + 59 * 60 + 59.5) -> str:
    lines = []
    for i in range(n):
        t = (start_s + 0.05 * i) % 86400
        h, m, s = int(t // 3600), int(t % 3600 // 60), t % 60
        lines.append(f"{h:02d}:{m:02d}:{s:06.3f},{2000 + 10 * i},{1013 - i},{125},{1000 + i},{3500},{3031},{4013}")
    return "\n".join(lines) + "\n"


MSL = ('"Speeduino 202402"\n"Capture Date: Sat Jun 22 10:00:00 2024"\n'
       "Time\tRPM\tMAP\tTPS\tLambda\tPW\tVE1\tIAT\n"
       "s\trpm\tkpa\t%\t\tms\t%\tF\n")


def msl_rows(n: int = 30, i0: int = 0) -> str:
    return "".join(f"{0.05 * (i + i0):.3f}\t{1500 + 20 * i}\t{40 + i}\t{5}\t{0.98 + 0.001 * i:.3f}\t{3.1}\t{60}\t{77}\n"
                   for i in range(n))


# ---------------------------------------------------------------- MegaLogViewer MLG


def test_mlg_v1_real_speeduino_against_a_hand_decoding():
    p = real("speeduino.mlg")
    d = p.read_bytes()
    assert formats.detect(p).name == "mlg"
    nt = formats.by_name("mlg").read(p)
    n_fields, rec_len = struct.unpack_from(">H", d, 20)[0], struct.unpack_from(">H", d, 18)[0]
    data_start = struct.unpack_from(">I", d, 14)[0]
    assert len(nt.columns) == n_fields == 59
    n_rec = (len(d) - data_start) // (4 + rec_len + 1)
    assert len(nt) == n_rec
    # field 0 is Time (F32, scale 1), field 2 is RPM (U16): record k at data_start + k * (rec_len + 5) + 4
    for k in (0, 50, n_rec - 1):
        o = data_start + k * (rec_len + 5) + 4
        assert nt.columns["Time"][k] == pytest.approx(struct.unpack_from(">f", d, o)[0])
        assert nt.columns["RPM"][k] == struct.unpack_from(">H", d, o + 4 + 1)[0]
    assert nt.units["MAP"] == "kpa" and nt.units["PW"] == "ms"
    log = load_log(p)  # no --map: the speeduino family map
    assert log.metadata["column map"] == "speeduino"
    assert np.nanmax(log.channels["engine.speed_rpm"]) == np.max(nt.columns["RPM"])
    assert np.allclose(log.channels["lambda_meter.lambda"], nt.columns["Lambda"])


def test_mlg_v2_synthetic_scaling_markers_and_the_block_clock(tmp_path):
    fields = [(2, "RPM", "rpm", 1.0, 0.0), (0, "MAP", "kpa", 0.5, 0.0), (3, "IAT", "F", 0.1, -320.0),
              (2, "Lambda", "", 0.001, 0.0), (2, "PW", "ms", 0.001, 0.0)]
    rows = [[1000 + 10 * i, 80 + i, 1090, 1000 + i, 3000] for i in range(40)]
    stamps = [(65000 + 1000 * i) for i in range(40)]  # 10 ms apart, wrapping at 65536 ticks
    p = tmp_path / "rusefi.mlg"
    p.write_bytes(mlg_bytes(2, fields, rows, stamps, marker="tip-in"))
    nt = formats.detect(p).read(p)
    assert nt.metadata["format version"] == "2" and "tip-in" in nt.metadata["markers"]
    assert np.allclose(np.diff(nt.time_s), 0.010)  # no Time field: the unwrapped 10-us block stamps
    assert np.allclose(nt.columns["MAP"], 0.5 * (80 + np.arange(40)))  # value = (raw + transform) * scale
    assert np.allclose(nt.columns["IAT"], (1090 - 320.0) * 0.1, atol=1e-4)  # 77 F
    log = load_log(p)
    assert np.allclose(log.channels["engine.map_kPa"], 0.5 * (80 + np.arange(40)))
    assert np.allclose(log.channels["engine.manifold_temperature_K"], (77 - 32) * 5 / 9 + 273.15, atol=1e-4)


@pytest.mark.parametrize("case", ["truncated header", "wrong magic", "no records", "fields disagree"])
def test_mlg_bad_input(tmp_path, capsys, case):
    good = mlg_bytes(1, [(2, "RPM", "rpm", 1.0, 0.0)], [[1000], [1010]])
    data = {"truncated header": good[:40], "wrong magic": b"MLVXG" + good[5:],
            "no records": mlg_bytes(1, [(2, "RPM", "rpm", 1.0, 0.0)], []),
            "fields disagree": good[:18] + struct.pack(">H", 3) + good[20:]}[case]
    p = tmp_path / "bad.mlg"
    p.write_bytes(data)
    rc, _, err = cli(["review", str(p), "--out", str(tmp_path / "out")], capsys)
    assert rc == 2 and "Traceback" not in err
    assert "bad.mlg" in err and "MegaLogViewer MLG" in err
    assert {"truncated header": "truncated", "wrong magic": "wrong magic", "no records": "no data records",
            "fields disagree": "channel list disagrees"}[case] in err
    assert not (tmp_path / "out").exists()


def test_mlg_last_record_cut_off_is_left_out_and_said(tmp_path):
    p = tmp_path / "cut.mlg"
    p.write_bytes(mlg_bytes(1, [(2, "RPM", "rpm", 1.0, 0.0)], [[1000], [1010], [1020]])[:-3])
    nt = formats.by_name("mlg").read(p)
    assert list(nt.columns["RPM"]) == [1000, 1010] and "cut off" in nt.notes[0]


# ---------------------------------------------------------------- MegaLogViewer MSL text


def test_msl_synthetic(tmp_path):
    p = tmp_path / "log.msl"
    p.write_text(MSL + msl_rows(30) + "MARK 001 - tip-in\n" + msl_rows(2, 30))
    nt = formats.detect(p).read(p)
    assert nt.format == "MegaLogViewer MSL" and nt.units["MAP"] == "kpa" and "MARK 001" in nt.metadata["markers"]
    log = load_log(p)
    assert np.allclose(log.channels["engine.map_kPa"][:30], 40 + np.arange(30))
    assert np.allclose(log.channels["lambda_meter.lambda"][:30], 0.98 + 0.001 * np.arange(30))


def test_msl_preamble_without_data(tmp_path, capsys):
    p = tmp_path / "empty.msl"
    p.write_text(MSL)
    rc, _, err = cli(["review", str(p), "--out", str(tmp_path / "o")], capsys)
    assert rc == 2 and "MegaLogViewer MSL" in err and "no data rows" in err and not (tmp_path / "o").exists()


# ---------------------------------------------------------------- Haltech NSP CSV


def test_haltech_synthetic_types_scale_and_the_clock_passes_midnight(tmp_path, capsys):
    p = tmp_path / "haltech.csv"
    p.write_text(HALTECH + haltech_rows(20))
    assert formats.detect(p).name == "haltech"
    nt = formats.by_name("haltech").read(p)
    assert np.allclose(nt.time_s, 0.05 * np.arange(20), atol=1e-9)  # 23:59:59.500 .. past 00:00:00
    assert np.allclose(nt.columns["Fuel Pressure"], 401.3 - 101.3)  # gauge: raw / 10 - 101.3
    assert nt.metadata["Log Source"] == "Elite 2500"
    log = load_log(p)
    assert np.allclose(log.channels["engine.map_kPa"], (1013 - np.arange(20)) / 10)  # AbsPressure: raw / 10
    assert np.allclose(log.channels["lambda_meter.lambda"], (1000 + np.arange(20)) / 1000)  # AFR type: lambda x 1000
    assert np.allclose(log.channels["ecu.pulse_width_ms"], 3.5)  # Time_us -> ms
    assert np.allclose(log.channels["engine.manifold_temperature_K"], 303.1)  # Temperature: K x 10
    assert np.allclose(log.channels["throttle.position_pct"], 12.5)
    rc, out, _ = cli(["review", str(p), "--list-channels"], capsys)
    assert rc == 0 and "Haltech NSP CSV, 7 channels" in out and "Fuel Pressure" in out and "kPa" in out


@pytest.mark.parametrize("case", ["preamble without data", "row longer than the channel list", "bad clock"])
def test_haltech_bad_input(tmp_path, capsys, case):
    body = {"preamble without data": HALTECH,
            "row longer than the channel list": HALTECH + haltech_rows(3) + "00:00:01.000,1,2,3,4,5,6,7,8,9\n",
            "bad clock": HALTECH + haltech_rows(3) + "00:00:1x.000,1,2,3,4,5,6,7\n"}[case]
    p = tmp_path / "h.csv"
    p.write_text(body)
    rc, _, err = cli(["review", str(p), "--out", str(tmp_path / "o")], capsys)
    assert rc == 2 and "h.csv" in err and "Haltech NSP CSV" in err
    assert {"preamble without data": "no data rows", "row longer than the channel list": "disagrees with the rows",
            "bad clock": "not a clock time"}[case] in err
    assert not (tmp_path / "o").exists()


# ---------------------------------------------------------------- ECUMaster CSV


def test_ecumaster_real_against_the_csv_module():
    p = real("2025_1218_1904.csv")
    assert formats.detect(p).name == "ecumaster"
    with open(p, newline="") as fh:
        rows = list(csv.reader(fh, delimiter=";"))
    head, body = rows[0], rows[1:]
    i_rpm = head.index("engine/rpm")
    rpm = np.array([float(r[i_rpm]) if len(r) > i_rpm and r[i_rpm] else np.nan for r in body])
    log = load_log(p)
    assert log.metadata["column map"] == "ecumaster" and len(log) == len(body)
    fin = np.isfinite(rpm)
    assert np.array_equal(log.channels["engine.speed_rpm"][fin], rpm[fin])
    assert np.allclose(log.time_s, [float(r[0]) for r in body])
    assert any("engine.map_kPa" in n for n in log.notes)  # a gearbox log: the map says what it lacks


def test_ecumaster_synthetic_decimal_comma_and_held_readings(tmp_path):
    p = tmp_path / "emu.csv"
    p.write_text("TIME;engine/rpm;engine/map;sensors/lambda1\n0,00;1000;50,5;0,98\n0,02;1010;;\n0,04;1020;51,5;1,01\n")
    log = load_log(p)
    assert np.allclose(log.channels["engine.map_kPa"], [50.5, 50.5, 51.5])
    assert np.allclose(log.channels["lambda_meter.lambda"], [0.98, 0.98, 1.01])


# ---------------------------------------------------------------- RomRaider CSV


def test_romraider_real_units_from_the_names():
    p = real("romraiderlog_20251031_170713.csv")
    assert formats.detect(p).name == "romraider"
    with open(p, newline="") as fh:
        rows = list(csv.reader(fh, delimiter=";"))
    bar = np.array([float(r[3].replace(",", ".")) for r in rows[1:]])
    lam = np.array([float(r[4].replace(",", ".")) for r in rows[1:]])
    log = load_log(p)
    assert log.metadata["column map"] == "romraider_plx"
    ok = np.isfinite(log.channels["engine.map_kPa"])
    assert np.allclose(log.channels["engine.map_kPa"][ok], 100 * bar[ok])  # "(bar)" in the header -> kPa
    assert np.allclose(log.channels["lambda_meter.lambda"], lam)
    assert log.time_s[1] == pytest.approx(float(rows[2][0]) / 1000)  # "Time (msec)"


def test_romraider_file_unit_wins_over_the_map(tmp_path):
    p = tmp_path / "rr.csv"
    p.write_text("Time (msec),Engine Speed (rpm),Manifold Absolute Pressure (kPa),A/F Sensor #1 (AFR)\n"
                 "0,800,40.0,14.7\n100,900,45.0,13.23\n")
    log = load_log(p)
    assert np.allclose(log.channels["engine.map_kPa"], [40.0, 45.0])  # the map says psi; the file kPa
    assert np.allclose(log.channels["lambda_meter.lambda"], [1.0, 0.9])


# ---------------------------------------------------------------- Link LLG


def test_link_real_against_a_hand_decoding():
    p = real("linklog.llg")
    d = p.read_bytes()
    assert formats.detect(p).name == "llg"
    nt = formats.by_name("llg").read(p)
    # the channel "Engine Speed": find its block by its UTF-16 name, decode its (time, value) pairs by hand
    at = d.index("Engine Speed".encode("utf-16-le")) - 0xD7
    n = struct.unpack_from("<I", d, at + 7)[0]
    pairs = np.frombuffer(d, "<f4", 2 * n, at + 645).reshape(n, 2)
    t = nt.time_s
    for tk, vk in pairs[1:-1:25]:
        i = np.searchsorted(t, tk)
        assert t[i] == pytest.approx(tk) and nt.columns["Engine Speed"][i] == pytest.approx(vk)
    assert nt.units["MAP"] == "kPa" and nt.metadata["ECU model"]
    log = load_log(p)
    assert set(log.channels) >= {"engine.speed_rpm", "engine.map_kPa", "ecu.pulse_width_ms"}


def test_link_synthetic_channels_on_their_own_stamps(tmp_path):
    p = tmp_path / "x.llg"
    p.write_bytes(llg_bytes([("Engine Speed", "RPM", [(0.0, 1000), (0.1, 1100), (0.2, 1200)]),
                             ("MAP", "Pressure", [(0.0, 40.0), (0.15, 60.0)]), ("Lambda 1", "Lambda", [(0.05, 0.95)])]))
    nt = formats.detect(p).read(p)
    assert nt.metadata["ECU model"] == "G4X Test"
    assert np.allclose(nt.time_s, [0, 0.05, 0.1, 0.15, 0.2])
    log = load_log(p)
    assert np.allclose(log.channels["engine.map_kPa"], [40, 40, 40, 60, 60])  # held between its stamps
    assert np.isnan(log.channels["lambda_meter.lambda"][0]) and log.channels["lambda_meter.lambda"][-1] == pytest.approx(0.95)


@pytest.mark.parametrize("case", ["truncated", "wrong magic", "header without channels"])
def test_link_bad_input(tmp_path, capsys, case):
    good = llg_bytes([("Engine Speed", "RPM", [(0.0, 1000), (0.1, 1100)])])
    data = {"truncated": good[:-5], "wrong magic": good[:4] + b"xx3" + good[7:], "header without channels": good[:215 + 7207]}[case]
    p = tmp_path / "bad.llg"
    p.write_bytes(data)
    rc, _, err = cli(["review", str(p), "--out", str(tmp_path / "o")], capsys)
    assert rc == 2 and "bad.llg" in err and "Link LLG" in err and "Traceback" not in err
    assert {"truncated": "truncated", "wrong magic": "wrong magic", "header without channels": "no channel blocks"}[case] in err
    assert not (tmp_path / "o").exists()


# ---------------------------------------------------------------- Emerald LG1 + LG2


def test_emerald_real_against_a_hand_decoding():
    p = real("emerald_idle_and_rev.lg1")
    assert formats.detect(p).name == "emerald"
    rec = np.frombuffer(p.read_bytes(), dtype=[("day", "<f8"), ("slot", "<u2", (8,))])
    nt = formats.by_name("emerald").read(p)
    assert nt.metadata["channel ids"] == "19, 46, 2, 20, 1, 31, 32, 17"
    assert np.array_equal(nt.columns["RPM"], rec["slot"][:, 3])  # slot 4 = id 20 (RPM)
    assert np.allclose(nt.columns["MAP"], rec["slot"][:, 6] * 0.1)  # id 32 in mbar ([ValU] 2)
    assert np.allclose(nt.time_s, (rec["day"] - rec["day"][0]) * 86400)
    log = load_log(p.with_suffix(".lg2"))  # either file of the pair
    assert "engine.map_kPa" in log.channels and "lambda_meter.lambda" in log.channels


def test_emerald_synthetic_pressure_unit(tmp_path):
    ids = [20, 32, 46, 2, 41, 22, 19, 17]
    f = emerald_files(tmp_path, ids, [[1000 + i, 95, 147, 30, 125, 350, 90, 1400] for i in range(10)], pressure_code=1)
    log = load_log(f)
    assert np.allclose(log.channels["engine.map_kPa"], 95.0)  # [ValU] 1: kPa
    assert np.allclose(log.channels["lambda_meter.lambda"], 1.0)  # AFR 14.7
    assert np.allclose(log.channels["ecu.pulse_width_ms"], 3.5)
    assert np.allclose(np.diff(log.time_s), 0.1, atol=1e-5)


@pytest.mark.parametrize("case", ["missing lg2", "not an OLE date", "slots missing"])
def test_emerald_bad_input(tmp_path, capsys, case):
    f = emerald_files(tmp_path, [20, 32, 46, 2, 41, 22, 19, 17], [[1000, 95, 147, 30, 125, 350, 90, 1400]] * 3)
    if case == "missing lg2":
        f.with_suffix(".lg2").unlink()
    elif case == "not an OLE date":
        f.write_bytes(bytes(24) * 3)
    else:
        f.with_suffix(".lg2").write_text("[chan1]\r\n20\r\n[chan2]\r\n32\r\n")
    rc, _, err = cli(["review", str(f), "--out", str(tmp_path / "o")], capsys)
    assert rc == 2 and "Emerald" in err and "Traceback" not in err
    assert {"missing lg2": "em.lg2 is missing", "not an OLE date": "not an OLE date",
            "slots missing": "slots [1, 2]"}[case] in err
    assert not (tmp_path / "o").exists()


# ---------------------------------------------------------------- parquet


def test_parquet_bench_names_and_units(tmp_path):
    t = np.arange(50) * 0.01
    schema = pa.schema([pa.field("time_s", pa.float64()), pa.field("engine_speed_rpm", pa.float64()),
                        pa.field("boost", pa.float64(), metadata={"unit": "bar"})])
    pq.write_table(pa.table({"time_s": t, "engine_speed_rpm": 1000 + t, "boost": t}, schema=schema), tmp_path / "x.parquet")
    nt = formats.detect(tmp_path / "x.parquet").read(tmp_path / "x.parquet")
    assert nt.units["boost"] == "bar"
    log = load_log(tmp_path / "x.parquet")
    assert np.allclose(log.channels["engine.speed_rpm"], 1000 + t) and log.units["boost"] == "bar"


def test_parquet_damaged(tmp_path, capsys):
    (tmp_path / "d.parquet").write_bytes(b"PAR1" + bytes(100))
    rc, _, err = cli(["review", str(tmp_path / "d.parquet"), "--out", str(tmp_path / "o")], capsys)
    assert rc == 2 and "d.parquet" in err and "Parquet" in err and not (tmp_path / "o").exists()


# ---------------------------------------------------------------- Megasquirt CSV/SSV: a map chosen by the header


def test_megasquirt_csv_and_ssv_need_no_map():
    log = load_log(real("rtdata-20110624.csv"))
    assert log.metadata["column map"] == "megasquirt" and len(log) == 9408
    ssv = load_log(real("rtdata-20110613-1517.ssv"))
    assert ssv.metadata["column map"] == "megasquirt_ssv" and len(ssv) == 28284


# ---------------------------------------------------------------- bench review with no --map on every real log


@pytest.mark.parametrize("name", ["speeduino.mlg", "2025_1218_1904.csv", "romraiderlog_20251031_170713.csv",
                                  "linklog.llg", "emerald_idle_and_rev.lg1", "rtdata-20110624.csv",
                                  "accel-20110625-152106.csv"])
def test_review_real_log_without_map(tmp_path, capsys, name):
    p = real(name)
    rc, out, err = cli(["review", str(p), "--out", str(tmp_path / "r")], capsys)
    assert rc == 0, err
    assert "engine.speed_rpm" in out and (tmp_path / "r" / "review.html").is_file()
    if name not in ("2025_1218_1904.csv",):  # the ECUMaster sample is a gearbox log: no MAP
        assert "engine.map_kPa" in out


def test_format_sniffing_is_by_content_not_suffix(tmp_path):
    p = tmp_path / "renamed.dat"
    p.write_bytes(mlg_bytes(1, [(2, "RPM", "rpm", 1.0, 0.0)], [[1000], [1010]]))
    assert formats.detect(p).name == "mlg"
    q = tmp_path / "haltech.txt"
    q.write_text(HALTECH + haltech_rows(3))
    assert formats.detect(q).name == "haltech"


def test_a_user_map_is_strict_about_its_columns(tmp_path):
    p = tmp_path / "h.csv"
    p.write_text(HALTECH + haltech_rows(3))
    m = tmp_path / "m.toml"
    m.write_text('[time]\ncolumn = "t"\n[channels."engine.speed_rpm"]\ncolumn = "Engine RPM"\n')
    with pytest.raises(ConfigError, match="'Engine RPM'.*not in the log"):
        load_log(p, m)


# ---------------------------------------------------------------- AiM XRK (libxrk; no sample file here)


@pytest.mark.parametrize("data,words", [(b"nothing here", "wrong magic"), (b"<hCNF\x00" + bytes(40), "no channel")])
def test_xrk_bad_input(tmp_path, capsys, data, words):
    p = tmp_path / "s.xrk"
    p.write_bytes(data)
    rc, _, err = cli(["review", str(p), "--out", str(tmp_path / "o")], capsys)
    assert rc == 2 and "s.xrk" in err and "AiM XRK" in err and words in err and not (tmp_path / "o").exists()


# ---------------------------------------------------------------- MoTeC LD (synthetic, from the layout)


def ld_bytes(channels: list[tuple[str, str, int, int, int, int, int, int, np.ndarray]], n_declared=None) -> bytes:
    """An .ld file: channels (name, unit, rate Hz, class, size, shift, mul, scale, dec, raw samples)."""
    meta_at = HEAD.size
    data_at = meta_at + CHAN.size * len(channels)
    head = HEAD.pack(0x40, meta_at, data_at, 0, 0, 0, 0, 12345, b"M1", 420, 0, n_declared or len(channels),
                     b"21/06/2024", b"10:00:00", b"A. Driver", b"Test car", b"Test track", 0, b"sweep")
    metas, blobs = b"", b""
    for i, (name, unit, freq, cls, size, shift, mul, scale, dec, raw) in enumerate(channels):
        nxt = meta_at + CHAN.size * (i + 1) if i + 1 < len(channels) else 0
        prev = meta_at + CHAN.size * (i - 1) if i else 0
        dt = {(0x07, 4): "<f4", (0x03, 2): "<i2", (0x05, 4): "<i4"}[(cls, size)]
        blob = np.asarray(raw).astype(dt).tobytes()
        metas += CHAN.pack(prev, nxt, data_at + len(blobs), len(raw), 1, cls, size, freq, shift, mul, scale, dec,
                           name.encode(), name[:8].encode(), unit.encode())
        blobs += blob
    return head + metas + blobs


def test_motec_ld_synthetic(tmp_path):
    rpm = np.arange(100) * 10 + 1000
    p = tmp_path / "run.ld"
    p.write_bytes(ld_bytes([("Engine Speed", "rpm", 100, 0x05, 4, 0, 1, 1, 0, rpm),
                            ("Inlet Manifold Pressure", "kPa", 20, 0x03, 2, 0, 1, 1, 1, np.arange(20) + 400),
                            ("Exhaust Lambda", "LA", 20, 0x07, 4, 0, 1, 1, 0, np.full(20, 0.95))]))
    nt = formats.detect(p).read(p)
    assert nt.format == "MoTeC LD" and nt.metadata["venue"] == "Test track" and nt.metadata["device type"] == "M1"
    log = load_log(p)
    assert np.allclose(log.channels["engine.speed_rpm"], rpm)  # 100 Hz: the time base
    assert np.allclose(log.time_s, np.arange(100) / 100)
    assert np.allclose(log.channels["engine.map_kPa"][::5], (np.arange(20) + 400) / 10)  # dec = 1: raw x 10^-1
    assert np.allclose(log.channels["lambda_meter.lambda"], 0.95)


@pytest.mark.parametrize("case", ["truncated", "wrong marker", "no channels"])
def test_motec_ld_bad_input(tmp_path, capsys, case):
    good = ld_bytes([("Engine Speed", "rpm", 100, 0x05, 4, 0, 1, 1, 0, np.arange(100))])
    data = {"truncated": good[:-50], "wrong marker": b"\x41" + good[1:], "no channels": good[:8] + bytes(4) + good[12:]}[case]
    p = tmp_path / "bad.ld"
    p.write_bytes(data)
    rc, _, err = cli(["review", str(p), "--out", str(tmp_path / "o")], capsys)
    assert rc == 2 and "bad.ld" in err and "MoTeC LD" in err
    assert {"truncated": "truncated", "wrong marker": "wrong marker", "no channels": "no channels"}[case] in err
    assert not (tmp_path / "o").exists()
