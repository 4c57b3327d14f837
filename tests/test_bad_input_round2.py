"""Bad input, second round: each class a case of the second probe found (wrong types in the API,
numpy scalars, a closed pipe or a full standard output, deep TOML, a changed experiment kind,
unreachable demands, unbounded windows and grids). Each case gets a clear error or a named
warning, and nothing is lost."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import bench
from bench.config import ConfigError

BENCH = [sys.executable, "-m", "bench.cli"]


# ---- the library: wrong types are ConfigErrors, numpy scalars are numbers, nested tables are keys

@pytest.mark.parametrize("call, says", [
    (lambda t: bench.run(123, out=t / "r"), "experiment must be a shipped experiment's name or a TOML file's path"),
    (lambda t: bench.run("step_up", out=123), "out must be a path"),
    (lambda t: bench.load_run(5), "path must be a run folder's path"),
    (lambda t: bench.run("step_up", overrides="engine.wall_wetting.tau_s=0.5", out=t / "r"),
     "overrides must be a mapping of --set keys to values"),
    (lambda t: bench.run("step_up", overrides=["engine.wall_wetting.tau_s=0.5"], out=t / "r"),
     "overrides must be a mapping"),
    (lambda t: bench.run("step_up", overrides={"engine": {"no_such": 1}}, out=t / "r"), "engine.no_such"),
    (lambda t: bench.run("step_up", params_files=[3], out=t / "r"), "params_files entry must be a path"),
])
def test_api_wrong_types_are_config_errors(call, says, tmp_path):
    with pytest.raises(ConfigError) as e:
        call(tmp_path)
    assert says in str(e.value)
    assert not (tmp_path / "r").exists()


def test_api_takes_numpy_scalars_nested_tables_and_one_params_file(tmp_path):
    pf = tmp_path / "p.toml"
    pf.write_text("[engine.wall_wetting]\nx = 0.3\n")
    run = bench.run("step_up", overrides={"engine": {"wall_wetting": {"tau_s": np.float32(0.5)}}},
                    params_files=str(pf), out=tmp_path / "r", duration_s=np.float64(0.2), rate_Hz=np.int64(20))
    assert run.outcome == "completed"
    ww = run.info["configuration"]["engine"]["wall_wetting"]
    assert ww["tau_s"] == 0.5 and ww["x"] == 0.3


# ---- standard output: a reader that went away, a full device

def test_a_closed_pipe_ends_quietly_with_sigpipes_code(tmp_path):
    r, w = os.pipe()
    os.close(r)
    try:
        p = subprocess.run([*BENCH, "wiring"], stdout=w, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    finally:
        os.close(w)
    assert p.returncode == 141, p.stderr
    assert "Traceback" not in p.stderr and "BrokenPipe" not in p.stderr


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="no /dev/full here")
def test_a_full_standard_output_is_one_error_line(tmp_path):
    with open("/dev/full", "w") as full:
        p = subprocess.run([*BENCH, "experiments"], stdout=full, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    assert p.returncode == 1
    assert p.stderr.strip() == "bench experiments: error: cannot write to standard output: No space left on device"


# ---- configuration files and --set: deep nesting, an experiment's kind, demands the engine cannot meet

def _cli(argv, capsys):
    from bench.cli.__main__ import main

    rc = main(argv)
    return rc, capsys.readouterr()


@pytest.mark.parametrize("text", [
    "[seed]\nx = " + "[" * 5000 + "]" * 5000 + "\n",            # a 5000-deep array
    "a = " + "{b = " * 3000 + "1" + "}" * 3000 + "\n",           # 3000-deep inline tables
    "[" + ".".join(["a"] * 5000) + "]\nx = 1\n",                   # a 5000-deep dotted header
])
def test_deeply_nested_toml_is_a_config_error(text, tmp_path, capsys):
    f = tmp_path / "deep.toml"
    f.write_text(text)
    rc, io = _cli(["run", "step_up", "--params", str(f), "--out", str(tmp_path / "r")], capsys)
    assert rc == 2
    assert f"{f}: tables, arrays or inline tables nested more than 16 deep" in io.err
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("how", ["params", "set"])
def test_an_experiments_kind_changes_only_by_choosing_another(how, tmp_path, capsys):
    f = tmp_path / "kind.toml"
    f.write_text('[experiment]\nkind = "tes"\n')
    extra = ["--params", str(f)] if how == "params" else ["--set", "experiment.kind=tes"]
    rc, io = _cli(["run", "step_up", *extra, "--out", str(tmp_path / "r")], capsys)
    assert rc == 2
    assert "'step_up' is a 'torque_step' experiment; kind = 'tes' would be another experiment" in io.err
    assert "tes_rising" in io.err  # the experiments of that kind are named
    assert not (tmp_path / "r").exists()


def test_the_same_kind_set_again_is_accepted():
    from bench.params import load_params

    assert load_params("step_up", ["experiment.kind=torque_step"]).experiment.kind == "torque_step"


def test_a_torque_demand_above_full_load_is_refused(tmp_path, capsys):
    from bench.engine.model import SIEngine
    from bench.params import load_params

    p = load_params("step_up", [])
    wot = SIEngine(p.engine).max_torque_Nm(p.experiment.speed_rpm)  # the steady state at wide-open throttle
    rc, io = _cli(["run", "step_up", "--set", "experiment.torque_to_Nm=400", "--out", str(tmp_path / "r")], capsys)
    assert rc == 2
    assert "the torque demand reaches 400 Nm, but the engine gives at most" in io.err
    assert f"{wot:.1f} Nm at 2000 rpm" in io.err
    assert not (tmp_path / "r").exists()


# ---- sweeps and maps: bounds on what one request may ask for

@pytest.mark.parametrize("argv, says", [
    (["map", "--average-s", "1e6"], "--average-s 1e+06: at most 600 s"),
    (["map", "--settle-max-s", "1e7"], "--settle-max-s 1e+07: at most 3600 s"),
    (["sweep", "border", "--settle-s", "1e6"], "--settle-s 1e+06: the settling time is 0 .. 600 s"),
    (["sweep", "border", "--periods", "100000"], "--periods 100000: the load periods counted per point are 2 .. 100"),
    (["sweep", "border", "--tol-Hz", "1e-12"], "--tol-Hz 1e-12: the bisection tolerance is at least 0.0001 Hz"),
    (["sweep", "grid", "step_up", "engine.wall_wetting.tau_s=0.1:1:100000", "engine.wall_wetting.x=0.1:0.5:100000"],
     "the grid 100000 x 100000 has more than 1,000,000 points"),
    (["sweep", "grid", "step_up", "engine.wall_wetting.tau_s=0.1:1:2", "--samples", "10000000"],
     "--samples 10000000: at most 1,000,000 points"),
    (["sweep", "grid", "step_up", "engine.wall_wetting.tau_s=0.5,1", "--metric", "engine.lambda:mean@2.97:2.99",
      "--duration-s", "3"], "the window 2.97..2.99 s holds no logged sample (the runs log at 20 Hz"),
])
def test_sweep_and_map_requests_are_bounded(argv, says, tmp_path, capsys):
    rc, io = _cli([*argv, "--out", str(tmp_path / "o")], capsys)
    assert rc == 2, io.err
    assert says in io.err
    assert not (tmp_path / "o").exists()


def test_tes_report_of_a_run_without_a_bag_says_why(tmp_path, capsys):
    rc, io = _cli(["run", "step_up", "--duration", "0.2", "--out", str(tmp_path / "r"), "--quiet"], capsys)
    assert rc == 0
    rc, io = _cli(["tes", "report", str(tmp_path / "r")], capsys)
    assert rc == 2
    assert "a 'torque_step' run (experiment 'step_up') has no sampling valve or bag" in io.err
    assert "bag.json: file not found" not in io.err


# ---- column maps and engine map CSVs: options validated, with messages that name the cause

LOG = "time_s,rpm,map,lam\n" + "".join(f"{k * 0.05:.2f},{2000 + k},{50 + k % 7},{1 + 0.01 * (k % 5)}\n"
                                       for k in range(60))
CH = '[channels."engine.speed_rpm"]\ncolumn = "rpm"\n'


@pytest.mark.parametrize("cmap, says", [
    ('[file]\nencoding = "rot13"\n[time]\ncolumn = "time_s"\n' + CH,
     "file.encoding: 'rot13' is a codec of bytes or text, not a text encoding"),
    ('[file]\nencoding = "base64"\n[time]\ncolumn = "time_s"\n' + CH, "'base64' is a codec of bytes or text"),
    ('[file]\ndelimiter = "\\n"\n[time]\ncolumn = "time_s"\n' + CH, "file.delimiter: '\\n' is a line end"),
    ('[file]\ndelimiter = \'"\'\n[time]\ncolumn = "time_s"\n' + CH, "is CSV's quote character"),
    ('[time]\ncolumn = "time_s"\nscale = -1\n' + CH, "time.scale = -1: must be > 0"),
    ('[time]\ncolumn = "time_s"\nunit = "min"\nscale = 1e300\n' + CH, "time.scale = 1e+300: must be a finite number"),
    ('[time]\ncolumn = "time_s"\n[[channels]]\ncolumn = "rpm"\n', "[[channels]] is an array of tables"),
    ('[time]\ncolumn = "time_s"\n' + CH + "scale = 0\n", "channels.engine.speed_rpm.scale = 0"),
    ('[time]\ncolumn = "time_s"\n' + CH + "[validate]\nbogus = 1\n", "bogus"),
    ('[file]\nencoding = "utf-16"\n[time]\ncolumn = "time_s"\n' + CH,
     "the column map says [file] encoding = 'utf-16', but the file has no byte-order mark"),
])
def test_column_map_options_are_checked(cmap, says, tmp_path, capsys):
    (tmp_path / "log.csv").write_text(LOG)
    (tmp_path / "m.toml").write_text(cmap)
    rc, io = _cli(["review", str(tmp_path / "log.csv"), "--map", str(tmp_path / "m.toml"),
                   "--out", str(tmp_path / "o")], capsys)
    assert rc == 2, io.err
    assert "Traceback" not in io.err
    assert says in io.err
    assert not (tmp_path / "o").exists()


def _engine_map_csv(tmp_path) -> tuple[str, list[str]]:
    from bench.engine.params import EngineParams

    ship = Path(EngineParams().map_csv) if EngineParams().map_csv else None
    if ship is None or not ship.is_file():
        from bench.engine import stationary_map

        ship = Path(stationary_map.__file__).parent / "data" / "b234_stationary.csv"
    lines = [ln for ln in ship.read_text(encoding="utf-8").splitlines() if ln and not ln.startswith("#")]
    return lines[0], lines[1:]


def test_an_excel_map_with_a_bom_and_trailing_commas_loads_as_the_same_map(tmp_path):
    from bench.engine.stationary_map import load_map

    head, rows = _engine_map_csv(tmp_path)
    plain = tmp_path / "plain.csv"
    plain.write_text("\n".join([head, *rows]) + "\n")
    excel = tmp_path / "excel.csv"
    excel.write_bytes(b"\xef\xbb\xbf" + ("\r\n".join([head + ",,", *(r + ",," for r in rows)]) + "\r\n").encode())
    a, b = load_map(plain, 14.6, 2.3e-3), load_map(excel, 14.6, 2.3e-3)
    assert np.array_equal(a.torque_Nm, b.torque_Nm) and np.array_equal(a.air_flow_gps, b.air_flow_gps)


def test_an_engine_map_with_a_duplicated_column_names_it(tmp_path):
    from bench.config import ConfigError
    from bench.engine.stationary_map import load_map

    head, rows = _engine_map_csv(tmp_path)
    cols = head.split(",")
    k = cols.index("torque_Nm")
    dup = tmp_path / "dup.csv"
    dup.write_text("\n".join([",".join(cols + ["torque_Nm"]), *(r + "," + r.split(",")[k] for r in rows)]) + "\n")
    with pytest.raises(ConfigError, match=r"column 'torque_Nm' appears twice in the header \(columns "
                                          rf"{k + 1} and {len(cols) + 1}\)"):
        load_map(dup, 14.6, 2.3e-3)


# ---- review: a smooth signal at its logged resolution is not a clipped sensor

def _lambda_log(lam: np.ndarray, dt: float = 0.01):
    from bench.review.logs import Log

    t = np.arange(lam.size) * dt
    return Log("l", t, {"lambda_meter.lambda": lam, "engine.speed_rpm": np.full(lam.size, 2000.0)})


def test_a_clean_sine_at_four_decimals_is_not_called_clipped():
    from bench.review.summary import lambda_excursions

    t = np.arange(6000) * 0.01  # 60 s at 100 Hz, 0.1 Hz: 6 crests, each ~0.2 s at its 4-decimal peak
    ex = lambda_excursions(_lambda_log(np.round(1.0 + 0.03 * np.sin(2 * np.pi * 0.1 * t), 4)))
    assert ex["at_max_s"] < 1.0 and ex["at_min_s"] < 1.0


def test_a_sensor_held_at_its_floor_is_still_called_clipped():
    from bench.review.summary import lambda_excursions

    t = np.arange(6000) * 0.01
    lam = np.round(1.0 + 0.03 * np.sin(2 * np.pi * 0.1 * t), 4)
    lam[2000:2300] = 0.65  # 3 s at the wideband's floor (overrun fuel cut-off)
    ex = lambda_excursions(_lambda_log(lam))
    assert ex["at_min_s"] == pytest.approx(3.0, abs=0.011)


def test_overwrite_clears_a_run_folder_holding_its_own_tes_report(tmp_path, capsys):
    """``bench tes report RUN`` draws its plots into the run folder; ``--overwrite`` of that folder
    is a rerun of the same run, and the plots are the run's own, not a user's files."""
    out = str(tmp_path / "r")
    rc, io = _cli(["run", "tes_rising", "--duration", "12", "--out", out, "--quiet"], capsys)
    assert rc == 0, io.err
    rc, io = _cli(["tes", "report", out], capsys)
    assert rc == 0, io.err
    assert (tmp_path / "r" / "tes_loop.png").is_file()
    rc, io = _cli(["run", "tes_rising", "--duration", "12", "--out", out, "--overwrite", "--quiet"], capsys)
    assert rc == 0, io.err
    assert not (tmp_path / "r" / "tes_loop.png").exists()  # cleared with the run it was drawn from


# ---- logs: a name that is not the format, a foreign MDF4's channels, a log too big to read whole

def test_a_csv_named_dat_is_read_as_text(tmp_path, capsys):
    log = tmp_path / "log.dat"
    log.write_text(LOG)
    (tmp_path / "m.toml").write_text('[time]\ncolumn = "time_s"\n' + CH)
    rc, io = _cli(["review", str(log), "--map", str(tmp_path / "m.toml"), "--out", str(tmp_path / "o")], capsys)
    assert rc == 0, io.err


def _foreign_mf4(path, with_time_channel: bool):
    from asammdf import MDF, Signal

    t = np.arange(200) * 0.01
    sigs = [Signal(2000 + 10 * np.sin(t), t, name="rpm", unit="rpm")]
    if with_time_channel:  # a data channel that happens to be called time_s (random values, not a time base)
        sigs.append(Signal(np.random.default_rng(1).uniform(0, 100, t.size), t, name="time_s", unit="s"))
    mdf = MDF(version="4.10")
    mdf.append(sigs)
    mdf.save(path, overwrite=True)
    mdf.close()


@pytest.mark.parametrize("with_map", [False, True])
def test_a_foreign_mdf4_is_read_on_its_master_not_a_channel_named_time_s(with_map, tmp_path, capsys):
    f = tmp_path / "foreign.mf4"
    _foreign_mf4(f, with_time_channel=True)
    argv = ["review", str(f), "--out", str(tmp_path / "o")]
    if with_map:  # an MDF4 map needs no [time]: the file's master channel is the time base
        (tmp_path / "m.toml").write_text(CH)
        argv += ["--map", str(tmp_path / "m.toml")]
    rc, io = _cli(argv, capsys)
    assert rc == 0, io.err
    assert "time goes backwards" not in io.err


def test_a_text_log_map_without_time_says_a_text_log_needs_one(tmp_path, capsys):
    (tmp_path / "log.csv").write_text(LOG)
    (tmp_path / "m.toml").write_text(CH)
    rc, io = _cli(["review", str(tmp_path / "log.csv"), "--map", str(tmp_path / "m.toml"), "--out",
                   str(tmp_path / "o")], capsys)
    assert rc == 2 and "a text log (log.csv) has no time base of its own" in io.err


def test_a_big_binary_text_log_is_refused_from_its_head(tmp_path, capsys):
    big = tmp_path / "big.csv"
    big.write_text("time_s,rpm\n0,1000\n0.05,1001\n")
    os.truncate(big, 100 << 20)  # sparse: 100 MiB of NUL after three lines (no disk used)
    rc, io = _cli(["review", str(big), "--out", str(tmp_path / "o")], capsys)
    assert rc == 2 and "not a text file: binary data (a NUL byte at offset 28)" in io.err
    assert not (tmp_path / "o").exists()


def test_a_line_csv_cannot_split_names_the_file(tmp_path, capsys):
    f = tmp_path / "hdr.csv"
    f.write_bytes(b"time_s," + b"x" * (1 << 18) + b"\n0,1\n")
    rc, io = _cli(["review", str(f), "--out", str(tmp_path / "o")], capsys)
    assert rc == 2 and f"{f}: a line is not a row of delimited text" in io.err and "Traceback" not in io.err
