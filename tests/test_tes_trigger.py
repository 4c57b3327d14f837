"""Trigger at the mean manifold pressure, the valve actuator and TES configuration checks."""

from __future__ import annotations

import numpy as np
import pytest

from bench.config import ConfigError, build
from bench.tes_valve import TesParams, ValveActuator, ValveTrigger, validate_tes

T_S = 4.0  # load cycle
DT = 1e-3
MEAN, AMP = 55.0, 25.0  # kPa


def run_trigger(trig: ValveTrigger, cycles: float, noise_kPa: float = 0.0, offset=lambda t: 0.0, t0: float = 0.0):
    rng = np.random.default_rng(1)
    fires, armed_at, levels = [], None, []
    for k in range(round(cycles * T_S / DT)):
        t1 = t0 + (k + 1) * DT
        p = MEAN + offset(t1) + AMP * np.sin(2 * np.pi * t1 / T_S) + noise_kPa * rng.standard_normal()
        if trig.step(t1 - DT, DT, p):
            fires.append(t1)
        if trig.armed and armed_at is None:
            armed_at = t1
        levels.append(trig.level_kPa)
    return np.array(fires), armed_at, np.array(levels)


@pytest.mark.parametrize("edge, first, per_cycle", [("rising", 0.0, 1), ("falling", 0.5, 1), ("both", 0.0, 2)])
def test_fires_once_per_crossing_on_the_edge_never_before_armed(edge, first, per_cycle):
    p = TesParams(edge=edge, hysteresis_kPa=2.0, openings_per_bag=1000, holdoff_s=0.5)
    trig = ValveTrigger(p, cycle_period_s=T_S)
    fires, armed_at, _ = run_trigger(trig, cycles=6.1, noise_kPa=0.5)  # noise well inside the band
    assert armed_at == pytest.approx(T_S, abs=2 * DT)  # one full cycle learned
    assert fires.min() > armed_at
    # true crossings of (max+min)/2 = MEAN after arming (the first one needs the re-arming swing)
    step = T_S / per_cycle
    crossings = np.arange(first * T_S, 6.05 * T_S, step)
    crossings = crossings[crossings > armed_at + 0.25 * T_S]
    assert len(fires) == len(crossings)
    # noise of 0.5 kPa on a slope of 2 pi AMP / T = 39 kPa/s shifts the crossing by ~13 ms at most (4 sigma)
    assert np.abs(fires - crossings).max() < DT + 4 * 0.5 / (2 * np.pi * AMP / T_S)
    assert trig.level_kPa == pytest.approx(MEAN, abs=4 * 0.5)  # extremes include the noise


def test_exact_crossing_within_one_step_without_noise():
    trig = ValveTrigger(TesParams(edge="rising", hysteresis_kPa=1.0), cycle_period_s=T_S)
    fires, _, _ = run_trigger(trig, cycles=4.0)
    expected = np.arange(2, 4) * T_S
    assert len(fires) == 2
    assert np.all((fires - expected >= -1e-9) & (fires - expected <= DT + 1e-9))


def test_learns_the_period_when_none_is_given():
    trig = ValveTrigger(TesParams(edge="rising", hysteresis_kPa=1.0), cycle_period_s=None)
    fires, armed_at, _ = run_trigger(trig, cycles=6.0)
    assert trig.period_s == pytest.approx(T_S, abs=2 * DT)
    assert armed_at >= T_S
    assert len(fires) >= 3
    assert np.all(np.abs(fires / T_S - np.round(fires / T_S)) * T_S <= DT + 1e-9)


def test_level_tracks_a_drifting_loop():
    trig = ValveTrigger(TesParams(hysteresis_kPa=1.0), cycle_period_s=T_S)
    _, _, levels = run_trigger(trig, cycles=8.0, offset=lambda t: 10.0 if t > 3 * T_S else 0.0)
    assert levels[int(2.5 * T_S / DT)] == pytest.approx(MEAN, abs=0.05)
    assert levels[-1] == pytest.approx(MEAN + 10.0, abs=0.05)  # the window forgot the old extremes
    assert trig.outputs()["valve.trigger_level_kPa"] == pytest.approx(MEAN + 10.0, abs=0.05)


def test_no_arming_while_the_swing_is_inside_the_band():
    trig = ValveTrigger(TesParams(hysteresis_kPa=30.0, holdoff_s=0.5), cycle_period_s=T_S)
    fires, armed_at, _ = run_trigger(trig, cycles=3.0)
    assert armed_at is None and len(fires) == 0


def test_n_openings_per_bag_and_manual_open():
    trig = ValveTrigger(TesParams(openings_per_bag=2, hysteresis_kPa=1.0), cycle_period_s=T_S)
    trig.manual_open()  # honoured although not armed yet
    assert trig.step(0.0, DT, MEAN) and trig.openings == 1
    fires, _, _ = run_trigger(trig, cycles=6.0)
    assert len(fires) == 1 and trig.openings == 2  # then no more into this bag
    trig.reset_bag()
    assert trig.openings == 0
    fires, _, _ = run_trigger(trig, cycles=2.0, t0=6 * T_S)
    assert len(fires) >= 1
    assert trig.outputs()["valve.openings"] == float(trig.openings)


@pytest.mark.parametrize("stroke_s", [0.0, 0.01])
def test_valve_open_time_equals_duration_shifted_by_the_delays(stroke_s):
    p = TesParams(open_duration_s=0.5, open_delay_s=0.03, close_delay_s=0.03, stroke_s=stroke_s)
    v = ValveActuator(p)
    t_fire = 0.1
    area = cmd_time = 0.0
    t_open = t_closed = None
    for k in range(1000):
        t = k * DT
        if abs(t + DT - t_fire) < 1e-12:
            assert v.command_open(t + DT)
        v.step(t, DT)
        area += v.mean_position * DT
        cmd_time += v.command * DT
        if v.position > 0.5 and t_open is None:
            t_open = t + DT
        if t_open is not None and v.position < 0.5 and t_closed is None:
            t_closed = t + DT
    assert area == pytest.approx(0.5, abs=1e-9)  # ∫ position dt = duration
    assert cmd_time == pytest.approx(0.5, abs=DT + 1e-9)
    assert t_open == pytest.approx(t_fire + 0.03 + stroke_s / 2, abs=DT + 1e-9)
    assert t_closed == pytest.approx(t_fire + 0.5 + 0.03 + stroke_s / 2, abs=DT + 1e-9)
    assert v.openings == [{"open_s": pytest.approx(t_fire), "close_s": pytest.approx(t_fire + 0.5)}]
    assert v.command == 0.0 and v.position == 0.0
    assert set(v.outputs()) == {"valve.command", "valve.position"}


def test_duration_longer_than_the_cycle_is_rejected():
    with pytest.raises(ConfigError, match="open_duration_s.*load cycle"):
        validate_tes(TesParams(open_duration_s=5.0, holdoff_s=5.0), cycle_period_s=4.0)
    with pytest.raises(ConfigError, match="half the load cycle"):
        validate_tes(TesParams(edge="both", open_duration_s=1.5, holdoff_s=1.5), cycle_period_s=2.0)
    with pytest.raises(ConfigError, match="holdoff_s"):
        validate_tes(TesParams(open_duration_s=0.5, holdoff_s=0.1), cycle_period_s=4.0)
    with pytest.raises(ConfigError, match="holdoff_s"):
        validate_tes(TesParams(holdoff_s=5.0), cycle_period_s=4.0)
    validate_tes(TesParams(), cycle_period_s=4.0)  # the defaults fit a 4 s loop


def test_misspelled_edge_names_the_key_and_the_allowed_words():
    with pytest.raises(ConfigError) as exc:
        build(TesParams, {"edge": "risng"}, source="exp.toml", prefix="tes.")
    msg = str(exc.value)
    assert "tes.edge" in msg and "'rising'" in msg and "'falling'" in msg and "'both'" in msg
    assert "did you mean 'rising'" in msg
    with pytest.raises(ConfigError, match="tes.edge.*'rising', 'falling', 'both'"):
        TesParams(edge="up")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="open_duration_s"):
        build(TesParams, {"open_duration_s": -1.0})


def test_edge_and_enable_change_while_running():
    """What a CAN ValveCommand sets at run time: the edge and whether crossings open the valve."""
    trig = ValveTrigger(TesParams(edge="rising", hysteresis_kPa=2.0, openings_per_bag=1000, holdoff_s=0.5),
                        cycle_period_s=T_S)
    fires, _, _ = run_trigger(trig, cycles=3.1)
    assert len(fires) == 2 and all(abs(f / T_S - round(f / T_S)) < 0.01 for f in fires)  # rising: t = k T
    trig.set_edge("falling")
    assert trig.edge == "falling"
    fires, _, _ = run_trigger(trig, cycles=2.0, t0=3.1 * T_S)
    assert len(fires) == 2 and all(abs((f / T_S - 0.5) - round(f / T_S - 0.5)) < 0.01 for f in fires)  # falling
    trig.set_enabled(False)
    fires, _, levels = run_trigger(trig, cycles=2.0, t0=5.1 * T_S)
    assert len(fires) == 0 and trig.armed  # the level is still learned
    trig.manual_open()
    assert trig.step(7.1 * T_S, DT, MEAN)  # a manual open still works
    with pytest.raises(ConfigError, match="'rising', 'falling', 'both'"):
        trig.set_edge("up")


def test_valve_open_duration_change_applies_to_the_next_command():
    v = ValveActuator(TesParams(open_duration_s=0.5))
    v.set_open_duration(0.2)
    assert v.command_open(1.0)
    assert v.openings[-1]["close_s"] - v.openings[-1]["open_s"] == pytest.approx(0.2)
    with pytest.raises(ConfigError, match="0 < duration <= 60"):
        v.set_open_duration(0.0)
