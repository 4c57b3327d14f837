"""The Bench: engine, brake, throttle servo, instruments and TES sampler wired by signal name.

The Bench owns the order of the parts inside one physics step (docs/ARCHITECTURE.md);
the loop (bench/loop.py) owns time. ``step(t_s, dt_s)`` returns every signal of the
bench by its public name; ``advance(k_start, k_end, dt_s)`` runs many steps and returns the
signals after the last one (what ``step`` would have returned then). No I/O, no clock.

How a step runs: every part keeps its state in arrays and advances them with a plain numeric
function (``brake_step``, ``servo_step``, ``lambda_step``, ... in the parts' modules; numba via
``bench._jit``, plain Python with ``BENCH_NO_JIT=1``). :func:`_bench_steps` calls those functions
and the engine core in the step order for a run of steps, so a run of steps costs one call
from Python; ``step`` is a run of one. The dict of signals is built from the parts' state only
when asked for (``step``'s return value, the last step of ``advance``). What needs Python stops
the run after the step where it happens and is done here: an analyser sample (noise from its
Generator), a valve opening (the lists of the report), a full buffer (grown), a numerical
fault (raised). Random draws of the brake's load cell and of the speed measurement are drawn
from their Generators for the whole run before it (the same sequence as one draw per step).

The engine is stepped inside the loop as SIEngine.step does it (``step_engine``); a check at the
first bench of a process compares the two bit for bit, and if they differ (the engine changed)
the loop calls SIEngine.step from Python instead, with a warning: slower, same results. The
loop needs no Python per step, so it releases the GIL (sink threads run meanwhile).
"""

from __future__ import annotations

import hashlib
import inspect
import math
import warnings
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from bench._jit import JIT, njit
from bench.brake import EddyCurrentBrake
from bench.brake.model import S_CELL as BRAKE_CELL
from bench.brake.model import S_TORQUE as BRAKE_TORQUE
from bench.brake.model import brake_step
from bench.config import ConfigError
from bench.engine import core
from bench.engine.model import SIEngine
from bench.experiments import ExperimentParams
from bench.instruments.analyzer import Analyzer, analyzer_step, dry_composition, dry_pct_ppm_into
from bench.instruments.lambda_meter import BroadbandLambdaMeter, lambda_step
from bench.instruments.torque_calc import S_CALC as TC_CALC
from bench.instruments.torque_calc import EngineTorqueCalc, torque_calc_step
from bench.params import BenchParams
from bench.servo import SignalGenerator, ThrottleServo
from bench.servo.servo import S_X as SERVO_X
from bench.servo.servo import servo_step
from bench.servo.signal_generator import np_interp, siggen_value
from bench.tes_valve import PortGas, TesSampler, validate_tes
from bench.tes_valve.bag import S_NPARCELS, bag_step
from bench.tes_valve.transport import S_GAS, transport_step
from bench.tes_valve.trigger import trigger_step
from bench.tes_valve.valve import S_MEAN as VALVE_MEAN
from bench.tes_valve.valve import valve_command_open, valve_step


class NumericalFault(RuntimeError):
    """A NaN or a negative mass in the physics: the run stops with this message (SPEC 14).

    ``step_index`` (when set by :meth:`Bench.advance`): the index k of the step that failed."""

    step_index: int | None = None


# ---- throttle sources (ControlState) ----
SOURCES: tuple[str, ...] = ("experiment", "signal_generator", "can", "safe")
SRC_EXPERIMENT, SRC_SIGGEN, SRC_CAN, SRC_SAFE = range(4)
# control array slots
C_SOURCE = 0
C_CAN_DEG = 1
C_PI = 2


class ControlState:
    """Who sets what: the experiment, or a CAN client that took control.

    ``throttle_source``, ``throttle_can_deg`` and ``pi_integral_deg`` live in ``array`` (slots
    ``C_*``) where the compiled step reads and writes them."""

    def __init__(self, throttle_source: str = "experiment", throttle_can_deg: float = 7.0,
                 closed_loop_trim: bool = False, pi_integral_deg: float = 0.0, commands: int = 0) -> None:
        self.array = np.zeros(3)
        self.throttle_source = throttle_source  # experiment | signal_generator | can | safe
        self.throttle_can_deg = throttle_can_deg
        self.closed_loop_trim = closed_loop_trim
        self.pi_integral_deg = pi_integral_deg
        self.commands = commands

    @property
    def throttle_source(self) -> str:
        return SOURCES[int(self.array[C_SOURCE])]

    @throttle_source.setter
    def throttle_source(self, src: str) -> None:
        if src not in SOURCES:
            raise ValueError(f"throttle_source: {src!r} is not one of {', '.join(SOURCES)}")
        self.array[C_SOURCE] = SOURCES.index(src)

    @property
    def throttle_can_deg(self) -> float:
        return float(self.array[C_CAN_DEG])

    @throttle_can_deg.setter
    def throttle_can_deg(self, v: float) -> None:
        self.array[C_CAN_DEG] = v

    @property
    def pi_integral_deg(self) -> float:
        return float(self.array[C_PI])

    @pi_integral_deg.setter
    def pi_integral_deg(self, v: float) -> None:
        self.array[C_PI] = v

    def __repr__(self) -> str:
        return (f"ControlState(throttle_source={self.throttle_source!r}, throttle_can_deg={self.throttle_can_deg!r}, "
                f"closed_loop_trim={self.closed_loop_trim!r}, pi_integral_deg={self.pi_integral_deg!r}, "
                f"commands={self.commands!r})")


# ---- experiment array slots (Bench._ex) ----
E_KIND = 0  # KIND_CODE; -1: the demand comes from ExperimentParams.torque_demand_Nm (array per run)
E_FIXED = 1  # 1: stationary at a fixed throttle_deg
E_THROTTLE_DEG = 2
E_TORQUE = 3
E_TORQUE_TO = 4
E_STEP_T = 5
E_RAMP = 6
E_AMP = 7
E_FREQ = 8
E_PI = 9
E_KP = 10
E_KI = 11
E_TRAVEL_MIN = 12
E_TRAVEL_MAX = 13
E_HELD_RPM = 14  # NaN: the brake holds the speed (crank equation); else the ideal dyno's speed
E_INERTIA = 15
N_EX = 16
KIND_CODE = {"torque_step": 0.0, "sine_load": 1.0, "stationary": 2.0, "tes": 2.0}

# ExperimentParams.torque_demand_Nm as _torque_demand implements it; if it changes, the
# demand is taken from it in Python (E_KIND = -1) until _torque_demand is updated
_DEMAND_SOURCE_SHA = "c040f707f0bc6e1bfe30b72434f1c5ace5e18fab84ddb0f95d457b274050c307"

# ---- summary slots (Bench.summary): running extremes of every step since reset ----
SM_LAMBDA_MIN = 0
SM_LAMBDA_MAX = 1
SM_TORQUE_MAX = 2
SM_TORQUE_LAST = 3
SM_SPEED_MIN = 4
SM_SPEED_MAX = 5
SM_STALLED = 6
N_SUMMARY = 7

# ---- events: why a run of steps stopped early (status[0], bits) ----
EV_EMIT = 1  # an analyser sample falls due in the last step: Analyzer.emit
EV_FIRE = 2  # the trigger fired in the last step: ValveTrigger.fired
EV_OPENED = 4  # ... and the valve took the command: ValveActuator.opened
EV_FAULT = 8  # a numerical fault in the last step: raise
EV_ROOM = 16  # a buffer is full: grow it, then go on (the step was not run)

_RPM_PER_RAD_S = 30.0

# the engine core's step, called (not inlined: it is large) from the compiled step loop
_engine_step = core.engine_step


def _engine_arrays(e: SIEngine) -> tuple:
    """The arrays core.engine_step works on, in its argument order (dt_s left out)."""
    return (e.x, e.u, e.c, e.tb, e.buf1, e.meta1, e.buf2, e.meta2, e.y, e._row, e._tmp, e._dry, e._b2)


@njit(cache=True, inline="always")
def _torque_demand(ex: np.ndarray, t_s: float) -> float:
    """ExperimentParams.torque_demand_Nm for the kinds of KIND_CODE."""
    kind = ex[E_KIND]
    if kind == 0.0:  # torque_step
        if t_s < ex[E_STEP_T]:
            return ex[E_TORQUE]
        if ex[E_RAMP] > 0.0 and t_s < ex[E_STEP_T] + ex[E_RAMP]:
            return ex[E_TORQUE] + (ex[E_TORQUE_TO] - ex[E_TORQUE]) * (t_s - ex[E_STEP_T]) / ex[E_RAMP]
        return ex[E_TORQUE_TO]
    if kind == 1.0:  # sine_load
        return ex[E_TORQUE] + ex[E_AMP] * math.sin(2.0 * math.pi * ex[E_FREQ] * t_s)
    return ex[E_TORQUE]


@njit(inline="always")
def throttle_setpoint_deg(ctl: np.ndarray, ex: np.ndarray, t_s: float, dt_s: float, table_tq: np.ndarray,
                          table_th: np.ndarray, demand_Nm: float, g: np.ndarray, wave_t: np.ndarray,
                          wave_v: np.ndarray, last_calc_Nm: float, has_last: bool) -> float:
    """The throttle set point of the active source (before the travel clip); the torque-demand
    PI integrator in ``ctl[C_PI]`` advances. ``demand_Nm`` is used when ``ex[E_KIND] < 0``;
    ``last_calc_Nm`` is the last eq. 6.1 torque (``has_last`` False: none yet, zero error)."""
    src = ctl[C_SOURCE]
    if src == SRC_CAN:
        return ctl[C_CAN_DEG]
    if src == SRC_SAFE:
        return ex[E_TRAVEL_MIN]
    if src == SRC_SIGGEN:
        return siggen_value(g, wave_t, wave_v, t_s)
    if ex[E_FIXED] != 0.0:
        return ex[E_THROTTLE_DEG]
    demand = _torque_demand(ex, t_s) if ex[E_KIND] >= 0.0 else demand_Nm
    sp = np_interp(demand, table_tq, table_th)
    if ex[E_PI] != 0.0:
        err = demand - (last_calc_Nm if has_last else demand)
        ctl[C_PI] += ex[E_KI] * err * dt_s
        ctl[C_PI] = min(max(ctl[C_PI], -15.0), 15.0)  # anti-windup
        sp += ex[E_KP] * err + ctl[C_PI]
    return sp


def _dependency_key() -> int:
    """A hash of the sources the compiled step loop is built from (numba's cache only watches
    the file of the function itself, not those of the functions it calls)."""
    import bench.brake.libm
    import bench.brake.model
    import bench.engine.chemistry
    import bench.instruments.analyzer
    import bench.instruments.lambda_meter
    import bench.instruments.torque_calc
    import bench.plugflow
    import bench.servo.servo
    import bench.servo.signal_generator
    import bench.tes_valve.bag
    import bench.tes_valve.transport
    import bench.tes_valve.trigger
    import bench.tes_valve.valve

    h = hashlib.sha256()
    for m in (core, bench.engine.chemistry, bench.plugflow, bench.brake.model, bench.brake.libm, bench.servo.servo,
              bench.servo.signal_generator, bench.instruments.analyzer, bench.instruments.lambda_meter,
              bench.instruments.torque_calc, bench.tes_valve.bag, bench.tes_valve.transport,
              bench.tes_valve.trigger, bench.tes_valve.valve):
        h.update(Path(m.__file__).read_bytes())
    return int(h.hexdigest()[:15], 16)


# The step loop and the parts' step functions run without numba's reference counting
# (``_nrt=False``: they allocate nothing). With it, every call of a compiled function that takes
# arrays increments and decrements each array's count (atomic operations in the runtime): ~40 ns a
# call, more than most of the parts' steps.
_NO_NRT = {"_nrt": False}


def _make_compiled(key: int) -> SimpleNamespace:
    """The compiled step loop and its pieces, as closures over ``key`` (a hash of every source
    they are built from, see _dependency_key): numba keys its cache on a closure's values, but
    only on the file of the function itself, not on those of the functions it calls."""

    @njit(cache=True, inline="always")
    def step_engine(eng, t_s, dt_s, throttle_deg, load_torque_Nm, held_rpm, inertia_kgm2):
        """SIEngine.step on the engine's arrays ``eng`` (see ``_engine_arrays``): time and inputs, then
        core.engine_step. Bench checks once that it gives SIEngine.step's results (_engine_inline_ok)."""
        if key == 0:  # never; the key keys numba's cache
            return
        x, u, c, tb, buf1, meta1, buf2, meta2, y, row, tmp, dry, b2 = eng
        x[core.X_T] = t_s
        u[core.U_THROTTLE_DEG] = throttle_deg
        u[core.U_LOAD_NM] = load_torque_Nm
        u[core.U_HELD_RPM] = held_rpm
        u[core.U_INERTIA] = inertia_kgm2
        _engine_step(x, u, c, tb, buf1, meta1, buf2, meta2, dt_s, y, row, tmp, dry, b2)

    @njit(cache=True, inline="always")
    def step_head(t_s, dt_s, ctl, ex, table_tq, table_th, demand_Nm, g, wave_t, wave_v, sv, bk, bz, tc, x):
        """Set point, servo and brake (the brake sees the speed at the start of the step)."""
        if key == 0:  # never; the key keys numba's cache
            return
        sp = throttle_setpoint_deg(ctl, ex, t_s, dt_s, table_tq, table_th, demand_Nm, g, wave_t, wave_v,
                                   tc[0][TC_CALC], True)
        sp = min(max(sp, ex[E_TRAVEL_MIN]), ex[E_TRAVEL_MAX])
        servo_step(sv[0], sv[1], sv[2], dt_s, sp)
        n0 = x[core.X_OMEGA] * _RPM_PER_RAD_S / math.pi
        brake_step(bk[0], bk[1], bk[2], dt_s, n0, bz)

    @njit(cache=True, inline="always")
    def step_tail(t_s, dt_s, x, y, lm, tc, tz, bk, tes_on, tr, tg, vl, bg, an, sm) -> int:
        """Instruments, TES path, analyser, fault check and summary after the engine step; the events."""
        if key == 0:  # never; the key keys numba's cache
            return 0
        ev = 0
        n1 = x[core.X_OMEGA] * _RPM_PER_RAD_S / math.pi
        lambda_step(lm[0], lm[1], lm[2], lm[3], lm[4], t_s, dt_s, y[core.Y_LAMBDA_AT_SENSOR])
        torque_calc_step(tc[0], tc[1], tc[2], n1, bk[0][BRAKE_CELL], tz)
        # the gas leaving the port (engine.port(): wet fractions CO, CO2, H2, H2O, O2, N2, HC, NOx)
        p0 = core.Y_PORT_X0
        x_co, x_co2, x_h2, x_h2o = y[p0], y[p0 + 1], y[p0 + 2], y[p0 + 3]
        x_o2, x_n2, x_hc, x_nox = y[p0 + 4], y[p0 + 5], y[p0 + 6], y[p0 + 7]
        if tes_on:
            c = tr[5]  # carried values (transport._CARRIED order)
            c[0] = y[core.Y_PORT_MADE_S]
            c[1] = y[core.Y_PORT_LAMBDA]
            c[2] = y[core.Y_PORT_DENSITY]
            c[3] = y[core.Y_PORT_MOLAR_MASS]
            c[4], c[5], c[6], c[7], c[8], c[9], c[10], c[11] = x_co, x_co2, x_hc, x_nox, x_o2, x_h2, x_h2o, x_n2
            mf, rho = y[core.Y_PORT_MASS_FLOW], y[core.Y_PORT_DENSITY]
            q = mf / rho if rho > 0 else 0.0
            ts = tr[0]
            transport_step(ts, tr[1], tr[2], tr[3], tr[4], t_s, dt_s, c, q, tr[6])
            if trigger_step(tg[0], tg[1], tg[2], tg[3], tg[4], tg[5], t_s, dt_s, y[core.Y_MAP_KPA]):
                ev |= EV_FIRE
                if valve_command_open(vl[0], vl[1], t_s + dt_s):
                    ev |= EV_OPENED
            valve_step(vl[0], vl[1], t_s, dt_s)
            # the gas at the valve: PortGas fields from ts[S_GAS]; wet fractions from S_GAS + 5 (SPECIES order)
            bag_step(bg[0], bg[1], bg[2], bg[3], bg[4], t_s, dt_s, vl[0][VALVE_MEAN], ts[S_GAS], ts[S_GAS + 1],
                     ts[S_GAS + 2], ts[S_GAS + 4], ts[S_GAS + 5:S_GAS + 13])
        # the analyser samples pre-catalyst at the Y-coupling (the port gas, SPEC 7)
        u = an[8]
        dry_pct_ppm_into(x_co, x_co2, x_hc, x_nox, x_o2, x_h2o, u)
        if analyzer_step(an[0], an[1], an[2], an[3], an[4], an[5], an[6], an[7], t_s, dt_s, u, an[9], an[10], an[11]):
            ev |= EV_EMIT
        for v in (y[core.Y_MAP_KPA], y[core.Y_AIR_GPS], y[core.Y_FILM_MG], n1):
            if not math.isfinite(v) or v < 0.0:
                return ev | EV_FAULT
        lam, tq = y[core.Y_LAMBDA], y[core.Y_TORQUE_NM]
        sm[SM_LAMBDA_MIN] = min(sm[SM_LAMBDA_MIN], lam)
        sm[SM_LAMBDA_MAX] = max(sm[SM_LAMBDA_MAX], lam)
        sm[SM_TORQUE_MAX] = max(sm[SM_TORQUE_MAX], tq)
        sm[SM_TORQUE_LAST] = tq
        sm[SM_SPEED_MIN] = min(sm[SM_SPEED_MIN], n1)
        sm[SM_SPEED_MAX] = max(sm[SM_SPEED_MAX], n1)
        if y[core.Y_STALLED] > 0.5:
            sm[SM_STALLED] = 1.0
        return ev

    @njit(cache=True, inline="always")
    def has_room(lm, tes_on, tg, bg) -> bool:
        if key == 0:  # never; the key keys numba's cache
            return True
        if lm[3][1] >= lm[2].shape[0]:
            return False
        if tes_on and (tg[3][1] >= tg[2].shape[0] or tg[5][1] >= tg[4].shape[0] or bg[0][S_NPARCELS] >= bg[2].shape[0]):
            return False
        return True

    @njit(cache=True, _nrt=False)
    def step_head_only(t_s, dt_s, ctl, ex, table_tq, table_th, demand_Nm, g, wave_t, wave_v, sv, bk, bz, tc, x):
        if key == 0:  # never; the key keys numba's cache
            return
        step_head(t_s, dt_s, ctl, ex, table_tq, table_th, demand_Nm, g, wave_t, wave_v, sv, bk, bz, tc, x)

    @njit(cache=True, nogil=True, **_NO_NRT)
    def bench_steps(k0, n, t_mul, t_div, dt_s, ctl, ex, table_tq, table_th, demand, g, wave_t, wave_v, sv, bk, bz,
                    eng, lm, tc, tz, tes_on, tr, tg, vl, bg, an, sm, status):
        """Steps k0 .. k0+n-1 at t = k t_mul / t_div; returns the steps done (see EV_* in status[0])."""
        if key == 0:  # never; the key keys numba's cache
            return 0
        x, y = eng[0], eng[8]
        for j in range(n):
            if not has_room(lm, tes_on, tg, bg):
                status[0] = EV_ROOM
                return j
            t_s = (k0 + j) * t_mul / t_div
            step_head(t_s, dt_s, ctl, ex, table_tq, table_th, demand[j], g, wave_t, wave_v, sv, bk, bz[j], tc, x)
            step_engine(eng, t_s, dt_s, sv[0][SERVO_X], bk[0][BRAKE_TORQUE], ex[E_HELD_RPM], ex[E_INERTIA])
            ev = step_tail(t_s, dt_s, x, y, lm, tc, tz[j], bk, tes_on, tr, tg, vl, bg, an, sm)
            if ev != 0:
                status[0] = ev
                return j + 1
        return n

    return SimpleNamespace(bench_steps=bench_steps, step_engine=step_engine, step_head=step_head,
                           step_head_only=step_head_only, step_tail=step_tail, has_room=has_room)


_compiled = _make_compiled(_dependency_key())
_bench_steps = _compiled.bench_steps


def _source_sha(obj: Any) -> str:
    try:
        return hashlib.sha256(inspect.getsource(obj).encode()).hexdigest()
    except (OSError, TypeError):
        return ""


_DEMAND_INLINE = _source_sha(ExperimentParams.torque_demand_Nm) == _DEMAND_SOURCE_SHA

_engine_inline: dict[str, bool] = {}  # the verdict of _engine_inline_ok, once per process


def _engine_inline_ok(params) -> bool:
    """Whether step_engine gives what SIEngine.step gives (bit for bit, state, outputs and
    delay lines, a few steps with the speed free and held); if not (the engine changed how it
    steps), Bench calls SIEngine.step from Python between the compiled halves of the step."""
    if "ok" not in _engine_inline:
        ok, why = False, ""
        try:
            a, b = SIEngine(params), SIEngine(params)
            for t_s, dt_s, th, load, held, inertia in ((0.0, 1e-3, 21.0, 60.0, math.nan, 0.3),
                                                       (1e-3, 1e-3, 35.0, 40.0, math.nan, 0.25),
                                                       (2e-3, 2e-3, 9.0, 80.0, 2100.0, 0.3)):
                a.step(t_s, dt_s, th, load_torque_Nm=load, speed_rpm=None if math.isnan(held) else held,
                       inertia_kgm2=inertia)
                _compiled.step_engine(_engine_arrays(b), t_s, dt_s, th, load, held, inertia)
            ok = all(np.array_equal(p, q, equal_nan=True) for p, q in
                     zip((a.x, a.y, a.buf1, a.buf2, a.meta1, a.meta2), (b.x, b.y, b.buf1, b.buf2, b.meta1, b.meta2)))
            why = "" if ok else "its results differ"
        except Exception as e:  # noqa: BLE001 - any failure means: use SIEngine.step
            why = f"{type(e).__name__}: {e}"
        if not ok and JIT:
            warnings.warn(f"bench.dyno: the compiled step loop cannot step the engine itself ({why}); "
                          "it calls SIEngine.step from Python (slower, same results) until "
                          "step_engine follows SIEngine.step again", RuntimeWarning, stacklevel=3)
        _engine_inline["ok"] = ok
    return _engine_inline["ok"]


def _no_tes() -> tuple:
    """Placeholder TES arrays (the compiled loop wants the same types whether or not there is a TES)."""
    f2, i1 = np.zeros((1, 2)), np.zeros(2, dtype=np.int64)
    tr = (np.zeros(16), np.zeros((2, 13)), np.zeros(2, dtype=np.int64), 1.0, 1.0, np.zeros(12), np.zeros(12))
    tg = (np.zeros(16), np.zeros(8), f2, i1, f2.copy(), i1.copy())
    vl = (np.zeros(8), np.zeros(4))
    bg = (np.zeros(8), np.zeros(7), np.zeros((1, 5)), 0.0, 0.0)
    return tr, tg, vl, bg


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
        self._ex = self._experiment_array()
        self.summary = np.zeros(N_SUMMARY)
        self._status = np.zeros(1, dtype=np.int64)
        self._zeros = np.zeros(0)
        self._entry = None  # the compiled step loop's entry point for this bench's argument types
        self._engine_inline: bool | None = None
        self._args_key: tuple | None = None
        self._args_val: tuple | None = None
        self.last: dict[str, float] = {}
        self.reset()
        self._prepare(1e-3)

    def _prepare(self, dt_s: float) -> None:
        """Compile (or load from numba's cache) the step loop now, not at the first step: a run's
        files are written after the bench is built, and a paced run should start stepping at once."""
        if self._engine_inline is None:
            self._engine_inline = _engine_inline_ok(self.p.engine)
        if self._engine_inline and self._entry is None:
            args = self._args(dt_s)
            z = self._zero(1)
            ctl, ex, tq, th, g, wt, wv, sv, bk, eng, lm, tc, tes_on, tr, tg, vl, bg, an, sm, status = args
            self._entry = _entry_point(_bench_steps, (0.0, 0, 1.0, 1.0, dt_s, ctl, ex, tq, th, z, g, wt, wv, sv, bk, z,
                                                      eng, lm, tc, z, tes_on, tr, tg, vl, bg, an, sm, status))

    # ------------------------------------------------------------------ set points
    def _experiment_array(self) -> np.ndarray:
        exp, sp = self.p.experiment, self.p.servo
        ex = np.zeros(N_EX)
        ex[E_KIND] = KIND_CODE[exp.kind] if (_DEMAND_INLINE and exp.kind in KIND_CODE) else -1.0
        ex[E_FIXED] = 1.0 if (exp.kind == "stationary" and exp.throttle_deg >= 0.0) else 0.0
        ex[E_THROTTLE_DEG] = exp.throttle_deg
        ex[E_TORQUE], ex[E_TORQUE_TO] = exp.torque_Nm, exp.torque_to_Nm
        ex[E_STEP_T], ex[E_RAMP] = exp.step_time_s, exp.ramp_s
        ex[E_AMP], ex[E_FREQ] = exp.amplitude_Nm, exp.frequency_Hz
        ex[E_PI] = 1.0 if exp.torque_pi else 0.0
        ex[E_KP], ex[E_KI] = exp.torque_pi_kp_deg_per_Nm, exp.torque_pi_ki_deg_per_Nm_s
        ex[E_TRAVEL_MIN], ex[E_TRAVEL_MAX] = sp.travel_min_deg, sp.travel_max_deg
        ex[E_HELD_RPM] = exp.speed_rpm if exp.speed_control == "ideal" else math.nan
        ex[E_INERTIA] = self.inertia_kgm2
        return ex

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

    def _needs_demand(self) -> bool:
        """True when the set point comes from the experiment's torque demand (the table is needed)."""
        return self.control.array[C_SOURCE] == SRC_EXPERIMENT and self._ex[E_FIXED] == 0.0

    def _table(self) -> tuple[np.ndarray, np.ndarray]:
        if self._needs_demand() and self._throttle_table is None:
            self._build_throttle_table()
        return self._throttle_table if self._throttle_table is not None else _DUMMY_TABLE

    def _demands(self, t: np.ndarray | list[float]) -> np.ndarray:
        """The torque demand at the times ``t`` when the compiled step cannot compute it."""
        if self._ex[E_KIND] >= 0.0 or not self._needs_demand():
            return np.zeros(len(t))
        d = self.p.experiment.torque_demand_Nm
        return np.array([d(float(x)) for x in t], dtype=float)

    def throttle_setpoint(self, t_s: float, dt_s: float) -> float:
        tq, th = self._table()
        g, wt, wv = self.siggen.packed()
        demand = float(self._demands([t_s])[0])
        has_last = "dyno.engine_torque_calc_Nm" in self.last
        last = float(self.last["dyno.engine_torque_calc_Nm"]) if has_last else 0.0
        return float(_py(throttle_setpoint_deg)(self.control.array, self._ex, float(t_s), float(dt_s), tq, th,
                                                demand, g, wt, wv, last, has_last))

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
            if self.tes is not None:  # the trigger set-up applies from this step on, then a manual open
                self.tes.configure(edge=cmd.edge, open_duration_s=cmd.duration_s, trigger_enabled=cmd.trigger_enabled)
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
        self.reset_summary()
        self._args_key = None  # gather the parts' arrays again at the next step
        self.last = self._collect(0.0)

    def reset_summary(self) -> None:
        """Start the running extremes (``summary``, slots ``SM_*``) again."""
        self.summary[:] = (math.inf, -math.inf, -math.inf, math.nan, math.inf, -math.inf, 0.0)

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
        """One physics step from ``t_s``; every signal after it."""
        self._run(float(t_s), 1, 1.0, 1.0, float(dt_s), None)
        self.last = self._collect(t_s + dt_s)
        return self.last

    def advance(self, k_start: int, k_end: int, dt_s: float, steps_per_s: float | None = None) -> dict[str, float]:
        """Steps k_start .. k_end-1, step k from t_k = k / steps_per_s (the loop's time grid) or,
        without ``steps_per_s``, t_k = k * dt_s; returns the signals after the last step (the
        same as ``step(t_k, dt_s)`` for each k in turn would). A NumericalFault carries the
        failing step's index k in ``step_index``."""
        n = int(k_end) - int(k_start)
        if n <= 0:
            return self.last
        t_mul, t_div = (1.0, float(steps_per_s)) if steps_per_s is not None else (float(dt_s), 1.0)
        t_end = self._run(float(k_start), n, t_mul, t_div, float(dt_s), int(k_start))
        self.last = self._collect(t_end)
        return self.last

    def _run(self, k0: float, n: int, t_mul: float, t_div: float, dt_s: float, k_index: int | None) -> float:
        """Run n steps from index k0 (t = k t_mul / t_div); returns the end time of the last one."""
        bz = self.brake.draw_noise(n)
        tz = self.torque_calc.draw_noise(n)
        bz = self._zero(n) if bz is None else bz
        tz = self._zero(n) if tz is None else tz
        demand = self._demands([(k0 + j) * t_mul / t_div for j in range(n)]) if self._ex[E_KIND] < 0 else self._zero(n)
        args = self._args(dt_s)
        status = self._status
        done = 0
        while done < n:
            status[0] = 0
            m = self._kernel(k0 + done, n - done, t_mul, t_div, dt_s, args, demand[done:], bz[done:], tz[done:])
            ev = int(status[0])
            if ev & EV_ROOM:
                self.lambda_meter.make_room()
                if self.tes is not None:
                    self.tes.trigger.make_room()
                    self.tes.bag.make_room()
                self._args_key = None  # a buffer was replaced
                args = self._args(dt_s)
                done += m
                continue
            done += m
            if ev:
                t_s = (k0 + (done - 1)) * t_mul / t_div
                if ev & EV_FIRE:
                    self.tes.trigger.fired()
                    if ev & EV_OPENED:
                        self.tes.valve.opened()
                if ev & EV_EMIT:
                    self.analyzer.emit(t_s, dt_s)
                if ev & EV_FAULT:
                    self.engine.throttle_deg = self.servo.angle_deg
                    try:
                        self._collect(t_s + dt_s)
                    except NumericalFault as e:
                        if k_index is not None:
                            e.step_index = k_index + done - 1
                        raise
        self.engine.throttle_deg = self.servo.angle_deg
        return (k0 + (n - 1)) * t_mul / t_div + dt_s

    def _zero(self, n: int) -> np.ndarray:
        if len(self._zeros) < n:
            self._zeros = np.zeros(max(n, 2 * len(self._zeros), 128))
        return self._zeros

    def _args(self, dt_s: float) -> tuple:
        """The arrays of every part for the compiled step (per-dt constants for ``dt_s``); rebuilt
        when ``dt_s``, the signal generator's settings, the throttle table or a buffer changes."""
        table, packed = self._table(), self.siggen.packed()
        key = (dt_s, table, packed)
        k = self._args_key
        if k is None or k[0] != dt_s or k[1] is not table or k[2] is not packed:
            self._args_val = self._build_args(dt_s, table, packed)
            self._args_key = key
        return self._args_val

    def _build_args(self, dt_s: float, table: tuple, packed: tuple) -> tuple:
        e, lm, tc, an, sv, bk = self.engine, self.lambda_meter, self.torque_calc, self.analyzer, self.servo, self.brake
        tq, th = table
        g, wt, wv = packed
        eng = _engine_arrays(e)
        lma = (lm._s, lm._k, lm._hist, lm._m, lm.lag(dt_s))
        tca = (tc._s, tc._k, tc.coeffs(dt_s))
        p = an.p
        ana = (an._s, an._stages, an.coeffs(dt_s), an._line.buf, an._line.meta, an._line.min_step, an._x_in,
               an._before, an._u, float(p.sample_delay_s), float(p.clock_offset_s), float(p.output_rate_Hz))
        if self.tes is not None:
            tes = self.tes
            tr, trg, vl, bag = tes.transport, tes.trigger, tes.valve, tes.bag
            tra = (tr._s, tr._delay.buf, tr._delay.meta, tr._delay.min_step, tr.volume_m3, tr._in, tr._out)
            tga = (trg._s, trg._k, trg._qmax, trg._mmax, trg._qmin, trg._mmin)
            vla = (vl._s, vl._k)
            bga = (bag._s, bag._moles, bag._parcels, float(bag.p.split_fraction), float(bag.p.provenance_bin_s))
        else:
            tra, tga, vla, bga = _NO_TES
        return (self.control.array, self._ex, tq, th, g, wt, wv, (sv._s, sv._k, sv.coeffs(dt_s)),
                (bk._s, bk._k, bk.coeffs(dt_s)), eng, lma, tca, self.tes is not None, tra, tga, vla, bga, ana,
                self.summary, self._status)

    def _kernel(self, k0: float, n: int, t_mul: float, t_div: float, dt_s: float, args: tuple,
                demand: np.ndarray, bz: np.ndarray, tz: np.ndarray) -> int:
        ctl, ex, tq, th, g, wt, wv, sv, bk, eng, lm, tc, tes_on, tr, tg, vl, bg, an, sm, status = args
        if self._engine_inline is None:
            self._engine_inline = _engine_inline_ok(self.p.engine)
        if not self._engine_inline:
            return self._kernel_engine_in_python(k0, n, t_mul, t_div, dt_s, args, demand, bz, tz)
        call = (k0, n, t_mul, t_div, dt_s, ctl, ex, tq, th, demand, g, wt, wv, sv, bk, bz, eng, lm, tc, tz, tes_on, tr,
                tg, vl, bg, an, sm, status)
        if self._entry is None:
            self._entry = _entry_point(_bench_steps, call)
        return int(self._entry(*call))

    def _kernel_engine_in_python(self, k0, n, t_mul, t_div, dt_s, args, demand, bz, tz) -> int:
        """The step loop with ``SIEngine.step`` called from Python (see _engine_inline_ok)."""
        ctl, ex, tq, th, g, wt, wv, sv, bk, eng, lm, tc, tes_on, tr, tg, vl, bg, an, sm, status = args
        e = self.engine
        held = None if math.isnan(ex[E_HELD_RPM]) else float(ex[E_HELD_RPM])
        for j in range(n):
            if not _compiled.has_room(lm, tes_on, tg, bg):
                status[0] = EV_ROOM
                return j
            t_s = (k0 + j) * t_mul / t_div
            _compiled.step_head_only(t_s, dt_s, ctl, ex, tq, th, demand[j], g, wt, wv, sv, bk, bz[j], tc, e.x)
            e.step(t_s, dt_s, self.servo.angle_deg, load_torque_Nm=self.brake.torque_Nm, speed_rpm=held,
                   inertia_kgm2=self.inertia_kgm2)
            ev = _compiled.step_tail(t_s, dt_s, e.x, e.y, lm, tc, tz[j], bk, tes_on, tr, tg, vl, bg, an, sm)
            if ev != 0:
                status[0] = ev
                return j + 1
        return n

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


def _py(f):
    """The plain-Python function behind a (possibly) compiled one."""
    return getattr(f, "py_func", f)


def _entry_point(dispatcher, args: tuple):
    """The compiled function of ``dispatcher`` for the types of ``args``, called without numba's
    per-call type dispatch (which costs ~40 us for these arguments, the engine's named tuples
    above all). Compiles (or loads from the cache) on first use; without numba, the function."""
    if not JIT:
        return dispatcher
    return dispatcher.compile(tuple(dispatcher.typeof_pyval(a) for a in args))


_DUMMY_TABLE = (np.array([0.0, 1.0]), np.array([0.0, 0.0]))
_NO_TES = _no_tes()

