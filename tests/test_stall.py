"""A stalled engine is off (SPEC 3): no combustion, lambda undefined (NaN, not 0), no
fuel into the cylinders, and it can be started again by command."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.config import ConfigError
from bench.assembly import Bench
from bench.engine.chemistry import misfire_fraction
from bench.engine.params import CrankParams
from bench.params import load_params

DT = 1e-3


def stalled_bench():
    """A stationary run whose throttle closes while the brake holds full excitation: the brake
    absorbs more than the engine can make, the speed falls through the stall speed."""
    b = Bench(load_params("stationary", ['brake.mode="excitation"', "brake.excitation_setpoint=1.0"]))
    b.parts["throttle_command"].set_can(0.0)
    rows = []
    for k in range(0, 3000, 10):
        s = b.advance(k, k + 10, DT)
        rows.append(dict(s, t=(k + 10) * DT))
    return b, rows


def col(rows, key):
    return np.array([r[key] for r in rows])


def test_a_stalled_engine_burns_nothing_and_its_lambda_is_undefined():
    b, rows = stalled_bench()
    stalled = col(rows, "engine.stalled") > 0.5
    assert stalled.any() and stalled[-1]
    first = int(np.argmax(stalled))
    assert col(rows, "engine.speed_rpm")[first] < 350.0  # the stall speed
    lam = col(rows, "engine.lambda")
    assert np.all(np.isnan(lam[stalled]))  # not 0, not a number at all
    assert np.all(np.isfinite(lam[~stalled])) and lam[~stalled].min() > 0.1
    assert np.all(col(rows, "engine.fuel_cylinder_gps")[stalled] == 0.0)
    assert np.all(col(rows, "engine.fuel_injected_gps")[stalled] == 0.0)
    film = col(rows, "engine.film_mass_mg")[stalled]
    assert np.all(film == film[0])  # the film stays on the cold wall
    speed = col(rows, "engine.speed_rpm")
    assert speed[-1] == 0.0 and col(rows, "engine.air_flow_gps")[-1] == 0.0  # stopped: nothing flows
    assert col(rows, "engine.torque_Nm")[-1] == 0.0
    # the summary ignores the undefined lambda: its minimum is a lambda the engine burnt
    s = b.summary
    assert s["stalled"] is True
    assert math.isfinite(s["lambda_min"]) and 0.1 < s["lambda_min"] <= np.nanmin(lam)  # (over every step)


def test_charges_too_rich_to_ignite_misfire_no_co_beyond_the_element_balance():
    # the closed-throttle run-down takes the in-cylinder lambda far rich (the film evaporates into
    # little air): below the rich limit the charge passes unburnt -- O2 of the air, little CO
    assert misfire_fraction(0.3, 1.5, 0.04, 0.55, 0.03) > 0.999
    assert misfire_fraction(0.88, 1.5, 0.04, 0.55, 0.03) < 1e-4
    assert misfire_fraction(1.0, 1.5, 0.04) == pytest.approx(misfire_fraction(1.0, 1.5, 0.04, 0.55, 0.03), abs=1e-6)
    b, rows = stalled_bench()
    lam, co, o2 = col(rows, "engine.lambda"), col(rows, "exhaust.co_pct"), col(rows, "exhaust.o2_pct")
    very_rich = np.isfinite(lam) & (lam < 0.4)
    assert very_rich.any()
    assert co.max() < 12.0  # a burning lambda 0.6 charge makes ~10 % CO; an unburnt one none
    assert o2[-1] > 10.0  # what is left in the pipe is mostly unburnt air + vapour


def test_restart_by_command_runs_the_engine_up_and_the_dyno_takes_it_back():
    b, rows = stalled_bench()
    assert b.parts["engine"].stalled
    b.parts["brake"].set_mode("speed")
    b.parts["throttle_command"].set_can(15.0)
    b.write_setting("engine.restart", True)  # the CAN run-control "restart"
    assert not b.parts["engine"].stalled
    assert b.last["engine.speed_rpm"] == pytest.approx(850.0) and b.last["engine.stalled"] == 0.0
    k0 = 3000
    out = []
    for k in range(k0, k0 + 5000, 10):
        out.append(dict(b.advance(k, k + 10, DT)))
    speed, lam = col(out, "engine.speed_rpm"), col(out, "engine.lambda")
    assert np.all(col(out, "engine.stalled") == 0.0)
    assert np.all(np.isfinite(lam))
    assert abs(speed[-1] - 2000.0) < 10.0  # the brake's set point holds it again
    assert abs(np.mean(lam[-100:]) - 1.0) < 0.02  # and the lambda controller is back at 1
    before = b.parts["engine"].speed_rpm
    b.write_setting("engine.restart", True)
    assert b.parts["engine"].speed_rpm == before and not b.parts["engine"].stalled  # a running engine is left alone


def test_a_start_speed_below_the_stall_speed_is_refused():
    with pytest.raises(ConfigError, match="start_speed_rpm"):
        CrankParams(start_speed_rpm=300.0)
    with pytest.raises(ConfigError, match="start_speed_rpm.*stall_speed_rpm"):
        load_params("stationary", ["engine.crank.stall_speed_rpm=900.0"])
