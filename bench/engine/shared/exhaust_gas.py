"""The exhaust gas both engines hand on (their step's last lines): its dry readings (the analyser's
and the sensors' basis) and its density at the pipe (the plug flow to the lambda sensor, thesis
eq. 5.17-5.18, ``bench.engine.shared.lambda_path``)."""

from __future__ import annotations

import numpy as np

from bench._jit import njit
from bench.gas import CO, CO2, H2, HC, NOX, O2, R_J_PER_MOLK, dry_reading


@njit(cache=True, inline="always")
def dry_readings(x: np.ndarray, y) -> None:
    """The dry exhaust values of wet fractions ``x`` into ``y`` (``bench.gas.dry_reading``): CO,
    CO2, O2, H2 in %, HC in ppm C3, NOx in ppm."""
    y.co_pct = dry_reading(x, CO)
    y.co2_pct = dry_reading(x, CO2)
    y.hc_ppm = dry_reading(x, HC)
    y.nox_ppm = dry_reading(x, NOX)
    y.o2_pct = dry_reading(x, O2)
    y.h2_pct = dry_reading(x, H2)


@njit(cache=True)
def density_kgpm3(molar_mass_kgpmol: float, x) -> float:
    """Exhaust density at the pipe, p M / (R T)."""
    return x.pressure_Pa * molar_mass_kgpmol / (R_J_PER_MOLK * x.temperature_K)
