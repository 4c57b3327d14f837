"""``bench tes report RUN_DIR``: the TES bag report (table like Tables 6.1/6.2, provenance, PNGs)."""

from __future__ import annotations

import argparse


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("tes", help="TES bag tools", description="Transient Emission Sampling tools.")
    sub = p.add_subparsers(dest="tes_command", metavar="TES_COMMAND", required=True)
    r = sub.add_parser("report", help="bag report of a TES run folder (table, provenance, PNG plots)")
    r.add_argument("run_dir", metavar="RUN_DIR", help="run folder holding measurement.csv and bag.json")
    r.add_argument("--out", metavar="DIR", help="folder for the PNG plots (default: RUN_DIR)")
    r.add_argument("--no-plots", action="store_true", help="print the table only")
    return p


def main(args: argparse.Namespace) -> int:
    from bench.tes_valve.report import report

    if getattr(args, "tes_command", None) != "report":
        raise SystemExit("bench tes: choose a subcommand: report")
    text, files = report(args.run_dir, args.out, plots=not args.no_plots)
    print(text)
    for f in files:
        print(f"wrote {f}")
    return 0
