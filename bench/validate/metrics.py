"""Agreement between simulated and logged lambda (SPEC 12): RMSE, bias, correlation, best lag,
and per transient (tip-ins and tip-outs found by ``bench.review.summary``) the lean and rich
peak errors and their timing."""

from __future__ import annotations

import math

import numpy as np

from bench.review.logs import Log
from bench.review.summary import SummaryOptions, find_transients


def _r(x: float, nd: int = 6) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), nd)


def best_lag_s(t: np.ndarray, sim: np.ndarray, log: np.ndarray, mask: np.ndarray, max_lag_s: float = 2.0) -> float | None:
    """The shift L (s) that maximises corr(log(t), sim(t - L)) over the masked samples.
    L > 0: the simulation runs ahead of the log (it needs more delay); L < 0: it lags."""
    if mask.sum() < 10:
        return None
    dt = float(np.median(np.diff(t)))
    lags = np.arange(-max_lag_s, max_lag_s + 0.5 * dt, dt)
    best, best_c = None, -math.inf
    ref = log[mask]
    for lag in lags:
        s = np.interp(t[mask] - lag, t, sim)
        if np.std(s) == 0 or np.std(ref) == 0:
            continue
        c = float(np.corrcoef(s, ref)[0, 1])
        if c > best_c:
            best, best_c = float(lag), c
    return best


def agreement(t: np.ndarray, sim: np.ndarray, log: np.ndarray, mask: np.ndarray) -> dict:
    """Metrics of ``sim`` against ``log`` on the samples in ``mask``: bias = mean(sim - log)."""
    mask = mask & np.isfinite(sim) & np.isfinite(log)
    n = int(mask.sum())
    if n == 0:
        return {"samples": 0, "rmse": None, "bias": None, "correlation": None, "best_lag_s": None, "max_abs_error": None}
    e = sim[mask] - log[mask]
    corr = float(np.corrcoef(sim[mask], log[mask])[0, 1]) if n > 2 and np.std(sim[mask]) > 0 and np.std(log[mask]) > 0 else math.nan
    return {
        "samples": n,
        "rmse": _r(math.sqrt(float(np.mean(e * e)))),
        "bias": _r(float(np.mean(e))),
        "correlation": _r(corr, 4),
        "best_lag_s": _r(best_lag_s(t, sim, log, mask), 4),
        "max_abs_error": _r(float(np.max(np.abs(e)))),
    }


def _peaks(t: np.ndarray, v: np.ndarray, win: np.ndarray) -> tuple[float, float, float, float]:
    iw = np.flatnonzero(win & np.isfinite(v))
    if iw.size == 0:
        return (math.nan,) * 4
    imax, imin = iw[np.argmax(v[iw])], iw[np.argmin(v[iw])]
    return float(v[imax]), float(t[imax]), float(v[imin]), float(t[imin])


def transients(log: Log, lam_log: np.ndarray, curves: dict[str, np.ndarray], valid: np.ndarray,
               opt: SummaryOptions = SummaryOptions()) -> list[dict]:
    """Per tip-in/tip-out of the log: logged lean/rich peaks in the response window and, for each
    curve (model, baseline), its peaks, the peak errors (curve - log) and timing errors (s)."""
    _, found = find_transients(log, opt)
    t = log.time_s
    out = []
    for tr in found:
        if "spans_gap_s" in tr:
            continue
        a, b = tr["t_start_s"], tr["t_end_s"]
        win = (t >= a) & (t <= b + opt.response_s)
        if (win & valid).sum() < max(3, 0.5 * win.sum()):
            continue  # most of the response is not usable (fuel cut-off, rails, holes)
        win &= valid
        lean, t_lean, rich, t_rich = _peaks(t, lam_log, win)
        before = lam_log[(t >= a - 0.5) & (t < a) & valid]
        row = {"kind": tr["kind"], "signal": tr["signal"], "t_start_s": a, "t_end_s": b,
               "from": tr["from"], "to": tr["to"], "unit": tr["unit"],
               "log": {"before": _r(float(np.mean(before))) if before.size else None,
                       "lean_peak": _r(lean), "lean_peak_t_s": _r(t_lean, 3),
                       "rich_peak": _r(rich), "rich_peak_t_s": _r(t_rich, 3)}}
        for name, v in curves.items():
            sl, stl, sr, str_ = _peaks(t, v, win)
            row[name] = {"lean_peak": _r(sl), "lean_peak_error": _r(sl - lean), "lean_peak_dt_s": _r(stl - t_lean, 3),
                         "rich_peak": _r(sr), "rich_peak_error": _r(sr - rich), "rich_peak_dt_s": _r(str_ - t_rich, 3)}
        out.append(row)
    return out


def summarize_transients(rows: list[dict], curves: tuple[str, ...]) -> dict:
    """Mean absolute peak error per curve: the lean peak for tip-ins, the rich peak for tip-outs."""
    res = {}
    for name in curves:
        errs = []
        for r in rows:
            key = "lean_peak_error" if r["kind"] == "tip-in" else "rich_peak_error"
            e = r.get(name, {}).get(key)
            if e is not None:
                errs.append(abs(e))
        res[name] = {"transients": len(errs), "mean_abs_peak_error": _r(float(np.mean(errs))) if errs else None}
    return res
