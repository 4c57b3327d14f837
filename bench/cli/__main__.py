"""The ``bench`` entry point. Each subcommand lives in its own module ``bench.cli.<name>``,
which defines ``add_parser(subparsers)`` (returning the sub-parser) and ``main(args) -> int``."""

from __future__ import annotations

import argparse
import atexit
import importlib
import importlib.util
import os
import sys
import warnings

from bench.config import ConfigError

# name -> module; the order is the order of ``bench --help``
SUBCOMMANDS = {
    "run": "bench.cli.run",
    "experiments": "bench.cli.experiments",
    "tes": "bench.cli.tes",
    "can": "bench.cli.can",
    "serve": "bench.cli.serve",
    "review": "bench.cli.review",
    "compare": "bench.cli.compare",
    "validate": "bench.cli.validate",
    "wiring": "bench.cli.wiring",
    "sweep": "bench.cli.sweep",
    "map": "bench.cli.map",
    "xcp": "bench.cli.xcp",
}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The whole parser; with ``only`` (a subcommand's name) just that subcommand's parser is
    added, so ``bench run`` does not import the modules of ``review``, ``sweep`` ... (start-up)."""
    parser = argparse.ArgumentParser(
        prog="bench", description="Engine dyno and TES bench emulator (SAAB B234 after Strandh 2002)."
    )
    from bench import __version__

    parser.add_argument("--version", action="version", version=f"bench {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, modname in SUBCOMMANDS.items():
        if only is not None and name != only:
            continue
        if importlib.util.find_spec(modname) is None:
            continue  # subcommand not built yet
        mod = importlib.import_module(modname)
        p = mod.add_parser(sub)
        p.set_defaults(_main=mod.main)
    return parser


# subcommands parsed with their own parser only (start-up). Not (yet) the others: with only its
# own module imported, a signal to `bench sweep border --jobs 2` / `bench map --jobs 2` while its
# worker processes start left the sweep hanging (tests/test_sweep_hardening.py); not understood yet
LAZY = ("run",)


def _subcommand(argv: list[str]) -> str | None:
    """The subcommand named first in ``argv`` when it is parsed alone (``LAZY``; else None: the
    whole parser parses, so --help, --version and misspelt commands read as they always did)."""
    return argv[0] if argv and argv[0] in LAZY else None


def _one_line_warning(command: str):
    def show(message, category, filename, lineno, file=None, line=None) -> None:
        print(f"bench {command}: warning: {message}", file=sys.stderr if file is None else file)
    return show


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(_subcommand(argv))
    args = parser.parse_args(argv)
    if not getattr(args, "_main", None):
        parser.print_help()
        return 2
    try:
        with warnings.catch_warnings():
            # a warning is one line for the user, as an error is (not Python's file:line and source)
            warnings.showwarning = _one_line_warning(args.command)
            return int(args._main(args) or 0)
    except ConfigError as exc:
        print(f"bench {args.command}: error: {exc}", file=sys.stderr)
        return 2


def entry() -> None:
    """The ``bench`` command: ``main``, then a quick exit.

    When a command has finished, its files are closed and its output is flushed; tearing the
    interpreter down (finalizing numba's, pandas's and asammdf's modules) would still take about
    0.3 s of a 1.3 s ``bench run`` (benchmarks/startup.py). So the exit handlers run and the
    process ends without that teardown. An exception still takes the normal way out."""
    rc = main()
    sys.stdout.flush()
    sys.stderr.flush()
    atexit._run_exitfuncs()  # what a normal exit runs (logging, Rerun's flush, ...)
    os._exit(rc)


if __name__ == "__main__":
    entry()
