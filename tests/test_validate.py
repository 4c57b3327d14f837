"""bench validate (SPEC 12): the lambda path driven by a log, the fit, the report, the errors."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from bench.cli.__main__ import main as bench_main
from bench.config import ConfigError
from bench.params import load_params
from bench.review import column_map as cm
from bench.review.logs import Log, load_log
from bench.run_config import RunConfig
from bench.runner import run_experiment
from bench.validate import DEFAULT_FIT, MAP_FIT, PathParams, ValidateOptions, parse_options, quasi_stationary, run_validation, simulate
from bench.validate.validation import exhaust_density_kgpm3

MS_LOG = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "msqdev_vw16v" / "rtdata-20110624.csv"
AFS = 14.6
TRUTH = {"x": 0.25, "tau_s": 0.6, "sensor_tau_s": 0.15, "exhaust_volume_l": 4.0}


# ------------------------------------------------------------------ the lambda path itself
def _grid(T=6.0, dt=0.005):
    t = np.arange(0.0, T, dt)
    return t, np.full(t.size, 2000 * math.pi / 30), np.full(t.size, 50.0)


def test_fuel_is_conserved_through_the_film_and_steady_state_is_stoichiometric():
    t, om, p = _grid(20.0)
    air = np.where((t > 2) & (t < 8), 0.02, 0.01)
    fuel = air / AFS
    tr = simulate(t, om, p, air, fuel, PathParams(x=0.4, tau_s=1.5), 0.01, AFS)
    dt = t[1] - t[0]
    # what went in is what reached the cylinders, plus what the film still holds (film settles by t = 20 s)
    assert np.sum(tr.fuel_cylinder_kgps[1:]) * dt == pytest.approx(np.sum(fuel[1:]) * dt, rel=2e-3)
    assert tr.lambda_cylinder[-1] == pytest.approx(1.0, abs=5e-4)  # film still e^-8 from settled
    assert tr.lambda_meter[-1] == pytest.approx(1.0, abs=5e-4)
    # a tip-in goes lean, a tip-out rich (wall wetting, thesis 5.6)
    assert tr.lambda_cylinder[t.searchsorted(2.0) + 1] > 1.1
    assert tr.lambda_cylinder[t.searchsorted(8.0) + 1] < 0.9


def test_lean_step_in_cylinder_matches_the_film_equations():
    t, om, p = _grid()
    air = np.where(t < 1.0, 0.01, 0.02)
    tr = simulate(t, om, p, air, air / AFS, PathParams(x=0.3, tau_s=1.0), 0.01, AFS)
    k = t.searchsorted(1.0)
    # first step after the doubling: (1 - X) of the new fuel + the old film's evaporation X * old fuel
    assert tr.lambda_cylinder[k] == pytest.approx(2.0 / (0.7 * 2.0 + 0.3 * 1.0), rel=5e-3)


def test_delays_add_up_cycle_transport_dead_time():
    t, om, p = _grid(3.0, 0.001)
    air = np.full(t.size, 0.01)
    fuel = np.where(t < 1.0, air / AFS, air / AFS / 1.2)  # lean step of the fuel, no film
    pp = PathParams(x=0.0, tau_s=1.0, sensor_tau_s=1e-3, transport_delay_s=0.1, dead_time_s=0.05)
    m_exh = 0.01 * (1 + 1 / AFS)
    tr = simulate(t, om, p, air, fuel, pp, m_ref_kgps=m_exh, afs=AFS)
    cycle = 4 * math.pi / om[0]
    arrive = t[np.argmax(tr.lambda_meter > 1.1)]
    assert arrive == pytest.approx(1.0 + cycle + 0.1 + 0.05, abs=0.004)


def test_without_film_and_delays_the_model_is_the_quasi_stationary_baseline():
    t, om, p = _grid()
    rng = np.random.default_rng(0)
    air = 0.01 + 0.005 * np.sin(t)
    fuel = air / AFS * (1 + 0.05 * rng.standard_normal(t.size))
    pp = PathParams(x=0.0, sensor_tau_s=1e-6, transport_delay_s=0.0, dead_time_s=0.0, meter_min=0.0)
    om0 = np.full(t.size, 1e6)  # cycle delay ~ 0
    tr = simulate(t, om0, p, air, fuel, pp, 0.01, AFS)
    np.testing.assert_allclose(tr.lambda_meter[1:], quasi_stationary(air, fuel, 1.0, AFS)[1:], rtol=1e-3)


@pytest.mark.parametrize("closed", [True, False])
def test_the_model_ecu_starts_settled_with_its_errors(closed):
    # sample 0 is the settled state (bench.engine.ecu.settle, as the engine's reset): with the loop
    # closed the correction that gives lambda 1, open loop the lambda its errors give; the first
    # second holds the state the path settles to (on average over the switching loop's cycle)
    from bench.validate.model import EcuModel

    t, om, p = _grid(4.0, 0.001)
    air = np.full(t.size, 0.01)
    ecu = EcuModel(afs=AFS, eta_v_error=1.1, closed_loop=closed)
    tr = simulate(t, om, p, air, None, PathParams(fuel_scale=1.05), 0.01, AFS, ecu=ecu)
    lam = tr.lambda_cylinder
    first, settled = lam[t < 1.0].mean(), lam[t > 3.0].mean()
    want = 1.0 if closed else 1.0 / (1.1 * 1.05)
    assert first == pytest.approx(want, abs=3e-3) and settled == pytest.approx(want, abs=3e-3)
    # the map-only baseline is the same open-loop ECU (its metering, eq. 5.14, and eq. 5.15)
    assert quasi_stationary(air, None, 1.05, AFS, eta_v_error=1.1)[0] == pytest.approx(1.0 / (1.1 * 1.05), rel=1e-12)
    if not closed:
        assert np.ptp(lam) < 1e-9


# ------------------------------------------------------------------ a log the bench writes itself
@pytest.fixture(scope="module")
def bench_log(tmp_path_factory):
    over = [f"engine.wall_wetting.x={TRUTH['x']}", f"engine.wall_wetting.tau_s={TRUTH['tau_s']}",
            f"lambda_meter.tau_s={TRUTH['sensor_tau_s']}", f"engine.lambda_path.exhaust_volume_l={TRUTH['exhaust_volume_l']}"]
    params = load_params("tes_rising", over)
    out = tmp_path_factory.mktemp("synth") / "run"
    run_experiment(params, RunConfig(out=out, duration_s=30.0, rate_Hz=100.0))
    return out, params


def test_fit_recovers_known_film_sensor_and_delay_from_a_noisy_bench_log(bench_log):
    run_dir, params = bench_log
    log = load_log(run_dir)
    rng = np.random.default_rng(7)
    log.channels["lambda_meter.lambda"] = log.channels["lambda_meter.lambda"] + rng.normal(0.0, 0.004, len(log))
    # start the fit from the bench defaults, not from the truth
    v = run_validation(log, load_params("tes_rising"), ValidateOptions(), do_fit=True, fit_names=DEFAULT_FIT)
    f = v.fit
    transport_true = TRUTH["exhaust_volume_l"] * 1e-3 * exhaust_density_kgpm3(params) / v.inputs.m_ref_kgps
    assert f.params.x == pytest.approx(TRUTH["x"], abs=0.03)
    assert f.params.tau_s == pytest.approx(TRUTH["tau_s"], rel=0.10)
    assert f.params.sensor_tau_s == pytest.approx(TRUTH["sensor_tau_s"], rel=0.15)
    assert f.params.transport_delay_s == pytest.approx(transport_true, rel=0.10)
    assert f.params.fuel_scale == pytest.approx(1.0, abs=0.01)
    for n in f.names:
        assert 0.0 < f.sigma[n] < math.inf
    # held-out error at the noise level, far below the map-only baseline
    assert v.metrics["model"]["test"]["rmse"] < 0.008
    assert v.metrics["model"]["test"]["rmse"] < 0.2 * v.metrics["baseline"]["test"]["rmse"]
    assert v.metrics["model"]["test"]["best_lag_s"] == pytest.approx(0.0, abs=0.02)


def test_fit_recovers_film_parameters_that_depend_on_manifold_pressure(tmp_path):
    """--wall-wetting map: X = X0 + dX/dp (p - p_ref), tau = tau0 (p / p_ref)^a (bench.engine.core.film_params)."""
    over = ["engine.wall_wetting.x=0.25", "engine.wall_wetting.tau_s=0.6", "engine.wall_wetting.x_per_kPa=0.004",
            "engine.wall_wetting.tau_map_exponent=1.0", "lambda_meter.tau_s=0.15", "engine.lambda_path.exhaust_volume_l=4.0"]
    run_experiment(load_params("tes_rising", over), RunConfig(out=tmp_path / "run", duration_s=30.0, rate_Hz=100.0))
    log = load_log(tmp_path / "run")
    log.channels["lambda_meter.lambda"] += np.random.default_rng(3).normal(0.0, 0.004, len(log))
    f = run_validation(log, load_params("tes_rising"), ValidateOptions(), do_fit=True, fit_names=MAP_FIT).fit
    assert f.params.x == pytest.approx(0.25, abs=0.03)
    assert f.params.tau_s == pytest.approx(0.6, rel=0.10)
    assert f.params.x_per_kPa == pytest.approx(0.004, rel=0.15)
    assert f.params.tau_map_exponent == pytest.approx(1.0, abs=0.15)
    assert f.params.sensor_tau_s == pytest.approx(0.15, rel=0.15)


def test_cli_writes_the_report_and_a_parameter_file_bench_run_accepts(bench_log, tmp_path, capsys):
    run_dir, _ = bench_log
    out = tmp_path / "val"
    assert bench_main(["validate", str(run_dir), "--fit", "--train-until", "20", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "RMSE held-out" in printed and "tau_s" in printed
    for f in ("metrics.md", "metrics.json", "lambda_overlay.png", "validate.rrd", "fitted.toml"):
        assert (out / f).stat().st_size > 0, f
    d = json.loads((out / "metrics.json").read_text())
    assert d["split_s"] == 20.0 and set(d["fit"]["parameters"]) == set(DEFAULT_FIT)
    p = load_params("step_up", extra_files=[out / "fitted.toml"])
    assert p.engine.wall_wetting.x == pytest.approx(d["fit"]["parameters"]["x"]["value"], rel=1e-5)
    assert p.lambda_meter.tau_s == pytest.approx(d["fit"]["parameters"]["sensor_tau_s"]["value"], rel=1e-5)
    assert p.engine.lambda_path.exhaust_volume_l == pytest.approx(TRUTH["exhaust_volume_l"], rel=0.1)
    from bench.rerun_sink import read_rrd

    series = read_rrd(out / "validate.rrd")
    assert {"log/lambda_meter/lambda", "model/lambda_meter/lambda", "baseline/lambda_meter/lambda"} <= set(series)


def test_without_fit_the_true_parameters_reproduce_the_bench_log(bench_log):
    run_dir, params = bench_log
    v = run_validation(load_log(run_dir), params, ValidateOptions())
    assert v.fit is None
    assert v.metrics["model"]["all"]["rmse"] < 0.01
    assert v.metrics["model"]["all"]["correlation"] > 0.99


@pytest.mark.parametrize("air,fuel", [("speed_density", "ecu"), ("throttle", "ecu"), ("logged", "logged")])
def test_every_air_and_fuel_source_reproduces_the_bench_log(bench_log, air, fuel):
    """The model's ECU (closed-loop switching controller included) and the throttle model
    rebuild the bench's own lambda from speed and MAP or throttle alone."""
    from dataclasses import replace

    run_dir, params = bench_log
    v = run_validation(load_log(run_dir), params, replace(ValidateOptions(), air=air, fuel=fuel))
    assert v.inputs.sources["air"].startswith({"speed_density": "speed density", "throttle": "throttle model",
                                                "logged": "logged"}[air])
    assert v.metrics["model"]["all"]["rmse"] < 0.003
    assert v.metrics["model"]["all"]["rmse"] < 0.1 * v.metrics["baseline"]["all"]["rmse"]


# ------------------------------------------------------------------ bad input
def _write_csv(path: Path, cols: dict[str, np.ndarray]) -> Path:
    names = list(cols)
    rows = np.c_[tuple(cols[n] for n in names)]
    path.write_text(",".join(names) + "\n" + "\n".join(",".join(f"{v:.6g}" for v in r) for r in rows) + "\n")
    return path


def test_log_without_lambda_is_a_clear_error(tmp_path, capsys):
    t = np.arange(0, 20, 0.02)
    f = _write_csv(tmp_path / "nolam.csv", {"time_s": t, "engine.speed_rpm": np.full(t.size, 2000.0),
                                             "engine.map_kPa": np.full(t.size, 50.0)})
    with pytest.raises(ConfigError, match="no lambda channel.*lambda_meter.lambda"):
        run_validation(load_log(f), load_params(), ValidateOptions())
    assert bench_main(["validate", str(f), "--out", str(tmp_path / "o")]) == 2
    assert "no lambda channel" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_map_naming_a_missing_column_is_a_clear_error(tmp_path, capsys):
    t = np.arange(0, 20, 0.02)
    f = _write_csv(tmp_path / "ms.csv", {"localtime": t, "rpm": np.full(t.size, 2000.0), "map": np.full(t.size, 50.0)})
    assert bench_main(["validate", str(f), "--map", "megasquirt", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "'tps'" in err or "'afr1'" in err or "'pulseWidth1'" in err
    assert "is not in the log" in err


def test_log_too_short_to_fit_is_a_clear_error(bench_log, tmp_path):
    run_dir, params = bench_log
    full = load_log(run_dir)
    keep = full.time_s < full.time_s[0] + 3.0
    short = Log("short", full.time_s[keep], {k: v[keep] for k, v in full.channels.items()}, source="short")
    with pytest.raises(ConfigError, match="usable samples"):
        run_validation(short, params, ValidateOptions(), do_fit=True, fit_names=DEFAULT_FIT)
    with pytest.raises(ConfigError, match="too short"):
        run_validation(Log("tiny", full.time_s[:2], {k: v[:2] for k, v in full.channels.items()}), params, ValidateOptions())


def test_bad_fit_parameter_names_and_split_are_clear_errors(bench_log, capsys):
    run_dir, _ = bench_log
    assert bench_main(["validate", str(run_dir), "--fit", "--fit-params", "x,tau"]) == 2
    assert "allowed: x, tau_s" in capsys.readouterr().err
    assert bench_main(["validate", str(run_dir), "--train-until", "1e6"]) == 2
    assert "inside the log's time span" in capsys.readouterr().err


# ------------------------------------------------------------------ the real Megasquirt log
@pytest.mark.skipif(not MS_LOG.is_file(), reason="../shared/data/msqdev_vw16v is not present")
def test_megasquirt_fitted_model_beats_the_quasi_stationary_baseline_on_the_held_out_half(tmp_path):
    m = cm.load("megasquirt")
    opt = parse_options(m.validate, m.source)
    params = load_params(None, base=opt.parameters)
    log = load_log(MS_LOG, "megasquirt")
    v = run_validation(log, params, opt, do_fit=True, fit_names=DEFAULT_FIT, default_fit=True)
    assert v.split_s == pytest.approx(0.5 * (log.time_s[0] + log.time_s[-1]))
    assert v.test.sum() > 2000 and v.train.sum() > 2000
    mt, bt = v.metrics["model"]["test"], v.metrics["baseline"]["test"]
    assert mt["rmse"] < bt["rmse"]
    assert mt["correlation"] > bt["correlation"]
    assert len(v.transients) >= 5
    assert v.transient_summary["model"]["mean_abs_peak_error"] < v.transient_summary["baseline"]["mean_abs_peak_error"]


def test_set_validate_options_on_the_command_line_and_the_report_names_them(bench_log, tmp_path, capsys):
    """--set validate.KEY=VALUE sets how the log is used, as a column map's [validate] does;
    the report says how many samples each rule left out and which option changes it."""
    run_dir, _ = bench_log
    out = tmp_path / "val"
    assert bench_main(["validate", str(run_dir), "--set", "validate.warmup_s=5", "--set", "validate.lambda_max=1.02",
                       "--set", "engine.wall_wetting.tau_s=0.6", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "samples not compared:" in printed and "warm-up (first 5 s)" in printed
    d = json.loads((out / "metrics.json").read_text())
    ex = d["excluded_samples"]
    assert ex["warm-up (first 5 s)"] > 0 and "lambda outside [0.6, 1.02]" in ex
    assert sum(ex.values()) + d["usable_samples"]["train"] + d["usable_samples"]["test"] == d["samples"]
    assert d["exclusion_options"]["warm-up (first 5 s)"].startswith("--set validate.warmup_s=...")
    assert d["parameters"]["used"]["tau_s"] == pytest.approx(0.6)  # the bench --set still reaches the parameters
    md = (out / "metrics.md").read_text()
    assert "- warm-up (first 5 s): " in md and "change with --set validate.warmup_s=..." in md
    assert d["log_values_left_out"] == {}  # the bench's own log has nothing implausible


def test_a_rail_is_a_value_the_meter_sits_at_not_the_neighbourhood_of_the_extremes(tmp_path):
    """A clean bench log (lambda 0.993 .. 1.010, each extreme logged once) has no rail; the same log
    with its meter railing at a floor (every reading below it logged as it) has one, and only the
    samples on it are left out; the Megasquirt log's wideband floor (AFR 8.1, 989 samples) is one."""
    import csv

    from bench.validate.inputs import _rails

    run = tmp_path / "clean"
    assert bench_main(["run", "sine_load", "--set", "engine.wall_wetting.tau_s=0.5", "--set",
                       "experiment.frequency_Hz=0.1", "--out", str(run), "--quiet", "--rerun", "off"]) == 0
    assert bench_main(["validate", str(run), "--out", str(tmp_path / "v_clean")]) == 0
    excluded = json.loads((tmp_path / "v_clean" / "metrics.json").read_text())["excluded_samples"]
    assert excluded["lambda on a sensor rail"] == 0
    rows = list(csv.reader((run / "measurement.csv").open()))
    col = rows[0].index("lambda_meter.lambda")
    lam = np.array([float(r[col]) for r in rows[1:]])
    floor = float(np.sort(lam)[len(lam) // 4])  # a meter railing at its lower quartile
    for r in rows[1:]:
        r[col] = repr(max(float(r[col]), floor))
    railed = tmp_path / "railed"
    railed.mkdir()
    with (railed / "measurement.csv").open("w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    assert _rails(np.maximum(lam, floor), 0.005) == (floor, math.inf)
    assert bench_main(["validate", str(railed / "measurement.csv"), "--out", str(tmp_path / "v_rail"),
                       "--set", "validate.warmup_s=0"]) == 0
    excluded = json.loads((tmp_path / "v_rail" / "metrics.json").read_text())["excluded_samples"]
    assert excluded["lambda on a sensor rail"] == int(np.sum(lam <= floor))
    if MS_LOG.is_file():
        log = load_log(MS_LOG, "megasquirt")
        ms = log.channels["lambda_meter.lambda"]
        lo, hi = _rails(ms, 0.005)
        assert lo == pytest.approx(8.1 / 14.7) and hi == math.inf and int(np.sum(ms == lo)) == 989
