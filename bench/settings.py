"""Settings: the values a part reads, each declared once, next to the part.

A part's parameter table is a frozen dataclass (``bench.config``); each of its fields is a
*setting* and carries its declaration in the field's metadata::

    tau_s: float = setting(1.0, unit="s", gt=0.0, hi=60.0, source="thesis eq. 5.12",
                           live=True, doc="wall-wetting film time constant", const="film.tau_s")

``unit`` (default: read from the name's unit suffix, ``_s`` -> s, ``_kPa`` -> kPa), the range
(``lo``/``hi`` inclusive, ``gt`` exclusive: what ``--set`` and a parameter file are checked
against), ``source`` (a thesis equation, data, ``estimate``), ``live`` (the value may change while
the bench runs: over XCP and CAN, through :meth:`bench.component.Component.set_setting`), ``doc``,
and where the step reads it: ``const`` the field of the part's constants record it is copied to,
with ``scale`` (and ``divide``) its unit conversion, ``codes`` the word list a ``Literal`` setting
is numbered by. Plain ``bench.config.rng`` metadata is a setting too (its unit read from the name,
its source not stated).

From these declarations and nowhere else come: the ``--set``/``--params`` keys (the tree the
registry assembles, ``bench.params``), the constants record's copy and conversion
(:func:`fill_constants`, :func:`constant_fields`), the XCP characteristics and the A2L (the live
numeric settings of the parts a bench has, ``bench.xcp.calibration``), the CAN command frames'
writes (``bench.can.commands``), and the parameter reference (``bench.params.reference_rows``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import typing
from dataclasses import dataclass, field
from typing import Any, Literal, get_args, get_origin

from bench.config import ConfigError, describe_range

# unit suffixes of setting names (the project's rule: the unit in every public name)
_UNITS = {
    "s": "s", "ms": "ms", "min": "min", "Hz": "Hz", "deg": "deg", "rad": "rad", "rpm": "rpm", "Nm": "Nm",
    "kPa": "kPa", "Pa": "Pa", "bar": "bar", "K": "K", "C": "degC", "l": "l", "mm": "mm", "mm2": "mm2", "m": "m",
    "m2": "m2", "m3": "m3", "kg": "kg", "g": "g", "mg": "mg", "kgm2": "kg m2", "W": "W", "kW": "kW", "J": "J",
    "MJ": "MJ", "pct": "%", "ppm": "ppm", "gps": "g/s", "kgps": "kg/s", "kmh": "km/h", "mph": "mph", "V": "V",
    "A": "A", "Ah": "Ah", "N": "N", "kWh": "kWh", "mg_m3": "mg/m3",
}


def unit_of(name: str) -> str:
    """The unit a setting's name states (``tau_s`` -> s, ``gain_per_kPa_per_s`` -> 1/kPa/s,
    ``ki_per_rpm_s`` -> 1/(rpm s)); ``-`` for a name with no unit suffix (a ratio, a count, a word)."""
    parts = name.split("_")
    if "per" in parts:
        i = parts.index("per")
        num = unit_of("_".join(parts[:i])) if i else "-"
        den = [_UNITS.get(p) for p in parts[i + 1:] if p != "per"]
        if den and all(den):
            d = den[0] if len(den) == 1 else ("/".join(den) if "per" in parts[i + 1:] else f"({' '.join(den)})")
            return f"{'1' if num == '-' else num}/{d}"
    return _UNITS.get(parts[-1], "-") if len(parts) > 1 else "-"


def setting(default: Any = dataclasses.MISSING, *, unit: str | None = None, lo: float | None = None,
            hi: float | None = None, gt: float | None = None, source: str = "", live: bool = False, doc: str = "",
            const: str | None = None, scale: float = 1.0, divide: float = 1.0,
            codes: tuple[str, ...] | None = None, derived: str = "",
            default_factory: Any = dataclasses.MISSING) -> Any:
    """A dataclass field that declares a setting (module docstring). ``derived``: the part sets the
    value itself when it is built (from what, in words); then it is no ``--set`` key: a value given
    for it is refused rather than silently overwritten."""
    meta: dict[str, Any] = {"setting": True, "source": source, "live": live, "doc": doc}
    if derived:
        meta["derived"] = derived
    if unit is not None:
        meta["unit"] = unit
    for k, v in (("min", lo), ("max", hi), ("gt", gt)):
        if v is not None:
            meta[k] = v
    if const is not None:
        meta.update(const=const, scale=scale, divide=divide)
    if codes is not None:
        meta["codes"] = tuple(codes)
    if default_factory is not dataclasses.MISSING:
        return field(default_factory=default_factory, metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class Setting:
    """One declared setting: its dotted ``key``, what the declaration says, and the part that
    reads it (``part``, the registry's name; empty for a table no part owns)."""

    key: str
    unit: str
    lower: float | None  # inclusive, or exclusive when lower_open
    upper: float | None
    lower_open: bool
    default: Any
    source: str
    live: bool
    doc: str
    type: Any
    part: str = ""
    kind: str = "f8"  # "f8" a number, "u1" a switch (0, 1, 2), "word", "bool", "list", "action"
    derived: str = ""  # the part derives it when built (no --set key)

    @property
    def range(self) -> str:
        meta = {}
        if self.lower is not None:
            meta["gt" if self.lower_open else "min"] = self.lower
        if self.upper is not None:
            meta["max"] = self.upper
        return describe_range(meta) if meta else ("one of " + ", ".join(map(repr, get_args(self.type)))
                                                  if get_origin(self.type) is Literal else "")

    @property
    def numeric(self) -> bool:
        return self.kind in ("f8", "u1")

    def check(self, value: Any) -> Any:
        """``value`` as the part takes it; a ConfigError when it is outside the declared range or
        not one of the declared words."""
        if self.kind == "action":
            return value
        if get_origin(self.type) is Literal:
            if value not in get_args(self.type):
                raise ConfigError(f"{self.key}: {value!r} is not allowed; use one of "
                                  + ", ".join(repr(a) for a in get_args(self.type)))
            return value
        if self.kind == "bool" or self.type is bool:
            return bool(value)
        v = float(value)
        bad = not math.isfinite(v) or (self.upper is not None and v > self.upper) or (
            self.lower is not None and (v <= self.lower if self.lower_open else v < self.lower))
        if self.kind == "u1" and not bad:
            bad = v != int(v)
        if bad:
            raise ConfigError(f"{self.key}: {value!r} is outside the allowed range {self.range}")
        return int(v) if self.type is int else v


def _kind(t: Any) -> str:
    if t is bool:
        return "bool"
    if t in (float, int):
        return "f8"
    if get_origin(t) is tuple:
        return "list"
    if get_origin(t) is typing.Union or str(get_origin(t)) == "types.UnionType":
        args = [a for a in get_args(t) if a is not type(None)]
        return _kind(args[0]) if args else "word"
    return "word"


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def declared(cls: type, prefix: str = "", part: str = "", base: Any = None) -> list[Setting]:
    """Every setting of the table ``cls`` (a dataclass tree) with keys below ``prefix``; defaults
    from ``base`` (an instance: a parent's default table), else from the class."""
    out = []
    hints = _hints(cls)
    for f in dataclasses.fields(cls):
        t = hints[f.name]
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
            default = f.default_factory()  # type: ignore[misc]
        else:
            default = None
        if base is not None:
            default = getattr(base, f.name)
        if dataclasses.is_dataclass(t):
            out += declared(t, f"{prefix}{f.name}.", part, default if dataclasses.is_dataclass(default) else None)
            continue
        m = f.metadata
        gt = m.get("gt")
        lower = gt if gt is not None else m.get("min")
        out.append(Setting(f"{prefix}{f.name}", m.get("unit", unit_of(f.name)), lower, m.get("max"), gt is not None,
                           default, m.get("source", ""), bool(m.get("live", False)), m.get("doc", ""), t, part,
                           _kind(t), m.get("derived", "")))
    return out


def find(cls: type, key: str) -> tuple[dataclasses.Field, Any]:
    """The field of ``key`` (dotted, below ``cls``) and its type; KeyError when there is none."""
    f, t = None, cls
    for name in key.split("."):
        if not dataclasses.is_dataclass(t):
            raise KeyError(key)
        f = next((x for x in dataclasses.fields(t) if x.name == name), None)
        if f is None:
            raise KeyError(key)
        t = _hints(t)[name]
    assert f is not None
    return f, t


def get(obj: Any, key: str) -> Any:
    """The value of dotted ``key`` below the table ``obj``."""
    for name in key.split("."):
        obj = getattr(obj, name)
    return obj


def replaced(obj: Any, key: str, value: Any) -> Any:
    """The table ``obj`` with dotted ``key`` set to ``value`` (a new frozen tree; checked by its
    own ``__post_init__``)."""
    name, _, rest = key.partition(".")
    return dataclasses.replace(obj, **{name: replaced(getattr(obj, name), rest, value) if rest else value})


# ------------------------------------------------------------------ the constants record
def _conversions(cls: type, prefix: str = "") -> list[tuple[str, str, float, float, tuple | None]]:
    out = []
    hints = _hints(cls)
    for f in dataclasses.fields(cls):
        t = hints[f.name]
        if dataclasses.is_dataclass(t):
            out += _conversions(t, f"{prefix}{f.name}.")
        elif "const" in f.metadata:
            m = f.metadata
            out.append((f"{prefix}{f.name}", m["const"], m["scale"], m["divide"], m.get("codes")))
    return out


conversions = functools.cache(_conversions)


def _converted(value: Any, scale: float, divide: float, codes: tuple | None) -> Any:
    if codes is not None:
        return codes.index(value)
    if isinstance(value, bool):
        return int(value)
    if scale == 1.0 and divide == 1.0:
        return value
    return value * scale / divide


def fill_constants(rec: Any, params: Any) -> Any:
    """Copy every setting of the table ``params`` that declares a ``const`` into the record
    ``rec`` (a dotted ``const`` names a nested field), converted: ``value * scale / divide``, a
    bool as 0/1, a word as its index in ``codes``. Returns ``rec``."""
    for key, const, scale, divide, codes in conversions(type(params)):
        *path, last = const.split(".")
        target = rec
        for name in path:
            target = getattr(target, name)
        setattr(target, last, _converted(get(params, key), scale, divide, codes))
    return rec


def constant_fields(cls: type) -> list[tuple[str, Any]]:
    """The record fields (name, dtype) the settings of ``cls`` declare with an undotted ``const``
    (a word or a bool as an int64, a number as a float64), in declaration order: the part's
    constants dtype is these plus the values it derives."""
    import numpy as np

    out = []
    for key, const, _scale, _divide, codes in conversions(cls):
        if "." in const:
            continue
        _f, t = find(cls, key)
        out.append((const, np.int64 if (codes is not None or t is bool or t is int) else "f8"))
    return out


def switched_off(prefix: str, table: Any, what: str) -> dict[str, str]:
    """The keys of a table whose ``enabled`` is false, moot: key -> ``"{prefix}.enabled = false:
    {what} (set it true)"`` (for a table's ``unread``)."""
    return {f"{prefix}.{f.name}": f"{prefix}.enabled = false: {what} (set it true)"
            for f in dataclasses.fields(table) if f.name != "enabled"}


# ------------------------------------------------------------------ values a write takes when applied
class _Now:
    """In a setting write (``bench.can.commands``): the simulated time the write is applied at."""

    def __repr__(self) -> str:
        return "NOW"


NOW = _Now()


@dataclass(frozen=True)
class Signal:
    """In a setting write: the value of catalogue signal ``name`` after the last step (at least ``lo``)."""

    name: str
    lo: float = -math.inf

    def of(self, values: dict[str, float]) -> float:
        return max(float(values[self.name]), self.lo)


def action(key: str, doc: str, kind: str = "action", unit: str = "-", lower: float | None = None,
           upper: float | None = None, type_: Any = bool) -> Setting:
    """A live setting a part declares outside its table (``Component.extra_settings``): a command
    (``kind="action"``: open the valve now, restart the engine) or a switch (``"u1"``)."""
    return Setting(key, unit, lower, upper, False, None, "", True, doc, type_, "", kind)


def resolve(value: Any, t_s: float, values: dict[str, float]) -> Any:
    """A write's value as applied at ``t_s``: ``NOW`` -> ``t_s``, a :class:`Signal` -> its value in
    ``values`` (the signals after the last step), inside a dict too."""
    if isinstance(value, dict):
        return {k: resolve(v, t_s, values) for k, v in value.items()}
    if value is NOW:
        return t_s
    if isinstance(value, Signal):
        return value.of(values)
    return value
