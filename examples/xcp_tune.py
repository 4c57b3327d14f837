"""Tune a running bench over XCP with pyxcp: stream lambda by DAQ, change the film's tau, go back.

    bench run sine_load --speed realtime --xcp udp --set experiment.frequency_Hz=1 &   # then:
    python examples/xcp_tune.py --port 5555

Without --port the script starts such a bench itself. Prints the lambda swing (max - min over 3 s
of 20 Hz DAQ) at the start value tau = 1 s, after a DOWNLOAD of 0.1 s, and back on the reference page.
"""

import argparse
import struct
import time

from bench.params import load_params
from bench.xcp.calibration import characteristic_address
from bench.xcp.pyxcp_master import DaqCollector, start_daq, udp_master, wait_for_slave
from bench.background import BackgroundRun

ap = argparse.ArgumentParser()
ap.add_argument("--port", type=int, help="UDP port of a bench run --xcp udp (default: start one here)")
port = ap.parse_args().port
params = load_params("sine_load", ["experiment.frequency_Hz=1"])
run = None if port else BackgroundRun(params, speed="realtime", duration_s=60.0, write_files=False)
tau = characteristic_address("engine.wall_wetting.tau_s", params)
daq = DaqCollector()
wait_for_slave(port or run.port)  # a bench started just before may still be compiling
with udp_master(port or run.port, policy=daq, error_handling=True) as x:
    x.connect()
    start_daq(x, ["engine.lambda"], event=2)  # event 2: the 20 Hz logging task
    for what, action in (("tau 1.0 s (start)", None), ("tau 0.1 s (DOWNLOAD)", lambda: x.shortDownload(
            tau, 0, struct.pack("<d", 0.1))), ("reference page", lambda: x.setCalPage(0x01, 0, 1))):
        if action:
            action()
            time.sleep(3.0)  # the film settles to its new tau
        n = len(daq.frames)
        time.sleep(3.0)
        lam = [v[0] for _, v in daq.decode(1)[n:]]
        print(f"{what:22s} lambda {min(lam):.3f} .. {max(lam):.3f}, swing {max(lam) - min(lam):.3f}")
    x.startStopSynch(0)
    x.disconnect()
if run:
    run.stop()
    run.join()
