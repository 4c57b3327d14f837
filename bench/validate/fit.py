"""Identification of the lambda path's parameters from a log (SPEC 12; thesis 5.2, paper [12]
there fits wall-wetting factors by least squares).

``scipy.optimize.least_squares`` (trust-region reflective, bounds) minimises the lambda error
at the log's sensor over the training samples. Parameters are scaled to O(1) inside the
optimiser.

* **Starts.** tau at 0.3, the configured value and 3 s; the transport delay from the lag of the
  map-only prediction, the lag of the model at the initial parameters, the initial value and a
  coarse grid, whichever costs least (the error surface has local minima along the delay). The
  search runs on a grid of ``SEARCH_STEP_S`` (the delays are interpolated, so a coarser step moves
  the optimum by a small fraction of sigma) and is finished on the log's own simulation grid.
* **The meter's range.** Samples where the model's reading depends on its meter's measuring range
  (:func:`saturated`: a saturated meter, or its lag still remembering one) are left out of the fit:
  there model and log agree only if both meters saturate alike, elsewhere the range plays no part.
* **Uncertainty.** For parameters inside their bounds, from the Jacobian at the optimum:
  cov = s^2 (J^T J)^-1 with s^2 = SSR / (N - p), inflated by (1 + r1) / (1 - r1) for the lag-1
  autocorrelation r1 of the residuals (a 50 Hz log's errors are far from independent; without this
  the intervals would be several times too narrow). A parameter on a bound, one the residuals do
  not depend on, or one whose Jacobian interval reaches past a bound gets the profile likelihood
  instead (:func:`profile_interval`): "at lower bound" with its interval, or "not identifiable".
* **Delay model.** The other transport model (plug flow / constant) is fitted to the same samples
  and its RMSE and AIC reported, so a wrong choice shows.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import least_squares

from bench.config import ConfigError
from bench.validate.inputs import Inputs, meter_hint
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


SEARCH_STEP_S = 0.01  # grid step of the multi-start search (the finish runs on the log's own step)
SATURATION_TOL = 2e-4  # lambda: a reading the meter's range moves by more than this depends on the saturation


def simulate_at_log(inp: Inputs, pp: PathParams, ecu: EcuModel | None) -> tuple[np.ndarray, np.ndarray]:
    """(the simulated meter reading, the same meter's reading without its range) at the log's times."""
    fuel, _ = inp.fuel_at(pp.injector_dead_time_ms)
    tr = simulate(inp.grid_t_s, inp.omega_radps, inp.map_kPa, inp.air_kgps, fuel, pp,
                  inp.m_ref_kgps, inp.afs, ecu)
    return np.interp(inp.t_s, tr.t_s, tr.lambda_meter), np.interp(inp.t_s, tr.t_s, tr.lambda_meter_unclipped)


def lambda_at_log(inp: Inputs, pp: PathParams, ecu: EcuModel | None) -> np.ndarray:
    """The simulated meter reading at the log's time stamps."""
    fuel, _ = inp.fuel_at(pp.injector_dead_time_ms)
    tr = simulate(inp.grid_t_s, inp.omega_radps, inp.map_kPa, inp.air_kgps, fuel, pp,
                  inp.m_ref_kgps, inp.afs, ecu, unclipped=False)
    return np.interp(inp.t_s, tr.t_s, tr.lambda_meter)


def saturated(inp: Inputs, pp: PathParams, ecu: EcuModel | None) -> np.ndarray:
    """Log samples where the model's reading depends on its meter's measuring range: the meter's clip
    moves it by more than SATURATION_TOL (during a saturation and while the lag still remembers one).
    There the model and the log agree only if the two meters saturate alike; elsewhere the range plays
    no part, whatever it is. Not compared."""
    lam, free = simulate_at_log(inp, pp, ecu)
    return np.abs(lam - free) > SATURATION_TOL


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


CHI2_1DOF_1SIGMA = 1.0  # chi-square quantile of 1 degree of freedom at 68.27 % (1 sigma)


@dataclass
class FitResult:
    names: tuple[str, ...]
    params: PathParams
    sigma: dict[str, float]  # 1 sigma from the Jacobian; NaN where the profile gives the interval instead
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
    bound: dict[str, str] = field(default_factory=dict)  # "lower" / "upper" / ""
    identifiable: dict[str, bool] = field(default_factory=dict)
    #: profile likelihood per profiled parameter: lower / upper 1-sigma ends (None: not reached
    #: before the bound), the bounds, the cost threshold and the points (value, rise of the SSR)
    profile: dict[str, dict] = field(default_factory=dict)
    saturated: np.ndarray | None = None  # log samples left out: the model's reading depends on its meter range
    aic: float = math.nan
    other: dict | None = None  # the other delay model fitted to the same samples

    def interval(self, name: str) -> tuple[float, float] | None:
        """The 1-sigma interval: value +- sigma, or the profile's (a bound where it is not reached)."""
        pr = self.profile.get(name)
        if pr is not None:
            lo = pr["lower"] if pr["lower"] is not None else pr["lower_edge"]
            hi = pr["upper"] if pr["upper"] is not None else pr["upper_edge"]
            return lo, hi
        v, sd = getattr(self.params, name), self.sigma[name]
        return (v - sd, v + sd) if math.isfinite(sd) else None

    def note(self, name: str) -> str:
        """"at lower bound", "not identifiable", "upper end not reached before the bound" or ""."""
        parts = []
        if self.bound.get(name):
            parts.append(f"at {self.bound[name]} bound")
        pr = self.profile.get(name)
        if pr is not None and not pr["identifiable"]:
            parts.append("not identifiable")
        elif pr is not None:
            open_ = [s for s in ("lower", "upper") if pr[s] is None and self.bound.get(name) != s]
            if open_:
                parts.append(f"{' and '.join(open_)} end not reached before the bound")
        return "; ".join(parts)


def _aic(ssr: float, m: int, p: int, inflation: float) -> float:
    """Akaike's criterion of a least-squares fit, n ln(SSR / n) + 2 p with the effective sample count
    n = m / inflation (autocorrelated residuals carry fewer independent samples than they number)."""
    n_eff = m / max(inflation, 1.0)
    return n_eff * math.log(max(ssr, 1e-300) / m) + 2.0 * p


#: a fit on a log of at least PROGRESS_MIN_SAMPLES samples says on stderr how far it is, one line
#: every PROGRESS_EVERY model runs (a 2-million-row log takes minutes; a short one says nothing)
PROGRESS_MIN_SAMPLES = 100_000
PROGRESS_EVERY = 10


class _Problem:
    """The residuals of one fit: the parameters ``names`` (scaled by their FITTABLE scale), the rest
    fixed at ``base``, compared on the log samples in ``mask``."""

    def __init__(self, inp: Inputs, ecu: EcuModel | None, base: PathParams, names: tuple[str, ...], mask: np.ndarray):
        self.inp, self.ecu, self.base, self.names, self.mask = inp, ecu, base, names, mask
        self.sc = np.array([FITTABLE[n][2] for n in names])
        self.lo = np.array([FITTABLE[n][0] for n in names]) / self.sc
        self.hi = np.array([FITTABLE[n][1] for n in names]) / self.sc
        self.y = inp.lambda_log[mask]
        self.nfev = 0
        self.t0 = time.perf_counter()
        self.progress = len(inp.t_s) >= PROGRESS_MIN_SAMPLES

    def params(self, u: np.ndarray) -> PathParams:
        return self.base.with_vector(self.names, np.asarray(u) * self.sc)

    def __call__(self, u: np.ndarray) -> np.ndarray:
        self.nfev += 1
        r = lambda_at_log(self.inp, self.params(u), self.ecu)[self.mask] - self.y
        r = np.where(np.isfinite(r), r, 10.0)
        if self.progress and self.nfev % PROGRESS_EVERY == 0:
            print(f"validate: fitting {', '.join(self.names)} on {int(np.count_nonzero(self.mask))} samples of "
                  f"{self.inp.log_name} ({self.inp.step_s * 1e3:.3g} ms grid): {self.nfev} model runs, RMSE "
                  f"{math.sqrt(float(np.mean(r * r))):.4g}, {time.perf_counter() - self.t0:.0f} s", file=sys.stderr,
                  flush=True)
        return r

    def solve(self, u0: np.ndarray, max_nfev: int = 250, tol: float = 1e-8):
        u0 = np.clip(u0, self.lo + 1e-9 * (self.hi - self.lo), self.hi - 1e-9 * (self.hi - self.lo))
        return least_squares(self, u0, bounds=(self.lo, self.hi), method="trf", diff_step=1e-3, x_scale=1.0,
                             xtol=tol, ftol=tol, max_nfev=max_nfev)


def _transport_start(inp: Inputs, pp0: PathParams, train: np.ndarray, ecu: EcuModel | None) -> float:
    """A start for the transport delay: of the delay the lag of the map-only prediction suggests, the
    one the lag of the model at the initial parameters suggests, the initial one and a coarse grid,
    the one with the least cost at the initial parameters."""
    base = baseline_lambda(inp, pp0, ecu)
    cands = [pp0.transport_delay_s, 0.02, 0.05, 0.1, 0.2, 0.4, 0.8]
    lag = best_lag_s(inp.t_s, np.clip(base, 0.0, 3.0), inp.lambda_log, train)
    if lag is not None:
        cyc = float(np.median(4.0 * math.pi / np.maximum(inp.omega_radps, 10.0)))
        cands.append(lag - cyc - pp0.dead_time_s - pp0.sensor_tau_s)
    lag_m = best_lag_s(inp.t_s, lambda_at_log(inp, pp0, ecu), inp.lambda_log, train, max_lag_s=1.0)
    if lag_m is not None:
        cands.append(pp0.transport_delay_s + lag_m)
    lo, hi = FITTABLE["transport_delay_s"][:2]
    best, best_c = pp0.transport_delay_s, math.inf
    y = inp.lambda_log[train]
    for c in cands:
        c = min(max(c, lo + 0.005), min(hi, 1.0))
        r = lambda_at_log(inp, replace(pp0, transport_delay_s=c), ecu)[train] - y
        cost = float(np.nansum(r * r)) if np.isfinite(r).any() else math.inf
        if cost < best_c:
            best, best_c = c, cost
    return best


def fit(inp: Inputs, pp0: PathParams, names: tuple[str, ...], train: np.ndarray,
        ecu: EcuModel | None = None, profile: str = "bounds", compare_delay_models: bool = True) -> FitResult:
    """Least-squares fit of ``names`` on the samples in ``train`` (log indices), less those whose
    model reading depends on the meter's range (:func:`saturated`).

    1 sigma from the Jacobian for the parameters inside their bounds; a parameter on a bound, or one
    the residuals do not depend on, gets its profile-likelihood interval instead (:func:`profile_interval`),
    and so does one whose Jacobian interval reaches past a bound (``profile="all"``: every parameter).
    ``compare_delay_models``: the other delay model is fitted too (``FitResult.other``), so a wrong
    choice shows in its RMSE and AIC."""
    t0 = time.perf_counter()
    n_train = int(train.sum())
    need = max(50, 20 * len(names))
    if n_train < need:
        raise ConfigError(
            f"{inp.log_name}: {n_train} usable samples before the split; fitting {len(names)} parameters needs at "
            f"least {need} (a longer log, a later --train-until, or a wider valid lambda range)")
    if profile not in ("bounds", "all"):
        raise ConfigError(f"validate.profile {profile!r}: allowed: bounds, all")
    sc = np.array([FITTABLE[n][2] for n in names])

    # The search from several starts runs on a coarser grid (the delays are interpolated, so the step
    # moves the optimum by a small fraction of sigma: tests/test_validate_unbiased.py); from its best
    # the fit is finished on the log's own grid, and everything after that runs there.
    med = float(np.median(np.diff(inp.t_s)))
    coarse_step = min(SEARCH_STEP_S, 0.5 * med)
    search = inp.on_grid(coarse_step) if coarse_step > 1.5 * inp.step_s else inp
    # starts: tau over a decade and a half, the transport delay from lags and a coarse scan
    v0 = np.array([getattr(pp0, n) for n in names], float)
    if "transport_delay_s" in names:
        v0[names.index("transport_delay_s")] = _transport_start(search, pp0, train, ecu)
    starts = [v0]
    if "tau_s" in names:
        i = names.index("tau_s")
        for tv in (0.3, 3.0):
            s2_ = v0.copy()
            s2_[i] = tv
            starts.append(s2_)

    prob = _Problem(search, ecu, pp0, names, train)
    nfev = njev = 0
    best = None
    history = []
    for s in starts:
        res = prob.solve(s / sc)
        njev += res.njev or 0
        history.append({"start": dict(zip(names, map(float, s))), "cost": float(res.cost),
                        "end": dict(zip(names, map(float, res.x * sc))), "step_s": search.step_s})
        if best is None or res.cost < best.cost:
            best = res
    assert best is not None
    if search is not inp:
        nfev += prob.nfev
        prob = _Problem(inp, ecu, pp0, names, train)
        best = prob.solve(best.x)
        njev += best.njev or 0
        history.append({"start": f"the best of the search on a {search.step_s * 1e3:.3g} ms grid", "cost": float(best.cost),
                        "end": dict(zip(names, map(float, best.x * sc))), "step_s": inp.step_s})
    # Then without the samples whose model reading depends on the meter's range. Which those are
    # moves with the parameters, so they are found at the fit (not at the start, which may be far
    # off) and the fit repeated from there until they stay; the third time with the union of the
    # last two, which ends it.
    sat = np.zeros(train.shape, bool)
    for it in range(3):
        new = saturated(inp, prob.params(best.x), ecu)
        if it == 2:
            new |= sat
        if np.array_equal(new & train, sat & train):
            break
        sat = new
        nfev += prob.nfev
        prob = _Problem(inp, ecu, pp0, names, train & ~sat)
        if int(prob.mask.sum()) < need:
            raise ConfigError(
                f"{inp.log_name}: {int(prob.mask.sum())} usable samples before the split where the model's meter "
                f"is not saturated (its range {pp0.meter_min:g} .. {pp0.meter_max:g}); fitting {len(names)} "
                f"parameters needs at least {need}: " + meter_hint(pp0.meter_min, pp0.meter_max))
        best = prob.solve(best.x)
        njev += best.njev or 0
        history.append({"start": "the fit again without the samples the meter's saturation reaches "
                                 f"({int((sat & train).sum())})", "cost": float(best.cost),
                        "end": dict(zip(names, map(float, best.x * sc)))})
    v = best.x * sc
    r = best.fun
    m, p = r.size, len(names)
    ssr0 = float(r @ r)
    s2 = ssr0 / max(m - p, 1)
    # lag-1 autocorrelation of the residuals (consecutive training samples)
    r1 = float(np.corrcoef(r[:-1], r[1:])[0, 1]) if m > 3 and np.std(r) > 0 else 0.0
    r1 = min(max(r1, 0.0), 0.99)
    infl = (1.0 + r1) / (1.0 - r1)
    J = best.jac / sc  # d r / d v (physical units)
    lo = np.array([FITTABLE[n][0] for n in names])
    hi = np.array([FITTABLE[n][1] for n in names])
    # on a bound: the optimiser's active constraint, or within 1e-3 of the parameter's scale of it
    act = getattr(best, "active_mask", np.zeros(p, int))
    bound = {n: ("lower" if a < 0 or abs(vi - l) < 1e-3 * s else "upper" if a > 0 or abs(vi - h) < 1e-3 * s else "")
             for n, vi, l, h, s, a in zip(names, v, lo, hi, sc, act)}
    # a parameter the residuals do not move (a zero column of the scaled Jacobian) is not identifiable
    col = np.linalg.norm(J * sc, axis=0)
    flat = col <= 1e-8 * max(float(col.max()), 1e-300)
    free = np.array([not bound[n] and not flat[i] for i, n in enumerate(names)])
    sd = np.full(p, math.nan)
    corr = np.full((p, p), math.nan)
    if free.any():
        Jf = J[:, free]
        try:
            cov = np.linalg.inv(Jf.T @ Jf) * s2 * infl
        except np.linalg.LinAlgError:
            cov = np.linalg.pinv(Jf.T @ Jf) * s2 * infl
        d = np.diag(cov)
        sdf = np.where(d > 0, np.sqrt(np.abs(d)), math.nan)
        sd[free] = sdf
        with np.errstate(invalid="ignore", divide="ignore"):
            corr[np.ix_(free, free)] = cov / np.outer(sdf, sdf)
    threshold = CHI2_1DOF_1SIGMA * s2 * infl
    prof = {}
    for i, n in enumerate(names):
        # the Jacobian's interval is a local, linear one: where it reaches past a bound it does not hold
        past = math.isfinite(sd[i]) and (v[i] - sd[i] < lo[i] or v[i] + sd[i] > hi[i])
        if profile == "all" or not free[i] or not math.isfinite(sd[i]) or past:
            # the step to start from: sigma, or where the parameter alone (the others held) reaches the threshold
            guess = float(sd[i]) if math.isfinite(sd[i]) else (
                math.sqrt(threshold) / float(np.linalg.norm(J[:, i])) if not flat[i] else None)
            pr = profile_interval(inp, ecu, prob.params(best.x), names, prob.mask, n, ssr0, threshold,
                                  sigma_guess=guess, search=search)
            nfev += pr.pop("nfev")
            prof[n] = pr
            if not free[i]:
                sd[i] = math.nan
    other = None
    params = prob.params(best.x)
    if compare_delay_models and "transport_delay_s" in names:
        alt = "constant" if params.delay_model == "plug_flow" else "plug_flow"
        po = _Problem(search, ecu, replace(pp0, delay_model=alt), names, prob.mask)
        ro = po.solve(best.x, max_nfev=150)
        if search is not inp:  # finished on the log's grid
            po = _Problem(inp, ecu, replace(pp0, delay_model=alt), names, prob.mask)
            ro = po.solve(ro.x, max_nfev=40)
        nfev += po.nfev
        ssr_o = float(ro.fun @ ro.fun)
        other = {"delay_model": alt, "params": po.params(ro.x), "rmse_train": math.sqrt(ssr_o / m),
                 "aic": _aic(ssr_o, m, p, infl), "status": str(ro.message)}
    nfev += prob.nfev
    return FitResult(
        names=names, params=params, sigma={n: float(x) for n, x in zip(names, sd)},
        at_bound={n: bool(bound[n]) for n in names},
        correlation=[[round(float(c), 3) if math.isfinite(c) else None for c in row] for row in corr],
        cost=float(best.cost), rmse_train=math.sqrt(ssr0 / m), samples=m, nfev=nfev, njev=njev,
        starts=len(starts), status=str(best.message), seconds=time.perf_counter() - t0, autocorr_lag1=r1,
        inflation=infl, history=history, bound=bound,
        identifiable={n: not (n in prof and not prof[n]["identifiable"]) and not flat[i] for i, n in enumerate(names)},
        profile=prof, saturated=sat, aic=_aic(ssr0, m, p, infl), other=other)


def profile_interval(inp: Inputs, ecu: EcuModel | None, best: PathParams, names: tuple[str, ...], mask: np.ndarray,
                     name: str, ssr0: float, threshold: float, sigma_guess: float | None = None,
                     refine: int = 3, search: Inputs | None = None) -> dict:
    """The profile likelihood of ``name`` about the optimum ``best``: at fixed values of it the other
    ``names`` are fitted again, and the 1-sigma interval ends where the sum of squares has risen by
    ``threshold`` (the chi-square 1-dof quantile, 1.0, times the residual variance and the
    autocorrelation inflation). Stepping out in doubling steps until the rise passes the threshold
    or the parameter's bound is reached, then bisecting the bracket ``refine`` times. A side that
    does not reach the threshold before the bound is open (``None``); a parameter open on both sides
    (or, on a bound, on its inside) is not identifiable.

    ``search``: the same inputs on a coarser grid, on which the other parameters are fitted again;
    the sum of squares is then taken on ``inp``'s grid (the coarse optimum of the others lies a small
    fraction of their sigma from the fine one, which raises the sum by a second-order amount)."""
    lo_b, hi_b, scale, _ = FITTABLE[name]
    others = tuple(n for n in names if n != name)
    v_hat = getattr(best, name)
    u_best = np.array([getattr(best, n) / FITTABLE[n][2] for n in others])
    nfev = 0
    points: list[list[float]] = [[float(v_hat), 0.0]]  # the optimum, then every value refitted
    lower_cost = None

    def rise(value: float, u_warm: np.ndarray) -> tuple[float, np.ndarray]:
        nonlocal nfev, lower_cost
        base = replace(best, **{name: float(value)})
        u = u_warm
        if others:
            pr = _Problem(search if search is not None else inp, ecu, base, others, mask)
            u = pr.solve(u_warm, max_nfev=60, tol=1e-6).x
            nfev += pr.nfev
            base = pr.params(u)
        r = lambda_at_log(inp, base, ecu)[mask] - inp.lambda_log[mask]
        r = np.where(np.isfinite(r), r, 10.0)
        nfev += 1
        d = float(r @ r) - ssr0
        if d < -0.01 * threshold and (lower_cost is None or d < lower_cost[1]):
            lower_cost = (float(value), d)  # the fit's optimum was not the lowest on this line
        points.append([float(value), d])
        return d, u

    ends = {}
    for side, edge in (("lower", lo_b), ("upper", hi_b)):
        if abs(v_hat - edge) < 1e-3 * scale:  # on this bound: the interval closes there
            ends[side] = float(edge)
            continue
        direction = -1.0 if side == "lower" else 1.0
        step = sigma_guess if sigma_guess and sigma_guess > 0 else 0.05 * (hi_b - lo_b)
        step = min(max(step, 1e-3 * scale), abs(edge - v_hat))
        a_v, a_d, u = v_hat, 0.0, u_best
        found = None
        while True:
            b_v = v_hat + direction * step
            if (b_v - edge) * direction >= 0:
                b_v = float(edge)
            b_d, u_b = rise(b_v, u)
            if b_d >= threshold:
                found = (a_v, a_d, b_v, b_d, u)
                break
            if b_v == edge:
                break
            a_v, a_d, u = b_v, b_d, u_b
            step *= 2.0
        if found is None:
            ends[side] = None
            continue
        a_v, a_d, b_v, b_d, u = found
        for _ in range(refine):
            c_v = 0.5 * (a_v + b_v)
            c_d, u_c = rise(c_v, u)
            if c_d >= threshold:
                b_v, b_d = c_v, c_d
            else:
                a_v, a_d, u = c_v, c_d, u_c
        # the profile is near quadratic: interpolate linearly in sqrt(rise)
        sa, sb, st = math.sqrt(max(a_d, 0.0)), math.sqrt(max(b_d, 0.0)), math.sqrt(threshold)
        w = (st - sa) / (sb - sa) if sb > sa else 1.0
        ends[side] = float(a_v + min(max(w, 0.0), 1.0) * (b_v - a_v))
    # identifiable: the cost rises past the threshold on at least one side that is not a bound it sits on
    inside = [ends[s] for s, e in (("lower", lo_b), ("upper", hi_b)) if abs(v_hat - e) >= 1e-3 * scale]
    identifiable = any(e is not None for e in inside)
    return {"lower": ends["lower"], "upper": ends["upper"], "lower_edge": float(lo_b), "upper_edge": float(hi_b),
            "identifiable": bool(identifiable), "threshold": float(threshold), "value": float(v_hat),
            "points": sorted(points), "lower_cost_found": None if lower_cost is None else
            {"value": lower_cost[0], "ssr_change": lower_cost[1]}, "nfev": nfev}
