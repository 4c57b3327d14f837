"""The Diesel experiments' figures (thesis Figs. 4.11-4.13): runs diesel_step,
diesel_heavy_step and diesel_ramp and writes one PNG each with the thesis's five plots (set
torque, engine torque, lambda, exhaust temperature, turbine speed in rad/s) plus boost and the
smoke limiter, printing the figures they show.

    python scripts/diesel_figures.py [--out docs/img]
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

FIGS = (("diesel_step", "Fig. 4.11: step load change"), ("diesel_heavy_step", "Fig. 4.12: heavy step load change"),
        ("diesel_ramp", "Fig. 4.13: ramp load change"))


def figure(name: str, title: str, out: Path, tmp: Path) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    import bench
    from bench.params import load_params

    params = load_params(name)
    run = bench.run(name, out=tmp / name, rate_Hz=100)
    df = run.to_dataframe()
    t = np.asarray(df.index, dtype=float)
    fig, ax = plt.subplots(6, 1, figsize=(8, 11), sharex=True)
    ax[0].plot(t, df["ecu.torque_request_Nm"], label="M_input (set torque)")
    ax[0].plot(t, df["engine.torque_Nm"], label="M_engine")
    ax[0].set(ylabel="torque [Nm]", title=f"{name} ({title}) at {params.experiment.speed_rpm:g} rpm")
    ax[0].legend(fontsize=8)
    ax[1].plot(t, df["engine.lambda"], color="C2")
    lim = params.diesel.torque.smoke_limit_lambda
    ax[1].axhline(lim, color="k", ls="--", lw=0.8)
    ax[1].text(t[0], lim, f" smoke limit {lim:g}", fontsize=8, va="bottom")
    ax[1].set(ylabel="lambda [-]")
    ax[2].plot(t, df["exhaust.port_temperature_C"], color="C3")
    ax[2].set(ylabel="T_exhaust [degC]")
    ax[3].plot(t, df["turbo.speed_rad_s"], color="C4")
    ax[3].set(ylabel="turbine speed [rad/s]")
    ax[4].plot(t, df["engine.map_kPa"], color="C5", label="boost (inlet manifold)")
    ax[4].plot(t, df["engine.exhaust_manifold_kPa"], color="C6", label="exhaust manifold")
    ax[4].set(ylabel="pressure [kPa]")
    ax[4].legend(fontsize=8)
    ax[5].plot(t, df["ecu.smoke_limited"], color="k", label="smoke limiter active")
    ax[5].plot(t, df["egr.valve_position"], color="C1", label="EGR valve")
    ax[5].set(xlabel="time [s]", ylabel="[-]", ylim=(-0.05, 1.05))
    ax[5].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / f"{name}.png", dpi=100)
    plt.close(fig)
    lam = np.asarray(df["engine.lambda"], dtype=float)
    w = np.asarray(df["turbo.speed_rad_s"], dtype=float)
    t0 = params.experiment.step_time_s
    w0, w1 = w[np.searchsorted(t, t0) - 1], w[-1]
    tau = t[np.argmax(w >= w0 + (1.0 - math.exp(-1.0)) * (w1 - w0))] - t0
    smoke_s = float(np.sum(np.asarray(df["ecu.smoke_limited"]) > 0)) / 100.0
    return (f"{name}: lambda min {np.nanmin(lam):.3f} (smoke limit {lim:g}), smoke limiter active {smoke_s:.2f} s, "
            f"turbo {w0:.0f} -> {w1:.0f} rad/s with a 63 % time of {tau:.2f} s, final torque "
            f"{float(df['engine.torque_Nm'].iloc[-1]):.1f} Nm -> {out / (name + '.png')}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/img")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        for name, title in FIGS:
            print(figure(name, title, out, Path(tmp)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
