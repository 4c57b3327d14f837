"""Throttle servo (SPEC 5): second-order position loop, rate and travel limits, return spring."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.config import ConfigError, build
from bench.servo import ServoParams, ThrottleServo

P = ServoParams()


def run(servo: ThrottleServo, setpoint, t_end_s: float, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Set point sampled at the start of each step and held; angle read at the end of it."""
    n = int(round(t_end_s / dt_s))
    t = np.arange(1, n + 1) * dt_s
    x = np.empty(n)
    for k in range(n):
        servo.step(k * dt_s, dt_s, setpoint(k * dt_s))
        x[k] = servo.angle_deg
    return t, x


def fit_sine(t, y, f_Hz):
    w = 2 * math.pi * f_Hz
    a, b, c = np.linalg.lstsq(np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t)]), y, rcond=None)[0]
    return math.hypot(a, b), math.atan2(b, a), c


def test_small_sine_matches_second_order_transfer_function():
    dt, f, amp, mean = 1e-3, 5.0, 2.0, 30.0  # peak rate 2 pi f amp = 63 deg/s << 400 deg/s
    s = ThrottleServo(P)
    s.reset(mean)
    t, x = run(s, lambda t: mean + amp * math.sin(2 * math.pi * f * t), 3.0, dt)
    keep = t > 1.0
    gain, phase, c = fit_sine(t[keep], x[keep], f)
    wn, w, z = 2 * math.pi * P.natural_frequency_Hz, 2 * math.pi * f, P.damping
    h = wn**2 / complex(wn**2 - w**2, 2 * z * wn * w)  # closed form H(jω)
    # the sampled-and-held set point adds its half-step delay dt/2 (and a sinc(ω dt/2) ~ 1 gain)
    assert gain / amp == pytest.approx(abs(h) * np.sinc(f * dt), rel=2e-3)
    assert phase == pytest.approx(np.angle(h) - w * dt / 2, abs=math.radians(0.2))
    assert c == pytest.approx(mean, abs=1e-3)
    assert np.angle(h) < math.radians(-10)  # the lag is really there at 5 Hz


def test_large_fast_sine_is_rate_limited_at_exactly_the_rate_limit():
    for dt in (1e-3, 1e-2):
        s = ThrottleServo(P)
        s.reset(45.0)
        t, x = run(s, lambda t: 45.0 + 30.0 * math.sin(2 * math.pi * 5.0 * t), 2.0, dt)  # needs 942 deg/s
        rate = np.abs(np.diff(x)) / dt
        assert rate.max() == pytest.approx(P.rate_limit_deg_per_s, rel=1e-9)
        assert np.all(rate <= P.rate_limit_deg_per_s * (1 + 1e-9))
        assert np.mean(np.isclose(rate, P.rate_limit_deg_per_s, rtol=1e-9)) > 0.5  # mostly slewing
        assert np.all(np.abs(s.rate_deg_per_s) <= P.rate_limit_deg_per_s)


def test_travel_limits_hold():
    s = ThrottleServo(P)
    s.reset(45.0)
    t, x = run(s, lambda t: 45.0 + 80.0 * math.sin(2 * math.pi * 0.5 * t), 4.0, 1e-3)
    assert x.min() == 0.0 and x.max() == 90.0  # reaches both stops, never beyond
    s.step(0.0, 1e-3, 150.0)
    assert s.outputs()["throttle.setpoint_deg"] == 90.0  # set point clipped to the travel
    # overshoot of a step to the full-open stop is stopped by the stop
    s.reset(60.0)
    _, x = run(s, lambda t: 90.0, 0.5, 1e-3)
    assert x.max() == 90.0 and x[-1] == 90.0


def test_one_and_ten_millisecond_steps_agree():
    # a small step (no rate limit) is exact at the sample times for any dt (ZOH of a constant)
    a, b = ThrottleServo(P), ThrottleServo(P)
    a.reset(10.0)
    b.reset(10.0)
    ta, xa = run(a, lambda t: 15.0, 0.3, 1e-3)
    tb, xb = run(b, lambda t: 15.0, 0.3, 1e-2)
    assert xb == pytest.approx(xa[9::10], abs=1e-9)
    assert xa.max() > 15.1  # under-damped: 0.7 overshoots ~4.6 %
    # a large rate-limited step and a sine agree within a small tolerance
    for sp, tol in ((lambda t: 70.0, 0.6), (lambda t: 30.0 + 10.0 * math.sin(2 * math.pi * 2.0 * t), 0.8)):
        a.reset(10.0)
        b.reset(10.0)
        _, xa = run(a, sp, 1.0, 1e-3)
        _, xb = run(b, sp, 1.0, 1e-2)
        assert np.max(np.abs(xb - xa[9::10])) < tol


def test_large_step_stable():
    s = ThrottleServo(P)
    s.reset(0.0)
    _, x = run(s, lambda t: 50.0, 2.0, 0.05)  # even at 50 ms (wn dt = 4.7) it settles
    assert x[-1] == pytest.approx(50.0, abs=1e-6)


def test_return_spring_closes_unpowered_plate():
    s = ThrottleServo(P)
    s.reset(40.0)
    s.set_powered(False)
    _, x = run(s, lambda t: 40.0, 1.0, 1e-3)
    assert x[-1] == pytest.approx(0.0, abs=1e-6)
    assert np.all(np.diff(x) <= 1e-12)  # critically damped spring: closes without bouncing open
    s.set_powered(True)
    _, x = run(s, lambda t: 40.0, 1.0, 1e-3)
    assert x[-1] == pytest.approx(40.0, abs=1e-6)
    assert s.outputs() == {"throttle.setpoint_deg": 40.0, "throttle.angle_deg": s.angle_deg}


def test_params_validation():
    assert build(ServoParams, {}) == P
    with pytest.raises(ConfigError, match="travel_max_deg"):
        build(ServoParams, {"travel_min_deg": 50.0, "travel_max_deg": 40.0})
    with pytest.raises(ConfigError, match="rate_limit_deg_per_s"):
        build(ServoParams, {"rate_limit_deg_per_s": 0.0})


# ---- signal generator (SPEC 5) ----

from bench.servo import SignalGenerator, SignalGeneratorParams  # noqa: E402

SHAPES = ("sine", "triangle", "square", "saw")


@pytest.mark.parametrize("shape", SHAPES)
def test_signal_shapes_period_amplitude_mean_phase(shape):
    f, amp, off = 0.8, 7.0, 20.0
    g = SignalGenerator(SignalGeneratorParams(shape=shape, frequency_Hz=f, amplitude=amp, offset=off))
    T = 1.0 / f
    t = np.arange(20000) * (T / 20000)  # one period, uniformly
    v = np.array([g.value(x) for x in t])
    assert np.array([g.value(x + 3 * T) for x in t[::97]]) == pytest.approx(v[::97], abs=1e-9)  # periodic
    assert v.max() == pytest.approx(off + amp, abs=1e-3) and v.min() == pytest.approx(off - amp, abs=1e-3)
    assert v.mean() == pytest.approx(off, abs=2e-3 * amp)
    ph = np.array([g.phase(x) for x in t])
    assert ph[0] == 0.0 and np.all((ph >= 0) & (ph < 1)) and np.all(np.diff(ph) > 0)  # one cycle from 0
    assert ph == pytest.approx(t / T, abs=1e-12)
    # phase_deg shifts the waveform: +90 deg leads by a quarter period, consistently in phase()
    g90 = SignalGenerator(SignalGeneratorParams(shape=shape, frequency_Hz=f, amplitude=amp, offset=off, phase_deg=90.0))
    for x in (0.1, 0.37, 0.9):
        assert g90.value(x) == pytest.approx(g.value(x + T / 4), abs=1e-9)
        assert g90.phase(x) == pytest.approx(g.phase(x + T / 4), abs=1e-12)


def test_signal_shape_values_at_known_phases():
    T = 2.0
    mk = lambda shape: SignalGenerator(SignalGeneratorParams(shape=shape, frequency_Hz=1 / T, amplitude=1.0, offset=0.0))  # noqa: E731
    sine, tri, sq, saw = (mk(s) for s in SHAPES)
    assert sine.value(T / 4) == pytest.approx(1.0) and sine.value(3 * T / 4) == pytest.approx(-1.0)
    assert tri.value(T / 4) == pytest.approx(1.0) and tri.value(T / 8) == pytest.approx(0.5)
    assert sq.value(0.1) == 1.0 and sq.value(T / 2 + 0.1) == -1.0
    assert saw.value(0.0) == -1.0 and saw.value(T / 2) == pytest.approx(0.0)
    c = SignalGenerator(SignalGeneratorParams(shape="constant", offset=12.5))
    assert c.value(0.0) == c.value(123.4) == 12.5


def test_arbitrary_csv_waveform(tmp_path):
    p = tmp_path / "wave.csv"
    p.write_text("time_s,value\n0,0\n1,1\n3,-1\n4,0\n")
    g = SignalGenerator(SignalGeneratorParams(shape="arbitrary", frequency_Hz=0.0, amplitude=2.0, offset=10.0, csv_path=str(p)))
    assert g.period_s == 4.0
    assert g.value(0.5) == pytest.approx(10.0 + 2 * 0.5)
    assert g.value(2.0) == pytest.approx(10.0)  # interpolated between 1 and -1
    assert g.value(4.5 + 8.0) == pytest.approx(g.value(0.5))  # periodic repeat
    assert g.phase(5.0) == pytest.approx(0.25)
    fast = g.with_settings(frequency_Hz=1.0)  # the same cycle time-scaled to 1 s
    assert fast.period_s == 1.0 and fast.value(0.125) == pytest.approx(g.value(0.5))
    rel = SignalGenerator(SignalGeneratorParams(shape="arbitrary", csv_path="wave.csv"), base_dir=tmp_path)
    assert rel.period_s == pytest.approx(1 / SignalGeneratorParams().frequency_Hz)  # relative path resolved
    assert rel.value(rel.period_s / 4) == pytest.approx(rel.params.offset + rel.params.amplitude)


@pytest.mark.parametrize(
    "text, match",
    [
        (None, "not found"),
        ("time,value\n0,1\n1,2\n", "missing column 'time_s'"),
        ("time_s,val\n0,1\n1,2\n", "missing column 'value'"),
        ("time_s,value\n0,1\n1,nan\n", "row 3, column 'value'.*NaN"),
        ("time_s,value\n0,1\n2,2\n1,3\n", "row 4, column 'time_s'.*increase"),
        ("time_s,value\n0,1\n0,2\n", "increase"),
        ("time_s,value\n0,abc\n1,2\n", "row 2, column 'value': not a number"),
        ("time_s,value\n0,1\n", "at least 2 rows"),
        ("", "empty"),
    ],
)
def test_arbitrary_csv_errors(tmp_path, text, match):
    p = tmp_path / "w.csv"
    if text is not None:
        p.write_text(text)
    with pytest.raises(ConfigError, match=match) as exc:
        SignalGenerator(SignalGeneratorParams(shape="arbitrary", csv_path=str(p)))
    assert "w.csv" in str(exc.value)


def test_settings_change_at_run_time_and_validation():
    g = SignalGenerator(SignalGeneratorParams(frequency_Hz=1.0, amplitude=5.0, offset=20.0))
    h = g.with_settings(frequency_Hz=2.0, amplitude=3.0)
    assert g.params.frequency_Hz == 1.0  # the original is unchanged
    assert h.value(0.125) == pytest.approx(23.0)
    g.update(shape="square")
    assert g.value(0.25) == 25.0 and g.value(0.75) == 15.0
    with pytest.raises(ConfigError, match="nearest valid keys: signal_generator.frequency_Hz"):
        g.with_settings(frequncy_Hz=2.0)
    with pytest.raises(ConfigError, match="frequency_Hz"):
        g.with_settings(frequency_Hz=-1.0)
    with pytest.raises(ConfigError, match="shape"):
        g.update(shape="sawtooth")
    with pytest.raises(ConfigError, match="csv_path"):
        g.update(shape="arbitrary")
    assert g.params.shape == "square"  # a rejected update changes nothing
