"""Thesis behaviour of the shipped experiments (section 5.6, app. E) and configuration errors."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from bench.config import ConfigError
from bench.assembly import Bench
from bench.engine.model import SIEngine
from bench.engine.params import EngineParams
from bench.engine.stationary_map import SHIPPED_MAP, MapError, load_map
from bench.params import load_params


def run_bench(name, *sets, dt=1e-3, duration=None):
    p = load_params(name, list(sets))
    b = Bench(p)
    n = int(round((duration or p.experiment.duration_s) / dt))
    out = {k: np.empty(n) for k in ("engine.lambda", "engine.torque_Nm", "engine.speed_rpm", "ecu.lambda_sensor")}
    t = np.arange(1, n + 1) * dt
    for k in range(n):
        s = b.step(k * dt, dt)
        for key, arr in out.items():
            arr[k] = s[key]
    return t, out


def test_step_up_goes_lean_then_recovers():
    t, o = run_bench("step_up")
    lam = o["engine.lambda"]
    after = (t > 2.0) & (t < 3.0)
    assert lam[after].max() > 1.08  # wall wetting: the film takes fuel (Fig. 5.5)
    assert lam[after].max() > 1.0 - lam[after].min() + 1.0  # the excursion is lean, not rich
    tail = t > 6.0
    assert abs(np.mean(lam[tail]) - 1.0) < 0.01  # the controller brings lambda back
    assert np.mean(o["engine.torque_Nm"][tail]) == pytest.approx(180.0, abs=6.0)  # torque reached
    assert np.mean(o["engine.speed_rpm"][tail]) == pytest.approx(2000.0, abs=20.0)  # brake holds the speed


def test_step_down_goes_rich():
    t, o = run_bench("step_down")
    lam = o["engine.lambda"][(t > 2.0) & (t < 3.0)]
    assert lam.min() < 0.93  # the film evaporates into the cylinders (Fig. 5.6)
    assert 1.0 - lam.min() > lam.max() - 1.0


def test_1ms_and_10ms_steps_agree():
    """The thesis used 10 ms; both steps must give the same answer within tolerance."""
    a_t, a = run_bench("step_up", "experiment.speed_control=\"ideal\"", dt=1e-3, duration=6.0)
    b_t, b = run_bench("step_up", "experiment.speed_control=\"ideal\"", dt=1e-2, duration=6.0)
    lam_b_on_a = np.interp(a_t, b_t, b["engine.lambda"])
    win = (a_t > 2.0) & (a_t < 3.5)
    win_b = (b_t > 2.0) & (b_t < 3.5)
    assert a["engine.lambda"][win].max() == pytest.approx(b["engine.lambda"][win_b].max(), abs=0.02)
    assert np.sqrt(np.mean((a["engine.lambda"][win] - lam_b_on_a[win]) ** 2)) < 0.03
    tq_b = np.interp(a_t, b_t, b["engine.torque_Nm"])
    assert np.mean(np.abs(a["engine.torque_Nm"][a_t > 4] - tq_b[a_t > 4])) < 3.0


def _crossings_per_period(tau_s: float, f_Hz: float, periods: int = 3) -> float:
    """Sensor switches per load period under a sine torque demand 75 +/- 50 Nm at 2000 rpm."""
    p = EngineParams()
    p = dataclasses.replace(p, wall_wetting=dataclasses.replace(p.wall_wetting, tau_s=tau_s))
    e = SIEngine(p)
    tq = np.linspace(0, 200, 201)
    th = np.array([e.throttle_for_torque(x, 2000.0) for x in tq])
    dt = 1e-3
    e.reset(2000.0, throttle_deg=float(np.interp(75.0, tq, th)))
    n = int(periods / f_Hz / dt)
    lean = np.empty(n, dtype=bool)
    for k in range(n):
        t = k * dt
        e.step(t, dt, float(np.interp(75 + 50 * math.sin(2 * math.pi * f_Hz * t), tq, th)), speed_rpm=2000.0)
        lean[k] = e.outputs()["ecu.lambda_sensor"] > 1.0
    s = lean[int(1 / f_Hz / dt):]  # skip the first period
    return np.count_nonzero(s[1:] != s[:-1]) / (periods - 1)


def test_sine_load_border_frequency_and_tau():
    """App. E: the lambda limit cycle survives only below a border frequency, which rises when tau falls."""
    slow = _crossings_per_period(1.0, 0.05)
    mid = _crossings_per_period(1.0, 0.15)
    fast = _crossings_per_period(1.0, 0.6)
    assert slow > mid > fast
    assert fast <= 2.0  # above the border only the load makes the sensor switch
    mid_short_tau = _crossings_per_period(0.5, 0.15)
    assert mid_short_tau > 1.3 * mid  # with tau halved the limit cycle lasts to higher frequency


# ---------------------------------------------------------------- configuration errors
def test_unknown_set_key_lists_nearest():
    with pytest.raises(ConfigError) as e:
        load_params("step_up", ["engine.wall_wetting.tau=0.5"])
    assert "engine.wall_wetting.tau_s" in str(e.value)


def test_out_of_range_and_bad_choice():
    with pytest.raises(ConfigError, match="engine.wall_wetting.x.*outside"):
        load_params("step_up", ["engine.wall_wetting.x=1.5"])
    with pytest.raises(ConfigError, match="speed_density"):
        load_params("step_up", ["engine.ecu.air_estimate=\"hotwire\""])
    with pytest.raises(ConfigError, match="unknown experiment"):
        load_params("step_upp")


def test_set_overrides_reach_the_model():
    p = load_params("sine_load", ["engine.wall_wetting.tau_s=0.5", "experiment.frequency_Hz=0.3"])
    assert p.engine.wall_wetting.tau_s == 0.5 and p.experiment.frequency_Hz == 0.3


def _write_map(tmp_path: Path, mutate) -> Path:
    lines = [ln for ln in SHIPPED_MAP.read_text().splitlines() if not ln.startswith("#")]
    lines = mutate(lines)
    f = tmp_path / "map.csv"
    f.write_text("\n".join(lines) + "\n")
    return f


def test_bad_stationary_tables_name_file_column_and_row(tmp_path):
    drop_col = _write_map(tmp_path, lambda ls: [",".join(c for i, c in enumerate(ln.split(",")) if i != 1) for ln in ls])
    with pytest.raises(MapError, match=r"map\.csv: missing column\(s\) torque_Nm"):
        load_map(drop_col, 14.6, 2.29e-3)

    def nan_row(ls):
        cells = ls[5].split(",")
        cells[4] = "nan"
        ls[5] = ",".join(cells)
        return ls

    with pytest.raises(MapError, match=r"row 6, column fuel_flow_gps"):
        load_map(_write_map(tmp_path, nan_row), 14.6, 2.29e-3)

    def not_monotonic(ls):
        h = ls[0].split(",")
        i_air = h.index("air_flow_gps")
        cells = ls[3].split(",")
        cells[i_air] = "0.001"
        ls[3] = ",".join(cells)
        return ls

    with pytest.raises(MapError, match="air_flow_gps not monotonic"):
        load_map(_write_map(tmp_path, not_monotonic), 14.6, 2.29e-3)
    with pytest.raises(MapError, match="too few points"):
        load_map(_write_map(tmp_path, lambda ls: ls[:3]), 14.6, 2.29e-3)


def test_user_map_replaces_the_shipped_one(tmp_path):
    """A user's own table drives the model: scale the torque column and the rated torque follows."""
    def scale(ls):
        h = ls[0].split(",")
        i = h.index("torque_Nm")
        out = [ls[0]]
        for ln in ls[1:]:
            c = ln.split(",")
            c[i] = f"{float(c[i]) * 1.1:.6g}"
            out.append(",".join(c))
        return out

    f = _write_map(tmp_path, scale)
    e = SIEngine(dataclasses.replace(EngineParams(), map_csv=str(f)))
    assert e.max_torque_Nm(3800.0) == pytest.approx(1.1 * 212.0, rel=0.02)
