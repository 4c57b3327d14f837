"""The ICE's best-efficiency line from the engine's own stationary map (app. F, Fig. 7).

For every power level the operating point (speed, torque) of least fuel flow: the engine's air map
(``SIEngine.tables``: torque at lambda = 1 over air flow and speed) is inverted at each speed of a
fine grid for the torque P / omega, the fuel flow is air / AFR_stoich, and the speed of least fuel
is taken. Points above the full-load torque are left out. The line is tabulated over power for the
compiled step (speed, torque, efficiency at each power).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

RPM = math.pi / 30.0


@dataclass(frozen=True)
class Line:
    power_W: np.ndarray
    speed_rpm: np.ndarray
    torque_Nm: np.ndarray
    efficiency: np.ndarray
    speed_axis_rpm: np.ndarray  # full-load torque over speed (the torque limit the step uses)
    max_torque_Nm: np.ndarray


def torque_air_column(engine, omega: float) -> tuple[np.ndarray, np.ndarray]:
    """(air axis kg/s, torque at lambda = 1) at ``omega`` (linear between the map's speed columns)."""
    tb = engine.tables
    w = np.asarray(tb.omega)
    j = int(np.clip(np.searchsorted(w, omega) - 1, 0, len(w) - 2))
    f = float(np.clip((omega - w[j]) / (w[j + 1] - w[j]), 0.0, 1.0))
    return np.asarray(tb.air), (1 - f) * np.asarray(tb.torque)[:, j] + f * np.asarray(tb.torque)[:, j + 1]


def air_for_torque(air: np.ndarray, tq: np.ndarray, torque_Nm: float) -> float | None:
    """The air flow of the map column (``torque_air_column``) that gives ``torque_Nm`` (linear
    between the map's rows); None where the column does not reach it. At zero torque: the air of
    the zero-torque point."""
    t_use = max(torque_Nm, 1e-3)
    k = int(np.argmax(tq >= t_use)) if np.any(tq >= t_use) else -1
    if k <= 0:
        return None
    return float(air[k - 1] + (t_use - tq[k - 1]) * (air[k] - air[k - 1]) / (tq[k] - tq[k - 1]))


def efficiency_map(engine, min_speed_rpm: float, max_speed_rpm: float, n_speed: int = 30,
                   n_torque: int = 40) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(speeds rpm, torques Nm, brake efficiency [speed, torque]) of the engine's stationary map:
    P / (air / AFR_stoich x LHV); above full load the full-load point's."""
    lhv = float(engine.params.fuel.lhv_MJ_per_kg) * 1e6
    afs = float(engine.afs)
    speeds = np.linspace(min_speed_rpm, max_speed_rpm, n_speed)
    torques = np.linspace(0.0, max(engine.max_torque_Nm(float(n)) for n in speeds), n_torque)
    eta = np.zeros((n_speed, n_torque))
    for i, n in enumerate(speeds):
        air, tq = torque_air_column(engine, float(n) * RPM)
        last = 0.0
        for j, t in enumerate(torques):
            a = air_for_torque(air, tq, float(t))
            if a is not None and a > 0.0:
                last = t * n * RPM / (a / afs * lhv)
            eta[i, j] = last
    return speeds, torques, eta


def best_efficiency_line(engine, min_speed_rpm: float, max_speed_rpm: float, max_power_W: float,
                         n_speed: int = 60, n_power: int = 120) -> Line:
    lhv = float(engine.params.fuel.lhv_MJ_per_kg) * 1e6
    afs = float(engine.afs)
    speeds = np.linspace(min_speed_rpm, max_speed_rpm, n_speed)
    tmax = np.array([0.97 * engine.max_torque_Nm(float(n)) for n in speeds])  # 3 % below full load (E)
    p_top = min(max_power_W, float(np.max(tmax * speeds * RPM)))
    powers = np.linspace(0.0, p_top, n_power)
    cols = [torque_air_column(engine, float(n) * RPM) for n in speeds]
    out_n, out_t, out_eta = [], [], []
    for p in powers:
        best = None
        for n, tm, (air, tq) in zip(speeds, tmax, cols):
            t = p / (n * RPM)
            if t > tm:
                continue
            a = air_for_torque(air, tq, t)
            if a is None:
                continue
            fuel = a / afs
            if best is None or fuel < best[0]:
                best = (fuel, n, t)
        if best is None:
            break
        fuel, n, t = best
        out_n.append(n)
        out_t.append(t)
        out_eta.append(p / (fuel * lhv) if fuel > 0 else 0.0)
    m = len(out_n)
    return Line(powers[:m].copy(), np.array(out_n), np.array(out_t), np.array(out_eta), speeds, tmax)


def scaled_line(line: Line, scale: float) -> Line:
    """The line of the engine scaled by cylinders (app. F 4.1.2): power and torque times ``scale``
    at the same speeds and efficiencies."""
    return Line(line.power_W * scale, line.speed_rpm, line.torque_Nm * scale, line.efficiency, line.speed_axis_rpm,
                line.max_torque_Nm * scale)
