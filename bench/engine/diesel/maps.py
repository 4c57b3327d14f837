"""Turbocharger maps: the thesis's look-up tables (section 4.1, "The turbocharger") as CSV files.

The thesis uses four tables: CF, compressor flow (corrected speed, corrected mass flow); CE,
compressor efficiency; TF, turbine flow (pressure ratio); TE, turbine efficiency (pressure ratio).

**Compressor map CSV** (``diesel.turbo.compressor_map_csv``), one row per map point on a
full grid (every speed line has the same corrected flows)::

    corrected_speed_rad_s,corrected_flow_kgps,pressure_ratio,efficiency

corrected speed eq. 4.6 (omega / sqrt(T / T_norm)), corrected flow eq. 4.7 in its standard form
(m sqrt(T / T_norm) / (P_1c / P_norm); bench/engine/diesel/core.py says why), total-to-total pressure ratio, isentropic efficiency (0-1).
On each speed line the pressure ratio must fall with the flow (the operating side right of surge:
the model solves the flow from the ratio, thesis after eq. 4.8). CE is stored on the same grid
(over speed and flow rather than ratio and flow: the same surface, a single-valued grid).

**Turbine map CSV** (``diesel.turbo.turbine_map_csv``)::

    pressure_ratio,flow_parameter_kgps_sqrtK_per_kPa,efficiency

the expansion ratio P_t1 / P_t2 (> 1, increasing), the mass-flow parameter of eq. 4.10
(m sqrt(T_exh) / P_exh, P in kPa) and the total-to-static efficiency (thesis: the shaft speed's
influence is neglected).

**Shipped maps** (``bench/engine/diesel/data/``): LABELLED ESTIMATES for a passenger-car turbo of a
2.5 l Diesel, made by :func:`estimate_compressor_map` / :func:`estimate_turbine_map` (rerun
``python -m bench.engine.diesel.maps`` to write them), not measured data. Compressor: the ideal
centrifugal head at zero flow, Pi_0 = (1 + mu U^2 / (cp T_norm))^(kappa/(kappa-1)) with tip speed
U = omega r (r = 21 mm, slip/work factor mu = 0.55; Watson & Janota, Turbocharging the Internal
Combustion Engine, 1982, ch. 4), falling parabolically to 1 at a choke flow proportional to speed;
efficiency an island of 0.74 peak. Turbine: Stodola's ellipse law m** = c sqrt(1 - 1/Pi^2)
(Watson & Janota ch. 5) with c = 0.0175 kg/s sqrt(K)/kPa; efficiency 0.70 peak at Pi = 2.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import NamedTuple

import numpy as np

from bench.config import ConfigError

DATA = Path(__file__).parent / "data"
SHIPPED_COMPRESSOR = DATA / "compressor_map_estimate.csv"
SHIPPED_TURBINE = DATA / "turbine_map_estimate.csv"
COMPRESSOR_COLUMNS = ("corrected_speed_rad_s", "corrected_flow_kgps", "pressure_ratio", "efficiency")
TURBINE_COLUMNS = ("pressure_ratio", "flow_parameter_kgps_sqrtK_per_kPa", "efficiency")

# the estimate's constants (E)
_R_TIP_M, _MU, _CP, _KAPPA, _T_NORM = 0.021, 0.55, 1005.0, 1.4, 298.0
_SPEED_MAX, _FLOW_CHOKE_MAX = 24000.0, 0.26
_TURB_C, _TURB_ETA, _TURB_PI_PEAK = 0.0175, 0.70, 2.0


class CompressorMap(NamedTuple):
    speed: np.ndarray  # corrected speed axis, rad/s (increasing)
    flow: np.ndarray  # corrected flow axis, kg/s (increasing, from 0)
    ratio: np.ndarray  # (speed, flow)
    efficiency: np.ndarray  # (speed, flow)


class TurbineMap(NamedTuple):
    ratio: np.ndarray  # expansion ratio axis (increasing, from 1)
    flow_parameter: np.ndarray  # kg/s sqrt(K) / kPa
    efficiency: np.ndarray


def estimate_compressor_map() -> CompressorMap:
    """The shipped compressor map (LABELLED ESTIMATE, module docstring)."""
    speed = np.linspace(2000.0, _SPEED_MAX, 12)
    flow = np.linspace(0.0, 0.30, 31)
    ratio = np.zeros((speed.size, flow.size))
    eff = np.zeros_like(ratio)
    for i, n in enumerate(speed):
        u = n * _R_TIP_M
        pi0 = (1.0 + _MU * u * u / (_CP * _T_NORM)) ** (_KAPPA / (_KAPPA - 1.0))
        choke = 0.012 + (_FLOW_CHOKE_MAX - 0.012) * n / _SPEED_MAX
        x = flow / choke
        # parabolic speed line, continued linearly past choke (ratio < 1: flow the wheel cannot pass)
        r = np.where(x <= 1.0, 1.0 + (pi0 - 1.0) * (1.0 - x * x), 1.0 - 2.0 * (pi0 - 1.0) * (x - 1.0))
        ratio[i] = np.maximum(r, 0.5 - 0.01 * x)  # strictly falling
        eff[i] = np.clip(0.74 - 0.55 * (x - 0.62) ** 2 - 0.08 * (n / _SPEED_MAX - 0.6) ** 2, 0.30, 0.74)
    return CompressorMap(speed, flow, ratio, eff)


def estimate_turbine_map() -> TurbineMap:
    """The shipped turbine map (LABELLED ESTIMATE, module docstring)."""
    pr = np.linspace(1.0, 4.0, 31)
    phi = _TURB_C * np.sqrt(1.0 - 1.0 / pr ** 2)
    eff = np.clip(_TURB_ETA - 0.12 * (pr - _TURB_PI_PEAK) ** 2, 0.35, _TURB_ETA)
    return TurbineMap(pr, phi, eff)


def write_compressor_map(m: CompressorMap, path: Path) -> None:
    with open(path, "w") as f:
        f.write("# LABELLED ESTIMATE: compressor map for a 2.5 l passenger-car Diesel's turbo "
                "(bench/engine/diesel/maps.py estimate_compressor_map); not measured data\n")
        f.write(",".join(COMPRESSOR_COLUMNS) + "\n")
        for i, n in enumerate(m.speed):
            for j, q in enumerate(m.flow):
                f.write(f"{n:.6g},{q:.6g},{m.ratio[i, j]:.6f},{m.efficiency[i, j]:.6f}\n")


def write_turbine_map(m: TurbineMap, path: Path) -> None:
    with open(path, "w") as f:
        f.write("# LABELLED ESTIMATE: turbine map for a 2.5 l passenger-car Diesel's turbo "
                "(bench/engine/diesel/maps.py estimate_turbine_map); not measured data\n")
        f.write(",".join(TURBINE_COLUMNS) + "\n")
        for r, q, e in zip(m.ratio, m.flow_parameter, m.efficiency):
            f.write(f"{r:.6f},{q:.8f},{e:.6f}\n")


def _read(path: str | Path, columns: tuple[str, ...], key: str) -> np.ndarray:
    path = Path(path)
    try:
        lines = [ln for ln in path.read_text().splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    except OSError as exc:
        raise ConfigError(f"{key}: cannot read {path}: {exc.strerror or exc}") from None
    if not lines:
        raise ConfigError(f"{key}: {path} is empty; expected the header {','.join(columns)}")
    head = [c.strip() for c in lines[0].split(",")]
    missing = [c for c in columns if c not in head]
    if missing:
        raise ConfigError(f"{key}: {path} lacks the column(s) {', '.join(missing)}; the header must name "
                          f"{','.join(columns)}")
    idx = [head.index(c) for c in columns]
    rows = []
    for n, ln in enumerate(lines[1:], start=2):
        cells = ln.split(",")
        try:
            rows.append([float(cells[i]) for i in idx])
        except (ValueError, IndexError):
            raise ConfigError(f"{key}: {path} data line {n}: expected {len(columns)} numbers, got {ln!r}") from None
    a = np.array(rows, dtype=float)
    if not np.all(np.isfinite(a)):
        raise ConfigError(f"{key}: {path} has a value that is not finite")
    return a


def load_compressor_map(path: str | Path | None = None) -> CompressorMap:
    key = "diesel.turbo.compressor_map_csv"
    a = _read(path or SHIPPED_COMPRESSOR, COMPRESSOR_COLUMNS, key)
    speed = np.unique(a[:, 0])
    flow = np.unique(a[:, 1])
    if speed.size < 2 or flow.size < 2 or a.shape[0] != speed.size * flow.size:
        raise ConfigError(f"{key}: the map must be a full grid (every speed line at the same corrected flows): "
                          f"{speed.size} speeds x {flow.size} flows != {a.shape[0]} rows")
    order = np.lexsort((a[:, 1], a[:, 0]))
    a = a[order]
    ratio = a[:, 2].reshape(speed.size, flow.size)
    eff = a[:, 3].reshape(speed.size, flow.size)
    if np.any(np.diff(ratio, axis=1) >= 0.0):
        raise ConfigError(f"{key}: on every speed line the pressure ratio must fall as the flow rises (the "
                          "operating side of the map, right of surge)")
    if np.any(eff <= 0.0) or np.any(eff > 1.0):
        raise ConfigError(f"{key}: efficiency must be in (0, 1]")
    return CompressorMap(speed, flow, ratio, eff)


def load_turbine_map(path: str | Path | None = None) -> TurbineMap:
    key = "diesel.turbo.turbine_map_csv"
    a = _read(path or SHIPPED_TURBINE, TURBINE_COLUMNS, key)
    a = a[np.argsort(a[:, 0])]
    if a.shape[0] < 2 or np.any(np.diff(a[:, 0]) <= 0.0) or a[0, 0] < 1.0:
        raise ConfigError(f"{key}: pressure_ratio must increase from >= 1 with at least 2 rows")
    if np.any(a[:, 1] < 0.0) or np.any(a[:, 2] <= 0.0) or np.any(a[:, 2] > 1.0):
        raise ConfigError(f"{key}: flow parameter must be >= 0 and efficiency in (0, 1]")
    return TurbineMap(a[:, 0].copy(), a[:, 1].copy(), a[:, 2].copy())


if __name__ == "__main__":  # write the shipped estimate maps
    write_compressor_map(estimate_compressor_map(), SHIPPED_COMPRESSOR)
    write_turbine_map(estimate_turbine_map(), SHIPPED_TURBINE)
    print(SHIPPED_COMPRESSOR, SHIPPED_TURBINE)
