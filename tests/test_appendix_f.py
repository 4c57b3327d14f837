"""Appendix F as printed: the shipped experiments appendix_f_series / appendix_f_parallel carry the
paper's Tables 1-3 values, run, and scale the bench's engine by cylinders (its 4.1.2)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.params import load_params
from bench.hybrid.model import strigear_clutch
from bench.run_config import RunConfig
from bench.runner import run_experiment
from bench.sinks import SampleCollector

B234_MAX_TORQUE_NM = 212.0  # SPEC 16: the SAAB B234's full-load torque (212 Nm at 3800 rpm)
RAD_S = 30.0 / math.pi  # rpm per rad/s

# appendix F, Table 1 (vehicle), Table 2 (machines, ICE; per topology) and Table 3 (battery)
TABLE_1 = {"mass_kg": 1645.0, "front_area_m2": 2.52, "ring_to_wheel_ratio": 3.5}
TABLE_2 = {
    "series": {"em1_kW": 43.0, "em1_Nm": 514.0, "em2_kW": 33.0, "em2_Nm": 70.0, "em2_rad_s": 471.0,
               "ice_kW": 43.0, "ice_Nm": 91.0},
    "parallel": {"em1_kW": 33.0, "em1_Nm": 394.0, "ice_kW": 53.0, "ice_Nm": 112.0},
    "strigear": {"em1_kW": 33.0, "em1_Nm": 789.0, "em2_kW": 33.0, "em2_Nm": 140.0, "em2_rad_s": 471.0,
                 "ice_kW": 53.0, "ice_Nm": 112.0},
}
TABLE_3 = {"energy_kWh": 1.7, "efficiency": 0.95}
EM1_MAX_RAD_S = 585.0  # Table 1: the ring motor; Table 2's 167 rad/s = 585 / 3.5 at the wheel axis
CD_ESTIMATE = 0.29  # not in the paper (the experiment files label it an estimate)


@pytest.mark.parametrize("topology", ["series", "parallel", "strigear"])
def test_experiment_carries_the_papers_tables(topology):
    p = load_params(f"appendix_f_{topology}")
    h, v, t2 = p.hybrid, p.vehicle, TABLE_2[topology]
    assert h.topology == topology and p.cycle.name == "US06"
    assert v.mass_kg == TABLE_1["mass_kg"]
    assert v.drag_area_m2 == pytest.approx(CD_ESTIMATE * TABLE_1["front_area_m2"], rel=1e-3)
    m1 = h.em_parallel if topology == "parallel" else h.em1
    assert m1.max_power_W == t2["em1_kW"] * 1e3 and m1.max_torque_Nm == t2["em1_Nm"]
    assert m1.max_speed_rpm == pytest.approx(EM1_MAX_RAD_S * RAD_S, abs=1.0)
    # the machine on Table 1's ring-wheel / wheel-axis gear: machine speed = 3.5 x wheel speed
    assert m1.gear_ratio * v.final_drive_ratio == pytest.approx(TABLE_1["ring_to_wheel_ratio"], rel=1e-3)
    if topology != "parallel":
        assert h.em2.max_power_W == t2["em2_kW"] * 1e3 and h.em2.max_torque_Nm == t2["em2_Nm"]
        assert h.em2.max_speed_rpm == pytest.approx(t2["em2_rad_s"] * RAD_S, abs=1.0)
    assert h.ice_max_power_W == t2["ice_kW"] * 1e3
    assert h.ice_scale * B234_MAX_TORQUE_NM == pytest.approx(t2["ice_Nm"], rel=0.005)
    assert h.battery.energy_kWh == TABLE_3["energy_kWh"] and h.battery.efficiency == TABLE_3["efficiency"]
    assert h.tau_ice_s in (2.0, 10.0)  # Table 4's time constants


@pytest.mark.parametrize("topology", ["series", "parallel", "strigear"])
def test_short_run_scales_the_engine_by_cylinders(topology):
    """10 s of US06 sampled every step: the hybrid's ICE power is ice_scale x the engine's torque x
    speed (of the step before: the hybrid reads the engine back), its fuel ice_scale x the engine's,
    and the ICE never exceeds Table 2's power."""
    p = load_params(f"appendix_f_{topology}")
    col = SampleCollector(("engine.torque_Nm", "engine.speed_rpm", "engine.fuel_injected_gps", "hybrid.ice_power_W"))
    res = run_experiment(p, RunConfig(write_files=False, duration_s=10.0, rate_Hz=1000.0), sinks=(col,))
    assert res.outcome == "completed", res.reason
    t, c = col.arrays()
    dt = float(np.median(np.diff(t)))
    assert dt == pytest.approx(1e-3)
    s = p.hybrid.ice_scale
    engine_W = c["engine.torque_Nm"] * c["engine.speed_rpm"] / RAD_S
    np.testing.assert_allclose(c["hybrid.ice_power_W"][1:], s * engine_W[:-1], rtol=1e-9, atol=1e-6)
    fuel_g = res.bench.parts["hybrid"].report()["fuel_g"]
    assert fuel_g == pytest.approx(s * float(np.sum(c["engine.fuel_injected_gps"][:-1])) * dt, rel=2e-3)
    assert np.max(c["hybrid.ice_power_W"]) <= p.hybrid.ice_max_power_W * 1.05
    r = res.bench.parts["hybrid"].report()
    assert abs(r["energy_J"]["residual"]) < 1e-9 * r["energy_J"]["ice_shaft"]  # the energy book closes


def clutch_after(em2_loss_fixed: float) -> int:
    """The strigear's clutch after 10 s at 60 km/h, P*_ice 15 kW = the traction power, in the gear
    the parallel's selection takes there (5th: the ICE at 1455 rpm, its line speed 1458 rpm)."""
    p = load_params("appendix_f_strigear")
    h = run_experiment(p, RunConfig(write_files=False, duration_s=0.01)).bench.parts["hybrid"]
    k, s = h.constants, h.state
    k.m2_fix, k.m2_iron, k.m2_cu = em2_loss_fixed, 0.0, 0.0
    v, p_star = 60.0 / 3.6, 15e3
    n_line = float(np.interp(p_star, h.line_power_W, h.line_speed_rpm))
    s.gear, s.clutch, s.loss_diff_W = len(h.gears), 0, 0.0
    for _ in range(1000):
        strigear_clutch(s, k, 0.01, p_star / v, v, p_star, n_line, h.gears, h.line_power_W, h.line_efficiency,
                        h.eta_speed_rpm, h.eta_torque_Nm, h.eta_map, h.tmax_speed_rpm, h.tmax_Nm)
    return int(s.clutch)


def test_strigear_clutch_follows_the_loss_estimates():
    """Eq. 9 (series) carries EM2's losses, eq. 10 (parallel) the gearbox's. The ICE runs at its line
    speed in either position; with a lossless generator the series then loses nothing the parallel
    does not, the parallel its gears besides (1 - 0.99 x 0.97 of 15 kW = 0.6 kW): the clutch stays
    open. With a generator losing half its rating (16.5 kW) the parallel is cheaper: it closes."""
    assert clutch_after(0.0) == 0
    assert clutch_after(0.5) == 1


def test_table4_script_prints_the_papers_rows_beside_the_bench(tmp_path, capsys):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / "appendix_f_table4.py"
    spec = importlib.util.spec_from_file_location("appendix_f_table4", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--tau", "10", "--duration", "3", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    rows = {line.split()[0]: line for line in out.splitlines() if line.split() and line.split()[0] in mod.BUILT}
    assert set(rows) == {"series", "parallel", "strigear"}
    # Table 4, tau_ice 10 s: series 9.0 l/100 km, 3.1 g NOx; parallel 6.3 l/100 km, 4.9 g CO
    assert "9.00" in rows["series"] and "3.10" in rows["series"]
    assert "6.30" in rows["parallel"] and "4.90" in rows["parallel"]
    assert "6.50" in rows["strigear"]  # Table 4, strigear at 10 s: 6.5 l/100 km
    assert out.count("(not built)") == 4  # power split: its four values
    assert (tmp_path / "series_tau10" / "run.json").is_file()
