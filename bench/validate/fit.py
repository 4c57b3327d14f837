"""Identification of the lambda path's parameters from a log (SPEC 12; thesis 5.2, paper [12]
there fits wall-wetting factors by least squares).

``scipy.optimize.least_squares`` (trust-region reflective, bounds) minimises the lambda error
at the log's sensor over the training samples. Parameters are scaled to O(1) inside the
optimiser. Uncertainties come from the Jacobian at the optimum, cov = s^2 (J^T J)^-1 with
s^2 = SSR / (N - p), inflated by (1 + r1) / (1 - r1) for the lag-1 autocorrelation r1 of the
residuals (a 50 Hz log's errors are far from independent; without this the intervals would be
several times too narrow). Starts are spread over tau and the transport delay because the
error surface has local minima along the delay.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from bench.config import ConfigError
from bench.validate.inputs import Inputs
from bench.validate.metrics import best_lag_s
from bench.validate.model import EcuModel, PathParams, quasi_stationary, simulate

# name -> (lower, upper, scale, unit)
FITTABLE: dict[str, tuple[float, float, float, str]] = {
    "x": (0.0, 0.95, 0.1, "-"),
    "tau_s": (0.02, 10.0, 0.3, "s"),
    "sensor_tau_s": (0.005, 0.3, 0.05, "s"),  # E: broadband probe t63 ~ 0.1 s (LSU 4.9); 0.3 s allows a filtering controller
    "transport_delay_s": (0.0, 2.0, 0.05, "s"),
    "fuel_scale": (0.3, 3.0, 0.05, "-"),
    "dead_time_s": (0.0, 1.0, 0.02, "s"),
    "x_per_kPa": (-0.01, 0.01, 0.002, "1/kPa"),
    "tau_map_exponent": (-3.0, 3.0, 0.3, "-"),
    "injector_dead_time_ms": (0.0, 3.0, 0.1, "ms"),  # pulse-width logs
    "fuel_scale_per_kPa": (-0.01, 0.02, 0.001, "1/kPa"),  # load-dependent air/fuel calibration error
}
DEFAULT_FIT = ("x", "tau_s", "sensor_tau_s", "transport_delay_s", "fuel_scale")
MAP_FIT = DEFAULT_FIT + ("x_per_kPa", "tau_map_exponent")


def parse_fit_params(text: str | None, wall_wetting: str = "constant") -> tuple[str, ...]:
    if wall_wetting not in ("constant", "map"):
        raise ConfigError(f"--wall-wetting {wall_wetting!r}: allowed: constant, map")
    if not text:
        return MAP_FIT if wall_wetting == "map" else DEFAULT_FIT
    names = tuple(s.strip() for s in text.split(",") if s.strip())
    bad = [n for n in names if n not in FITTABLE]
    if bad or not names:
        raise ConfigError(f"--fit-params {text!r}: unknown {', '.join(bad) or '(empty)'}; allowed: {', '.join(FITTABLE)}")
    if len(set(names)) != len(names):
        raise ConfigError(f"--fit-params {text!r}: a parameter is named twice")
    return names


def lambda_at_log(inp: Inputs, pp: PathParams, ecu: EcuModel | None) -> np.ndarray:
    """The simulated meter reading at the log's time stamps."""
    fuel, _ = inp.fuel_at(pp.injector_dead_time_ms)
    tr = simulate(inp.grid_t_s, inp.omega_radps, inp.map_kPa, inp.air_kgps, fuel, pp,
                  inp.m_ref_kgps, inp.afs, ecu)
    return np.interp(inp.t_s, tr.t_s, tr.lambda_meter)


def baseline_lambda(inp: Inputs, pp: PathParams, ecu: EcuModel | None, fuel_scale: float | None = None) -> np.ndarray:
    """The quasi-stationary prediction at the log's time stamps."""
    _, fuel_log = inp.fuel_at(pp.injector_dead_time_ms)
    fs = pp.fuel_scale if fuel_scale is None else fuel_scale
    p = np.interp(inp.t_s, inp.grid_t_s, inp.map_kPa)
    fs = fs * np.maximum(1.0 + pp.fuel_scale_per_kPa * (p - pp.p_ref_kPa), 0.05)
    return quasi_stationary(inp.air_log_kgps, fuel_log, fs, inp.afs, ecu.eta_v_error if ecu else 1.0)


def baseline_fuel_scale(inp: Inputs, pp: PathParams, mask: np.ndarray, ecu: EcuModel | None) -> float:
    """Best constant fuel scale for the quasi-stationary baseline (closed form in 1/scale)."""
    a = baseline_lambda(inp, pp, ecu, 1.0)
    m = mask & np.isfinite(a) & (a < 5.0)
    if m.sum() == 0:
        return 1.0
    g = float(np.sum(a[m] * inp.lambda_log[m]) / np.sum(a[m] ** 2))
    return 1.0 / g if g > 0 else 1.0


@dataclass
class FitResult:
    names: tuple[str, ...]
    params: PathParams
    sigma: dict[str, float]
    at_bound: dict[str, bool]
    correlation: list[list[float]]
    cost: float
    rmse_train: float
    samples: int
    nfev: int
    njev: int
    starts: int
    status: str
    seconds: float
    autocorr_lag1: float
    inflation: float
    history: list[dict] = field(default_factory=list)


def fit(inp: Inputs, pp0: PathParams, names: tuple[str, ...], train: np.ndarray,
        ecu: EcuModel | None = None) -> FitResult:
    """Least-squares fit of ``names`` on the samples in ``train`` (log indices)."""
    t0 = time.perf_counter()
    n_train = int(train.sum())
    need = max(50, 20 * len(names))
    if n_train < need:
        raise ConfigError(
            f"{inp.log_name}: {n_train} usable samples before the split; fitting {len(names)} parameters needs at "
            f"least {need} (a longer log, a later --train-until, or a wider valid lambda range)")
    lo = np.array([FITTABLE[n][0] for n in names])
    hi = np.array([FITTABLE[n][1] for n in names])
    sc = np.array([FITTABLE[n][2] for n in names])
    y = inp.lambda_log[train]
    nfev = njev = 0

    def resid(u: np.ndarray) -> np.ndarray:
        nonlocal nfev
        nfev += 1
        lam = lambda_at_log(inp, pp0.with_vector(names, u * sc), ecu)
        r = lam[train] - y
        return np.where(np.isfinite(r), r, 10.0)

    # starts: tau over a decade and a half, transport from the lag of the map-only prediction
    base = baseline_lambda(inp, pp0, ecu)
    lag = best_lag_s(inp.t_s, np.clip(base, 0.0, 3.0), inp.lambda_log, train) or 0.0
    cyc = float(np.median(4.0 * math.pi / np.maximum(inp.omega_radps, 10.0)))
    tr0 = min(max(lag - cyc - pp0.dead_time_s - pp0.sensor_tau_s, 0.005), 1.0)
    v0 = np.array([getattr(pp0, n) for n in names], float)
    starts = [v0]
    variants = []
    if "transport_delay_s" in names:  # the lag estimate replaces the configured delay
        variants.append(("transport_delay_s", (tr0,), True))
    if "tau_s" in names:
        variants.append(("tau_s", (0.3, 3.0), False))
    for name, vals, replace_ in variants:
        i = names.index(name)
        grown = []
        for v in vals:
            for s in starts:
                s2 = s.copy()
                s2[i] = v
                grown.append(s2)
        starts = grown if replace_ else starts + grown
    starts = [np.clip(s, lo + 1e-9, hi - 1e-9) for s in starts]

    best = None
    history = []
    for s in starts:
        res = least_squares(resid, s / sc, bounds=(lo / sc, hi / sc), method="trf", diff_step=1e-3,
                            x_scale=1.0, xtol=1e-8, ftol=1e-8, max_nfev=250)
        njev += res.njev or 0
        history.append({"start": dict(zip(names, map(float, s))), "cost": float(res.cost),
                        "end": dict(zip(names, map(float, res.x * sc)))})
        if best is None or res.cost < best.cost:
            best = res
    assert best is not None
    v = best.x * sc
    r = best.fun
    m, p = r.size, len(names)
    s2 = float(r @ r) / max(m - p, 1)
    # lag-1 autocorrelation of the residuals (consecutive training samples)
    r1 = float(np.corrcoef(r[:-1], r[1:])[0, 1]) if m > 3 and np.std(r) > 0 else 0.0
    r1 = min(max(r1, 0.0), 0.99)
    infl = (1.0 + r1) / (1.0 - r1)
    J = best.jac / sc  # d r / d v (physical units)
    try:
        cov = np.linalg.inv(J.T @ J) * s2 * infl
    except np.linalg.LinAlgError:
        cov = np.linalg.pinv(J.T @ J) * s2 * infl
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(sd, sd)
    at_bound = {n: bool(abs(vi - l) < 1e-3 * s or abs(vi - h) < 1e-3 * s)
                for n, vi, l, h, s in zip(names, v, lo, hi, sc)}
    return FitResult(
        names=names, params=pp0.with_vector(names, v), sigma={n: float(x) for n, x in zip(names, sd)},
        at_bound=at_bound, correlation=[[round(float(c), 3) if math.isfinite(c) else None for c in row] for row in corr],
        cost=float(best.cost), rmse_train=math.sqrt(float(r @ r) / m), samples=m, nfev=nfev, njev=njev,
        starts=len(starts), status=str(best.message), seconds=time.perf_counter() - t0, autocorr_lag1=r1,
        inflation=infl, history=history)
