"""``bench xcp a2l [EXPERIMENT]``: the A2L of the bench's XCP slave (SPEC 23) on stdout or into a file."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from bench.config import ConfigError
from bench.daq.run_folder import atomic_write_text
from bench.loop import _steps_per
from bench.params import load_params
from bench.runner import check_run_options
from bench.xcp.a2l import generate
from bench.xcp.transport import DEFAULT_UDP_PORT
from pathlib import Path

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
    a.add_argument("--tcp", action="store_true", help="the run has --xcp tcp:PORT (IF_DATA XCP_ON_TCP_IP at --port)")
    a.add_argument("--float32", action="store_true",
                   help="measurements as FLOAT32_IEEE copies (XCP on CAN: a float64 does not fit a CAN ODT)")
    a.add_argument("-o", "--output", default=None, metavar="FILE.a2l", help="write here instead of stdout")
    return p


def main(args: argparse.Namespace) -> int:
    if args.xcp_command != "a2l":
        print("bench xcp: choose an action: a2l", file=sys.stderr)
        return 2
    params = load_params(args.experiment, args.set)
    # the run's own checks of --dt and --rate, and its log task's (the A2L's event channels are them)
    rate, _ = check_run_options(params, speed="fast", dt_s=args.dt, rate_Hz=args.rate, duration_s=None)
    _steps_per(1.0 / rate, args.dt, f"--dt {args.dt!r} with --rate {rate:g} Hz (bench run's log task)")
    params = dataclasses.replace(params, daq=dataclasses.replace(params.daq, rate_Hz=rate))  # (as the run: checked)
    port = args.port if args.port is not None else DEFAULT_UDP_PORT
    if not 1 <= port <= 65535:  # (bench run --xcp udp:0 picks a free port: one no A2L can name)
        raise ConfigError(f"--port {port}: outside 1..65535 (the PORT of the run's --xcp udp:PORT)")
    text = generate(params, dt_s=args.dt, log_rate_Hz=rate, udp_port=port, float32=args.float32,
                    tcp_port=port if args.tcp else None)
    if args.output:
        try:  # (a temp file renamed when whole: a full disk leaves no partial A2L)
            atomic_write_text(Path(args.output), text, encoding="latin-1")
        except OSError as e:
            raise ConfigError(f"-o {args.output}: cannot write the A2L there ({e.strerror or e}); nothing was "
                              "written; give a file path in a writable folder") from None
    else:
        sys.stdout.write(text)
    return 0
