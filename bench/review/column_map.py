"""Column maps: how a foreign log's columns become bench signals (format: docs/column_map.md).

A map is a TOML file::

    name = "megasquirt"
    description = "..."
    [file]        delimiter, decimal, encoding, header_row, comment, skip_rows_after_header,
                  invalid_values (the logger's codes for "no value", e.g. -2147483637)
    [time]        column + unit/scale/offset/zero, or rate_Hz when the log has no time column
    [channels."engine.speed_rpm"]   column, unit, scale, offset, afr_stoich,
                  valid_min/valid_max (bench unit; default: the signal catalogue's range),
                  invalid_values (this column's own codes)

Each value is ``raw * scale + offset`` in ``unit``, then converted to the bench signal's
unit (a small table of linear conversions, or AFR -> lambda by ``afr_stoich``). Values that
are a logger's invalid-value code, infinite, or outside the channel's valid range are left
out (NaN) and counted per column (``bench.review.logs``).
Shipped maps live in ``bench/review/maps/<name>.toml`` and are chosen by name.
"""

from __future__ import annotations

import codecs
import difflib
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional

from bench.config import ConfigError, build, load_toml, rng
from bench.signals import BY_NAME

MAPS_DIR = Path(__file__).parent / "maps"

# (file unit, bench unit) -> factor: value_bench = value_file * factor
UNIT_FACTORS: dict[tuple[str, str], float] = {
    ("s", "s"): 1.0, ("ms", "s"): 1e-3, ("us", "s"): 1e-6, ("min", "s"): 60.0,
    ("kPa", "kPa"): 1.0, ("Pa", "kPa"): 1e-3, ("hPa", "kPa"): 0.1, ("mbar", "kPa"): 0.1,
    ("bar", "kPa"): 100.0, ("psi", "kPa"): 6.894757293168361,
    ("rpm", "rpm"): 1.0, ("rad/s", "rpm"): 60.0 / (2.0 * 3.141592653589793),
    ("Nm", "Nm"): 1.0, ("deg", "deg"): 1.0, ("%", "%"): 1.0, ("-", "-"): 1.0,
    ("g/s", "g/s"): 1.0, ("kg/h", "g/s"): 1.0 / 3.6, ("mg", "mg"): 1.0, ("g", "mg"): 1e3,
    ("ms", "ms"): 1.0, ("us", "ms"): 1e-3, ("ppm", "ppm"): 1.0, ("l", "l"): 1.0,
    ("us", "us"): 1.0, ("K", "K"): 1.0,
}
AFR = "AFR"  # file unit of an air/fuel ratio; needs afr_stoich and a lambda signal (unit "-")


@dataclass(frozen=True)
class FileOptions:
    delimiter: str = ","  # one character, or "whitespace" (runs of blanks/tabs)
    decimal: Literal[".", ","] = "."  # decimal mark ("," for e.g. "12,5" in ';'-separated exports)
    encoding: str = "utf-8"  # text encoding of the file (e.g. "cp1252", "latin-1" for a "°C" units row)
    header_row: int = field(default=0, metadata=rng(0, 1000))  # 0-based line of the column names
    comment: str = "#"  # lines starting with this are skipped ("" = none)
    skip_rows_after_header: int = field(default=0, metadata=rng(0, 1000))  # e.g. a units row
    invalid_values: tuple[float, ...] = ()  # raw values the logger writes for "no value", in every column


@dataclass(frozen=True)
class TimeMap:
    column: str = ""  # time column; "" = none (then rate_Hz)
    unit: Literal["s", "ms", "us", "min"] = "s"
    scale: float = 1.0  # raw * scale + offset, in unit
    offset: float = 0.0
    rate_Hz: float = field(default=0.0, metadata=rng(0.0, 1e6))  # fixed rate when column = ""
    zero: bool = False  # subtract the first time stamp


@dataclass(frozen=True)
class ChannelMap:
    column: str
    unit: str = ""  # unit in the file; "" = the bench signal's unit
    scale: float = 1.0
    offset: float = 0.0
    afr_stoich: float = field(default=0.0, metadata=rng(0.0, 30.0))  # AFR -> lambda: lambda = AFR / afr_stoich
    valid_min: Optional[float] = None  # noqa: UP045 - bench unit; None: the catalogue's minimum
    valid_max: Optional[float] = None  # noqa: UP045 - bench unit; None: the catalogue's maximum
    invalid_values: tuple[float, ...] = ()  # raw codes of this column (besides [file] invalid_values)

    def valid_range(self, signal: str) -> tuple[float, float]:
        """(lo, hi) in the bench unit: the map's valid_min/valid_max, else the catalogue's range."""
        sig = BY_NAME[signal]
        return (sig.minimum if self.valid_min is None else self.valid_min,
                sig.maximum if self.valid_max is None else self.valid_max)


@dataclass(frozen=True)
class ColumnMap:
    source: str  # the map file (for messages)
    name: str
    description: str
    file: FileOptions
    time: TimeMap
    channels: dict[str, ChannelMap]
    validate: dict = field(default_factory=dict)  # [validate]: how bench validate uses the log (bench.validate.inputs)

    def factor(self, signal: str) -> float:
        """Linear factor from the channel's file unit to the bench signal's unit."""
        ch = self.channels[signal]
        return UNIT_FACTORS[(ch.unit, BY_NAME[signal].unit)] if ch.unit != AFR else 1.0 / ch.afr_stoich


@dataclass(frozen=True)
class InjectorParams:
    """Injector constant for logs with a pulse width (all estimates unless the log's README says)."""

    flow_gps: float = field(default=0.0, metadata=rng(0.0, 100.0))  # static flow per injector; 0 = not known
    dead_time_ms: float = field(default=1.0, metadata=rng(0.0, 10.0))  # opening time included in the pulse width
    injections_per_cycle: float = field(default=1.0, metadata=rng(0.25, 8.0))  # per injector per engine cycle
    cylinders: int = field(default=0, metadata=rng(0, 16))  # 0 = engine.geometry.cylinders


@dataclass(frozen=True)
class ValidateOptions:
    """How ``bench validate`` uses a log: a column map's ``[validate]`` table (declared here, with
    the map's other tables, so ``bench review`` checks it too); the CLI overrides."""

    air: Literal["auto", "speed_density", "throttle", "logged"] = "auto"
    fuel: Literal["auto", "logged", "pulse_width", "ecu"] = "auto"
    # speed density's eta_v: the engine model's table, or the ECU's own VE in use (ecu.ve_pct; a
    # tuned fuel-table number that carries the ECU's calibration, so the map-only prediction is
    # what the ECU intended and the rest is mistuning plus dynamics)
    eta_v: Literal["model", "logged"] = "model"
    lambda_min: float = field(default=0.6, metadata=rng(0.0, 1.0))  # below: sensor floor / too rich to trust
    lambda_max: float = field(default=1.6, metadata=rng(1.0, 10.0))  # above: misfire / overrun air
    rail_fraction: float = field(default=0.005, metadata=rng(0.0, 1.0))  # a min/max held this often is a rail
    warmup_s: float = field(default=2.0, metadata=rng(0.0, 600.0))  # model settles from its first state
    gap_factor: float = field(default=5.0, metadata=rng(1.5, 1e3))  # a step > factor x median step is a hole
    holdoff_s: float = field(default=2.0, metadata=rng(0.0, 60.0))  # after holes and fuel cut-off
    min_speed_rpm: float = field(default=300.0, metadata=rng(0.0, 5000.0))
    sim_dt_s: float = field(default=0.002, metadata=rng(1e-4, 0.1))  # simulation grid step (at most)
    meter_clips: Literal["input", "output"] = "input"  # the logging meter's range clips its input (LSU) or its output
    delay_model: Literal["plug_flow", "constant"] = "plug_flow"  # port -> sensor transport
    profile: Literal["bounds", "all"] = "bounds"  # profile-likelihood intervals: parameters on a bound, or every one
    compare_delay_models: bool = True  # also fit the other delay model and report its fit quality
    injector: InjectorParams = field(default_factory=InjectorParams)
    parameters: dict = field(default_factory=dict)  # bench parameter tree of the engine that made the log


def parse_options(data: dict | None, source: str) -> ValidateOptions:
    return build(ValidateOptions, data or {}, source, prefix="validate.")


@dataclass(frozen=True)
class _Top:
    name: str = ""
    description: str = ""
    file: FileOptions = field(default_factory=FileOptions)
    time: TimeMap = field(default_factory=TimeMap)
    channels: dict = field(default_factory=dict)  # checked by hand below
    validate: dict = field(default_factory=dict)  # checked by parse_options (ValidateOptions)


def shipped_maps() -> list[str]:
    return sorted(p.stem for p in MAPS_DIR.glob("*.toml"))


def resolve(map_arg: str | Path, option: str = "--map") -> Path:
    """A shipped map's name (``megasquirt``) or a path to a TOML file (``option``: the command-line
    option that gave it, for the errors)."""
    p = Path(map_arg)
    if p.suffix == ".toml" or p.exists() or "/" in str(map_arg):
        if p.is_dir():
            raise ConfigError(f"{option} {map_arg}: is a folder; give a column map's .toml file or a shipped map's name "
                              f"({', '.join(shipped_maps())})")
        if not p.is_file():
            raise ConfigError(f"{option} {map_arg}: file not found")
        return p
    shipped = MAPS_DIR / f"{map_arg}.toml"
    if shipped.is_file():
        return shipped
    near = difflib.get_close_matches(str(map_arg), shipped_maps(), n=3, cutoff=0.3)
    raise ConfigError(
        f"{option} {map_arg}: no shipped map of that name; shipped: {', '.join(shipped_maps())}"
        + (f" (did you mean {near[0]!r}?)" if near else "")
        + "; or give a path to a .toml file"
    )


def load(map_arg: str | Path, option: str = "--map") -> ColumnMap:
    path = resolve(map_arg, option)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{option} {path}: cannot read: {exc.strerror or exc}") from None
    try:
        raw.decode("utf-8")
        if b"\x00" in raw:
            raise ValueError("NUL byte")
    except (UnicodeDecodeError, ValueError) as exc:
        at = exc.start if isinstance(exc, UnicodeDecodeError) else raw.index(b"\x00")
        raise ConfigError(f"{option} {path}: not a text TOML file (byte {at} is not UTF-8 text: {raw[at:at + 1]!r}); "
                          "a column map is a UTF-8 TOML file (docs/column_map.md)") from None
    return parse(load_toml(path), str(path))


# a delimiter may be any one character but these (the line ends, CSV's quote, the decimal mark is
# checked on its own)
BAD_DELIMITERS = {"\n": "a line end", "\r": "a line end", '"': "CSV's quote character"}
MAX_SCALE = 1e12  # |scale| of a time or channel: beyond it any real unit conversion has gone wrong


def _check_scale(source: str, where: str, v: float) -> None:
    if not (math.isfinite(v) and v != 0.0 and abs(v) <= MAX_SCALE):
        raise ConfigError(f"{source}: {where}.scale = {v:g}: must be a finite number, not 0, at most {MAX_SCALE:g} in "
                          "size (value = raw * scale + offset)")


def parse(data: dict, source: str) -> ColumnMap:
    """Validate a map's TOML data; every problem is a ConfigError naming ``source`` and the key."""
    if isinstance(data.get("channels"), list):
        raise ConfigError(f"{source}: [[channels]] is an array of tables; a column map's channels are one table per "
                          'bench signal: [channels."engine.speed_rpm"] column = "rpm"')
    top = build(_Top, data, source)
    delim = top.file.delimiter
    if delim != "whitespace" and len(delim) != 1:
        raise ConfigError(f"{source}: file.delimiter: {delim!r}; use one character or 'whitespace'")
    if delim in BAD_DELIMITERS:
        raise ConfigError(f"{source}: file.delimiter: {delim!r} is {BAD_DELIMITERS[delim]}; use the character between "
                          "the columns (',', ';', '\\t', ...) or 'whitespace'")
    if delim == top.file.decimal:
        raise ConfigError(f"{source}: file.decimal {top.file.decimal!r} is also the delimiter; "
                          "a ','-decimal export is ';'- or tab-separated")
    try:
        codec = codecs.lookup(top.file.encoding)
    except LookupError:
        codec = None
    if codec is None or not getattr(codec, "_is_text_encoding", True):
        what = "is not a known text encoding" if codec is None else "is a codec of bytes or text, not a text encoding"
        raise ConfigError(f"{source}: file.encoding: {top.file.encoding!r} {what}; use e.g. 'utf-8', 'cp1252' or "
                          "'latin-1'")
    parse_options(top.validate, source)  # [validate]: what bench validate reads, checked for review too
    t = top.time
    if t.column and t.rate_Hz > 0:  # (neither: only an MDF4 log, whose own time base is used; a text log says so)
        raise ConfigError(f"{source}: [time]: give either column (a time column) or rate_Hz (> 0), not both")
    _check_scale(source, "time", t.scale)
    if t.scale < 0:
        raise ConfigError(f"{source}: time.scale = {t.scale:g}: must be > 0 (a negative scale would run the log's "
                          "time backwards; use offset to shift it)")
    if not isinstance(top.channels, dict) or not top.channels:
        raise ConfigError(f'{source}: [channels] is missing or empty; add e.g. [channels."engine.speed_rpm"] column = "rpm"')
    channels: dict[str, ChannelMap] = {}
    for sig, table in top.channels.items():
        where = f"channels.{sig}"
        if sig not in BY_NAME:
            near = difflib.get_close_matches(sig, list(BY_NAME), n=5, cutoff=0.5)
            raise ConfigError(f"{source}: {where}: unknown bench signal {sig!r}; nearest valid: {', '.join(near) or '(none)'}"
                              " (see bench.signals; quote dotted names: [channels.\"engine.speed_rpm\"])")
        if not isinstance(table, dict):
            raise ConfigError(f"{source}: {where} must be a table with at least 'column', got {table!r}")
        if "column" not in table:
            raise ConfigError(f"{source}: {where}: missing required key 'column' (the log's column name)")
        ch = build(ChannelMap, table, source, prefix=f"{where}.")
        if not ch.column:
            raise ConfigError(f"{source}: {where}.column must not be empty")
        _check_scale(source, where, ch.scale)
        target = BY_NAME[sig].unit
        unit = ch.unit or target
        if unit == AFR:
            if target != "-" or ch.afr_stoich <= 0:
                raise ConfigError(f"{source}: {where}: unit 'AFR' needs a lambda signal and afr_stoich > 0 (e.g. 14.7)")
        elif (unit, target) not in UNIT_FACTORS:
            ok = sorted({u for (u, b) in UNIT_FACTORS if b == target}) + (["AFR"] if target == "-" else [])
            raise ConfigError(f"{source}: {where}.unit: {unit!r} cannot become {target!r}; allowed: {', '.join(ok)}")
        elif ch.afr_stoich:
            raise ConfigError(f"{source}: {where}: afr_stoich is only for unit = 'AFR'")
        lo, hi = ch.valid_range(sig)
        if not lo < hi:
            raise ConfigError(f"{source}: {where}: valid_min {lo:g} must be below valid_max {hi:g} "
                              f"(in {target}; the catalogue's range is {BY_NAME[sig].minimum:g} .. {BY_NAME[sig].maximum:g})")
        channels[sig] = ChannelMap(ch.column, unit, ch.scale, ch.offset, ch.afr_stoich, ch.valid_min, ch.valid_max,
                                   ch.invalid_values)
    if not isinstance(top.validate, dict):
        raise ConfigError(f"{source}: [validate] must be a table")
    return ColumnMap(source, top.name or Path(source).stem, top.description, top.file, top.time, channels, top.validate)
