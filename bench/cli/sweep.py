"""``bench sweep border|grid``: many runs over parameter points (SPEC 19). Each kind is its own
module (``bench.cli.sweep_border``, ``bench.cli.sweep_grid``: ``add_parser(sub)``, ``main(args)``);
the execution options every sweep takes are :func:`add_execution_options`."""

from __future__ import annotations

import argparse
import contextlib
import importlib
import importlib.util
import signal
import sys
import threading

KINDS = {"border": "bench.cli.sweep_border", "grid": "bench.cli.sweep_grid"}


def add_execution_options(p: argparse.ArgumentParser) -> None:
    """--jobs, --scheduler, --resume, --out, --quiet: where and how the points run."""
    p.add_argument("--jobs", type=int, default=None, metavar="N",
                   help="worker processes on this machine (default: all cores; 1: in this process)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="run the points on an existing Dask distributed cluster (pip install -e '.[cluster]')")
    p.add_argument("--resume", action="store_true",
                   help="keep the points an interrupted run of the same sweep finished in --out; run the rest")
    p.add_argument("--out", default=None, metavar="DIR", help="the sweep's folder (default: logs/sweep-<kind>-<time>)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("sweep", help="sweep parameters over many runs: border frequency, grids",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    kinds = p.add_subparsers(dest="sweep_kind", metavar="KIND")
    for name, modname in KINDS.items():
        if importlib.util.find_spec(modname) is None:
            continue
        mod = importlib.import_module(modname)
        k = mod.add_parser(kinds)
        k.set_defaults(_sweep_main=mod.main)
    p.set_defaults(_sweep_parser=p)
    return p


@contextlib.contextmanager
def stop_signals():
    """SIGTERM and SIGHUP stop a sweep as Ctrl-C does (KeyboardInterrupt: every finished point is
    kept, ``--resume`` runs the rest); the handlers before are restored after. (Main thread only.)"""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def stop(signum, frame):
        raise KeyboardInterrupt

    old = {s: signal.signal(s, stop) for s in (signal.SIGTERM, signal.SIGHUP)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def main(args: argparse.Namespace) -> int:
    fn = getattr(args, "_sweep_main", None)
    if fn is None:
        args._sweep_parser.print_help()
        return 2
    from bench.sweep import SweepInterrupted

    with stop_signals():
        try:
            return int(fn(args) or 0)
        except SweepInterrupted as e:  # (a kind that does not say it itself)
            print(f"bench sweep {args.sweep_kind}: {e.hint(getattr(args, 'out', None))}", file=sys.stderr)
            return 130
