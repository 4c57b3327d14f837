"""The cycle run's figures as text and its PNG (speed, ICE power before/after eq. 2's filter,
lambda, emissions, SOC over time). No compiled code; matplotlib (Agg) only when a plot is made."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping

import numpy as np

PLOT_SIGNALS = ("cycle.speed_ref_kmh", "vehicle.speed_kmh", "hybrid.ice_power_request_W", "hybrid.ice_power_demand_W",
                "hybrid.ice_power_W", "engine.lambda", "hybrid.co_g", "hybrid.hc_g", "hybrid.nox_g", "hybrid.soc",
                "engine.speed_rpm")

# what `bench sweep grid cycle ...` tabulates without --metric (the cycle's figures as SIGNAL:final)
SWEEP_METRICS = ("hybrid.fuel_l_per_100km:final", "hybrid.fuel_soc_corrected_l_per_100km:final",
                 "hybrid.co_g_per_km:final", "hybrid.hc_g_per_km:final", "hybrid.nox_g_per_km:final",
                 "hybrid.battery_throughput_kWh:final", "hybrid.soc:final", "lambda_rms_dev", "lambda_min",
                 "lambda_max", "driver.trace_rms_kmh:final", "stalled")


def _f(v, fmt=".3g") -> str:
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def format_cycle(r: Mapping) -> str:
    """Lines for ``bench run``'s output."""
    e = r["energy_J"]
    return "\n".join([
        f"  cycle {r['cycle']} ({r['topology']}, tau_ice {r['tau_ice_s']:g} s): {r['distance_km']:.3f} km of "
        f"{r['cycle_distance_km']:.3f} km; trace RMS {_f(r['trace_rms_kmh'], '.2f')} km/h, outside +-2 km/h where the "
        f"car could follow {r['trace_out_of_band_s']:.1f} s",
        f"  fuel {r['fuel_g']:.1f} g = {_f(r['fuel_l_per_100km'], '.2f')} l/100 km; SOC {r['soc_start']:.3f} -> "
        f"{r['soc_end']:.3f}; SOC-corrected {r['fuel_soc_corrected_g']:.1f} g = "
        f"{_f(r['fuel_soc_corrected_l_per_100km'], '.2f')} l/100 km; battery throughput "
        f"{r['battery_throughput_kWh']:.3f} kWh",
        f"  {r['emissions_at']} CO {_f(r['co_g_per_km'])} g/km, HC {_f(r['hc_g_per_km'])} g/km, NOx (as NO2) "
        f"{_f(r['nox_g_per_km'])} g/km; mean ICE efficiency {_f(r['ice_efficiency_mean'], '.3f')}; energy book residual "
        f"{_f(e['residual_fraction'], '.1e')}",
    ])


def plot_cycle(path: Path | str, t: np.ndarray, cols: Mapping[str, np.ndarray], r: Mapping) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    fig, ax = plt.subplots(5, 1, figsize=(11, 12), sharex=True)
    ax[0].plot(t, cols["cycle.speed_ref_kmh"], "k--", lw=0.8, label="cycle")
    ax[0].plot(t, cols["vehicle.speed_kmh"], "C0", lw=0.8, label="vehicle")
    ax[0].set_ylabel("speed [km/h]")
    ax[1].plot(t, cols["hybrid.ice_power_request_W"] / 1e3, "C7", lw=0.6, label="request (before the filter)")
    ax[1].plot(t, cols["hybrid.ice_power_demand_W"] / 1e3, "C1", lw=1.0, label="P*_ice (after, eq. 2)")
    ax[1].plot(t, cols["hybrid.ice_power_W"] / 1e3, "C3", lw=0.6, label="ICE (bench)")
    ax[1].set_ylabel("ICE power [kW]")
    ax[2].plot(t, cols["engine.lambda"], "C2", lw=0.6)
    ax[2].set_ylabel("lambda [-]")
    for i, (g, c) in enumerate((("co", "C0"), ("hc", "C1"), ("nox", "C3"))):
        ax[3].plot(t, cols[f"hybrid.{g}_g"], c, label=g.upper() + (" (as NO2)" if g == "nox" else ""))
    ax[3].set_ylabel(f"{r['emissions_at']} [g so far]")
    ax[4].plot(t, cols["hybrid.soc"], "C4")
    ax[4].set_ylabel("SOC [-]")
    ax[4].set_xlabel("time [s]")
    for a in ax:
        a.grid(alpha=0.3)
        if a.get_legend_handles_labels()[0]:
            a.legend(loc="upper right", fontsize=8)
    fig.suptitle(f"{r['cycle']}: {r['topology']} hybrid, tau_ice = {r['tau_ice_s']:g} s; fuel "
                 f"{_f(r['fuel_l_per_100km'], '.2f')} l/100 km (SOC-corrected "
                 f"{_f(r['fuel_soc_corrected_l_per_100km'], '.2f')})")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
