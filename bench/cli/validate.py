"""``bench validate LOG [--map MAP] [--fit] [--train-until S] [--out DIR]``: the engine model's
lambda path driven by a log's inputs, compared with the logged lambda (SPEC 12).

Drives the model with the log's speed, air (speed density from MAP, or the throttle model)
and injected fuel (logged mass flow, or pulse width x injector constant, else the model's
ECU), and compares the simulated lambda at the log's sensor with the logged one: RMSE, bias,
correlation, best lag and per-transient lean/rich peak errors, beside the quasi-stationary
(map-only) baseline. ``--fit`` identifies X, tau, the sensor time constant, the transport
delay and a fuel scale by least squares on the part of the log before ``--train-until``
(default: its first half) and reports the held-out part.

Writes into ``--out`` (default ``logs/validate-<log name>/``): metrics.md, metrics.json,
lambda_overlay.png, validate.rrd and, with --fit, fitted.toml (``bench run --params`` reads it).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from bench.config import ConfigError


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "validate", help="compare the model's lambda with a log's, and fit wall wetting and sensor parameters",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", metavar="RUN_DIR|LOG", help="run folder, .mf4, or .csv (a foreign CSV needs --map)")
    p.add_argument("--map", dest="map", metavar="MAP.toml|NAME", help="column map (shipped name, e.g. megasquirt, or path)")
    p.add_argument("--fit", action="store_true", help="identify the parameters on the training part")
    p.add_argument("--train-until", type=float, default=None, metavar="SECONDS",
                   help="log time that ends the training part (default: the middle of the log)")
    p.add_argument("--fit-params", default=None, metavar="A,B,...",
                   help="parameters to fit (default x,tau_s,sensor_tau_s,transport_delay_s,fuel_scale; "
                        "plus injector_dead_time_ms for pulse-width logs; also dead_time_s, x_per_kPa, tau_map_exponent)")
    p.add_argument("--wall-wetting", default="constant", choices=("constant", "map"),
                   help="constant X and tau, or X and tau as functions of manifold pressure (adds x_per_kPa, tau_map_exponent)")
    p.add_argument("--air", default=None, choices=("auto", "speed_density", "throttle", "logged"),
                   help="air source (default: the map's [validate] air, else auto)")
    p.add_argument("--fuel", default=None, choices=("auto", "logged", "pulse_width", "ecu"),
                   help="fuel source (default: the map's [validate] fuel, else auto)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="bench parameter override, e.g. engine.wall_wetting.tau_s=0.5 (repeatable)")
    p.add_argument("--params", action="append", default=[], metavar="FILE.toml", help="bench parameter file (repeatable)")
    p.add_argument("--out", type=Path, help="output folder (default logs/validate-<name>/)")
    return p


def main(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from bench.params import load_params
    from bench.review import column_map as cm
    from bench.review.logs import load_log, safe_name
    from bench.validate import parse_fit_params, parse_options, run_validation
    from bench.validate.report import write_report

    t0 = time.perf_counter()
    names = parse_fit_params(args.fit_params, args.wall_wetting) if args.fit else ()
    if not args.fit and (args.fit_params or args.wall_wetting != "constant"):
        raise ConfigError("--fit-params and --wall-wetting choose what --fit identifies; add --fit")
    m = cm.load(args.map) if args.map else None
    opt = parse_options(m.validate if m else {}, f"{m.source} [validate]" if m else "<defaults>")
    if args.air:
        opt = replace(opt, air=args.air)
    if args.fuel:
        opt = replace(opt, fuel=args.fuel)
    for f in args.params:
        if not Path(f).is_file():
            raise ConfigError(f"--params {f}: file not found")
    params = load_params(None, args.set, args.params, base=opt.parameters,
                         base_source=f"{m.source} [validate.parameters]" if m else "")
    log = load_log(Path(args.log), args.map)
    v = run_validation(log, params, opt, do_fit=args.fit, fit_names=names, train_until_s=args.train_until,
                       default_fit=not args.fit_params)
    out = Path(args.out) if args.out else Path("logs") / f"validate-{safe_name(log.name)}"
    files = write_report(v, out, extra={"command": {"map": args.map, "fit": args.fit, "train_until_s": args.train_until,
                                                    "set": args.set, "params": args.params},
                                        "seconds": round(time.perf_counter() - t0, 3)})
    print(_summary(v))
    print(f"wrote {out}/: {', '.join(files.values())}")
    return 0


def _summary(v) -> str:
    lines = [f"validate {v.inputs.log_name}: air {v.inputs.sources['air']}; fuel {v.inputs.sources['fuel']}",
             f"split at {v.split_s:.2f} s: {int(v.train.sum())} training / {int(v.test.sum())} held-out usable samples"]
    if v.fit:
        f = v.fit
        lines.append(f"fit: {f.nfev} evaluations, {f.starts} starts, {f.seconds:.1f} s ({f.status})")
        for n in f.names:
            lines.append(f"  {n:18s} {getattr(f.params, n):10.4g} +- {f.sigma[n]:.2g}" + ("  (at bound)" if f.at_bound[n] else ""))
    lines.append(f"{'':10s}{'RMSE train':>12s}{'RMSE held-out':>15s}{'bias':>9s}{'corr':>7s}{'lag s':>7s}")
    for name in ("model", "baseline"):
        tr, te = v.metrics[name]["train"], v.metrics[name]["test"]

        def f4(x):
            return "–" if x is None else f"{x:.4f}"
        lines.append(f"{name:10s}{f4(tr['rmse']):>12s}{f4(te['rmse']):>15s}{f4(te['bias']):>9s}"
                     f"{'–' if te['correlation'] is None else format(te['correlation'], '.3f'):>7s}"
                     f"{'–' if te['best_lag_s'] is None else format(te['best_lag_s'], '.2f'):>7s}")
    ts = v.transient_summary
    lines.append(f"transients: {ts['model']['transients']}; mean |peak error| model "
                 f"{ts['model']['mean_abs_peak_error']}, baseline {ts['baseline']['mean_abs_peak_error']}")
    return "\n".join(lines)
