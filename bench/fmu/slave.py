"""The FMI 2 co-simulation slave of the bench's engine on its dynamometer (pythonfmu).

``BenchEngine`` is what ``bench fmu export`` packs into an FMU: the bench of an experiment
(parameter ``experiment``, a shipped name; default ``step_up``: the SI engine held at its speed by
the dyno's brake) stepped at the bench's physics step ``dt_s`` (parameter, default 1 ms) inside each
communication step, with the throttle set point as its input (the CAN throttle command's path:
the set point the servo follows) and catalogue signals as outputs. The FMU runs the bench's own
equations (it imports the installed ``bench`` package in the Python the FMU starts), so its
outputs are those of ``bench run`` given the same set points.
"""

from __future__ import annotations

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real, String

from bench.assembly import Bench
from bench.params import load_params

# the catalogue signals the FMU outputs (FMI names with "." as in the catalogue)
OUTPUTS = ("engine.speed_rpm", "engine.torque_Nm", "engine.map_kPa", "engine.lambda", "engine.air_flow_gps",
           "throttle.setpoint_deg", "throttle.angle_deg")


class BenchEngine(Fmi2Slave):
    author = "the bench developers"
    description = "SI engine on the bench's eddy-current dynamometer (Strandh 2002), throttle set point in"

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.experiment = "step_up"
        self.dt_s = 1e-3
        self.throttle_setpoint_deg = 0.0
        self._bench = None
        self._last: dict[str, float] = {}
        self.register_variable(String("experiment", causality=Fmi2Causality.parameter,
                                      variability=Fmi2Variability.fixed))
        self.register_variable(Real("dt_s", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed))
        self.register_variable(Real("throttle_setpoint_deg", causality=Fmi2Causality.input))
        for name in OUTPUTS:
            self.register_variable(Real(name, causality=Fmi2Causality.output,
                                        getter=lambda n=name: float(self._last.get(n, float("nan")))))

    def exit_initialization_mode(self) -> None:
        self._bench = Bench(load_params(self.experiment, [], []))
        self._bench.check_step(self.dt_s)
        self._last = dict(self._bench.last)

    def do_step(self, current_time: float, step_size: float) -> bool:
        b = self._bench
        n = max(1, round(step_size / self.dt_s))
        k0 = round(current_time / self.dt_s)
        b.control.set_can(float(self.throttle_setpoint_deg))
        self._last = b.advance(k0, k0 + n, self.dt_s, steps_per_s=1.0 / self.dt_s)  # (the loop's time grid)
        return True
