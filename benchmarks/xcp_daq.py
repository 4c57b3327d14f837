"""XCP DAQ throughput and the loop jitter it adds (SPEC 23).

Runs ``sine_load`` in real time without XCP, then with the XCP slave on a loopback UDP port twice: once with pyxcp
(in a process of its own, as a measurement tool would be) connected but no DAQ, once with one DAQ
list of 20 float64 signals on the 1 kHz physics event, and prints for each: ODTs received per second, ODTs lost (counted by the 1 us time stamps), and the
loop's step-start jitter (p50 / p99 / max) and overruns.

    .venv/bin/python benchmarks/xcp_daq.py [--seconds 10]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.params import load_params  # noqa: E402
from bench.background import BackgroundRun  # noqa: E402
from bench.xcp.pyxcp_master import DaqCollector, lost_by_timestamps, start_daq, udp_master  # noqa: E402

SIGNALS = ("engine.speed_rpm", "engine.torque_Nm", "engine.map_kPa", "engine.air_flow_gps",
           "engine.throttle_air_flow_gps", "engine.fuel_injected_gps", "engine.fuel_cylinder_gps",
           "engine.film_mass_mg", "engine.lambda", "ecu.lambda_sensor", "ecu.fuel_correction", "exhaust.co_pct",
           "exhaust.co2_pct", "exhaust.hc_ppm", "exhaust.nox_ppm", "exhaust.o2_pct", "throttle.setpoint_deg",
           "throttle.angle_deg", "brake.torque_Nm", "lambda_meter.lambda")


def master(seconds: float, daq: bool) -> None:
    """The pyxcp side (its own process, as a tool would be): says ready, reads the port from stdin,
    prints ODTs, lost and wall seconds as JSON."""
    import json

    import pyxcp.master  # noqa: F401  (imported before the bench's loop starts)

    print("ready", flush=True)
    port = int(sys.stdin.readline())
    collector = DaqCollector()
    with udp_master(port, policy=collector) as x:
        x.connect()
        t0 = time.perf_counter()
        if daq:
            start_daq(x, SIGNALS, event=0)
        time.sleep(seconds)
        if daq:
            x.startStopSynch(0)
        wall = time.perf_counter() - t0
        time.sleep(0.2)
        x.disconnect()
    stamps = [t for t, _ in collector.decode(len(SIGNALS))]
    print(json.dumps({"odts": len(stamps), "wall_s": wall, "lost": lost_by_timestamps(stamps, 1000)}))


def one_run(seconds: float, daq: bool) -> dict:
    import json
    import subprocess

    from bench.params import load_params
    from bench.background import BackgroundRun

    child = subprocess.Popen([sys.executable, __file__, "--master", "--seconds", str(seconds)] + (["--daq"] if daq else []),
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert child.stdout.readline().strip() == "ready"  # its imports done: they do not compete with the loop
    run = BackgroundRun(load_params("sine_load"), speed="realtime", duration_s=seconds + 1.0, write_files=False)
    out, err = child.communicate(f"{run.port}\n", timeout=seconds + 120)
    res = run.join()
    if child.returncode:
        raise RuntimeError(err[-2000:])
    m = json.loads(out.strip().splitlines()[-1])
    return {"odts": m["odts"], "odts_per_s": m["odts"] / m["wall_s"], "lost": m["lost"],
            "slave_lost": run.server.slave.odts_lost, "p50": res.loop.jitter_p50_us, "p99": res.loop.jitter_p99_us,
            "max": res.loop.jitter_max_us, "overruns": res.loop.overruns, "steps": res.loop.steps}


def step_cost_us(n: int = 5000) -> tuple[float, float]:
    """The slave's own time per physics step (its loop task), without and with the DAQ list, the
    ODTs sent over a real loopback UDP socket to a receiving socket: (off, on) in us."""
    import socket

    from bench.assembly import Bench
    from bench.params import load_params
    from bench.xcp.memory import measurement_address
    from bench.xcp.protocol import Cmd
    from bench.xcp.slave import XcpSlave
    from bench.xcp.transport import UdpXcp

    b = Bench(load_params("sine_load"))
    slave = XcpSlave(b, dt_s=1e-3)
    udp = UdpXcp(slave, "127.0.0.1", 0)
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    udp.peer = rx.getsockname()
    slave.handle(bytes([Cmd.CONNECT, 0]))
    for c in ([Cmd.ALLOC_DAQ, 0, 1, 0], [Cmd.ALLOC_ODT, 0, 0, 0, 1], [Cmd.ALLOC_ODT_ENTRY, 0, 0, 0, 0, len(SIGNALS)],
              [Cmd.SET_DAQ_PTR, 0, 0, 0, 0, 0]):
        slave.handle(bytes(c))
    for name in SIGNALS:
        slave.handle(bytes([Cmd.WRITE_DAQ, 0xFF, 8, 0]) + measurement_address(name).to_bytes(4, "little"))
    slave.handle(bytes([Cmd.SET_DAQ_LIST_MODE, 0x10, 0, 0, 0, 0, 1, 0]))
    values = b.step(0.0, 1e-3)
    out = []
    for mode in (0, 1):
        if mode:
            slave.handle(bytes([Cmd.START_STOP_DAQ_LIST, 1, 0, 0]))
        k0 = (1 + mode) * 10 * n
        for k in range(k0, k0 + n // 5):  # warm up
            slave.on_step(k * 1e-3, values)
        t0 = time.perf_counter()
        for k in range(k0 + n // 5, k0 + n // 5 + n):
            slave.on_step(k * 1e-3, values)
        out.append((time.perf_counter() - t0) / n * 1e6)
    udp.close()
    rx.close()
    return out[0], out[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="DAQ time per run (default 10 s)")
    ap.add_argument("--master", action="store_true", help=argparse.SUPPRESS)  # the child: pyxcp
    ap.add_argument("--daq", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.master:
        master(args.seconds, args.daq)
        return
    import pyxcp

    print(f"machine: {platform.node()} {platform.platform()} {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} CPUs, Python {platform.python_version()}, pyxcp {pyxcp.__version__}")
    print(f"sine_load in real time (1 ms step), XCP on UDP 127.0.0.1, pyxcp in its own process; {len(SIGNALS)} "
          f"float64 signals in one time-stamped ODT on the 1 kHz event, {args.seconds:g} s")
    off, on = step_cost_us()
    print(f"  the slave's task per physics step: {off:.1f} us without DAQ, {on:.1f} us with the 20-signal list "
          "(ODT built and sent on a loopback UDP socket)")
    from bench.params import load_params
    from bench.run_config import RunConfig
    from bench.runner import run_experiment

    res = run_experiment(load_params("sine_load"), RunConfig(speed="realtime", duration_s=args.seconds + 1.0, write_files=False))
    print(f"  no XCP : loop jitter p50 {res.loop.jitter_p50_us:.1f} us, p99 {res.loop.jitter_p99_us:.1f} us, max "
          f"{res.loop.jitter_max_us:.0f} us, overruns {res.loop.overruns} in {res.loop.steps} steps")
    for daq in (False, True):
        r = one_run(args.seconds, daq)
        print(f"  DAQ {'on ' if daq else 'off'}: ODTs {r['odts']} ({r['odts_per_s']:.0f}/s), lost {r['lost']} by time "
              f"stamps ({r['slave_lost']} at the slave's socket); loop jitter p50 {r['p50']:.1f} us, p99 "
              f"{r['p99']:.1f} us, max {r['max']:.0f} us, overruns {r['overruns']} in {r['steps']} steps")


if __name__ == "__main__":
    main()
