"""Exhaust transport to the valve and the bag: conservation, plug-flow delay, dry basis, provenance."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.tes_valve import Bag, ExhaustTransport, PortGas, TesParams, TesSampler
from bench.gas import R_J_PER_MOLK, dry_pct_ppm, to_record
from bench.instruments.analyzer import GASES

Y_FUEL = 1.87  # CH1.87 (SPEC 16)
M_KGPMOL = {"co": 0.02801, "co2": 0.04401, "hc": 0.01388, "nox": 0.03001, "o2": 0.032, "h2": 0.002016,
            "h2o": 0.018015, "n2": 0.028013}


def make_gas(lambda_: float, made_s: float = 0.0, mass_flow_gps: float = 30.0, T_K: float = 900.0) -> PortGas:
    """Test exhaust of CH1.87 at ``lambda_``: complete combustion lean, CO/H2 = 3 rich (O balance),
    plus 1000 ppm HC (C1) and 2000 ppm NOx (wet) taken from N2. Ideal gas at 101.325 kPa, T_K."""
    a = lambda_ * (1 + Y_FUEL / 4)  # mol O2 per mol fuel carbon
    if lambda_ >= 1:
        n = {"co2": 1.0, "co": 0.0, "h2": 0.0, "h2o": Y_FUEL / 2, "o2": a - (1 + Y_FUEL / 4)}
    else:
        c = 0.75 * (2 + Y_FUEL / 2 - 2 * a)  # O atoms: 2(1-c) + c + (y/2 - c/3) = 2a
        n = {"co2": 1 - c, "co": c, "h2": c / 3, "h2o": Y_FUEL / 2 - c / 3, "o2": 0.0}
    n["n2"] = 3.773 * a
    tot = sum(n.values())
    x = {k: v / tot for k, v in n.items()}
    x["hc"], x["nox"] = 1000e-6, 2000e-6
    x["n2"] -= x["hc"] + x["nox"]
    M = sum(x[k] * M_KGPMOL[k] for k in x)
    rho = 101325.0 * M / (R_J_PER_MOLK * T_K)
    return PortGas(made_s=made_s, lambda_=lambda_, mass_flow_kgps=mass_flow_gps * 1e-3, density_kgpm3=rho,
                   molar_mass_kgpmol=M, **{f"x_{k}": v for k, v in x.items()})


def dry_pct(gas: PortGas, s: str) -> float:
    return getattr(gas, f"x_{s}") / (1 - gas.x_h2o)


def test_gas_helper_is_consistent():
    for lam in (0.85, 1.0, 1.2):
        g = make_gas(lam)
        assert math.isclose(sum(getattr(g, f"x_{s}") for s in M_KGPMOL), 1.0, rel_tol=1e-12)
        assert min(getattr(g, f"x_{s}") for s in M_KGPMOL) >= 0


@pytest.mark.parametrize("stroke_s", [0.0, 0.02])
def test_bag_moles_equal_integral_of_diverted_flow(stroke_s):
    p = TesParams(stroke_s=stroke_s, split_fraction=0.4)
    s = TesSampler(p, cycle_period_s=None)
    gas = make_gas(0.95)
    s.reset(gas)
    dt = 1e-3
    s.valve.command_open(0.2)
    integral = 0.0
    for k in range(1000):
        s.step(k * dt, dt, 50.0, gas._replace(made_s=k * dt))
        integral += s.valve.mean_position * p.split_fraction * gas.molar_flow_molps * (1 - gas.x_h2o) * dt
    n_dry_flow = p.split_fraction * gas.molar_flow_molps * (1 - gas.x_h2o)
    # conservation, and ∫ position dt = open duration (equal delays on opening and closing)
    assert s.bag.dry_mol == pytest.approx(integral, rel=1e-12)
    assert s.bag.dry_mol == pytest.approx(n_dry_flow * p.open_duration_s, rel=1e-9)
    assert sum(q["moles"] for q in s.bag.parcels()) == pytest.approx(s.bag.dry_mol, rel=1e-12)
    for sp in ("co", "co2", "o2", "n2", "hc", "nox"):
        assert s.bag.moles[sp] == pytest.approx(integral * dry_pct(gas, sp), rel=1e-9, abs=1e-15)
    assert s.bag.water_mol == pytest.approx(integral * gas.x_h2o / (1 - gas.x_h2o), rel=1e-9)
    # what did not go into the bag went on to the catalyst
    out = s.outputs()
    assert out["valve.sample_flow_gps"] + out["valve.catalyst_flow_gps"] == pytest.approx(30.0)


def test_dry_composition_volume_and_overfill():
    p = TesParams(bag_capacity_l=10.0, split_fraction=1.0)
    bag = Bag(p)
    gas = make_gas(1.1)
    n_total = 0.5 / (1 - gas.x_h2o)  # 0.5 mol dry
    bag.step(0.0, 1.0, 1.0, gas._replace(mass_flow_kgps=n_total * gas.molar_mass_kgpmol))
    assert bag.dry_mol == pytest.approx(0.5)
    assert bag.volume_l == pytest.approx(0.5 * 22.414, rel=1e-4)  # molar volume at 0 °C, 1 atm
    c = bag.composition()
    assert c["co2_pct"] == pytest.approx(100 * dry_pct(gas, "co2"))
    assert c["o2_pct"] == pytest.approx(100 * dry_pct(gas, "o2"))
    assert c["hc_ppm"] == pytest.approx(1e6 * dry_pct(gas, "hc") / 3.0)  # ppm C3 from the C1 carbon count
    assert sum(bag.dry_fractions().values()) == pytest.approx(1.0)
    # the bag reads its gas as the analyser reads the same gas wet (one dry %/ppm-C3 conversion)
    reading = np.zeros(5)
    dry_pct_ppm(to_record(gas).x, reading)
    assert [c[g] for g in GASES] == pytest.approx(reading.tolist(), rel=1e-12)
    assert bag.outputs()["bag.overfill"] == 1.0 and bag.outputs()["bag.fill"] == pytest.approx(1.1207, rel=1e-3)


def test_transport_delay_is_volume_over_volume_flow():
    V_l = 2.5
    tr = ExhaustTransport(V_l)
    gas = make_gas(1.0, mass_flow_gps=20.0)
    tr.reset(gas)
    delay = V_l * 1e-3 * gas.density_kgpm3 / gas.mass_flow_kgps  # eq. 5.18
    dt = 1e-3
    for k in range(2000):
        out = tr.step(k * dt, dt, gas._replace(made_s=(k + 1) * dt))
        if k in (10, 1999):  # also right after reset: the steady history has the same age
            assert (k + 1) * dt - out.made_s == pytest.approx(delay, abs=2 * dt)
    assert out.mass_flow_kgps == pytest.approx(gas.mass_flow_kgps)


def test_transport_with_varying_flow_moves_one_pipe_volume():
    """Plug flow (eq. 5.17): the volume that passed between made_s and now equals the pipe volume."""
    V_m3 = 2.5e-3
    tr = ExhaustTransport(2.5)
    dt = 1e-3
    t = np.arange(4000) * dt
    flow_gps = 15 + 10 * np.sin(2 * np.pi * t / 1.3)
    g0 = make_gas(1.0)
    tr.reset(g0._replace(mass_flow_kgps=flow_gps[0] * 1e-3))
    q = flow_gps * 1e-3 / g0.density_kgpm3
    cum = np.concatenate([[0.0], np.cumsum(q * dt)])  # cumulative volume at t = k dt
    for k in range(len(t)):
        out = tr.step(t[k], dt, g0._replace(made_s=t[k] + dt, mass_flow_kgps=flow_gps[k] * 1e-3))
    passed = cum[-1] - np.interp(out.made_s, np.arange(len(cum)) * dt, cum)
    assert passed == pytest.approx(V_m3, rel=2e-3)


def test_gas_in_bag_was_made_before_the_valve_opened():
    p = TesParams()
    s = TesSampler(p, phase_of=lambda t: (t / 4.0) % 1.0)
    gas = make_gas(1.0, mass_flow_gps=25.0)
    s.reset(gas)
    delay = p.volume_to_valve_l * 1e-3 * gas.density_kgpm3 / gas.mass_flow_kgps
    dt = 1e-3
    s.valve.command_open(1.0)
    for k in range(2000):
        s.step(k * dt, dt, 50.0, gas._replace(made_s=(k + 1) * dt))
    parcels = s.bag.parcels()
    assert parcels
    for q in parcels:
        assert q["entered_s"] - q["made_s"] == pytest.approx(delay, abs=p.provenance_bin_s + 2 * dt)
        assert q["phase"] == pytest.approx((q["made_s"] / 4.0) % 1.0)
    first = min(q["made_s"] for q in parcels)
    # first gas in: made one transport delay before the valve opened (command + actuator delay)
    assert first == pytest.approx(1.0 + p.open_delay_s - delay, abs=p.provenance_bin_s + 2 * dt)
    assert first < 1.0


def test_bag_of_rich_and_lean_parcels_holds_co_and_o2_at_once():
    p = TesParams()
    bag = Bag(p)
    rich, lean, stationary = make_gas(0.9), make_gas(1.1), make_gas(1.0)
    dt = 1e-3
    for k in range(500):
        bag.step(k * dt, dt, 1.0, (rich if k < 250 else lean)._replace(made_s=k * dt))
    st = {g: 100 * dry_pct(stationary, g) for g in ("co", "o2")}
    c = bag.composition()
    assert c["co_pct"] > st["co"] + 1.0 and c["o2_pct"] > st["o2"] + 0.5
    assert dry_pct(rich, "o2") == 0 and dry_pct(lean, "co") == 0  # no single parcel holds both
    # mixing rule: the bag is the mole-weighted mean of its parcels
    nr, nl = rich.molar_flow_molps * (1 - rich.x_h2o), lean.molar_flow_molps * (1 - lean.x_h2o)
    expect_co = 100 * nr * dry_pct(rich, "co") / (nr + nl)
    assert c["co_pct"] == pytest.approx(expect_co, rel=1e-9)
    lams = sorted({round(q["lambda"], 6) for q in bag.parcels()})
    assert lams[0] == pytest.approx(0.9) and lams[-1] == pytest.approx(1.1)
