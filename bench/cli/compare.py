"""``bench compare A B [--map-a MAP] [--map-b MAP] [--out DIR]``: two runs or logs on one timeline.

Each of A and B is a run folder, an .mf4 file, or a CSV (a foreign CSV with --map-a/--map-b).
Either may also be an ECU log or a CAN bus log (docs/log-formats.md; ``--dbc-a``/``--dbc-b``).
Writes into ``--out`` (default ``logs/compare-<A>-vs-<B>/``): ``compare.html`` (one self-contained
page: the overlaid plots and the table), ``compare.rrd`` (A under ``a/``,
B under ``b/``, overlaid in the same views), ``compare.png`` and ``compare.json``: for each
common signal, after resampling B linearly onto A's time stamps in the common time span,
RMSE, bias = mean(B - A) and max |B - A|.

Values that cannot be readings (text, infinite, a logger's invalid-value code, outside the
signal's valid range) and rows with an unusable or repeated time stamp are left out of A and
B and listed per column with counts. Logs without a common signal or a common time span are
an error (exit 2).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from bench.cli.review import add_dbc, add_overwrite, check_out, output_folder, write_failed
from bench.review.logs import load_log, safe_name
from bench.review.summary import compare_logs, format_compare

MARKER = "compare.json"  # what makes a folder a bench compare output (written last)


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("compare", help="overlay two runs/logs and summarise their differences",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("a", metavar="A", help="run folder, .mf4 or .csv (the reference)")
    p.add_argument("b", metavar="B", help="run folder, .mf4 or .csv (compared against A)")
    p.add_argument("--map-a", metavar="MAP", help="column map for A (shipped name or TOML path)")
    p.add_argument("--map-b", metavar="MAP", help="column map for B (shipped name or TOML path)")
    add_dbc(p, "--dbc-a", "A when it is a CAN bus log")
    add_dbc(p, "--dbc-b", "B when it is a CAN bus log")
    p.add_argument("--out", type=Path, help="output folder (default logs/compare-<A>-vs-<B>/); must be new or empty")
    add_overwrite(p, "compare", MARKER)
    return p


def run_compare(a_path: Path, b_path: Path, map_a=None, map_b=None, out: Path | None = None,
                overwrite: bool = False, dbc_a: str | None = None, dbc_b: str | None = None) -> tuple[Path, dict]:
    # (here, not at the top: Rerun and matplotlib load only when a comparison is written, not when
    # ``bench --help`` builds every subcommand's parser)
    from bench.rerun_sink import write_rrd
    from bench.review.html import compare_html
    from bench.review.plots import plot_compare

    check_out(out, marker=MARKER, overwrite=overwrite, command="compare")
    a, b = load_log(a_path, map_a, "--map-a", dbc=dbc_a), load_log(b_path, map_b, "--map-b", dbc=dbc_b)
    c = compare_logs(a, b)  # no common signal or time span: an error before anything is written
    out = output_folder(Path(out) if out else
                        Path("logs") / f"compare-{safe_name(a.name)[:38]}-vs-{safe_name(b.name)[:38]}",
                        marker=MARKER, overwrite=overwrite, command="compare")
    write_rrd(out / "compare.rrd", {"a": a, "b": b})
    c["files"] = {"rrd": "compare.rrd", "plot": plot_compare(a, b, out).name}
    c["files"]["html"] = compare_html(a, b, c, out / "compare.html").name
    (out / "compare.json").write_text(json.dumps(c, indent=2) + "\n", encoding="utf-8")
    return out, c


def main(args: argparse.Namespace) -> int:
    try:
        out, c = run_compare(Path(args.a), Path(args.b), args.map_a, args.map_b, args.out, args.overwrite,
                             args.dbc_a, args.dbc_b)
    except OSError as exc:
        return write_failed("compare", args.out, exc)
    print(format_compare(c))
    print(f"wrote {out}/: {c['files']['html']}, compare.rrd, {c['files']['plot']}, compare.json")
    return 0
