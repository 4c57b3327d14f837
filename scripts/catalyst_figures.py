"""The catalyst experiments' figures: runs cat_lightoff, cat_storage and sine_load_cat
(the last over load frequency) and writes one PNG each, printing the figures they show.

    python scripts/catalyst_figures.py [--out docs/img] [--frequencies 0.05 0.1 0.2 0.5 1 2]

* ``cat_lightoff.png``  -- cold start at 2000 rpm: port, catalyst-face and brick temperatures;
  CO, HC and NOx conversion over time with the light-off time (CO conversion 50 %);
* ``cat_storage.png``   -- a lean then a rich step: lambda before and after the catalyst, the
  post-catalyst sensor and the storage fill; the storage measured from the sensor's delay;
* ``sine_load_cat.png`` -- 75 +/- 50 Nm sine load: run conversion and tailpipe CO, HC, NOx over
  the load frequency (appendix F's question: below which frequency is the cleaning effect intact).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def lightoff(out: Path, tmp: Path) -> None:
    import bench

    run = bench.run("cat_lightoff", out=tmp / "cat_lightoff")
    df = run.to_dataframe()
    cat = run.info.get("catalyst") or {}
    t = df.index
    plt = _plt()
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for sig, lab in (("exhaust.port_temperature_C", "port"), ("exhaust.cat_inlet_temperature_C", "catalyst face"),
                     ("catalyst.brick_temperature_C", "brick")):
        ax[0].plot(t, df[sig], label=lab)
    ax[0].set(ylabel="temperature [degC]", title="cat_lightoff: cold start at 2000 rpm / 75 Nm, 20 degC walls and brick")
    ax[0].legend()
    for sig, lab in (("catalyst.co_conversion", "CO"), ("catalyst.hc_conversion", "HC"),
                     ("catalyst.nox_conversion", "NOx")):
        ax[1].plot(t, df[sig], label=lab)
    lo = cat.get("lightoff_s")
    if isinstance(lo, float):
        ax[1].axvline(lo, color="k", ls="--", lw=0.8)
        ax[1].text(lo, 0.05, f" light-off {lo:.1f} s", fontsize=8)
    ax[1].set(xlabel="time [s]", ylabel="conversion [-]", ylim=(-0.02, 1.02))
    ax[1].legend()
    fig.tight_layout()
    fig.savefig(out / "cat_lightoff.png", dpi=110)
    print(f"cat_lightoff: light-off (CO conversion 50 %) at {lo} s; brick {cat.get('brick_temperature_C'):.0f} degC "
          f"after {t[-1]:.0f} s")


def storage(out: Path, tmp: Path) -> None:
    import bench

    run = bench.run("cat_storage", out=tmp / "cat_storage")
    df = run.to_dataframe()
    cat = run.info.get("catalyst") or {}
    t = df.index
    plt = _plt()
    fig, ax = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    ax[0].plot(t, df["engine.lambda"], label="engine (in-cylinder)")
    ax[0].plot(t, df["tailpipe.lambda"], label="after the catalyst")
    ax[0].set(ylabel="lambda", title="cat_storage: lean step at 8 s, rich step at 20 s (open loop)")
    ax[0].legend()
    ax[1].plot(t, df["ecu.post_cat_sensor_V"], color="C2")
    ax[1].set(ylabel="post-cat sensor [V]")
    ax[2].plot(t, df["catalyst.oxygen_storage_fill"], color="C3")
    ax[2].set(xlabel="time [s]", ylabel="storage fill [-]")
    cap = cat.get("oxygen_storage_capacity_g")
    lean, rich = cat.get("measured_storage_lean_g"), cat.get("measured_storage_rich_g")
    ax[2].text(0.01, 0.5, f"capacity {cap:.3f} g O2; measured from the delay: lean {lean:.3f} g, rich {rich:.3f} g",
               transform=ax[2].transAxes, fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "cat_storage.png", dpi=110)
    print(f"cat_storage: capacity {cap:.3f} g O2; measured lean {lean:.4f} g ({100 * (lean / cap - 1):+.1f} %), "
          f"rich {rich:.4f} g ({100 * (rich / cap - 1):+.1f} %)")


def sine(out: Path, frequencies: list[float]) -> None:
    from bench.assembly import Bench
    from bench.params import load_params

    rows = []
    for f in frequencies:
        p = load_params("sine_load_cat", [f"experiment.frequency_Hz={f}"])
        b = Bench(p)
        n = int(round(p.experiment.duration_s / 1e-3))
        b.advance(0, n, 1e-3)
        r = b.parts["catalyst"].report()
        rows.append((f, r))
        print(f"sine_load_cat {f:g} Hz: conversion CO {r['co_run_conversion']:.4f} HC {r['hc_run_conversion']:.4f} "
              f"NOx {r['nox_run_conversion']:.4f}; tailpipe CO {r['tailpipe_co_mgps']:.2f} HC {r['tailpipe_hc_mgps']:.2f} "
              f"NOx {r['tailpipe_nox_mgps']:.2f} mg/s")
    plt = _plt()
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    fs = [f for f, _ in rows]
    for g, lab in (("co", "CO"), ("hc", "HC"), ("nox", "NOx")):
        ax[0].plot(fs, [r[f"{g}_run_conversion"] for _, r in rows], "o-", label=lab)
        ax[1].plot(fs, [r[f"tailpipe_{g}_mgps"] for _, r in rows], "o-", label=lab)
    ax[0].set(ylabel="conversion over the run", xscale="log",
              title="sine_load_cat: 75 +/- 50 Nm at 2000 rpm, the catalyst's cleaning effect over load frequency")
    ax[1].set(xlabel="load frequency [Hz]", ylabel="tailpipe [mg/s]", xscale="log", yscale="log")
    ax[0].legend()
    ax[1].legend()
    fig.tight_layout()
    fig.savefig(out / "sine_load_cat.png", dpi=110)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("docs/img"))
    ap.add_argument("--frequencies", type=float, nargs="+", default=[0.05, 0.1, 0.2, 0.5, 1.0, 2.0])
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="catalyst_figures_") as tmp:
        lightoff(args.out, Path(tmp))
        storage(args.out, Path(tmp))
    sine(args.out, args.frequencies)
    print(f"PNGs in {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
