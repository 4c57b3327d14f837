"""The Bench: engine, brake, throttle servo, instruments and TES sampler wired by signal name.

The Bench owns the order of the parts inside one physics step (docs/ARCHITECTURE.md);
the loop (bench/loop.py) owns time. ``step(t_s, dt_s)`` returns every signal of the
bench by its public name. No I/O, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from bench.brake import EddyCurrentBrake
from bench.config import ConfigError
from bench.engine.model import SIEngine
from bench.instruments.analyzer import Analyzer, dry_composition
from bench.instruments.lambda_meter import BroadbandLambdaMeter
from bench.instruments.torque_calc import EngineTorqueCalc
from bench.params import BenchParams
from bench.servo import SignalGenerator, ThrottleServo
from bench.tes_valve import PortGas, TesSampler, validate_tes


class NumericalFault(RuntimeError):
    """A NaN or a negative mass in the physics: the run stops with this message (SPEC 14)."""


@dataclass
class ControlState:
    """Who sets what: the experiment, or a CAN client that took control."""

    throttle_source: str = "experiment"  # experiment | signal_generator | can | safe
    throttle_can_deg: float = 7.0
    closed_loop_trim: bool = False
    pi_integral_deg: float = 0.0
    commands: int = field(default=0)


class Bench:
    def __init__(self, params: BenchParams) -> None:
        self.p = params
        exp = params.experiment
        seed = params.seed
        ss = np.random.SeedSequence(seed)
        r_brake, r_torque, r_analyzer = (np.random.default_rng(s) for s in ss.spawn(3))
        self.engine = SIEngine(params.engine)
        self.brake = EddyCurrentBrake(params.brake, rng=r_brake)
        self.servo = ThrottleServo(params.servo)
        self.siggen = SignalGenerator(params.signal_generator)
        self.lambda_meter = BroadbandLambdaMeter(params.lambda_meter)
        self.torque_calc = EngineTorqueCalc(params.torque_calc, rng=r_torque)
        self.tes: TesSampler | None = None
        self.analyzer: Analyzer | None = None
        self.is_tes = exp.kind == "tes"
        if self.is_tes:
            period = self.siggen.period_s if params.signal_generator.frequency_Hz > 0 else None
            validate_tes(params.tes, period)
            self.tes = TesSampler(params.tes, cycle_period_s=period, phase_of=self.siggen.phase)
        self.analyzer = Analyzer(params.analyzer, rng=r_analyzer)
        self.control = ControlState(throttle_source="signal_generator" if self.is_tes else "experiment")
        self.inertia_kgm2 = params.inertia_kgm2
        self._throttle_table: tuple[np.ndarray, np.ndarray] | None = None
        self.last: dict[str, float] = {}
        self.reset()

    # ------------------------------------------------------------------ set points
    def _build_throttle_table(self) -> None:
        """Inverse stationary map at the experiment speed, tabulated once (torque -> plate angle)."""
        exp = self.p.experiment
        lo, hi = exp.torque_range_Nm()
        tq = np.linspace(min(lo, 0.0) - 20.0, max(hi, 0.0) + 40.0, 241)
        th = np.array([self.engine.throttle_for_torque(float(t), exp.speed_rpm) for t in tq])
        self._throttle_table = (tq, th)

    def throttle_for_torque(self, torque_Nm: float) -> float:
        if self._throttle_table is None:
            self._build_throttle_table()
        tq, th = self._throttle_table
        return float(np.interp(torque_Nm, tq, th))

    def throttle_setpoint(self, t_s: float, dt_s: float) -> float:
        exp, c = self.p.experiment, self.control
        src = c.throttle_source
        if src == "can":
            return c.throttle_can_deg
        if src == "safe":
            return self.p.servo.travel_min_deg
        if src == "signal_generator":
            return self.siggen.value(t_s)
        if exp.kind == "stationary" and exp.throttle_deg >= 0.0:
            return exp.throttle_deg
        demand = exp.torque_demand_Nm(t_s)
        sp = self.throttle_for_torque(demand)
        if exp.torque_pi:
            err = demand - self.last.get("dyno.engine_torque_calc_Nm", demand)
            c.pi_integral_deg += exp.torque_pi_ki_deg_per_Nm_s * err * dt_s
            c.pi_integral_deg = min(max(c.pi_integral_deg, -15.0), 15.0)  # anti-windup
            sp += exp.torque_pi_kp_deg_per_Nm * err + c.pi_integral_deg
        return sp

    # ------------------------------------------------------------------ commands (CAN)
    def apply_command(self, cmd, t_s: float) -> None:
        """Apply a validated CAN command (bench.can.commands) at simulated time ``t_s``."""
        from bench.can import commands as cc

        c = self.control
        c.commands += 1
        if isinstance(cmd, cc.ThrottleSetpoint):
            c.throttle_source = "can"
            c.throttle_can_deg = cmd.angle_deg
        elif isinstance(cmd, cc.SignalGeneratorCommand):
            self.siggen.update(shape=cmd.shape, frequency_Hz=cmd.frequency_Hz, amplitude=cmd.amplitude,
                               offset=cmd.offset, phase_deg=cmd.phase_deg)
            c.throttle_source = "signal_generator"
        elif isinstance(cmd, cc.BrakeCommand):
            if cmd.mode == "speed":
                self.brake.set_speed_setpoint(cmd.speed_setpoint_rpm)
            elif cmd.mode == "torque":
                self.brake.set_torque_setpoint(cmd.torque_setpoint_Nm)
            else:
                self.brake.set_excitation(cmd.excitation)
            self.brake.set_mode(cmd.mode)
        elif isinstance(cmd, cc.ValveCommand):
            if self.tes is not None:
                if cmd.open_now:
                    self.tes.manual_open()
        elif isinstance(cmd, cc.RunControl):
            if cmd.action == "release":
                c.throttle_source = "signal_generator" if self.is_tes else "experiment"
            elif cmd.action == "reset" and self.tes is not None:
                self.tes.reset_bag()
        elif isinstance(cmd, cc.SafeState):
            c.throttle_source = "safe"
            self.brake.set_speed_setpoint(max(self.engine.speed_rpm, 0.0))
            self.brake.set_mode("speed")

    # ------------------------------------------------------------------ state
    def reset(self, t_s: float = 0.0) -> None:
        """Steady state of the first operating point: engine, brake, servo, instruments, TES."""
        exp = self.p.experiment
        speed = exp.speed_rpm
        self.control.pi_integral_deg = 0.0
        th0 = self.throttle_setpoint(t_s, 0.0)
        th0 = min(max(th0, self.p.servo.travel_min_deg), self.p.servo.travel_max_deg)
        self.engine.reset(speed, throttle_deg=th0)
        self.engine.set_time(t_s)
        m0 = self.engine.steady_point(th0, speed).torque_Nm
        if m0 < 0.0 and exp.speed_control == "brake":
            raise ConfigError(
                f"experiment: the first operating point needs {m0:.1f} Nm at {speed:g} rpm: an eddy-current "
                "brake cannot motor the engine; choose a higher torque_Nm/throttle_deg or speed_control = 'ideal'")
        self.brake.reset(speed, max(m0, 0.0))
        self.servo.reset(th0)
        lam0 = self.engine.lambda_at_sensor
        self.lambda_meter.reset(lam0)
        self.torque_calc.reset(speed, max(m0, 0.0))
        gas = self.port_gas()
        if self.tes is not None:
            self.tes.reset(gas, t_s)
        self.analyzer.reset(dry_composition(gas), t_s)
        self.last = self._collect(0.0)

    def port_gas(self) -> PortGas:
        d = self.engine.port()
        return PortGas(
            made_s=d["made_s"], lambda_=d["lambda_"], mass_flow_kgps=d["mass_flow_kgps"],
            density_kgpm3=d["density_kgpm3"], molar_mass_kgpmol=d["molar_mass_kgpmol"],
            x_co=d["x_co"], x_co2=d["x_co2"], x_hc=d["x_hc"], x_nox=d["x_nox"], x_o2=d["x_o2"], x_h2=d["x_h2"],
            x_h2o=d["x_h2o"], x_n2=d["x_n2"],
        )

    # ------------------------------------------------------------------ the step
    def step(self, t_s: float, dt_s: float) -> dict[str, float]:
        exp = self.p.experiment
        sp = self.throttle_setpoint(t_s, dt_s)
        sp = min(max(sp, self.p.servo.travel_min_deg), self.p.servo.travel_max_deg)
        self.servo.step(t_s, dt_s, sp)
        n0 = self.engine.speed_rpm
        self.brake.step(t_s, dt_s, n0)
        held = exp.speed_rpm if exp.speed_control == "ideal" else None
        self.engine.step(t_s, dt_s, self.servo.angle_deg, load_torque_Nm=self.brake.torque_Nm,
                         speed_rpm=held, inertia_kgm2=self.inertia_kgm2)
        n1 = self.engine.speed_rpm
        self.lambda_meter.step(t_s, dt_s, self.engine.lambda_at_sensor)
        self.torque_calc.step(t_s, dt_s, n1, self.brake.outputs()["brake.torque_Nm"])
        gas = self.port_gas()
        if self.tes is not None:
            self.tes.step(t_s, dt_s, self.engine.map_kPa, gas)
        # the analyser samples pre-catalyst at the Y-coupling (the port gas, SPEC 7)
        self.analyzer.step(t_s, dt_s, dry_composition(gas))
        self.last = self._collect(t_s + dt_s)
        return self.last

    def _collect(self, t_s: float) -> dict[str, float]:
        out = self.engine.outputs()
        out.update(self.servo.outputs())
        out.update(self.brake.outputs())
        out.update(self.torque_calc.outputs())
        out.update(self.lambda_meter.outputs())
        if self.tes is not None:
            out.update(self.tes.outputs())
        out.update(self.analyzer.outputs())
        for k in ("engine.map_kPa", "engine.air_flow_gps", "engine.film_mass_mg", "engine.speed_rpm"):
            v = out[k]
            if not math.isfinite(v) or v < 0.0:
                raise NumericalFault(f"numerical fault at t = {t_s:.4f} s: {k} = {v!r} (must be finite and >= 0)")
        return out
