"""``bench map``: the engine-mapping experiment (MathWorks' SI engine dynamometer
reference application): stationary points over a speed x load grid, the speed held by the brake,
the throttle fixed (``--throttles-deg``) or found by a throttle search for a brake torque
(``--torques-Nm``) or a manifold pressure (``--maps-kPa``); each point settled by a stated criterion
and averaged (bench/sweep/mapping.py). Writes, in ``--out``:

  map.csv      the stationary map in the schema engine.map_csv loads (--set engine.map_csv=map.csv)
  results.csv  every point: all measured columns, settle time, search, outcome and reason
  map.png      the maps over speed, one line per load
  map.json     what was asked; rows.jsonl the finished points (--resume)

Without a grid: the engine map's own grid (its speeds x its MAP levels).
A point where the engine stalls, that does not settle, or that needs motoring (the eddy-current
brake cannot; --set experiment.speed_control=ideal can) is a failed row, not a failed map.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from bench.cli.sweep import add_execution_options, stop_signals
from bench.config import ConfigError
from bench.sweep import SweepInterrupted, mapping as mp
from bench.sweep.store import machine_failures, write_failed


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("map", help="engine mapping: stationary points over speed x throttle|torque|MAP -> map CSV",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--speeds-rpm", nargs="*", type=float, default=None, metavar="RPM",
                   help="engine speeds (default: the engine map's speeds)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--throttles-deg", nargs="*", type=float, default=None, metavar="DEG",
                   help="fixed throttle angles (within the servo's travel, 7-90 deg)")
    g.add_argument("--torques-Nm", nargs="*", type=float, default=None, metavar="NM",
                   help="brake torques, each reached by a throttle search")
    g.add_argument("--maps-kPa", nargs="*", type=float, default=None, metavar="KPA",
                   help="manifold pressures, each reached by a throttle search (default: the engine map's levels)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                   help="parameter override for every point (repeatable), e.g. engine.wall_wetting.tau_s=0.5")
    p.add_argument("--settle-window-s", type=float, default=2.0, help="settle window W (default 2 s)")
    p.add_argument("--settle-max-s", type=float, default=30.0, help="a point not settled by then fails (30 s)")
    p.add_argument("--average-s", type=float, default=4.0, help="averaging window after settling (4 s)")
    p.add_argument("--torque-tol", type=float, default=0.005, help="settle: torque change, fraction (0.005)")
    p.add_argument("--torque-tol-Nm", type=float, default=0.3, help="settle: torque change floor, Nm (0.3)")
    p.add_argument("--air-tol", type=float, default=0.005, help="settle: air-flow change, fraction (0.005)")
    p.add_argument("--lambda-tol", type=float, default=0.005, help="settle: lambda change (0.005)")
    p.add_argument("--friction", choices=("estimate", "motoring"), default="estimate",
                   help="friction_Nm column: 'motoring' measures it (ignition off on an ideal dyno); "
                        "'estimate' leaves it out (the loader's Barnes-Moss estimate)")
    p.add_argument("--dt", type=float, default=1e-3, help="simulation step, s (default 0.001)")
    p.add_argument("--no-plot", action="store_true", help="no map.png")
    add_execution_options(p)
    return p


def main(args: argparse.Namespace) -> int:
    settle = mp.Settle(window_s=args.settle_window_s, max_s=args.settle_max_s, average_s=args.average_s,
                       torque_rel=args.torque_tol, torque_abs_Nm=args.torque_tol_Nm, air_rel=args.air_tol,
                       lambda_abs=args.lambda_tol)
    if not (args.dt > 0 and args.dt <= 0.01):
        raise ConfigError(f"--dt {args.dt:g}: the step must be > 0 and at most 0.01 s")
    overrides = tuple(args.overrides)
    if args.throttles_deg is not None:
        load, levels = "throttle", args.throttles_deg
    elif args.torques_Nm is not None:
        load, levels = "torque", args.torques_Nm
    else:
        load, levels = "map", args.maps_kPa
        if levels is None:
            levels = mp.engine_map_levels(overrides)
            if not levels:
                raise ConfigError("the engine map has no map_kPa column to take the load levels from; give "
                                  "--throttles-deg, --torques-Nm or --maps-kPa")
    speeds = args.speeds_rpm if args.speeds_rpm is not None else [float(s) for s in
                                                                  mp.engine_speed_range(overrides)[3]]
    task = mp.MapTask(load=load, overrides=overrides, settle=settle, dt_s=args.dt, friction=args.friction)
    points = mp.plan_points(task, speeds, levels)  # (a bad --set is an error here, not a row per point)
    if args.resume and not args.out:
        raise ConfigError("--resume: needs --out DIR, the folder of the interrupted mapping")
    out = Path(args.out) if args.out else Path("logs") / f"map-{time.strftime('%Y%m%d-%H%M%S')}"
    progress = not args.quiet  # a bar on a terminal, a plain line every 10 s in a log
    t0 = time.perf_counter()
    with stop_signals() as stopped:  # SIGTERM/SIGHUP stop the mapping as Ctrl-C does: finished points are kept
        try:
            res = mp.map_experiment(task, points, out, jobs=args.jobs, scheduler=args.scheduler, resume=args.resume,
                                    overwrite=args.overwrite, progress=progress, plot=not args.no_plot)
        except SweepInterrupted as e:
            print(f"bench map: {e.hint(out)}", file=sys.stderr)
            return stopped.exit_code(130)
        except KeyboardInterrupt:  # (before the first point or after the last: nothing to resume)
            print("bench map: interrupted", file=sys.stderr)
            return stopped.exit_code(130)
        except OSError as e:  # a file of the mapping could not be written (a full disk): the finished rows are kept
            return write_failed("map", e, out)
    rows = res["rows"]
    wall = time.perf_counter() - t0
    key = mp.LOADS[load]
    ok = [r for r in rows if r["outcome"] == "completed"]
    print(f"bench map: {len(ok)} of {len(rows)} points completed in {wall:.1f} s ({settle.describe()})")
    target = key if load == "throttle" else f"target_{key}"  # (the measured torque and MAP have their own columns)
    print(f"{'speed_rpm':>9} {target:>16} {'throttle':>9} {'torque_Nm':>10} {'air_gps':>9} {'fuel_gps':>9} "
          f"{'lambda':>7} {'MAP_kPa':>8} {'NOx_ppm':>8} {'settle_s':>8}  outcome")
    th_key = "throttle_set_deg" if load == "throttle" else "throttle_deg"
    for r in rows:
        if r["outcome"] == "completed":
            tq = r.get("measured_torque_Nm", r.get("torque_Nm"))
            mk = r.get("measured_map_kPa", r.get("map_kPa"))
            print(f"{r['speed_rpm']:9.0f} {r[key]:16.4g} {r[th_key]:9.3f} {tq:10.3f} {r['air_flow_gps']:9.3f} "
                  f"{r['fuel_flow_gps']:9.4f} {r['lambda']:7.4f} {mk:8.2f} {r['nox_ppm']:8.0f} "
                  f"{r['settle_time_s']:8.1f}  completed")
        else:
            print(f"{r['speed_rpm']:9.0f} {r[key]:16.4g} {'':9} {'':10} {'':9} {'':9} {'':7} {'':8} {'':8} {'':8}  "
                  f"failed: {r['reason']}")
    for n in res["notes"]:
        print(f"note: {n}")
    print(f"results: {out / mp.RESULTS_CSV}")
    if machine_failures("map", rows, out):
        return 1
    if res["map_csv"] is None:
        print("no map written (see the notes)", file=sys.stderr)
        return 1
    print(f"map: {res['map_csv']}  (use: --set engine.map_csv={res['map_csv']})")
    if not args.no_plot:
        print(f"plot: {out / mp.MAP_PNG}")
    return 0
