"""The dyno holds its speed as an eddy-current dyno in speed control does (SPEC 4):
a torque step moves the speed by a few per cent at most and it settles within 2 s; the TES loop's
speed stays within 1 %; the brake still cannot motor the engine."""

from __future__ import annotations

import numpy as np

from bench.assembly import Bench
from bench.params import load_params

DT = 1e-3
CHUNK = 5  # the speed sampled every 5 ms (its excursions last ~0.1 s)


def speed_trace(name: str, *sets: str, duration_s: float | None = None):
    p = load_params(name, list(sets))
    b = Bench(p)
    n = int(round((duration_s or p.experiment.duration_s) / DT))
    t, v, x = [], [], []
    for k in range(0, n, CHUNK):
        s = b.advance(k, min(k + CHUNK, n), DT)
        t.append(min(k + CHUNK, n) * DT)
        v.append(s["engine.speed_rpm"])
        x.append(s["brake.excitation"])
    return p, np.array(t), np.array(v), np.array(x)


def test_torque_steps_move_the_speed_by_less_than_3_percent_and_settle_within_2_s():
    for name in ("step_up", "step_down"):
        p, t, n, _ = speed_trace(name)
        ref = p.experiment.speed_rpm
        assert np.max(np.abs(n - ref)) < 0.03 * ref, name
        settled = t > p.experiment.step_time_s + 2.0
        assert np.all(np.abs(n[settled] - ref) <= 10.0), name
        # the step is felt: the brake holds the speed, it is not an ideal (infinitely stiff) dyno
        assert np.max(np.abs(n - ref)) > 5.0, name


def test_the_tes_loop_holds_the_speed_within_1_percent():
    p, t, n, _ = speed_trace("tes_rising")
    ref = p.experiment.speed_rpm
    assert np.max(np.abs(n - ref)) < 0.01 * ref
    assert np.max(np.abs(n - ref)) > 1.0  # the sine load is felt


def test_the_brake_cannot_motor_the_engine_speed_sags_when_the_engine_stops_pulling():
    # the throttle closes at 2 s: the engine makes less torque than the brake's drag (negative at
    # closed throttle), the excitation goes to zero and the speed falls below any control band
    p, t, n, x = speed_trace("step_down", "experiment.torque_to_Nm=-30.0", duration_s=6.0)
    assert np.all(x >= 0.0)
    late = t > 3.0
    assert np.max(x[late]) < 1e-6
    assert n[-1] < 0.9 * p.experiment.speed_rpm
    falling = late & (n > 1000.0)  # down to where the closed-throttle engine balances the drag
    assert falling.sum() > 10 and np.all(np.diff(n[falling]) <= 1e-9)
