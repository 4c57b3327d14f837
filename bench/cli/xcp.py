"""``bench xcp a2l [EXPERIMENT]``: the A2L of the bench's XCP slave (SPEC 23) on stdout or into a file."""

from __future__ import annotations

import argparse
import sys

DEFAULT_EXPERIMENT = "tes_rising"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("xcp", help="XCP measurement and calibration: write the A2L (bench xcp a2l)",
                       description="XCP measurement and calibration of a running bench (bench run --xcp).")
    xs = p.add_subparsers(dest="xcp_command", metavar="ACTION")
    a = xs.add_parser("a2l", help="write the A2L for a bench run --xcp of EXPERIMENT",
                      description="Write the A2L (ASAP2 1.71) of the XCP slave: MEASUREMENT per catalogue signal, "
                                  "CHARACTERISTIC per calibratable parameter, IF_DATA XCP for UDP and CAN.")
    a.add_argument("experiment", nargs="?", default=DEFAULT_EXPERIMENT,
                   help="a shipped experiment's name or a TOML path (its kind decides the TES characteristics)")
    a.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="as for bench run")
    a.add_argument("--dt", type=float, default=1e-3, help="physics step of the run (the fastest event channel)")
    a.add_argument("--rate", type=float, default=None, help="logging rate of the run in Hz (an event channel)")
    a.add_argument("--port", type=int, default=None, help="UDP port of the run's --xcp udp:PORT (default 5555)")
    a.add_argument("--float32", action="store_true",
                   help="measurements as FLOAT32_IEEE copies (XCP on CAN: a float64 does not fit a CAN ODT)")
    a.add_argument("-o", "--output", default=None, metavar="FILE.a2l", help="write here instead of stdout")
    return p


def main(args: argparse.Namespace) -> int:
    if args.xcp_command != "a2l":
        print("bench xcp: choose an action: a2l", file=sys.stderr)
        return 2
    from bench.config import ConfigError
    from bench.params import load_params
    from bench.xcp.a2l import generate
    from bench.xcp.transport import DEFAULT_UDP_PORT

    params = load_params(args.experiment, args.set)
    rate = args.rate if args.rate is not None else params.daq.rate_Hz
    if not (0 < args.dt <= 0.05) or not (0 < rate <= 1.0 / args.dt * (1 + 1e-9)):
        raise ConfigError(f"--dt {args.dt!r} / --rate {rate!r}: as for bench run (0 < dt <= 0.05 s, rate up to 1/dt)")
    text = generate(params, dt_s=args.dt, log_rate_Hz=rate,
                    udp_port=args.port if args.port is not None else DEFAULT_UDP_PORT, float32=args.float32)
    if args.output:
        with open(args.output, "w", encoding="latin-1") as fh:
            fh.write(text)
    else:
        sys.stdout.write(text)
    return 0
