"""One validation: the log's inputs -> simulated lambda (model and map-only baseline) ->
metrics on the training and held-out parts, optionally after fitting (SPEC 12)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bench.config import ConfigError
from bench.gas import R_J_PER_MOLK
from bench.params import BenchParams
from bench.review.logs import Log
from bench.validate.fit import FITTABLE, FitResult, baseline_fuel_scale, baseline_lambda, fit, lambda_at_log
from bench.validate.inputs import Inputs, ValidateOptions, exclusion_text, prepare
from bench.validate.metrics import agreement, summarize_transients, transients
from bench.validate.model import EcuModel, PathParams

M_EXHAUST = 28.6e-3  # kg/mol, exhaust of gasoline at lambda = 1 (estimate; Heywood ch. 4 gives 28-29 g/mol)


def exhaust_density_kgpm3(params: BenchParams) -> float:
    """rho = p M / (R T) of the gas between port and sensor (eq. 5.18), at lambda = 1."""
    e = params.engine
    p = (e.ambient.pressure_kPa + e.lambda_path.exhaust_backpressure_kPa) * 1e3
    return p * M_EXHAUST / (R_J_PER_MOLK * e.lambda_path.exhaust_temperature_K)


def path_params(params: BenchParams, inp: Inputs) -> PathParams:
    """The bench parameters as lambda-path parameters for this log (transport delay at its m_ref)."""
    ww = params.engine.wall_wetting
    v = params.engine.lambda_path.exhaust_volume_l * 1e-3
    return PathParams(
        x=ww.x, tau_s=ww.tau_s, sensor_tau_s=params.lambda_meter.tau_s,
        # plug flow: the pipe's delay at the reference flow; constant: the same number, as a fixed delay
        transport_delay_s=v * exhaust_density_kgpm3(params) / inp.m_ref_kgps,
        dead_time_s=params.lambda_meter.dead_time_s,
        # logged fuel already carries the bench ECU's fuel_scale; the model ECU applies it itself
        fuel_scale=params.engine.ecu.fuel_scale if inp.fuel_kgps is None else 1.0,
        x_per_kPa=ww.x_per_kPa, tau_map_exponent=ww.tau_map_exponent, tau_speed_exponent=ww.tau_speed_exponent,
        p_ref_kPa=ww.p_ref_kPa, speed_ref_rpm=ww.speed_ref_rpm,
        injector_dead_time_ms=inp.dead_time_ms, meter_min=params.lambda_meter.lambda_min,
        meter_max=params.lambda_meter.lambda_max, delay_model=inp.delay_model, meter_clips=inp.meter_clips)


def ecu_model(params: BenchParams, inp: Inputs) -> EcuModel | None:
    if inp.fuel_kgps is not None:
        return None
    ecu = params.engine.ecu
    cl = ecu.lambda_control
    return EcuModel(afs=inp.afs, eta_v_error=ecu.eta_v_error, closed_loop=cl.enabled, ramp_per_s=cl.ramp_per_s,
                    jump=cl.jump, limit=cl.limit, switch_tau_s=params.engine.lambda_path.sensor_tau_s,
                    switch_lambda=params.engine.lambda_path.sensor_switch_lambda)


@dataclass
class Validation:
    log: Log
    inputs: Inputs
    params: BenchParams
    initial: PathParams
    used: PathParams  # fitted, or the initial ones
    fit: FitResult | None
    baseline_fuel_scale: float
    split_s: float
    train: np.ndarray
    test: np.ndarray
    lambda_model: np.ndarray
    lambda_baseline: np.ndarray
    metrics: dict
    transients: list[dict]
    transient_summary: dict


def split_masks(inp: Inputs, train_until_s: float | None) -> tuple[float, np.ndarray, np.ndarray]:
    t = inp.t_s
    split = float(0.5 * (t[0] + t[-1])) if train_until_s is None else float(train_until_s)
    if not t[0] < split < t[-1]:
        raise ConfigError(f"--train-until {train_until_s}: must lie inside the log's time span "
                          f"{t[0]:.3f} .. {t[-1]:.3f} s")
    return split, inp.valid & (t < split), inp.valid & (t >= split)


def run_validation(log: Log, params: BenchParams, opt: ValidateOptions, do_fit: bool = False,
                   fit_names: tuple[str, ...] = (), train_until_s: float | None = None,
                   default_fit: bool = False) -> Validation:
    """``default_fit``: ``fit_names`` is the default set, which for a pulse-width log also
    takes the injector dead time (it sets how fuel scales from idle to full load)."""
    inp = prepare(log, params, opt)
    if do_fit and default_fit and inp.pw_log_ms is not None and "injector_dead_time_ms" not in fit_names:
        fit_names = tuple(fit_names) + ("injector_dead_time_ms",)
    split, train, test = split_masks(inp, train_until_s)
    ecu = ecu_model(params, inp)
    pp0 = path_params(params, inp)
    if "injector_dead_time_ms" in fit_names and inp.pw_log_ms is None:
        raise ConfigError("--fit-params injector_dead_time_ms: only for logs whose fuel comes from a pulse width "
                          f"(fuel source here: {inp.sources['fuel']})")
    for n in fit_names:  # a start outside the bounds would stop least_squares
        lo, hi = FITTABLE[n][:2]
        pp0 = pp0.with_vector((n,), np.array([min(max(getattr(pp0, n), lo), hi)]))
    src = log.source or log.name
    why = exclusion_text(len(inp.t_s), inp.excluded, inp.exclusion_hints)
    if int(test.sum()) < 10:
        raise ConfigError(f"{src}: {int(test.sum())} usable samples after the split at {split:.3f} s "
                          f"({int(inp.valid.sum())} usable in the whole log); need at least 10 held-out samples "
                          f"(an earlier --train-until, a longer log, or fewer samples left out): {why}")
    if do_fit and int(train.sum()) < 10:
        raise ConfigError(f"{src}: {int(train.sum())} usable samples before the split at {split:.3f} s "
                          f"({int(inp.valid.sum())} usable in the whole log); --fit needs at least 10 training samples "
                          f"(a later --train-until, or fewer samples left out): {why}")
    fr = fit(inp, pp0, fit_names, train, ecu, profile=opt.profile,
             compare_delay_models=opt.compare_delay_models) if do_fit else None
    used = fr.params if fr else pp0
    lam_m = lambda_at_log(inp, used, ecu)
    # the map-only baseline gets its own best fuel scale when fitting, the same scale otherwise
    # (and the fitted injector dead time: the baseline is the same fuel, without the dynamics)
    fs_b = baseline_fuel_scale(inp, used, train, ecu) if do_fit else used.fuel_scale
    lam_b = baseline_lambda(inp, used, ecu, fs_b)
    t = inp.t_s
    metrics = {name: {"train": agreement(t, v, inp.lambda_log, train), "test": agreement(t, v, inp.lambda_log, test),
                      "all": agreement(t, v, inp.lambda_log, inp.valid)}
               for name, v in (("model", lam_m), ("baseline", lam_b))}
    if fr is not None and fr.other is not None:  # the other delay model on the same samples
        lam_o = lambda_at_log(inp, fr.other["params"], ecu)
        fr.other["rmse_test"] = agreement(t, lam_o, inp.lambda_log, test)["rmse"]
    trs = transients(log, inp.lambda_log, {"model": lam_m, "baseline": lam_b}, inp.valid)
    return Validation(log=log, inputs=inp, params=params, initial=pp0, used=used, fit=fr, baseline_fuel_scale=fs_b,
                      split_s=split, train=train, test=test, lambda_model=lam_m, lambda_baseline=lam_b,
                      metrics=metrics, transients=trs, transient_summary=summarize_transients(trs, ("model", "baseline")))


def exhaust_volume_l(params: BenchParams, inp: Inputs, transport_delay_s: float) -> float:
    """Inverse of the transport parameterisation: V = t m_ref / rho (eq. 5.18)."""
    return transport_delay_s * inp.m_ref_kgps / exhaust_density_kgpm3(params) * 1e3

