"""``bench validate --fit`` is unbiased on logs with KNOWN parameters.

The logs come from tests/validate_generator.py, an implementation of the lambda path written from
the equations and not from bench.validate.model (so a recovery cannot happen by construction).
One test per bias measured on main:

(a) the model clipped its meter input at 0.65 while the log's meter read lower (sensor tau -18 %,
    delay +15 % on main): now the fit leaves out every sample whose model reading depends on the
    meter's range, and a declared range of the log's meter is modelled as such;
(b) the simulation step shifted every delay (main: -1.5 steps, delay +2 % at 1 ms .. +12 % at
    10 ms): now every delay line is pushed and read at the right coordinate, interpolated, and the
    fit is the same at 1, 2, 5 and 10 ms;
(c) a constant delay went through the plug-flow model only: ``delay_model = "constant"`` recovers
    it, and the other model's AIC shows which one the log supports;
(d) a parameter on a bound had sigma 0: it is reported "at lower bound" with its profile-likelihood
    interval, and a parameter the lambda does not depend on is "not identifiable".

Recovery within 5 % of X, tau, sensor tau and the delay, and the 1-sigma interval covering the
truth in at least 6 of 10 seeds. scripts/validate_recovery.py prints the full table.
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import replace

import numpy as np
import pytest
from validate_generator import SCENARIOS, SynthSpec, as_log, generate, scenario, write_csv

from bench.cli.__main__ import main as bench_main
from bench.config import ConfigError
from bench.engine.model import SIEngine
from bench.params import load_params
from bench.validate import DEFAULT_FIT, PathParams, ValidateOptions, run_validation, simulate
from bench.validate.report import to_json, to_markdown

AFS = SIEngine(load_params().engine).afs  # the generator burns the fuel the bench assumes: fuel_scale 1
KEY = ("x", "tau_s", "sensor_tau_s", "transport_delay_s")
SEEDS = range(10)


@functools.lru_cache(maxsize=None)
def fitted(name: str, seed: int, short: bool = False, **opt_over):
    """(validation, truth) of a scenario's log fitted on its first 80 %."""
    log, truth, opt, sets = scenario(name, seed, short=short, afs=AFS)
    opt.update(opt_over)
    v = run_validation(as_log(log, f"{name}-{seed}"), load_params(None, sets), ValidateOptions(**opt), do_fit=True,
                       fit_names=DEFAULT_FIT, train_until_s=0.8 * float(log["time_s"][-1]))
    return v, truth


def check_recovery(name: str, params=KEY, seeds=SEEDS, rel=0.05, covered=6) -> dict:
    cover = {n: 0 for n in params}
    for seed in seeds:
        v, truth = fitted(name, seed)
        f = v.fit
        for n in params:
            got, want = getattr(f.params, n), truth[n]
            assert got == pytest.approx(want, rel=rel), f"{name} seed {seed}: {n} {got:.4g} vs truth {want:.4g}"
            lo, hi = f.interval(n)
            cover[n] += lo <= want <= hi
    for n in params:
        assert cover[n] >= covered, f"{name}: the 1-sigma interval of {n} covers the truth in {cover[n]}/{len(seeds)}"
    return cover


# ------------------------------------------------------------------ (b) the step does not move a delay
def _shift_s(t1, y1, t2, y2) -> float:
    """The time shift s with y1(t) ~ y2(t - s), least squares: to 0.1 ms, then to 2 us around it."""
    tt = np.arange(0.5, 2.5, 2e-4)
    a = np.interp(tt, t1, y1)

    def best(shifts):
        return float(shifts[int(np.argmin([np.sum((a - np.interp(tt - s, t2, y2)) ** 2) for s in shifts]))])
    s0 = best(np.arange(-0.03, 0.03, 1e-4))
    return best(np.arange(s0 - 2e-4, s0 + 2e-4, 2e-6))


@pytest.mark.parametrize("pp", [
    PathParams(x=0.0, sensor_tau_s=1e-4, transport_delay_s=0.0, dead_time_s=0.0),  # the engine cycle alone
    PathParams(x=0.0, sensor_tau_s=1e-4, transport_delay_s=0.1, dead_time_s=0.05),  # + plug flow, dead time
    PathParams(x=0.3, tau_s=0.3, sensor_tau_s=0.1, transport_delay_s=0.1, dead_time_s=0.02),  # + film, lag
    PathParams(x=0.3, tau_s=0.3, sensor_tau_s=0.1, transport_delay_s=0.1, dead_time_s=0.02, delay_model="constant"),
], ids=["cycle", "plug_flow+dead_time", "everything", "constant_delay"])
def test_the_simulation_step_moves_no_delay(pp):
    """A lean step through the lambda path at 1, 2, 5 and 10 ms arrives when it does at 0.05 ms, with the
    exhaust flow doubling on the way (the plug flow's coordinate is the exhaust mass). On main every
    output came 1.5 steps early (15 ms at 10 ms)."""
    def run(dt):
        t = np.arange(0.0, 3.0, dt)
        om = np.full(t.size, 2000 * math.pi / 30)
        air = 0.01 * (1.0 + 0.5 * (1 + np.tanh((t - 0.9) / 0.2)))  # flow doubles around the step
        fuel = air / AFS * (1 - 0.1 * (1 + np.tanh((t - 1.0) / 0.03)))
        tr = simulate(t, om, np.full(t.size, 50.0), air, fuel, pp, 0.015 * (1 + 1 / AFS), AFS)
        return t, tr.lambda_meter

    ref = run(5e-5)
    for dt in (1e-3, 2e-3, 5e-3, 1e-2):
        assert abs(_shift_s(*run(dt), *ref)) <= 3e-5, f"{dt * 1e3:g} ms step"


def test_the_fit_is_the_same_at_every_simulation_step():
    """The same 50 Hz log fitted at a 1, 2, 5 and 10 ms step: each parameter within a quarter of its sigma
    of the 1 ms fit (measured: 0.21 sigma at most, the delay at 10 ms; main: the delay moved by 9 % of
    itself, 7 sigma, from 1 to 10 ms)."""
    fits = {ms: fitted(f"log_50Hz_step_{ms}ms", 0, short=True)[0].fit for ms in (1, 2, 5, 10)}
    truth = fitted("log_50Hz_step_1ms", 0, short=True)[1]
    for n in KEY:
        ref, sd = getattr(fits[1].params, n), fits[1].sigma[n]
        assert ref == pytest.approx(truth[n], rel=0.05)
        for ms, f in fits.items():
            assert abs(getattr(f.params, n) - ref) < 0.25 * sd, f"{n} at {ms} ms"
    assert ValidateOptions().sim_dt_s <= 0.002


# ------------------------------------------------------------------ (a) the meter's range
def test_rich_tip_outs_below_the_model_meters_floor_do_not_bias_the_fit():
    """The log's meter reads down to 0.5, the model's (the bench's LSU, not declared otherwise) clips at
    0.65, and the tip-outs go rich to 0.6: the fit leaves out the samples whose model reading depends on
    that clip and recovers the truth (main: sensor tau -18 %, delay +15 %)."""
    check_recovery("rich_tip_outs")
    v, truth = fitted("rich_tip_outs", 0)
    assert truth["lambda_probe_min"] < 0.6 < 0.65
    ex = v.inputs.excluded
    assert ex["lambda beyond the meter's range [0.65, 10]"] > 0  # logged values the model cannot read
    assert v.fit.saturated.sum() > ex["lambda beyond the meter's range [0.65, 10]"]  # and the lag after them
    d = to_json(v)
    assert d["fit"]["samples_saturated"] == int((v.fit.saturated & v.train).sum()) > 0
    md = to_markdown(v)
    assert "lambda beyond the meter's range [0.65, 10]" in md and "--set lambda_meter.lambda_min=" in md
    assert "meter saturated" in md


def test_a_declared_meter_range_is_modelled_as_the_logs_meter_saturates():
    """With the log's range declared (lambda_meter.lambda_min = 0.5) nothing saturates, every sample is
    compared, and the fit is as good; a meter whose range clips its output is modelled too."""
    v, truth = fitted("rich_tip_outs_declared", 0)
    assert v.inputs.excluded["lambda beyond the meter's range [0.5, 10]"] == 0
    assert not v.fit.saturated.any()
    for n in KEY:
        assert getattr(v.fit.params, n) == pytest.approx(truth[n], rel=0.05)
    # an output-clipping meter (a wideband controller's analogue range) at 0.7: the log sits on 0.7 in
    # the rich dips; modelled the same way the fit is unbiased
    log, truth = generate(SynthSpec(seed=1, afs=AFS, meter_min=0.7, saturation="output"))
    v = run_validation(as_log(log), load_params(None, ["lambda_meter.lambda_min=0.7"]),
                       ValidateOptions(air="logged", meter_clips="output", rail_fraction=0.0), do_fit=True,
                       fit_names=DEFAULT_FIT, train_until_s=19.2)
    assert v.used.meter_clips == "output"
    for n in KEY:
        assert getattr(v.fit.params, n) == pytest.approx(truth[n], rel=0.05)


def test_a_plug_flow_log_is_recovered():
    check_recovery("plug_flow")
    for seed in SEEDS:  # and the constant model fits it worse
        f = fitted("plug_flow", seed)[0].fit
        assert f.other["delay_model"] == "constant" and f.other["aic"] - f.aic > 10


# ------------------------------------------------------------------ (c) constant or plug-flow delay
def test_a_constant_delay_is_recovered_through_the_constant_model():
    check_recovery("constant_delay")
    for seed in SEEDS:
        f = fitted("constant_delay", seed)[0].fit
        assert f.params.delay_model == "constant"
        assert f.other["delay_model"] == "plug_flow" and f.other["aic"] - f.aic > 10


def test_the_wrong_delay_model_is_visible_in_the_report():
    """Fitted through plug flow, the constant-delay log's delay comes out 30 % short with a small sigma
    (main's only model); the report shows that the constant model fits better."""
    v, truth = fitted("constant_delay_as_plug_flow", 0)
    f = v.fit
    assert f.params.transport_delay_s < 0.8 * truth["transport_delay_s"]
    assert f.other["delay_model"] == "constant" and f.other["aic"] - f.aic < -10
    assert f.other["rmse_train"] < f.rmse_train and f.other["rmse_test"] < v.metrics["model"]["test"]["rmse"]
    assert "the other model (constant) fits better: consider --set validate.delay_model=constant" in to_markdown(v)


# ------------------------------------------------------------------ (d) bounds and identifiability
def test_a_parameter_that_ends_on_a_bound_gets_its_profile_interval_not_sigma_zero():
    """The sensor lags 2 ms, below the fit's 5 ms bound: sensor_tau_s ends on the bound and is reported
    "at lower bound" with the interval over which the profile likelihood stays within 1 sigma."""
    v, truth = fitted("sensor_faster_than_bound", 0)
    f = v.fit
    assert f.bound["sensor_tau_s"] == "lower" and f.at_bound["sensor_tau_s"]
    assert math.isnan(f.sigma["sensor_tau_s"])
    lo, hi = f.interval("sensor_tau_s")
    pr = f.profile["sensor_tau_s"]
    assert lo == 0.005 and 0.005 < hi < 0.05 and pr["identifiable"]
    # a real profile: refitted points on the way out, the last bracket around the threshold
    rises = dict((round(a, 9), b) for a, b in pr["points"])
    assert len(pr["points"]) >= 4
    assert min(b for a, b in rises.items() if a > hi) >= pr["threshold"] > max(b for a, b in rises.items() if a < hi)
    p = to_json(v)["fit"]["parameters"]["sensor_tau_s"]
    assert p["sigma"] is None and p["note"].startswith("at lower bound") and p["interval_1sigma"][0] == 0.005
    md = to_markdown(v)
    assert " | 0.005 .. " in md and " (profile) | s | at lower bound |" in md
    for n in ("x", "tau_s"):  # the others keep their Jacobian sigma (conditional on the bounded one)
        assert 0 < f.sigma[n] < math.inf and n not in f.profile


def test_no_wall_wetting_x_on_its_bound_and_tau_not_identifiable():
    """X = 0: X ends on (or next to) its lower bound, and tau, which the lambda then hardly depends on,
    gets a profile (or is "not identifiable") instead of a meaningless sigma; no sigma is ever 0."""
    kinds, covered = set(), 0
    for seed in range(4):
        v, truth = fitted("no_wall_wetting", seed, short=True)
        f = v.fit
        lo, hi = f.interval("x")
        covered += lo <= 0.0
        assert 0.0 < hi < 0.02
        if f.bound["x"]:  # on the bound: the profile's interval from it, no Jacobian sigma
            assert f.note("x").startswith("at lower bound") and lo == 0.0 and math.isnan(f.sigma["x"])
        assert "tau_s" in f.profile
        kinds.add(f.note("tau_s"))
        for n in f.names:
            assert not f.sigma[n] == 0.0
        for n in ("sensor_tau_s", "transport_delay_s"):
            assert getattr(f.params, n) == pytest.approx(truth[n], rel=0.05)
    assert covered >= 3
    assert any("not identifiable" in k for k in kinds)
    assert any(fitted("no_wall_wetting", s, short=True)[0].fit.bound["x"] == "lower" for s in range(4))


def test_the_profile_of_an_inner_parameter_agrees_with_its_jacobian_sigma():
    """profile = "all": the profile likelihood's 1-sigma half-widths of well-determined parameters are
    their Jacobian sigma to within 30 % (the cost is near quadratic there), so the profile is no stand-in."""
    v, _ = fitted("plug_flow", 0, short=True, profile="all")
    f = v.fit
    for n in KEY:
        pr = f.profile[n]
        assert pr["identifiable"] and pr["lower"] is not None and pr["upper"] is not None
        v_hat, sd = getattr(f.params, n), f.sigma[n]
        for half in (v_hat - pr["lower"], pr["upper"] - v_hat):
            assert half == pytest.approx(sd, rel=0.3), n


# ------------------------------------------------------------------ the command line
def test_cli_delay_model_and_bounds_in_the_report(tmp_path, capsys):
    log, truth = generate(SynthSpec(seed=2, afs=AFS, delay="constant", sensor_tau_s=0.002, fuel_steps=0.08,
                                    duration_s=16.0, hold_s=1.4))
    write_csv(log, tmp_path / "c.csv")
    out = tmp_path / "val"
    assert bench_main(["validate", str(tmp_path / "c.csv"), "--fit", "--delay-model", "constant", "--set",
                       "validate.air=logged", "--train-until", "12.8", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "sensor_tau_s       0.005 (at lower bound" in printed
    assert "delay model constant: RMSE train" in printed and "the chosen constant fits better" in printed
    d = json.loads((out / "metrics.json").read_text())
    assert d["model"]["delay_model"] == "constant" and d["fit"]["delay_model"] == "constant"
    assert d["fit"]["other_delay_model"]["delay_model"] == "plug_flow"
    assert d["fit"]["other_delay_model"]["delta_aic"] > 10
    assert d["fit"]["parameters"]["sensor_tau_s"]["sigma"] is None
    assert d["fit"]["parameters"]["transport_delay_s"]["value"] == pytest.approx(truth["transport_delay_s"], rel=0.05)
    toml = (out / "fitted.toml").read_text()
    assert "tau_s = 0.005  # (at lower bound; 1-sigma profile interval 0.005 .. " in toml
    assert "a constant transport delay (delay_model = constant)" in toml
    load_params("step_up", extra_files=[out / "fitted.toml"])  # bench run --params takes it
    # the choice goes through --set and the column map's [validate] too, and a wrong one is named
    assert bench_main(["validate", str(tmp_path / "c.csv"), "--set", "validate.air=logged", "--set",
                       "validate.delay_model=plug", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "validate.delay_model" in err and "'plug_flow'" in err and "'constant'" in err
    assert not (tmp_path / "o").exists()


def test_every_scenario_of_the_recovery_script_is_named_and_builds():
    for name in SCENARIOS:
        _, _, opt, sets = scenario(name, 0, afs=AFS)
        ValidateOptions(**opt)
        load_params(None, sets)
    with pytest.raises(ConfigError, match="validate.profile"):
        from bench.validate import parse_options
        parse_options({"profile": "some"}, "<test>")
    assert replace(ValidateOptions(), delay_model="constant").delay_model == "constant"
