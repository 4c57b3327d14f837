"""The Diesel engine of thesis chapter 4 (SPEC 21): mass balances of the manifolds, the
turbo's power balance at steady state, rated torque and power at full load, and the behaviour the
text describes for Figs. 4.11-4.13 on the shipped experiments."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.config import ConfigError
from bench.engine.shared.protocol import Engine
from bench.engine.diesel import emissions
from bench.engine.diesel.maps import (COMPRESSOR_COLUMNS, estimate_compressor_map, estimate_turbine_map,
                                  load_compressor_map, load_turbine_map, write_compressor_map, write_turbine_map)
from bench.engine.diesel.model import DieselEngine


@pytest.fixture(scope="module")
def engine():
    return DieselEngine()


def _run(name, extra=()):
    from bench.assembly import Bench
    from bench.params import load_params

    p = load_params(name, list(extra))
    b = Bench(p)
    dt = 1e-3
    rows = []
    for i in range(int(round(p.experiment.duration_s / dt))):
        v = b.step(i * dt, dt)
        if i % 10 == 0:
            rows.append((i * dt + dt, v))
    keys = ("engine.torque_Nm", "engine.lambda", "exhaust.port_temperature_C", "turbo.speed_rad_s", "engine.map_kPa",
            "ecu.smoke_limited", "ecu.torque_request_Nm", "exhaust.pm_mg_m3", "egr.valve_position")
    t = np.array([r[0] for r in rows])
    return p, t, {k: np.array([r[1][k] for r in rows]) for k in keys}


@pytest.fixture(scope="module")
def step_run():
    return _run("diesel_step")


@pytest.fixture(scope="module")
def heavy_run():
    return _run("diesel_heavy_step")


@pytest.fixture(scope="module")
def ramp_run():
    return _run("diesel_ramp")


def test_it_is_an_engine_of_the_protocol(engine):
    assert isinstance(engine, Engine)
    assert engine.throttle_for_torque(150.0, 2000.0) == pytest.approx(7.0 + 83.0 * 0.5)


@pytest.mark.parametrize("pedal,speed", [(30.0, 1500.0), (60.0, 2000.0), (90.0, 3000.0)])
def test_steady_state_mass_balances_and_turbo_power_balance(engine, pedal, speed):
    engine.reset(speed, throttle_deg=pedal)
    for i in range(5):  # a few steps at the steady state: nothing moves
        engine.step(i * 1e-3, 1e-3, pedal, speed_rpm=speed)
    y = engine.y
    # inlet side (eq. 4.1 and the intercooler's balance): compressor flow = fresh air into the cylinders
    assert y.compressor_flow_gps == pytest.approx(y.air_flow_gps, rel=1e-4)
    # exhaust manifold: cylinders' air + EGR + fuel in = turbine (+ wastegate) + EGR out, i.e. the tail
    # flow is air + fuel
    assert engine.port.mass_flow_kgps * 1e3 == pytest.approx(y.air_flow_gps + y.fuel_injected_gps, rel=1e-4)
    # EGR_1 (eq. 4.13) of the charge equals the EGR flow's share of the cylinder flow
    m_cyl = y.air_flow_gps / (1.0 - y.egr_rate)
    assert y.egr_flow_gps == pytest.approx(m_cyl - y.air_flow_gps, rel=1e-3, abs=1e-3)
    # eq. 4.12 at steady state: turbine power = compressor power + bearing loss
    assert y.turbine_power_kW == pytest.approx(y.compressor_power_kW + y.bearing_power_kW, rel=1e-4)
    assert y.turbine_power_kW > 0.1


@pytest.mark.parametrize("speed,torque", [(1900.0, 300.0), (2500.0, 300.0), (4000.0, 239.0)])
def test_rated_torque_and_power_are_met_at_full_load(engine, speed, torque):
    """Shipped engine: 300 Nm from 1900 to 2500 rpm, 100 kW at 4000 rpm, without smoke limiting."""
    sp = engine.steady_point(90.0, speed)
    assert sp.torque_Nm == pytest.approx(torque, rel=1e-3)
    assert sp.lambda_ > engine.diesel.torque.smoke_limit_lambda
    if speed == 4000.0:
        assert sp.power_kW == pytest.approx(100.0, abs=0.5)


def test_egr_is_high_at_low_load_and_off_at_full_load(engine):
    assert engine.steady_point(20.0, 1500.0).egr_rate > 0.15
    assert engine.steady_point(90.0, 2000.0).egr_rate == 0.0


def test_step_exhaust_temperature_falls_while_lambda_rises_as_the_turbine_spools(step_run):
    p, t, v = step_run
    after = (t > p.experiment.step_time_s + 0.3) & (t < p.experiment.step_time_s + 3.0)
    lam, tex, wtc = v["engine.lambda"][after], v["exhaust.port_temperature_C"][after], v["turbo.speed_rad_s"][after]
    assert wtc[-1] > wtc[0] + 1000.0  # the turbine picks up speed
    assert lam[-1] > lam[0] + 0.1  # lambda rises ...
    assert tex[-1] < tex[0] - 20.0  # ... and the exhaust temperature falls (Fig. 4.11)
    assert v["engine.torque_Nm"][-1] == pytest.approx(180.0, abs=2.0)
    assert v["ecu.smoke_limited"].max() == 0.0  # the moderate step needs no limiter


def test_heavy_step_holds_lambda_at_the_smoke_limit(heavy_run):
    p, t, v = heavy_run
    floor = p.diesel.torque.smoke_limit_lambda
    lam = v["engine.lambda"]
    assert v["ecu.smoke_limited"].sum() > 20  # the limiter acts for a while (Fig. 4.12) ...
    assert np.nanmin(lam) >= floor - 1e-9  # ... and lambda never goes below its floor
    limited = v["ecu.smoke_limited"] > 0
    assert np.all(v["engine.torque_Nm"][limited] < v["ecu.torque_request_Nm"][limited])  # the torque lags
    assert v["engine.torque_Nm"][-1] == pytest.approx(270.0, abs=3.0)  # until the turbo has spooled
    assert v["exhaust.pm_mg_m3"][limited].max() > 2.0 * v["exhaust.pm_mg_m3"][-1]


def test_ramp_never_reaches_the_smoke_limit(ramp_run):
    p, t, v = ramp_run
    assert v["ecu.smoke_limited"].max() == 0.0
    assert np.nanmin(v["engine.lambda"]) > p.diesel.torque.smoke_limit_lambda + 0.05
    assert v["engine.torque_Nm"][-1] == pytest.approx(270.0, abs=3.0)


def test_turbo_time_constant_is_of_the_order_of_a_second(heavy_run):
    """The turbo shaft and boost settle after the heavy step with a time constant of about a second
    (passenger-car turbo lag; the thesis's Fig. 4.12 shows the limiter acting for about that long)."""
    p, t, v = heavy_run
    w = v["turbo.speed_rad_s"]
    t0 = p.experiment.step_time_s
    w0, w1 = w[np.searchsorted(t, t0) - 1], w[-1]
    tau = t[np.argmax(w >= w0 + (1.0 - math.exp(-1.0)) * (w1 - w0))] - t0
    assert 0.3 < tau < 3.0
    b = v["engine.map_kPa"]
    tau_b = t[np.argmax(b >= b[0] + (1.0 - math.exp(-1.0)) * (b[-1] - b[0]))] - t0
    assert 0.3 < tau_b < 3.0


def test_emission_index_trends():
    # CO (Fig. 4.7): up below lambda 1.5 and up at high lambda, more so with EGR
    assert emissions.ei_co(1.2, 0.0) > emissions.ei_co(1.8, 0.0) < emissions.ei_co(4.0, 0.0)
    assert emissions.ei_co(4.0, 0.3) > emissions.ei_co(4.0, 0.0)
    # NOx (Fig. 4.8): down with EGR
    assert emissions.ei_nox(2.0, 0.3) < 0.5 * emissions.ei_nox(2.0, 0.0)
    # HC (Fig. 4.9): up at high lambda and EGR
    assert emissions.ei_hc(4.0, 0.0) > emissions.ei_hc(1.5, 0.0)
    assert emissions.ei_hc(4.0, 0.3) > emissions.ei_hc(4.0, 0.0)
    # PM (Fig. 4.10): up at low lambda and high EGR
    assert emissions.ei_pm(1.2, 0.0) > emissions.ei_pm(2.0, 0.0)
    assert emissions.ei_pm(2.0, 0.4) > emissions.ei_pm(2.0, 0.0)


def test_the_port_gas_is_a_lean_burnt_gas(engine):
    engine.reset(2000.0, throttle_deg=50.0)
    g = engine.port_gas()
    total = g.x_co + g.x_co2 + g.x_hc + g.x_nox + g.x_o2 + g.x_h2 + g.x_h2o + g.x_n2
    assert total == pytest.approx(1.0, abs=1e-12)
    assert g.x_o2 > 0.05 and g.x_co2 > 0.03 and g.x_h2 == 0.0


def test_user_maps_round_trip_and_bad_maps_are_named(tmp_path):
    cm, tm = estimate_compressor_map(), estimate_turbine_map()
    write_compressor_map(cm, tmp_path / "c.csv")
    write_turbine_map(tm, tmp_path / "t.csv")
    c2, t2 = load_compressor_map(tmp_path / "c.csv"), load_turbine_map(tmp_path / "t.csv")
    assert np.allclose(c2.ratio, cm.ratio, atol=1e-6) and np.allclose(t2.flow_parameter, tm.flow_parameter, atol=1e-8)
    bad = tmp_path / "bad.csv"
    bad.write_text(",".join(COMPRESSOR_COLUMNS[:3]) + "\n1,2,3\n")
    with pytest.raises(ConfigError, match="compressor_map_csv.*efficiency"):
        load_compressor_map(bad)


def test_the_diesel_is_selected_by_engine_kind_and_refuses_the_twc():
    from bench.assembly import Bench
    from bench.params import load_params

    b = Bench(load_params("step_up", ["engine.kind=diesel"]))
    assert type(b.parts["engine"]).__name__ == "DieselEngine"
    with pytest.raises(ConfigError, match="catalyst.enabled"):
        Bench(load_params("step_up", ["engine.kind=diesel", "catalyst.enabled=true"]))
    with pytest.raises(ConfigError):
        load_params("step_up", ["engine.kind=wankel"])


def test_its_can_frames_carry_boost_turbo_speed_egr_and_lambda(engine):
    """bench_diesel_air / bench_diesel_exhaust (DBC) decode to the engine's values; the SI engine's
    signals alone send neither frame."""
    from bench.can.frames import decode_status, encode_status

    engine.reset(2000.0, throttle_deg=60.0)
    values = {**engine.values(), "brake.torque_Nm": 100.0}
    msgs = {m.arbitration_id: m for m in encode_status(values, 0.0)}
    assert 0x20D in msgs and 0x20E in msgs and 0x202 in msgs
    air = decode_status(msgs[0x20D])
    assert air["engine_boost_kPa"] == pytest.approx(engine.y.map_kPa, abs=0.01)
    assert air["turbo_speed_rad_s"] == pytest.approx(engine.y.turbo_speed_rad_s, abs=1.0)
    assert air["egr_valve_position"] == pytest.approx(engine.y.egr_position, abs=0.004)
    assert decode_status(msgs[0x202])["engine_lambda"] == pytest.approx(engine.y.lambda_, abs=0.001)
    ex = decode_status(msgs[0x20E])
    assert ex["exhaust_port_temperature_C"] == pytest.approx(engine.y.exhaust_temperature_C, abs=0.1)
    si = {"engine.speed_rpm": 2000.0, "engine.torque_Nm": 50.0, "engine.lambda": 1.0}
    assert not {0x20D, 0x20E} & {m.arbitration_id for m in encode_status(si, 0.0)}


def test_the_review_and_rerun_layout_has_a_diesel_panel_only_for_the_diesel(engine):
    from bench.review import present_panels

    titles = [t for t, _ in present_panels(list(engine.signals.values()))]
    assert "Diesel turbo, EGR and smoke limiter" in titles
    assert "Diesel turbo, EGR and smoke limiter" not in [t for t, _ in present_panels(
        ["engine.speed_rpm", "engine.torque_Nm", "engine.map_kPa", "engine.lambda"])]


def test_xcp_calibrates_the_diesel_smoke_limit_and_its_a2l_lists_it():
    """XCP (SPEC 23) on a Diesel bench: its own characteristics; a write takes effect at the next step."""
    from bench.assembly import Bench
    from bench.params import load_params
    from bench.xcp.calibration import by_name

    b = Bench(load_params("diesel_heavy_step"))
    chars = by_name(b)
    assert "engine.wall_wetting.tau_s" not in chars
    c = chars["diesel.torque.smoke_limit_lambda"]
    assert c.get(b) == pytest.approx(1.2)
    c.set(b, c.check(1.35))
    assert c.get(b) == pytest.approx(1.35)
    lam = []
    for i in range(2500):
        v = b.step(i * 1e-3, 1e-3)
        lam.append(v["engine.lambda"])
    assert min(lam) == pytest.approx(1.35, abs=1e-6)  # the limiter holds the new floor
    si = by_name(Bench(load_params("step_up")))
    assert "engine.wall_wetting.tau_s" in si and "diesel.egr.kp" not in si


@pytest.mark.parametrize("experiment,key", [("diesel_step", "engine.wall_wetting.tau_s=0.5"),
                                            ("diesel_step", "faults.misfire.enabled=true"),
                                            ("step_up", "diesel.egr.kp=1.0")])
def test_the_other_engines_parameters_are_moot_and_named(experiment, key):
    from bench.params import load_params

    with pytest.raises(ConfigError, match="engine.kind"):
        load_params(experiment, [key])


def test_the_tes_valve_bag_and_analyser_work_unchanged_on_the_diesel(tmp_path):
    """diesel_tes_rising: the TES loop's valve opens on the boost crossing its mean, the bag fills
    with its 8 openings, and the rising-load bag is richer than the stationary point at the loop's
    mean (fuel rises at once, the air lags the turbo: lower O2, more CO2), still lean (a Diesel)."""
    import json

    from bench.cli.__main__ import main

    assert main(["run", "diesel_tes_rising", "--out", str(tmp_path / "run")]) == 0
    bag = json.loads((tmp_path / "run" / "bag.json").read_text())
    assert len(bag["openings"]) == 8
    tr, st = bag["transient"], bag["stationary"]
    assert tr["o2_pct"] < st["o2_pct"] and tr["co2_pct"] > st["co2_pct"]
    assert tr["o2_pct"] > 2.0  # lean: a Diesel bag holds oxygen


def _constants(extra):
    """The step's constants (bench.engine.diesel.model.make_constants) of diesel_step with ``extra`` set."""
    from bench.engine.diesel.maps import load_compressor_map
    from bench.engine.diesel.model import make_constants
    from bench.params import load_params

    p = load_params("diesel_step", list(extra))
    return p, make_constants(p.engine, p.diesel, 0.3, float(load_compressor_map(None).speed[-1]))


def test_the_restrictions_use_the_si_throttle_equation_with_the_diesels_linear_ratio():
    """The Diesel's restrictions (compressor outlet, intercooler outlet, EGR valve, wastegate) flow
    by the one throttle equation (bench.engine.air_path.psi, eq. 5.1-5.3) with
    engine.diesel.air_path.linear_ratio and the exhaust's kappa for the exhaust gas; a set ratio
    reaches the flow (it was a hard-coded 0.99)."""
    from bench.engine.air_path import flow_function
    from bench.engine.diesel.core import orifice_kgps

    for lin in (0.995, 0.95):
        p, k = _constants([f"diesel.air_path.linear_ratio={lin}"])
        d = p.diesel
        cd, area, p_up, t_up = d.air_path.discharge_coefficient, 2e-3, 2.0e5, 400.0
        for rec, kappa in ((k.orifice_air, 1.4), (k.orifice_exh, d.turbo.exhaust_kappa)):
            for ratio in (0.3, 0.8, 0.94, 0.97, 0.993, 0.999):  # choked, subcritical, both sides of lin
                want = cd * area * p_up / math.sqrt(287.05 * t_up) * flow_function(ratio, kappa, lin)
                assert orifice_kgps(area, p_up, t_up, ratio * p_up, rec) == pytest.approx(want, rel=1e-12)
            assert orifice_kgps(area, p_up, t_up, 1.01 * p_up, rec) == 0.0  # no reverse flow
def test_the_pedal_requests_its_share_of_full_load(engine):
    """The ECU's request is linear in the pedal on its 7..90 deg scale; throttle_for_torque inverts it."""
    for torque in (60.0, 150.0):
        pedal = engine.throttle_for_torque(torque, 2000.0)
        engine.reset(2000.0, throttle_deg=pedal)
        engine.step(0.0, 1e-3, pedal, speed_rpm=2000.0)
        assert engine.y.torque_request_Nm == pytest.approx(torque, rel=1e-9)


def test_the_plug_flow_to_the_sensor_uses_the_exhaust_density_at_the_turbine_outlet(engine):
    """The transport delay turbine -> sensor is V rho / m with rho = p M / (R T) at the turbine
    outlet's pressure and temperature (bench.engine.shared.exhaust_gas.density_kgpm3)."""
    engine.reset(2000.0, throttle_deg=50.0)
    engine.step(0.0, 1e-3, 50.0, speed_rpm=2000.0)
    y, k = engine.y, engine.constants
    rho = k.p_t2_Pa * engine.port.molar_mass_kgpmol / (8.314462618 * (y.turbine_outlet_C + 273.15))
    m_tail = engine.port.mass_flow_kgps
    assert y.transport_delay_s == pytest.approx(k.v_sensor_m3 * rho / m_tail, rel=1e-9)
    assert 0.3 < rho < 1.0  # a hot exhaust at about ambient pressure


def test_the_egr_landscape_and_the_overspeed_wastegate_read_their_parameters(engine):
    from bench.engine.diesel.core import egr_setpoint
    from bench.params import load_params

    # EGR_1's set point is max_rate x its load factor at and below max_rate_speed_rpm, falling
    # linearly to 0 at zero_speed_rpm
    w = 1500.0 * math.pi / 30.0
    for full_rpm in (800.0, 1500.0):
        p, k = _constants([f"diesel.egr.max_rate_speed_rpm={full_rpm}"])
        e = p.diesel.egr
        fw = min(1.0, (e.zero_speed_rpm - 1500.0) / (e.zero_speed_rpm - full_rpm))
        assert egr_setpoint(0.2, w, k) == pytest.approx(e.max_rate * (1.0 - 0.2 / e.zero_load_fraction) * fw)
    with pytest.raises(ConfigError, match="max_rate_speed_rpm.*zero_speed_rpm"):
        load_params("diesel_step", ["diesel.egr.max_rate_speed_rpm=4000"])
    # the overspeed wastegate opens from overspeed_fraction of the compressor map's top speed line,
    # fully open overspeed_band_rad_s above: from the rated point's shaft speed, a lower fraction
    # opens it (less turbine flow at once), a wider band opens it less
    ep = engine.diesel
    engine.reset(4000.0, throttle_deg=90.0)
    saved = engine._save()
    top = engine.constants.w_tc_max_rad_s / engine.diesel.turbo.overspeed_fraction
    flows = []
    try:
        for fraction, band in ((0.97, 1000.0), ((engine.state.omega_tc_rad_s - 500.0) / top, 1000.0),
                               ((engine.state.omega_tc_rad_s - 500.0) / top, 2000.0)):
            engine._restore(saved)
            p = load_params("diesel_step", [f"diesel.turbo.overspeed_fraction={fraction}",
                                            f"diesel.turbo.overspeed_band_rad_s={band}"])
            engine.rebuild_constants(p.diesel)
            for i in range(20):
                engine.step(i * 1e-3, 1e-3, 90.0, speed_rpm=4000.0)
            flows.append(float(engine.y.turbine_flow_gps))
    finally:
        engine.rebuild_constants(ep)
        engine._restore(saved)
    assert flows[1] < flows[2] < flows[0]


@pytest.mark.parametrize("lam,egr", [(1.2, 0.0), (2.0, 0.3), (5.0, 0.1)])
def test_the_diesel_gas_keeps_the_element_balance_of_fuel_and_air(lam, egr):
    """emissions.charge_gas: the exhaust of CH_y burnt in air (O2 + N2_PER_O2 N2 of
    bench.engine.chemistry) at lambda holds the fuel's H/C, the air's N/O, and the O of lambda x the
    stoichiometric O2 per carbon, with CO and HC taken out of the burnt products (the unburnt HC
    keeps its hydrogen: no water is made of it); NOx is a trace outside the balance."""
    from bench.component import record
    from bench.engine.chemistry import N2_PER_O2, stoich_o2
    from bench.gas import CO, CO2, GAS, H2O, HC, N2, O2

    y_hc = 1.85
    g = record(GAS)
    emissions.charge_gas(lam, egr, y_hc, g)
    x = g.x
    c = x[CO2] + x[CO] + x[HC]
    h = 2.0 * x[H2O] + y_hc * x[HC]
    o = 2.0 * x[CO2] + x[H2O] + 2.0 * x[O2] + x[CO]
    assert x[CO] > 0.0 and x[HC] > 0.0
    assert h / c == pytest.approx(y_hc, rel=1e-12)
    assert 2.0 * x[N2] / o == pytest.approx(N2_PER_O2, rel=1e-12)
    assert o / c == pytest.approx(2.0 * stoich_o2(y_hc, 0.0) * lam, rel=1e-12)
