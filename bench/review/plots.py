"""PNG plots of a log's main panels (matplotlib, Agg backend; no display needed).

``plot_review`` draws ``overview.png`` (one row per view of ``bench.review.PANELS`` that
the log has; lambda with its lambda = 1 line; transients shaded) and, when speed and a
torque exist, ``speed_torque_loop.png`` (Fig. 6.1: speed on x, torque on y).
``plot_compare`` overlays two logs (A solid, B dashed) on one time axis.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from bench.review import LAMBDA_SIGNALS, LOOP_SPEED, loop_torque, present_panels, signal_label  # noqa: E402
from bench.review.logs import Log  # noqa: E402


def _gapped(t: np.ndarray, v: np.ndarray, factor: float = 5.0) -> tuple[np.ndarray, np.ndarray]:
    """Insert NaN at holes in the time base (steps > factor x median) so lines break there."""
    if len(t) < 3:
        return t, v
    dt = np.diff(t)
    idx = np.flatnonzero(dt > factor * np.median(dt)) + 1
    return np.insert(t, idx, np.nan), np.insert(v, idx, np.nan)


def _views(channels) -> list[tuple[str, list[str]]]:
    return [(name, sigs) for _title, views in present_panels(channels) for name, sigs in views]


def _label(log: Log, s: str, short: bool = False) -> str:
    """The catalogue's description and the log's unit ("crank speed [rpm]"), not the raw name."""
    return signal_label(s, log.units.get(s) or None, short=short)


def _ylabel(name: str, log: Log, sigs: list[str]) -> str:
    units = sorted({log.units.get(s, "") for s in sigs} - {"", "-"})
    return name + (f" [{', '.join(units)}]" if units else "")


def legend_outside(ax, **kw) -> None:
    """The legend right of the axes, so it never hides data (the figure is saved with
    ``bbox_inches="tight"`` to keep it)."""
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize=7, frameon=False, **kw)


def _axes(n: int, title: str):
    fig, axes = plt.subplots(n, 1, sharex=True, figsize=(12, 1.9 * n + 1.0), squeeze=False)
    fig.suptitle(title, fontsize=10)
    return fig, axes[:, 0]


def _save(fig, path: Path, dpi: int = 110) -> Path:
    fig.savefig(path, dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return path


def plot_review(log: Log, out_dir: Path, transients: list[dict] | None = None) -> list[Path]:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    views = _views(log.channels)
    if views:
        fig, axes = _axes(len(views), f"{log.name}  ({log.source})")
        for ax, (name, sigs) in zip(axes, views):
            for s in sigs:
                ax.plot(*_gapped(log.time_s, log.channels[s]), lw=0.8, label=_label(log, s))
            if any(s in LAMBDA_SIGNALS for s in sigs):
                ax.axhline(1.0, color="0.4", lw=0.8, ls="--", label="lambda = 1")
            for tr in transients or ():
                ax.axvspan(tr["t_start_s"], tr["t_end_s"], color="tab:green" if tr["kind"] == "tip-in" else "tab:red",
                           alpha=0.12, lw=0)
            ax.set_ylabel(_ylabel(name, log, sigs), fontsize=8)
            legend_outside(ax)
            ax.grid(alpha=0.3)
        axes[-1].set_xlabel("time [s]" + ("  (green: tip-ins, red: tip-outs)" if transients else ""))
        fig.tight_layout(rect=(0, 0, 1, 1 - 0.4 / fig.get_figheight()))  # room for the suptitle
        paths.append(_save(fig, out_dir / "overview.png"))
    if transients:
        paths.append(plot_transients(log, transients, out_dir))
    tq = loop_torque(log.channels)
    if tq:
        fig, ax = plt.subplots(figsize=(6, 5))
        sc = ax.scatter(log.channels[LOOP_SPEED], log.channels[tq], c=log.time_s, s=3, cmap="viridis")
        ax.plot(log.channels[LOOP_SPEED], log.channels[tq], lw=0.3, color="0.5")
        fig.colorbar(sc, ax=ax, label="time [s]")
        ax.set_xlabel(_label(log, LOOP_SPEED))
        ax.set_ylabel(_label(log, tq))
        ax.set_title(f"speed-torque loop (Fig. 6.1): {log.name}", fontsize=9)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        paths.append(_save(fig, out_dir / "speed_torque_loop.png"))
    return paths


def plot_transients(log: Log, transients: list[dict], out_dir: Path, n: int = 6,
                    before_s: float = 1.0, after_s: float = 3.0) -> Path:
    """``transients.png``: the ``n`` largest transients (by step), each from ``before_s``
    before to ``after_s`` after it: the transient's signal, MAP and lambda."""
    top = sorted(transients, key=lambda d: (bool(d.get("spans_gap_s")), -abs(d["to"] - d["from"])))[:n]
    top.sort(key=lambda d: d["t_start_s"])
    sigs = [top[0]["signal"]] + [s for s in ("engine.map_kPa",) if s in log.channels and s != top[0]["signal"]]
    lam = (top[0].get("lambda") or {}).get("signal")  # the lambda the summary judged the transients by
    rows = sigs + ([lam] if lam else [])
    fig, axes = plt.subplots(len(rows), len(top), figsize=(3.0 * len(top) + 1, 2.0 * len(rows) + 0.8),
                             squeeze=False, sharey="row")
    fig.suptitle(f"{log.name}: largest transients (shaded), {before_s:g} s before to {after_s:g} s after", fontsize=10)
    for j, d in enumerate(top):
        w = (log.time_s >= d["t_start_s"] - before_s) & (log.time_s <= d["t_end_s"] + after_s)
        for i, s in enumerate(rows):
            ax = axes[i, j]
            ax.plot(*_gapped(log.time_s[w], log.channels[s][w]), lw=0.9)
            ax.axvspan(d["t_start_s"], d["t_end_s"], color="tab:green" if d["kind"] == "tip-in" else "tab:red",
                       alpha=0.15, lw=0)
            if s == lam:
                ax.axhline(1.0, color="0.4", lw=0.8, ls="--")
            if j == 0:
                ax.set_ylabel(_label(log, s, short=True), fontsize=7)
            ax.grid(alpha=0.3)
            ax.tick_params(labelsize=7)
        axes[0, j].set_title(f"{d['kind']} at {d['t_start_s']:.2f} s", fontsize=8)
        axes[-1, j].set_xlabel("time [s]", fontsize=7)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.4 / fig.get_figheight()))
    return _save(fig, out_dir / "transients.png", dpi=100)


def plot_compare(a: Log, b: Log, out_dir: Path) -> Path:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    common = [s for s in a.channels if s in b.channels]
    views = _views(common) or [("(no common signals)", [])]
    fig, axes = _axes(len(views), f"A = {a.name} (solid)   B = {b.name} (dashed)")
    for ax, (name, sigs) in zip(axes, views):
        for i, s in enumerate(sigs):
            c = f"C{i}"
            ax.plot(*_gapped(a.time_s, a.channels[s]), lw=0.9, color=c, label=f"A: {_label(a, s)}")
            ax.plot(*_gapped(b.time_s, b.channels[s]), lw=0.9, color=c, ls="--", label=f"B: {_label(b, s)}")
        if any(s in LAMBDA_SIGNALS for s in sigs):
            ax.axhline(1.0, color="0.4", lw=0.8, ls=":")
        ax.set_ylabel(_ylabel(name, a, sigs), fontsize=8)
        if sigs:
            legend_outside(ax)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.4 / fig.get_figheight()))
    return _save(fig, out_dir / "compare.png")
