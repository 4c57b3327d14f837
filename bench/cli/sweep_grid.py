"""``bench sweep grid EXPERIMENT KEY=v1,v2,... [KEY=lo:hi:n ...]``: an experiment over a parameter
grid (or ``--samples N``: a Latin hypercube in the ranges), one run per point, the metrics tabulated
(bench.sweep.grid). Writes, in --out: sweep.parquet and sweep.csv (one row per point: the
parameters, the metrics, outcome and reason), sweep.json (what was asked and how it ended),
rows.jsonl (each point as it finished; --resume reads it), a PNG per metric and, with
--keep-runs, each point's run folder under runs/."""

from __future__ import annotations

import argparse
import json
import sys
from datetime import datetime, timezone
from pathlib import Path

from bench.cli.sweep import add_execution_options
from bench.config import ConfigError
from bench.hybrid.report import SWEEP_METRICS
from bench.runner import check_run_options
from bench.sweep import SweepInterrupted, grid as g, run_points
from bench.sweep.execute import check_scheduler, code_version, resolve_jobs
from bench.sweep.grid import metric_help
from bench.sweep.store import RowStore, machine_failures, open_folder
from bench.version import __version__


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("grid", help="an experiment over a parameter grid or Latin hypercube, metrics tabulated",
                       description=__doc__, epilog=metric_help(), formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("experiment", help="a shipped experiment's name or a TOML file (as bench run)")
    p.add_argument("axes", nargs="*", metavar="KEY=VALUES",
                   help="a swept parameter: KEY=v1,v2,... or KEY=lo:hi:n (n values, ends included); with "
                        "--samples: KEY=lo:hi")
    p.add_argument("--samples", type=int, default=None, metavar="N",
                   help="N points of a Latin hypercube in the axes' ranges instead of the full grid")
    p.add_argument("--seed", type=int, default=None, help="the Latin hypercube's random seed (default 1; only with "
                                                          "--samples)")
    p.add_argument("--metric", action="extend", nargs="+", default=None, metavar="NAME",
                   help="metrics per point (--metric A B or --metric A --metric B; default: the summary "
                        "metrics); see below")
    p.add_argument("--keep-runs", action="store_true",
                   help="keep each point's run folder (measurement.mf4/.csv, run.json) under OUT/runs/")
    p.add_argument("--duration-s", type=float, default=None, metavar="S",
                   help="simulated seconds per point (default: the experiment's duration_s)")
    p.add_argument("--dt", type=float, default=1e-3, metavar="SECONDS", help="physics step (default 0.001 s)")
    p.add_argument("--rate", type=float, default=None, metavar="HZ",
                   help="logging rate of each run: the samples of the signal statistics and RMS metrics "
                        "(default: the experiment's daq.rate_Hz, 20 Hz)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a parameter held fixed for every point (as bench run --set)")
    p.add_argument("--params", action="append", default=[], metavar="FILE", help="a parameter file (as bench run)")
    add_execution_options(p)
    return p


def _stamp() -> str:
    return datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")


def main(args: argparse.Namespace) -> int:
    # everything is checked before any point runs. (Axes written after --metric A B land in the
    # metrics: a metric never holds "=", an axis always does.)
    if args.metric:
        args.axes = [*args.axes, *(m for m in args.metric if "=" in m)]
        args.metric = [m for m in args.metric if "=" not in m] or None
    axes = [g.parse_axis(a) for a in args.axes]
    g.check_axes(axes)
    g.check_axis_values(axes, args.set, args.params)
    if args.seed is not None and args.samples is None:  # (a setting the sweep never reads is an error)
        raise ConfigError(f"--seed {args.seed}: only a Latin hypercube (--samples N) is random; a grid does not "
                          "read it. Give --samples N, or leave out --seed")
    if args.samples is not None:
        args.seed = 1 if args.seed is None else args.seed
        points = g.lhs_points(axes, args.samples, args.seed)
        design = "lhs"
    else:
        points = g.grid_points(axes)
        design = "grid"
    if args.scheduler is not None:
        check_scheduler(args.scheduler)
        jobs = args.jobs
    else:
        jobs = resolve_jobs(args.jobs)
    if args.resume and args.out is None:
        raise ConfigError("--resume: needs --out DIR, the folder of the interrupted sweep")
    out = Path(args.out) if args.out is not None else Path("logs") / f"sweep-grid-{_stamp()}"
    task0 = g.GridTask(args.experiment, (), tuple(args.set), tuple(args.params), args.dt, args.duration_s, args.rate)
    probe, first = g.first_valid(task0, points)  # (a point whose values are out of range is a failed row)
    metrics = (tuple(g.parse_metric(m) for m in args.metric) if args.metric
               else g.default_metrics(first.experiment.kind == "tes"))
    if not args.metric and first.experiment.kind == "cycle":  # a drive cycle's default metrics

        metrics = tuple(g.parse_metric(m) for m in SWEEP_METRICS)
    if len({m.name for m in metrics}) != len(metrics):
        raise ConfigError("--metric: a metric is given twice")
    task = g.GridTask(args.experiment, metrics, tuple(args.set), tuple(args.params), args.dt, args.duration_s,
                      args.rate, runs_dir=str((out / "runs").resolve()) if args.keep_runs else None)

    check_run_options(first, speed="fast", dt_s=args.dt, rate_Hz=args.rate, duration_s=args.duration_s)
    g.check_task(task, probe, g.task_duration_s(task, probe))
    asked = g.asked(args.experiment, axes, metrics, design=design, samples=args.samples,
                    seed=args.seed if design == "lhs" else None, sets=args.set, params_files=args.params,
                    dt_s=args.dt, duration_s=args.duration_s, rate_Hz=args.rate, keep_runs=args.keep_runs)
    meta_path = out / "sweep.json"
    if args.resume and meta_path.is_file():
        before = json.loads(meta_path.read_text(encoding="utf-8")).get("asked") or {}
        # (keep_runs only decides which folders are kept: not part of the question)
        diff = sorted(k for k in set(before) | set(asked) if k != "keep_runs" and before.get(k) != asked.get(k))
        if diff:
            raise ConfigError(f"--resume: {out} holds a sweep asked otherwise ({', '.join(diff)} differ); "
                              "resume with the same command, or use another --out")
    open_folder(out, kind="grid sweep", marker=meta_path.name, resume=args.resume, overwrite=args.overwrite)
    store = RowStore(out)
    done = store.load()
    started = datetime.now(timezone.utc).isoformat()
    meta = {"asked": asked, "command": " ".join(["bench", *sys.argv[1:]]),
            "bench_version": __version__, "code_version": code_version(), "jobs": jobs,
            "scheduler": args.scheduler, "points": len(points), "started_utc": started}

    def write_meta(rows, complete: bool) -> None:
        failed = sum(1 for r in rows if r.get("outcome") != "completed")
        meta.update(complete=complete, finished=len(rows), completed=len(rows) - failed, failed=failed,
                    ended_utc=datetime.now(timezone.utc).isoformat())
        tmp = meta_path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(meta, indent=2, default=str) + "\n", encoding="utf-8")
        tmp.replace(meta_path)

    write_meta(done, complete=False)
    cols = g.columns(axes, metrics)
    try:  # (SIGTERM/SIGHUP stop it like Ctrl-C: bench.cli.sweep.stop_signals)
        rows = run_points(task, points, jobs=jobs, scheduler=args.scheduler, done=done, on_row=store.append,
                          progress=not args.quiet, label="grid")
    except ConfigError:  # e.g. no Dask scheduler answered: nothing ran, so nothing is left behind
        store.discard_unstarted(meta_path)
        raise
    except SweepInterrupted as e:
        g.write_tables(out, e.rows, cols)
        write_meta(e.rows, complete=False)
        print(f"bench sweep grid: {e.hint(out)}", file=sys.stderr)
        return 130
    files = g.write_tables(out, rows, cols)
    pngs = g.plot_metrics(out, rows, axes, metrics, design)
    write_meta(rows, complete=True)
    failed = [r for r in rows if r.get("outcome") != "completed"]
    _print_table(rows, axes, metrics)
    print(f"bench sweep grid {args.experiment}: {len(rows)} points ({design}), {len(rows) - len(failed)} completed, "
          f"{len(failed)} failed; {files['parquet']}, {files['csv']}, {meta_path}, {len(pngs)} PNG{'' if len(pngs) == 1 else 's'} in {out}")
    return machine_failures("sweep grid", rows, out)


def _print_table(rows, axes, metrics, limit: int = 40) -> None:
    shown = [a.key for a in axes] + [m.name for m in metrics][: max(1, 6 - len(axes))]

    def fmt(v):
        if v is None:
            return "-"
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)

    table = [["point", *shown, "outcome"]] + [[str(r["point"]), *(fmt(r.get(c)) for c in shown), r["outcome"]]
                                              for r in rows[:limit]]
    widths = [max(len(row[i]) for row in table) for i in range(len(table[0]))]
    for row, r in zip(table, [None, *rows[:limit]]):
        why = f": {r.get('reason')}" if r is not None and r["outcome"] != "completed" else ""
        print("  ".join(c.rjust(w) for c, w in zip(row, widths)) + why)
    if len(rows) > limit:
        print(f"  ... {len(rows) - limit} more rows in sweep.csv")
    if len(metrics) > len(shown) - len(axes):
        print(f"  (the other {len(metrics) - (len(shown) - len(axes))} metrics are in sweep.csv)")
