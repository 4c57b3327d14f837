"""Parameters of the Diesel (CI) engine of thesis chapter 4 (SPEC 21), ``diesel.*``.

The thesis gives the model's structure (eqs. 4.1-4.16) and says its data come from "a 2.5 liter
passenger car Diesel engine" (Fig. 4.1) but prints no numbers. Every value here is therefore an
estimate (``# E``) for a generic 2.5 l, 4-cylinder, turbocharged, intercooled, cooled-EGR
passenger-car Diesel of the thesis's time (VW/Audi 2.5 TDI, BMW 2.5 d class: ~300 Nm, ~100 kW),
except physical constants. Rated figures of the shipped engine (met at full load,
tests/test_engine_ci.py): 300 Nm from 1900 to 2500 rpm, 100 kW at 4000 rpm.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from bench.config import ConfigError, rng
from bench.settings import setting, switched_off

LHV_DIESEL_MJ_PER_KG = 42.8  # lower heating value of Diesel fuel (EN 590 typical)
AFS_DIESEL = 14.5  # stoichiometric air/fuel ratio of Diesel fuel (CH1.85)
H_TO_C_DIESEL = 1.85  # H/C of Diesel fuel


@dataclass(frozen=True)
class DieselGeometryParams:
    displacement_l: float = field(default=2.5, metadata=rng(gt=0.0, hi=30.0))  # thesis: 2.5 l
    cylinders: int = field(default=4, metadata=rng(1, 16))  # E
    inertia_kgm2: float = field(default=0.18, metadata=rng(0.01, 100.0))  # E: crank + dual-mass flywheel


@dataclass(frozen=True)
class DieselAirPathParams:
    """The volumes and restrictions of the emptying-and-filling model (eqs. 4.1-4.5)."""
    intercooler_volume_l: float = field(default=4.0, metadata=rng(gt=0.0, hi=100.0))  # E: pipes + cooler
    intercooler_effectiveness: float = field(default=0.8, metadata=rng(0.0, 1.0))  # E
    coolant_temperature_K: float = field(default=0.0, metadata=rng(0.0, 400.0))  # 0: ambient (air-to-air cooler)
    # E: the "virtual area restriction" after the compressor (thesis, after eq. 4.8)
    compressor_restriction_mm2: float = field(default=2500.0, metadata=rng(gt=0.0, hi=1e5))
    # E: intercooler -> inlet manifold, "implemented as a throttle body" (thesis 4.3, item 2), fixed
    intercooler_outlet_mm2: float = field(default=2500.0, metadata=rng(gt=0.0, hi=1e5))
    inlet_manifold_volume_l: float = field(default=2.5, metadata=rng(gt=0.0, hi=100.0))  # E
    exhaust_manifold_volume_l: float = field(default=1.2, metadata=rng(gt=0.0, hi=100.0))  # E
    turbine_outlet_backpressure_kPa: float = field(default=5.0, metadata=rng(0.0, 100.0))  # E: pipe + silencer
    discharge_coefficient: float = field(default=0.9, metadata=rng(gt=0.0, hi=1.0))  # E
    # the restrictions' (throttle equation 5.1-5.3) regularisation: above this pressure ratio the
    # subcritical branch is replaced by its secant to 0 (a finite slope at ratio 1); the SI
    # throttle's value and range (engine.throttle.linear_ratio, Hendricks & Sorenson 1990)
    linear_ratio: float = field(default=0.995, metadata=rng(0.9, 0.9999))
    # E: eta_v over speed and BMEP (Fig. 4.1's shape: highest at mid speed, falling with BMEP at
    # low speed as the exhaust back-pressure of the turbine rises); rows: speed, columns: BMEP
    eta_v_speed_rpm: tuple[float, ...] = field(default=(800.0, 1500.0, 2500.0, 3500.0, 4500.0),
                                               metadata=rng(gt=0.0, hi=10000.0))
    eta_v_bmep_bar: tuple[float, ...] = field(default=(0.0, 5.0, 10.0, 16.0), metadata=rng(0.0, 40.0))
    eta_v: tuple[float, ...] = field(default=(0.86, 0.85, 0.84, 0.83,
                                              0.90, 0.89, 0.88, 0.87,
                                              0.92, 0.92, 0.91, 0.90,
                                              0.91, 0.91, 0.90, 0.89,
                                              0.87, 0.87, 0.86, 0.85), metadata=rng(0.1, 1.5))
    cycle_substep_s: float = field(default=1e-4, metadata=rng(1e-6, 1e-2))  # gas volumes' explicit sub-step


@dataclass(frozen=True)
class TurboParams:
    """Turbocharger (eqs. 4.6-4.12). Maps: CSV files in the schema of bench/engine/diesel/maps.py;
    empty: the shipped labelled-estimate maps (bench/engine/diesel/data/*.csv)."""
    compressor_map_csv: str = ""
    turbine_map_csv: str = ""
    inertia_kgm2: float = field(default=4.0e-5, metadata=rng(gt=0.0, hi=1.0))  # E: passenger-car turbo rotor
    bearing_loss_Nm_per_rad_s: float = field(default=2.0e-7, metadata=rng(0.0, 1e-3))  # E: viscous bearing torque
    min_speed_rad_s: float = field(default=1000.0, metadata=rng(1.0, 1e5))  # E: torques' omega floor (eqs. 4.9/4.11)
    exhaust_cp_J_per_kgK: float = field(default=1150.0, metadata=rng(500.0, 2000.0))  # Heywood 1988 table 4.2 range
    exhaust_kappa: float = field(default=1.33, metadata=rng(1.1, 1.67))
    normalization_temperature_K: float = field(default=298.0, metadata=rng(200.0, 400.0))  # T_norm of eqs. 4.6/4.7
    # E: a boost-pressure-controlled wastegate (a bypass restriction around the turbine) that
    # opens over a band above the limit: keeps the shaft inside its map at high speed and load
    wastegate_area_mm2: float = field(default=400.0, metadata=rng(0.0, 1e4))
    # absolute, inlet manifold
    wastegate_boost_kPa: float = setting(235.0, lo=100.0, hi=1000.0, live=True, source='estimate',
                                         doc='boost pressure where the wastegate starts to open')
    wastegate_band_kPa: float = field(default=15.0, metadata=rng(gt=0.0, hi=500.0))
    normalization_pressure_kPa: float = field(default=100.0, metadata=rng(50.0, 200.0))  # P_norm of eq. 4.7
    # E: overspeed protection: the wastegate also opens from this share of the compressor map's
    # top corrected speed line (real speed at ambient) and is fully open overspeed_band_rad_s above
    overspeed_fraction: float = field(default=0.97, metadata=rng(0.5, 1.0))
    overspeed_band_rad_s: float = field(default=1000.0, metadata=rng(gt=0.0, hi=1e5))


@dataclass(frozen=True)
class EgrParams:
    """EGR (eqs. 4.13/4.14, Fig. 4.4): valve (a throttle, thesis 4.3), PI control of EGR_1."""
    enabled: bool = True
    valve_area_mm2: float = field(default=250.0, metadata=rng(0.0, 1e4))  # E: fully open
    cooled_temperature_K: float = field(default=380.0, metadata=rng(250.0, 900.0))  # E: after the EGR cooler
    # E: set-point landscape (Fig. 4.4's shape: much EGR at low speed and load, none at high load)
    # EGR_1 (eq. 4.13) at idle
    max_rate: float = setting(0.35, lo=0.0, hi=0.8, live=True, source='thesis Fig. 4.4 landscape, estimate',
                              doc='EGR_1 set point at idle (Fig. 4.4 landscape)')
    zero_load_fraction: float = field(default=0.7, metadata=rng(0.05, 1.0))  # no EGR above this share of full load
    zero_speed_rpm: float = field(default=4000.0, metadata=rng(500.0, 10000.0))  # none above this speed
    # E: the set point is max_rate x its load factor at and below this speed (idle; the shipped
    # eta_v and full-load tables start here), falling linearly to 0 at zero_speed_rpm
    max_rate_speed_rpm: float = field(default=800.0, metadata=rng(0.0, 10000.0))
    # E: valve position per EGR_1 error
    kp: float = setting(2.0, lo=0.0, hi=100.0, live=True, source='estimate',
                        doc='EGR controller proportional gain (valve position per EGR_1 error)')
    # E
    ki_per_s: float = setting(20.0, lo=0.0, hi=1000.0, live=True, source='estimate', doc='EGR controller integral gain')
    # during load steps EGR is shut off (thesis 4.2): a torque-request rise faster than this
    # shuts the valve for transient_hold_s
    transient_rate_Nm_per_s: float = field(default=150.0, metadata=rng(gt=0.0))  # E
    # E
    transient_hold_s: float = setting(2.0, lo=0.0, hi=60.0, live=True, source='estimate',
                                      doc='EGR shut-off time after a load step')


@dataclass(frozen=True)
class DieselTorqueParams:
    """Torque eq. 4.16 and the ECU's fuel path; the smoke limiter (Fig. 4.12)."""
    # E: full-load torque curve (the ECU's fuel limit) of the shipped engine
    full_load_speed_rpm: tuple[float, ...] = field(default=(800.0, 1000.0, 1500.0, 1900.0, 2500.0, 3000.0, 3500.0,
                                                            4000.0, 4500.0, 5000.0), metadata=rng(gt=0.0))
    full_load_torque_Nm: tuple[float, ...] = field(default=(140.0, 180.0, 260.0, 300.0, 300.0, 285.0, 265.0, 239.0,
                                                            195.0, 120.0), metadata=rng(0.0, 5000.0))
    # E: indicated efficiency at lambda = 1 over speed (the M(m_air, omega)_{lambda=1} table of eq. 4.16)
    eta_i_speed_rpm: tuple[float, ...] = field(default=(800.0, 2000.0, 3000.0, 4500.0), metadata=rng(gt=0.0))
    eta_i: tuple[float, ...] = field(default=(0.42, 0.45, 0.44, 0.41), metadata=rng(0.05, 0.7))
    # E: friction mean effective pressure fmep = a + b n (Heywood 1988 eq. 13.15's form)
    fmep_bar: float = field(default=0.7, metadata=rng(0.0, 10.0))
    fmep_bar_per_1000rpm: float = field(default=0.22, metadata=rng(0.0, 10.0))
    # E: thesis "lambda 1.2 to 7"
    smoke_limit_lambda: float = setting(1.2, lo=1.0, hi=3.0, live=True, source='thesis 4.2 (lambda 1.2 to 7), estimate',
                                        doc='smoke limiter: lowest lambda the fuel is capped at (Fig. 4.12)')
    lambda_max: float = field(default=10.0, metadata=rng(2.0, 100.0))  # reported lambda without fuel
    lhv_MJ_per_kg: float = field(default=LHV_DIESEL_MJ_PER_KG, metadata=rng(gt=0.0, hi=150.0))
    stoich_afr: float = field(default=AFS_DIESEL, metadata=rng(5.0, 40.0))
    h_to_c: float = field(default=H_TO_C_DIESEL, metadata=rng(0.0, 4.0))


@dataclass(frozen=True)
class DieselExhaustParams:
    """Exhaust temperature eq. 4.15, T = T_intake + dT(omega) / lambda (linear in the fuel-air
    ratio 1/lambda), dT(omega) = dT_0 + dT_per_1000rpm n / 1000 (E)."""
    rise_K: float = field(default=820.0, metadata=rng(0.0, 3000.0))  # E
    rise_K_per_1000rpm: float = field(default=25.0, metadata=rng(-500.0, 500.0))  # E: less heat loss per cycle
    volume_to_sensor_l: float = field(default=2.0, metadata=rng(0.0, 100.0))  # E: turbine -> lambda sensor


@dataclass(frozen=True)
class DieselParams:
    geometry: DieselGeometryParams = DieselGeometryParams()
    air_path: DieselAirPathParams = DieselAirPathParams()
    turbo: TurboParams = TurboParams()
    egr: EgrParams = EgrParams()
    torque: DieselTorqueParams = DieselTorqueParams()
    exhaust: DieselExhaustParams = DieselExhaustParams()

    def unread(self, p) -> dict[str, str]:
        """A switched-off part of the Diesel (EGR, ...): its keys are moot."""
        out = {}
        for f in dataclasses.fields(self):
            table = getattr(self, f.name)
            if dataclasses.is_dataclass(table) and getattr(table, "enabled", True) is False:
                out.update(switched_off(f"diesel.{f.name}", table, f"the Diesel's {f.name} is switched off"))
        return out

    def __post_init__(self) -> None:
        a, q, egr = self.air_path, self.torque, self.egr
        if not egr.max_rate_speed_rpm < egr.zero_speed_rpm:
            raise ConfigError(f"diesel.egr.max_rate_speed_rpm = {egr.max_rate_speed_rpm:g} rpm must be below "
                              f"diesel.egr.zero_speed_rpm = {egr.zero_speed_rpm:g} rpm (the EGR set point falls "
                              "from max_rate at the first to 0 at the second)")
        if len(a.eta_v) != len(a.eta_v_speed_rpm) * len(a.eta_v_bmep_bar):
            raise ConfigError(f"diesel.air_path.eta_v has {len(a.eta_v)} values; it must have "
                              f"len(eta_v_speed_rpm) x len(eta_v_bmep_bar) = "
                              f"{len(a.eta_v_speed_rpm) * len(a.eta_v_bmep_bar)} (rows: speed)")
        for name, xs, ys in (("full_load", q.full_load_speed_rpm, q.full_load_torque_Nm),
                             ("eta_i", q.eta_i_speed_rpm, q.eta_i)):
            if len(xs) != len(ys) or len(xs) < 2 or any(b <= a_ for a_, b in zip(xs, xs[1:])):
                raise ConfigError(f"diesel.torque.{name}: the speed axis must increase and match its "
                                  f"values in length (>= 2), got {len(xs)} and {len(ys)}")
