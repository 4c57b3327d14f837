"""Analyser: sample-line delay, per-gas T90, 1 Hz stream with its own clock, noise, bag reading."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_tes_bag import make_gas

from bench.instruments.analyzer import GASES, Analyzer, dry_composition, stage_tau_s
from bench.instruments.analyzer import AnalyzerParams
from bench.tes_valve import TesParams, TesSampler

QUIET = dict(noise_co_pct=0.0, noise_co2_pct=0.0, noise_hc_ppm=0.0, noise_nox_ppm=0.0, noise_o2_pct=0.0)
LO = {"co_pct": 0.2, "co2_pct": 14.0, "hc_ppm": 500.0, "nox_ppm": 3000.0, "o2_pct": 0.5}
HI = {"co_pct": 3.0, "co2_pct": 12.0, "hc_ppm": 1500.0, "nox_ppm": 1000.0, "o2_pct": 2.0}


def test_stage_tau_first_order_is_t90_over_ln10():
    assert stage_tau_s(2.0, 1) == pytest.approx(2.0 / math.log(10))


@pytest.mark.parametrize("order", [1, 3])
def test_step_response_has_the_sample_delay_and_the_configured_t90(order):
    p = AnalyzerParams(order=order, t90_co_s=2.0, t90_hc_s=1.5, t90_o2_s=7.0, **QUIET)
    an = Analyzer(p)
    an.reset(LO)
    dt, t_step = 1e-3, 1.0
    reached: dict[str, float] = {}
    started: dict[str, float] = {}
    for k in range(14000):
        t = k * dt
        an.step(t, dt, LO if t + dt < t_step else HI)
        y = an.continuous()
        for g in GASES:
            frac = (y[g] - LO[g]) / (HI[g] - LO[g])
            if frac > 1e-12 and g not in started:
                started[g] = t + dt
            if frac >= 0.9 and g not in reached:
                reached[g] = t + dt
    for g, attr in (("co_pct", "t90_co_s"), ("co2_pct", "t90_co2_s"), ("hc_ppm", "t90_hc_s"),
                    ("nox_ppm", "t90_nox_s"), ("o2_pct", "t90_o2_s")):
        assert started[g] == pytest.approx(t_step + p.sample_delay_s, abs=2 * dt)
        assert reached[g] - t_step - p.sample_delay_s == pytest.approx(getattr(p, attr), abs=3 * dt)


def test_stream_is_1hz_on_its_own_clock():
    p = AnalyzerParams(clock_offset_s=0.37, **QUIET)
    an = Analyzer(p)
    an.reset(LO, t_s=0.0)
    dt = 0.0064  # the physics grid does not hold the analyser's time stamps
    got = []
    for k in range(1500):
        an.step(k * dt, dt, LO)
        got += an.readings()
    times = np.array([t for t, _ in got])
    assert np.allclose(np.diff(times), 1.0, atol=1e-12)
    assert times[0] == pytest.approx(0.37) and len(times) == int((1500 * dt - 0.37) // 1.0) + 1
    assert np.all(np.abs(times / dt - np.round(times / dt)) > 1e-6)  # not on the grid
    assert set(got[0][1]) == {f"analyzer.{g}" for g in GASES}
    assert an.outputs() == got[-1][1]
    assert an.readings() == []  # drained


def test_stream_interpolates_inside_the_step():
    """A sample between two physics steps lies between the responses at the two steps."""
    p = AnalyzerParams(clock_offset_s=0.5, sample_delay_s=0.0, resolution_co_pct=0.0, **QUIET)
    an = Analyzer(p)
    an.reset(LO)
    an.step(0.0, 0.25, HI)
    y0 = an.continuous()["co_pct"]
    an.step(0.25, 0.5, HI)
    y1 = an.continuous()["co_pct"]
    (t, r), = an.readings()
    assert t == 0.5
    assert r["analyzer.co_pct"] == pytest.approx(y0 + (y1 - y0) / 2)


def test_resolution_and_seeded_noise():
    p = AnalyzerParams()
    runs = []
    for seed in (7, 7, 8):
        an = Analyzer(p, rng=seed)
        an.reset(LO)
        out = []
        for k in range(5000):
            an.step(k * 2e-3, 2e-3, LO)
            out += [r["analyzer.co_pct"] for _, r in an.readings()]
        runs.append(out)
    assert runs[0] == runs[1] and runs[0] != runs[2]
    assert np.allclose(np.array(runs[0]) / p.resolution_co_pct, np.round(np.array(runs[0]) / p.resolution_co_pct))
    assert np.std(runs[0]) > 0


def test_dry_composition_removes_the_water():
    g = make_gas(1.05)
    d = dry_composition(g)
    assert d["co2_pct"] == pytest.approx(100 * g.x_co2 / (1 - g.x_h2o))
    assert d["hc_ppm"] == pytest.approx(1e6 * g.x_hc / (1 - g.x_h2o) / 3.0)  # ppm C3 from the C1 count
    assert d["co2_pct"] > 100 * g.x_co2


def test_bag_reading_equals_continuous_reading_in_steady_state():
    gas = make_gas(0.97, mass_flow_gps=25.0)
    an = Analyzer(AnalyzerParams(**QUIET))
    an.reset(dry_composition(gas))
    tes = TesSampler(TesParams(), cycle_period_s=None)
    tes.reset(gas)
    tes.valve.command_open(0.5)
    dt = 2e-3
    for k in range(5000):
        t = k * dt
        tes.step(t, dt, 50.0, gas._replace(made_s=t + dt))
        an.step(t, dt, dry_composition(gas))
    continuous = an.outputs()
    bag = an.analyze_bag(tes.bag)
    for g in GASES:
        assert bag[g] == pytest.approx(continuous[f"analyzer.{g}"], abs=1e-9)
    # with noise, the readings agree within the noise
    noisy = Analyzer(AnalyzerParams(), rng=3).analyze_bag(tes.bag)
    assert noisy["nox_ppm"] == pytest.approx(bag["nox_ppm"], abs=4 * AnalyzerParams().noise_nox_ppm + 1)
