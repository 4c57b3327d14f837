"""Fault injection (SPEC 18): each fault switched by its window (or by command), logged
as fault.* signals, and with the effect physics says it has on lambda, the bag or the analyser."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.component import record
from bench.config import ConfigError
from bench.assembly import Bench
from bench.engine.chemistry import N2_PER_O2
from bench.gas import GAS, H2O, O2, new_gas
from bench.params import load_params

DT = 1e-3
OPEN_LOOP = "engine.ecu.lambda_control.enabled=false"
HELD = 'experiment.speed_control="ideal"'  # the speed held: a fault's effect alone


def run(*sets, experiment="stationary", t_end_s=6.0, keys=("engine.lambda",), chunk=10):
    b = Bench(load_params(experiment, list(sets)))
    n = int(round(t_end_s / DT))
    out = {k: [] for k in ("t", *keys)}
    for k in range(0, n, chunk):
        s = b.advance(k, k + chunk, DT)
        out["t"].append((k + chunk) * DT)
        for key in keys:
            out[key].append(s[key])
    return b, {k: np.array(v) for k, v in out.items()}


def window(name, start=2.0, duration=math.inf, **magnitude):
    sets = [f"faults.{name}.enabled=true", f"faults.{name}.start_s={start}"]
    if math.isfinite(duration):
        sets.append(f"faults.{name}.duration_s={duration}")
    return sets + [f"faults.{name}.{k}={v}" for k, v in magnitude.items()]


def mean(o, key, t0, t1):
    w = (o["t"] > t0) & (o["t"] <= t1)
    return float(np.mean(o[key][w]))


# ---------------------------------------------------------------- the schedule
def test_a_fault_acts_in_its_window_only_and_its_signal_and_run_json_say_so():
    b, o = run(HELD, OPEN_LOOP, *window("injector_scale", start=2.0, duration=1.5, error=0.1),
               keys=("fault.injector_scale_error", "fault.active", "engine.fuel_injected_gps"), t_end_s=5.0)
    on = o["fault.injector_scale_error"]
    t = o["t"]
    # (sampled at the end of each 10-step chunk: the step from t - DT decides)
    assert np.all(on[(t > 2.0 + 0.011) & (t < 3.5)] == 0.1)
    assert np.all(on[(t < 2.0) | (t > 3.5 + 0.011)] == 0.0)
    assert np.array_equal(o["fault.active"], (on > 0).astype(float))
    rep = b.parts["faults"].report()
    assert list(rep["configured"]) == ["injector_scale"]
    assert [(e["fault"], e["on"], e["by"]) for e in rep["switches"]] == [("injector_scale", True, "schedule"),
                                                                         ("injector_scale", False, "schedule")]
    assert [e["t_s"] for e in rep["switches"]] == pytest.approx([2.0, 3.5], abs=DT)


def test_a_command_forces_a_fault_on_and_off_and_releases_it_to_its_schedule():
    b = Bench(load_params("stationary", [HELD]))
    f = b.parts["faults"]
    b.advance(0, 100, DT)
    assert b.last["fault.misfire_fraction"] == 0.0
    f.force("misfire", True)
    b.advance(100, 200, DT)
    assert b.last["fault.misfire_fraction"] == 0.25 and f.active() == ["misfire"]
    f.force("misfire", False)
    b.advance(200, 300, DT)
    assert b.last["fault.misfire_fraction"] == 0.0
    f.force("misfire", None)  # back to its schedule: not enabled
    b.advance(300, 400, DT)
    assert b.last["fault.misfire_fraction"] == 0.0
    assert [(e["on"], e["by"]) for e in f.report()["switches"]] == [(True, "command"), (False, "command")]
    with pytest.raises(ConfigError, match="unknown; the faults are intake_leak"):
        f.force("gremlin", True)


def test_bad_fault_settings_are_clear_errors():
    with pytest.raises(ConfigError, match="faults.misfire.fraction"):
        load_params("stationary", ["faults.misfire.fraction=1.5"])
    with pytest.raises(ConfigError, match="faults.valve_sticking.*no sampling valve"):
        load_params("step_up", ["faults.valve_sticking.enabled=true"])
    with pytest.raises(ConfigError, match="faults.sample_line_leak.*no bag"):
        load_params("step_up", ["faults.sample_line_leak.enabled=true"])
    load_params("step_up", ["faults.sample_line_leak.enabled=true", 'faults.sample_line_leak.where="analyzer"'])


# ---------------------------------------------------------------- the engine's faults
def test_intake_leak_leans_a_hot_wire_engine_by_the_unmetered_air_but_not_a_speed_density_one():
    sets = (HELD, OPEN_LOOP, *window("intake_leak", start=1.0, area_mm2=15.0))
    keys = ("engine.lambda", "engine.air_flow_gps", "engine.throttle_air_flow_gps")
    _, hw = run(*sets, 'engine.ecu.air_estimate="hot_wire"', keys=keys)
    _, sd = run(*sets, keys=keys)
    lam0 = mean(hw, "engine.lambda", 0.5, 1.0)
    lam1 = mean(hw, "engine.lambda", 5.0, 6.0)
    # the meter sees the throttle's air only: lambda rises by the cylinders' air over the metered air
    ratio = mean(hw, "engine.air_flow_gps", 5.0, 6.0) / mean(hw, "engine.throttle_air_flow_gps", 5.0, 6.0)
    assert ratio > 1.05
    assert lam1 / lam0 == pytest.approx(ratio, rel=0.01)
    # speed density meters from the manifold pressure, which the leak raises: the fuel follows
    assert mean(sd, "engine.lambda", 5.0, 6.0) == pytest.approx(mean(sd, "engine.lambda", 0.5, 1.0), abs=0.005)


def test_injector_scale_error_makes_the_open_loop_rich_by_the_scale_and_the_controller_takes_it_out():
    _, o = run(HELD, OPEN_LOOP, *window("injector_scale", start=1.0, error=0.1))
    assert mean(o, "engine.lambda", 5.0, 6.0) == pytest.approx(mean(o, "engine.lambda", 0.5, 1.0) / 1.1, rel=2e-3)
    _, c = run(HELD, *window("injector_scale", start=1.0, error=0.1), t_end_s=10.0,
               keys=("engine.lambda", "ecu.fuel_correction"))
    assert mean(c, "engine.lambda", 6.0, 10.0) == pytest.approx(1.0, abs=0.01)
    assert mean(c, "ecu.fuel_correction", 6.0, 10.0) == pytest.approx(1 / 1.1 - 1, abs=0.01)


def test_a_stuck_closed_injector_starves_one_cylinder_of_four():
    _, o = run(HELD, OPEN_LOOP, *window("stuck_injector", start=1.0, flow_gps=0.0),
               keys=("engine.lambda", "engine.fuel_injected_gps"))
    f0, f1 = mean(o, "engine.fuel_injected_gps", 0.5, 1.0), mean(o, "engine.fuel_injected_gps", 5.0, 6.0)
    assert f1 / f0 == pytest.approx(0.75, rel=1e-3)
    assert mean(o, "engine.lambda", 5.0, 6.0) == pytest.approx(mean(o, "engine.lambda", 0.5, 1.0) / 0.75, rel=3e-3)


def test_misfire_passes_unburnt_mixture_and_costs_its_share_of_the_indicated_torque():
    keys = ("engine.torque_Nm", "exhaust.hc_ppm", "exhaust.o2_pct", "exhaust.co2_pct")
    _, o = run(HELD, OPEN_LOOP, *window("misfire", start=1.0, fraction=0.25), keys=keys)
    m0, m1 = mean(o, "engine.torque_Nm", 0.5, 1.0), mean(o, "engine.torque_Nm", 5.0, 6.0)
    assert 0.55 < m1 / m0 < 0.75  # (1 - 0.25) of the indicated torque, the friction stays
    assert mean(o, "exhaust.hc_ppm", 5.0, 6.0) > 5 * mean(o, "exhaust.hc_ppm", 0.5, 1.0)
    assert mean(o, "exhaust.o2_pct", 5.0, 6.0) > 3.0 + mean(o, "exhaust.o2_pct", 0.5, 1.0)
    assert mean(o, "exhaust.co2_pct", 5.0, 6.0) < 0.85 * mean(o, "exhaust.co2_pct", 0.5, 1.0)


def test_air_meter_drift_richens_a_hot_wire_engine_by_its_error():
    _, o = run(HELD, OPEN_LOOP, 'engine.ecu.air_estimate="hot_wire"', *window("air_meter_drift", start=1.0, error=0.1))
    assert mean(o, "engine.lambda", 5.0, 6.0) == pytest.approx(mean(o, "engine.lambda", 0.5, 1.0) / 1.1, rel=2e-3)


def test_map_sensor_offset_richens_speed_density_by_the_port_flow_it_implies():
    b, o = run(HELD, OPEN_LOOP, *window("map_sensor_offset", start=1.0, offset_kPa=5.0),
               keys=("engine.lambda", "engine.map_kPa", "ecu.air_estimate_gps", "engine.air_flow_gps"))
    est, true = mean(o, "ecu.air_estimate_gps", 5.0, 6.0), mean(o, "engine.air_flow_gps", 5.0, 6.0)
    p_kPa = mean(o, "engine.map_kPa", 5.0, 6.0)
    assert est / true == pytest.approx((p_kPa + 5.0) / p_kPa, rel=0.03)  # pumping ~ manifold pressure
    assert mean(o, "engine.lambda", 5.0, 6.0) == pytest.approx(mean(o, "engine.lambda", 0.5, 1.0) * true / est,
                                                                rel=3e-3)


def test_lambda_sensor_offset_moves_the_controlled_lambda_by_the_offset():
    _, o = run(HELD, *window("lambda_sensor_offset", start=1.0, offset=0.03), t_end_s=12.0)
    assert mean(o, "engine.lambda", 0.5, 1.0) == pytest.approx(1.0, abs=0.01)
    assert mean(o, "engine.lambda", 6.0, 12.0) == pytest.approx(0.97, abs=0.01)


def _switches(o, t0, t1):
    w = (o["t"] > t0) & (o["t"] <= t1)
    s = o["ecu.lambda_sensor"][w] > 1.0
    return int(np.count_nonzero(s[1:] != s[:-1]))


def test_a_slow_lambda_sensor_slows_the_limit_cycle_and_widens_it():
    keys = ("engine.lambda", "ecu.lambda_sensor")
    _, ok = run(HELD, t_end_s=12.0, keys=keys, chunk=1)
    _, slow = run(HELD, *window("lambda_sensor_slow", start=0.0, tau_factor=5.0), t_end_s=12.0, keys=keys, chunk=1)
    assert _switches(slow, 4.0, 12.0) < 0.7 * _switches(ok, 4.0, 12.0)
    amp = lambda o: float(np.ptp(o["engine.lambda"][o["t"] > 4.0]))  # noqa: E731
    assert amp(slow) > 1.3 * amp(ok)


def test_a_stuck_lambda_sensor_lets_the_controller_run_to_its_limit():
    b, o = run(HELD, *window("lambda_sensor_stuck", start=2.0), t_end_s=8.0,
               keys=("ecu.lambda_sensor", "ecu.fuel_correction", "engine.lambda"))
    held = o["ecu.lambda_sensor"][o["t"] > 2.02]
    assert np.all(held == held[0])
    limit = b.p.engine.ecu.lambda_control.limit
    assert abs(o["ecu.fuel_correction"][-1]) == pytest.approx(limit)
    lam = o["engine.lambda"][-1]
    assert abs(lam - 1.0) > 0.5 * limit  # lambda walks off by the controller's authority


# ---------------------------------------------------------------- the sampling system's faults
def _exhaust(x_o2=0.01, x_h2o=0.12):
    g = new_gas()
    g.x[:] = 0.0
    g.x[O2], g.x[H2O] = x_o2, x_h2o
    g.x[1] = 0.13  # CO2
    g.x[5] = 1.0 - x_o2 - x_h2o - 0.13  # N2
    g.molar_mass_kgpmol, g.density_kgpm3, g.mass_flow_kgps, g.lambda_ = 0.0288, 0.6, 0.03, 1.0
    return g


def test_a_sample_line_leak_dilutes_with_ambient_air_and_keeps_the_moles_summing_to_one():
    from bench.tes_valve.transport import ExhaustTransport

    tr = ExhaustTransport(volume_to_valve_l=0.5)
    g = _exhaust()
    for k in range(3000):
        tr.call_step(k * DT, DT, g, 0.2)
    x = tr.at_valve.x
    assert x.sum() == pytest.approx(1.0, abs=1e-12)
    assert x[O2] == pytest.approx(0.8 * 0.01 + 0.2 / (1 + N2_PER_O2), rel=1e-9)
    assert x[H2O] == pytest.approx(0.8 * 0.12, rel=1e-9)
    assert tr.at_valve.lambda_ == 1.0  # what burnt is what burnt


def test_analyzer_faults_read_the_leaked_gas_and_scale_the_reading():
    from bench.instruments.analyzer import GASES, Analyzer
    from bench.instruments.analyzer import AnalyzerParams

    quiet = AnalyzerParams(**{f"noise_{g}": 0.0 for g in GASES}, **{f"resolution_{g}": 0.0 for g in GASES})
    g = _exhaust()
    dry_o2 = 100 * 0.01 / (1 - 0.12)
    for leak, span, drift, expect in ((0.0, 0.0, 0.0, dry_o2), (0.0, 0.05, 0.02, dry_o2 * 1.07),
                                      (0.2, 0.0, 0.0, 100 * (0.8 * 0.01 + 0.2 / (1 + N2_PER_O2)) / (1 - 0.8 * 0.12))):
        a = Analyzer(quiet, rng=0)
        a.reset({gas: 0.0 for gas in GASES})
        for k in range(40000):
            a.call_step(k * DT, DT, g, leak, span, drift)
        assert a.continuous()["o2_pct"] == pytest.approx(expect, rel=1e-6), (leak, span, drift)


def test_analyzer_drift_grows_with_the_time_it_has_been_on():
    _, o = run(HELD, *window("analyzer_drift", start=1.0, rate_per_min=0.06), keys=("fault.analyzer_drift_fraction",))
    t = o["t"]
    on = t > 1.02
    assert o["fault.analyzer_drift_fraction"][on] == pytest.approx(0.06 * (t[on] - DT - 1.0) / 60.0, abs=1e-9)


def test_a_sticking_valve_opens_and_closes_late_by_its_delay():
    from bench.tes_valve.params import TesParams
    from bench.tes_valve.valve import ValveActuator

    for stick in (0.0, 0.2):
        v = ValveActuator(TesParams())
        pos = []
        for k in range(2000):
            v.call_step(k * DT, DT, 1.0 if k == 100 else 0.0, stick)
            pos.append(v.position)
        pos = np.array(pos)
        t = (np.arange(2000) + 1) * DT
        opened = t[np.argmax(pos > 0.5)]
        closed = t[len(pos) - np.argmax(pos[::-1] > 0.5)]
        if stick == 0.0:
            base = (opened, closed)
        else:
            assert opened - base[0] == pytest.approx(0.2, abs=2 * DT)
            assert closed - base[1] == pytest.approx(0.2, abs=2 * DT)


def test_faults_demo_runs_its_faults_in_sequence_and_run_json_lists_every_switch(tmp_path):
    import csv
    import json

    from bench.run_config import RunConfig
    from bench.runner import run_experiment

    res = run_experiment(load_params("faults_demo"), RunConfig(out=tmp_path / "run", speed="fast", status=False))
    assert res.loop.outcome == "completed"
    with open(tmp_path / "run" / "measurement.csv") as fh:
        rows = list(csv.DictReader(fh))
    t = np.array([float(r["time_s"]) for r in rows])
    active = np.array([float(r["fault.active"]) for r in rows])
    doc = json.loads((tmp_path / "run" / "run.json").read_text())
    windows = {n: (w["start_s"], w["start_s"] + w["duration_s"]) for n, w in doc["faults"]["configured"].items()}
    assert set(windows) == {"injector_scale", "misfire", "lambda_sensor_offset", "map_sensor_offset",
                            "lambda_sensor_stuck", "analyzer_span", "can_silence"}
    expect = np.array([sum(a <= x < b for a, b in windows.values()) for x in t - 0.01])  # (logged at 100 Hz)
    inner = np.array([all(abs(x - e) > 0.02 for w in windows.values() for e in w) for x in t])
    assert np.array_equal(active[inner], expect[inner])
    sw = doc["faults"]["switches"]
    assert len(sw) == 2 * len(windows) - 1  # every fault on and off, analyser span on to the end
    assert all(e["by"] == "schedule" for e in sw)
    # the effects show in the same run: rich under the injector fault, torque down under misfire
    lam = np.array([float(r["engine.lambda"]) for r in rows])
    tq = np.array([float(r["engine.torque_Nm"]) for r in rows])
    assert lam[(t > 3.0) & (t < 3.5)].mean() < 0.95
    assert tq[(t > 8.5) & (t < 11.0)].mean() < 0.85 * tq[(t > 1.0) & (t < 3.0)].mean()
