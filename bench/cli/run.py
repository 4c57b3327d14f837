"""``bench run [EXPERIMENT]``: run an experiment and write a run folder (SPEC 15)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from bench.config import ConfigError
from bench import config
from bench.params import load_params, parse_overrides
from bench.run_config import RunConfig
from bench.run_extension import fmt as _f
from bench.runner import RunFailed, run_experiment
from bench.xcp.seedkey import load_plugin

DEFAULT_EXPERIMENT = "tes_rising"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("run", help="run an experiment (default: the TES rehearsal tes_rising)",
                       description="Run an experiment on the emulated bench and write a run folder.")
    p.add_argument("experiment", nargs="?", default=DEFAULT_EXPERIMENT,
                   help="a shipped experiment's name (see 'bench experiments') or a path to a TOML file")
    p.add_argument("--out", help="run folder (default logs/<UTC time stamp>-<experiment>/)")
    p.add_argument("--speed", default="fast",
                   help="fast (default, deterministic), realtime, or a factor 0.001..1000 such as 2.5")
    p.add_argument("--dt", type=float, default=1e-3, help="physics step in seconds, 1e-6..0.05 (default 0.001)")
    p.add_argument("--rate", type=float, default=None,
                   help="logging rate in Hz, 1/(k*dt) for a whole k (default 20, up to the physics rate)")
    p.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the experiment's)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a parameter or experiment field, e.g. engine.wall_wetting.tau_s=0.5")
    p.add_argument("--params", action="append", default=[], metavar="FILE.toml",
                   help="parameter file(s) merged before --set (e.g. the output of bench validate --fit)")
    p.add_argument("--can", nargs="?", const="python-can", default=None, metavar="INTERFACE[:CHANNEL]",
                   help="publish CAN frames and accept commands: INTERFACE:CHANNEL[,KEY=VALUE] (socketcan:vcan0, "
                        "pcan:PCAN_USBBUS1, vector:0, virtual:bench), udp_multicast[:GROUP[:PORT]][@IFACE] (loopback "
                        "only unless @IFACE); without a value python-can's own configuration")
    p.add_argument("--xcp", default=None, metavar="udp[:PORT]|tcp[:PORT]|can",
                   help="XCP slave for measurement and calibration (pyxcp, CANape, INCA): udp[:PORT] or tcp[:PORT] on "
                        "127.0.0.1 (default port 5555), udp:HOST:PORT, or can on the --can bus; A2L from 'bench xcp a2l'")
    p.add_argument("--ak", default=None, metavar="tcp[:PORT]|tcp:HOST:PORT",
                   help="the analyser and the TES sampler over AK telegrams (test-bench automation): tcp[:PORT] on "
                        "127.0.0.1 (default port 7072, 0: any free port), tcp:HOST:PORT on another interface (with a "
                        "warning); docs/ak.md")
    p.add_argument("--xcp-key", default=None, metavar="MODULE:OBJECT|hmac:SECRET",
                   help="lock calibration behind seed & key (GET_SEED/UNLOCK): a plug-in object with "
                        "key(resource, seed) -> bytes, or hmac:SECRET for the shipped HMAC-SHA256 algorithm")
    p.add_argument("--xcp-allow-remote", action="store_true",
                   help="allow --xcp udp:HOST:PORT on an address other than loopback (other hosts can then connect; "
                        "a warning says so)")
    p.add_argument("--can-key", default=None, metavar="FILE",
                   help="authenticate CAN commands (SecOC-style MAC with a freshness counter) with the key in FILE "
                        "(16..64 bytes, hex or raw; readable by its owner only); frames without a valid MAC are "
                        "counted and ignored")
    p.add_argument("--catch-up", default="burst", choices=("burst", "skip"),
                   help="a real-time loop that fell behind: burst (default) runs the late steps back to back until "
                        "it is on time again; skip drops the lost wall time, so simulated time lags from then on")
    p.add_argument("--replay-calibration", default=None, metavar="RUN_DIR",
                   help="apply the calibration changes recorded in RUN_DIR's run.json at their simulated times")
    p.add_argument("--rerun", default="off", metavar="save|off|URL",
                   help="Rerun recording: save (run.rrd in the run folder), a viewer URL, or off (default)")
    p.add_argument("--can-bitrate", type=int, default=None, metavar="BIT/S",
                   help="bus bit rate for hardware interfaces, 1000..1000000 (e.g. 500000)")
    p.add_argument("--overwrite", action="store_true",
                   help="--out names an earlier run folder: replace it (else that is an error); refused while that "
                        "run is still going or when the folder holds files a bench run did not write")
    p.add_argument("--quiet", action="store_true",
                   help="no status line and no summary; errors, warnings and the exit code are as without it")
    p.add_argument("--log-level", default="warning", choices=("debug", "info", "warning", "error"),
                   help="level of the bench.* loggers on stderr (default warning)")
    p.add_argument("--rt-priority", type=int, default=None, metavar="N",
                   help="run the loop at SCHED_FIFO priority N (Linux; needs CAP_SYS_NICE, else a warning)")
    p.add_argument("--cpu", type=int, default=None, metavar="K", help="pin the loop to CPU K")
    p.add_argument("--lock-memory", action="store_true",
                   help="lock the process's memory (mlockall; needs CAP_IPC_LOCK or a memlock limit, else a warning)")
    p.add_argument("--logs", default="logs", help=argparse.SUPPRESS)
    return p


def configure_logging(level: str) -> None:
    """The bench.* loggers on stderr at ``level`` (warnings of Python's warnings module go there too)."""
    import logging

    log = logging.getLogger("bench")
    if not any(getattr(h, "_bench", False) for h in log.handlers):
        h = logging.StreamHandler()
        h.setFormatter(logging.Formatter("bench %(levelname)s %(name)s: %(message)s"))
        h._bench = True  # type: ignore[attr-defined]
        log.addHandler(h)
    log.setLevel(level.upper())
    logging.captureWarnings(False)


def _seed_key(spec: str | None):
    if spec is None:
        return None

    return load_plugin(spec)


def _seconds(s: float) -> str:
    """A wall time to three significant digits (a fast run's 0.004 s is not "0.00 s")."""
    return f"{s:.2f}" if s >= 1.0 else f"{s:.3g}"


def _announce_ak(server) -> None:
    print(f"bench run: AK server on tcp {server.address[0]}:{server.address[1]}", file=sys.stderr, flush=True)


def _announce_xcp(server) -> None:
    where = (f"{server.kind} {server.address[0]}:{server.address[1]}" if server.kind in ("udp", "tcp")
             else "CAN (ids in the DBC)")
    print(f"bench run: XCP slave on {where}", file=sys.stderr, flush=True)


# CLI options that set a parameter of the run: the same parameter given also by --set or a
# parameter file must agree (an explicit value is never silently replaced)
OPTION_PARAMETERS = {"duration": ("--duration", "experiment.duration_s"), "rate": ("--rate", "daq.rate_Hz")}


def check_option_conflicts(args: argparse.Namespace) -> None:
    """ConfigError when an option and --set / --params give one parameter two different values."""
    layers = [(f"--params {f}", config.load_toml(Path(f))) for f in args.params]
    layers.append(("--set", parse_overrides(args.set)))
    for attr, (option, key) in OPTION_PARAMETERS.items():
        value = getattr(args, attr)
        if value is None:
            continue
        for origin, data in layers:
            node: Any = data
            for part in key.split("."):
                node = node.get(part, _ABSENT) if isinstance(node, dict) else _ABSENT
            if node is not _ABSENT and not (isinstance(node, (int, float)) and float(node) == float(value)):
                raise ConfigError(f"{option} {value:g} and {origin} {key}={node!r} set the same parameter to different "
                                  f"values; give it once (or the same value in both)")


_ABSENT = object()


def main(args: argparse.Namespace) -> int:
    configure_logging(args.log_level)
    params = load_params(args.experiment, args.set, args.params)
    check_option_conflicts(args)
    config = RunConfig.from_options(
        out=args.out, logs_root=args.logs, speed=args.speed, dt_s=args.dt, rate_Hz=args.rate,
        duration_s=args.duration, can=args.can, rerun=args.rerun, can_bitrate=args.can_bitrate,
        overwrite=args.overwrite, status=not args.quiet, rt_priority=args.rt_priority, cpu=args.cpu,
        lock_memory=args.lock_memory, xcp=args.xcp, xcp_seed_key=_seed_key(args.xcp_key),
        # (the listening addresses are printed with --quiet too: a client needs them, a tcp:0 port above all)
        replay_calibration=args.replay_calibration, on_xcp=_announce_xcp,
        ak=args.ak, on_ak=_announce_ak, xcp_allow_remote=args.xcp_allow_remote,
        can_key=args.can_key, catch_up=args.catch_up)
    try:
        res = run_experiment(params, config)
    except RunFailed as exc:
        print(f"bench run: error: {exc}", file=sys.stderr)
        return 1
    outcome, reason = res.outcome or res.loop.outcome, res.reason if res.outcome else res.loop.reason
    if not args.quiet:
        _print_summary(args, params, res, outcome, reason)
    else:  # --quiet silences the summary, never what a reader of the results must know
        for w in res.warnings:
            print(f"bench run: warning: {w}", file=sys.stderr)
    if outcome == "failed" and reason:
        print(f"bench run: error: {reason}", file=sys.stderr)
    # 0 completed, 1 failed, 128 + the signal's number when a signal stopped it (130 SIGINT, 143 SIGTERM, 129 SIGHUP)
    return res.exit_code


def _print_summary(args: argparse.Namespace, params, res, outcome: str, reason: str | None) -> None:
    s, loop = res.summary, res.loop
    exp = params.experiment
    outcome, reason = res.outcome or loop.outcome, res.reason if res.outcome else loop.reason
    print(f"bench run {exp.name}: {outcome}" + (f" ({reason})" if reason else ""))
    print(f"  simulated {loop.sim_time_s:.2f} s in {_seconds(loop.wall_time_s)} s wall ({loop.speed}), "
          f"{loop.steps} steps of {args.dt * 1e3:g} ms, overruns {loop.overruns}")
    print(f"  lambda excursion: min {_f(s['lambda_min'])}, max {_f(s['lambda_max'])}")
    print(f"  torque: final {_f(s['torque_final_Nm'], '.1f')} Nm, max {_f(s['torque_max_Nm'], '.1f')} Nm; "
          f"speed {_f(s['speed_min_rpm'], '.0f')}-{_f(s['speed_max_rpm'], '.0f')} rpm"
          + ("; ENGINE STALLED" if s["stalled"] else ""))
    for line in res.lines:  # what the run's extensions report (catalyst, drive cycle, TES bag)
        print(line)
    for w in res.warnings:
        print(f"  WARNING: {w}")
    if res.run_dir is not None:
        print(f"  run folder: {res.run_dir}")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main(add_parser(argparse.ArgumentParser().add_subparsers()).parse_args()))
