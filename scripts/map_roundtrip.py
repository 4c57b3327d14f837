"""The round trip of ``bench map`` ("Done when"): map the bench's engine on its
stationary map's own grid (its speeds x its MAP levels), then run the bench with
``--set engine.map_csv=<produced>`` and compare torque and air flow with the engine's map:

* grid     the bench with the produced map against the bench with the engine's map, both held at
           the speed and throttle of each grid point (the round trip's goal: 1 %);
* between  the same between the grid points: the middle of each edge between neighbouring points
           and each cell's centre (mean speed and throttle of its corners) (goal: 2 %);
* table    (a diagnostic, no goal) the produced map's rows against the engine map's CSV rows at the
           same speed and MAP: this includes how far the engine itself departs from its own CSV
           (the loader resamples each speed onto an even air axis of {n_air} points,
           bench.engine.stationary_map.N_AIR: ~0.15 g/s apart for the shipped map, which brings
           every map point within 0.2 % of the CSV).

Torque errors are relative to max(|reference|, 10 Nm) (near 0 Nm a ratio means nothing), air-flow
errors to the reference. Goal: <= 1 % at the grid points, <= 2 % between them.

Run (the full grid, 240 points; about 3-4 min on one core):

    python scripts/map_roundtrip.py --out logs/map-roundtrip
    python scripts/map_roundtrip.py --speeds-rpm 2000 2500 3000 --maps-kPa 55 63 71   # a sub-grid

It prints the machine, the errors (max / mean) and writes roundtrip.json and roundtrip.csv beside the
mapping's files in --out.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.sweep import mapping as mp  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    from bench.engine.stationary_map import N_AIR

    ap = argparse.ArgumentParser(description=__doc__.format(n_air=N_AIR),
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="logs/map-roundtrip")
    ap.add_argument("--overwrite", action="store_true", help="--out holds an earlier mapping: clear it first")
    ap.add_argument("--speeds-rpm", nargs="*", type=float, default=None, help="default: the engine map's speeds")
    ap.add_argument("--maps-kPa", nargs="*", type=float, default=None, help="default: the engine map's MAP levels")
    ap.add_argument("--set", action="append", default=[], dest="overrides", metavar="KEY=VALUE")
    ap.add_argument("--settle-window-s", type=float, default=2.0)
    ap.add_argument("--average-s", type=float, default=4.0)
    ap.add_argument("--friction", choices=("estimate", "motoring"), default="estimate")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--no-midpoints", action="store_true")
    a = ap.parse_args(argv)
    over = tuple(a.overrides)
    speeds = a.speeds_rpm if a.speeds_rpm is not None else [float(s) for s in mp.engine_speed_range(over)[3]]
    levels = a.maps_kPa if a.maps_kPa is not None else mp.engine_map_levels(over)
    task = mp.MapTask(load="map", overrides=over, friction=a.friction,
                      settle=mp.Settle(window_s=a.settle_window_s, average_s=a.average_s))
    print(f"machine: {platform.node()} {platform.machine()} {platform.processor() or ''} "
          f"{os.cpu_count()} cores, python {platform.python_version()}")
    print(f"mapping {len(speeds)} speeds x {len(levels)} MAP levels; {task.settle.describe()}")
    t0 = time.perf_counter()
    res = mp.map_experiment(task, mp.plan_points(task, speeds, levels), a.out, jobs=a.jobs,
                            overwrite=a.overwrite)
    t1 = time.perf_counter()
    rows = res["rows"]
    failed = [r for r in rows if r["outcome"] != "completed"]
    print(f"mapped in {t1 - t0:.1f} s: {len(rows) - len(failed)} completed, {len(failed)} failed")
    reasons: dict[str, int] = {}
    for r in failed:  # (a reason is "ExceptionType: text": the type once, then the gist)
        kind, _, text = str(r["reason"]).partition(": ")
        why = kind + ": " + ("needs motoring" if "motored" in text else
                             "below the closed throttle" if "below what the closed" in text else
                             "above the open throttle" if "above what the open" in text else text[:80])
        reasons[why] = reasons.get(why, 0) + 1
    for why, n in sorted(reasons.items()):
        print(f"  failed: {n} x {why}")
    for n in res["notes"]:
        print(f"  note: {n}")
    if res["map_csv"] is None:
        print("no map: no round trip")
        return 1
    rt = mp.roundtrip(task, rows, res["map_csv"], midpoints=not a.no_midpoints)
    print(f"compared in {time.perf_counter() - t1:.1f} s (reference: {rt['reference_csv']})")
    print(f"{'':8} {'n':>4} {'torque max':>11} {'mean':>8} {'air max':>9} {'mean':>8}  worst torque at")
    for kind, s in rt["summary"].items():
        print(f"{kind:8} {s['n']:4d} {100 * s['torque_err']['max']:10.3f}% {100 * s['torque_err']['mean']:7.3f}% "
              f"{100 * s['air_err']['max']:8.4f}% {100 * s['air_err']['mean']:7.4f}%  {s['torque_err']['worst_at']}")
        if "friction_err" in s:
            print(f"{'':8} friction (motoring) vs the CSV's friction_Nm: max {100 * s['friction_err']['max']:.3f}% "
                  f"mean {100 * s['friction_err']['mean']:.3f}%")
    out = Path(a.out)
    (out / "roundtrip.json").write_text(json.dumps(rt, indent=1), encoding="utf-8")
    mp.write_results(out / "roundtrip.csv", rt["points"])
    goal = {"grid": 0.01, "between": 0.02}
    ok = all(s[q]["max"] <= goal[k] for k, s in rt["summary"].items() if k in goal for q in ("torque_err", "air_err"))
    print("goal (grid 1 %, between 2 %):", "met" if ok else "NOT met")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
