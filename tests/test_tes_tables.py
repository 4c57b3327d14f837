"""The shipped experiments table_6_1 / table_6_2 against the thesis's Tables 6.1 / 6.2.

The checks are written against the thesis's numbers (typed here from section 6.6): the direction of
each transient-vs-stationary difference and the transient/stationary ratio within a factor 1.5 of
the thesis's, for the entries the bench explains (README, "The thesis's TES tables"). The entries
it does not explain (Table 6.1 CO and NOx, and the size of its O2 rise) are not asserted either way.
The parameters of the hypotheses are checked against their derivations (the element balance and
the Megasquirt logs), so that a value changed by hand to hit the table fails here.
"""

from __future__ import annotations

import importlib.util
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from bench.experiments import shipped
from bench.params import load_params
from bench.run_config import RunConfig
from bench.runner import run_experiment

ROOT = Path(__file__).resolve().parents[1]
MSQ = ROOT.parent / "shared" / "data" / "msqdev_vw16v"
FACTOR = 1.5

# thesis section 6.6: (transient, stationary)
TABLE_6_1 = {"co_pct": (2.25, 0.4), "hc_ppm": (1200, 1880), "nox_ppm": (2200, 3500), "o2_pct": (2.0, 0.88)}
TABLE_6_2 = {"co_pct": (3.3, 0.8), "hc_ppm": (1000, 720), "nox_ppm": (1400, 2500), "o2_pct": (1.0, 0.72)}


def _script(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # (its dataclasses look their module up there)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def bags(tmp_path_factory) -> dict[str, dict]:
    out = {}
    for name in ("table_6_1", "table_6_2"):
        d = tmp_path_factory.mktemp(name) / "run"
        res = run_experiment(load_params(name), RunConfig(out=d))
        assert res.outcome == "completed", res.reason
        out[name] = {"bag": res.bag, "csv": d / "measurement.csv"}
    return out


def _check(bag: dict, table: dict, gas: str) -> tuple[bool, float]:
    """(direction right, bench ratio / thesis ratio)."""
    tr, st = bag["transient"][gas], bag["stationary"][gas]
    t_th, s_th = table[gas]
    return (tr > st) == (t_th > s_th), (tr / st) / (t_th / s_th)


@pytest.mark.parametrize("gas", ["co_pct", "hc_ppm", "nox_ppm", "o2_pct"])
def test_table_6_2_every_direction_right_and_every_ratio_within_1_5(bags, gas):
    right, q = _check(bags["table_6_2"]["bag"], TABLE_6_2, gas)
    assert right, f"{gas}: direction differs from the thesis"
    assert 1 / FACTOR <= q <= FACTOR, f"{gas}: bench ratio / thesis ratio = {q:.2f}"


def test_table_6_1_hc_falls_and_o2_rises_as_in_the_thesis(bags):
    bag = bags["table_6_1"]["bag"]
    right, q = _check(bag, TABLE_6_1, "hc_ppm")
    assert right and 1 / FACTOR <= q <= FACTOR, q
    right, q = _check(bag, TABLE_6_1, "o2_pct")
    assert right, "O2 must rise in the rising-torque bag (lean gas plus the sample-line leak)"


def test_the_two_experiments_are_the_same_bench_but_for_the_edge():
    a, b = (tomllib.loads(shipped()[n].read_text()) for n in ("table_6_1", "table_6_2"))
    assert (a["tes"].pop("edge"), b["tes"].pop("edge")) == ("rising", "falling")
    for t in (a, b):
        t["experiment"].pop("description")
    assert a == b


def test_the_stationary_reference_has_no_leak_and_the_bag_has(bags):
    # the leak is in the bag's line only: the stationary column is the plain tes_* one, and the
    # bag's dilution shows as O2 the engine's gas did not have
    base = run_experiment(load_params("tes_falling"), RunConfig(write_files=False)).bag
    bag = bags["table_6_2"]["bag"]
    assert bag["stationary"] == pytest.approx(base["stationary"], rel=0.01)  # (analyser noise)
    leak = load_params("table_6_2").faults.sample_line_leak
    assert leak.enabled and leak.where == "bag"
    assert bag["bag_composition"]["o2_pct"] >= 100 * leak.fraction * 0.2095 * 0.99


def test_decel_fuel_cut_never_acts_in_the_loop(bags):
    """The typical calibration needs a closed throttle, which the TES loop never has."""
    for name in ("table_6_1", "table_6_2"):
        head = bags[name]["csv"].open().readline().strip().split(",")
        data = np.genfromtxt(bags[name]["csv"], delimiter=",", skip_header=1)
        cut = data[:, head.index("ecu.fuel_cut")]
        throttle = data[:, head.index("throttle.angle_deg")]
        assert np.nanmax(cut) == 0.0
        assert load_params(name).engine.ecu.decel_fuel_cut.enabled
        assert np.nanmin(throttle) > load_params(name).engine.ecu.decel_fuel_cut.throttle_max_deg


def test_the_leak_fraction_is_the_element_balance_of_the_thesis_bags():
    eb = _script("leak_from_element_balance")
    comp = eb.diluted_model()
    fs = []
    for co, o2 in ((2.25, 2.0), (3.3, 1.0)):  # the thesis's transient bags
        lam, f = eb.solve(co, o2, comp)
        assert lam < 1.0  # rich by its CO
        d = comp(lam, f)
        assert d["co_pct"] == pytest.approx(co, rel=1e-6) and d["o2_pct"] == pytest.approx(o2, rel=1e-6)
        fs.append(f)
    assert 0.03 < fs[1] < fs[0] < 0.1
    for name in ("table_6_1", "table_6_2"):
        assert load_params(name).faults.sample_line_leak.fraction == pytest.approx(np.mean(fs), abs=0.0015)


@pytest.mark.skipif(not (MSQ / "rtdata-20110624.csv").is_file(), reason="../shared/data/msqdev_vw16v is absent")
def test_the_enrichment_is_the_megasquirt_estimate():
    ae = _script("ae_from_megasquirt")
    events = []
    for name in ae.DEFAULT_LOGS:
        log = ae.read_log(MSQ / name)
        a, b, lag, rms = ae.base_model(log)
        assert lag == 1 and 0.6 < b < 1.0  # one row late; an injector opening time of ~0.8 ms
        ev, _ = ae.events(log, a, b, lag, rms)
        events += ev
    assert len(events) >= 2
    assert all(e.peak_mapdot > 150 for e in events)  # it fires on fast tip-ins only
    p = load_params("table_6_1").engine.ecu.accel_enrichment
    assert p.enabled
    assert p.gain_per_kPa_per_s == pytest.approx(np.mean([e.gain for e in events]), abs=5e-5)
    assert p.tau_s == pytest.approx(np.mean([e.tau_s for e in events]), abs=0.005)
    assert p.max_fraction == pytest.approx(max(e.peak_fraction for e in events), abs=0.005)
    assert load_params("table_6_2").engine.ecu.accel_enrichment == p


# README "The thesis's TES tables", "One enrichment for both tables?": the enrichment gain trades the
# two tables' CO against each other, because the switching lambda controller balances lean time
# against rich time: enrichment that makes the rising half richer leans the whole loop.
GAINS = (0.0019, 0.01, 0.02)  # the measured gain, and 5x and 10x it


@pytest.fixture(scope="module")
def gain_sweep() -> dict[tuple[str, float], dict]:
    key = "engine.ecu.accel_enrichment.gain_per_kPa_per_s"
    return {(name, g): run_experiment(load_params(name, [f"{key}={g}"]), RunConfig(write_files=False)).bag
            for name in ("table_6_1", "table_6_2") for g in (*GAINS, 0.015)}


def test_enrichment_makes_the_rising_bag_richer_and_the_falling_bag_leaner(gain_sweep):
    rising = [gain_sweep["table_6_1", g]["transient"]["co_pct"] for g in GAINS]
    falling = [gain_sweep["table_6_2", g]["transient"]["co_pct"] for g in GAINS]
    assert rising[0] < rising[1] < rising[2], rising
    assert falling[0] > falling[1] > falling[2], falling


def test_no_single_enrichment_puts_both_tables_co_within_1_5(gain_sweep):
    within = {(name, g): 1 / FACTOR <= _check(gain_sweep[name, g], table, "co_pct")[1] <= FACTOR
              for name, table in (("table_6_1", TABLE_6_1), ("table_6_2", TABLE_6_2)) for g in GAINS}
    assert [within["table_6_1", g] for g in GAINS] == [False, False, True]
    assert [within["table_6_2", g] for g in GAINS] == [True, False, False]


def test_an_enrichment_of_8x_the_measured_one_turns_all_eight_directions_right(gain_sweep):
    for name, table in (("table_6_1", TABLE_6_1), ("table_6_2", TABLE_6_2)):
        for gas in table:
            right, _ = _check(gain_sweep[name, 0.015], table, gas)
            assert right, f"{name} {gas}"
