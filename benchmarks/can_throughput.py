"""CAN throughput between two processes over udp_multicast (SPEC 13: ~8,000 frames/s, no loss).

A sender (this process) paces classic 8-byte frames at ``--rate`` (default 8,000 frames/s,
the frame rate of a fully loaded 1 Mbit/s bus) for ``--duration`` seconds (default 60); a
receiver in a second process counts them. Each payload carries a sequence number and the send
time (µs, mod 2^32), so the receiver reports lost, duplicated and out-of-order frames and the
latency send -> kernel receive time stamp (``msg.timestamp``, SO_TIMESTAMPNS) and send ->
application (``time.time()`` after ``recv``), p50/p99/max, and the datagrams the kernel dropped
on the receiving socket (``SO_RXQ_OVFL`` / ``/proc/net/udp``). Both ends use the bench's own
udp_multicast bus (``bench.can.interfaces.open_bus``: bound and joined on loopback, TTL 0).

    python benchmarks/can_throughput.py --duration 60
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import struct
import subprocess
import sys
import time

import can

from bench.can.interfaces import enlarge_receive_buffer, open_bus, parse_spec
from bench.config import ConfigError

DATA_ID, END_ID = 0x123, 0x7FF
PAYLOAD = struct.Struct("<II")  # sequence, send time in µs mod 2^32


def _now_us() -> int:
    return (time.time_ns() // 1000) & 0xFFFFFFFF


def _pct(xs: list[float], q: float) -> float:
    if not xs:
        return float("nan")
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * (len(xs) - 1) + 0.5))]


def receiver(iface: str) -> int:
    seen: set[int] = set()
    dup = out_of_order = 0
    last = -1
    lat_kernel: list[float] = []
    lat_app: list[float] = []
    with open_bus(iface) as bus:
        rcvbuf = enlarge_receive_buffer(bus)
        print("ready", flush=True)
        idle_since = time.monotonic()
        while True:
            msg = bus.recv(0.5)
            t_app = _now_us()
            if msg is None:
                if time.monotonic() - idle_since > 30:
                    break  # the sender vanished
                continue
            idle_since = time.monotonic()
            if msg.arbitration_id == END_ID:
                break
            if msg.arbitration_id != DATA_ID or len(msg.data) != 8:
                continue
            seq, sent = PAYLOAD.unpack(bytes(msg.data))
            if seq in seen:
                dup += 1
                continue
            seen.add(seq)
            out_of_order += seq < last
            last = max(last, seq)
            lat_kernel.append((((int(msg.timestamp * 1e6) & 0xFFFFFFFF) - sent) & 0xFFFFFFFF))
            lat_app.append(((t_app - sent) & 0xFFFFFFFF))
        kernel_drops = bus.kernel_drops() if hasattr(bus, "kernel_drops") else -1
    res = {"received": len(seen), "duplicates": dup, "out_of_order": out_of_order, "rcvbuf": rcvbuf,
           "kernel_drops": kernel_drops}
    for name, xs in (("kernel", lat_kernel), ("app", lat_app)):
        res.update({f"{name}_p50_us": _pct(xs, 0.5), f"{name}_p99_us": _pct(xs, 0.99), f"{name}_max_us": max(xs or [0])})
    print(json.dumps(res), flush=True)
    return 0


def sender(iface: str, rate: float, duration_s: float) -> int:
    try:
        parse_spec(iface)
    except ConfigError as exc:
        print(f"cannot run: {exc}", file=sys.stderr)
        return 2
    rx = subprocess.Popen([sys.executable, __file__, "--role", "receiver", "--can", iface],
                          stdout=subprocess.PIPE, text=True)
    assert rx.stdout is not None
    if rx.stdout.readline().strip() != "ready":
        print("receiver did not start", file=sys.stderr)
        return 1
    tick_s = 1e-3
    per_tick = rate * tick_s
    sent = errors = 0
    late_ticks = 0
    with open_bus(iface) as bus:
        t0 = time.perf_counter()
        due = t0
        owed = 0.0
        while (now := time.perf_counter()) - t0 < duration_s:
            if now < due:
                time.sleep(max(0.0, due - now - 2e-4))
                continue
            late_ticks += now - due > tick_s
            owed += per_tick
            while owed >= 1.0:
                try:
                    bus.send(can.Message(arbitration_id=DATA_ID, is_extended_id=False, is_fd=False,
                                         data=PAYLOAD.pack(sent & 0xFFFFFFFF, _now_us())))
                    sent += 1
                except (can.CanError, OSError):
                    errors += 1
                owed -= 1.0
            due += tick_s  # monotonic deadlines, never drift
        elapsed = time.perf_counter() - t0
        time.sleep(0.5)  # let the last frames arrive
        for _ in range(5):
            bus.send(can.Message(arbitration_id=END_ID, is_extended_id=False, data=b"\x00" * 8))
            time.sleep(0.05)
    out, _ = rx.communicate(timeout=60)
    res = json.loads(out.strip().splitlines()[-1])
    print(f"machine: {platform.node()} {platform.platform()} {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} CPUs, Python {platform.python_version()}, python-can {can.__version__}")
    print(f"bus: {iface} (classic CAN, 8-byte frames, msgpack over UDP multicast on loopback; "
          f"receiver socket buffer {res['rcvbuf']} bytes)")
    print(f"duration {elapsed:.1f} s, target {rate:.0f} frames/s, achieved {sent / elapsed:.0f} frames/s "
          f"(late 1 ms ticks: {late_ticks}, send errors: {errors})")
    lost = sent - res["received"]
    print(f"sent {sent}, received {res['received']}, lost {lost} ({100 * lost / max(sent, 1):.3f} %), "
          f"duplicates {res['duplicates']}, out of order {res['out_of_order']}, "
          f"dropped by the receiver's kernel socket {res['kernel_drops']}")
    for name, what in (("kernel", "send -> kernel rx time stamp"), ("app", "send -> receiver application")):
        print(f"latency {what}: p50 {res[f'{name}_p50_us']:.0f} us, p99 {res[f'{name}_p99_us']:.0f} us, "
              f"max {res[f'{name}_max_us']:.0f} us")
    return 0 if lost == 0 else 3


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--can", default="udp_multicast:239.74.163.2:43114",
                    help="udp_multicast[:GROUP[:PORT]] (default port 43114, apart from a running bench's 43113)")
    ap.add_argument("--rate", type=float, default=8000.0, help="frames per second")
    ap.add_argument("--duration", type=float, default=60.0, help="seconds")
    ap.add_argument("--role", choices=("sender", "receiver"), default="sender", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.role == "receiver":
        return receiver(a.can)
    return sender(a.can, a.rate, a.duration)


if __name__ == "__main__":
    sys.exit(main())
