"""The ``bench`` entry point. Each subcommand lives in its own module ``bench.cli.<name>``,
which defines ``add_parser(subparsers)`` (returning the sub-parser) and ``main(args) -> int``."""

from __future__ import annotations

import argparse
import atexit
import errno
import importlib
import importlib.util
import os
import re
import sys
import warnings

from bench.claims import release_claims
from bench.config import ConfigError
from bench.version import __version__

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
    "fmu": "bench.cli.fmu",
}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The ``bench`` parser with every subcommand, or with the subcommand ``only`` alone (a command
    line names one: only its module is imported, so ``bench run`` does not pay for the imports of
    ``bench sweep`` or ``bench validate``)."""
    parser = argparse.ArgumentParser(
        prog="bench", description="Engine dyno and TES bench emulator (SAAB B234 after Strandh 2002)."
    )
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
    _plain_descriptions(parser)
    return parser


_REST_ROLE = re.compile(r":[a-z]+:`~?([^`]+)`")  # :class:`Run`, :func:`~bench.x.f`
_REST_LITERAL = re.compile(r"``([^`]+)``")


def plain_text(text: str) -> str:
    """A module docstring as terminal text: reST literals and roles lose their markup
    (``bench can dbc`` -> bench can dbc, :class:`Run` -> Run)."""
    return _REST_LITERAL.sub(r"\1", _REST_ROLE.sub(lambda m: m.group(1).rsplit(".", 1)[-1], text))


def _plain_descriptions(parser: argparse.ArgumentParser) -> None:
    """``--help`` shows the subcommands' docstrings without reST markup, in every sub-parser."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                for attr in ("description", "epilog"):
                    if getattr(sub, attr):
                        setattr(sub, attr, plain_text(getattr(sub, attr)))
                _plain_descriptions(sub)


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
    except BrokenPipeError:
        return _stdout_closed()
    except OSError as exc:
        if exc.errno in (errno.ENOSPC, errno.EIO) and _is_stdout_error(exc):
            return _stdout_full(args.command, exc)
        raise
    finally:  # the command's output folders are free for others now
        release_claims()


# a reader that closed the pipe early (``bench wiring | head -1``) ends the command as SIGPIPE
# ends a Unix tool: quietly, exit 128 + 13
EXIT_BROKEN_PIPE = 141


def _stdout_closed() -> int:
    """Standard output's reader has gone: no traceback, no second error while exiting."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass
    return EXIT_BROKEN_PIPE


def _is_stdout_error(exc: OSError) -> bool:
    """Whether ``exc`` came from writing standard output (the error of a file the command writes is
    the command's own business and says its file name)."""
    return exc.filename is None


def _stdout_full(command: str, exc: OSError) -> int:
    _stdout_closed()
    print(f"bench {command}: error: cannot write to standard output: {exc.strerror}", file=sys.stderr)
    return 1


def _flush_stdout(rc: int) -> int:
    try:
        sys.stdout.flush()
    except BrokenPipeError:
        return _stdout_closed()
    except OSError as exc:
        return _stdout_full(sys.argv[1] if len(sys.argv) > 1 else "", exc)
    return rc


def entry() -> None:
    """The ``bench`` command: ``main``, then a quick exit.

    When a command has finished, its files are closed and its output is flushed; tearing the
    interpreter down (finalizing numba's, pandas's and asammdf's modules) would still take about
    0.3 s of a 1.3 s ``bench run`` (benchmarks/startup.py). So the exit handlers run and the
    process ends without that teardown. An exception still takes the normal way out."""
    rc = _flush_stdout(main())
    try:
        sys.stderr.flush()
    except OSError:
        pass
    atexit._run_exitfuncs()  # what a normal exit runs (logging, Rerun's flush, ...)
    os._exit(rc)


if __name__ == "__main__":
    entry()
