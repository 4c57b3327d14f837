"""Acceleration enrichment of a real ECU, measured from Megasquirt logs (for table_6_1/table_6_2).

The logs are a Megasquirt-II on a VW PL/9A 16-valve, naturally aspirated, port-injected engine
(``../shared/data/msqdev_vw16v``, GPL-3.0, road driving). That is *not* the SAAB B234's ECU, whose
calibration is not public; it is a real, running calibration of the same kind of engine, which
is the best basis available for the size and decay of an acceleration enrichment.

What the script does, per log:

1. The base pulse width. Megasquirt meters speed density: PW = ReqFuel x VE/100 x MAP/100 x
   (corrections) + injector opening time. With the engine warm (coolant ~90 C), the air-density
   and warm-up corrections nearly constant and the AFR target constant (14.0 in these logs), that is
   PW = a x VE x MAP + b. ``a`` and ``b`` are fitted by least squares on the rows where MAP and the
   throttle have been still for +-0.3 s (``b``: the opening time, not fuel). The logged pulse width
   follows the logged VE x MAP one row later (the ECU computes it from the previous sample); the
   lag (0, 1 or 2 rows) is the one that fits the rows where MAP moves and no enrichment acts.
2. The enrichment: PW minus the base, where PW exceeds the base of every lag (0-2 rows) by 5 x the
   fit's residual r.m.s. (at least 0.1 ms) on at least two consecutive rows. As the bench's ECU
   model has it (bench/engine/ecu.py: fuel = air / AFs x (1 + enrichment)), the enrichment
   *fraction* is that excess over the fuel part of the base pulse (PW_base - b).
3. Per event: the peak fraction, the peak MAP rise rate (the ECU's own ``mapDOT``) and throttle
   rate (``tpsDOT``) over the event and the 0.1 s before it, the added fuel (the integral of the
   fraction over time), and from those the parameters of the bench's model
   (``[engine.ecu.accel_enrichment]``: fraction = gain x dMAP/dt, held at its peak and decaying
   with tau):

       gain_per_kPa_per_s = peak fraction / peak dMAP/dt
       tau_s              = integral of the fraction dt / peak fraction
                            (the exponential with the same peak and the same added fuel)

4. MAP rises without any enrichment: the fastest of them bound the ECU's trigger threshold from
   below (Megasquirt fires its enrichment only above a TPSdot / MAPdot threshold).

Run: ``python scripts/ae_from_megasquirt.py [LOG ...]`` (default: every log of the folder above
with sub-second time stamps or an evenly sampled space-separated log). It prints each event, the
estimate with its spread (mean, standard deviation, min-max, n) and what the estimate gives at a
given MAP rise rate (``--rate-kPa-s``, default 40: the TES loop's peak, see bench/experiments/
table_6_1.toml).
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "msqdev_vw16v"
DEFAULT_LOGS = ("rtdata-20110624.csv", "rtdata-20110613-1517.ssv")
STILL_S = 0.3  # steady rows: MAP and throttle still over +- this
STILL_MAP_KPA = 1.5  # ... MAP range within the window
STILL_TPS_PCT = 1.0  # ... throttle range within the window
RISE_KPA = 10.0  # a "MAP rise": at least this within RISE_S
RISE_S = 0.5


@dataclass
class Log:
    name: str
    t: np.ndarray
    pw: np.ndarray
    ve: np.ndarray
    map: np.ndarray
    tps: np.ndarray
    mapdot: np.ndarray
    tpsdot: np.ndarray
    rpm: np.ndarray


@dataclass
class Event:
    log: str
    t0: float
    t1: float
    map_before: float
    map_after: float
    rpm: float
    peak_excess_ms: float
    peak_fraction: float
    added_fraction_s: float  # integral of the fraction over time
    peak_mapdot: float
    peak_tpsdot: float

    @property
    def gain(self) -> float:
        return self.peak_fraction / self.peak_mapdot if self.peak_mapdot > 0 else math.nan

    @property
    def tau_s(self) -> float:
        return self.added_fraction_s / self.peak_fraction


def read_log(path: Path) -> Log:
    import pandas as pd

    if path.suffix == ".ssv":  # space separated, integer seconds only: rows spread evenly within each second
        d = pd.read_csv(path, sep=r"\s+")
        sec = d["seconds"].to_numpy(float)
        t = np.empty_like(sec)
        for s in np.unique(sec):
            idx = np.flatnonzero(sec == s)
            t[idx] = s + np.arange(idx.size) / idx.size
        t -= t[0]
    else:
        d = pd.read_csv(path)
        t = d["localtime"].to_numpy(float) - float(d["localtime"].iloc[0])
    col = lambda k: d[k].to_numpy(float)  # noqa: E731
    return Log(path.name, t, col("pulseWidth1"), col("veCurr1"), col("map"), col("tps"), col("mapDOT"),
               col("tpsDOT"), col("rpm"))


def _window_range(x: np.ndarray, t: np.ndarray, half_s: float) -> np.ndarray:
    lo = np.searchsorted(t, t - half_s)
    hi = np.searchsorted(t, t + half_s, side="right")
    return np.array([np.ptp(x[a:b]) for a, b in zip(lo, hi)])


def base_model(log: Log) -> tuple[float, float, int, float]:
    """(a, b, lag rows, residual r.m.s. ms) of PW = a VE MAP + b on the steady rows."""
    x = log.ve * log.map
    still = ((_window_range(log.map, log.t, STILL_S) < STILL_MAP_KPA)
             & (_window_range(log.tps, log.t, STILL_S) < STILL_TPS_PCT) & (log.pw > 0.5))
    a_fit = np.c_[x[still], np.ones(still.sum())]
    (a, b), *_ = np.linalg.lstsq(a_fit, log.pw[still], rcond=None)
    rms = float(np.std(log.pw[still] - a_fit @ (a, b)))
    # the lag: on rows where MAP moves (> 1 kPa a row) with the throttle slow (no enrichment fires)
    moving = np.zeros(log.t.size, bool)
    moving[2:] = (np.abs(np.diff(log.map))[1:] > 1.0) & (np.abs(log.tpsdot[2:]) < 50.0)
    best = min((0, 1, 2), key=lambda lag: np.median(np.abs(log.pw[moving] - (a * np.roll(x, lag)[moving] + b))))
    return float(a), float(b), best, rms


def events(log: Log, a: float, b: float, lag: int, rms: float) -> tuple[list[Event], np.ndarray]:
    x = np.roll(log.ve * log.map, lag)
    base = a * x + b
    excess = log.pw - base
    excess[:lag] = 0.0
    # detection: the excess over the base of every lag 0-2 rows, so that VE x MAP moving fast (VE
    # crossing table cells, a timing jitter of the log) is not taken for an enrichment
    worst = np.max([a * np.roll(log.ve * log.map, k) + b for k in (0, 1, 2)], axis=0)
    robust = log.pw - worst
    robust[:2] = 0.0
    thr = max(5.0 * rms, 0.1)
    on = robust > thr
    out: list[Event] = []
    i, n = 0, log.t.size
    flagged = np.zeros(n, bool)
    while i < n:
        if not on[i]:
            i += 1
            continue
        j = i
        while j + 1 < n and (on[j + 1] or (j + 2 < n and on[j + 2])):  # one row's gap (a lag artefact) bridged
            j += 1
        if j > i:  # at least two rows
            sl = slice(i, j + 1)
            frac = np.clip(excess[sl], 0.0, None) / np.maximum(base[sl] - b, 1e-6)
            dt = np.gradient(log.t)[sl]
            k0 = np.searchsorted(log.t, log.t[i] - 0.1)
            rates = slice(k0, j + 1)
            k_before = max(i - 2, 0)
            out.append(Event(log.name, float(log.t[i]), float(log.t[j]), float(log.map[k_before]),
                             float(log.map[min(j + 2, n - 1)]), float(log.rpm[i]), float(excess[sl].max()),
                             float(frac.max()), float(np.sum(frac * dt)), float(log.mapdot[rates].max()),
                             float(log.tpsdot[rates].max())))
            flagged[max(0, i - 25):j + 25] = True
        i = j + 1
    return out, flagged


def rises_without(log: Log, flagged: np.ndarray) -> tuple[float, float, int]:
    """Fastest MAP rise rate and throttle rate over MAP rises (>= RISE_KPA within RISE_S) that got no
    enrichment, and how many such rises there were."""
    k = np.searchsorted(log.t, log.t + RISE_S)
    k = np.minimum(k, log.t.size - 1)
    rise = (log.map[k] - log.map) >= RISE_KPA
    idx = np.flatnonzero(rise & ~flagged)
    if idx.size == 0:
        return math.nan, math.nan, 0
    groups = np.split(idx, np.flatnonzero(np.diff(idx) > 5) + 1)
    free = ~flagged
    md = max(float(log.mapdot[g[0]:k[g[-1]] + 1][free[g[0]:k[g[-1]] + 1]].max()) for g in groups)
    td = max(float(log.tpsdot[g[0]:k[g[-1]] + 1][free[g[0]:k[g[-1]] + 1]].max()) for g in groups)
    return md, td, len(groups)


def spread(v: list[float]) -> str:
    a = np.array([x for x in v if math.isfinite(x)])
    if a.size == 0:
        return "-"
    return (f"{a.mean():.3g} (sd {a.std(ddof=1) if a.size > 1 else 0.0:.2g}, min {a.min():.3g}, max {a.max():.3g}, "
            f"n {a.size})")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("logs", nargs="*", type=Path,
                    help=f"Megasquirt logs (default: {', '.join(DEFAULT_LOGS)} in {DATA})")
    ap.add_argument("--rate-kPa-s", type=float, default=40.0, help="MAP rise rate to evaluate the estimate at")
    args = ap.parse_args(argv)
    paths = args.logs or [DATA / n for n in DEFAULT_LOGS]
    missing = [p for p in paths if not p.is_file()]
    if missing:
        print(f"not found: {', '.join(map(str, missing))} (the shared data folder ../shared/data/msqdev_vw16v)",
              file=sys.stderr)
        return 2
    print("Megasquirt-II, VW PL/9A 16 V NA port injection (not the SAAB B234's ECU)\n")
    all_ev: list[Event] = []
    for p in paths:
        log = read_log(p)
        a, b, lag, rms = base_model(log)
        ev, flagged = events(log, a, b, lag, rms)
        md, td, n_rise = rises_without(log, flagged)
        print(f"{log.name}: {log.t.size} rows, {log.t[-1]:.0f} s; base PW = {a:.4g} ms x VE x MAP + {b:.3f} ms "
              f"(residual r.m.s. {rms:.3f} ms on the steady rows), PW follows VE x MAP {lag} row(s) later")
        print(f"  {'t [s]':>15} {'MAP [kPa]':>12} {'rpm':>5} {'peak ms':>8} {'peak frac':>9} {'added [s]':>9} "
              f"{'mapDOT':>7} {'tpsDOT':>7} {'gain /kPa/s':>11} {'tau [s]':>7}")
        for e in ev:
            print(f"  {e.t0:7.2f}-{e.t1:7.2f} {e.map_before:5.1f}->{e.map_after:5.1f} {e.rpm:5.0f} "
                  f"{e.peak_excess_ms:8.2f} {e.peak_fraction:9.2f} {e.added_fraction_s:9.3f} "
                  f"{e.peak_mapdot:7.0f} {e.peak_tpsdot:7.0f} {e.gain:11.2e} {e.tau_s:7.2f}")
        if n_rise:
            print(f"  {n_rise} MAP rises of >= {RISE_KPA:g} kPa in {RISE_S:g} s got no enrichment, the fastest at "
                  f"mapDOT {md:.0f} kPa/s, tpsDOT {td:.0f} %/s: the ECU's threshold lies above those")
        print()
        all_ev += ev
    if not all_ev:
        print("no enrichment events found")
        return 1
    gains = [e.gain for e in all_ev]
    taus = [e.tau_s for e in all_ev]
    print("estimate for [engine.ecu.accel_enrichment] (all events):")
    print(f"  gain_per_kPa_per_s = {spread(gains)}")
    print(f"  tau_s              = {spread(taus)}")
    print(f"  peak fraction      = {spread([e.peak_fraction for e in all_ev])} at mapDOT "
          f"{spread([e.peak_mapdot for e in all_ev])} kPa/s")
    g = np.nanmean(gains)
    print(f"at a MAP rise of {args.rate_kPa_s:g} kPa/s the mean gain gives {100 * g * args.rate_kPa_s:.1f} % more fuel "
          f"(range {100 * np.nanmin(gains) * args.rate_kPa_s:.1f}-{100 * np.nanmax(gains) * args.rate_kPa_s:.1f} %), "
          "if the enrichment is proportional to the rate; this ECU fires none below its threshold")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
