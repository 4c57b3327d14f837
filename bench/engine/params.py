"""Parameters of the SI engine model (SPEC 3 and 16). ``# E`` marks an estimate.

Values without ``# E`` are SAAB B234 data (SPEC 16) or physical constants.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from bench.config import ConfigError, rng
from bench.engine_ci.params import DieselParams

R_AIR = 287.05  # J/(kg K), gas constant of dry air
KAPPA_AIR = 1.4  # ratio of specific heats of air (thesis 5.1)


@dataclass(frozen=True)
class AmbientParams:
    pressure_kPa: float = field(default=101.325, metadata=rng(50.0, 120.0))
    temperature_K: float = field(default=298.15, metadata=rng(230.0, 330.0))


@dataclass(frozen=True)
class GeometryParams:
    displacement_l: float = field(default=2.290, metadata=rng(gt=0.0, hi=30.0))  # B234: 90 x 90 mm, 4 cyl
    cylinders: int = field(default=4, metadata=rng(1, 16))
    compression_ratio: float = field(default=10.5, metadata=rng(gt=1.0, hi=30.0))  # E
    # E: engine part (crank, flywheel); the range: a small motorcycle engine's crank is ~0.01 kg m2
    inertia_kgm2: float = field(default=0.15, metadata=rng(0.01, 100.0))


@dataclass(frozen=True)
class ThrottleParams:
    bore_mm: float = field(default=60.0, metadata=rng(gt=0.0))  # E
    closed_angle_deg: float = field(default=7.0, metadata=rng(0.0, 45.0))  # E: phi0 of the area law
    discharge_coefficient: float = field(default=0.8, metadata=rng(gt=0.0, hi=1.0))  # E: C_D
    # E: idle bypass/leak area, calibrated by scripts/synth_b234_map.py so that the
    # unloaded engine idles at 850 rpm with the plate closed
    leak_area_mm2: float = field(default=13.36, metadata=rng(0.0, 1000.0))
    # pressure ratio above which the subcritical branch is replaced by its tangent to
    # keep a finite slope at ratio 1 (continuous, zero at 1; no effect on steady flows
    # below this ratio) -- a common MVEM regularisation (Hendricks & Sorenson 1990)
    linear_ratio: float = field(default=0.995, metadata=rng(0.9, 0.9999))


@dataclass(frozen=True)
class ManifoldParams:
    volume_l: float = field(default=3.0, metadata=rng(gt=0.0, hi=100.0))  # E: manifold + runners (~0.1 s at 2000 rpm)
    temperature_K: float = field(default=298.15, metadata=rng(230.0, 400.0))  # E: isothermal, = ambient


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
    exhaust_pressure_kPa: float = field(default=104.0, metadata=rng(gt=0.0))


@dataclass(frozen=True)
class WallWettingParams:
    """Aquino-type film (thesis eq. 5.12-5.13). X and tau at the reference point,
    scaled with manifold pressure and speed: tau = tau_s (p/p_ref)^a (n_ref/n)^b,
    X = x + x_per_kPa (p - p_ref)."""

    x: float = field(default=0.3, metadata=rng(0.0, 0.95))  # thesis app. E baseline
    tau_s: float = field(default=1.0, metadata=rng(gt=0.0, hi=60.0))  # thesis baseline; 0.5 s variant
    p_ref_kPa: float = field(default=50.0, metadata=rng(gt=0.0))  # E
    speed_ref_rpm: float = field(default=2000.0, metadata=rng(gt=0.0))  # E
    tau_map_exponent: float = field(default=0.0, metadata=rng(-3.0, 3.0))  # E: >0 -> tau rises with MAP
    tau_speed_exponent: float = field(default=0.0, metadata=rng(-3.0, 3.0))  # E: >0 -> tau falls with speed
    x_per_kPa: float = field(default=0.0, metadata=rng(-0.05, 0.05))  # E: >0 -> X rises with MAP


@dataclass(frozen=True)
class LambdaPathParams:
    """The three lambda delays (thesis eq. 5.15-5.19)."""

    exhaust_volume_l: float = field(default=1.0, metadata=rng(gt=0.0))  # E: port -> sensor (eq. 5.18)
    exhaust_temperature_K: float = field(default=900.0, metadata=rng(300.0, 1500.0))  # E: gas in the pipe
    # the density rho of the plug-flow delay t = V rho / m_dot (eq. 5.18): "exhaust" the pipe's gas,
    # p M / (R T) at exhaust_temperature_K (the delay falls with load); "inlet_manifold" as the thesis
    # prints it, p_im / (R T_im) (the delay nearly independent of load, V then an effective volume)
    plug_flow_density: Literal["exhaust", "inlet_manifold"] = "exhaust"
    exhaust_backpressure_kPa: float = field(default=2.0, metadata=rng(0.0, 100.0))  # E: above ambient
    sensor_tau_s: float = field(default=0.1, metadata=rng(gt=0.0, hi=5.0))  # E: switching sensor (eq. 5.19)
    sensor_switch_lambda: float = field(default=1.0, metadata=rng(0.8, 1.2))


@dataclass(frozen=True)
class LambdaControlParams:
    """Switching closed-loop controller (appendix E pseudo code): ramp, jump at a switch, limit."""

    enabled: bool = True
    ramp_per_s: float = field(default=0.1, metadata=rng(0.0, 10.0))  # E
    jump: float = field(default=0.02, metadata=rng(0.0, 0.5))  # E
    limit: float = field(default=0.25, metadata=rng(0.0, 0.9))  # E


@dataclass(frozen=True)
class AccelEnrichmentParams:
    """Extra fuel proportional to the rise rate of the ECU's load signal (MAP), decaying."""

    enabled: bool = False  # thesis model had none (app. E "Step up")
    gain_per_kPa_per_s: float = field(default=0.002, metadata=rng(0.0, 1.0))  # E
    tau_s: float = field(default=0.3, metadata=rng(gt=0.0))  # E
    max_fraction: float = field(default=0.3, metadata=rng(0.0, 2.0))  # E


@dataclass(frozen=True)
class DecelFuelCutParams:
    """Deceleration fuel cut-off (thesis 6.6): no fuel while the throttle is closed above a speed."""

    enabled: bool = False
    throttle_max_deg: float = field(default=8.0, metadata=rng(0.0, 90.0))  # E: 'closed' within 1 deg of stop
    min_speed_rpm: float = field(default=1500.0, metadata=rng(0.0, 10000.0))  # E: cut above this
    resume_speed_rpm: float = field(default=1200.0, metadata=rng(0.0, 10000.0))  # E: resume below this


@dataclass(frozen=True)
class EcuParams:
    air_estimate: Literal["speed_density", "hot_wire"] = "speed_density"
    hot_wire_tau_s: float = field(default=0.02, metadata=rng(gt=0.0, hi=1.0))  # E: hot-wire meter lag
    eta_v_error: float = field(default=1.0, metadata=rng(0.5, 1.5))  # ECU eta_v table / true eta_v
    fuel_scale: float = field(default=1.0, metadata=rng(0.5, 1.5))  # injector flow error
    lambda_control: LambdaControlParams = LambdaControlParams()
    accel_enrichment: AccelEnrichmentParams = AccelEnrichmentParams()
    decel_fuel_cut: DecelFuelCutParams = DecelFuelCutParams()


@dataclass(frozen=True)
class FuelParams:
    h_to_c: float = field(default=1.87, metadata=rng(1.0, 4.0))  # CH1.87
    o_to_c: float = field(default=0.0, metadata=rng(0.0, 1.0))  # 0 for gasoline; ethanol blends > 0
    # lower heating value: the engine's brake efficiency (engine.efficiency) and the map script's
    # indicated work (scripts/synth_b234_map.py)
    lhv_MJ_per_kg: float = field(default=43.0, metadata=rng(gt=0.0, hi=150.0))


@dataclass(frozen=True)
class TorqueParams:
    """Lambda correction of torque (app. E eq. 10, Fig. 5.3); all E."""

    rich_peak_lambda: float = field(default=0.88, metadata=rng(0.6, 1.0))  # E
    rich_peak_gain: float = field(default=0.04, metadata=rng(0.0, 0.2))  # E
    lean_efficiency_gain: float = field(default=0.3, metadata=rng(0.0, 1.0))  # E
    misfire_lambda: float = field(default=1.5, metadata=rng(1.1, 3.0))  # E: 50 % misfire
    misfire_width: float = field(default=0.04, metadata=rng(gt=0.0, hi=0.5))  # E
    # E: the rich limit: a charge richer than about lambda 0.5-0.6 does not ignite in an SI engine
    # (cold-start enrichment stays above it); 50 % misfire here, logistic width below
    misfire_rich_lambda: float = field(default=0.55, metadata=rng(0.0, 0.9))
    misfire_rich_width: float = field(default=0.03, metadata=rng(gt=0.0, hi=0.5))  # E


@dataclass(frozen=True)
class EmissionParams:
    """Lambda corrections of HC and NOx (Heywood ch. 11 shapes); all E."""

    nox_peak_lambda: float = field(default=1.08, metadata=rng(0.9, 1.3))  # E
    nox_rich_width: float = field(default=0.2, metadata=rng(gt=0.0))  # E
    nox_lean_width: float = field(default=0.3, metadata=rng(gt=0.0))  # E
    hc_rich_slope: float = field(default=2.5, metadata=rng(0.0, 20.0))  # E: +250 % per unit lambda rich
    hc_lean_dip: float = field(default=0.2, metadata=rng(0.0, 0.9))  # E: -20 % at lambda 1.15


@dataclass(frozen=True)
class CrankParams:
    stall_speed_rpm: float = field(default=350.0, metadata=rng(0.0, 2000.0))  # E
    # E: a speed the engine cannot reach (the B234 revs to ~6500 rpm; the map ends there): beyond it
    # the run stops as a numerical fault (a runaway or a step too large for the inertia)
    max_speed_rpm: float = field(default=9000.0, metadata=rng(gt=0.0, hi=30000.0))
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
    # --- issue 15: the engine type (SPEC 21); the Diesel's own parameters (ambient and crank shared)
    kind: Literal["si", "diesel"] = "si"
    diesel: DieselParams = DieselParams()

    def __post_init__(self) -> None:
        p = self.pumping
        if len(p.eta_v_speed_rpm) != len(p.eta_v_wot) or len(p.eta_v_wot) < 2:
            raise ValueError(
                "pumping.eta_v_speed_rpm and pumping.eta_v_wot must have the same length (>= 2), "
                f"got {len(p.eta_v_speed_rpm)} and {len(p.eta_v_wot)}"
            )
        if any(b <= a for a, b in zip(p.eta_v_speed_rpm, p.eta_v_speed_rpm[1:])):
            raise ValueError("pumping.eta_v_speed_rpm must be strictly increasing")
