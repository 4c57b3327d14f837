"""Flood each input of a real-time run and print what the loop went through (lateness, overruns,
what was dropped).

A ``bench run sine_load --speed realtime`` with ``--can udp_multicast`` (loopback) and ``--xcp
udp`` runs in its own process; after it started, a second process sends one kind of input at
``--rate`` datagrams per second for ``--flood-s`` seconds (paced in 1 ms batches) to 127.0.0.1 /
the loopback group:

* ``none``: nothing (the baseline of this machine);
* ``can_valid``: valid throttle command frames (CRC and alive counter right, python-can's
  udp_multicast wire format): what a runaway client sends;
* ``can_garbage``: random bytes, not CAN frames at all;
* ``xcp``: XCP GET_STATUS packets from a socket that is not the session's master (no master is
  connected: the slave's disconnected path) -- one packet per datagram.

Per kind it prints the run's outcome and reason, the loop's overruns, jitter p99 and max, the
overload state (late spells, longest stall, catch-up), what the flooder sent, and what the CAN
bridge and the XCP slave handled and dropped (run.json). The machine's load average is printed
too: the figures are this machine's, at this load.

    python benchmarks/flood.py                        # every kind, 50k/s for 3 s in a 7 s run
    python benchmarks/flood.py --kinds can_valid --rate 20000 --flood-s 2 --duration 5
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import random
import socket
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

GROUP = "239.74.163.2"
KINDS = ("none", "can_valid", "can_garbage", "xcp")


def _datagrams(kind: str, n: int) -> list[bytes]:
    rng = random.Random(7)
    if kind == "can_garbage":
        return [rng.randbytes(rng.randint(8, 40)) for _ in range(n)]
    if kind == "xcp":
        return [struct.pack("<HHB", 1, k & 0xFFFF, 0xFD) for k in range(n)]  # LEN 1, CTR, GET_STATUS
    from can.interfaces.udp_multicast.utils import pack_message

    from bench.can.commands import CommandSender, ThrottleSetpoint

    snd = CommandSender()
    return [pack_message(snd.message(ThrottleSetpoint(5.0 + (k % 400) * 0.1))) for k in range(n)]


def flooder(kind: str, port: int, rate: float, seconds: float) -> None:
    """Send ``kind`` datagrams at ``rate`` per second for ``seconds`` once a line arrives on stdin
    (after printing "ready": its imports take seconds on a busy machine); prints how many went out."""
    per_ms = max(1, round(rate / 1000))
    pool = _datagrams(kind, 4096)
    print("ready", flush=True)
    sys.stdin.readline()
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    if kind.startswith("can"):
        s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
        s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
        dest = (GROUP, port)
    else:
        s.bind(("127.0.0.1", 0))
        dest = ("127.0.0.1", port)
    s.setblocking(False)
    sent = failed = 0
    t0 = time.perf_counter()
    k = 0
    while True:
        now = time.perf_counter() - t0
        if now >= seconds:
            break
        due = int(now * 1000) + 1
        while k < due * per_ms:
            try:
                s.sendto(pool[k % len(pool)], dest)
                sent += 1
            except OSError:
                failed += 1
            k += 1
        left = due / 1000 - (time.perf_counter() - t0)
        if left > 0:
            time.sleep(left)
    wall = time.perf_counter() - t0
    print(json.dumps({"sent": sent, "send_errors": failed, "wall_s": wall, "rate_per_s": sent / wall}))


def _free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def one(kind: str, args, tmp: Path) -> dict:
    can_port = random.Random(kind).randint(40000, 49999)
    xcp_port = _free_port()
    out = tmp / f"run-{kind}"
    flood = None
    if kind != "none":
        port = xcp_port if kind == "xcp" else can_port
        fl = subprocess.Popen([sys.executable, __file__, "--flooder", kind, str(port), str(args.rate), str(args.flood_s)],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        assert fl.stdout.readline().strip() == "ready"
    cmd = [sys.executable, "-m", "bench.cli", "run", "sine_load", "--speed", "realtime", "--duration",
           str(args.duration), "--can", f"udp_multicast:{GROUP}:{can_port}", "--xcp", f"udp:{xcp_port}", "--out",
           str(out), "--quiet", "--catch-up", args.catch_up]
    bench = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    while not (out / "run.json").is_file() and time.monotonic() - t0 < 120:  # (written when the loop starts)
        time.sleep(0.05)
    time.sleep(args.settle_s)
    if kind != "none":
        fl.stdin.write("go\n")
        fl.stdin.flush()
        flood = json.loads(fl.communicate(timeout=args.flood_s + 60)[0].strip().splitlines()[-1])
    _, err = bench.communicate(timeout=args.duration + 120)
    run = json.loads((out / "run.json").read_text())
    loop = run["loop"]
    can_stats = run["sinks"]["can"]["stats"]
    xcp = run["sinks"]["xcp"]
    return {"kind": kind, "exit": bench.returncode, "outcome": run["outcome"], "reason": run.get("reason"),
            "overruns": loop["overruns"], "steps": loop["steps"], "jitter_p99_ms": loop["jitter_p99_us"] / 1e3,
            "jitter_max_ms": loop["jitter_max_us"] / 1e3, "overload": loop.get("overload", {}), "flood": flood,
            "can": {k: can_stats.get(k) for k in ("datagrams", "undecodable", "polled", "accepted", "rx_dropped",
                                                  "rx_deferred", "rx_dropped_kernel", "watchdog_trips")},
            "xcp": {k: xcp.get(k) for k in ("datagrams_in", "ignored_disconnected", "dropped_budget", "kernel_drops")},
            "stderr_tail": err.strip().splitlines()[-3:]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kinds", nargs="+", default=list(KINDS), choices=KINDS)
    ap.add_argument("--rate", type=float, default=50_000, help="datagrams per second (default 50000)")
    ap.add_argument("--flood-s", type=float, default=3.0, help="seconds of flood (default 3)")
    ap.add_argument("--duration", type=float, default=7.0, help="simulated seconds of each run (default 7)")
    ap.add_argument("--settle-s", type=float, default=1.0, help="seconds after the loop started before the flood")
    ap.add_argument("--catch-up", default="burst", choices=("burst", "skip"))
    ap.add_argument("--json", action="store_true", help="print the results as JSON too")
    ap.add_argument("--flooder", nargs=4, metavar=("KIND", "PORT", "RATE", "SECONDS"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.flooder:
        kind, port, rate, seconds = args.flooder
        flooder(kind, int(port), float(rate), float(seconds))
        return
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, load average "
          f"{' '.join(f'{x:.1f}' for x in os.getloadavg())}; python {platform.python_version()}")
    print(f"flood: {args.rate:,.0f}/s for {args.flood_s:g} s in a {args.duration:g} s real-time sine_load run "
          f"(1 ms step), catch-up {args.catch_up}")
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        # compile first (the first run after a source change compiles the loop for 15-60 s)
        subprocess.run([sys.executable, "-m", "bench.cli", "run", "sine_load", "--duration", "0.01", "--out",
                        str(Path(tmp) / "warm-up"), "--quiet"], check=True, capture_output=True)
        for kind in args.kinds:
            r = one(kind, args, Path(tmp))
            results.append(r)
            o = r["overload"]
            f = r["flood"] or {}
            print(f"\n{kind}: exit {r['exit']}, {r['outcome']}" + (f" ({r['reason']})" if r["reason"] else ""))
            print(f"  loop: {r['overruns']} overruns of {r['steps']} steps, jitter p99 {r['jitter_p99_ms']:.2f} ms, "
                  f"max {r['jitter_max_ms']:.1f} ms; late spells {o.get('late_spells')}, longest stall "
                  f"{o.get('longest_stall_s', 0) * 1e3:.1f} ms, behind at end {o.get('behind_at_end_s', 0) * 1e3:.1f} ms")
            if f:
                print(f"  flooder: sent {f['sent']:,} ({f['rate_per_s']:,.0f}/s), {f['send_errors']} send errors")
            print(f"  CAN: {r['can']}")
            print(f"  XCP: {r['xcp']}")
            print(f"  inputs (overload state): {o.get('inputs')}")
    if args.json:
        print(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
