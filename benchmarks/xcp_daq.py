"""XCP DAQ throughput and the loop jitter it adds (SPEC 23, issue 17).

Runs ``sine_load`` in real time with the XCP slave on a loopback UDP port twice: once with pyxcp
connected but no DAQ, once with one DAQ list of 20 float64 signals on the 1 kHz physics event, and
prints for each: ODTs received per second, ODTs lost (counted by the 1 us time stamps), and the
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
from bench.xcp.server import BackgroundRun  # noqa: E402
from bench.xcp.pyxcp_master import DaqCollector, lost_by_timestamps, start_daq, udp_master  # noqa: E402

SIGNALS = ("engine.speed_rpm", "engine.torque_Nm", "engine.map_kPa", "engine.air_flow_gps",
           "engine.throttle_air_flow_gps", "engine.fuel_injected_gps", "engine.fuel_cylinder_gps",
           "engine.film_mass_mg", "engine.lambda", "ecu.lambda_sensor", "ecu.fuel_correction", "exhaust.co_pct",
           "exhaust.co2_pct", "exhaust.hc_ppm", "exhaust.nox_ppm", "exhaust.o2_pct", "throttle.setpoint_deg",
           "throttle.angle_deg", "brake.torque_Nm", "lambda_meter.lambda")


def one_run(seconds: float, daq: bool) -> dict:
    run = BackgroundRun(load_params("sine_load"), speed="realtime", duration_s=seconds + 1.0, write_files=False)
    collector = DaqCollector()
    with udp_master(run.port, policy=collector) as x:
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
    res = run.join()
    stamps = [t for t, _ in collector.decode(len(SIGNALS))]
    return {"odts": len(stamps), "odts_per_s": len(stamps) / wall, "lost": lost_by_timestamps(stamps, 1000),
            "slave_lost": run.server.slave.odts_lost, "p50": res.loop.jitter_p50_us, "p99": res.loop.jitter_p99_us,
            "max": res.loop.jitter_max_us, "overruns": res.loop.overruns, "steps": res.loop.steps}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="DAQ time per run (default 10 s)")
    args = ap.parse_args()
    import pyxcp

    print(f"machine: {platform.node()} {platform.platform()} {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} CPUs, Python {platform.python_version()}, pyxcp {pyxcp.__version__}")
    print(f"sine_load in real time (1 ms step), XCP on UDP 127.0.0.1, {len(SIGNALS)} float64 signals in one "
          f"time-stamped ODT on the 1 kHz event, {args.seconds:g} s")
    for daq in (False, True):
        r = one_run(args.seconds, daq)
        print(f"  DAQ {'on ' if daq else 'off'}: ODTs {r['odts']} ({r['odts_per_s']:.0f}/s), lost {r['lost']} by time "
              f"stamps ({r['slave_lost']} at the slave's socket); loop jitter p50 {r['p50']:.1f} us, p99 "
              f"{r['p99']:.1f} us, max {r['max']:.0f} us, overruns {r['overruns']} in {r['steps']} steps")


if __name__ == "__main__":
    main()
