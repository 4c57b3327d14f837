"""Parameters of the hybrid drive-cycle bench (SPEC 22; thesis appendices F and G).

The vehicle is a mid-size car of the SAAB 9000 2.3i's class made a hybrid: every value marked
``# E`` is an estimate (no measured vehicle data ship with the thesis). The electric machines and
the battery follow appendix F's choices where it gives them (battery: fixed charge/discharge
efficiency 95 %, 1.7 kWh, SOC reference 70 %; gear steps 99 %), scaled to this car.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from bench.config import rng


@dataclass(frozen=True)
class VehicleParams:
    mass_kg: float = field(default=1600.0, metadata=rng(gt=0.0, hi=60000.0))  # E: 9000 2.3i 1.45 t + driver + hybrid parts
    rotating_mass_factor: float = field(default=1.04, metadata=rng(1.0, 2.0))  # E: wheels, shafts, machines
    rolling_resistance: float = field(default=0.011, metadata=rng(0.0, 0.1))  # E: c_rr of passenger-car tyres
    drag_area_m2: float = field(default=0.73, metadata=rng(gt=0.0, hi=20.0))  # E: c_d 0.34 x A 2.15 m2
    air_density_kgpm3: float = field(default=1.2, metadata=rng(gt=0.0, hi=2.0))
    wheel_radius_m: float = field(default=0.31, metadata=rng(gt=0.05, hi=2.0))  # E: 195/65 R15 rolling radius
    final_drive_ratio: float = field(default=4.05, metadata=rng(gt=0.0, hi=30.0))  # E
    final_drive_efficiency: float = field(default=0.97, metadata=rng(gt=0.5, hi=1.0))  # E
    # the parallel hybrid's 5-speed automated manual gearbox (ratios E, efficiency app. F: 99 % a step)
    gear_ratios: tuple[float, ...] = (3.39, 1.76, 1.18, 0.89, 0.70)  # E
    gearbox_efficiency: float = field(default=0.99, metadata=rng(gt=0.5, hi=1.0))
    gravity_mps2: float = 9.81


@dataclass(frozen=True)
class DriverParams:
    """PI speed follower with feed-forward (app. F: "a simple PI-controller, with anti-windup")."""

    kp_N_per_mps: float = field(default=2500.0, metadata=rng(0.0, 1e6))  # E: m / kp ~ 0.65 s
    ki_N_per_m: float = field(default=400.0, metadata=rng(0.0, 1e6))  # E
    band_kmh: float = field(default=2.0, metadata=rng(gt=0.0, hi=50.0))  # the regulation band of the trace


@dataclass(frozen=True)
class MachineParams:
    """An electric machine with its converter: torque and power limits, losses
    P_loss = P_rated (c_fix + c_iron w/w_max + c_cu (T/T_max)^2) (E: ~93 % at rated point)."""

    max_power_W: float = field(default=50e3, metadata=rng(gt=0.0, hi=1e7))
    max_torque_Nm: float = field(default=200.0, metadata=rng(gt=0.0, hi=1e5))
    max_speed_rpm: float = field(default=12000.0, metadata=rng(gt=0.0, hi=1e5))
    loss_fixed: float = field(default=0.002, metadata=rng(0.0, 0.5))  # E
    loss_iron: float = field(default=0.01, metadata=rng(0.0, 0.5))  # E
    loss_copper: float = field(default=0.05, metadata=rng(0.0, 0.5))  # E
    gear_ratio: float = field(default=2.2, metadata=rng(gt=0.0, hi=50.0))  # machine speed / final-drive input speed


@dataclass(frozen=True)
class BatteryParams:
    energy_kWh: float = field(default=1.7, metadata=rng(gt=0.0, hi=1000.0))  # app. F table 3
    efficiency: float = field(default=0.95, metadata=rng(gt=0.5, hi=1.0))  # app. F eq. 15-16
    soc_initial: float = field(default=0.7, metadata=rng(0.0, 1.0))
    soc_target: float = field(default=0.7, metadata=rng(0.0, 1.0))  # SOC*, app. F: 70 %
    aux_power_W: float = field(default=300.0, metadata=rng(0.0, 1e5))  # E: P_aux, electric


@dataclass(frozen=True)
class HybridParams:
    # strigear (app. F 3.4.3): a clutch makes it a series or a parallel hybrid, by the lower of the
    # loss estimates eq. 9 / eq. 10 (hybrid.clutch: 1 = closed, parallel); EM1 = em1, EM2 = em2
    topology: Literal["series", "parallel", "strigear"] = "series"
    clutch_tau_s: float = field(default=1.0, metadata=rng(gt=0.0, hi=100.0))  # E: "low pass filtered"
    clutch_hysteresis_W: float = field(default=500.0, metadata=rng(0.0, 1e5))  # E: "a small hysteresis"
    tau_ice_s: float = field(default=5.0, metadata=rng(0.0, 1000.0))  # eq. 2 time constant; 0: no filter
    soc_gain_W: float = field(default=50e3, metadata=rng(0.0, 1e7))  # k of eq. 2 (W per unit SOC error)  # E
    ice_min_speed_rpm: float = field(default=1200.0, metadata=rng(500.0, 7000.0))  # E: lowest line speed
    ice_max_speed_rpm: float = field(default=5000.0, metadata=rng(500.0, 7000.0))  # E: highest line speed
    ice_idle_speed_rpm: float = field(default=1000.0, metadata=rng(500.0, 3000.0))  # E: parallel, clutch open
    ice_min_torque_Nm: float = field(default=5.0, metadata=rng(0.0, 100.0))  # E: the eddy brake cannot motor
    ice_speed_rate_rpm_s: float = field(default=1500.0, metadata=rng(gt=0.0, hi=1e5))  # E: set-point slew
    ice_max_power_W: float = field(default=100e3, metadata=rng(gt=0.0, hi=1e7))  # E: below the B234's 110 kW
    # the vehicle's ICE as the bench's engine scaled by the number of cylinders (app. F 4.1.2):
    # cylinders / the engine's cylinders. Torque, power, fuel and emissions scale with it, speed
    # and efficiency do not (the per-cylinder friction that 4.1.2 neglects is neglected here too);
    # the bench's engine runs at the vehicle ICE's speed and its torque / ice_scale
    ice_scale: float = field(default=1.0, metadata=rng(0.1, 4.0))
    shift_dwell_s: float = field(default=2.0, metadata=rng(0.0, 60.0))  # E: parallel, least time in a gear
    # series: the traction machine EM1 takes everything, EM2 is the generator on the crank (the dyno)
    em1: MachineParams = MachineParams(max_power_W=100e3, max_torque_Nm=250.0)  # E
    em2: MachineParams = MachineParams(max_power_W=100e3, max_torque_Nm=250.0, max_speed_rpm=7000.0,
                                       gear_ratio=1.0)  # E (series generator)
    # parallel: one machine on the final drive's input (app. F eq. 7 with EM2 at zero torque)
    em_parallel: MachineParams = MachineParams(max_power_W=50e3, max_torque_Nm=200.0)  # E
    battery: BatteryParams = BatteryParams()
    driver: DriverParams = DriverParams()

    def unread(self, p) -> dict[str, str]:
        """The other topology's parts, and a named cycle's keys beside a CSV trace: moot."""
        out = {}
        if self.topology == "series":
            for k in ("hybrid.shift_dwell_s", "hybrid.ice_idle_speed_rpm", "hybrid.em_parallel", "vehicle.gear_ratios",
                      "vehicle.gearbox_efficiency"):
                out[k] = ("hybrid.topology = 'series' has no gearbox, clutch or parallel machine (the key is read by "
                          "topology 'parallel')")
        else:
            for k in ("hybrid.em1", "hybrid.em2"):
                out[k] = ("hybrid.topology = 'parallel' drives through the gearbox with hybrid.em_parallel (em1 "
                          "and em2 are the series hybrid's machines)")
        if p.cycle.csv:
            for k in ("cycle.name", "cycle.data_dir"):
                out[k] = (f"cycle.csv = {p.cycle.csv!r} gives the speed trace (cycle.name and cycle.data_dir pick a "
                          "named cycle when cycle.csv is empty)")
        return out


@dataclass(frozen=True)
class CycleParams:
    """Which speed trace: a named cycle of ``data_dir`` (``cycle.name``) or a CSV (``cycle.csv``)."""

    name: str = "WLTC"
    csv: str = ""  # a CSV of the documented schema (bench.hybrid.cycle); overrides name
    data_dir: str = ""  # "": $BENCH_DRIVE_CYCLES, else the shipped tables (bench/hybrid/data/cycles)
    end_hold_s: float = field(default=0.0, metadata=rng(0.0, 3600.0))  # standstill after the trace's end
