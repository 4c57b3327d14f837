"""Broadband lambda meter and the lab's eq. 6.1 engine torque (SPEC 7, thesis 6.5)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.brake import BrakeParams, EddyCurrentBrake
from bench.config import ConfigError, build
from bench.instruments.lambda_meter import BroadbandLambdaMeter, LambdaMeterParams
from bench.instruments.torque_calc import EngineTorqueCalc, TorqueCalcParams

RPM = 30.0 / math.pi


# ---- broadband lambda meter ----

@pytest.mark.parametrize("dt", [1e-3, 5e-3])
def test_lambda_step_reaches_63_percent_at_dead_time_plus_tau(dt):
    p = LambdaMeterParams(resolution=0.0)
    m = BroadbandLambdaMeter(p)
    m.reset(1.0)
    n = int(round(0.6 / dt))
    y = np.empty(n)
    for k in range(n):
        m.step(k * dt, dt, 1.2)  # step at t = 0
        y[k] = m.outputs()["lambda_meter.lambda"]
    t = np.arange(1, n + 1) * dt  # reading at the end of each step
    assert np.all(y[t <= p.dead_time_s + 1e-9] == 1.0)  # nothing before the dead time
    t63 = t[np.argmax(y >= 1.0 + 0.2 * (1 - math.exp(-1)) - 1e-12)]
    assert t63 == pytest.approx(p.dead_time_s + p.tau_s, abs=dt + 1e-9)
    assert y[-1] == pytest.approx(1.2, abs=1e-3)


def test_lambda_range_air_and_resolution():
    p = LambdaMeterParams()
    m = BroadbandLambdaMeter(p)
    m.reset(1.0)
    for k in range(3000):
        m.step(k * 1e-3, 1e-3, 1e6)  # fuel cut: no fuel, the probe sees air
    assert m.outputs()["lambda_meter.lambda"] == pytest.approx(p.lambda_max)
    m.reset(0.4)  # richer than the range
    assert m.outputs()["lambda_meter.lambda"] == pytest.approx(p.lambda_min)
    m.reset(1.23456)
    v = m.outputs()["lambda_meter.lambda"]
    assert v == pytest.approx(1.235, abs=1e-12)  # resolution 0.001
    with pytest.raises(ConfigError, match="lambda_max"):
        build(LambdaMeterParams, {"lambda_min": 0.9, "lambda_max": 0.8})


def test_lambda_meter_is_its_own_filter_not_the_ecu_sensor():
    # a 20 Hz-logged sine at 2 Hz is attenuated like 1/sqrt(1+(ωτ)^2) behind a first-order lag
    p = LambdaMeterParams(resolution=0.0)
    m = BroadbandLambdaMeter(p)
    m.reset(1.0)
    dt, f = 1e-3, 2.0
    t = np.arange(1, 4001) * dt
    y = []
    for k in range(4000):
        m.step(k * dt, dt, 1.0 + 0.1 * math.sin(2 * math.pi * f * k * dt))
        y.append(m.lambda_)
    keep = t > 1.0
    w = 2 * math.pi * f
    X = np.column_stack([np.sin(w * t[keep]), np.cos(w * t[keep]), np.ones(keep.sum())])
    a, b, _ = np.linalg.lstsq(X, np.array(y)[keep], rcond=None)[0]
    assert math.hypot(a, b) / 0.1 == pytest.approx(1 / math.hypot(1, w * p.tau_s), rel=5e-3)


# ---- eq. 6.1: M_ICE = M_brake + J dω/dt ----

def coupled_run(calc: EngineTorqueCalc, brake: EddyCurrentBrake, m_engine, t_end_s, dt=1e-3, n0=2000.0, J=0.30):
    """Engine of known torque on the brake, J dω/dt = M_e - M_b (J in kg m^2)."""
    n = n0
    brake.reset(n, m_engine(0.0))
    calc.reset(n, m_engine(0.0))
    rows = []
    for k in range(int(round(t_end_s / dt))):
        t = k * dt
        brake.step(t, dt, n)
        me = m_engine(t)
        jw = me - brake.torque_Nm  # J dω/dt, the true inertia torque
        n += jw / J * dt * RPM
        cell = brake.outputs()["brake.torque_Nm"]
        calc.step(t, dt, n, cell)
        rows.append((t + dt, n, me, cell, calc.outputs()["dyno.engine_torque_calc_Nm"], jw))
    return np.array(rows).T


def test_eq61_equals_true_torque_in_steady_state():
    calc = EngineTorqueCalc(TorqueCalcParams(speed_resolution_rpm=1.0, speed_noise_rpm=0.5), np.random.default_rng(5))
    brake = EddyCurrentBrake(BrakeParams(), np.random.default_rng(6))
    t, n, me, cell, mc, jw = coupled_run(calc, brake, lambda t: 130.0, 6.0)
    keep = t > 1.0
    assert np.all(np.abs(n[keep] - 2000.0) < 1e-6)  # steady: the speed does not move
    assert mc[keep].mean() == pytest.approx(130.0, abs=0.3)  # noise/quantisation average out
    # exact without measurement noise: constant inputs give exactly M_brake
    calc2 = EngineTorqueCalc()
    calc2.reset(0.0, 0.0)
    for k in range(5000):
        calc2.step(k * 1e-3, 1e-3, 2500.0, 80.0)
    assert calc2.engine_torque_Nm == pytest.approx(80.0, abs=1e-9)


def test_eq61_tracks_true_torque_in_a_speed_transient():
    m_engine = lambda t: 120.0 + 40.0 * math.sin(2 * math.pi * 0.5 * t)  # noqa: E731  known engine torque
    # a soft speed loop (PI only, low gains) lets the speed swing, so there is an inertia torque to restore
    soft = dict(kp_per_rpm=5e-4, ki_per_rpm_s=5e-4, kd_s_per_rpm=0.0, feedforward="off")
    t, n, me, cell, mc, jw = coupled_run(EngineTorqueCalc(), EddyCurrentBrake(BrakeParams(**soft)), m_engine, 10.0)
    keep = t > 4.0
    rms = lambda x: float(np.sqrt(np.mean(x[keep] ** 2)))  # noqa: E731
    assert n[keep].max() - n[keep].min() > 200.0  # a real speed transient (the TES loop of Fig. 6.1)
    assert rms(jw) > 10.0
    # the load cell misses the inertia torque: M_e - M_cell = J dω/dt (up to the load-cell lag)
    assert rms(me - cell - jw) < 0.15 * rms(jw)
    # eq. 6.1 restores it; what is left is the filters' delay
    assert rms(mc - me) < 0.35 * rms(me - cell)
    # with a fast load cell and a wider derivative filter it tracks closely
    fast = EngineTorqueCalc(TorqueCalcParams(derivative_cutoff_Hz=25.0))
    t, n, me, cell, mc, jw = coupled_run(fast, EddyCurrentBrake(BrakeParams(load_cell_tau_s=1e-3, **soft)), m_engine, 10.0)
    assert rms(mc - me) < 0.05 * rms(jw)
    assert rms(cell - me) > 0.9 * rms(jw)


def test_eq61_uses_its_inertia():
    # a free run-down: no brake torque, the speed falls at a known rate -> M_ICE = J dω/dt
    calc = EngineTorqueCalc(TorqueCalcParams(inertia_kgm2=0.30))
    calc.reset(3000.0, 0.0)
    dt, wdot = 1e-3, -50.0  # rad/s^2
    for k in range(2000):
        calc.step(k * dt, dt, 3000.0 + wdot * (k + 1) * dt * RPM, 0.0)
    assert calc.engine_torque_Nm == pytest.approx(0.30 * wdot, rel=1e-3)  # ZOH staircase ripple only


def test_eq61_inertia_is_the_benchs_own_unless_set():
    # a bench with a heavier brake: eq. 6.1 uses the bench's J (engine + brake, the engine part's)
    from bench.assembly import build_parts
    from bench.params import load_params

    params = load_params(overrides=["brake.inertia_kgm2=0.45"])
    calc = next(p for p in build_parts(params) if isinstance(p, EngineTorqueCalc))
    assert calc.inertia_kgm2 == pytest.approx(params.inertia_kgm2) == pytest.approx(0.60)
    # ... so the estimate stays unbiased in a torque step on that bench (a soft speed loop lets the
    # speed move); a fixed 0.30 would miss half the inertia torque
    soft = dict(kp_per_rpm=5e-4, ki_per_rpm_s=5e-4, kd_s_per_rpm=0.0, feedforward="off")
    step = lambda t: 100.0 if t < 0.5 else 160.0  # noqa: E731
    for j, bias in ((calc.inertia_kgm2, False), (0.30, True)):
        c = EngineTorqueCalc(TorqueCalcParams(inertia_kgm2=None), bench_inertia_kgm2=j)
        t, n, me, cell, mc, jw = coupled_run(c, EddyCurrentBrake(BrakeParams(**soft)), step, 3.0, J=0.60)
        keep = (t > 0.8) & (t < 2.0)  # after the filters' delay, while the speed still moves
        assert np.sqrt(np.mean(jw[keep] ** 2)) > 5.0
        # the part of the inertia torque eq. 6.1 misses: the least-squares gain of (M_calc - M_e) on J dw/dt
        err = float(np.dot(mc[keep] - me[keep], jw[keep]) / np.dot(jw[keep], jw[keep]))
        assert (err < -0.3) if bias else (abs(err) < 0.1), (j, err)
    # a set value is the lab's own estimate and is kept
    assert EngineTorqueCalc(TorqueCalcParams(inertia_kgm2=0.25), bench_inertia_kgm2=0.60).inertia_kgm2 == 0.25


@pytest.mark.parametrize("experiment", ["step_up", "diesel_step"])
def test_the_benchs_inertia_is_its_engines_plus_the_brakes(experiment):
    """eq. 6.1 and the dyno read one inertia: the configured engine's (SI or Diesel) + the brake's."""
    from bench.assembly import Bench
    from bench.params import load_params

    p = load_params(experiment)
    engine = p.diesel.geometry if p.engine.kind == "diesel" else p.engine.geometry
    b = Bench(p)
    assert b.inertia_kgm2 == pytest.approx(engine.inertia_kgm2 + p.brake.inertia_kgm2)
    if p.engine.kind == "diesel":
        assert float(b.parts["engine"].constants.crank.inertia_kgm2) == pytest.approx(b.inertia_kgm2)
