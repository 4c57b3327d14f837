"""``bench can``: the CAN map and a live monitor.

* ``bench can dbc`` prints the path of the shipped DBC; ``bench can dbc --settings EXPERIMENT [--set
  KEY=VALUE ...]`` the setting ids of its ``cmd_set_setting`` frame on that experiment's bench (id,
  key, unit, range).
* ``bench can monitor [--can IFACE] [--can-bitrate B] [--duration S] [--once] [--refresh-Hz F]``
  listens on the bus, decodes every frame through the DBC and prints a plain-text table (latest
  value of each signal, ``n/a`` where the bench sent "not available" (all bits set: it has no
  value, e.g. the lambda of a stalled engine), frame rates, unknown ids, undecodable datagrams
  and kernel drops);
  headless-safe (no curses), Ctrl-C ends it (exit 0; SIGTERM 143, SIGHUP 129, with the final table). ``--can`` takes every form of ``bench run --can``
  (``bench.can.interfaces``; udp_multicast on loopback unless ``@IFACE``).
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from collections import Counter
from typing import Any

from bench.assembly import build_parts, declared_live, settings_read
from bench.can.commands import setting_words
from bench.can.dbc import DBC_PATH, SETTING_NONE, load_dbc
from bench.can.frames import decode_status
from bench.can.interfaces import DEFAULT_MULTICAST_GROUP, enlarge_receive_buffer, open_bus, parse_spec
from bench.config import ConfigError
from bench.loop import install_signal_handlers
from bench.params import load_params


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser("can", help="CAN map (DBC) and live monitor", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="can_command", metavar="SUBCOMMAND")
    d = sub.add_parser("dbc", help="print the path of the shipped DBC")
    d.add_argument("--settings", metavar="EXPERIMENT", default=None,
                   help="print instead the setting ids of cmd_set_setting for that experiment's bench: id, key, "
                        "unit, range (the live settings its parts read, in declared order; also in run.json)")
    d.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="with --settings: a parameter of the configuration (as bench run --set)")
    m = sub.add_parser("monitor", help="decode and show the frames on a bus")
    m.add_argument("--can", default=f"udp_multicast:{DEFAULT_MULTICAST_GROUP}", metavar="INTERFACE[:CHANNEL]",
                   help="bus: INTERFACE:CHANNEL of python-can (socketcan:vcan0, pcan:PCAN_USBBUS1, virtual:bench), "
                        "udp_multicast[:GROUP[:PORT]][@IFACE] (loopback only unless @IFACE), or python-can "
                        "(its own configuration); default %(default)s")
    m.add_argument("--can-bitrate", dest="can_bitrate", default=None, metavar="BIT_PER_S",
                   help="nominal bit rate of a hardware interface, e.g. 500000")
    m.add_argument("--duration", type=float, default=None, help="stop after S seconds (default: until Ctrl-C)")
    m.add_argument("--once", action="store_true", help="listen for --duration (default 1 s), print one table, exit")
    m.add_argument("--refresh-Hz", dest="refresh_Hz", type=float, default=2.0, help="table refresh rate")
    p.set_defaults(_can_parser=p)
    return p


class Monitor:
    """Latest decoded values per frame, frame counts and rates."""

    def __init__(self, dbc: Any = None):
        self._decode = decode_status
        self.dbc = dbc if dbc is not None else load_dbc()
        self.latest: dict[int, dict[str, Any]] = {}
        self.counts: Counter[int] = Counter()
        self.unknown: Counter[int] = Counter()
        self.errors = 0
        self.total = 0

    def add(self, msg: Any) -> None:
        self.total += 1
        try:
            mdef = self.dbc.get_message_by_frame_id(msg.arbitration_id)
        except KeyError:
            self.unknown[msg.arbitration_id] += 1
            return
        try:
            self.latest[mdef.frame_id] = self._decode(msg, self.dbc)  # not available -> NaN
            self.counts[mdef.frame_id] += 1
        except Exception:  # noqa: BLE001 - a bad frame is shown as a count, never a crash
            self.errors += 1

    def table(self, elapsed_s: float, title: str) -> str:
        lines = [f"bench can monitor  {title}  t={elapsed_s:.1f} s  frames={self.total}  "
                 f"undecodable={self.errors}"]
        for fid in sorted(self.latest):
            mdef = self.dbc.get_message_by_frame_id(fid)
            rate = self.counts[fid] / elapsed_s if elapsed_s > 0 else 0.0
            lines.append(f"0x{fid:03X} {mdef.name:<22} n={self.counts[fid]:<7} {rate:8.1f} Hz")
            for s in mdef.signals:
                v = self.latest[fid].get(s.name)
                vs = ("n/a" if v != v else f"{v:.6g}") if isinstance(v, (int, float)) else str(v)  # (NaN != NaN)
                lines.append(f"      {s.name:<34} {vs:>12} {s.unit or ''}")
        for fid, n in sorted(self.unknown.items()):
            lines.append(f"0x{fid:03X} (not in the DBC)           n={n}")
        if not self.total:
            lines.append("(no frames received)")
        return "\n".join(lines)


def _check(duration_s: float | None, refresh_Hz: float) -> None:
    if duration_s is not None and not (math.isfinite(duration_s) and 0 < duration_s <= 86400.0):
        raise ConfigError(f"--duration {duration_s!r}: must be > 0 and at most 86400 s")
    if not (math.isfinite(refresh_Hz) and 0.1 <= refresh_Hz <= 100.0):
        raise ConfigError(f"--refresh-Hz {refresh_Hz!r}: must be 0.1..100 Hz")


def monitor(can_spec: str, duration_s: float | None, once: bool, refresh_Hz: float, out: Any = sys.stdout,
            bitrate: object = None) -> int:
    _check(duration_s, refresh_Hz)
    conf = parse_spec(can_spec, bitrate)  # ConfigError before anything opens
    if once and duration_s is None:
        duration_s = 1.0
    mon = Monitor()
    period = 1.0 / max(refresh_Hz, 0.1)
    clear = "\x1b[H\x1b[2J" if out.isatty() and not once else ""
    t0 = time.monotonic()
    next_print = t0 + period

    stop = threading.Event()
    # SIGINT (Ctrl-C), SIGTERM, SIGHUP end it with its final table, also where the shell started it
    # with SIGINT ignored (a background job of a script inherits that); bench.loop's handlers
    with open_bus(conf) as bus, install_signal_handlers(stop) as sig:
        enlarge_receive_buffer(bus)
        print(f"bench can monitor: listening on {can_spec}", file=sys.stderr, flush=True)
        try:
            while not stop.is_set():
                now = time.monotonic()
                if duration_s is not None and now - t0 >= duration_s:
                    break
                msg = bus.recv(timeout=min(0.05, max(next_print - now, 0.0)))
                if msg is not None:
                    mon.add(msg)
                if not once and time.monotonic() >= next_print:
                    print(clear + mon.table(time.monotonic() - t0, can_spec) + ("" if clear else "\n"), file=out,
                          flush=True)
                    next_print += period
        except KeyboardInterrupt:
            pass
        stats = bus.stats() if hasattr(bus, "stats") else {}
    table = mon.table(time.monotonic() - t0, can_spec)
    if stats:
        table += (f"\n(bus: {stats['datagrams']} datagrams, {stats['undecodable']} undecodable, "
                  f"{stats['kernel_drops']} dropped by the kernel)")
    print(table, file=out, flush=True)
    # Ctrl-C is how a monitor without --duration ends (0); SIGTERM 143, SIGHUP 129 (SPEC 17)
    return 0 if sig.signal in (None, "SIGINT") else int(sig.exit_code)


def print_setting_ids(experiment: str, sets: list[str], out=None) -> int:
    """The ids ``cmd_set_setting`` takes on the bench of ``experiment`` (with ``sets``), one a line."""
    params = load_params(experiment, sets)
    live = settings_read(declared_live(params), build_parts(params))
    out = out or sys.stdout
    print(f"# cmd_set_setting ids of {params.experiment.name} ({len(live)} live settings; {SETTING_NONE}: none)", file=out)
    for i, s in enumerate(live):
        words = setting_words(s)
        what = ", ".join(f"{k} {w!r}" for k, w in enumerate(words)) if words else (s.range or s.kind)
        print(f"{i}\t{s.key}\t{s.unit}\t{what}", file=out)
    return 0


def main(args: argparse.Namespace) -> int:
    if args.can_command == "dbc":
        if args.settings is None:
            print(DBC_PATH)
            return 0
        return print_setting_ids(args.settings, args.sets)
    if args.can_command == "monitor":
        return monitor(args.can, args.duration, args.once, args.refresh_Hz, bitrate=args.can_bitrate)
    args._can_parser.print_help()
    return 2
