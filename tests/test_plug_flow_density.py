"""Eq. 5.18's density (engine.lambda_path.plug_flow_density): the plug-flow delay t = V rho / m_dot
with rho the inlet manifold's (the thesis as printed) or the exhaust gas's (the bench's default)."""

from __future__ import annotations

import pytest

from bench.config import ConfigError
from bench.engine.model import SIEngine
from bench.engine.params import EngineParams, LambdaPathParams
from bench.params import load_params

SPEED_RPM = 2000.0


def engine_with(density: str) -> SIEngine:
    return SIEngine(EngineParams(lambda_path=LambdaPathParams(plug_flow_density=density)))


def steady_delay_s(e: SIEngine, torque_Nm: float) -> float:
    """The plug-flow delay the engine's step gives in the steady state of (2000 rpm, torque)."""
    e.reset(SPEED_RPM, torque_Nm=torque_Nm)
    return e.transport_delay_s


@pytest.fixture(scope="module")
def inlet() -> SIEngine:
    return engine_with("inlet_manifold")


@pytest.fixture(scope="module")
def exhaust() -> SIEngine:
    return engine_with("exhaust")


def test_inlet_manifold_density_delay_is_eq_5_18(inlet):
    """t = V p_im / (R T_im) / m_exhaust at the step's own manifold pressure and exhaust flow."""
    t = steady_delay_s(inlet, 75.0)
    k = inlet.constants
    p_im = inlet.state.manifold_pressure_Pa
    m_exh = (inlet.y.air_flow_gps + inlet.y.fuel_cylinder_gps) * 1e-3
    assert t == pytest.approx(k.exhaust.volume_to_sensor_m3 * p_im / k.air.rt_man / m_exh, rel=1e-6)


def test_thesis_density_makes_the_delay_nearly_load_independent(inlet):
    """With rho_im the delay is V / (the displaced volume flow eta_v V_d n / 120 (1 + F/A)): the
    load enters only through eta_v. The B234 (2.29 l) at 2000 rpm displaces 0.0382 m3/s, so
    1 l takes 26 ms at eta_v = 1 and 44 ms at eta_v = 0.6 -- the bracket an NA engine's eta_v lies in
    (Heywood 1988, 6.2)."""
    t20, t180 = steady_delay_s(inlet, 20.0), steady_delay_s(inlet, 180.0)
    displaced_m3ps = 2.290e-3 * SPEED_RPM / 120.0
    for t in (t20, t180):
        assert 1e-3 / displaced_m3ps <= t <= 1e-3 / (0.6 * displaced_m3ps)
    assert abs(t20 / t180 - 1.0) < 0.2  # 9x the load, the delay within 20 %


def test_exhaust_density_delay_falls_with_load(exhaust):
    """With the exhaust gas's density (fixed 900 K, pressure near ambient) rho is the same at every
    load, so t ~ 1 / m_dot: the delay falls about as the flow rises."""
    t20, t180 = steady_delay_s(exhaust, 20.0), steady_delay_s(exhaust, 180.0)
    m20 = steady_flow(exhaust, 20.0)
    m180 = steady_flow(exhaust, 180.0)
    assert t20 > 2.5 * t180
    assert t20 / t180 == pytest.approx(m180 / m20, rel=0.02)  # (the molar mass differs a little)


def steady_flow(e: SIEngine, torque_Nm: float) -> float:
    e.reset(SPEED_RPM, torque_Nm=torque_Nm)
    return e.y.air_flow_gps + e.y.fuel_cylinder_gps


def test_default_is_the_exhaust_density():
    assert LambdaPathParams().plug_flow_density == "exhaust"


def test_a_density_not_allowed_is_an_error_naming_both():
    with pytest.raises(ConfigError) as err:
        load_params("step_up", ["engine.lambda_path.plug_flow_density=outlet"])
    assert "plug_flow_density" in str(err.value) and "inlet_manifold" in str(err.value)
