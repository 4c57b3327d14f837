"""The whole parameter tree of the bench, assembled from the registry (``bench.parts``).

``BenchParams`` has one table per registry table (``bench.parts.TABLES``, and the ``tables`` of
each part's line: ``engine``, ``diesel``, ``brake``, ...) plus ``seed``; a part's settings are
declared in its own table type (``bench.settings``), so a new setting needs no edit here.
``load_params(experiment, overrides)`` merges, in this order: the defaults of the tables, the
experiment file's tables, then ``--set KEY=VALUE`` overrides, and parses the result once into a
frozen :class:`BenchParams`. Unknown keys are errors that list the nearest valid keys; a key that
was renamed names its new key. A key set explicitly (``--set`` or a parameter file) that the
configuration never reads -- no part it has declares it, or the part's table says the
configuration makes it moot -- is an error naming both the key and what makes it moot
(:func:`unused_settings`): nothing set is silently dropped.
"""

from __future__ import annotations

import dataclasses
import typing
import functools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

from bench import config
from bench.config import ConfigError, rng
from bench.experiments import ExperimentParams, resolve, shipped
from bench.hybrid.cycle import load_cycle
from bench.parts import PARTS, TABLES, Part, active, crank_inertia_kgm2, load
from bench.settings import Setting, declared

# keys that were renamed: old prefix -> new prefix (an old key is an error naming the new one)
RENAMED = {"engine.diesel": "diesel"}


def _table_types(registry: tuple[Part, ...] = PARTS) -> list[tuple[str, type]]:
    """(table, type) of every top-level table: the tables no part owns, then the parts' in registry
    order (a table named by two lines is the first one's)."""
    out: dict[str, type] = {}
    for t in TABLES:
        out[t.name] = load(t.params)
    for p in registry:
        for name, ref in p.tables.items():
            if "." not in name:
                out.setdefault(name, load(ref))
    return list(out.items())


def _default(t: type) -> Any:
    """A table's default on the bench: its type's ``bench_default()`` where it has one (the
    servo's closed stop is the engine's closed plate), else its own defaults."""
    return t.bench_default() if hasattr(t, "bench_default") else t()


@dataclass(frozen=True)
class _Bench:
    """What every assembled BenchParams has besides its tables."""

    @property
    def inertia_kgm2(self) -> float:
        """Total rotating inertia on the crank: what the configured parts put there (the engine's and
        the brake's, ``Component.crank_inertia_kgm2``; SPEC 16: 0.30 kg m2 with the SI engine)."""
        return crank_inertia_kgm2(self)

    def unused(self) -> dict[str, str]:
        """The keys this configuration never reads, with the reason (:func:`unused_settings`)."""
        return unused_settings(self)


@functools.cache
def params_class(registry: tuple[Part, ...] = PARTS) -> type:
    """The parameter tree of the benches of ``registry``: a frozen dataclass with one table per
    registry table and ``seed``; the class keeps its registry (``registry``)."""
    cls = dataclasses.make_dataclass(
        "BenchParams",
        [(name, t, field(default=_default(t))) for name, t in _table_types(registry)]
        + [("seed", int, field(default=1, metadata=rng(0, 2**31 - 1)))],
        bases=(_Bench,), frozen=True)
    cls.__module__ = __name__  # (the shipped one is pickled by name: sweeps send it to worker processes)
    cls.__doc__ = "The bench's parameter tree: one table per registry table (assembled from bench.parts)."
    cls.registry = registry
    return cls


def registry_of(p) -> tuple[Part, ...]:
    """The registry a parameter tree was assembled from."""
    return getattr(type(p), "registry", PARTS)


BenchParams = params_class(PARTS)


# ------------------------------------------------------------------ which keys a configuration reads
@functools.cache
def _levels(registry: tuple[Part, ...]) -> tuple[tuple[str, tuple[tuple[Part, bool], ...]], ...]:
    """Every table or key a line of ``registry`` declares (owner) or reads, with its lines."""
    out: dict[str, list[tuple[Part, bool]]] = {}
    for p in registry:
        for t in p.tables:
            out.setdefault(t, []).append((p, True))
        for t in p.reads:
            out.setdefault(t, []).append((p, False))
    return tuple((t, tuple(v)) for t, v in out.items())


def _under(key: str, table: str) -> bool:
    return key == table or key.startswith(table + ".")


def _unread_by_parts(p, registry: tuple[Part, ...]) -> dict[str, str]:
    """Leaf key -> why, for the keys no part of this configuration declares or reads: the keys of a
    table whose owner (the line declaring the most specific table above the key) is not wanted and
    that no wanted line reads. A part's switch (``When.switch``) is read when the owner above its
    own table is."""
    on = {id(line) for line in active(p, registry)}
    levels = _levels(registry)
    out: dict[str, str] = {}
    for key in all_keys(registry):
        covering = sorted((t for t, _ in levels if _under(key, t)), key=len, reverse=True)
        if not covering:
            continue  # a table no part owns (experiment, daq) and seed: the run reads them
        lines = dict(levels)
        readers = [line for t in covering for line, own in lines[t] if not own]
        if any(id(r) in on for r in readers):
            continue
        owners = [(t, [line for line, own in lines[t] if own]) for t in covering]
        owners = [(t, ls) for t, ls in owners if ls]
        # a part's switch is read when the owner above the part's own table is
        while owners and any(getattr(line.when, "switch", "") == key for line in owners[0][1]):
            owners = owners[1:]
        off = []
        for t, ls in owners:  # from the most specific table out, while its owner is not wanted
            if any(id(line) in on for line in ls):
                break
            off.append((t, ls))
        if off:
            t, ls = off[-1]  # the outermost of them says why
            out[key] = ls[0].when.reason(p, t)  # type: ignore[union-attr]
    return _collapse(out, all_keys(registry))


def _collapse(leaves: dict[str, str], keys: list[str]) -> dict[str, str]:
    """Leaf keys with one reason -> the largest tables all of whose keys are moot for that reason."""
    out: dict[str, str] = {}
    done: set[str] = set()
    for key, why in leaves.items():
        if key in done:
            continue
        parts = key.split(".")
        best = key
        for n in range(1, len(parts)):
            table = ".".join(parts[:n])
            under = [k for k in keys if k.startswith(table + ".")]
            if all(leaves.get(k) == why for k in under):
                best = table
                break
        out[best] = why
        done.update(k for k in keys if _under(k, best))
    return out


def unused_settings(p, registry: tuple[Part, ...] | None = None) -> dict[str, str]:
    """Dotted keys (a table's name covers its keys) this configuration never reads, each with the
    reason: no part it has declares them (the experiment's kind, the engine type, a part switched
    off: ``bench.parts``), or the table of a part it has says the configuration makes them moot
    (its ``unread(params)``: the speed control, an option switched off, a choice)."""
    registry = registry_of(p) if registry is None else registry
    out = _unread_by_parts(p, registry)
    wanted = {t for line in active(p, registry) for t in (*line.tables, *line.reads)} | {t.name for t in TABLES}
    for name, _t in _table_types(registry):
        table = getattr(p, name)
        if name in wanted and hasattr(table, "unread"):
            out.update(table.unread(p))
    return out


def declared_settings(registry: tuple[Part, ...] = PARTS) -> list[Setting]:
    """Every setting of the tree (``bench.settings.declared`` of each table, with the part that
    owns it) and the live settings the parts declare outside their tables (the fault switches)."""
    return list(_declared(registry))


@functools.cache
def _declared(registry: tuple[Part, ...]) -> tuple[Setting, ...]:
    out = _table_settings(registry)
    return out + _extras(registry, {s.key for s in out})


@functools.cache
def _table_settings(registry: tuple[Part, ...]) -> tuple[Setting, ...]:
    owner = {t: line.name for line in registry for t in line.tables}
    out = []
    defaults = params_class(registry)()
    for name, t in _table_types(registry):
        for s in declared(t, f"{name}.", owner.get(name, ""), getattr(defaults, name)):
            own = max((k for k in owner if _under(s.key, k)), key=len, default=name)
            out.append(dataclasses.replace(s, part=owner.get(own, "")))
    seed = next(f for f in dataclasses.fields(defaults) if f.name == "seed")
    out.append(Setting("seed", "-", seed.metadata["min"], seed.metadata["max"], False, seed.default, "", False,
                       "the run's random seed (every noise stream is drawn from it)", int))
    return tuple(out)


def _extras(lines, seen: set[str]) -> tuple[Setting, ...]:
    """The live settings the parts of ``lines`` declare outside their tables."""
    out = []
    for line in lines:
        for s in line.cls().extra_settings():
            if s.key not in seen:  # (two engines declare the same restart)
                seen.add(s.key)
                out.append(dataclasses.replace(s, part=line.name))
    return tuple(out)


def extra_settings(lines) -> list[Setting]:
    """The live settings the parts of the registry lines ``lines`` declare outside their tables."""
    return list(_extras(lines, set()))


def table_settings(registry: tuple[Part, ...] = PARTS) -> list[Setting]:
    """The settings of the tree's tables (:func:`declared_settings` without the parts' extra
    live settings: no part's module is imported)."""
    return list(_table_settings(registry))


def _dotted(data: dict[str, Any], prefix: str = "") -> list[str]:
    keys = []
    for k, v in data.items():
        key = f"{prefix}{k}"
        keys.extend(_dotted(v, key + ".") if isinstance(v, dict) else [key])
    return keys


def check_explicit(p, explicit: dict[str, str], moot: dict[str, str] | None = None) -> None:
    """ConfigError when a key set explicitly (``explicit``: key -> where it was set) is moot
    (``moot``: :func:`unused_settings` of ``p``, computed when not given)."""
    moot = unused_settings(p) if moot is None else moot
    for key, origin in explicit.items():
        hit = next((m for m in moot if key == m or key.startswith(m + ".")), None)
        if hit is not None:
            raise ConfigError(f"{key} ({origin}): this run never reads it: {moot[hit]}; remove it or change "
                              "the experiment")


def check_consistent(p) -> None:
    """ConfigError for settings each in range that together ask for what the bench cannot do: a
    fixed throttle or a signal generator's swing outside the servo's travel (the servo would clip
    it: the set value silently replaced), a periodic throttle signal without a frequency."""
    exp, servo, sg = p.experiment, p.servo, p.signal_generator
    travel = (f"the throttle servo's travel [{servo.travel_min_deg:g}, {servo.travel_max_deg:g}] deg "
              "(servo.travel_min_deg, servo.travel_max_deg; the default closed stop 7 deg is the closed plate)")
    if exp.kind == "stationary" and exp.throttle_deg >= 0.0 and not (
            servo.travel_min_deg <= exp.throttle_deg <= servo.travel_max_deg):
        raise ConfigError(f"experiment.throttle_deg = {exp.throttle_deg:g} deg is outside {travel}; give an angle in "
                          "that range, or throttle_deg = -1 to set the throttle from experiment.torque_Nm")
    if exp.kind != "tes":
        return
    if sg.frequency_Hz == 0.0 and sg.shape not in ("constant", "arbitrary"):
        raise ConfigError(f"signal_generator.frequency_Hz = 0 with shape {sg.shape!r}: the throttle would never move; "
                          "a periodic shape needs a frequency > 0 (0 is for shape 'constant', or 'arbitrary' to play "
                          "the CSV at its own period)")
    if sg.shape != "arbitrary":  # (an arbitrary waveform's swing is the CSV's: the servo clips what leaves it)
        swing = 0.0 if sg.shape == "constant" else sg.amplitude
        lo, hi = sg.offset - swing, sg.offset + swing
        if lo < servo.travel_min_deg or hi > servo.travel_max_deg:
            what = (f"signal_generator.offset = {sg.offset:g} deg" if sg.shape == "constant" else
                    f"the throttle signal offset +/- amplitude = {sg.offset:g} +/- {sg.amplitude:g} deg spans "
                    f"[{lo:g}, {hi:g}] deg, which")
            raise ConfigError(f"{what} leaves {travel}: the servo would clip it; change signal_generator.offset or "
                              ".amplitude")


def all_keys(registry: tuple[Part, ...] = PARTS) -> list[str]:
    """Every ``--set`` key of the benches of ``registry``."""
    return config.all_keys(params_class(registry))


def renamed(key: str) -> str | None:
    """The new name of a key (or table) that was renamed, else None."""
    for old, new in RENAMED.items():
        if _under(key, old):
            return new + key[len(old):]
    return None


def check_derived(data: dict[str, Any], source: str, registry: tuple[Part, ...] = PARTS) -> None:
    """ConfigError for a key a part derives itself when it is built (``setting(derived=...)``): a
    value given for it would be overwritten, so none is taken."""
    given = set(_dotted(data))
    for s in _table_settings(registry):
        if s.derived and s.key in given:
            raise ConfigError(f"{source}: {s.key} is not a setting: the part {s.part or s.key.split('.')[0]!r} "
                              f"derives it when it is built ({s.derived}); remove it")


def check_renamed(data: dict[str, Any], source: str) -> None:
    """ConfigError naming the new key for every renamed key in ``data`` (a table tree)."""
    for key in _dotted(data):
        new = renamed(key)
        if new is not None:
            raise ConfigError(f"{source}: {key} was renamed: it is now {new} (the Diesel's parameters are a table "
                              "of their own beside engine's, engine.kind = 'diesel' selects it)")


def parse_overrides(items: Iterable[str], registry: tuple[Part, ...] = PARTS) -> dict[str, Any]:
    out: dict[str, Any] = {}
    keys = all_keys(registry)
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE, e.g. engine.wall_wetting.tau_s=0.5")
        key, text = item.split("=", 1)
        key = key.strip()
        if key not in keys:
            if renamed(key) is not None:
                check_renamed({key: None}, "--set")
            near = config.nearest(key, keys)
            raise ConfigError(f"--set {key}: unknown key; nearest valid keys: {', '.join(near) or '(none)'}")
        config.set_dotted(out, key, config.parse_value(text.strip()))
    return out


def _check_kind_kept(kind: Any, data: dict[str, Any], explicit: dict[str, str], name: str) -> None:
    """An experiment's kind is chosen by choosing the experiment: a parameter file or ``--set`` that
    changes it would run another experiment under this one's name (its fields read by no one)."""
    new = data.get("experiment", {}).get("kind")
    kinds = typing.get_args(typing.get_type_hints(ExperimentParams)["kind"])
    if "experiment.kind" in explicit and new != kind and new in kinds:  # (a word no kind has: build() names the kinds)
        others = sorted(n for n, k in _shipped_kinds().items() if k == new)
        raise ConfigError(f"experiment.kind ({explicit['experiment.kind']}): {name!r} is a {kind!r} experiment; "
                          f"kind = {new!r} would be another experiment: choose one of that kind instead "
                          f"({', '.join(others) or 'a TOML file with [experiment] kind = ' + repr(new)})")


def _shipped_kinds() -> dict[str, str]:
    return {n: config.load_toml(path).get("experiment", {}).get("kind", "") for n, path in shipped().items()}


def load_params(experiment: str | None = None, overrides: Iterable[str] = (),
                extra_files: Iterable[Path] = (), base: dict[str, Any] | None = None,
                base_source: str = "", registry: tuple[Part, ...] = PARTS) -> Any:
    """Parameters for an experiment (shipped name or TOML path) with ``--set`` overrides.

    Layers, later wins: defaults, ``base`` (e.g. a column map's [validate.parameters]),
    the experiment, parameter files, ``--set``. ``registry``: the parts whose tables make the tree
    (``bench.parts.PARTS``)."""
    data: dict[str, Any] = config.deep_merge({}, base) if base else {}
    source = f"<defaults> + {base_source}" if base else "<defaults>"
    if experiment is not None:
        name, path = resolve(experiment)
        exp_data = config.load_toml(path)
        if "experiment" not in exp_data:
            what = (f"it holds only the tables {', '.join(sorted(exp_data))}: a parameter file (such as the "
                    "fitted.toml of bench validate) goes to --params" if exp_data else "the file is empty")
            raise ConfigError(f"{path}: not an experiment: no [experiment] table ({what}); an experiment file "
                              "has an [experiment] table with at least kind = 'torque_step' | 'sine_load' | "
                              "'stationary' | 'tes' (see bench/experiments/*.toml)")
        if not isinstance(exp_data["experiment"], dict):
            raise ConfigError(f"{path}: [experiment] must be a table")
        if "kind" not in exp_data["experiment"]:
            raise ConfigError(f"{path}: [experiment] has no kind; use kind = 'torque_step' | 'sine_load' | "
                              "'stationary' | 'tes'")
        exp_data["experiment"].setdefault("name", name)
        check_renamed(exp_data, str(path))
        data = config.deep_merge(data, exp_data)
        source = str(path)
    explicit: dict[str, str] = {}
    for f in extra_files:  # parameter files (e.g. the TOML written by bench validate --fit)
        table = config.load_toml(Path(f))
        check_renamed(table, str(f))
        data = config.deep_merge(data, table)
        source += f" + {f}"
        explicit.update({k: f"parameter file {f}" for k in _dotted(table)})
    over = parse_overrides(overrides, registry)
    if over:
        data = config.deep_merge(data, over)
        source += " + --set"
        explicit.update({k: "--set" for k in _dotted(over)})
    if experiment is not None:
        _check_kind_kept(exp_data["experiment"]["kind"], data, explicit, name)
    check_derived(data, source, registry)
    p = config.build(params_class(registry), data, source)
    check_explicit(p, explicit)
    check_consistent(p)
    # a drive cycle lasts as long as its trace (unless duration_s is given)
    if p.experiment.kind == "cycle" and "duration_s" not in data.get("experiment", {}):
        p = dataclasses.replace(p, experiment=dataclasses.replace(
            p.experiment, duration_s=load_cycle(p.cycle).duration_s + p.cycle.end_hold_s))
    return p


# ------------------------------------------------------------------ the reference
def reference_rows(registry: Any = None) -> list[dict[str, Any]]:
    """Every ``--set`` key of the bench (the tree the registry assembles, every engine kind and
    experiment kind) and every live switch a part declares outside its table (the fault
    switches), one dict each, in tree order: ``key``, ``unit``, ``min``, ``max`` (None: open;
    ``min`` is exclusive when ``range`` starts with ``(`` or ``>``), ``range`` (interval
    notation, or the allowed words), ``default``, ``source`` (thesis equation, data, estimate;
    empty where the declaration does not state it), ``live`` (may change while running: XCP,
    CAN), ``doc``, ``part`` (the registry name of the part that reads it; empty for a table no
    part owns, such as ``experiment`` and ``daq``). ``registry``: the parts (default
    ``bench.parts.PARTS``)."""
    args = () if registry is None else (registry,)
    return [{"key": s.key, "unit": s.unit, "min": s.lower, "max": s.upper, "range": s.range, "default": s.default,
             "source": s.source, "live": s.live, "doc": s.doc, "part": s.part} for s in declared_settings(*args)
            if not s.derived]
