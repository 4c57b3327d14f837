"""The engine's FMU: ``bench fmu export`` writes an FMI 2 co-simulation FMU; fmpy simulates it with
the throttle set points of a ``bench run`` and gets that run's torque and speed."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("pythonfmu")
fmpy = pytest.importorskip("fmpy")

import bench  # noqa: E402

DT_S = 1e-3


def test_fmu_matches_bench_run_on_the_same_inputs(tmp_path):
    fmu = tmp_path / "engine.fmu"
    done = subprocess.run([sys.executable, "-m", "bench.cli", "fmu", "export", "-o", str(fmu)], capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0 and fmu.is_file(), done.stderr
    desc = fmpy.read_model_description(str(fmu))
    assert desc.fmiVersion == "2.0" and desc.coSimulation is not None
    causes = {v.name: v.causality for v in desc.modelVariables}
    assert causes["throttle_setpoint_deg"] == "input" and causes["engine.torque_Nm"] == "output"

    # the run: tes_rising (the signal generator's sine on the throttle set point at 2000 rpm; a set point
    # source, like the FMU's input: no torque-demand feed-forward to the brake), every step logged
    df = bench.run("tes_rising", out=tmp_path / "run", duration_s=1.5, rate_Hz=1.0 / DT_S).to_dataframe()
    t = df.index.to_numpy()
    sp = df["throttle.setpoint_deg"].to_numpy()
    assert sp.max() - sp.min() > 1.0  # the set point moved: the comparison covers a transient
    # the set point logged after step k is the one step k used: the FMU's input at t_k
    inp = np.array(list(zip(t[:-1], sp[1:])), dtype=[("time", "f8"), ("throttle_setpoint_deg", "f8")])
    res = fmpy.simulate_fmu(str(fmu), start_time=0.0, stop_time=float(t[-1]), step_size=DT_S, output_interval=DT_S,
                            input=inp, start_values={"experiment": "tes_rising", "dt_s": DT_S},
                            output=["engine.torque_Nm", "engine.speed_rpm", "throttle.setpoint_deg"])
    n = min(len(res), len(t))
    assert np.allclose(res["time"][:n], t[:n], atol=1e-9)
    # same equations, same inputs: the torque and speed of the run (bit-identical when stepped in Python
    # with the same set points; 1e-6 relative allows for the FMI round trip of the input times)
    torque, speed = df["engine.torque_Nm"].to_numpy()[:n], df["engine.speed_rpm"].to_numpy()[:n]
    assert np.max(np.abs(res["engine.torque_Nm"][:n] - torque)) <= 1e-6 * np.max(np.abs(torque)) + 1e-9
    assert np.max(np.abs(res["engine.speed_rpm"][:n] - speed)) <= 1e-6 * np.max(speed)
