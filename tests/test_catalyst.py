"""Exhaust temperatures and the three-way catalyst (SPEC 20): element balances, the
storage measured from the post-catalyst sensor's delay, light-off monotone in the inlet
temperature, the conversion window at lambda = 1, stability at 1 ms and 10 ms, the map's
temperature column and the sampling position."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from bench.catalyst.params import CatalystParams
from bench.catalyst.twc import REACTION, Catalyst, book_nox, elements, twc_react
from bench.component import record
from bench.config import ConfigError
from bench.engine.model import SIEngine
from bench.engine.stationary_map import SHIPPED_MAP
from bench.gas import N_SPECIES

AIR_KGPS, OMEGA = 0.018, 2000 * math.pi / 30


@pytest.fixture(scope="module")
def engine():
    return SIEngine()


def gas_at(engine, lam: float):
    """The engine-out gas of a charge at ``lam`` at 2000 rpm part load, as a GAS record."""
    g = engine.exhaust_state(lam, AIR_KGPS, OMEGA, 1.0)
    g.mass_flow_kgps = AIR_KGPS * (1 + 1 / (engine.afs * lam))
    g.density_kgpm3 = 0.45
    return g


def flows(g) -> np.ndarray:
    return np.array(g.x, dtype=float) * (g.mass_flow_kgps / g.molar_mass_kgpmol)


def run(cat: Catalyst, gas, t_in_C: float, seconds: float, dt: float, t0: float = 0.0) -> float:
    n = int(round(seconds / dt))
    for k in range(n):
        cat.step(t0 + k * dt, dt, gas, t_in_C)
    return t0 + n * dt


@pytest.mark.parametrize("lam", [0.9, 0.97, 0.995, 1.0, 1.005, 1.03, 1.2])
@pytest.mark.parametrize("dt", [1e-3, 1e-2, 1.0])
def test_element_balances_close(engine, lam, dt):
    """C, H, O, N in = out (+ O into the storage) to 1e-9 for every fill and brick temperature."""
    k = Catalyst().constants
    n_in = flows(gas_at(engine, lam))
    book_nox(n_in)
    out, rx = np.zeros(N_SPECIES), record(REACTION)
    for fill in (0.0, 0.3, 0.9, 1.0):
        for t_C in (150.0, 260.0, 600.0):
            fill1 = twc_react(n_in, fill, t_C + 273.15, dt, k, out, rx)
            assert 0.0 <= fill1 <= 1.0
            c0, h0, o0, n0 = elements(n_in, k.y, k.z)
            c1, h1, o1, n1 = elements(out, k.y, k.z)
            stored = (fill1 - fill) * k.cap_molO / dt  # O atoms per s into the storage
            assert abs(c1 - c0) <= 1e-9 * c0
            assert abs(h1 - h0) <= 1e-9 * h0
            assert abs(n1 - n0) <= 1e-9 * n0
            assert abs(o1 + stored - o0) <= 1e-9 * o0, (lam, fill, t_C)
            assert np.all(out >= -1e-15 * n_in.sum())


def test_storage_is_stable_and_agrees_at_1ms_and_10ms(engine):
    """A lean hold fills the storage; 10 ms steps follow 1 ms steps (the exact storage update)."""
    res = {}
    for dt in (1e-3, 1e-2):
        cat = Catalyst()
        cat.reset(gas_at(engine, 0.97), 550.0)
        assert cat.state.theta == 0.0
        run(cat, gas_at(engine, 1.03), 550.0, 3.0, dt)
        res[dt] = float(cat.state.theta)
        assert 0.0 < res[dt] < 1.0
    assert abs(res[1e-3] - res[1e-2]) < 0.01


def test_storage_capacity_from_the_post_cat_sensor_delay(engine):
    """Rich (empty), a lean step, a rich step: the monitor's oxygen between the inlet's turn and
    the post-catalyst sensor's switch is the storage capacity within 5 %, also when aged."""
    for scale in (1.0, 0.5):
        cat = Catalyst(CatalystParams(ageing_capacity_scale=scale))
        cat.reset(gas_at(engine, 0.97), 550.0)
        t = run(cat, gas_at(engine, 0.97), 550.0, 1.0, 1e-3)
        t = run(cat, gas_at(engine, 1.03), 550.0, 12.0, 1e-3, t)
        run(cat, gas_at(engine, 0.97), 550.0, 12.0, 1e-3, t)
        r = cat.report()
        assert r["oxygen_storage_capacity_g"] == pytest.approx(0.6 * scale)
        assert r["measured_storage_lean_g"] == pytest.approx(0.6 * scale, rel=0.05)
        assert r["measured_storage_rich_g"] == pytest.approx(0.6 * scale, rel=0.05)


def test_lightoff_is_monotone_in_the_inlet_temperature(engine):
    """From a 20 degC brick, a hotter inlet lights the catalyst off sooner."""
    times = []
    for t_in in (350.0, 450.0, 600.0):
        cat = Catalyst(cold_start_C=20.0)
        g = gas_at(engine, 1.0)
        cat.reset(g, t_in)
        run(cat, g, t_in, 150.0, 1e-2)
        times.append(cat.report()["lightoff_s"])
    assert all(math.isfinite(x) for x in times), times
    assert times[0] > times[1] > times[2], times


def _steady_conversions(engine, lam: float) -> tuple[float, float, float]:
    cat = Catalyst()
    g = gas_at(engine, lam)
    cat.reset(g, 550.0)  # the steady fill and brick of a long hold
    if lam == 1.0:
        cat.state.theta = 0.5  # lambda = 1 inside the ECU's limit cycle: the storage half full
    cat.step(0.0, 1e-3, g, 550.0)
    y = cat.y
    return float(y.co_conversion), float(y.hc_conversion), float(y.nox_conversion)


def test_conversion_near_100_percent_at_lambda_1_and_falling_both_sides(engine):
    co1, hc1, nox1 = _steady_conversions(engine, 1.0)
    assert min(co1, hc1, nox1) > 0.98
    rich = [_steady_conversions(engine, lam) for lam in (0.99, 0.97, 0.95)]
    lean = [_steady_conversions(engine, lam) for lam in (1.01, 1.03, 1.05)]
    assert co1 > rich[0][0] > rich[1][0] > rich[2][0]  # CO and HC fall rich (no oxygen left)
    assert hc1 > rich[0][1] > rich[1][1] > rich[2][1]
    assert nox1 > lean[0][2] and lean[0][2] >= lean[1][2] >= lean[2][2]  # NOx falls lean (storage full)
    assert lean[2][2] < 0.1 and rich[2][0] < 0.6


def test_the_shipped_map_has_a_temperature_column_and_a_map_without_it_loads(tmp_path):
    from bench.engine.exhaust_temperature import ExhaustTemperature
    from bench.assembly import Bench
    from bench.params import load_params

    text = SHIPPED_MAP.read_text()
    assert "exhaust_temperature_C: ESTIMATE" in text
    b = Bench(load_params("stationary"))
    x = b.parts["exhaust_temperature"]
    assert isinstance(x, ExhaustTemperature) and x.from_map
    port, cat_in = float(x.y.port_temperature_C), float(x.y.cat_inlet_temperature_C)
    assert 550.0 < port < 750.0 and 300.0 < cat_in < port
    # the same map without the column: the estimate, which the column was made from
    lines = [ln for ln in text.splitlines() if not ln.startswith("#")]
    rows = [ln.split(",")[:-1] for ln in lines]
    user = tmp_path / "user_map.csv"
    user.write_text("\n".join(",".join(r) for r in rows) + "\n")
    b2 = Bench(load_params("stationary", [f"engine.map_csv={user}"]))
    x2 = b2.parts["exhaust_temperature"]
    assert not x2.from_map
    assert float(x2.y.port_temperature_C) == pytest.approx(port, abs=5.0)


def test_cold_walls_warm_up(engine):
    """A cold start: the catalyst-face temperature starts low and rises toward the steady one."""
    from bench.engine.exhaust_temperature import ExhaustTemperature
    from bench.engine.exhaust_temperature import ExhaustTemperatureParams

    g = gas_at(engine, 1.0)
    warm = ExhaustTemperature(None, engine.tables.air, engine.tables.omega, np.full(
        (engine.tables.air.size, engine.tables.omega.size), 900.0))
    cold = ExhaustTemperature(ExhaustTemperatureParams(start="cold"), warm.air_axis, warm.omega_axis, warm.t_map_K)
    inputs = {"gas": g, "air_flow_gps": AIR_KGPS * 1e3, "speed_rpm": 2000.0}
    warm.settle(None, inputs)
    cold.settle(None, inputs)
    seen = [float(cold.y.cat_inlet_temperature_C)]
    for k in range(60):
        for j in range(100):
            cold.step(k + j * 0.01, 0.01, g, AIR_KGPS * 1e3, 2000.0)
        seen.append(float(cold.y.cat_inlet_temperature_C))
    assert all(b > a for a, b in zip(seen, seen[1:]))
    assert seen[0] < float(warm.y.cat_inlet_temperature_C) - 100.0
    assert seen[-1] < float(warm.y.cat_inlet_temperature_C) + 1e-6


def test_sample_point_post_cat_needs_the_catalyst_and_names_the_position():
    from bench.assembly import Bench
    from bench.params import load_params
    from bench.review.tes_report import format_report

    with pytest.raises(ConfigError, match="catalyst.enabled"):
        Bench(load_params("tes_rising", ["tes.sample_point=post_cat"]))
    b = Bench(load_params("tes_rising", ["catalyst.enabled=true", "tes.sample_point=post_cat",
                                         "analyzer.sample_point=post_cat"]))
    assert b.parts["transport"].inputs[0].signal == "tailpipe.gas"
    assert b.parts["analyzer"].inputs[0].signal == "tailpipe.gas"
    bag = {"edge": "rising", "transient": {}, "stationary": None, "openings": [], "bag": {}, "sample_point": "post_cat"}
    assert "TES measurement: after catalyst" in format_report(bag)
    bag.pop("sample_point")
    assert "TES measurement: before catalyst" in format_report(bag)


def test_the_pre_cat_bench_is_unchanged_by_the_catalyst():
    """Switching the catalyst on changes no pre-catalyst signal (the thesis's bench samples before it)."""
    from bench.assembly import Bench
    from bench.params import load_params

    off = Bench(load_params("step_up"))
    on = Bench(load_params("step_up", ["catalyst.enabled=true"]))
    for b in (off, on):
        b.advance(0, 3000, 1e-3)
    a, c = off.step(3.0, 1e-3), on.step(3.0, 1e-3)
    for k, v in a.items():
        assert c[k] == v or (math.isnan(v) and math.isnan(c[k])), k
    assert "tailpipe.co_pct" in c and "tailpipe.co_pct" not in a


def test_the_post_cat_trim_takes_out_a_pre_cat_sensor_offset():
    """A pre-catalyst sensor reading 0.01 lean makes the fast loop run rich and the catalyst lose CO;
    the outer trim on the post-catalyst sensor (off by default) brings the conversion back."""
    from bench.assembly import Bench
    from bench.engine.model import SIEngine, TrimmedSIEngine
    from bench.params import load_params

    base = ["catalyst.enabled=true", "experiment.duration_s=80", "faults.lambda_sensor_offset.enabled=true",
            "faults.lambda_sensor_offset.offset=0.01"]
    out = {}
    for trim in (False, True):
        b = Bench(load_params("stationary", base + [f"catalyst.ecu_trim.enabled={str(trim).lower()}"]))
        assert type(b.parts["engine"]) is (TrimmedSIEngine if trim else SIEngine)
        assert ("post_cat_trim" in b.parts) == trim
        co = []
        for k in range(0, 8000, 100):
            b.advance(k, k + 100, 1e-2)
            if k >= 6000:
                co.append(float(b.parts["catalyst"].y.co_conversion))
        out[trim] = float(np.mean(co))
    assert out[False] < 0.9 < 0.97 < out[True], out


@pytest.mark.parametrize("dt", ["0.001", "0.01"])
def test_cat_storage_prints_the_storage_it_measures(tmp_path, capsys, dt):
    """`bench run cat_storage` prints the capacity it measures from the post-cat sensor's delay,
    within 5 % of the parameter (at 1 ms and at the thesis's 10 ms), and writes it to run.json."""
    import json
    import re

    from bench.cli.__main__ import main

    assert main(["run", "cat_storage", "--out", str(tmp_path / "run"), "--rerun", "off", "--dt", dt]) == 0
    out = capsys.readouterr().out
    m = re.search(r"capacity ([\d.]+) g O2 \(parameter\); measured from the post-cat sensor's delay: lean step "
                  r"([\d.]+) g, rich step ([\d.]+) g", out)
    assert m, out
    cap, lean, rich = map(float, m.groups())
    assert cap == pytest.approx(0.6)
    assert lean == pytest.approx(cap, rel=0.05) and rich == pytest.approx(cap, rel=0.05)
    info = json.loads((tmp_path / "run" / "run.json").read_text())
    assert info["catalyst"]["measured_storage_lean_g"] == pytest.approx(cap, rel=0.05)


def test_cat_lightoff_lights_off_and_10ms_agrees():
    """The cold start lights off within the experiment, at 1 ms and at the thesis's 10 ms alike."""
    from bench.assembly import Bench
    from bench.params import load_params

    times = {}
    for dt in (1e-3, 1e-2):
        b = Bench(load_params("cat_lightoff", ["experiment.duration_s=90"]))
        n = int(round(90.0 / dt))
        b.advance(0, n, dt)
        times[dt] = b.parts["catalyst"].report()["lightoff_s"]
    assert 10.0 < times[1e-3] < 90.0, times
    assert times[1e-2] == pytest.approx(times[1e-3], abs=0.5)


def test_catalyst_settings_without_the_catalyst_are_an_error():
    """Nothing set is silently dropped: a catalyst parameter while catalyst.enabled = false (and a
    trim parameter while the trim is off) names the switch."""
    from bench.params import load_params

    with pytest.raises(ConfigError, match="catalyst.enabled = false"):
        load_params("step_up", ["catalyst.oxygen_storage_capacity_g=1.0"])
    with pytest.raises(ConfigError, match="catalyst.ecu_trim.enabled = false"):
        load_params("step_up", ["catalyst.enabled=true", "catalyst.ecu_trim.gain_per_V_s=0.01"])
    assert load_params("step_up", ["catalyst.enabled=false"]).catalyst.enabled is False
    assert load_params("step_up", ["catalyst.enabled=true", "catalyst.ageing_capacity_scale=0.5"]).catalyst.enabled


def test_a_tes_run_sampled_after_the_catalyst_says_so(tmp_path, capsys):
    """tes.sample_point = post_cat: the bag holds tailpipe gas (CO converted) and the report's title
    names the position, as the thesis's tables do ("before the catalyst")."""
    import json

    from bench.cli.__main__ import main

    args = ["run", "tes_rising", "--duration", "14", "--rerun", "off", "--set", "catalyst.enabled=true"]
    assert main(args + ["--out", str(tmp_path / "pre")]) == 0
    pre = capsys.readouterr().out
    assert main(args + ["--set", "tes.sample_point=post_cat", "--out", str(tmp_path / "post")]) == 0
    post = capsys.readouterr().out
    assert "TES measurement: before catalyst" in pre and "sampled before the catalyst" in pre
    assert "TES measurement: after catalyst" in post and "sampled after the catalyst" in post
    bag_pre = json.loads((tmp_path / "pre" / "bag.json").read_text())
    bag_post = json.loads((tmp_path / "post" / "bag.json").read_text())
    assert "sample_point" not in bag_pre and bag_post["sample_point"] == "post_cat"
    assert bag_post["bag_composition"]["co_pct"] < 0.1 * bag_pre["bag_composition"]["co_pct"]


def test_a_post_cat_bag_is_not_compared_with_the_thesis_pre_cat_tables():
    from bench.review.tes_report import compare_with_reference

    bag = {"edge": "rising", "sample_point": "post_cat", "transient": {}, "stationary": {}}
    with pytest.raises(ConfigError, match="before the catalyst"):
        compare_with_reference(bag)


def test_the_storage_monitor_reports_only_clean_steps_after_a_settled_phase(engine):
    """A value only from a clean step after a settled phase; else None and why (issue: a 0.005 g
    'measurement' of a 0.6 g storage from the lambda controller's limit cycle, 10.5 g on US06)."""
    rich, lean = gas_at(engine, 0.97), gas_at(engine, 1.03)
    # short lean/rich spells (a limit cycle): never settled, nothing measured
    cat = Catalyst()
    cat.reset(gas_at(engine, 1.0), 550.0)
    t = 0.0
    for _ in range(10):
        t = run(cat, lean, 550.0, 0.3, 1e-3, t)
        t = run(cat, rich, 550.0, 0.3, 1e-3, t)
    r = cat.report()
    assert r["measured_storage_lean_g"] is None and r["measured_storage_rich_g"] is None and r["measurements"] == 0
    assert r["not_measured"]["measured_storage_lean_g"].startswith("the inlet never held rich long enough to empty")
    # settled rich, then a lean spell that turns back before the sensor switches: not a clean step
    cat.reset(rich, 550.0)
    t = run(cat, lean, 550.0, 1.0, 1e-3)
    run(cat, rich, 550.0, 0.5, 1e-3, t)
    r = cat.report()
    assert r["measured_storage_lean_g"] is None
    assert r["not_measured"]["measured_storage_lean_g"].startswith("the inlet turned back before the post-catalyst")
    # settled rich, a lean step the run ends in before the switch
    cat.reset(rich, 550.0)
    run(cat, lean, 550.0, 1.0, 1e-3)
    assert cat.report()["not_measured"]["measured_storage_lean_g"].startswith("the run ended before")
    # a storage below its light-off: no step measures it
    cat.reset(rich, 200.0)
    t = run(cat, lean, 200.0, 12.0, 1e-3)
    r = cat.report()
    assert r["measured_storage_lean_g"] is None
    assert r["not_measured"]["measured_storage_lean_g"].startswith("the storage was not lit")
    # the clean steps: measured (test_storage_capacity_from_the_post_cat_sensor_delay: within 5 %)
    cat.reset(rich, 550.0)
    t = run(cat, lean, 550.0, 12.0, 1e-3)
    run(cat, rich, 550.0, 12.0, 1e-3, t)
    r = cat.report()
    assert r["measured_storage_lean_g"] == pytest.approx(0.6, rel=0.05) and r["not_measured"] == {
        "lightoff_s": "a hot start: light-off is measured from a cold start (exhaust_temperature.start = 'cold')"}


@pytest.mark.parametrize("experiment, lightoff, storage", [
    ("cat_lightoff", True, False),  # a cold start under the lambda controller: a light-off, no clean step
    ("sine_load_cat", False, False),  # a hot start: no light-off to measure
    ("cat_storage", False, True),  # a hot start with the clean open-loop steps
])
def test_bench_run_prints_a_catalyst_value_only_when_it_is_measured(experiment, lightoff, storage, tmp_path, capsys):
    import json
    import re

    from bench.cli.__main__ import main

    assert main(["run", experiment, "--out", str(tmp_path / "run"), "--rerun", "off", "--dt", "0.01"]) == 0
    out = capsys.readouterr().out
    cat = json.loads((tmp_path / "run" / "run.json").read_text())["catalyst"]
    assert (re.search(r"light-off \(CO conversion 50 %\) at \d+\.\d s", out) is not None) == lightoff, out
    assert ("light-off (CO conversion 50 %) not measured: a hot start" in out) != lightoff
    assert (cat["lightoff_s"] is not None) == lightoff and ("lightoff_s" in cat["not_measured"]) != lightoff
    for side in ("lean", "rich"):
        key = f"measured_storage_{side}_g"
        assert (cat[key] is not None) == storage and (key in cat["not_measured"]) != storage
        assert (f"{side} step not measured: " in out) != storage
        if storage:
            assert cat[key] == pytest.approx(0.6, rel=0.05)
