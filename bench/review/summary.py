"""Summary statistics of a log and the differences between two logs (SPEC 12).

* ranges per channel (min, max, mean, with units);
* transients: tip-ins and tip-outs, found on the throttle (else manifold pressure) as
  runs where the lightly smoothed rate exceeds ``rate_frac`` x the signal's robust
  range per second and the step is at least ``step_frac`` x that range; for each, the
  lambda response in a window after it (lean and rich peaks);
* lambda excursions: runs outside 1 +- band (lean above, rich below), with their peaks;
* compare: common signals of A and B, B resampled (linear) onto A's time stamps in the
  common time span; RMSE, bias = mean(B - A), max |B - A|.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bench.config import ConfigError
from bench.review.logs import Log

TRANSIENT_SOURCES = ("throttle.angle_deg", "throttle.position_pct", "throttle.setpoint_deg", "engine.map_kPa")
LAMBDA_PREFERENCE = ("lambda_meter.lambda", "ecu.lambda_sensor", "engine.lambda")


@dataclass(frozen=True)
class SummaryOptions:
    rate_frac: float = 0.5  # rate threshold, fraction of the robust range per second
    step_frac: float = 0.15  # minimum step, fraction of the robust range
    smooth_s: float = 0.1  # moving-average window before differentiating
    merge_s: float = 0.1  # same-sign runs closer than this are one transient
    response_s: float = 2.0  # lambda window after a transient's end
    lambda_band: float = 0.05  # excursion: lambda outside 1 +- band ...
    min_excursion_s: float = 0.1  # ... for at least this long
    max_listed: int = 20  # longest lists in the JSON are cut to this many (largest first)


def _f(x: float) -> float | None:
    """A time (or any value with an absolute resolution) for the JSON: 6 decimals."""
    return None if x is None or not math.isfinite(x) else round(float(x), 6)


def _v(x: float) -> float | None:
    """A measured value for the JSON: 6 significant digits."""
    if x is None or not math.isfinite(x):
        return None
    return float(f"{float(x):.6g}")


def num(x: float | None, unit: str = "", digits: int = 4) -> str:
    """A value as a reader wants it: at most ``digits`` significant digits, no exponent between
    1e-3 and 1e6, no trailing zeros (2049.87 rpm -> "2050", 50.1234 kPa -> "50.12", 668.0 ->
    "668"); lambda-like ("-") 3 decimals."""
    if x is None or not math.isfinite(x):
        return "n/a"
    ax = abs(x)
    if ax == 0:
        return "0"
    if ax >= 1e6 or ax < 1e-3:
        return f"{x:.{digits - 1}e}"
    if unit == "-" and ax < 100:
        return f"{x:.3f}"
    dec = max(0, digits - 1 - math.floor(math.log10(ax)))
    text = f"{x:.{dec}f}"
    if "." in text:  # 668.0 -> 668, -0.1000 -> -0.1: the digits that carry information
        text = text.rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


def time_decimals(rate_Hz: float | None) -> int:
    """Decimals that resolve one sample period: 2 at 20-99 Hz, 3 at 100-999 Hz."""
    if not rate_Hz or not math.isfinite(rate_Hz) or rate_Hz <= 0:
        return 3
    return int(min(max(math.ceil(math.log10(rate_Hz) - 1e-9), 1), 6))


def tnum(x: float | None, decimals: int) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{x:.{decimals}f}"


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) index pairs of True runs."""
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    d = np.diff(m)
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def _smooth(x: np.ndarray, n: int) -> np.ndarray:
    if n <= 1:
        return x
    k = np.ones(n) / n
    pad = np.pad(x, (n // 2, n - 1 - n // 2), mode="edge")
    return np.convolve(pad, k, mode="valid")


def channel_ranges(log: Log) -> dict[str, dict]:
    """min, max, mean of the valid values; ``missing``: empty cells; ``left_out``: values the
    loader rejected (``Log.rejected``: text, invalid-value codes, infinite, out of range)."""
    out = {}
    for k, v in log.channels.items():
        fin = v[np.isfinite(v)]
        left_out = int(sum(log.rejected.get(k, {}).values()))
        out[k] = {
            "unit": log.units.get(k, ""),
            "min": _v(fin.min()) if fin.size else None,
            "max": _v(fin.max()) if fin.size else None,
            "mean": _v(fin.mean()) if fin.size else None,
            "missing": int(v.size - fin.size) - left_out,
            "left_out": left_out,
        }
    return out


def find_gaps(log: Log, factor: float = 5.0) -> list[dict]:
    """Holes in the time base: steps longer than ``factor`` x the median step."""
    if len(log) < 3:
        return []
    dt = np.diff(log.time_s)
    idx = np.flatnonzero(dt > factor * np.median(dt))
    return [{"t_s": _f(log.time_s[i]), "gap_s": _f(dt[i])} for i in idx]


def lambda_channel(log: Log) -> str | None:
    return next((s for s in LAMBDA_PREFERENCE if s in log.channels), None)


def find_transients(log: Log, opt: SummaryOptions = SummaryOptions()) -> tuple[str | None, list[dict]]:
    src = next((s for s in TRANSIENT_SOURCES if s in log.channels), None)
    if src is None or len(log) < 3:
        return src, []
    t, x = log.time_s, log.channels[src].copy()
    ok = np.isfinite(x)
    if ok.sum() < 3:
        return src, []
    x = np.interp(t, t[ok], x[ok])
    span = float(np.percentile(x, 99) - np.percentile(x, 1))
    if span <= 0:
        return src, []
    fs = log.sample_rate_Hz
    xs = _smooth(x, max(1, int(round(opt.smooth_s * fs))))
    rate = np.gradient(xs, t)
    thr = opt.rate_frac * span
    lam = lambda_channel(log)
    found = []
    for sign, kind in ((1, "tip-in"), (-1, "tip-out")):
        runs = _runs(sign * rate > thr)
        merged: list[list[int]] = []
        for a, b in runs:
            if merged and t[a] - t[merged[-1][1] - 1] <= opt.merge_s:
                merged[-1][1] = b
            else:
                merged.append([a, b])
        spans: list[list[int]] = []
        for a, b in merged:
            b = min(b, len(t) - 1)
            # extend to where the signal has (nearly) stopped moving in this direction
            while a > 0 and sign * rate[a - 1] > 0.1 * thr:
                a -= 1
            while b < len(t) - 1 and sign * rate[b + 1] > 0.1 * thr:
                b += 1
            if spans and a <= spans[-1][1]:
                spans[-1][1] = max(b, spans[-1][1])
            else:
                spans.append([a, b])
        for a, b in spans:
            step = x[b] - x[a]
            if sign * step < opt.step_frac * span:
                continue
            tr = {
                "kind": kind, "signal": src, "unit": log.units.get(src, ""),
                "t_start_s": _f(t[a]), "t_end_s": _f(t[b]), "from": _v(x[a]), "to": _v(x[b]),
                "peak_rate_per_s": _v(rate[a:b + 1][np.argmax(sign * rate[a:b + 1])]),
            }
            gap = float(np.max(np.diff(t[a:b + 1]), initial=0.0))
            if gap > 5.0 / fs:  # the "transient" spans a hole in the log: its rate is not measured
                tr["spans_gap_s"] = _f(gap)
            if "engine.map_kPa" in log.channels and src != "engine.map_kPa":
                mp = log.channels["engine.map_kPa"]
                tr["map_from_kPa"], tr["map_to_kPa"] = _v(mp[a]), _v(mp[b])
            if lam:
                lv = log.channels[lam]
                before = lv[(t >= t[a] - 0.5) & (t < t[a])]
                win = (t >= t[a]) & (t <= t[b] + opt.response_s) & np.isfinite(lv)
                if win.any():
                    iw = np.flatnonzero(win)
                    imax, imin = iw[np.argmax(lv[iw])], iw[np.argmin(lv[iw])]
                    tr["lambda"] = {
                        "signal": lam,
                        "before": _v(np.nanmean(before)) if np.isfinite(before).any() else None,
                        "lean_peak": _v(lv[imax]), "lean_peak_t_s": _f(t[imax]),
                        "rich_peak": _v(lv[imin]), "rich_peak_t_s": _f(t[imin]),
                    }
            found.append(tr)
    found.sort(key=lambda d: d["t_start_s"])
    return src, found


def _longest_stay_s(dt: np.ndarray, at: np.ndarray) -> float:
    """The longest time of consecutive samples where ``at`` holds (each sample lasts its ``dt``)."""
    if not at.any():
        return 0.0
    edges = np.diff(np.concatenate(([0], at.astype(np.int8), [0])))
    starts, ends = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]
    c = np.concatenate(([0.0], np.cumsum(dt)))
    return float(np.max(c[ends] - c[starts]))


def lambda_excursions(log: Log, opt: SummaryOptions = SummaryOptions()) -> dict | None:
    lam = lambda_channel(log)
    if lam is None:
        return None
    t, lv = log.time_s, log.channels[lam]
    fin = np.isfinite(lv)
    if not fin.any():
        return None
    out: dict = {"signal": lam, "band": opt.lambda_band}
    i_lean, i_rich = int(np.nanargmax(lv)), int(np.nanargmin(lv))
    out["lean_peak"] = {"lambda": _v(lv[i_lean]), "t_s": _f(t[i_lean])}
    out["rich_peak"] = {"lambda": _v(lv[i_rich]), "t_s": _f(t[i_rich])}
    dt = np.diff(t, append=t[-1])
    # the longest unbroken stay at an extreme value: a long one is a clipped sensor (e.g. a wideband
    # reading its floor during overrun fuel cut-off), not a real peak. (Summed over the log, the short
    # stays of a smooth signal's crests at its logged resolution would add up to seconds too.)
    out["at_min_s"] = _f(_longest_stay_s(dt, lv == lv[i_rich]))
    out["at_max_s"] = _f(_longest_stay_s(dt, lv == lv[i_lean]))
    for side, mask, pick in (("lean", fin & (lv > 1 + opt.lambda_band), np.argmax),
                             ("rich", fin & (lv < 1 - opt.lambda_band), np.argmin)):
        items = []
        for a, b in _runs(mask):
            if t[b - 1] - t[a] + (dt[b - 1] if b - 1 < len(dt) else 0) < opt.min_excursion_s:
                continue
            k = a + int(pick(lv[a:b]))
            items.append({"t_start_s": _f(t[a]), "t_end_s": _f(t[b - 1]), "peak": _v(lv[k]), "peak_t_s": _f(t[k])})
        out[f"{side}_time_s"] = _f(float(dt[mask].sum()))
        out[f"{side}_count"] = len(items)
        items.sort(key=lambda d: -abs(d["peak"] - 1.0))
        out[f"{side}_excursions"] = items[: opt.max_listed]
    return out


def summarize(log: Log, opt: SummaryOptions = SummaryOptions()) -> dict:
    src, transients = find_transients(log, opt)
    return {
        "name": log.name,
        "source": log.source,
        "rows": len(log),
        "t_start_s": _f(log.time_s[0]) if len(log) else None,
        "t_end_s": _f(log.time_s[-1]) if len(log) else None,
        "duration_s": _f(log.duration_s),
        "sample_rate_Hz": _v(log.sample_rate_Hz),
        "gaps": find_gaps(log),
        "channels": channel_ranges(log),
        "left_out": log.rejected,
        "notes": list(log.notes),
        "transient_signal": src,
        "transients": transients,
        "lambda_excursions": lambda_excursions(log, opt),
    }


def format_left_out(name: str, rejected: dict[str, dict[str, int]], notes: list[str] = ()) -> list[str]:
    """Lines that say what the loader left out of a log, per column with counts."""
    lines = []
    rows = [(k, r) for k, r in rejected.items() if r]
    if rows:
        lines.append(f"left out of {name} (cannot be readings; the rest of the log is used):")
        for k, r in rows:
            what = "rows" if k == "time" else "values"
            parts = sorted(r.items(), key=lambda x: -x[1])
            if len(parts) == 1:
                lines.append(f"  {k}: {parts[0][1]} {what} {parts[0][0]}")
            else:
                lines.append(f"  {k}: {sum(r.values())} {what} (" + ", ".join(f"{n} {why}" for why, n in parts) + ")")
        if any("valid range" in why for r in rejected.values() for why in r):
            lines.append("  (a column map's valid_min / valid_max set a channel's valid range, in the bench unit; "
                         "the default is the signal catalogue's; docs/column_map.md)")
    lines += [f"note: {n}" for n in notes]
    return lines


def format_summary(s: dict) -> str:
    td = time_decimals(s["sample_rate_Hz"])
    lines = [f"{s['name']}: {s['rows']} rows, {tnum(s['duration_s'], td)} s "
             f"({tnum(s['t_start_s'], td)} .. {tnum(s['t_end_s'], td)} s), {s['sample_rate_Hz'] or 0:.4g} Hz  [{s['source']}]"]
    lines += format_left_out(s["name"], s.get("left_out", {}), s.get("notes", []))
    if s["gaps"]:
        g = max(s["gaps"], key=lambda d: d["gap_s"])
        lines.append(f"  {len(s['gaps'])} gaps in the time base (> 5 x the median step); longest "
                     f"{tnum(g['gap_s'], td)} s at {tnum(g['t_s'], td)} s")
    w = max((len(k) for k in s["channels"]), default=0)
    for k, c in s["channels"].items():
        u = c["unit"]
        extra = []
        if c["missing"]:
            extra.append(f"{c['missing']} missing")
        if c.get("left_out"):
            extra.append(f"{c['left_out']} left out")
        tail = f"  ({', '.join(extra)})" if extra else ""
        if c["min"] is None:
            lines.append(f"  {k:<{w}}  no valid values{tail}")
            continue
        lines.append(f"  {k:<{w}}  {num(c['min'], u):>9} .. {num(c['max'], u):<9} {u:<4} mean {num(c['mean'], u)}{tail}")
    tr = s["transients"]
    if s["transient_signal"] is None:
        lines.append("transients: none found (the log has no throttle or manifold pressure signal)")
    else:
        lines.append(f"transients on {s['transient_signal']}: {len(tr)}"
                     f" ({sum(d['kind'] == 'tip-in' for d in tr)} tip-ins, {sum(d['kind'] == 'tip-out' for d in tr)} tip-outs)")
    for d in tr:
        lam = d.get("lambda")
        lam_txt = (f"; lambda {num(lam['before'], '-')} -> lean {num(lam['lean_peak'], '-')} @ "
                   f"{tnum(lam['lean_peak_t_s'], td)} s, rich {num(lam['rich_peak'], '-')} @ "
                   f"{tnum(lam['rich_peak_t_s'], td)} s") if lam else ""
        lines.append(f"  {d['kind']:<8} {tnum(d['t_start_s'], td):>9}-{tnum(d['t_end_s'], td):<9} s  "
                     f"{num(d['from'], d['unit'])} -> {num(d['to'], d['unit'])} {d['unit']}{lam_txt}"
                     + (f"  [spans a {tnum(d['spans_gap_s'], td)} s gap in the log]" if d.get("spans_gap_s") else ""))
    ex = s["lambda_excursions"]
    if ex:
        lines.append(f"lambda ({ex['signal']}): lean peak {num(ex['lean_peak']['lambda'], '-')} @ "
                     f"{tnum(ex['lean_peak']['t_s'], td)} s, rich peak {num(ex['rich_peak']['lambda'], '-')} @ "
                     f"{tnum(ex['rich_peak']['t_s'], td)} s; outside 1 +- {ex['band']:g}: lean {ex['lean_count']} runs / "
                     f"{tnum(ex['lean_time_s'], 2)} s, rich {ex['rich_count']} runs / {tnum(ex['rich_time_s'], 2)} s")
        for side, key in (("minimum", "at_min_s"), ("maximum", "at_max_s")):
            if ex[key] and ex[key] >= 1.0:
                lines.append(f"  note: lambda sits at its {side} for {tnum(ex[key], 2)} s: probably a clipped sensor reading")
    return "\n".join(lines)


# ---------------------------------------------------------------- compare


def _span(log: Log) -> str:
    td = time_decimals(log.sample_rate_Hz)
    return f"{tnum(log.time_s[0], td)} .. {tnum(log.time_s[-1], td)} s"


def compare_logs(a: Log, b: Log) -> dict:
    """Differences B - A of the common signals over the common time span (B resampled onto A).

    Two logs without common signals, or whose time spans do not overlap, are a ConfigError."""
    common = [k for k in a.channels if k in b.channels]
    if not common:
        raise ConfigError(f"compare: {a.name} and {b.name} have no signal in common (A: {', '.join(a.channels) or '-'}; "
                          f"B: {', '.join(b.channels) or '-'}); map both logs' columns to the same bench signals "
                          "(--map-a / --map-b, docs/column_map.md)")
    t0, t1 = max(a.time_s[0], b.time_s[0]), min(a.time_s[-1], b.time_s[-1])
    sel = (a.time_s >= t0) & (a.time_s <= t1)
    if not t1 > t0 or sel.sum() < 2:
        how = "touch at one instant" if t1 == t0 else "do not overlap"
        raise ConfigError(f"compare: the time spans of A = {a.name} ({_span(a)}) and B = {b.name} ({_span(b)}) {how}: "
                          "no common time span to compare over; logs on different clocks can both start at 0 s "
                          "with [time] zero = true in their column maps")
    out: dict = {
        "a": a.name, "b": b.name, "a_source": a.source, "b_source": b.source,
        "common_t_start_s": _f(t0), "common_t_end_s": _f(t1),
        "only_in_a": [k for k in a.channels if k not in b.channels],
        "only_in_b": [k for k in b.channels if k not in a.channels],
        "left_out": {"a": a.rejected, "b": b.rejected},
        "notes": {"a": list(a.notes), "b": list(b.notes)},
        "signals": {},
    }
    ta = a.time_s[sel]
    for k in common:
        va = a.channels[k][sel]
        fb = np.isfinite(b.channels[k])
        if fb.sum() < 1:
            continue
        vb = np.interp(ta, b.time_s[fb], b.channels[k][fb])
        d = vb - va
        d = d[np.isfinite(d)]
        if d.size == 0:
            continue
        out["signals"][k] = {
            "unit": a.units.get(k, ""), "samples": int(d.size),
            "rmse": _v(math.sqrt(float(np.mean(d * d)))), "bias": _v(float(np.mean(d))),
            "max_abs": _v(float(np.max(np.abs(d)))),
        }
    if not out["signals"]:
        raise ConfigError(f"compare: no common signal of A = {a.name} and B = {b.name} holds valid values in the common "
                          f"time span {_f(t0)} .. {_f(t1)} s (common: {', '.join(common)})")
    return out


def format_compare(c: dict) -> str:
    lines = [f"compare B = {c['b']} against A = {c['a']} over {tnum(c['common_t_start_s'], 3)} .. "
             f"{tnum(c['common_t_end_s'], 3)} s"]
    for side in ("a", "b"):
        lines += format_left_out(f"{side.upper()} = {c[side]}", c.get("left_out", {}).get(side, {}),
                                 c.get("notes", {}).get(side, []))
    w = max((len(k) for k in c["signals"]), default=6)
    lines.append(f"  {'signal':<{w}}  {'rmse':>10} {'bias (B-A)':>10} {'max |B-A|':>10}  unit")
    for k, s in c["signals"].items():
        u = s["unit"]
        lines.append(f"  {k:<{w}}  {num(s['rmse'], u):>10} {num(s['bias'], u):>10} {num(s['max_abs'], u):>10}  {u}")
    for side in ("only_in_a", "only_in_b"):
        if c[side]:
            lines.append(f"  {side.replace('_', ' ')}: {', '.join(c[side])}")
    return "\n".join(lines)
