"""``bench tes report RUN_DIR [--reference thesis]``: the TES bag report (table like Tables 6.1/6.2,
provenance, PNGs and one self-contained HTML page; with ``--reference thesis`` the thesis's table for the run's edge beside it)."""

from __future__ import annotations

import argparse
from bench.cli.review import check_out, write_failed
from bench.config import ConfigError
from bench.review.tes_report import PLOT_FILES, report


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("tes", help="TES bag tools", description="Transient Emission Sampling tools.")
    sub = p.add_subparsers(dest="tes_command", metavar="TES_COMMAND", required=True)
    r = sub.add_parser("report", help="bag report of a TES run folder (table, provenance, PNG plots, an HTML page)")
    r.add_argument("run_dir", metavar="RUN_DIR", help="run folder holding measurement.csv and bag.json")
    r.add_argument("--out", metavar="DIR", help="folder for the PNG plots and tes_report.html (default: RUN_DIR)")
    r.add_argument("--no-plots", action="store_true", help="print the table only (no PNG, no HTML)")
    r.add_argument("--overwrite", action="store_true",
                   help="replace the plots of an earlier report in --out (refused without it; RUN_DIR's own plots are "
                        "drawn again from its data)")
    r.add_argument("--reference", choices=("thesis",),
                   help="set the thesis's table for the run's edge beside it (rising: Table 6.1, falling: 6.2) "
                        "with each transient/stationary ratio, the thesis's, their quotient and whether the "
                        "direction agrees and the ratio is within a factor 1.5")
    return p


def main(args: argparse.Namespace) -> int:
    from pathlib import Path

    if getattr(args, "tes_command", None) != "report":
        raise SystemExit("bench tes: choose a subcommand: report")
    check_out(args.out)
    folder = Path(args.out or args.run_dir)
    # the plots in RUN_DIR are drawn from RUN_DIR's own data: drawing them again loses nothing. In
    # another folder they may be another run's: replaced only when asked (as bench run --out)
    own = folder.resolve() == Path(args.run_dir).resolve()
    earlier = [] if args.no_plots or args.overwrite or own else [f for f in PLOT_FILES if (folder / f).exists()]
    if earlier:
        raise ConfigError(f"{'--out' if args.out else 'RUN_DIR'} {folder}: holds the plots of an earlier report "
                          f"({', '.join(earlier)}); --overwrite replaces them, or give another --out (or --no-plots)")
    try:
        text, files = report(args.run_dir, args.out, plots=not args.no_plots,
                             reference=getattr(args, "reference", None))
    except OSError as exc:  # (the inputs are read and the folder made: writing a plot failed)
        return write_failed("tes", args.out or args.run_dir, exc)
    print(text)
    for f in files:
        print(f"wrote {f}")
    return 0
