"""Stationary engine map (CSV) -> air-flow based tables (thesis eq. 5.9-5.11, Fig. 5.1/5.2).

The stationary measurement gives, per speed and load, torque, air (or fuel) flow
and emissions at lambda = 1. The model needs them over (air flow, speed):
torque M(m_air, n) (eq. 5.11) and the emissions likewise. Per speed the air flow
rises with torque, so each speed column is inverted onto a common air-flow axis
with linear interpolation; torque (a Willans line) is extrapolated linearly
beyond the measured loads, emissions are held at the nearest measured value.

CSV schema (header row, comma separated, one row per operating point):

==================  ========  ==========================================================
column              required  meaning
==================  ========  ==========================================================
speed_rpm           yes       engine speed
torque_Nm           yes       brake torque at lambda = 1
air_flow_gps        one of    air mass flow into the engine
fuel_flow_gps       one of    fuel mass flow (air = fuel x AFs, eq. 5.9, when no air column)
co_pct              yes       engine-out CO, dry, %
hc_ppm              yes       engine-out HC, dry, ppm C3 (propane equivalent, FID)
nox_ppm             yes       engine-out NOx, dry, ppm
o2_pct              yes       engine-out O2, dry, % (reference: the model's O2 follows
                              from the element balance with the CO and HC given)
co2_pct             no        not used: CO2 follows from the element balance
map_kPa             no        manifold pressure (kept for reference)
friction_Nm         no        motoring (friction + pumping) torque; else Barnes-Moss estimate
exhaust_temperature_C no      exhaust port gas temperature at lambda = 1 (degC); else the
                              estimate of bench.engine.exhaust_temperature
==================  ========  ==========================================================

At least 2 speeds with at least 3 loads each; every value finite; at one speed
torque values distinct and air flow strictly increasing with torque.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from bench.config import ConfigError
from bench.engine import chemistry as chem

SHIPPED_MAP = Path(__file__).with_name("data") / "b234_stationary.csv"

REQUIRED = ("speed_rpm", "torque_Nm", "co_pct", "hc_ppm", "nox_ppm", "o2_pct")
OPTIONAL = ("air_flow_gps", "fuel_flow_gps", "co2_pct", "map_kPa", "friction_Nm", "exhaust_temperature_C")


# the range each column of a stationary table must lie in (engine-out, lambda = 1, dry): a value
# outside it is a unit or column mix-up, not a measurement (air has 20.95 % O2; the dry exhaust of
# CH1.87 at lambda = 1 holds ~14.7 % CO2 by the element balance of bench.engine.chemistry)
PHYSICAL_RANGE: dict[str, tuple[float, float]] = {
    "speed_rpm": (1.0, 30000.0), "torque_Nm": (-2000.0, 20000.0), "air_flow_gps": (0.0, 10000.0),
    "fuel_flow_gps": (0.0, 1000.0), "co_pct": (0.0, 15.0), "hc_ppm": (0.0, 50000.0), "nox_ppm": (0.0, 10000.0),
    "o2_pct": (0.0, 20.95), "co2_pct": (0.0, 20.0), "map_kPa": (0.0, 500.0), "friction_Nm": (0.0, 2000.0),
    "exhaust_temperature_C": (0.0, 1400.0),
}


class MapError(ConfigError):
    """A stationary table that cannot be used; the message names file, column and row."""


@dataclass(frozen=True)
class StationaryMap:
    path: str
    speed_rpm: np.ndarray
    torque_Nm: np.ndarray
    air_flow_gps: np.ndarray
    co_pct: np.ndarray
    hc_ppm: np.ndarray
    nox_ppm: np.ndarray
    o2_pct: np.ndarray
    friction_Nm: np.ndarray | None
    map_kPa: np.ndarray | None
    exhaust_temperature_C: np.ndarray | None = None  # port gas at lambda = 1 (SPEC 20)


class AirMap(NamedTuple):
    """Tables over (air flow axis [kg/s], speed axis [rad/s]); rows = air, columns = speed."""

    air_kgps: np.ndarray
    omega_radps: np.ndarray
    torque_Nm: np.ndarray  # M at lambda = 1 (eq. 5.11)
    loss_Nm: np.ndarray  # motoring torque (friction + pumping), >= 0
    sigma: np.ndarray  # lambda spread fitted to CO at lambda = 1 (chemistry.py)
    hc_frac: np.ndarray  # unburnt fuel carbon share fitted to HC
    nox_ppm: np.ndarray  # NOx at lambda = 1
    o2_pct: np.ndarray  # the table's O2 (reference only: O2 follows from the element balance)


def barnes_moss_friction_Nm(speed_rpm, displacement_m3: float):
    """Motoring torque estimate: fmep = 0.97 + 0.15 N/1000 + 0.05 (N/1000)^2 bar
    (Barnes-Moss correlation as quoted by Heywood, section 13.6), scaled by 0.6 for a
    1990s 16-valve engine (E); torque = fmep V_d / (4 pi)."""
    n = np.asarray(speed_rpm, dtype=float) / 1000.0
    fmep_Pa = 0.6 * (0.97 + 0.15 * n + 0.05 * n * n) * 1e5
    return fmep_Pa * displacement_m3 / (4 * math.pi)


def load_map(path: str | Path, afr_stoich: float, displacement_m3: float) -> StationaryMap:
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8-sig")  # (a byte-order mark, as Excel writes, is not a column name)
    except FileNotFoundError:
        raise MapError(f"{path}: stationary map file not found (engine.map_csv)") from None
    except IsADirectoryError:
        raise MapError(f"{path}: is a directory; engine.map_csv is a CSV file") from None
    except OSError as exc:
        raise MapError(f"{path}: cannot read the stationary map: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise MapError(f"{path}: not a UTF-8 text file (byte {exc.start}); engine.map_csv is a CSV file") from None
    if "\x00" in text:
        raise MapError(f"{path}: a binary file (it holds NUL bytes); engine.map_csv is a CSV file")
    rows = list(csv.reader(line for line in text.splitlines() if line.strip() and not line.startswith("#")))
    if not rows:
        raise MapError(f"{path}: empty file; expected a header row with columns {', '.join(REQUIRED)}")
    header = [h.strip() for h in rows[0]]
    # trailing empty columns (a spreadsheet's export of "a,b,c,,"): dropped where every row leaves them empty
    named = len(header)
    while named and not header[named - 1]:
        named -= 1
    if named < len(header):
        for i, row in enumerate(rows[1:], start=2):
            filled = [k for k in range(named, len(row)) if row[k].strip()]
            if filled:
                raise MapError(f"{path}: row {i} has a value in column {filled[0] + 1}, which the header does not "
                               "name (the header ends in empty names: trailing commas?)")
        header = header[:named]
        rows = [rows[0][:named]] + [r[:named] if len(r) > named else r for r in rows[1:]]
    seen: dict[str, int] = {}
    for k, h in enumerate(header, start=1):
        if h in seen:
            raise MapError(f"{path}: column {h!r} appears twice in the header (columns {seen[h]} and {k}); each "
                           "column is named once")
        seen[h] = k
    if "" in seen:
        raise MapError(f"{path}: column {seen['']} of the header has no name; allowed names: "
                       f"{', '.join(REQUIRED + OPTIONAL)}")
    missing = [c for c in REQUIRED if c not in header]
    if "air_flow_gps" not in header and "fuel_flow_gps" not in header:
        missing.append("air_flow_gps (or fuel_flow_gps)")
    if missing:
        raise MapError(f"{path}: missing column(s) {', '.join(missing)}; the header has {', '.join(header)}")
    unknown = [h for h in header if h not in REQUIRED + OPTIONAL]
    if unknown:
        raise MapError(f"{path}: unknown column(s) {', '.join(unknown)}; allowed: {', '.join(REQUIRED + OPTIONAL)}")
    data: dict[str, list[float]] = {h: [] for h in header}
    for i, row in enumerate(rows[1:], start=2):  # file line numbers (header = line 1)
        if len(row) != len(header):
            raise MapError(f"{path}: row {i} has {len(row)} fields, the header has {len(header)}")
        for h, cell in zip(header, row):
            try:
                v = float(cell)
            except ValueError:
                raise MapError(f"{path}: row {i}, column {h}: {cell!r} is not a number") from None
            if not math.isfinite(v):
                raise MapError(f"{path}: row {i}, column {h}: {cell!r} is not a finite number")
            data[h].append(v)
    cols = {h: np.array(v) for h, v in data.items()}
    n_rows = len(rows) - 1
    if "air_flow_gps" not in cols:
        cols["air_flow_gps"] = cols["fuel_flow_gps"] * afr_stoich  # eq. 5.9
    for h, (lo, hi) in PHYSICAL_RANGE.items():
        if h not in cols:
            continue
        bad = np.nonzero((cols[h] < lo) | (cols[h] > hi))[0]
        if bad.size:
            raise MapError(f"{path}: row {bad[0] + 2}, column {h}: {cols[h][bad[0]]:g} is outside [{lo:g}, {hi:g}], "
                           f"what an engine-out stationary point at lambda = 1 can show")
    speeds = np.unique(cols["speed_rpm"])
    if speeds.size < 2:
        raise MapError(f"{path}: too few points: {speeds.size} speed(s) in column speed_rpm, need at least 2")
    for s in speeds:
        idx = np.nonzero(cols["speed_rpm"] == s)[0]
        if idx.size < 3:
            raise MapError(f"{path}: too few points: {idx.size} load(s) at speed_rpm {s:g} (rows "
                           f"{', '.join(str(i + 2) for i in idx)}), need at least 3")
        order = idx[np.argsort(cols["torque_Nm"][idx], kind="stable")]
        tq = cols["torque_Nm"][order]
        air = cols["air_flow_gps"][order]
        for a, b in zip(range(len(order) - 1), range(1, len(order))):
            if tq[b] <= tq[a]:
                raise MapError(f"{path}: column torque_Nm not monotonic at speed_rpm {s:g}: rows "
                               f"{order[a] + 2} and {order[b] + 2} have the same torque {tq[a]:g}")
            if air[b] <= air[a]:
                raise MapError(f"{path}: column air_flow_gps not monotonic at speed_rpm {s:g}: row "
                               f"{order[b] + 2} ({air[b]:g} g/s at {tq[b]:g} Nm) is not above row "
                               f"{order[a] + 2} ({air[a]:g} g/s at {tq[a]:g} Nm)")
    del n_rows
    return StationaryMap(
        path=str(path),
        speed_rpm=cols["speed_rpm"], torque_Nm=cols["torque_Nm"], air_flow_gps=cols["air_flow_gps"],
        co_pct=cols["co_pct"], hc_ppm=cols["hc_ppm"], nox_ppm=cols["nox_ppm"], o2_pct=cols["o2_pct"],
        friction_Nm=cols.get("friction_Nm"), map_kPa=cols.get("map_kPa"),
        exhaust_temperature_C=cols.get("exhaust_temperature_C"),
    )


def _fit_mixing(co_pct: float, hc_ppm_c3: float, y: float, z: float) -> tuple[float, float]:
    """sigma and hc_frac such that chemistry at lambda = 1 gives the table's CO and HC.

    O2 then follows from the element balance (at lambda = 1 every O2 left over is
    matched by CO, H2 and HC not burnt); the table's O2 is kept only for reference.
    """
    target = np.array([co_pct, hc_ppm_c3 * 3.0 / 1e4])  # % ; HC as C1
    lo = np.array([0.0, 0.0])
    hi = np.array([0.4, 0.5])
    p = np.zeros(chem.N_SPECIES)
    d = np.zeros(chem.N_SPECIES)

    def f(v):
        chem.products(1.0, v[0], 0.0, v[1], 0.0, y, z, p)
        chem.dry_fractions(p, d)
        got = np.array([100 * d[chem.CO], 100 * d[chem.HC]])
        return (got - target) / np.maximum(target, 1e-3)

    from scipy.optimize import least_squares  # (scipy.optimize costs ~0.3 s to import: where used)

    x0 = np.clip(np.array([0.05, 3 * hc_ppm_c3 / 1e6 * 7.0]), lo, hi)
    sol = least_squares(f, x0, bounds=(lo, hi), x_scale=np.array([0.05, 0.01]), xtol=1e-12, ftol=1e-12, gtol=1e-12)
    return float(sol.x[0]), float(sol.x[1])


# The air axis's points. Each speed column is piecewise linear in air between the map's own points;
# resampled onto an even axis, a cell that holds one of those points cuts its corner by up to
# (slope change) x (spacing). With the old 48 points (3.4 g/s apart on the shipped map, whose
# 700 rpm column spans 1.6-12 g/s) the engine made 9.88 Nm where its own CSV says 9.45 (700 rpm,
# 27 kPa; found by the bench map round trip). 1024 points (0.15 g/s) bring every map point within
# 0.2 % of the CSV; the lookup stays one division (the axis is even), the tables 128 kB each.
N_AIR = 1024


def build_air_map(m: StationaryMap, displacement_m3: float, y: float, z: float, n_air: int = N_AIR) -> AirMap:
    """Invert each speed column onto a common air-flow axis (eq. 5.10 -> 5.11)."""
    speeds = np.unique(m.speed_rpm)
    air_max_kgps = 1.25 * float(m.air_flow_gps.max()) / 1000.0
    air_axis = np.linspace(0.0, air_max_kgps, n_air)
    shape = (n_air, speeds.size)
    torque = np.empty(shape)
    loss = np.empty(shape)
    co = np.empty(shape)
    o2 = np.empty(shape)
    hc = np.empty(shape)
    nox = np.empty(shape)
    fric = m.friction_Nm if m.friction_Nm is not None else barnes_moss_friction_Nm(m.speed_rpm, displacement_m3)
    for j, s in enumerate(speeds):
        idx = np.nonzero(m.speed_rpm == s)[0]
        idx = idx[np.argsort(m.air_flow_gps[idx])]
        a = m.air_flow_gps[idx] / 1000.0
        tq = m.torque_Nm[idx]
        # linear inside, linear extrapolation outside (Willans line: torque ~ linear in air)
        slope_lo = (tq[1] - tq[0]) / (a[1] - a[0])
        slope_hi = (tq[-1] - tq[-2]) / (a[-1] - a[-2])
        t = np.interp(air_axis, a, tq)
        t = np.where(air_axis < a[0], tq[0] + slope_lo * (air_axis - a[0]), t)
        t = np.where(air_axis > a[-1], tq[-1] + slope_hi * (air_axis - a[-1]), t)
        torque[:, j] = t
        loss[:, j] = np.maximum(np.interp(air_axis, a, fric[idx]), 0.0)
        co[:, j] = np.interp(air_axis, a, m.co_pct[idx])
        o2[:, j] = np.interp(air_axis, a, m.o2_pct[idx])
        hc[:, j] = np.interp(air_axis, a, m.hc_ppm[idx])
        nox[:, j] = np.interp(air_axis, a, m.nox_ppm[idx])
    # the chemistry's spread (sigma) and HC fraction fitted to each map point's CO and HC, then
    # interpolated along its column like the other columns (one fit per map point, not per cell)
    sigma = np.empty(shape)
    hcf = np.empty(shape)
    cache: dict[tuple[float, float], tuple[float, float]] = {}
    for j, s in enumerate(speeds):
        idx = np.nonzero(m.speed_rpm == s)[0]
        idx = idx[np.argsort(m.air_flow_gps[idx])]
        fits = np.empty((idx.size, 2))
        for k, i in enumerate(idx):
            key = (round(float(m.co_pct[i]), 5), round(float(m.hc_ppm[i]), 2))
            if key not in cache:
                cache[key] = _fit_mixing(key[0], key[1], y, z)
            fits[k] = cache[key]
        a = m.air_flow_gps[idx] / 1000.0
        sigma[:, j] = np.interp(air_axis, a, fits[:, 0])
        hcf[:, j] = np.interp(air_axis, a, fits[:, 1])
    return AirMap(
        air_kgps=air_axis, omega_radps=speeds * math.pi / 30.0, torque_Nm=torque, loss_Nm=loss,
        sigma=sigma, hc_frac=hcf, nox_ppm=nox, o2_pct=o2,
    )
