"""``bench fmu export [-o FILE]``: the engine on its dynamometer as an FMI 2 co-simulation FMU (pythonfmu)."""

from __future__ import annotations

import argparse
import importlib.util
import sys

from bench.config import ConfigError


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("fmu", help="the engine as an FMU for other simulators (bench fmu export)",
                       description="An FMI 2 co-simulation FMU of the engine on the bench's dynamometer: input the "
                                   "throttle set point, outputs catalogue signals (docs/fmu.md).")
    xs = p.add_subparsers(dest="fmu_command", metavar="ACTION")
    e = xs.add_parser("export", help="write the FMU", description="Write the FMU (pythonfmu; runs with the Python "
                                                                  "and bench installed where it is simulated).")
    e.add_argument("-o", "--output", default="BenchEngine.fmu", metavar="FILE.fmu",
                   help="the FMU file (default BenchEngine.fmu), or a folder")
    return p


def main(args: argparse.Namespace) -> int:
    if args.fmu_command != "export":
        print("bench fmu: choose an action: export", file=sys.stderr)
        return 2
    if importlib.util.find_spec("pythonfmu") is None:
        raise ConfigError("bench fmu export: needs pythonfmu; install it with pip install -e '.[fmu]' in the checkout (or 'tes-bench[fmu]')")
    from bench.fmu import export  # (pythonfmu, an optional extra: imported once it is known to be installed)

    print(export(args.output))
    return 0
