"""``bench validate LOG [--map MAP] [--fit] [--train-until S] [--out DIR]``: the engine model's
lambda path driven by a log's inputs, compared with the logged lambda (SPEC 12).

Drives the model with the log's speed, air (speed density from MAP, or the throttle model)
and injected fuel (logged mass flow, or pulse width x injector constant, else the model's
ECU), and compares the simulated lambda at the log's sensor with the logged one: RMSE, bias,
correlation, best lag and per-transient lean/rich peak errors, beside the quasi-stationary
(map-only) baseline. ``--fit`` identifies X, tau, the sensor time constant, the transport
delay and a fuel scale by least squares on the part of the log before ``--train-until``
(default: its first half) and reports the held-out part. The transport delay is plug flow
(``--delay-model plug_flow``, it scales as 1 / exhaust flow) or a constant time
(``--delay-model constant``); the other model is fitted too and its RMSE and AIC reported. A
parameter that ends on a bound, or that the lambda does not depend on, is reported with its
profile-likelihood interval ("at lower bound", "not identifiable") instead of a Jacobian sigma.
Samples where the model meter's reading depends on its measuring range (a saturated meter) are
left out of the fit; declare the range of the meter that made the log with
``--set lambda_meter.lambda_min=...`` (or in the column map).

Which samples are compared is set by the column map's ``[validate]`` table or by
``--set validate.KEY=VALUE`` (lambda_min, lambda_max, warmup_s, holdoff_s, min_speed_rpm, delay_model,
meter_clips, sim_dt_s, profile, ...;
docs/column_map.md). The values the log check left out (text, infinite, invalid-value codes,
outside the signal's valid range) are listed with counts; when no sample is left the error says
how many each rule removed and which option changes it.

Writes into ``--out`` (default ``logs/validate-<log name>/``): metrics.md, metrics.json,
lambda_overlay.png, validate.rrd and, with --fit, fitted.toml (``bench run --params`` reads it).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from bench.cli.review import add_dbc, add_overwrite, check_out, output_folder, write_failed
from bench.config import ConfigError, deep_merge, parse_value, set_dotted
from bench.params import load_params
from bench.review import column_map as cm
from bench.review.logs import default_map, load_log, safe_name
from bench.review.summary import format_left_out
from bench.validate import parse_fit_params, parse_options, run_validation

MARKER = "metrics.json"  # what makes a folder a bench validate output (written last)


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "validate", help="compare the model's lambda with a log's, and fit wall wetting and sensor parameters",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", metavar="RUN_DIR|LOG", help="run folder, .mf4, or .csv (a foreign CSV needs --map)")
    p.add_argument("--map", dest="map", metavar="MAP.toml|NAME",
                   help="column map (shipped name, e.g. megasquirt, or path; default: the format's shipped map, "
                        "or the one a CSV's header matches)")
    add_dbc(p)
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
    p.add_argument("--delay-model", default=None, choices=("plug_flow", "constant"),
                   help="transport from the exhaust port to the sensor: plug_flow (delay ~ 1 / exhaust flow, a sensor "
                        "in the exhaust pipe) or constant (a fixed time, e.g. gas drawn to the meter at constant "
                        "flow); default: the map's [validate] delay_model, else plug_flow")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="bench parameter override, e.g. engine.wall_wetting.tau_s=0.5, or an option of how the log "
                        "is used, validate.KEY (as in a column map's [validate] table), e.g. validate.lambda_min=0.5 "
                        "(repeatable)")
    p.add_argument("--params", action="append", default=[], metavar="FILE.toml", help="bench parameter file (repeatable)")
    p.add_argument("--out", type=Path, help="output folder (default logs/validate-<name>/); must be new or empty")
    add_overwrite(p, "validate", MARKER)
    return p


def main(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from bench.validate.report import write_report  # (matplotlib: not when ``bench --help`` builds every parser)

    t0 = time.perf_counter()
    check_out(args.out, marker=MARKER, overwrite=args.overwrite, command="validate")
    names = parse_fit_params(args.fit_params, args.wall_wetting) if args.fit else ()
    if not args.fit and (args.fit_params or args.wall_wetting != "constant"):
        raise ConfigError("--fit-params and --wall-wetting choose what --fit identifies; add --fit")

    map_arg = args.map if args.map else default_map(Path(args.log), args.dbc)
    m = cm.load(map_arg) if map_arg else None
    opt_source = f"{m.source} [validate]" if m else "<defaults>"
    opt_data = m.validate if m else {}
    parse_options(opt_data, opt_source)  # a bad map is named before any --set
    bench_set, opt_set = split_sets(args.set)
    if opt_set:
        opt_data = deep_merge(opt_data, opt_set)
        opt_source += " + --set"
    opt = parse_options(opt_data, opt_source)
    if args.air:
        opt = replace(opt, air=args.air)
    if args.fuel:
        opt = replace(opt, fuel=args.fuel)
    if args.delay_model:
        opt = replace(opt, delay_model=args.delay_model)
    for f in args.params:
        if Path(f).is_dir():
            raise ConfigError(f"--params {f}: is a folder; give a parameter file (.toml)")
        if not Path(f).is_file():
            raise ConfigError(f"--params {f}: file not found")
        try:
            Path(f).read_bytes().decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ConfigError(f"--params {f}: not a text TOML file (byte {exc.start} is not UTF-8)") from None
    params = load_params(None, bench_set, args.params, base=opt.parameters,
                         base_source=f"{m.source} [validate.parameters]" if m else "")
    long_log = _size(Path(args.log)) > LONG_LOG_BYTES
    if long_log:
        progress(f"reading {args.log} ({_size(Path(args.log)) / 1e6:.0f} MB) ...")
    log = load_log(Path(args.log), args.map, dbc=args.dbc)
    long_log = long_log or len(log) > LONG_LOG_ROWS
    if long_log:
        progress(f"read {len(log)} rows ({log.format or 'bench/CSV'}{', map ' + str(map_arg) if map_arg else ''}) in "
                 f"{time.perf_counter() - t0:.1f} s; simulating{' and fitting' if args.fit else ''} ...")
    v = run_validation(log, params, opt, do_fit=args.fit, fit_names=names, train_until_s=args.train_until,
                       default_fit=not args.fit_params)
    if long_log:
        progress(f"done in {time.perf_counter() - t0:.1f} s; writing the report ...")
    out = output_folder(Path(args.out) if args.out else Path("logs") / f"validate-{safe_name(log.name)}",
                        marker=MARKER, overwrite=args.overwrite, command="validate")
    try:
        files = write_report(v, out, extra={"command": {"map": map_arg, "fit": args.fit,
                                                        "train_until_s": args.train_until, "set": args.set,
                                                        "params": args.params},
                                            "seconds": round(time.perf_counter() - t0, 3)})
    except OSError as exc:
        return write_failed("validate", out, exc)
    print(_summary(v))
    print(f"wrote {out}/: {', '.join(files.values())}")
    return 0


#: a log this big (file bytes, or rows) gets progress lines on stderr
LONG_LOG_BYTES = 20_000_000
LONG_LOG_ROWS = 100_000


def _size(path: Path) -> int:
    try:
        return sum(f.stat().st_size for f in path.iterdir()) if path.is_dir() else path.stat().st_size
    except OSError:
        return 0


def progress(text: str) -> None:
    """A progress line on stderr (stdout keeps the summary)."""
    print(f"bench validate: {text}", file=sys.stderr, flush=True)


def split_sets(items: list[str]) -> tuple[list[str], dict]:
    """``--set`` items: (bench parameter overrides, the ``validate.*`` ones as a [validate] table)."""
    bench_set: list[str] = []
    opt: dict = {}
    for item in items:
        key, eq, text = item.partition("=")
        key = key.strip()
        if not key.startswith("validate."):
            bench_set.append(item)
            continue
        if not eq or key == "validate.":
            raise ConfigError(f"--set {item!r}: expected validate.KEY=VALUE, e.g. validate.lambda_min=0.5")
        set_dotted(opt, key[len("validate."):], parse_value(text.strip()))
    return bench_set, opt


def _summary(v) -> str:
    from bench.validate.report import delay_model_text, param_text  # (matplotlib, as in main)

    inp = v.inputs
    lines = [f"validate {inp.log_name}: air {inp.sources['air']}; fuel {inp.sources['fuel']}"]
    lines += format_left_out(inp.log_name, v.log.rejected, v.log.notes)
    ex = ", ".join(f"{k}: {n}" for k, n in sorted(inp.excluded.items(), key=lambda x: -x[1]) if n)
    if inp.sources["fuel"].startswith("model ECU"):
        lines.append("note: the log has no injector pulse width or fuel flow: the fuel is the model's own ECU metering, "
                     "so this compares the model's ECU and engine with the logged lambda, not the model's lambda path "
                     "driven by the logged fuel")
    lines.append(f"samples not compared: {ex or 'none'} (of {len(inp.t_s)}; metrics.md names the option for each rule)")
    lines.append(f"split at {v.split_s:.2f} s: {int(v.train.sum())} training / {int(v.test.sum())} held-out usable samples")
    if v.fit:
        f = v.fit
        lines.append(f"fit: {f.nfev} evaluations, {f.starts} starts, {f.seconds:.1f} s ({f.status})")
        n_sat = int((f.saturated & v.train).sum()) if f.saturated is not None else 0
        if n_sat:
            lines.append(f"  left out of the fit: {n_sat} training samples where the model meter saturated (range "
                         f"{f.params.meter_min:g} .. {f.params.meter_max:g}; metrics.md says how to declare the log's)")
        for n in f.names:
            lines.append(f"  {n:18s} {param_text(f, n)}")
        dm = delay_model_text(f)
        if dm:
            lines.append(dm)
    lines.append(f"{'':10s}{'RMSE train':>12s}{'RMSE held-out':>15s}{'bias':>9s}{'corr':>7s}{'lag s':>7s}")
    for name in ("model", "baseline"):
        tr, te = v.metrics[name]["train"], v.metrics[name]["test"]

        def f4(x):
            return "–" if x is None else f"{x:.4f}"
        lines.append(f"{name:10s}{f4(tr['rmse']):>12s}{f4(te['rmse']):>15s}{f4(te['bias']):>9s}"
                     f"{'–' if te['correlation'] is None else format(te['correlation'], '.3f'):>7s}"
                     f"{'–' if te['best_lag_s'] is None else format(te['best_lag_s'], '.2f'):>7s}")
    ts = v.transient_summary
    def f3(x):
        return "–" if x is None else f"{x:.3f}"
    lines.append(f"transients: {ts['model']['transients']}; mean |peak error| of lambda: model "
                 f"{f3(ts['model']['mean_abs_peak_error'])}, baseline {f3(ts['baseline']['mean_abs_peak_error'])}")
    return "\n".join(lines)
