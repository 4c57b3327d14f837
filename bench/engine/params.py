"""Parameters of the SI engine model (SPEC 3 and 16). ``# E`` marks an estimate.

Values without ``# E`` are SAAB B234 data (SPEC 16) or physical constants.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from bench.config import ConfigError, rng
from bench.settings import setting, switched_off

R_AIR = 287.05  # J/(kg K), gas constant of dry air
KAPPA_AIR = 1.4  # ratio of specific heats of air (thesis 5.1)


@dataclass(frozen=True)
class AmbientParams:
    pressure_kPa: float = setting(101.325, lo=50.0, hi=120.0, const='air.p_amb_Pa', scale=1e3)
    temperature_K: float = setting(298.15, lo=230.0, hi=330.0, const='air.t_amb_K')


@dataclass(frozen=True)
class GeometryParams:
    displacement_l: float = setting(2.290, gt=0.0, hi=30.0, const='air.v_d_m3', scale=1e-3)  # B234: 90 x 90 mm, 4 cyl
    cylinders: int = field(default=4, metadata=rng(1, 16))
    compression_ratio: float = setting(10.5, gt=1.0, hi=30.0, const='air.r_c')  # E
    # E: engine part (crank, flywheel); the range: a small motorcycle engine's crank is ~0.01 kg m2
    inertia_kgm2: float = field(default=0.15, metadata=rng(0.01, 100.0))


@dataclass(frozen=True)
class ThrottleParams:
    bore_mm: float = field(default=60.0, metadata=rng(gt=0.0))  # E
    closed_angle_deg: float = field(default=7.0, metadata=rng(0.0, 45.0))  # E: phi0 of the area law
    discharge_coefficient: float = setting(0.8, gt=0.0, hi=1.0, const='air.cd')  # E: C_D
    # E: idle bypass/leak area, calibrated by scripts/synth_b234_map.py so that the
    # unloaded engine idles at 850 rpm with the plate closed
    leak_area_mm2: float = setting(13.36, lo=0.0, hi=1000.0, const='air.leak_area_m2', scale=1e-6)
    # pressure ratio above which the subcritical branch is replaced by its tangent to
    # keep a finite slope at ratio 1 (continuous, zero at 1; no effect on steady flows
    # below this ratio) -- a common MVEM regularisation (Hendricks & Sorenson 1990)
    linear_ratio: float = setting(0.995, lo=0.9, hi=0.9999, const='air.lin_ratio')


@dataclass(frozen=True)
class ManifoldParams:
    # E: manifold + runners (~0.1 s at 2000 rpm)
    volume_l: float = setting(3.0, gt=0.0, hi=100.0, const='air.v_man_m3', scale=1e-3)
    temperature_K: float = setting(298.15, lo=230.0, hi=400.0, const='air.t_man_K')  # E: isothermal, = ambient


@dataclass(frozen=True)
class PumpingParams:
    # E: wide-open-throttle volumetric efficiency over speed (calibrated by the map script)
    eta_v_speed_rpm: tuple[float, ...] = field(default=(600.0, 1000.0, 1500.0, 2000.0, 2500.0, 3000.0, 3800.0, 4500.0,
                                                        5500.0, 6500.0), metadata=rng(gt=0.0, hi=30000.0))
    # (an NA engine's eta_v is below ~1.2 even with tuned runners: Heywood 1988, section 7.6)
    eta_v_wot: tuple[float, ...] = field(default=(0.76, 0.8, 0.84, 0.87, 0.895, 0.915, 0.9456, 0.94, 0.9785, 0.86),
                                         metadata=rng(gt=0.0, hi=1.5))
    # E: exhaust pressure seen by the residual gas; eta_v falls at low manifold pressure as
    # the residual expands (ideal-cycle eta_v ~ (r_c - (p_e/p_i)^(1/kappa)) / (r_c - 1),
    # Heywood 1988, section 6.2), normalised to 1 at p_i = p_e
    exhaust_pressure_kPa: float = setting(104.0, gt=0.0, const='air.pe_residual_Pa', scale=1e3)


@dataclass(frozen=True)
class WallWettingParams:
    """Aquino-type film (thesis eq. 5.12-5.13). X and tau at the reference point,
    scaled with manifold pressure and speed: tau = tau_s (p/p_ref)^a (n_ref/n)^b,
    X = x + x_per_kPa (p - p_ref)."""

    # thesis app. E baseline
    x: float = setting(0.3, lo=0.0, hi=0.95, const='film.x', live=True, source='thesis eq. 5.12, app. E baseline',
                       doc='wall-wetting fraction X at p_ref (eq. 5.12)')
    # thesis baseline; 0.5 s variant
    tau_s: float = setting(1.0, gt=0.0, hi=60.0, const='film.tau_s', live=True,
                           source='thesis eq. 5.12, app. E baseline',
                           doc='wall-wetting film time constant tau at p_ref, n_ref (eq. 5.12)')
    p_ref_kPa: float = setting(50.0, gt=0.0, const='film.p_ref_Pa', scale=1e3)  # E
    speed_ref_rpm: float = setting(2000.0, gt=0.0, const='film.speed_ref_rpm')  # E
    # E: >0 -> tau rises with MAP
    tau_map_exponent: float = setting(0.0, lo=-3.0, hi=3.0, const='film.tau_map_exponent', live=True, source='estimate',
                                      doc='tau ~ (p/p_ref)^a: exponent a')
    # E: >0 -> tau falls with speed
    tau_speed_exponent: float = setting(0.0, lo=-3.0, hi=3.0, const='film.tau_speed_exponent', live=True,
                                        source='estimate', doc='tau ~ (n_ref/n)^b: exponent b')
    # E: >0 -> X rises with MAP
    x_per_kPa: float = setting(0.0, lo=-0.05, hi=0.05, const='film.x_per_Pa', scale=1e-3, live=True, source='estimate',
                               doc='slope of X over manifold pressure')


@dataclass(frozen=True)
class LambdaPathParams:
    """The three lambda delays (thesis eq. 5.15-5.19)."""

    # E: port -> sensor (eq. 5.18)
    exhaust_volume_l: float = setting(1.0, gt=0.0, const='exhaust.volume_to_sensor_m3', scale=1e-3)
    # E: gas in the pipe
    exhaust_temperature_K: float = setting(900.0, lo=300.0, hi=1500.0, const='exhaust.temperature_K')
    # the density rho of the plug-flow delay t = V rho / m_dot (eq. 5.18): "exhaust" the pipe's gas,
    # p M / (R T) at exhaust_temperature_K (the delay falls with load); "inlet_manifold" as the thesis
    # prints it, p_im / (R T_im) (the delay nearly independent of load, V then an effective volume)
    plug_flow_density: Literal["exhaust", "inlet_manifold"] = setting(
        "exhaust", const='exhaust.plug_inlet_manifold', codes=('exhaust', 'inlet_manifold'), source="eq. 5.18")
    exhaust_backpressure_kPa: float = field(default=2.0, metadata=rng(0.0, 100.0))  # E: above ambient
    # E: switching sensor (eq. 5.19)
    sensor_tau_s: float = setting(0.1, gt=0.0, hi=5.0, const='ecu.sensor_tau_s', live=True,
                                  source='thesis eq. 5.19 (estimate)',
                                  doc='switching lambda sensor time constant (eq. 5.19)')
    sensor_switch_lambda: float = setting(1.0, lo=0.8, hi=1.2, const='ecu.switch_lambda')


@dataclass(frozen=True)
class LambdaControlParams:
    """Switching closed-loop controller (appendix E pseudo code): ramp, jump at a switch, limit."""

    enabled: bool = setting(True, const='ecu.closed_loop')
    # E
    ramp_per_s: float = setting(0.1, lo=0.0, hi=10.0, const='ecu.ramp_per_s', live=True,
                                source='thesis app. E (estimate)', doc='lambda controller ramp rate (app. E)')
    # E
    jump: float = setting(0.02, lo=0.0, hi=0.5, const='ecu.jump', live=True, source='thesis app. E (estimate)',
                          doc='lambda controller jump at a sensor switch (app. E)')
    # E
    limit: float = setting(0.25, lo=0.0, hi=0.9, const='ecu.limit', live=True, source='estimate',
                           doc='lambda controller correction limit')


@dataclass(frozen=True)
class AccelEnrichmentParams:
    """Extra fuel proportional to the rise rate of the ECU's load signal (MAP), decaying."""

    enabled: bool = setting(False, const='ecu.enrichment')  # thesis model had none (app. E "Step up")
    gain_per_kPa_per_s: float = setting(0.002, lo=0.0, hi=1.0, const='ecu.enrichment_gain_s_per_Pa', scale=1e-3)  # E
    tau_s: float = setting(0.3, gt=0.0, const='ecu.enrichment_tau_s')  # E
    max_fraction: float = setting(0.3, lo=0.0, hi=2.0, const='ecu.enrichment_max')  # E


@dataclass(frozen=True)
class DecelFuelCutParams:
    """Deceleration fuel cut-off (thesis 6.6): no fuel while the throttle is closed above a speed."""

    enabled: bool = setting(False, const='ecu.fuel_cut')
    # E: 'closed' within 1 deg of stop
    throttle_max_deg: float = setting(8.0, lo=0.0, hi=90.0, const='ecu.fuel_cut_throttle_deg')
    # E: cut above this
    min_speed_rpm: float = setting(1500.0, lo=0.0, hi=10000.0, const='ecu.fuel_cut_min_rad_s', scale=math.pi,
                                   divide=30.0)
    # E: resume below this
    resume_speed_rpm: float = setting(1200.0, lo=0.0, hi=10000.0, const='ecu.fuel_cut_resume_rad_s', scale=math.pi,
                                      divide=30.0)


@dataclass(frozen=True)
class EcuParams:
    air_estimate: Literal["speed_density", "hot_wire"] = setting("speed_density", const='ecu.hot_wire',
                                                                 codes=('speed_density', 'hot_wire'))
    hot_wire_tau_s: float = setting(0.02, gt=0.0, hi=1.0, const='ecu.hot_wire_tau_s')  # E: hot-wire meter lag
    eta_v_error: float = setting(1.0, lo=0.5, hi=1.5, const='ecu.eta_v_error')  # ECU eta_v table / true eta_v
    fuel_scale: float = setting(1.0, lo=0.5, hi=1.5, const='ecu.fuel_scale')  # injector flow error
    lambda_control: LambdaControlParams = LambdaControlParams()
    accel_enrichment: AccelEnrichmentParams = AccelEnrichmentParams()
    decel_fuel_cut: DecelFuelCutParams = DecelFuelCutParams()


@dataclass(frozen=True)
class FuelParams:
    h_to_c: float = setting(1.87, lo=1.0, hi=4.0, const='exhaust.fuel_y')  # CH1.87
    o_to_c: float = setting(0.0, lo=0.0, hi=1.0, const='exhaust.fuel_z')  # 0 for gasoline; ethanol blends > 0
    # lower heating value: the engine's brake efficiency (engine.efficiency) and the map script's
    # indicated work (scripts/synth_b234_map.py)
    lhv_MJ_per_kg: float = setting(43.0, gt=0.0, hi=150.0, const='torque.lhv_J_per_kg', scale=1e6)


@dataclass(frozen=True)
class TorqueParams:
    """Lambda correction of torque (app. E eq. 10, Fig. 5.3); all E."""

    rich_peak_lambda: float = setting(0.88, lo=0.6, hi=1.0, const='torque.rich_peak_lambda')  # E
    rich_peak_gain: float = setting(0.04, lo=0.0, hi=0.2, const='torque.rich_peak_gain')  # E
    lean_efficiency_gain: float = setting(0.3, lo=0.0, hi=1.0, const='torque.lean_gain')  # E
    misfire_lambda: float = setting(1.5, lo=1.1, hi=3.0, const='torque.misfire_lambda')  # E: 50 % misfire
    misfire_width: float = setting(0.04, gt=0.0, hi=0.5, const='torque.misfire_width')  # E
    # E: the rich limit: a charge richer than about lambda 0.5-0.6 does not ignite in an SI engine
    # (cold-start enrichment stays above it); 50 % misfire here, logistic width below
    misfire_rich_lambda: float = setting(0.55, lo=0.0, hi=0.9, const='torque.misfire_rich_lambda')
    misfire_rich_width: float = setting(0.03, gt=0.0, hi=0.5, const='torque.misfire_rich_width')  # E


@dataclass(frozen=True)
class EmissionParams:
    """Lambda corrections of HC and NOx (Heywood ch. 11 shapes); all E."""

    nox_peak_lambda: float = setting(1.08, lo=0.9, hi=1.3, const='exhaust.nox_peak_lambda')  # E
    nox_rich_width: float = setting(0.2, gt=0.0, const='exhaust.nox_rich_width')  # E
    nox_lean_width: float = setting(0.3, gt=0.0, const='exhaust.nox_lean_width')  # E
    # E: +250 % per unit lambda rich
    hc_rich_slope: float = setting(2.5, lo=0.0, hi=20.0, const='exhaust.hc_rich_slope')
    hc_lean_dip: float = setting(0.2, lo=0.0, hi=0.9, const='exhaust.hc_lean_dip')  # E: -20 % at lambda 1.15


@dataclass(frozen=True)
class CrankParams:
    # E
    stall_speed_rpm: float = setting(350.0, lo=0.0, hi=2000.0, const='crank.stall_omega', scale=math.pi, divide=30.0)
    # E: a speed the engine cannot reach (the B234 revs to ~6500 rpm; the map ends there): beyond it
    # the run stops as a numerical fault (a runaway or a step too large for the inertia)
    max_speed_rpm: float = setting(9000.0, gt=0.0, hi=30000.0, const='crank.max_omega', scale=math.pi, divide=30.0)
    # E: the speed a restart (``Engine.restart``, the CAN run-control "restart") brings the engine
    # to: the starter cranks it, it fires and runs up; above the stall speed, about the B234's idle
    start_speed_rpm: float = field(default=850.0, metadata=rng(gt=0.0, hi=3000.0))

    def __post_init__(self) -> None:
        if self.start_speed_rpm <= self.stall_speed_rpm:
            raise ConfigError(f"engine.crank.start_speed_rpm ({self.start_speed_rpm:g}) must exceed "
                              f"engine.crank.stall_speed_rpm ({self.stall_speed_rpm:g}): a restarted engine would "
                              "stall again at once")


@dataclass(frozen=True)
class EngineParams:
    map_csv: str = ""  # stationary table (CSV); empty: the shipped synthesized B234 map
    ambient: AmbientParams = AmbientParams()
    geometry: GeometryParams = GeometryParams()
    throttle: ThrottleParams = ThrottleParams()
    manifold: ManifoldParams = ManifoldParams()
    pumping: PumpingParams = PumpingParams()
    wall_wetting: WallWettingParams = WallWettingParams()
    lambda_path: LambdaPathParams = LambdaPathParams()
    ecu: EcuParams = EcuParams()
    fuel: FuelParams = FuelParams()
    torque: TorqueParams = TorqueParams()
    emissions: EmissionParams = EmissionParams()
    crank: CrankParams = CrankParams()
    # the engine type (SPEC 21): 'diesel' selects the Diesel and its table diesel.* (it shares
    # ambient and crank with this one)
    kind: Literal["si", "diesel"] = "si"

    def unread(self, p) -> dict[str, str]:
        """The ECU's choices and switched-off functions make their keys moot."""
        ecu = self.ecu
        out = {}
        if ecu.air_estimate != "hot_wire":
            out["engine.ecu.hot_wire_tau_s"] = ("engine.ecu.air_estimate = 'speed_density': the ECU has no air meter "
                                                "(air_estimate = 'hot_wire' reads it)")
        for name, what in (("lambda_control", "the ECU's lambda loop is open"),
                           ("accel_enrichment", "the ECU has no acceleration enrichment"),
                           ("decel_fuel_cut", "the ECU has no deceleration fuel cut-off")):
            if not getattr(ecu, name).enabled:
                out.update(switched_off(f"engine.ecu.{name}", getattr(ecu, name), what))
        return out

    def __post_init__(self) -> None:
        p = self.pumping
        if len(p.eta_v_speed_rpm) != len(p.eta_v_wot) or len(p.eta_v_wot) < 2:
            raise ValueError(
                "pumping.eta_v_speed_rpm and pumping.eta_v_wot must have the same length (>= 2), "
                f"got {len(p.eta_v_speed_rpm)} and {len(p.eta_v_wot)}"
            )
        if any(b <= a for a, b in zip(p.eta_v_speed_rpm, p.eta_v_speed_rpm[1:])):
            raise ValueError("pumping.eta_v_speed_rpm must be strictly increasing")
