"""Appendix F's Table 4 (the hybrid paper: US06, fuel and emissions per topology and tau_ice) beside
the bench's, value by value with the ratio bench / paper.

    .venv/bin/python scripts/appendix_f_table4.py                       # series + parallel, tau 2 and 10 s
    .venv/bin/python scripts/appendix_f_table4.py --tailpipe            # emissions after the bench's TWC
    .venv/bin/python scripts/appendix_f_table4.py --duration 60 --tau 10  # a short check (no per-km figures)

Runs the shipped experiments ``appendix_f_<topology>`` (the paper's Tables 1-3 vehicles; see
docs/thesis-checks.md) with ``hybrid.tau_ice_s`` set, and prints one row per (topology, tau_ice):
fuel in l/100 km (as driven, and SOC-corrected), NOx, CO and HC in g over the cycle, each beside
Table 4's value and the ratio. Emissions are the engine model's (engine-out by default; with
``--tailpipe`` after the bench's TWC model) -- not the paper's method (stationary post-catalyst maps
scaled by the transient pre-catalyst increase, its 4.1.2), so their ratios compare different bases.
The power-split hybrid is not built on the bench: its paper rows are printed without bench values.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import bench
from bench.params import parse_overrides

# Table 4 of appendix F: (fuel l/100 km, NOx g, CO g, HC g) per (hybrid, tau_ice s), US06
PAPER_TABLE_4 = {
    ("series", 2.0): (9.0, 2.8, 9.2, 0.42),
    ("parallel", 2.0): (6.0, 2.5, 4.9, 0.32),
    ("strigear", 2.0): (6.3, 2.4, 5.3, 0.35),
    ("power_split", 2.0): (6.8, 2.8, 4.2, 0.34),
    ("series", 10.0): (9.0, 3.1, 8.6, 0.43),
    ("parallel", 10.0): (6.3, 2.6, 4.9, 0.34),
    ("strigear", 10.0): (6.5, 2.4, 5.7, 0.40),
    ("power_split", 10.0): (7.1, 2.8, 3.2, 0.41),
}
BUILT = ("series", "parallel", "strigear")  # the topologies the bench has (bench.hybrid.model)
COLUMNS = ("fuel_l_per_100km", "nox_g", "co_g", "hc_g")


def run_one(topology: str, tau_s: float, tailpipe: bool, duration_s: float | None, out: Path,
            sets: dict[str, str]) -> dict:
    overrides = {**sets, "hybrid.tau_ice_s": tau_s}
    if tailpipe:
        overrides["catalyst.enabled"] = True
    options = {"overwrite": True, **({"duration_s": duration_s} if duration_s else {})}
    r = bench.run(f"appendix_f_{topology}", overrides=overrides, out=out / f"{topology}_tau{tau_s:g}", **options)
    c = r.info["summary"]["cycle"]
    c["outcome"] = r.outcome
    c["stalled"] = bool(r.summary.get("stalled"))
    return c


def num(value) -> float:
    """A figure of run.json's cycle summary (a per-km figure of a run cut short is NaN, stored as a string or null)."""
    return math.nan if value is None else float(value)


def ratio(a: float, b: float) -> str:
    return f"{a / b:5.2f}" if b and math.isfinite(a) else "  -  "


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tau", type=float, nargs="+", default=[2.0, 10.0], help="tau_ice values, s (Table 4: 2 10)")
    ap.add_argument("--topology", nargs="+", default=list(BUILT), choices=BUILT)
    ap.add_argument("--tailpipe", action="store_true", help="emissions after the bench's TWC (catalyst.enabled)")
    ap.add_argument("--duration", type=float, default=None, help="cut the run short, s (default: the whole US06)")
    ap.add_argument("--out", type=Path, default=Path("logs/appendix_f"))
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a parameter for every run")
    a = ap.parse_args(argv)
    sets = {}
    for item in a.set:  # bench run --set's parsing: KEY=VALUE, the key checked, the value a TOML value
        table = parse_overrides([item])
        key = item.partition("=")[0].strip()
        for part in key.split("."):
            table = table[part]
        sets[key] = table
    rows = []
    for tau in a.tau:
        for topo in ("series", "parallel", "strigear", "power_split"):
            paper = PAPER_TABLE_4.get((topo, tau))
            bench_row = run_one(topo, tau, a.tailpipe, a.duration, a.out, sets) if topo in a.topology else None
            rows.append((topo, tau, paper, bench_row))
    where = "tailpipe (bench TWC)" if a.tailpipe else "engine-out"
    print(f"Appendix F Table 4, US06 -- bench (emissions {where}) / paper / ratio bench:paper")
    head = f"{'hybrid':12s} {'tau':>4s} | " + " | ".join(f"{c:>22s}" for c in ("fuel l/100km", "NOx g", "CO g", "HC g"))
    print(head + " | fuel SOC-corr | SOC end | trace RMS km/h | note")
    for topo, tau, paper, b in rows:
        cells = []
        for i, col in enumerate(COLUMNS):
            pv = paper[i] if paper else math.nan
            bv = num(b[col]) if b else math.nan
            cells.append(f"{bv:7.2f} {pv:6.2f} {ratio(bv, pv)}" if b else f"{'(not built)':>11s} {pv:6.2f} {'':5s}")
        note = ("ICE STALLED: figures not valid" if b["stalled"] else b["outcome"]) if b else ""
        extra = (f" | {num(b['fuel_soc_corrected_l_per_100km']):13.2f} | {num(b['soc_end']):7.3f} | "
                 f"{num(b['trace_rms_kmh']):14.2f} | {note}" if b else " |")
        print(f"{topo:12s} {tau:4g} | " + " | ".join(f"{c:>22s}" for c in cells) + extra)
    for tau in a.tau:
        got = {t: b for t, tt, _, b in rows if tt == tau and b}
        if "series" in got and "parallel" in got:
            s, p = num(got["series"]["fuel_l_per_100km"]), num(got["parallel"]["fuel_l_per_100km"])
            ps, pp = PAPER_TABLE_4[("series", tau)][0], PAPER_TABLE_4[("parallel", tau)][0]
            sc = (num(got["parallel"]["fuel_soc_corrected_l_per_100km"])
                  / num(got["series"]["fuel_soc_corrected_l_per_100km"]))
            print(f"tau {tau:g} s: parallel / series fuel = {p / s:.3f} (SOC-corrected {sc:.3f}; paper {pp / ps:.2f})"
                  + ("; a run stalled" if got["series"]["stalled"] or got["parallel"]["stalled"] else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
