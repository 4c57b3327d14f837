"""Eddy-current brake (SPEC 4): absorbs only, capacity envelope, speed PI through the crank equation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bench.brake import BrakeParams, EddyCurrentBrake, drag_Nm, envelope_Nm, torque_law_Nm
from bench.config import ConfigError, build

P = BrakeParams()
J = 0.30  # engine + brake inertia, kg m^2 (SPEC 16)
DT = 1e-3
RPM = 30.0 / math.pi  # rad/s -> rpm


def crank(brake: EddyCurrentBrake, n_rpm: float, load, t_end_s: float, t0_s: float = 0.0, feedforward=True):
    """Integrate J dω/dt = M_load(t) - M_brake; the brake sees the speed at the start of the step
    and, with ``feedforward``, the load torque of the step before (as the bench's eq. 6.1 gives it)."""
    rows = []
    m_prev = load(t0_s)
    for k in range(int(round((t_end_s - t0_s) / DT))):
        t = t0_s + k * DT
        brake.step(t, DT, n_rpm, m_prev if feedforward else math.nan)
        m_prev = load(t)
        n_rpm = max(n_rpm + (load(t) - brake.torque_Nm) / J * DT * RPM, 0.0)
        rows.append((t + DT, n_rpm, brake.torque_Nm, brake.excitation, brake.outputs()["brake.torque_Nm"]))
    return np.array(rows)


def test_defaults_build_from_config():
    assert build(BrakeParams, {}) == P
    with pytest.raises(ConfigError, match="mode"):
        build(BrakeParams, {"mode": "motoring"})


def test_zero_torque_at_standstill_in_every_mode():
    for x in (0.0, 0.5, 1.0):
        assert torque_law_Nm(P, 0.0, x) == 0.0
        assert torque_law_Nm(P, -100.0, x) == 0.0
    for mode in ("speed", "torque", "excitation"):
        b = EddyCurrentBrake(BrakeParams(mode=mode, excitation_setpoint=1.0, torque_setpoint_Nm=300.0, speed_setpoint_rpm=0.0))
        for k in range(500):
            b.step(k * DT, DT, 0.0)
            assert b.torque_Nm == 0.0


def test_subnormal_speed_is_standstill_not_a_division_by_zero():
    # found by hypothesis in CI: n = 5e-324 rpm made omega underflow to exactly 0
    for n in (5e-324, 1e-310, math.ulp(0.0)):
        assert envelope_Nm(P, n) == 0.0
        b = EddyCurrentBrake(BrakeParams(mode="speed"))
        b.reset(n, 0.0)
        b.step(0.0, DT, n)
        assert b.torque_Nm >= 0.0


def test_capacity_envelope():
    n_corner = P.rated_power_W / P.torque_limit_Nm * RPM
    # low speed: eddy-current torque at full excitation is quadratic in speed
    e1, e2 = envelope_Nm(P, 300.0), envelope_Nm(P, 600.0)
    assert e2 / e1 == pytest.approx(4.0, rel=1e-12)
    assert envelope_Nm(P, P.knee_speed_rpm) == pytest.approx(P.torque_limit_Nm)
    speeds = np.linspace(0.0, P.max_speed_rpm, 2001)
    full = np.array([torque_law_Nm(P, n, 1.0) for n in speeds])
    assert full.max() <= P.torque_limit_Nm + 1e-9  # torque limit (drag included)
    assert np.all(full * speeds / RPM <= P.rated_power_W * (1 + 1e-12))  # power limit
    # above the corner speed the full-excitation brake absorbs exactly the rated power
    for n in (n_corner * 1.2, 6000.0, 9000.0):
        assert torque_law_Nm(P, n, 1.0) * n / RPM == pytest.approx(P.rated_power_W, rel=1e-12)
    # drag: a loss, zero at standstill, 1 % of the rating at the corner speed
    assert drag_Nm(P, 0.0) == 0.0
    assert drag_Nm(P, n_corner) == pytest.approx(0.01 * P.torque_limit_Nm)
    assert torque_law_Nm(P, 2000.0, 0.0) == pytest.approx(drag_Nm(P, 2000.0)) and drag_Nm(P, 2000.0) > 0


modes = st.sampled_from(["speed", "torque", "excitation"])


@settings(max_examples=60, deadline=None)
@given(
    mode=modes,
    n0=st.floats(0.0, 10000.0),
    m0=st.floats(-50.0, 600.0),
    n_set=st.floats(0.0, 10000.0),
    m_set=st.floats(0.0, 400.0),
    x_set=st.floats(0.0, 1.0),
    speeds=st.lists(st.floats(-500.0, 12000.0), min_size=1, max_size=40),
    dts=st.lists(st.sampled_from([1e-4, 1e-3, 1e-2, 0.05]), min_size=1, max_size=5),
    switch=st.lists(modes, max_size=3),
)
def test_torque_never_negative_nor_above_envelope(mode, n0, m0, n_set, m_set, x_set, speeds, dts, switch):
    b = EddyCurrentBrake(BrakeParams(mode=mode), np.random.default_rng(0))
    b.reset(n0, m0)
    b.set_speed_setpoint(n_set)
    b.set_torque_setpoint(m_set)
    b.set_excitation(x_set)
    t = 0.0
    for i, n in enumerate(speeds):
        if switch and i % 10 == 9:
            b.set_mode(switch[(i // 10) % len(switch)])
        for _ in range(5):
            dt = dts[i % len(dts)]
            b.step(t, dt, n)
            t += dt
            assert b.torque_Nm >= 0.0
            assert b.torque_Nm <= max(envelope_Nm(P, n), drag_Nm(P, n)) + 1e-9
            assert 0.0 <= b.excitation <= 1.0
            if n <= 0.0:
                assert b.torque_Nm == 0.0


def test_reset_is_a_steady_state_of_the_speed_pi():
    b = EddyCurrentBrake()
    b.reset(2500.0, 150.0)
    assert b.torque_Nm == pytest.approx(150.0)
    for k in range(2000):
        b.step(k * DT, DT, 2500.0)
    assert b.torque_Nm == pytest.approx(150.0, abs=1e-9)
    assert b.outputs()["brake.speed_setpoint_rpm"] == 2500.0


def test_speed_pi_holds_set_point_against_constant_and_stepped_load():
    b = EddyCurrentBrake(P, np.random.default_rng(3))
    b.reset(2000.0, 80.0)  # mismatched: the engine makes 120 Nm
    load = lambda t: 120.0 if t < 8.0 else 170.0  # noqa: E731  torque step at 8 s
    r = crank(b, 2000.0, load, 16.0)
    t, n, mb, cell = r[:, 0], r[:, 1], r[:, 2], r[:, 4]
    for t0, t1, m in ((5.0, 8.0, 120.0), (13.0, 16.0, 170.0)):
        w = (t > t0) & (t <= t1)
        assert np.all(np.abs(n[w] - 2000.0) < 2.0)  # band after settling: +-2 rpm
        assert mb[w].mean() == pytest.approx(m, abs=0.05)  # the brake absorbs the load
        assert cell[w].mean() == pytest.approx(m, abs=0.2)  # load cell reads it (noise averaged)
        assert cell[w].std() == pytest.approx(P.noise_Nm, rel=0.3)
    # at the 50 Nm step the speed rises, by less than 3 %, and is back within 10 rpm in 2 s
    rise = n[(t > 8.0) & (t < 10.0)].max() - 2000.0
    assert 5.0 < rise < 60.0
    assert np.all(np.abs(n[(t > 10.0) & (t <= 16.0)] - 2000.0) < 10.0)
    # the torque feed-forward is what keeps it small: the PID alone lets the speed rise further
    b2 = EddyCurrentBrake(BrakeParams(feedforward="off"))
    b2.reset(2000.0, 120.0)
    r2 = crank(b2, 2000.0, load, 16.0, t0_s=0.0)
    assert r2[(t > 8.0) & (t < 10.0), 1].max() - 2000.0 > 1.3 * rise


def test_load_below_drag_makes_speed_sag_brake_cannot_motor():
    b = EddyCurrentBrake()
    b.reset(2000.0, 100.0)
    r = crank(b, 2000.0, lambda t: 100.0 if t < 1.0 else 0.5, 8.0)  # fuel cut: load below drag
    t, n, mb, x = r[:, 0], r[:, 1], r[:, 2], r[:, 3]
    after = t > 1.0
    assert np.all(mb >= 0.0)
    assert n[-1] < 1600.0  # speed sags far below the 2000 rpm set point (20 %, beyond any control band)
    assert np.all(np.diff(n[t > 1.5]) <= 1e-9)  # and keeps falling: nothing pushes it back up
    assert x[t > 3.0].max() < 1e-3  # the PI can only take excitation to zero
    # during the sag the brake absorbs its drag only, and J dω/dt = M_load - M_drag
    late = t > 3.0
    drag = np.array([drag_Nm(P, v) for v in n[late]])
    assert mb[late] == pytest.approx(drag, abs=1e-3)
    decel = np.diff(n[late]) / DT / RPM * J
    assert decel == pytest.approx(0.5 - mb[late][1:], abs=1e-3)
    assert mb[after].min() >= 0.0


def test_anti_windup_excitation_returns_promptly_after_a_sag():
    b = EddyCurrentBrake()
    b.reset(2000.0, 100.0)
    load = lambda t: 0.5 if t < 10.0 else 100.0  # noqa: E731  long sag, then load returns
    r = crank(b, 2000.0, load, 16.0)
    t, n, x = r[:, 0], r[:, 1], r[:, 3]
    assert n[t < 10.0].min() < 1500.0
    i_cross = np.argmax((t > 10.0) & (n >= 2000.0))  # speed comes back through the set point
    assert i_cross > 0
    # a wound-up integrator (-ki * 1000 rpm * 9 s ~ -4.5) would hold the excitation at 0 for seconds
    assert x[i_cross + 200] > 0.05
    assert np.all(np.abs(n[t > 14.0] - 2000.0) < 5.0)


def test_torque_and_excitation_modes():
    b = EddyCurrentBrake(BrakeParams(mode="torque"))
    b.reset(3000.0, 50.0)
    b.set_torque_setpoint(200.0)
    steps = int(P.excitation_tau_s / DT)
    for k in range(steps):
        b.step(k * DT, DT, 3000.0)
    assert b.torque_Nm == pytest.approx(50.0 + (1 - math.exp(-1)) * 150.0, rel=1e-3)  # first-order lag
    for k in range(3000):
        b.step(k * DT, DT, 3000.0)
    assert b.torque_Nm == pytest.approx(200.0, rel=1e-6)
    assert b.outputs()["brake.mode"] == 2.0
    b.set_mode("excitation")
    b.set_excitation(1.0)
    for k in range(3000):
        b.step(k * DT, DT, 3000.0)
    assert b.torque_Nm == pytest.approx(torque_law_Nm(P, 3000.0, 1.0), rel=1e-6)
    assert b.outputs()["brake.mode"] == 0.0 and b.outputs()["brake.excitation"] == pytest.approx(1.0)
    b.set_mode("speed")
    assert b.outputs()["brake.mode"] == 1.0


def test_bad_commands_are_config_errors():
    b = EddyCurrentBrake()
    with pytest.raises(ConfigError, match="mode"):
        b.set_mode("motor")
    with pytest.raises(ConfigError, match="speed_setpoint_rpm"):
        b.set_speed_setpoint(-1.0)
    with pytest.raises(ConfigError, match="excitation"):
        b.set_excitation(1.5)
    with pytest.raises(ConfigError, match="torque_setpoint_Nm"):
        b.set_torque_setpoint(float("nan"))
