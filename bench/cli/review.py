"""``bench review RUN_DIR|LOG [--map MAP.toml|NAME] [--dbc FILE.dbc] [--list-channels] [--out DIR]``:
a log -> review.html, review.rrd, PNGs, summary.

The log is a bench run folder, an MDF4 file, a CSV (a column map's, chosen by its header when
no --map is given), or an ECU or logger's own format, recognised by its content: Haltech NSP
CSV, ECUMaster CSV, RomRaider CSV, MegaLogViewer MLG/MSL, Link LLG, Emerald LG1/LG2, parquet,
and CAN bus logs (BLF, ASC, MDF4 bus logging) decoded with ``--dbc`` (docs/log-formats.md).
Those formats' channels become bench signals through the format family's shipped column map;
``--map`` overrides it. ``--list-channels`` prints what the file holds, with units, and writes
nothing.

Writes into ``--out`` (default ``logs/review-<name>/``): ``review.html`` (one self-contained page:
interactive plots, the tables, what was left out, the log's metadata), ``review.rrd`` (with the
bench blueprint and the transients as text events), ``overview.png`` (+ ``speed_torque_loop.png``
when the log has speed and torque), ``summary.json``; prints the summary.

Values that cannot be readings (text, infinite, a logger's invalid-value code, outside the
signal's valid range: the column map's valid_min/valid_max, by default the signal catalogue's)
and rows with an unusable or repeated time stamp are left out and listed per column with
counts. An empty or header-only log, a constant or backwards clock, and a binary or wrongly
encoded file are errors (exit 2).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from bench.claims import check_out_path, claim_dir, release_dir
from bench.config import ConfigError
from bench.review.logs import list_channels, load_log, safe_name
from bench.review.summary import format_summary, num, summarize

MARKER = "summary.json"  # what makes a folder a bench review output (written last)


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "review", help="turn a run folder or a foreign log into a Rerun recording, plots and a summary",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", metavar="RUN_DIR|LOG", help="run folder, .mf4, .csv, or an ECU log (docs/log-formats.md)")
    p.add_argument("--map", dest="map", metavar="MAP.toml|NAME",
                   help="column map for a foreign log: shipped name (e.g. megasquirt) or a TOML path "
                        "(default: the format's shipped map, or the one a CSV's header matches)")
    add_dbc(p)
    p.add_argument("--list-channels", action="store_true",
                   help="print the file's channels with their units and ranges, and write nothing")
    p.add_argument("--out", type=Path, help="output folder (default logs/review-<name>/); must be new or empty")
    add_overwrite(p, "review", MARKER)
    return p


def add_dbc(p: argparse.ArgumentParser, option: str = "--dbc", what: str = "a CAN bus log") -> None:
    p.add_argument(option, metavar="FILE.dbc", default=None,
                   help=f"DBC that decodes {what} (BLF, ASC, or an MDF4 with CAN_DataFrame bus logging)")


def check_out(out: Path | None, option: str = "--out", *, marker: str | None = None, overwrite: bool = False,
              command: str = "") -> None:
    """Refuse, before any work, an output path that is a file; with ``marker`` (the file that makes
    a folder an earlier output of ``bench COMMAND``), as ``bench run --out`` does: a folder that is
    not empty unless ``overwrite``, and with it a folder that is not such an output."""
    if out is None:
        return
    out = check_out_path(out, option)  # (a name too long, a dangling link, a folder another process holds)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{option} {out}: exists and is not a folder; give a folder for the output files")
    if marker is None or not out.is_dir() or not any(out.iterdir()):
        return
    if not overwrite:
        raise ConfigError(f"{option} {out}: the folder exists and is not empty; choose another folder, or "
                          f"--overwrite to replace the bench {command} output that is there")
    if not (out / marker).is_file():
        raise ConfigError(f"{option} {out}: --overwrite only replaces an earlier bench {command} output (a folder "
                          f"with {marker}); this folder holds other files")


def output_folder(out: Path, option: str = "--out", *, marker: str | None = None, overwrite: bool = False,
                  command: str = "") -> Path:
    """The output folder, created and claimed for this process (``bench.daq.run_folder.claim_dir``:
    another process asking for it meanwhile gets an error); an earlier output there, with
    ``overwrite``, is cleared first (see :func:`check_out`, checked again once the folder is
    claimed); a place that cannot hold it is a ConfigError."""
    import shutil

    out = Path(out)
    check_out(out, option, marker=marker, overwrite=overwrite, command=command)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"{option} {out}: cannot create the folder: {exc.strerror or exc}") from None
    claim_dir(out, option)
    try:
        check_out(out, option, marker=marker, overwrite=overwrite, command=command)  # (now that no one else writes)
        if marker is not None:  # (not empty only when overwrite and an earlier output)
            for child in out.iterdir():
                shutil.rmtree(child) if child.is_dir() and not child.is_symlink() else child.unlink()
        if not os.access(out, os.W_OK | os.X_OK):
            raise ConfigError(f"{option} {out}: the folder is not writable")
    except BaseException:
        release_dir(out)
        raise
    return out


def add_overwrite(p: argparse.ArgumentParser, command: str, marker: str) -> None:
    p.add_argument("--overwrite", action="store_true",
                   help=f"replace an earlier bench {command} output in the output folder (one with {marker}; "
                        "as bench run --overwrite, another non-empty folder is refused)")


def write_failed(command: str, out: Path | None, exc: OSError) -> int:
    """A file that could not be written (a full disk, a vanished folder): a clear line, exit 1."""
    where = exc.filename or out or ""
    print(f"bench {command}: error: writing {where}: {exc.strerror or exc}", file=sys.stderr)
    return 1


def run_review(log_path: Path, map_arg: str | None, out: Path | None, overwrite: bool = False,
               dbc: str | None = None) -> tuple[Path, dict]:
    # (here, not at the top: Rerun and matplotlib load only when a review is written; bench tes and
    # bench validate import this module for its folder helpers)
    from bench.rerun_sink import write_rrd
    from bench.review.html import review_html
    from bench.review.plots import plot_review

    check_out(out, marker=MARKER, overwrite=overwrite, command="review")
    log = load_log(log_path, map_arg, dbc=dbc)
    out = output_folder(Path(out) if out else Path("logs") / f"review-{safe_name(log.name)}", marker=MARKER,
                        overwrite=overwrite, command="review")
    s = summarize(log)
    events = [(d["t_start_s"], f"{d['kind']} {d['signal']} {d['from']} -> {d['to']} {d['unit']}") for d in s["transients"]]
    write_rrd(out / "review.rrd", log, events={"": events})
    s["files"] = {"rrd": "review.rrd", "plots": [p.name for p in plot_review(log, out, s["transients"])]}
    s["format"], s["metadata"] = log.format, log.metadata
    s["files"]["html"] = review_html(log, s, out / "review.html").name
    (out / "summary.json").write_text(json.dumps(s, indent=2) + "\n", encoding="utf-8")
    return out, s


def main(args: argparse.Namespace) -> int:
    if args.list_channels:
        print(format_channel_list(Path(args.log), args.dbc))
        return 0
    try:
        out, s = run_review(Path(args.log), args.map, args.out, args.overwrite, args.dbc)
    except OSError as exc:
        return write_failed("review", args.out, exc)
    print(format_summary(s))
    files = [s["files"]["html"], s["files"]["rrd"], *s["files"]["plots"], "summary.json"]
    print(f"wrote {out}/: {', '.join(f for f in files if f)}")  # (a file not written is not named)
    return 0


def format_channel_list(path: Path, dbc: str | None = None) -> str:
    """What ``--list-channels`` prints: the format, then one line per channel (name, unit, samples, range)."""

    fmt, rows = list_channels(path, dbc)
    w = max((len(r[0]) for r in rows), default=7)
    lines = [f"{path}: {fmt}, {len(rows)} channels", f"  {'channel':<{w}}  {'unit':<8} {'samples':>8}  range"]
    for name, unit, n, lo, hi in rows:
        rng = f"{num(lo, unit)} .. {num(hi, unit)}" if n else "no values"
        lines.append(f"  {name:<{w}}  {unit or '-':<8} {n:>8}  {rng}")
    return "\n".join(lines)
