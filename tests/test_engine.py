"""Physics checks of the SI engine model: closed forms, balances, rated points, thesis behaviour."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from bench.engine import air_path
from bench.engine import chemistry as chem
from bench.engine.model import SIEngine
from bench.engine.torque import lambda_torque_factor
from bench.gas import CO, H2O, HC, NOX, O2
from bench.engine.params import EngineParams, LambdaControlParams, WallWettingParams

KAPPA = 1.4


@pytest.fixture(scope="module")
def engine() -> SIEngine:
    return SIEngine()


def closed_loop_off(p: EngineParams) -> EngineParams:
    return dataclasses.replace(p, ecu=dataclasses.replace(p.ecu, lambda_control=LambdaControlParams(enabled=False)))


# ---------------------------------------------------------------- throttle
def test_choked_flow_equals_closed_form(engine):
    a = engine.constants.air
    area = 1e-4
    # eq. 5.2: m = C_D A p_a / sqrt(R T) kappa^1/2 (2/(kappa+1))^((kappa+1)/(2(kappa-1)))
    expect = a.cd * area * a.p_amb_Pa / math.sqrt(a.r_air_J_per_kgK * a.t_amb_K) * math.sqrt(KAPPA) * (2 / 2.4) ** (2.4 / 0.8)
    for ratio in (0.1, 0.3, 0.5):
        assert air_path.throttle_flow_kgps(area, a.p_amb_Pa, ratio * a.p_amb_Pa, a) == pytest.approx(expect, rel=1e-12)


def test_critical_ratio_and_continuity(engine):
    crit = (2 / (KAPPA + 1)) ** (KAPPA / (KAPPA - 1))
    assert crit == pytest.approx(0.5283, abs=1e-4)
    below = air_path.flow_function(crit - 1e-9, KAPPA, 0.995)
    above = air_path.flow_function(crit + 1e-9, KAPPA, 0.995)
    assert above == pytest.approx(below, rel=1e-6)
    # subcritical branch equals eq. 5.3 between the critical ratio and the linearised tail
    r = 0.8
    eq53 = r ** (1 / KAPPA) * math.sqrt(2 * KAPPA / (KAPPA - 1) * (1 - r ** ((KAPPA - 1) / KAPPA)))
    assert air_path.flow_function(r, KAPPA, 0.995) == pytest.approx(eq53, rel=1e-12)
    # continuous at the linearisation point and zero (not NaN) at ratio 1
    lin = 0.995
    assert air_path.flow_function(lin - 1e-10, KAPPA, lin) == pytest.approx(air_path.flow_function(lin + 1e-10, KAPPA, lin),
                                                                       rel=1e-6)
    assert air_path.flow_function(1.0, KAPPA, lin) == 0.0
    ratios = np.linspace(0.0, 1.0, 2001)
    psi = np.array([air_path.flow_function(x, KAPPA, lin) for x in ratios])
    assert np.all(np.isfinite(psi)) and np.all(psi >= 0)
    assert np.all(np.diff(psi[ratios >= crit]) <= 1e-15)  # falls monotonically to zero


def test_reverse_flow_is_handled(engine):
    a = engine.constants.air
    m = air_path.throttle_flow_kgps(1e-4, a.p_amb_Pa, 1.2 * a.p_amb_Pa, a)
    assert m < 0 and math.isfinite(m)


def test_plate_area_law(engine):
    a = engine.constants.air
    full = a.area_full_m2
    assert air_path.throttle_area_m2(0.0, a) == pytest.approx(a.leak_area_m2)  # closed: leak only
    assert air_path.throttle_area_m2(90.0, a) == pytest.approx(full + a.leak_area_m2)
    phi = 40.0
    expect = full * (1 - math.cos(math.radians(phi)) / a.cos_phi0) + a.leak_area_m2
    assert air_path.throttle_area_m2(phi, a) == pytest.approx(expect)


# ---------------------------------------------------------------- steady state and rated points
def test_steady_state_satisfies_manifold_mass_balance(engine):
    for th, n in ((12.0, 2000.0), (25.0, 3000.0), (60.0, 5000.0)):
        p = engine.steady_map_Pa(th, n)
        a, tb = engine.constants.air, engine.tables
        w = n * math.pi / 30
        m_th = air_path.throttle_flow_kgps(air_path.throttle_area_m2(th, a), a.p_amb_Pa, p, a)
        m_e = air_path.pumping_flow_kgps(w, p, float(np.interp(w, tb.eta_omega, tb.eta_wot)), a)
        assert m_th == pytest.approx(m_e, rel=1e-9)
        engine.reset(n, throttle_deg=th)
        p0 = engine.state.manifold_pressure_Pa
        for k in range(200):  # 0.2 s: the manifold stays where it is
            engine.step(k * 1e-3, 1e-3, th, speed_rpm=n)
        assert engine.state.manifold_pressure_Pa == pytest.approx(p0, rel=1e-3)


def test_rated_torque_and_power_points(engine):
    assert engine.max_torque_Nm(3800.0) == pytest.approx(212.0, rel=0.03)
    power_kW = engine.max_torque_Nm(5500.0) * 5500 * math.pi / 30 / 1e3
    assert power_kW == pytest.approx(110.0, rel=0.03)
    # the rated torque is the peak of the WOT curve within a few percent (it is 'at 3800 rpm')
    curve = [engine.max_torque_Nm(n) for n in range(1500, 6001, 250)]
    assert max(curve) == pytest.approx(212.0, rel=0.05)


def test_idles_at_850_rpm_unloaded():
    """Free crank, plate closed, no brake: the speed settles at the idle speed."""
    e = SIEngine()
    e.reset(1000.0, throttle_deg=0.0)
    dt = 1e-3
    for k in range(int(20 / dt)):
        e.step(k * dt, dt, 0.0, load_torque_Nm=0.0)
    assert e.speed_rpm == pytest.approx(850.0, abs=25.0)
    assert not e.stalled


def test_inverse_map_gives_the_demanded_torque(engine):
    for tq in (20.0, 75.0, 180.0):
        th = engine.throttle_for_torque(tq, 2000.0)
        assert engine.steady_point(th, 2000.0).torque_Nm == pytest.approx(tq, abs=0.05)


# ---------------------------------------------------------------- fuel path
def test_fuel_is_conserved_injected_equals_cylinder_plus_film_change():
    e = SIEngine()
    th1, th2 = e.throttle_for_torque(20, 2000), e.throttle_for_torque(180, 2000)
    e.reset(2000.0, throttle_deg=th1)
    dt = 1e-3
    film0 = e.outputs()["engine.film_mass_mg"] * 1e-6
    inj = cyl = 0.0
    for k in range(4000):
        e.step(k * dt, dt, th1 if k < 500 else th2, speed_rpm=2000.0)
        o = e.outputs()
        inj += o["engine.fuel_injected_gps"] * 1e-3 * dt
        cyl += o["engine.fuel_cylinder_gps"] * 1e-3 * dt
    film1 = e.outputs()["engine.film_mass_mg"] * 1e-6
    assert inj == pytest.approx(cyl + (film1 - film0), rel=1e-9, abs=1e-12)
    assert film1 > 2 * film0  # more fuel on the wall at high load (X m_inj tau)


def test_lambda_step_reaches_sensor_after_cycle_plus_transport():
    """Open loop, constant flow: a fuel step shows at the sensor position exactly
    4 pi / omega + V rho / m_dot later (eq. 5.16 + 5.18)."""
    p = closed_loop_off(EngineParams())
    p = dataclasses.replace(p, wall_wetting=WallWettingParams(x=0.0))
    e = SIEngine(p)
    th = e.throttle_for_torque(75, 2000)
    e.reset(2000.0, throttle_deg=th)
    dt = 1e-4
    for k in range(2000):  # settle
        e.step(k * dt, dt, th, speed_rpm=2000.0)
    t_cycle = e.cycle_delay_s
    t_transport = e.transport_delay_s
    assert t_cycle == pytest.approx(120 / 2000)
    # step the fuel: change the ECU's fuel scale by swapping constants (injector error +10 %)
    e.constants.ecu.fuel_scale = 1.1
    t_step = 2000 * dt
    arrival = None
    for k in range(2000, 12000):
        e.step(k * dt, dt, th, speed_rpm=2000.0)
        if arrival is None and e.lambda_at_sensor < 0.95:
            arrival = (k + 1) * dt - t_step
            break
    assert arrival is not None
    # within 5 steps (0.5 ms, < 1 % of the delay): the richer gas is slightly denser, and the
    # step is interpolated across one stored parcel
    assert arrival == pytest.approx(t_cycle + t_transport, abs=5 * dt)


# ---------------------------------------------------------------- emissions
def test_element_balance_and_water_gas_shift():
    p = np.zeros(chem.N_SPECIES)
    y = 1.87
    for lam in (0.7, 0.85, 0.95, 1.0, 1.1, 1.4):
        chem.products(lam, 0.04, 0.0, 0.01, 0.0, y, 0.0, p)
        a_s = chem.stoich_o2(y, 0.0)
        carbon = p[chem.CO] + p[chem.CO2] + p[chem.HC]
        hydrogen = 2 * p[chem.H2] + 2 * p[chem.H2O] + y * p[chem.HC]
        oxygen = p[chem.CO] + 2 * p[chem.CO2] + p[chem.H2O] + 2 * p[chem.O2]
        assert carbon == pytest.approx(1.0, rel=1e-12)
        assert hydrogen == pytest.approx(y, rel=1e-12)
        assert oxygen == pytest.approx(2 * lam * a_s, rel=1e-12)
    chem.products(0.85, 0.0, 0.0, 0.0, 0.0, y, 0.0, p)  # a single rich parcel: WGS equilibrium holds
    k = p[chem.CO] * p[chem.H2O] / (p[chem.CO2] * p[chem.H2])
    assert k == pytest.approx(chem.K_WGS, rel=1e-9)
    assert p[chem.O2] == 0.0


@pytest.mark.parametrize("sigma", [0.15, 0.3, 0.6])
@pytest.mark.parametrize("lam", [0.6, 0.7])
def test_element_balance_closes_with_a_wide_spread_far_rich(lam, sigma):
    """Parcels of a wide spread richer than the rich limit are left out of the quadrature, not
    clipped to it (clipping made oxygen: 2.4 % at lambda 0.6, sigma 0.15): O, C, H close."""
    y, z = 1.87, 0.05
    a_s = chem.stoich_o2(y, z)
    p = np.zeros(chem.N_SPECIES)
    for slip, hc_frac, misfire in ((0.0, 0.0, 0.0), (0.02, 0.05, 0.1)):
        chem.products(lam, sigma, slip, hc_frac, misfire, y, z, p)
        assert np.all(p >= 0.0)
        carbon = p[chem.CO] + p[chem.CO2] + p[chem.HC]
        hydrogen = 2 * p[chem.H2] + 2 * p[chem.H2O] + y * p[chem.HC]
        oxygen = p[chem.CO] + 2 * p[chem.CO2] + p[chem.H2O] + 2 * p[chem.O2] + z * p[chem.HC]
        assert carbon == pytest.approx(1.0, rel=1e-12)
        assert hydrogen == pytest.approx(y, rel=1e-12)
        assert oxygen == pytest.approx(2 * lam * a_s + z, rel=1e-12)  # the air's O and the fuel's
        assert p[chem.N2] == pytest.approx(lam * a_s * chem.N2_PER_O2, rel=1e-12)


def test_stoichiometric_air_fuel_ratio_and_air_molar_mass():
    """Heywood's air, O2 + 3.773 atmospheric N2 (28.16 g/mol, sec. 3.2): AFs = 14.60 for CH1.87
    (SPEC 16), and the molar mass of the same air is 28.96 g/mol."""
    from bench.gas import M_AIR_KGPMOL

    assert chem.afr_stoich(1.87, 0.0) == pytest.approx(14.60, abs=0.005)
    assert M_AIR_KGPMOL == pytest.approx(28.96e-3, abs=0.005e-3)
    # the AFs is the air of the same composition: a_s (1 + 3.773) M_air / M_fuel
    a_s = chem.stoich_o2(1.87, 0.0)
    m_fuel = 12.011e-3 + 1.87 * 1.008e-3
    assert chem.afr_stoich(1.87, 0.0) == pytest.approx(a_s * (1 + chem.N2_PER_O2) * M_AIR_KGPMOL / m_fuel, rel=1e-12)


def test_stationary_emissions_at_2000rpm_part_load_in_thesis_ranges():
    """Engine-out at lambda = 1, 2000 rpm part load, averaged over the closed-loop ripple,
    inside the stationary columns of thesis Tables 6.1/6.2."""
    e = SIEngine()
    th = e.throttle_for_torque(75.0, 2000.0)
    e.reset(2000.0, throttle_deg=th)
    dt = 1e-3
    acc = []
    for k in range(10000):
        e.step(k * dt, dt, th, speed_rpm=2000.0)
        if k > 3000:
            acc.append([e.outputs()[s] for s in ("exhaust.co_pct", "exhaust.hc_ppm", "exhaust.nox_ppm",
                                                  "exhaust.o2_pct", "engine.lambda")])
    co, hc, nox, o2, lam = np.mean(acc, axis=0)
    assert lam == pytest.approx(1.0, abs=0.01)
    assert 0.4 <= co <= 0.8
    assert 700 <= hc <= 1900
    assert 2500 <= nox <= 3500
    assert 0.7 <= o2 <= 0.9


def test_emissions_follow_lambda_the_way_heywood_shows():
    e = SIEngine()

    def at(lam):
        x = e.exhaust_state(lam, 0.02, 2000 * math.pi / 30, 1.0).x
        d = 1 - x[H2O]
        return {"co": x[CO] / d, "o2": x[O2] / d, "hc": x[HC] / d, "nox": x[NOX] / d}

    rich, one, lean, misfire = at(0.85), at(1.0), at(1.08), at(1.6)
    assert rich["co"] > 5 * one["co"] and rich["o2"] < one["o2"]
    assert lean["o2"] > one["o2"] and lean["co"] < one["co"]
    assert lean["nox"] > one["nox"] > rich["nox"]  # NOx peaks slightly lean
    assert misfire["hc"] > 10 * one["hc"] and misfire["o2"] > lean["o2"]  # misfire passes fuel and air


def test_torque_lambda_correction_shape(engine):
    q = engine.constants.torque
    f = lambda lam: lambda_torque_factor(lam, q)  # noqa: E731
    assert f(1.0) == pytest.approx(1.0, abs=1e-3)
    assert f(0.9) > 1.0  # slight gain just rich of 1
    assert f(1.2) < 1.0 and f(1.3) < f(1.2)  # falling lean
    assert f(1.6) < 0.3 * f(1.3)  # misfire


# ---------------------------------------------------------------- crank and stall
def test_fuel_cut_lets_speed_sag_and_stall_is_reported():
    p = EngineParams()
    e = SIEngine(p)
    e.reset(1500.0, throttle_deg=e.throttle_for_torque(30.0, 1500.0))
    dt = 1e-3
    e.constants.ecu.fuel_scale = 0.0  # no fuel at all
    speeds = []
    for k in range(8000):
        e.step(k * dt, dt, 10.0, load_torque_Nm=5.0, inertia_kgm2=0.3)
        speeds.append(e.speed_rpm)
    assert speeds[500] < 1500.0
    assert e.stalled and e.speed_rpm >= 0.0
    assert min(speeds) >= 0.0  # never backwards
    assert e.outputs()["engine.fuel_injected_gps"] == 0.0


def test_brake_efficiency_is_power_over_fuel_heat_and_plausible():
    """engine.efficiency = M omega / (m_fuel LHV) (engine.fuel.lhv_MJ_per_kg); an SI engine's brake
    efficiency at 2000 rpm rises with load to about a third (Heywood 1988, ch. 15)."""
    e = SIEngine()
    out = {}
    for tq in (20.0, 180.0):
        e.reset(2000.0, throttle_deg=e.throttle_for_torque(tq, 2000.0))
        for k in range(200):
            e.step(k * 1e-3, 1e-3, e.throttle_deg, speed_rpm=2000.0)
        o = e.outputs()
        fuel_W = o["engine.fuel_cylinder_gps"] * 1e-3 * e.params.fuel.lhv_MJ_per_kg * 1e6
        assert o["engine.efficiency"] == pytest.approx(o["engine.torque_Nm"] * 2000 * math.pi / 30 / fuel_W, rel=1e-3)
        out[tq] = o["engine.efficiency"]
    assert 0.05 < out[20.0] < out[180.0] < 0.42
    p = dataclasses.replace(EngineParams(), fuel=dataclasses.replace(EngineParams().fuel, lhv_MJ_per_kg=86.0))
    e2 = SIEngine(p)
    e2.reset(2000.0, throttle_deg=e2.throttle_for_torque(180.0, 2000.0))
    e2.step(0.0, 1e-3, e2.throttle_deg, speed_rpm=2000.0)
    assert e2.outputs()["engine.efficiency"] == pytest.approx(out[180.0] / 2, rel=0.01)


def test_the_engine_reproduces_its_own_map_at_every_map_point():
    """The air map (eq. 5.10 -> 5.11 resampled onto an even air axis) gives back the CSV's torque,
    friction, NOx and O2 at every point of the map, at every speed: with a coarse axis the light-
    load points of the low speeds were cut by up to 4.5 % (found by the bench map round trip)."""
    from bench.engine.model import air_map_for
    from bench.engine.stationary_map import SHIPPED_MAP, load_map
    from bench.numerics.interp import grid_point, grid_value

    p = EngineParams()
    m = load_map(str(SHIPPED_MAP), chem.afr_stoich(p.fuel.h_to_c, p.fuel.o_to_c), p.geometry.displacement_l * 1e-3)
    am = air_map_for(p)
    worst = {}
    for k in range(m.speed_rpm.size):
        cell = grid_point(am.air_kgps, am.omega_radps, m.air_flow_gps[k] / 1000.0, m.speed_rpm[k] * math.pi / 30.0)
        for name, table, want, floor in (("torque", am.torque_Nm, m.torque_Nm[k], 10.0),
                                         ("nox", am.nox_ppm, m.nox_ppm[k], 50.0),
                                         ("o2", am.o2_pct, m.o2_pct[k], 0.05)):
            err = abs(grid_value(table, *cell) - want) / max(abs(want), floor)
            worst[name] = max(worst.get(name, 0.0), err)
    assert worst["torque"] < 0.002, worst
    assert worst["nox"] < 0.01 and worst["o2"] < 0.01, worst


def test_the_chemistry_fitted_at_the_map_points_gives_their_co_and_hc():
    """sigma and the HC fraction are fitted at each map point and interpolated between: at the
    points the chemistry gives back the CSV's CO and HC (2000 and 700 rpm columns)."""
    from bench.engine.model import air_map_for
    from bench.engine.stationary_map import SHIPPED_MAP, load_map
    from bench.numerics.interp import grid_point, grid_value

    p = EngineParams()
    y, z = p.fuel.h_to_c, p.fuel.o_to_c
    m = load_map(str(SHIPPED_MAP), chem.afr_stoich(y, z), p.geometry.displacement_l * 1e-3)
    am = air_map_for(p)
    prod, dry = np.zeros(chem.N_SPECIES), np.zeros(chem.N_SPECIES)
    for k in np.nonzero(np.isin(m.speed_rpm, (700.0, 2000.0)))[0]:
        cell = grid_point(am.air_kgps, am.omega_radps, m.air_flow_gps[k] / 1000.0, m.speed_rpm[k] * math.pi / 30.0)
        chem.products(1.0, grid_value(am.sigma, *cell), 0.0, grid_value(am.hc_frac, *cell), 0.0, y, z, prod)
        chem.dry_fractions(prod, dry)
        assert 100 * dry[chem.CO] == pytest.approx(m.co_pct[k], rel=0.01, abs=0.005)
        assert 1e6 * dry[chem.HC] / 3.0 == pytest.approx(m.hc_ppm[k], rel=0.02, abs=5.0)  # C1 -> ppm C3


# ---------------------------------------------------------------- the settled start with ECU errors
@pytest.mark.parametrize("eta_v_error, fuel_scale, closed, air_estimate", [
    (1.1, 1.0, True, "speed_density"), (1.0, 1.1, True, "speed_density"), (0.9, 1.0, True, "speed_density"),
    (1.0, 1.1, True, "hot_wire"), (1.0, 1.5, True, "speed_density"),  # the last: the correction at its limit
    (1.1, 1.0, False, "speed_density"), (1.0, 1.1, False, "speed_density"), (1.0, 0.9, False, "hot_wire"),
])
def test_a_run_with_ecu_errors_starts_settled(eta_v_error, fuel_scale, closed, air_estimate):
    # SPEC 3: the run starts in the state it settles to, the controller settled too: over the first
    # second lambda and the correction hold (on average over the switching loop's cycle) the values
    # of the settled run (an unsettled start moved from lambda 0.935 to 0.97 in 0.6 s)
    p = EngineParams()
    cl = dataclasses.replace(p.ecu.lambda_control, enabled=closed)
    p = dataclasses.replace(p, ecu=dataclasses.replace(p.ecu, eta_v_error=eta_v_error, fuel_scale=fuel_scale,
                                                      lambda_control=cl, air_estimate=air_estimate))
    e = SIEngine(p)
    e.reset(2000.0, throttle_deg=20.0)
    dt, n = 1e-3, 3000
    lam, corr = np.empty(n), np.empty(n)
    for k in range(n):
        e.step(k * dt, dt, 20.0, speed_rpm=2000.0)
        lam[k], corr[k] = e.y.lambda_, e.y.fuel_correction
    first, settled = slice(0, 1000), slice(2000, 3000)
    err = (eta_v_error if air_estimate == "speed_density" else 1.0) * fuel_scale  # fuel / stoichiometric
    limit = p.ecu.lambda_control.limit
    want_corr = min(max(1.0 / err - 1.0, -limit), limit) if closed else 0.0
    want_lam = 1.0 / (err * (1.0 + want_corr))
    for part in (first, settled):
        assert lam[part].mean() == pytest.approx(want_lam, abs=3e-3)
        assert corr[part].mean() == pytest.approx(want_corr, abs=4e-3)
    assert lam[first].mean() == pytest.approx(lam[settled].mean(), abs=3e-3)
    assert corr[first].mean() == pytest.approx(corr[settled].mean(), abs=3e-3)
    if not closed or abs(1.0 / err - 1.0) > limit:  # no switching: nothing moves at all
        assert np.ptp(lam) < 1e-9 and np.ptp(corr) < 1e-12
