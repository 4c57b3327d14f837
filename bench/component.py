"""The component protocol: what every part of the bench declares.

A part (engine, brake, servo, an instrument, a TES piece, ...) is a subclass of
:class:`Component` that declares, as class attributes:

* ``State`` -- its named state, a record dtype (``self.state.excitation``, compiled code too);
* ``Outputs`` -- the record its step writes its outputs to (``self.y``), one field per output;
  ``signals`` maps each field to its catalogue name (``bench.signals``);
* ``bundles`` -- records other parts read whole (the exhaust gas at the port, ``GAS``), by
  attribute -> bundle signal name;
* ``inputs`` -- :class:`Input` s: the step function's argument, the catalogue signal feeding it,
  and whether the part needs the producer's value of *this* step (``feedthrough``, the producer
  steps first) or of the step before (the part steps first);
* ``data`` -- the attributes handed to the step function after ``(t_s, dt_s)``, in its order
  (records and arrays: state, parameters, per-step coefficients, outputs, buffers);
* ``events`` -- what can make the step leave the compiled loop (an analyser sample, a valve
  opening, a full buffer, a numerical fault): the step returns a bit mask of them (bit i =
  ``events[i]``), and :meth:`on_event` handles it in Python after the step;
* ``noise_stream`` -- the seed stream of a part that draws one standard-normal number per step
  (its last argument), ``None`` for none;
* ``step_function`` -- the one compiled function that advances it:
  ``step(t_s, dt_s, *data, *inputs[, z]) -> events``.

and implements :meth:`settle` (the steady state of the operating point), :meth:`prepare`
(per-step coefficients for a step size) and, where needed, :meth:`on_event` and :meth:`values`.

Settings: the values a part reads are declared in its parameter table (``bench.settings``; the
registry line names the table, ``bench.parts``). A running part is changed only through its
declared live settings: :meth:`set_setting` (the part rebuilds what it derives from them, in
:meth:`apply_settings`), read back with :meth:`get_setting`; nothing outside the part writes its
fields. A part that puts inertia on the crank says how much (:meth:`crank_inertia_kgm2`), a part
with explicit dynamics says which step it can take (:meth:`check_step`), and a part with live
switches outside its table (the fault switches) declares them (:meth:`extra_settings`).

What the bench asks of a part by what it is, not by its name: a part declares its ``roles``
(:data:`ROLES` says what each promises; ``Bench.role(name)`` finds the one part of a bench that
has it), and a part that keeps run summary values gives them (:meth:`summary_values`, the run's
summary in run.json; :meth:`restart_summary` starts them again).

The step function is the only implementation of the part's physics: :meth:`step` here, the
bench's generated loop (``bench.codegen``), the tests and ``bench validate`` all call it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, ClassVar

import numpy as np
from bench._jit import entry_point
from bench.codegen import part_entry

from bench import settings as _settings


DATA_VERSION = 0  # counts Component.data_changed calls (a bench's gathered arguments are that old)


ROLES: dict[str, str] = {
    "crank_torque": "the crank's torque source, asked for the steady torque of the first operating point "
                    "(steady_point(throttle_deg, speed_rpm).torque_Nm): the engine",
    "throttle_command": "who sets the throttle (throttle_for_torque(torque_Nm), set_can(angle_deg), state.source)",
}


class NumericalFault(RuntimeError):
    """A NaN or a negative mass in the physics: the run stops with this message (SPEC 14).

    ``step_index`` (when set by ``Bench.advance``): the index k of the step that failed."""

    step_index: int | None = None


@dataclass(frozen=True)
class Input:
    """A part's input: ``name`` (the step function's argument), the catalogue ``signal`` that
    feeds it, and ``feedthrough`` (True: this step's value, the producer steps first; False: the
    value at the start of the step, from the step before, the part steps before its producer)."""

    name: str
    signal: str
    feedthrough: bool = True


@dataclass
class OperatingPoint:
    """The operating point a bench settles at (``Bench.reset``): time, speed, the throttle of
    the first set point and the engine's steady torque there (evaluated when first asked)."""

    t_s: float
    speed_rpm: float
    throttle_deg: float = math.nan
    steady_torque: Callable[[float, float], float] | None = field(default=None, repr=False)
    _torque_Nm: float | None = field(default=None, repr=False)

    @property
    def torque_Nm(self) -> float:
        """The engine's steady (lambda = 1) torque at ``throttle_deg`` and ``speed_rpm``."""
        if self._torque_Nm is None:
            if self.steady_torque is None or math.isnan(self.throttle_deg):
                raise RuntimeError("the operating point's torque is asked for before its throttle is known")
            self._torque_Nm = float(self.steady_torque(self.throttle_deg, self.speed_rpm))
        return self._torque_Nm


class BuildContext:
    """What a part's ``build(params, ctx)`` may use: the bench's parameters, the other parts
    (``part(name)``, built on demand) and the bench's random streams (``rng(stream)``: the same
    draws for a stream whatever other parts the bench has)."""

    def __init__(self, params, builders: dict[str, Callable[["BuildContext"], "Component"]] | None = None) -> None:
        self.params = params
        self.parts: dict[str, Component] = {}
        self._builders = builders or {}
        self._building: list[str] = []

    def part(self, name: str) -> "Component":
        """The part ``name`` of this bench (built now if it is not yet)."""
        if name not in self.parts:
            if name not in self._builders:
                raise KeyError(f"this bench has no part {name!r} (parts: {', '.join(self._builders)})")
            if name in self._building:
                raise RuntimeError(f"parts {' -> '.join(self._building + [name])} need each other to be built")
            self._building.append(name)
            try:
                p = self._builders[name](self)
            finally:
                self._building.pop()
            p.name = name
            self.parts[name] = p
        return self.parts[name]

    def rng(self, stream: int) -> np.random.Generator:
        # == the stream-th child of SeedSequence(seed).spawn(...)
        return np.random.default_rng(np.random.SeedSequence(self.params.seed, spawn_key=(stream,)))


def as_argument(v):
    """What compiled code gets for a data item or input: a record as its one-element array (the
    record must be the only element of its array, as ``bench.component.record`` makes them)."""
    if isinstance(v, np.void):
        base = v.base
        if not isinstance(base, np.ndarray) or base.size != 1:
            raise TypeError("a record handed to compiled code must be the only element of its array "
                            "(make it with bench.component.record)")
        return base.view(np.ndarray)
    return v


def record(dtype: np.dtype, **values: Any):
    """A zeroed record of ``dtype`` (attribute access in Python and in compiled code), with
    ``values`` set."""
    rec = np.zeros(1, dtype).view(np.recarray)[0]
    for k, v in values.items():
        rec[k] = v
    return rec


def copy_into(dst, src) -> None:
    """Copy every field of record ``src`` into record ``dst`` (same dtype), nested records too."""
    for name in dst.dtype.names:
        if dst.dtype[name].names is not None:
            copy_into(dst[name], src[name])
        elif dst.dtype[name].shape:
            dst[name][...] = src[name]
        else:
            dst[name] = src[name]


def zero(rec) -> None:
    """Set every field of ``rec`` to zero."""
    copy_into(rec, np.zeros(1, rec.dtype).view(np.recarray)[0])


def as_dict(rec) -> dict[str, Any]:
    """A record's fields as Python values (for reports and tests)."""
    out = {}
    for name in rec.dtype.names:
        v = rec[name]
        out[name] = v.tolist() if isinstance(v, np.ndarray) else v.item()
    return out


class Component:
    """Base class of the bench's parts; see the module docstring for what a part declares."""

    State: ClassVar[np.dtype | None] = None
    Outputs: ClassVar[np.dtype | None] = None
    signals: ClassVar[dict[str, str]] = {}
    bundles: ClassVar[dict[str, str]] = {}
    inputs: ClassVar[tuple[Input, ...]] = ()
    data: ClassVar[tuple[str, ...]] = ()
    events: ClassVar[tuple[str, ...]] = ()
    noise_stream: ClassVar[int | None] = None
    step_function: ClassVar[Callable[..., int]]
    roles: ClassVar[tuple[str, ...]] = ()  # what the bench asks of the part (ROLES)

    name: str = ""  # the part's name in a bench (set by the bench; the registry's name)
    table: str = ""  # the parameter table ``self.params`` holds (set by the bench from the registry line)
    noisy: bool = False  # draws its noise (noise_stream) in this configuration

    # ------------------------------------------------------------------ settings
    @classmethod
    def crank_inertia_kgm2(cls, params) -> float:
        """The rotating inertia this part puts on the crank in configuration ``params`` (kg m2)."""
        return 0.0

    @classmethod
    def extra_settings(cls) -> list:
        """Live settings the part declares outside its parameter table (``bench.settings.Setting``)."""
        return []

    def check_step(self, dt_s: float) -> None:
        """A ConfigError when ``dt_s`` is too large for the part's explicit dynamics."""

    def _own(self, key: str) -> str | None:
        t = self.table
        return key[len(t) + 1:] if t and key.startswith(t + ".") else None

    def reads_setting(self, key: str) -> bool:
        """Whether the part reads setting ``key`` (in its table, or one it declares outside it)."""
        return self._own(key) is not None or any(s.key == key for s in self.extra_settings())

    def get_setting(self, key: str) -> Any:
        """The value of setting ``key`` the part uses now; KeyError when the part does not read it."""
        rest = self._own(key)
        if rest is None or "params" not in self.__dict__:
            raise KeyError(key)
        return _settings.get(self.params, rest)

    def set_setting(self, key: str, value: Any, by: str = "") -> bool:
        """A new value of a declared live setting while running (checked by the caller against the
        declaration): the part's table is replaced and :meth:`apply_settings` rebuilds what the part
        derives from it. ``by``: who asks (XCP, CAN). Returns False when the part does not read ``key``."""
        rest = self._own(key)
        if rest is None or type(self).apply_settings is Component.apply_settings:
            return False  # (a part whose table has no live setting it rebuilds from)
        self.params = _settings.replaced(self.params, rest, value)
        self.apply_settings(key)
        return True

    def apply_settings(self, key: str) -> None:
        """Rebuild what the part derives from ``self.params`` after setting ``key`` changed (its
        constants record, in place: the compiled loop holds it). A part that takes live settings
        through this default :meth:`set_setting` implements it."""

    # ------------------------------------------------------------------ the protocol
    def summary_values(self) -> dict[str, Any] | None:
        """The run summary values this part keeps (running extremes since the bench settled), for
        ``Bench.summary`` and run.json; None for a part that keeps none."""
        return None

    def restart_summary(self) -> None:
        """Start the part's run summary values again (``Bench.restart_summary``)."""

    def settle(self, point: OperatingPoint, inputs: dict[str, Any]) -> None:
        """Put the part in the steady state of ``point``; ``inputs``: the values of its input
        signals (by input name) from the parts that settled before it."""

    def prepare(self, dt_s: float) -> None:
        """Fill the per-step coefficients for steps of ``dt_s`` (in place)."""

    def on_event(self, mask: int, t_s: float, dt_s: float) -> None:
        """Handle the events (bit mask) the step starting at ``t_s`` returned."""

    def publishes(self) -> bool:
        """Whether the part has output values yet (a part that has none, e.g. an analyser before
        its first sample, is left out of the signals: absent, not zero)."""
        return True

    def values(self) -> dict[str, float]:
        """This part's output signals by catalogue name (the output record, as floats)."""
        if not self.signals:
            return {}
        y = self.y
        return {sig: float(y[f]) for f, sig in self.signals.items()}

    def draw_noise(self, n: int) -> np.ndarray | None:
        """The next ``n`` standard-normal draws of the part's noise (None without noise)."""
        return self.rng.standard_normal(n) if self.noisy else None

    # ------------------------------------------------------------------ helpers
    def data_values(self) -> tuple:
        return tuple(getattr(self, d) for d in self.data)

    def call_step(self, t_s: float, dt_s: float, *inputs: Any) -> int:
        """One step through the compiled step function (inputs in the order of ``inputs``), with the
        part's noise drawn for it and its events handled. Returns the event mask.

        The part's data go to compiled code as they are when the first step is called; a part that
        replaces one of them (a grown buffer, new settings) calls :meth:`data_changed`."""
        self.prepare(float(dt_s))
        c = self.__dict__.get("_call")
        if c is None or len(c[2]) != len(inputs) or any(isinstance(v, np.void) != r for v, r in zip(inputs, c[2])):
            c = self._call = self._entry_for(float(t_s), float(dt_s), inputs)
        fn, data, records = c
        ins = [as_argument(v) if r else float(v) for v, r in zip(inputs, records)]
        if self.noise_stream is not None:
            z = self.draw_noise(1)
            ins.append(float(z[0]) if z is not None else 0.0)
        ev = fn(float(t_s), float(dt_s), *data, *ins)
        if ev:
            self.on_event(ev, float(t_s), float(dt_s))
        return ev

    def _entry_for(self, t_s: float, dt_s: float, inputs: tuple) -> tuple:
        records = tuple(isinstance(v, np.void) for v in inputs)
        data = tuple(as_argument(v) for v in self.data_values())
        probe = (t_s, dt_s, *data, *(as_argument(v) if r else float(v) for v, r in zip(inputs, records)))
        if self.noise_stream is not None:
            probe += (0.0,)
        return entry_point(part_entry(self, records), probe), data, records

    def data_changed(self) -> None:
        """Say that a data item was replaced: the next Python step, and every bench, gathers the
        parts' data again."""
        global DATA_VERSION
        self.__dict__.pop("_call", None)
        DATA_VERSION += 1

    @classmethod
    def step_callable(cls) -> Callable[..., int]:
        """The compiled step function (numba dispatcher; the function itself with BENCH_NO_JIT=1)."""
        f = cls.step_function
        return f.__func__ if isinstance(f, staticmethod) else f

    @classmethod
    def event_bit(cls, event: str) -> int:
        return 1 << cls.events.index(event)

    def describe(self) -> dict[str, Any]:
        """What the part declares, for ``bench wiring`` and tests."""
        return {
            "part": self.name, "class": type(self).__name__,
            "inputs": [(i.name, i.signal, i.feedthrough) for i in self.inputs],
            "outputs": dict(self.signals), "bundles": dict(self.bundles), "events": list(self.events),
            "state": list(self.State.names) if self.State is not None else [],
        }
