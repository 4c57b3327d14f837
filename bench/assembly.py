"""The Bench: the registry's parts, wired by signal name, stepped by a loop built from the wiring.

``Bench(params)`` builds the parts the configuration wants (``bench.parts``), checks the
connection table and orders the steps (``bench.wiring``), and gets the compiled step loop that
the wiring describes (``bench.codegen``). The loop (bench/loop.py) owns time: ``step(t_s, dt_s)``
runs one physics step and returns every signal of the bench by its name; ``advance(k_start,
k_end, dt_s)`` runs many steps in one call and returns the signals after the last one (what
``step`` would have returned then). No I/O, no clock.

The outputs of all parts live in one float array, the signal bus (each part's output record is a
view of its stretch), so the signals after a run of steps are one ``tolist`` away. What needs
Python leaves the compiled loop as an event of the part that declares it (an analyser sample, a
valve opening, a full buffer, a numerical fault): the loop stops after that step, the part
handles it (``Component.on_event``) and the loop goes on. Per-step noise (the load cell, the
speed counter) is drawn from each part's Generator for the whole run of steps before it (the same
sequence as one draw per step).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from bench import codegen, component
from bench._jit import entry_point
from bench.component import BuildContext, Component, NumericalFault, OperatingPoint, as_argument, copy_into, record
from bench.config import ConfigError, nearest
from bench.parts import PARTS, Part, active
from bench.params import BenchParams, extra_settings, table_settings
from bench.settings import Setting, resolve
from bench.tes_valve.valve import TesSampler
from bench.wiring import Wiring, compile_wiring


def build_parts(params: BenchParams, registry: tuple[Part, ...] = PARTS) -> list[Component]:
    """The parts of ``registry`` that ``params`` wants, built, in registry order (each told the
    table its line names, ``Component.table``)."""
    wanted = active(params, registry)
    builders = {p.name: (lambda ctx, p=p: _built(p, ctx)) for p in wanted}
    ctx = BuildContext(params, builders)
    return [ctx.part(p.name) for p in wanted]


def _built(line: Part, ctx: BuildContext) -> Component:
    part = line.cls().build(ctx.params, ctx)
    if not part.table:
        part.table = next(iter(line.tables), line.reads[0] if line.reads else "")
    return part


def declared_live(params: BenchParams, registry: tuple[Part, ...] = PARTS) -> dict[str, Setting]:
    """What may change while running: the live settings of the registry's tables and of the parts
    ``params`` wants (``Component.extra_settings``), by key, in declared order."""
    return {s.key: s for s in (*table_settings(registry), *extra_settings(active(params, registry))) if s.live}


def settings_read(live: dict[str, Setting], parts: list[Component]) -> tuple[Setting, ...]:
    """The settings of ``live`` that one of ``parts`` reads (``Component.reads_setting``), in order:
    a setting's index here is its id in the CAN frame ``cmd_set_setting``."""
    return tuple(s for s in live.values() if any(p.reads_setting(s.key) for p in parts))


def wiring_for(params: BenchParams, registry: tuple[Part, ...] = PARTS) -> Wiring:
    return compile_wiring(build_parts(params, registry))


class Recorder:
    """Rows of every bus signal that the compiled loop records after each step ending on a
    multiple of ``every`` steps (``Bench.advance(..., record=)``): ``names`` the columns,
    ``take()`` the rows so far (times, rows) and starts again. ``capacity`` rows at most per
    take; a run of steps longer than ``capacity * every`` must be split by the caller."""

    def __init__(self, bench: "Bench", every: int, capacity: int) -> None:
        self.names = tuple(bench._bus_names)
        self.every = int(every)
        self.capacity = int(capacity)
        self.rows = np.zeros((self.capacity, len(self.names)))
        self.t = np.zeros(self.capacity)
        self.i = np.array([0, self.every], dtype=np.int64)  # next row, every

    def take(self) -> tuple[np.ndarray, np.ndarray]:
        n = int(self.i[0])
        self.i[0] = 0
        return self.t[:n].copy(), self.rows[:n].copy()


MOTORING_TOLERANCE_NM = 0.5  # a first operating point needing less motoring settles a few rpm lower


class Bench:
    """The parts of a configuration, wired and stepped. A part is ``bench.parts[name]`` (its
    registry name); the bench's own concepts are its properties: ``control`` (who sets the
    throttle), ``tes_sampler`` (the TES parts grouped), ``summary``, ``live_settings``."""

    def __init__(self, params: BenchParams, registry: tuple[Part, ...] = PARTS) -> None:
        self.p = params
        self.registry = registry
        self.wiring = compile_wiring(build_parts(params, registry))
        self.parts: dict[str, Component] = dict(self.wiring.parts)
        self.order = self.wiring.order
        self._event_parts = [p for p in self.order if p.events]
        self._noisy = [p for p in self.order if p.noise_stream is not None]
        # parts whose outputs may be absent (an analyser before its first sample)
        self._publishers = [p for p in self.order if type(p).publishes is not Component.publishes]
        self._loop = codegen.compiled_loop(self.wiring)
        self._events = record(codegen.events_dtype(self.wiring))
        self._events_arg = as_argument(self._events)
        self._bus_names, self._bus = self._make_bus()
        self._no_record = Recorder(self, 0, 1)  # the loop's recording arguments when nothing is recorded
        self._zeros = np.zeros(0)
        self._entry = None
        self._args_ids: list[int] | None = None
        self._args_version = -1
        self._args_val: list = []
        self.is_tes = params.experiment.kind == "tes"
        self.inertia_kgm2 = params.inertia_kgm2
        self.live = declared_live(params, registry)
        self.last: dict[str, float] = {}
        self._tes_sampler: TesSampler | None | bool = None  # (False: looked, the bench has none)
        self._live_settings: tuple[Setting, ...] | None = None
        self.reset()
        self._prepare(1e-3)

    # ------------------------------------------------------------------ the parts
    # A part is ``bench.parts[name]`` (its registry name); what the bench asks of a part by what it
    # is, not by its name, the part declares (``Component.roles``, ``Component.summary_values``).
    def role(self, role: str) -> Component:
        """The part of this bench that declares ``role`` (``bench.component.ROLES``); a ConfigError
        when none or more than one does."""
        having = [p for p in self.order if role in p.roles]
        if len(having) != 1:
            raise ConfigError(f"this bench has {len(having)} parts with the role {role!r} "
                              f"({', '.join(p.name for p in having) or 'none'}); it needs exactly one "
                              f"(roles: {', '.join(component.ROLES)})")
        return having[0]

    @property
    def tes_sampler(self) -> TesSampler | None:
        """The bench's TES sampler: its transport, trigger, valve and bag grouped
        (``bench.tes_valve.valve.TesSampler``: open the valve, change the trigger, read the bag);
        None on a bench that samples nothing (an experiment not of kind ``tes``)."""
        if self._tes_sampler is None:
            self._tes_sampler = TesSampler.of(self.order) or False
        return self._tes_sampler or None

    @property
    def control(self) -> Component:
        """Who sets the throttle: the part with the role ``throttle_command``."""
        return self.role("throttle_command")

    def report(self) -> str:
        """The connection table in step order (what ``bench wiring`` prints)."""
        return self.wiring.table()

    # ------------------------------------------------------------------ the signal bus
    def _make_bus(self) -> tuple[list[str], np.ndarray]:
        names: list[str] = []
        sizes = []
        for p in self.order:
            if p.Outputs is None:
                continue
            if any(p.Outputs[f] != np.float64 for f in p.Outputs.names):
                raise TypeError(f"{type(p).__name__}.Outputs: every output must be a float64 field")
            sizes.append((p, len(p.Outputs.names)))
            names += [p.signals[f] for f in p.Outputs.names]
        bus = np.zeros(len(names))
        off = 0
        self._bus_columns: dict[str, slice] = {}
        for p, n in sizes:
            self._bus_columns[p.name] = slice(off, off + n)
            view = bus[off:off + n].view(p.Outputs).view(np.recarray)[0]
            copy_into(view, p.y)
            p.y = view
            p.data_changed()
            off += n
        return names, bus

    def _collect(self) -> dict[str, float]:
        out = dict(zip(self._bus_names, self._bus.tolist()))
        for p in self._publishers:
            if not p.publishes():
                for sig in p.signals.values():
                    out.pop(sig, None)
        return out

    # ------------------------------------------------------------------ state
    def reset(self, t_s: float = 0.0) -> None:
        """The steady state of the first operating point: every part settles in step order."""
        exp = self.p.experiment
        engine = self.role("crank_torque")
        point = OperatingPoint(t_s=t_s, speed_rpm=exp.speed_rpm,
                               steady_torque=lambda th, n: engine.steady_point(th, n).torque_Nm)
        for part in self.order:
            part.settle(point, self.inputs_of(part.name))
        if point.torque_Nm < -MOTORING_TOLERANCE_NM and exp.speed_control == "brake":
            raise ConfigError(
                f"experiment: at its first operating point ({point.throttle_deg:.2f} deg, {point.speed_rpm:g} rpm) the "
                f"engine makes {point.torque_Nm:.2f} Nm: it would have to be motored, and an eddy-current brake cannot "
                "motor the engine; choose a higher torque_Nm or throttle_deg, a lower speed_rpm, or "
                "speed_control = 'ideal'")
        self.last = self._collect()

    def check_step(self, dt_s: float) -> None:
        """A ConfigError when ``dt_s`` is too large for a part's explicit dynamics (each part checks
        its own: ``Component.check_step``)."""
        for part in self.order:
            part.check_step(dt_s)

    def restart_summary(self) -> None:
        """Start the run summary values (``summary``) again."""
        for p in self.order:
            p.restart_summary()

    @property
    def summary(self) -> dict[str, Any]:
        """The run summary values of every step since the reset (the parts that keep them,
        ``Component.summary_values``: lambda, torque and speed extremes, stalled)."""
        out: dict[str, Any] = {}
        for p in self.order:
            out.update(p.summary_values() or {})
        return out

    def inputs_of(self, part: str) -> dict[str, Any]:
        """The values of a part's inputs now, by input name (records for bundles)."""
        out = {}
        for c in self.wiring.inputs_of(part):
            src = self.parts[c.source.part]
            out[c.input.name] = getattr(src, c.source.field) if c.source.bundle else float(src.y[c.source.field])
        return out

    def throttle_for_torque(self, torque_Nm: float) -> float:
        """The inverse stationary map at the experiment speed (the throttle command's table)."""
        return self.control.throttle_for_torque(torque_Nm)

    # ------------------------------------------------------------------ live settings (XCP, CAN)
    def setting(self, key: str) -> Setting:
        """The declaration of the live setting ``key``; a ConfigError names the nearest ones."""
        if key not in self.live:
            raise ConfigError(f"{key}: not a live setting of this bench (a setting may change while running only "
                              f"where its part declares it live); nearest: {', '.join(nearest(key, list(self.live)))}")
        return self.live[key]

    @property
    def live_settings(self) -> tuple[Setting, ...]:
        """The live settings some part of this bench reads, in declared order (registry order, then
        each table's); a setting's index here is its id in the CAN frame ``cmd_set_setting``."""
        if self._live_settings is None:
            self._live_settings = settings_read(self.live, self.order)
        return self._live_settings

    def write_setting(self, key: str, value: Any, by: str = "", required: bool = True) -> bool:
        """Set the live setting ``key`` while running (``by``: who asks, for the parts' logs): checked
        against its declaration, then handed to every part that reads it (``Component.set_setting``);
        the next step uses it. False when no part of this bench reads it (a ConfigError if
        ``required``)."""
        if key not in self.live and not required:
            return False  # (a command to a part this bench lacks)
        v = self.setting(key).check(value)
        taken = [p.set_setting(key, v, by=by) for p in self.order]
        if not any(taken) and required:
            raise ConfigError(f"{key}: no part of this bench reads it (its part is not in this configuration)")
        self.last = self._collect()  # (an action may change outputs in place: a restarted engine)
        return any(taken)

    def read_setting(self, key: str) -> Any:
        """The value of the live setting ``key`` that the part reading it uses now."""
        self.setting(key)
        for p in self.order:
            try:
                return p.get_setting(key)
            except KeyError:
                continue
        raise ConfigError(f"{key}: no part of this bench reads it (its part is not in this configuration)")

    def apply_command(self, cmd, t_s: float) -> None:
        """Apply a validated CAN command (``bench.can.commands``) at simulated time ``t_s``: the
        setting writes it decodes to (``cmd.writes()``), in order; ``NOW`` in a value is ``t_s``, a
        ``Signal`` the signal's value after the last step."""
        for key, value in cmd.writes():  # (a command to a part this bench lacks changes nothing)
            self.write_setting(key, resolve(value, t_s, self.last), by="CAN", required=False)
        self.last = self._collect()

    # ------------------------------------------------------------------ the step
    def step(self, t_s: float, dt_s: float) -> dict[str, float]:
        """One physics step from ``t_s``; every signal after it."""
        self._run(float(t_s), 1, 1.0, 1.0, float(dt_s), None)
        self.last = self._collect()
        return self.last

    def advance(self, k_start: int, k_end: int, dt_s: float, steps_per_s: float | None = None,
                record: "Recorder | None" = None) -> dict[str, float]:
        """Steps k_start .. k_end-1, step k from t_k = k / steps_per_s (the loop's time grid) or,
        without ``steps_per_s``, t_k = k * dt_s; returns the signals after the last step (the
        same as ``step(t_k, dt_s)`` for each k in turn would). A NumericalFault carries the
        failing step's index k in ``step_index``. ``record``: every signal after each step that
        ends on a multiple of ``record.every`` steps goes into its rows (what the signals would
        have been then; absent ones NaN)."""
        n = int(k_end) - int(k_start)
        if n <= 0:
            return self.last
        t_mul, t_div = (1.0, float(steps_per_s)) if steps_per_s is not None else (float(dt_s), 1.0)
        self._run(float(k_start), n, t_mul, t_div, float(dt_s), int(k_start), record or self._no_record)
        self.last = self._collect()
        return self.last

    def _args(self, dt_s: float) -> list:
        """Every part's data for the compiled loop, in the loop's argument order (per-step
        coefficients prepared for ``dt_s``; records as their one-element arrays). The converted
        list is kept while every data item is the same object (a part that grows a buffer or
        takes new settings rebinds it)."""
        for p in self.order:  # (each part keeps its coefficients for the last dt it was prepared for)
            p.prepare(dt_s)
        if self._args_version == component.DATA_VERSION:
            return self._args_val
        items = [getattr(p, d) for p in self.order for d in p.data]
        ids = list(map(id, items))
        if ids != self._args_ids:
            self._args_val = [as_argument(v) for v in items]
            self._args_ids = ids
        self._args_version = component.DATA_VERSION
        return self._args_val

    def _prepare(self, dt_s: float) -> None:
        """Compile (or load from the cache) the step loop now, not at the first step: a run's files
        are written after the bench is built, and a paced run should start stepping at once."""
        if self._entry is None:
            z = self._zero(1)
            r = self._no_record
            self._entry = entry_point(self._loop, (0.0, 0, 1.0, 1.0, float(dt_s), self._events_arg, *self._args(dt_s),
                                                   *[z for _ in self._noisy], self._bus, r.rows, r.t, r.i))

    def _zero(self, n: int) -> np.ndarray:
        if len(self._zeros) < n:
            self._zeros = np.zeros(max(n, 2 * len(self._zeros), 128))
        return self._zeros

    def _run(self, k0: float, n: int, t_mul: float, t_div: float, dt_s: float, k_index: int | None,
             rec: "Recorder | None" = None) -> float:
        """Run n steps from index k0 (t = k t_mul / t_div); returns the end time of the last one."""
        rec = rec or self._no_record
        noise = []
        for p in self._noisy:
            z = p.draw_noise(n) if p.noisy else None
            noise.append(self._zero(n) if z is None else z)
        ev = self._events
        flags = self._events_arg.view(np.int64)  # every events field is an int64
        done = 0
        while done < n:
            args = self._args(dt_s)
            flags[:] = 0
            r0 = int(rec.i[0])
            m = self._entry(k0 + done, n - done, t_mul, t_div, dt_s, self._events_arg, *args,
                            *[z[done:] for z in noise], self._bus, rec.rows, rec.t, rec.i)
            done += m
            if flags.any():
                t_s = (k0 + (done - 1)) * t_mul / t_div
                errors = []
                for p in self._event_parts:
                    mask = int(ev[p.name])
                    if mask:
                        try:
                            p.on_event(mask, t_s, dt_s)
                        except Exception as e:  # noqa: BLE001 - every part handles its events; then raise
                            errors.append(e)
                if errors:
                    if isinstance(errors[0], NumericalFault) and k_index is not None:
                        errors[0].step_index = k_index + done - 1
                    raise errors[0]
                # a row of the step that stopped the loop holds the signals after its events
                if rec.i[0] > r0 and rec.t[rec.i[0] - 1] == (k0 + done) * t_mul / t_div:
                    rec.rows[rec.i[0] - 1] = self._bus
            if rec.i[0] > r0:
                for p in self._publishers:  # absent outputs (an analyser before its first sample)
                    if not p.publishes():
                        rec.rows[r0:rec.i[0], self._bus_columns[p.name]] = np.nan
        return (k0 + (n - 1)) * t_mul / t_div + dt_s

