"""Typed, frozen configuration parsed once from TOML (PyBaMM-style: parameters apart from models).

Every parameter set is a frozen dataclass whose field names carry their unit
(``tau_s``, ``volume_l``). Nested dataclasses make the dotted key tree
(``engine.wall_wetting.tau_s``). :func:`build` turns a plain ``dict`` (from TOML)
into such a tree; unknown keys are rejected with the nearest valid names, wrong
types and out-of-range values with the file, key and allowed range.

Range checks live next to the definition: a field may carry
``field(metadata={"min": 0.0, "max": 1.0})`` (inclusive) or ``{"gt": 0.0}``
(exclusive); ``Literal[...]`` fields accept only the listed words.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import json
import math
import tomllib
import typing
from pathlib import Path
from typing import Any, Literal, get_args, get_origin


class ConfigError(ValueError):
    """A configuration problem; the message names the source, the key and what is allowed."""


@functools.cache  # a class's hints do not change; get_type_hints evaluates every annotation (~2 ms a tree)
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def all_keys(cls: type, prefix: str = "") -> list[str]:
    """Every dotted leaf key of a dataclass tree."""
    return list(_all_keys(cls, prefix))


@functools.cache  # (built once per class and prefix: a sweep builds parameters for every point)
def _all_keys(cls: type, prefix: str) -> tuple[str, ...]:
    keys: list[str] = []
    hints = _hints(cls)
    for f in dataclasses.fields(cls):
        t = hints[f.name]
        if dataclasses.is_dataclass(t):
            keys.extend(all_keys(t, f"{prefix}{f.name}."))
        else:
            keys.append(f"{prefix}{f.name}")
    return tuple(keys)


def nearest(key: str, candidates: list[str], n: int = 5) -> list[str]:
    near = difflib.get_close_matches(key, candidates, n=n, cutoff=0.5)
    if not near:
        leaf = key.rsplit(".", 1)[-1]
        near = [c for c in candidates if c.rsplit(".", 1)[-1].startswith(leaf[:3])][:n]
    return near


def _describe(t: Any) -> str:
    if get_origin(t) is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(t))
    if get_origin(t) is tuple:
        return "a list of numbers"
    return getattr(t, "__name__", str(t))


def _coerce(value: Any, t: Any, where: str) -> Any:
    origin = get_origin(t)
    if origin is Literal:
        allowed = get_args(t)
        if value not in allowed:
            near = difflib.get_close_matches(str(value), [str(a) for a in allowed], n=1)
            hint = f" (did you mean {near[0]!r}?)" if near else ""
            raise ConfigError(f"{where}: {value!r} is not allowed; use {_describe(t)}{hint}")
        return value
    if origin is tuple:
        args = get_args(t)
        if not isinstance(value, (list, tuple)):
            example = json.dumps([value]) if isinstance(value, (str, int, float)) else "[a, b]"
            raise ConfigError(f"{where}: expected a list, got {value!r}; write a list in brackets, e.g. {example} "
                              f"(on the command line quote it: --set '{where.rsplit(': ', 1)[-1]}={example}')")
        inner = args[0] if args else float
        return tuple(_coerce(v, inner, f"{where}[{i}]") for i, v in enumerate(value))
    if origin is typing.Union or str(origin) == "types.UnionType":
        args = [a for a in get_args(t) if a is not type(None)]
        if value is None:
            return None
        return _coerce(value, args[0], where)
    if t is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        v = float(value)
        if not math.isfinite(v):
            raise ConfigError(f"{where}: expected a finite number, got {value!r}")
        return v
    if t is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if t is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if t is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    return value


def _check_range(value: Any, meta: typing.Mapping[str, Any], where: str) -> None:
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        values = value if isinstance(value, tuple) else ()
        for i, v in enumerate(values):
            _check_range(v, meta, f"{where}[{i}]")
        return
    lo, hi = meta.get("min"), meta.get("max")
    gt = meta.get("gt")
    if (gt is not None and not value > gt) or (lo is not None and value < lo) or (hi is not None and value > hi):
        raise ConfigError(f"{where}: {value!r} is outside the allowed range {describe_range(meta)}")


def describe_range(meta: typing.Mapping[str, Any]) -> str:
    """A field's range in interval notation: [0, 1], (0, 86400], >= 0, > 0."""
    lo, hi, gt = meta.get("min"), meta.get("max"), meta.get("gt")
    left = f"({gt:g}" if gt is not None else (f"[{lo:g}" if lo is not None else None)
    if hi is None:
        return f"> {gt:g}" if gt is not None else (f">= {lo:g}" if lo is not None else "any number")
    if left is None:
        return f"<= {hi:g}"
    return f"{left}, {hi:g}]"


def build(cls: type, data: typing.Mapping[str, Any], source: str = "<config>", prefix: str = "",
          base: Any = None) -> Any:
    """Build the frozen dataclass ``cls`` from ``data``; unknown keys are errors. The keys ``data``
    does not give come from ``base`` (an instance of ``cls``), else from the class's defaults."""
    if not isinstance(data, typing.Mapping):
        raise ConfigError(f"{source}: {prefix.rstrip('.') or 'top level'} must be a table, got {data!r}")
    hints = _hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = [k for k in data if k not in fields]
    if unknown:
        valid = all_keys(cls, prefix)
        msgs = []
        for k in unknown:
            near = nearest(prefix + k, valid)
            msgs.append(f"unknown key {prefix + k!r}; nearest valid keys: {', '.join(near) or '(none)'}")
        raise ConfigError(f"{source}: " + "; ".join(msgs))
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        if name not in data:
            if base is not None:
                kwargs[name] = getattr(base, name)
            continue
        t = hints[name]
        where = f"{source}: {prefix}{name}"
        if dataclasses.is_dataclass(t):
            # the keys not given keep the parent's default for this table (e.g. the bench's servo with
            # its 7 deg stop), not the table class's own: setting one key must not reset the others
            sub_base = getattr(base, name) if base is not None else (
                f.default if dataclasses.is_dataclass(f.default) else None)
            kwargs[name] = build(t, data[name], source, f"{prefix}{name}.", sub_base)
        else:
            v = _coerce(data[name], t, where)
            _check_range(v, f.metadata, where)
            kwargs[name] = v
    try:
        obj = cls(**kwargs)
    except (ValueError, TypeError) as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(f"{source}: {prefix.rstrip('.') or cls.__name__}: {exc}") from None
    # defaults are checked too: a default outside its own range is a bug we want to see
    for name, f in fields.items():
        if name not in data and f.metadata:
            _check_range(getattr(obj, name), f.metadata, f"{source}: {prefix}{name} (default)")
    return obj


def to_dict(obj: Any) -> dict[str, Any]:
    """The dataclass tree as plain TOML/JSON-able data (tuples become lists)."""

    def conv(v: Any) -> Any:
        if dataclasses.is_dataclass(v):
            return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, tuple):
            return [conv(x) for x in v]
        return v

    return conv(obj)


# the deepest nesting of tables and arrays a configuration may have (the bench's own keys are at most
# 5 tables deep, a value at most a list of lists); a deeper file is refused before anything recurses
MAX_NESTING = 16


def _parse_toml(text: str, where: str) -> dict[str, Any]:
    """``tomllib.loads`` with a bound on nesting (a 5000-deep array would exhaust Python's recursion)."""
    try:
        data = tomllib.loads(text)
    except RecursionError:
        data = None
    if data is None or _dict_depth(data) > MAX_NESTING:
        raise ConfigError(f"{where}: tables, arrays or inline tables nested more than {MAX_NESTING} deep; the "
                          "bench's keys are at most five tables deep (e.g. engine.ecu.lambda_control.ramp_per_s) "
                          "and a value is a number, string, boolean or a list of them")
    return data


def _dict_depth(v: Any, depth: int = 0) -> int:
    if depth > MAX_NESTING:
        return depth
    if isinstance(v, dict):
        return max((_dict_depth(x, depth + 1) for x in v.values()), default=depth + 1)
    if isinstance(v, list):
        return max((_dict_depth(x, depth + 1) for x in v), default=depth + 1)
    return depth


def parse_value(text: str) -> Any:
    """A ``--set`` value: TOML syntax (numbers, true/false, [lists], "strings"), else a bare word."""
    try:
        return _parse_toml(f"v = {text}", "--set value")["v"]
    except tomllib.TOMLDecodeError:
        return text


def set_dotted(data: dict[str, Any], key: str, value: Any) -> None:
    parts = key.split(".")
    cur = data
    for p in parts[:-1]:
        nxt = cur.setdefault(p, {})
        if not isinstance(nxt, dict):
            raise ConfigError(f"--set {key}: {p!r} is a value, not a table")
        cur = nxt
    cur[parts[-1]] = value


def deep_merge(base: dict[str, Any], over: typing.Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, typing.Mapping) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = v
    return out


def load_toml(path: Path) -> dict[str, Any]:
    """A TOML file as a dict; a missing, unreadable, binary or malformed file is a ConfigError."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory; expected a TOML file") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not a UTF-8 text file (byte {exc.start}: {raw[exc.start:exc.start + 1]!r}); "
                          "expected a TOML file") from None
    if "\x00" in text:
        raise ConfigError(f"{path}: a binary file (it holds NUL bytes); expected a TOML file")
    try:
        return _parse_toml(text, str(path))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None


def rng(lo: float | None = None, hi: float | None = None, gt: float | None = None) -> dict[str, float]:
    """Field metadata for a range check: ``x: float = field(default=1.0, metadata=rng(0, 2))``."""
    meta: dict[str, float] = {}
    if lo is not None:
        meta["min"] = lo
    if hi is not None:
        meta["max"] = hi
    if gt is not None:
        meta["gt"] = gt
    return meta
