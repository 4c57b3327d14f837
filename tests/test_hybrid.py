"""Hybrid drive cycles (SPEC 22): cycle files, the best-efficiency line, the energy book
closed over a cycle, eq. 2 at tau_ice = 0, distance and the driver's band, the bench in the loop.

The runs use a 60 s synthetic cycle written here; the shipped named cycles are checked against
their regulations in tests/test_drive_cycles.py."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.config import ConfigError
from bench.hybrid.cycle import load_csv, load_cycle
from bench.hybrid.params import CycleParams
from bench.params import load_params
from bench.run_config import RunConfig
from bench.runner import run_experiment
from bench.sinks import SampleCollector

SIGS = ("engine.torque_Nm", "engine.speed_rpm", "engine.fuel_injected_gps", "vehicle.speed_kmh",
        "cycle.speed_ref_kmh", "hybrid.ice_power_request_W", "hybrid.ice_power_demand_W", "hybrid.ice_power_W",
        "hybrid.soc", "hybrid.tractive_power_W", "brake.speed_setpoint_rpm", "hybrid.ice_speed_setpoint_rpm",
        "hybrid.ice_torque_demand_Nm", "engine.lambda", "hybrid.battery_throughput_kWh")


def synthetic(path):
    """0 -> 50 km/h in 10 s, a swell to 60 km/h, braking to a stop, standing: 60 s."""
    rows = ["time_s,speed_kmh"]
    for t in range(61):
        if t < 5:
            v = 0.0
        elif t < 15:
            v = (t - 5) * 5.0
        elif t < 35:
            v = 50.0 + 10.0 * math.sin((t - 15) / 20 * math.pi)
        elif t < 50:
            v = 50.0 - (t - 35) * 50.0 / 15.0
        else:
            v = 0.0
        rows.append(f"{t},{max(v, 0.0):.3f}")
    path.write_text("\n".join(rows) + "\n")
    return path


@pytest.fixture(scope="module")
def cycle_csv(tmp_path_factory):
    return synthetic(tmp_path_factory.mktemp("cycle") / "synth.csv")


def run(cycle_csv, *sets, rate_Hz=100.0):
    p = load_params("cycle", [f"cycle.csv={cycle_csv}", *sets])
    col = SampleCollector(SIGS)
    res = run_experiment(p, RunConfig(write_files=False, rate_Hz=rate_Hz), sinks=(col,))
    assert res.outcome == "completed", res.reason
    t, c = col.arrays()
    return res, res.bench.parts["hybrid"].report(), t, c


@pytest.fixture(scope="module")
def series(cycle_csv):
    return run(cycle_csv, "hybrid.topology=series")


@pytest.fixture(scope="module")
def parallel(cycle_csv):
    return run(cycle_csv, "hybrid.topology=parallel")


# ------------------------------------------------------------------ cycle files
def test_cycle_csv_schema_and_errors(tmp_path):
    good = tmp_path / "g.csv"
    good.write_bytes(b"\xef\xbb\xbf\"Test Time, secs\",\"Target Speed, mph\"\n0,0\n1,10\n2,0\n")
    c = load_csv(good)
    assert c.speed_mps[1] == pytest.approx(4.4704) and c.duration_s == 2.0
    cases = {
        "time,speed\n0,0\n1,1\n": "header",
        "time_s,speed_kmh\n0,0\n1,1\n1,2\n": "rise strictly",
        "time_s,speed_kmh\n0,0\n1,-1\n2,0\n": "negative",
        "time_s,speed_kmh\n1,0\n2,1\n3,0\n": "starts at 0",
        "time_s,speed_kmh\n0,0\n1,x\n2,0\n": "not two numbers",
        "time_s,speed_kmh\n0,0\n": "at least two rows",
    }
    for i, (text, msg) in enumerate(cases.items()):
        f = tmp_path / f"bad{i}.csv"
        f.write_text(text)
        with pytest.raises(ConfigError, match=msg):
            load_csv(f)
    with pytest.raises(ConfigError, match="not found"):
        load_csv(tmp_path / "none.csv")
    with pytest.raises(ConfigError, match="known"):
        load_cycle(CycleParams(name="NOPE"))


def test_named_cycles_as_published():
    # WLTC class 3b: 1800 s, 23.27 km; US06: 600 s, 12.9 km (app. F: 12.8 km, 130 km/h)
    w, u = load_cycle(CycleParams(name="WLTC")), load_cycle(CycleParams(name="US06"))
    assert w.duration_s == 1800.0 and w.distance_m == pytest.approx(23266, rel=2e-3)
    assert u.duration_s == 600.0 and u.distance_m == pytest.approx(12890, rel=5e-3)
    assert u.speed_mps.max() * 3.6 == pytest.approx(129.2, abs=0.5)
    assert load_params("cycle", ["cycle.name=US06"]).experiment.duration_s == 600.0


def test_hybrid_keys_are_moot_outside_a_cycle(cycle_csv):
    from bench.assembly import Bench

    with pytest.raises(ConfigError, match="drives no vehicle"):
        load_params("stationary", ["hybrid.tau_ice_s=2"])
    # ... and a cycle runs the brake in speed control at the hybrid's speed
    for bad in ("experiment.speed_control=ideal", "brake.mode=torque", "brake.speed_setpoint_rpm=1200"):
        with pytest.raises(ConfigError, match="hybrid"):
            Bench(load_params("cycle", [f"cycle.csv={cycle_csv}", bad]))
    # ... and the SI engine: the line comes from its stationary map (the Diesel has none)
    with pytest.raises(ConfigError, match="engine.kind = 'diesel'.*SI engine only"):
        Bench(load_params("cycle", [f"cycle.csv={cycle_csv}", "engine.kind=diesel"]))


# ------------------------------------------------------------------ the line
def test_best_efficiency_line_is_the_maps_least_fuel():
    from bench.engine.model import SIEngine
    from bench.hybrid.line import RPM, best_efficiency_line, torque_air_column

    e = SIEngine()
    line = best_efficiency_line(e, 1200.0, 5000.0, 100e3)
    assert np.all(np.diff(line.power_W) > 0) and line.power_W[-1] > 80e3
    # at 30 kW no other speed of the map burns less fuel than the line's point
    p = 30e3
    n0 = float(np.interp(p, line.power_W, line.speed_rpm))

    def fuel(n):
        air, tq = torque_air_column(e, n * RPM)
        return float(np.interp(p / (n * RPM), tq, air))

    assert all(fuel(n0) <= fuel(n) * 1.002 for n in np.linspace(1200, 5000, 40)
               if p / (n * RPM) < 0.97 * e.max_torque_Nm(n))
    assert 0.3 < float(np.interp(p, line.power_W, line.efficiency)) < 0.4


# ------------------------------------------------------------------ the cycle's books
@pytest.mark.parametrize("which", ["series", "parallel"])
def test_energy_balance_closes(which, series, parallel):
    res, rep, t, c = series if which == "series" else parallel
    e = rep["energy_J"]
    supply = e["ice_shaft"] + e["battery_chemical"]
    use = (e["kinetic_end"] + e["road_load"] + e["friction_brakes"] + e["machine_losses"] + e["gear_losses"]
           + e["battery_losses"] + e["auxiliaries"] + e["bench_speed_mismatch"])
    assert abs(supply - use) < 0.01 * supply
    # the terms against the logged samples (100 Hz), computed here on their own:
    # the ICE's shaft energy = the engine's torque x speed, the fuel's = the injector's flow x LHV,
    lhv = 43e6
    ice = np.trapezoid(c["engine.torque_Nm"] * c["engine.speed_rpm"] * math.pi / 30, t)
    fuel = np.trapezoid(c["engine.fuel_injected_gps"], t) * 1e-3 * lhv
    assert ice == pytest.approx(e["ice_shaft"], rel=0.01)
    assert fuel == pytest.approx(e["fuel"], rel=0.01)
    # fuel energy x the ICE's efficiency + the battery's chemical energy = wheel + losses
    assert e["fuel"] * rep["ice_efficiency_mean"] + e["battery_chemical"] == pytest.approx(use, rel=0.01)
    # the road load from the logged speed: c_rr m g + rho/2 c_d A v^2
    v = c["vehicle.speed_kmh"] / 3.6
    road = np.trapezoid(np.where(v > 1e-3, 0.011 * 1600 * 9.81, 0.0) * v + 0.5 * 1.2 * 0.73 * v ** 3, t)
    assert road == pytest.approx(e["road_load"], rel=0.01)
    # the SOC moved by the battery's chemical energy
    assert (rep["soc_start"] - rep["soc_end"]) * 1.7 * 3.6e6 == pytest.approx(e["battery_chemical"], rel=1e-9)


def test_distance_and_driver_band(series, parallel):
    for res, rep, t, c in (series, parallel):
        assert rep["distance_km"] == pytest.approx(rep["cycle_distance_km"], rel=0.005)
        assert rep["trace_out_of_band_s"] == 0.0
        assert rep["trace_max_abs_kmh_where_able"] < 2.0
        assert np.max(np.abs(c["vehicle.speed_kmh"] - c["cycle.speed_ref_kmh"])) < 2.0


def test_the_bench_runs_the_ice_in_the_loop(series):
    """The dyno holds the hybrid's ICE speed; the engine makes the torque it is asked for."""
    res, rep, t, c = series
    sel = t > 1.0
    assert np.max(np.abs(c["brake.speed_setpoint_rpm"] - c["hybrid.ice_speed_setpoint_rpm"])[sel]) < 1e-9
    assert np.max(np.abs(c["engine.speed_rpm"] - c["hybrid.ice_speed_setpoint_rpm"])[sel]) < 60.0
    # torque follows the demand (a manifold lag and lambda apart): mean error small against the demand
    err = np.abs(c["engine.torque_Nm"] - c["hybrid.ice_torque_demand_Nm"])[sel]
    assert np.mean(err) < 0.05 * np.mean(c["hybrid.ice_torque_demand_Nm"][sel]) + 2.0
    assert rep["fuel_g"] > 0 and rep["co_g_per_km"] > 0 and rep["nox_g_per_km"] > 0
    # HC grams per mole of C1 are the engine's fuel's, CH_y O_z (not a second fixed value)
    from bench.gas import hc_molar_mass_kgpmol

    fuel = res.bench.parts["engine"].params.fuel
    assert res.bench.parts["hybrid"].constants.m_hc_kgpmol == hc_molar_mass_kgpmol(fuel.h_to_c, fuel.o_to_c)


def test_eq2_filter_and_tau_zero_is_a_direct_drive(cycle_csv, parallel):
    res, rep, t, c = run(cycle_csv, "hybrid.topology=parallel", "hybrid.tau_ice_s=0", "hybrid.soc_gain_W=0")
    pmax = res.bench.parts["hybrid"].constants.p_max_W
    # tau_ice = 0: no filter, P*_ice is eq. 2's bracket (within the ICE's range)
    assert np.allclose(c["hybrid.ice_power_demand_W"], np.clip(c["hybrid.ice_power_request_W"], 0.0, pmax))
    # ... so the ICE drives the car directly: its shaft energy is the positive tractive energy through
    # the gearbox plus the auxiliaries, the battery only bridges the engine's torque lag
    e = rep["energy_J"]
    p_tr = c["hybrid.tractive_power_W"]
    direct = np.trapezoid(np.maximum(p_tr, 0.0) / (0.97 * 0.99), t) + 300.0 * t[-1]
    assert e["ice_shaft"] == pytest.approx(direct, rel=0.05)
    # ... sample by sample too (the manifold's lag apart): the ICE's power is the direct drive's
    # (where the car is driven: below ~1 kW the ICE holds its floor, hybrid.ice_min_torque_Nm)
    want = np.maximum(p_tr, 0.0) / (0.97 * 0.99) + 300.0
    drive = want > 2e3
    assert np.mean(np.abs(c["hybrid.ice_power_W"] - want)[drive]) < 0.1 * np.mean(want[drive])
    # with the filter the ICE power is smoother than without
    _, rep5, t5, c5 = parallel
    assert np.std(np.diff(c5["hybrid.ice_power_demand_W"])) < 0.5 * np.std(np.diff(c["hybrid.ice_power_demand_W"]))


# ------------------------------------------------------------------ bench run cycle
def test_bench_run_cycle_writes_figures_and_plot(cycle_csv, tmp_path, capsys):
    import json

    from bench.cli.__main__ import main

    out = tmp_path / "run"
    code = main(["run", "cycle", "--set", f"cycle.csv={cycle_csv}", "--set", "hybrid.tau_ice_s=2",
                 "--set", "catalyst.enabled=true", "--out", str(out)])
    assert code == 0
    text = capsys.readouterr().out
    assert "l/100 km" in text and "tailpipe CO" in text and "SOC 0.700 ->" in text
    run = json.loads((out / "run.json").read_text())
    cyc = run["summary"]["cycle"]
    assert cyc["emissions_at"] == "tailpipe" and cyc["tau_ice_s"] == 2.0
    assert cyc["fuel_g"] > 0 and cyc["co_g_per_km"] >= 0 and cyc["soc_end"] > 0
    assert (out / "cycle.png").stat().st_size > 10_000
    # a bad cycle file: exit 2, the message names the file and the schema
    bad = tmp_path / "bad.csv"
    bad.write_text("t,v\n0,0\n1,1\n")
    assert main(["run", "cycle", "--set", f"cycle.csv={bad}", "--out", str(tmp_path / "r2")]) == 2
    assert "speed_kmh" in capsys.readouterr().err


def test_tau_ice_study_trends(cycle_csv):
    """The study app. F motivates: a longer tau_ice moves the ICE less, so the lambda excursions
    shrink, and the battery buffers more (its throughput rises)."""
    out = {tau: run(cycle_csv, f"hybrid.tau_ice_s={tau}") for tau in (0, 5)}
    lam = {tau: np.sqrt(np.mean((c["engine.lambda"][t > 1.0] - 1.0) ** 2)) for tau, (_, _, t, c) in out.items()}
    thr = {tau: rep["battery_throughput_kWh"] for tau, (_, rep, _, _) in out.items()}
    assert lam[5] < 0.8 * lam[0]
    assert thr[5] > 1.1 * thr[0]


def test_sweep_grid_reaches_the_cycle_figures(cycle_csv, tmp_path):
    """bench sweep grid cycle ...: the cycle's figures are metrics as SIGNAL:final."""
    from bench.cli.__main__ import main

    out = tmp_path / "sweep"
    code = main(["sweep", "grid", "cycle", "hybrid.topology=series,parallel", "--set", f"cycle.csv={cycle_csv}",
                 "--metric", "hybrid.fuel_soc_corrected_l_per_100km:final", "hybrid.nox_g_per_km:final",
                 "--jobs", "1", "--out", str(out), "--quiet"])
    assert code == 0
    import csv

    rows = list(csv.DictReader((out / "sweep.csv").open()))
    assert [r["hybrid.topology"] for r in rows] == ["series", "parallel"]
    assert all(float(r["hybrid.fuel_soc_corrected_l_per_100km:final"]) > 0 for r in rows)
    # without --metric: the cycle's figures (the command as typed)
    out2 = tmp_path / "sweep2"
    assert main(["sweep", "grid", "cycle", "hybrid.tau_ice_s=0,5", "--set", f"cycle.csv={cycle_csv}", "--jobs", "1",
                 "--out", str(out2), "--quiet"]) == 0
    from bench.hybrid.report import SWEEP_METRICS

    row = next(csv.DictReader((out2 / "sweep.csv").open()))
    assert set(SWEEP_METRICS) <= set(row) and float(row["hybrid.battery_throughput_kWh:final"]) > 0


# ------------------------------------------------------------------ the part alone (as tests/test_components.py)
def _alone(cycle_csv, dt_s, t_end_s, python=False):
    """The part ``hybrid`` stepped alone with its inputs held (ICE at 1800 rpm, 30 Nm, 1.2 g/s)."""
    from bench._jit import py
    from bench.assembly import Bench
    from bench.hybrid.model import hybrid_step

    b = Bench(load_params("cycle", [f"cycle.csv={cycle_csv}", "hybrid.topology=series"]))
    part = b.parts["hybrid"]
    gas = b.inputs_of("hybrid")["gas"]
    data = [getattr(part, d) for d in part.data]
    for k in range(int(round(t_end_s / dt_s))):
        if python:  # the plain-Python step function on the same records
            py(hybrid_step)(k * dt_s, dt_s, *data, 1800.0, 30.0, 1.2, gas)
        else:  # the compiled step (Component.call_step)
            part.call_step(k * dt_s, dt_s, 1800.0, 30.0, 1.2, gas)
    return part.values(), b


def test_every_registered_part_is_in_a_tes_or_a_cycle_bench(cycle_csv):
    from bench.assembly import Bench
    from bench.parts import PARTS

    cat = ["catalyst.enabled=true", "catalyst.ecu_trim.enabled=true"]
    tes = Bench(load_params("tes_rising", cat))
    cyc = Bench(load_params("cycle", [f"cycle.csv={cycle_csv}", *cat]))
    assert set(tes.parts) | set(cyc.parts) == {p.name for p in PARTS}
    assert type(cyc.parts["brake"]).__name__ == "CycleBrake"
    assert type(tes.parts["brake"]).__name__ == "EddyCurrentBrake"


def test_the_part_alone_1ms_vs_10ms_and_compiled_vs_python(cycle_csv):
    a, _ = _alone(cycle_csv, 1e-3, 30.0)
    b, _ = _alone(cycle_csv, 1e-2, 30.0)
    for sig in ("vehicle.speed_kmh", "vehicle.distance_km", "hybrid.soc", "hybrid.ice_power_demand_W", "hybrid.fuel_g"):
        assert a[sig] == pytest.approx(b[sig], rel=0.01, abs=1e-6), sig
    c, _ = _alone(cycle_csv, 1e-2, 8.0)
    d, _ = _alone(cycle_csv, 1e-2, 8.0, python=True)
    for sig, v in c.items():
        assert v == pytest.approx(d[sig], rel=1e-12, abs=1e-12), sig


def test_a_wltc_run_meets_the_checks():
    """The README's WLTC run (fast mode, series, tau_ice 5 s): distance, driver band, energy book."""
    p = load_params("cycle", ["cycle.name=WLTC", "hybrid.tau_ice_s=5"])
    res = run_experiment(p, RunConfig(write_files=False, rate_Hz=1.0))
    assert res.outcome == "completed", res.reason
    r = res.summary["cycle"]
    assert r["distance_km"] == pytest.approx(r["cycle_distance_km"], rel=0.005)
    assert r["trace_out_of_band_s"] == 0.0 and r["trace_max_abs_kmh_where_able"] < 2.0
    assert abs(r["energy_J"]["residual_fraction"]) < 0.01
    assert 4.0 < r["fuel_soc_corrected_l_per_100km"] < 10.0 and abs(r["soc_end"] - r["soc_start"]) < 0.05


def test_a_run_cut_short_reports_no_figures_per_distance(cycle_csv):
    p = load_params("cycle", [f"cycle.csv={cycle_csv}"])
    r = run_experiment(p, RunConfig(write_files=False, duration_s=2.0)).summary["cycle"]
    assert r["distance_km"] < 0.1 and math.isnan(r["fuel_l_per_100km"]) and r["fuel_g"] > 0
