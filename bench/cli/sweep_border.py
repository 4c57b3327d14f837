"""``bench sweep border``: the border frequency of the lambda controller per wall-wetting time
constant (thesis app. E "Finding the border frequency", Fig. 12; SPEC 3 and 19).

For each ``--tau-s`` the sine-load experiment runs at the ``--freq-Hz`` scan; the lowest load
frequency at which the ECU's switching sensor stops its own limit cycle (at most two switches per
load period: locked to the load) is bracketed by the scan and refined by bisection to ``--tol-Hz``
(the definition: ``bench.sweep.border``). Prints the table; writes ``border.csv`` (one row per
tau), ``points.csv`` (every point run), ``border.png`` (lean and rich sectors of the load cycle
over frequency, one panel per tau, like the thesis's Fig. 12) and ``sweep.json`` to ``--out``."""

from __future__ import annotations

import argparse
import csv
import datetime as _dt
import json
import math
import sys
from pathlib import Path
from typing import Any, Mapping, Sequence

from bench.config import ConfigError
import bench.sweep as sweep
from bench.cli.sweep import add_execution_options
from bench.sweep import Point, border, run_points
from bench.sweep.store import RowStore, machine_failures, open_folder
from bench.version import __version__

POINT_COLUMNS = ("point", "set", "tau_s", "frequency_Hz", "stage", "state", "switches", "switches_per_period",
                 "counts", "lean_fraction", "lambda_min", "lambda_max", "lambda_rms_dev", "settle_periods",
                 "simulated_s", "outcome", "reason", "pattern")
BORDER_COLUMNS = ("set", "tau_s", "border_Hz", "bracket_lo_Hz", "bracket_hi_Hz", "tol_Hz", "thesis_Hz", "ratio",
                  "points", "note")


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("border", help="the border frequency of the lambda control per wall-wetting tau (app. E)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--experiment", default="sine_load", metavar="NAME|FILE.toml",
                   help="a sine-load experiment (default: the shipped sine_load, 75 +/- 50 Nm at 2000 rpm)")
    p.add_argument("--tau-s", nargs="+", type=float, default=list(border.DEFAULT_TAUS_S), metavar="S",
                   help="wall-wetting time constants, one parameter set each (default: 1.0 0.5, the thesis's)")
    p.add_argument("--freq-Hz", nargs="+", default=None, metavar="F|LO:HI:N",
                   help="the coarse scan's load frequencies: values, or LO:HI:N for N evenly spaced from LO to HI "
                        f"(default: {' '.join(f'{f:g}' for f in border.DEFAULT_FREQS_HZ)})")
    p.add_argument("--tol-Hz", type=float, default=border.DEFAULT_TOL_HZ, metavar="HZ",
                   help=f"bisect until the bracket is at most this wide (default {border.DEFAULT_TOL_HZ:g} Hz)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a parameter for every set, e.g. engine.ecu.lambda_control.ramp_per_s=0.2")
    p.add_argument("--params", action="append", default=[], metavar="FILE.toml|NAME",
                   help="parameter file(s) merged before --set; a NAME is one shipped in bench/experiments/params "
                        "(thesis_controller: the controller structure of app. E's pseudo code)")
    p.add_argument("--dt", type=float, default=1e-3, metavar="S", help="physics step (default 0.001 s)")
    p.add_argument("--periods", type=int, default=6, metavar="K",
                   help="load periods counted per point after settling (default 6)")
    p.add_argument("--settle-s", type=float, default=10.0, metavar="S",
                   help="simulated seconds (whole load periods, at least 2) before counting (default 10)")
    add_execution_options(p)
    return p


def parse_freqs(items: Sequence[str] | None) -> list[float]:
    if not items:
        return list(border.DEFAULT_FREQS_HZ)
    out: list[float] = []
    for it in items:
        s = str(it).strip()
        if ":" in s:
            parts = s.split(":")
            try:
                if len(parts) != 3:
                    raise ValueError
                lo, hi, n = float(parts[0]), float(parts[1]), int(parts[2])
            except ValueError:
                raise ConfigError(f"--freq-Hz {s}: a range is LO:HI:N (e.g. 0.05:0.5:10)") from None
            if n < 2 or not hi > lo:
                raise ConfigError(f"--freq-Hz {s}: a range needs HI > LO and N >= 2")
            out.extend(lo + (hi - lo) * k / (n - 1) for k in range(n))
        else:
            try:
                out.append(float(s))
            except ValueError:
                raise ConfigError(f"--freq-Hz {s}: not a frequency in Hz (a number, or LO:HI:N)") from None
    return out


def _request(args: argparse.Namespace, freqs: list[float], params_files: list[str]) -> dict[str, Any]:
    return {"kind": "border", "experiment": args.experiment, "tau_s": [float(x) for x in args.tau_s],
            "freq_Hz": sorted(set(freqs)), "tol_Hz": float(args.tol_Hz), "set": list(args.set),
            "params": params_files, "dt_s": float(args.dt), "periods": int(args.periods),
            "settle_s": float(args.settle_s), "bench_version": __version__}


def _same_request(a: Mapping[str, Any], b: Mapping[str, Any]) -> bool:
    keys = set(a) | set(b)
    keys.discard("bench_version")
    return all(a.get(k) == b.get(k) for k in keys)


def _cell(v: Any) -> Any:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ""
    return v


def write_csv(path: Path, columns: Sequence[str], rows: Sequence[Mapping[str, Any]]) -> None:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(columns)
        for r in rows:
            w.writerow([_cell(r.get(c)) for c in columns])


def format_table(results, tol_Hz: float) -> str:
    """The printed table: tau, border, bracket, the thesis's value and bench / thesis."""
    lines = [f"{'tau_s':>6}  {'border_Hz':>9}  {'bracket_Hz':>17}  {'thesis_Hz':>9}  {'ratio':>5}  {'points':>6}  note"]
    for r in results:
        b = f"{r.border_Hz:.4f}" if r.border_Hz is not None else "-"
        lo = f"{r.lo_Hz:.4f}" if r.lo_Hz is not None else "?"
        hi = f"{r.hi_Hz:.4f}" if r.hi_Hz is not None else "?"
        th = f"{r.thesis_Hz:g}" if r.thesis_Hz is not None else "-"
        ra = f"{r.ratio:.2f}" if r.ratio is not None else "-"
        lines.append(f"{r.tau_s:>6g}  {b:>9}  {lo + ' .. ' + hi:>17}  {th:>9}  {ra:>5}  {r.points:>6}  {r.note}")
    return "\n".join(lines)


class _RunPoints:
    """``bench.sweep.run_points`` behind the interface of ``bench.sweep.workers`` (a runner whose
    ``run`` is called once per bisection round), for a build without ``workers``."""

    def __init__(self, task: Any, jobs: int | None, scheduler: str | None) -> None:
        self.task, self.jobs, self.scheduler = task, jobs, scheduler

    def run(self, points: Sequence[Any], *, done: Sequence[Mapping[str, Any]] = (), on_row: Any = None,
            progress: bool = False, label: str = "sweep") -> list[dict[str, Any]]:
        return run_points(self.task, points, jobs=self.jobs, scheduler=self.scheduler, done=done, on_row=on_row,
                          progress=progress)

    def __enter__(self) -> "_RunPoints":
        return self

    def __exit__(self, *exc: Any) -> None:
        return None


def open_workers(task: Any, jobs: int | None, scheduler: str | None) -> Any:
    """Workers kept set up across the scan and every bisection round: ``bench.sweep.workers``
    where the build has it, else :class:`_RunPoints` (a context manager with ``run``)."""
    workers = getattr(sweep, "workers", None)
    if workers is not None:
        return workers(task, jobs=jobs, scheduler=scheduler)
    return _RunPoints(task, jobs, scheduler)


def main(args: argparse.Namespace) -> int:
    freqs = parse_freqs(args.freq_Hz)
    border.check_request([float(x) for x in args.tau_s], freqs, float(args.tol_Hz))
    params_files = [str(border.resolve_params_file(f)) for f in args.params]
    task = border.BorderTask(experiment=args.experiment, overrides=tuple(args.set), params_files=tuple(params_files),
                             dt_s=float(args.dt), settle_s=float(args.settle_s), periods=int(args.periods))
    for tau in args.tau_s:  # bad parameters are one error now, not a failed row per point
        task.check(float(tau), max(freqs))
    exp = task.params(float(args.tau_s[0]), freqs[0]).experiment

    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    out = Path(args.out) if args.out else Path("logs") / f"sweep-border-{stamp}"
    if args.resume and not args.out:
        raise ConfigError("--resume: needs --out DIR, the folder of the interrupted sweep")
    request = _request(args, freqs, params_files)
    req_path = out / "sweep.json"
    if args.resume and req_path.is_file():
        old = json.loads(req_path.read_text(encoding="utf-8")).get("request", {})
        if not _same_request(old, request):
            raise ConfigError(f"--resume: {out} holds a different border sweep ({req_path}); give the same "
                              "options, or another --out")
    open_folder(out, kind="border sweep", marker=req_path.name, resume=args.resume, overwrite=args.overwrite)
    store = RowStore(out)
    done: dict[int, dict[str, Any]] = {int(r["point"]): r for r in store.load()}
    req_path.write_text(json.dumps({"request": request, "results": None}, indent=2), encoding="utf-8")

    def run(points: Sequence[Point]) -> list[dict[str, Any]]:
        mine = []
        for p in points:
            r = done.get(p.index)
            if r is None:
                continue
            if (int(r.get("set", -1)) != p.values["set"] or float(r.get("tau_s", math.nan)) != p.values["tau_s"]
                    or float(r.get("frequency_Hz", math.nan)) != p.values["frequency_Hz"]):
                raise ConfigError(f"--resume: point {p.index} in {store.path} is not the point this sweep asks for; "
                                  "the folder holds another sweep")
            mine.append(r)
        stage = points[0].values["stage"] if points else "scan"
        return runner.run(points, done=mine, on_row=store.append, progress=not args.quiet, label=f"border {stage}")

    try:
        with open_workers(task, args.jobs, args.scheduler) as runner:
            results, rows = border.find_borders(run, [float(x) for x in args.tau_s], freqs, float(args.tol_Hz))
    except ConfigError:  # e.g. no Dask scheduler answered: nothing ran, so nothing is left behind
        store.discard_unstarted(req_path)
        raise
    except KeyboardInterrupt:
        kept = len(store.load())
        print(f"bench sweep border: interrupted; {kept} finished point(s) kept in {store.path}; the same command "
              "with --resume runs the rest", file=sys.stderr)
        return 130
    rows = sorted(rows, key=lambda r: (r["set"], float(r["frequency_Hz"])))
    write_csv(out / "points.csv", POINT_COLUMNS, rows)
    write_csv(out / "border.csv", BORDER_COLUMNS, [r.as_row(float(args.tol_Hz)) for r in results])
    sw = "engine.lambda_path.sensor_switch_lambda"
    title = (f"{args.experiment}: {exp.torque_Nm:g} +/- {exp.amplitude_Nm:g} Nm at {exp.speed_rpm:g} rpm; "
             f"switches of ecu.lambda_sensor over {sw}; " + (" ".join(args.set + [Path(f).name for f in params_files])
                                                              or "default controller"))
    border.plot_fig12(rows, results, out / "border.png", title=title,
                      demand=(exp.torque_Nm, exp.amplitude_Nm))
    req_path.write_text(json.dumps({"request": request, "results": [r.as_row(float(args.tol_Hz)) for r in results],
                                    "definition": border.DEFINITION}, indent=2), encoding="utf-8")
    print(f"border frequency: {args.experiment} ({exp.torque_Nm:g} +/- {exp.amplitude_Nm:g} Nm at "
          f"{exp.speed_rpm:g} rpm): the lowest load frequency without a limit cycle of ecu.lambda_sensor "
          f"(at most 2K + 1 switches over K = {args.periods} load periods); bisected to {args.tol_Hz:g} Hz")
    print(format_table(results, float(args.tol_Hz)))
    print(f"files: {out / 'border.csv'}, {out / 'points.csv'}, {out / 'border.png'}")
    failed = [r for r in rows if r.get("outcome") != "completed"]
    if failed:
        print(f"{len(failed)} point(s) failed (points.csv: outcome, reason):", file=sys.stderr)
        for r in failed[:10]:
            print(f"  tau {float(r['tau_s']):g} s, {float(r['frequency_Hz']):g} Hz: {r.get('reason')}", file=sys.stderr)
        if len(failed) > 10:
            print(f"  ... {len(failed) - 10} more in points.csv", file=sys.stderr)
    return machine_failures("sweep border", rows, out)
