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
from bench.sweep import SweepInterrupted
from bench.sweep.execute import STOP_REQUESTED
from bench.sweep.store import write_failed

KINDS = {"border": "bench.cli.sweep_border", "grid": "bench.cli.sweep_grid"}


def add_execution_options(p: argparse.ArgumentParser) -> None:
    """--jobs, --scheduler, --resume, --overwrite, --out, --quiet: where and how the points run."""
    p.add_argument("--jobs", type=int, default=None, metavar="N",
                   help="worker processes on this machine (default: all cores; 1: in this process)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="run the points on an existing Dask distributed cluster (pip install -e '.[cluster]')")
    p.add_argument("--resume", action="store_true",
                   help="keep the points an interrupted run of the same sweep finished in --out; run the rest")
    p.add_argument("--overwrite", action="store_true",
                   help="--out holds an earlier sweep of this kind: clear it first (else that is an error)")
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


class StopState:
    """Which signal stopped a sweep (:func:`stop_signals`): its exit code is 128 + the signal's
    number (SPEC 15/17: 130 SIGINT, 143 SIGTERM, 129 SIGHUP)."""

    def __init__(self) -> None:
        self.signum: int | None = None

    def exit_code(self, rc: int) -> int:
        """``rc`` (130: the sweep was interrupted) with the signal that interrupted it."""
        return 128 + self.signum if rc == 130 and self.signum is not None else rc


@contextlib.contextmanager
def stop_signals():
    """SIGTERM and SIGHUP stop a sweep as Ctrl-C does (KeyboardInterrupt: every finished point is
    kept, ``--resume`` runs the rest); yields a :class:`StopState` that says which signal it was.
    The handlers before are restored after. (Main thread only.)"""
    state = StopState()
    if threading.current_thread() is not threading.main_thread():
        yield state
        return

    def stop(signum, frame):
        state.signum = int(signum)
        STOP_REQUESTED.set()  # (for when the exception below is dropped: see STOP_REQUESTED)
        raise KeyboardInterrupt

    STOP_REQUESTED.clear()
    old = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    try:
        yield state
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        STOP_REQUESTED.clear()


def main(args: argparse.Namespace) -> int:
    fn = getattr(args, "_sweep_main", None)
    if fn is None:
        args._sweep_parser.print_help()
        return 2

    with stop_signals() as stopped:
        try:
            return stopped.exit_code(int(fn(args) or 0))
        except SweepInterrupted as e:  # (a kind that does not say it itself)
            print(f"bench sweep {args.sweep_kind}: {e.hint(getattr(args, 'out', None))}", file=sys.stderr)
            return stopped.exit_code(130)
        except KeyboardInterrupt:  # (before the first point or after the last: nothing to resume)
            print(f"bench sweep {args.sweep_kind}: interrupted", file=sys.stderr)
            return stopped.exit_code(130)
        except OSError as e:  # a file of the sweep could not be written (a full disk): the finished rows are kept
            return write_failed(f"sweep {args.sweep_kind}", e, getattr(args, "out", None))
