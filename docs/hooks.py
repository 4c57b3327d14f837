"""mkdocs hook: the reference pages, generated at build time from the code and the shipped files.

* ``reference/cli.md`` -- every ``bench`` command and option, walked from the argparse parsers
  that ``bench.cli.__main__.build_parser`` builds (the parsers ``bench --help`` prints);
* ``reference/parameters.md`` -- every ``--set`` key with unit, range, default and source
  (:func:`_param_rows`);
* ``reference/signals.md`` -- the signal catalogue ``bench.signals.SIGNALS`` (with what parts registered);
* ``reference/can.md`` -- the frames of the shipped DBC ``bench/can/bench.dbc``, read with cantools;
* ``reference/experiments.md`` -- the shipped experiment files ``bench/experiments/*.toml``.

The pages exist only in the built site (mkdocs ``File.generated``); nothing is written into docs/.
``render_all()`` returns them as a dict (path -> Markdown) for tests.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import re
import typing
from pathlib import Path
from typing import Any, Iterable, Literal, get_args, get_origin

import cantools
from mkdocs.structure.files import File

import bench
from bench import config
from bench.cli.__main__ import build_parser
from bench.experiments import SHIPPED_DIR, shipped
from bench.params import BenchParams
from bench import signals as catalogue

PAGES = ("reference/cli.md", "reference/parameters.md", "reference/signals.md", "reference/can.md",
         "reference/experiments.md")
DBC_PATH = Path(bench.__file__).parent / "can" / "bench.dbc"


def _cell(text: Any) -> str:
    """A value as one Markdown table cell: no line breaks, pipes escaped."""
    return " ".join(str(text).split()).replace("|", "\\|")


def _text(text: Any) -> str:
    """Prose from the code (help texts, comments) as Markdown that shows it as written."""
    out = " ".join(str(text).split())
    for ch in "\\[]*_":
        out = out.replace(ch, "\\" + ch)
    return out.replace("<", "&lt;").replace(">", "&gt;")


def _table(header: Iterable[str], rows: Iterable[Iterable[Any]]) -> str:
    header = list(header)
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(_cell(c) for c in row) + " |" for row in rows]
    return "\n".join(out) + "\n"


# ---------------------------------------------------------------------------------------- CLI

def _subcommands(parser: argparse.ArgumentParser) -> list[tuple[str, str, argparse.ArgumentParser]]:
    """(name, one-line help, parser) of each subcommand, in the order ``--help`` lists them."""
    out = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help or "" for a in action._choices_actions}
            for name, sub in action.choices.items():
                out.append((name, helps.get(name, ""), sub))
    return out


def _option_rows(parser: argparse.ArgumentParser) -> list[tuple[str, str, str]]:
    formatter = parser._get_formatter()
    rows = []
    for action in parser._actions:
        if isinstance(action, (argparse._HelpAction, argparse._SubParsersAction)) or action.help == argparse.SUPPRESS:
            continue
        if action.option_strings:
            metavar = formatter._format_args(action, action.dest.upper()) if action.nargs != 0 else ""
            name = ", ".join(f"`{o}{' ' + metavar if metavar else ''}`" for o in action.option_strings)
        else:
            name = f"`{formatter._metavar_formatter(action, action.dest)(1)[0]}`"
        helptext = formatter._expand_help(action) if action.help else ""
        default = action.default
        shown = "" if default in (None, False, argparse.SUPPRESS) or action.nargs == 0 else f"`{default}`"
        rows.append((name, shown, _text(helptext)))
    return rows


def _cli_section(path: str, parser: argparse.ArgumentParser, level: int, summary: str) -> list[str]:
    out = [f"{'#' * level} `{path}`\n"]
    if summary:
        out.append(_text(summary[0].upper() + summary[1:]) + ".\n")
    out.append("```text\n" + parser.format_usage().strip() + "\n```\n")
    if parser.description and level > 1:
        out.append("```text\n" + inspect.cleandoc(parser.description) + "\n```\n")
    rows = _option_rows(parser)
    if rows:
        out.append(_table(("argument", "default", "what"), rows))
    if parser.epilog:
        out.append("```text\n" + inspect.cleandoc(parser.epilog) + "\n```\n")
    for name, helptext, sub in _subcommands(parser):
        out += _cli_section(f"{path} {name}", sub, min(level + 1, 4), helptext)
    return out


def cli_page() -> str:
    parser = build_parser()
    head = ("# CLI reference\n\nGenerated from the argparse parsers of `bench` (`bench COMMAND --help` prints the "
            "same). The [commands page](../commands.md) says what each command is for.\n\n")
    return head + "\n".join(_cli_section("bench", parser, 2, "")).rstrip() + "\n"


# ------------------------------------------------------------------------------ parameters

# unit words a field name may end in (the project names every physical value with its unit)
_UNITS = {"s": "s", "ms": "ms", "us": "µs", "Nm": "N m", "kPa": "kPa", "Pa": "Pa", "bar": "bar", "rpm": "rpm",
          "Hz": "Hz", "K": "K", "C": "°C", "deg": "°", "rad": "rad", "gps": "g/s", "kgps": "kg/s", "l": "l",
          "m": "m", "mm": "mm", "m2": "m²", "mm2": "mm²", "m3": "m³", "kgm2": "kg m²", "g": "g", "kg": "kg",
          "mg": "mg", "W": "W", "kW": "kW", "kWh": "kWh", "J": "J", "kJ": "kJ", "MJ": "MJ", "pct": "%",
          "ppm": "ppm", "V": "V", "A": "A", "Ah": "Ah", "kmh": "km/h", "mps": "m/s", "mph": "mph", "km": "km",
          "min": "min", "h": "h", "rad_s": "rad/s", "Nm_s": "N m s", "kg_m3": "kg/m³", "mps2": "m/s²",
          "bit": "bit", "Hz2": "Hz²", "gpkWh": "g/kWh", "kgpl": "kg/l", "MJpkg": "MJ/kg"}


def unit_of(key: str) -> str:
    """The unit a key's name ends in (``tau_s`` -> s, ``ki_per_rpm_s`` -> per rpm s); '' when none."""
    tokens = key.rsplit(".", 1)[-1].split("_")
    words: list[str] = []
    while len(tokens) > 1 and (tokens[-1] in _UNITS or tokens[-1] == "per"):
        t = tokens.pop()
        words.insert(0, "per" if t == "per" else _UNITS[t])
    return " ".join(words)


def _type_name(t: Any) -> str:
    if get_origin(t) is Literal:
        return "word"
    if get_origin(t) is tuple:
        return "list"
    if get_origin(t) is typing.Union or str(get_origin(t)) == "<class 'types.UnionType'>":
        return " or ".join(_type_name(a) for a in get_args(t))
    return getattr(t, "__name__", str(t))


def _allowed(t: Any, meta: typing.Mapping[str, Any]) -> str:
    if get_origin(t) is Literal:
        return ", ".join(f"`{a}`" for a in get_args(t))
    if meta:
        return config.describe_range(meta)
    return ""


def _field_comments(klass: type) -> dict[str, str]:
    """The trailing comments of a dataclass's field lines (``x: float = 1.0  # E: an estimate``)."""
    try:
        source = inspect.getsource(klass)
    except (OSError, TypeError):
        return {}
    found: dict[str, str] = {}
    for line in source.splitlines():
        m = re.match(r"\s+([a-zA-Z_][a-zA-Z0-9_]*)\s*:[^#]*#\s*(.*)$", line)
        if m:
            found[m.group(1)] = m.group(2).strip()
    return found


def _source_of(comment: str) -> str:
    """A field's source from its comment: ``# E`` marks an estimate (the project's convention)."""
    if not comment:
        return ""
    if re.match(r"E\b", comment):
        rest = comment[1:].lstrip(" :,;-")
        return "estimate" + (f": {rest}" if rest else "")
    return comment


def _walk(cls: type, obj: Any, prefix: str) -> list[dict[str, str]]:
    rows = []
    hints = typing.get_type_hints(cls)
    comments = _field_comments(cls)
    for f in dataclasses.fields(cls):
        t = hints[f.name]
        value = getattr(obj, f.name)
        key = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(t):
            rows += _walk(t, value, key + ".")
            continue
        default = value
        if isinstance(default, tuple):
            default = "[" + ", ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in default) + "]"
        elif isinstance(default, float):
            default = f"{default:g}"
        elif default == "":
            default = '""'
        rows.append({"key": key, "type": _type_name(t), "unit": unit_of(key), "range": _allowed(t, f.metadata),
                     "default": str(default), "source": _source_of(comments.get(f.name, ""))})
    return rows


def _param_rows() -> list[dict[str, str]]:
    """One row per ``--set`` key: key, unit, range, default, source (and type).

    The declarations of the parts are the one source: where ``bench.params.reference_rows``
    exists it gives the rows; else they are read from the parameter dataclasses (their field
    metadata for the range, the unit in the field's name, the field's comment for the source:
    ``# E`` an estimate)."""
    try:
        from bench.params import reference_rows  # the parts' own declarations, where built
    except ImportError:
        return _walk(BenchParams, BenchParams(), "")
    def text(v) -> str:  # a number as the --set value a user writes (1.0 -> 1, 1e-3 -> 0.001)
        if v is None:
            return ""
        if isinstance(v, float):
            return f"{v:g}"
        if v == "":
            return '""'
        return str(v)

    rows = []
    for r in reference_rows():
        r = r if isinstance(r, dict) else dataclasses.asdict(r)
        rows.append({k: text(r.get(k)) if k == "default" else ("" if r.get(k) is None else str(r.get(k)))
                     for k in ("key", "type", "unit", "range", "default", "source")})
    return rows


def parameters_page() -> str:
    rows = _param_rows()
    groups: dict[str, list[dict[str, str]]] = {}
    for r in rows:
        groups.setdefault(r["key"].split(".", 1)[0] if "." in r["key"] else "(top level)", []).append(r)
    out = ["# Parameter reference\n",
           f"Every key `--set KEY=VALUE` and a `--params` file take: {len(rows)} keys. Generated from the "
           "parameter declarations. *unit* is the unit the key's name carries, *range* what a value must "
           "lie in (checked before a run), *source / note* where the default comes from, as its declaration says (*estimate* "
           "marks a labelled estimate). A key the configured run "
           "never reads is refused (see [Commands](../commands.md)).\n"]
    for group, items in groups.items():
        out.append(f"## `{group}`\n")
        out.append(_table(("key", "type", "unit", "range", "default", "source / note"),
                          ((f"`{r['key']}`", r["type"], r["unit"], r["range"], f"`{r['default']}`", _text(r["source"]))
                           for r in items)))
    return "\n".join(out)


# ---------------------------------------------------------------------------------- signals

def signals_page() -> str:
    groups: dict[str, list[Any]] = {}
    for s in catalogue.SIGNALS:
        groups.setdefault(s.component, []).append(s)
    out = ["# Signal catalogue\n",
           f"Every signal a part reads or writes ({len(catalogue.SIGNALS)}), from `bench/signals.py`. Logged signals are the "
           "channels of the measurement files; the DBC name is the name with `.` → `_`, the Rerun entity "
           "path with `.` → `/`. The range is what a frame must be able to carry, not an operating limit. "
           "*internal* signals connect parts and are not logged; a *record* is a bundle a part reads whole. "
           "See also [Signals](../signals.md).\n"]
    for group, items in groups.items():
        out.append(f"## `{group}`\n")
        out.append(_table(("signal", "unit", "range", "logged", "what"),
                          ((f"`{s.name}`", s.unit, "" if s.bundle else f"{s.minimum:g} .. {s.maximum:g}",
                            "record" if s.bundle else ("yes" if s.logged else "internal"), _text(s.description))
                           for s in items)))
    return "\n".join(out)


# ------------------------------------------------------------------------------------- CAN

def can_page() -> str:
    db = cantools.database.load_file(str(DBC_PATH))
    out = ["# CAN frames\n",
           "The frames of the shipped DBC `bench/can/bench.dbc` (`bench can dbc` prints its path), read with "
           "cantools. Status frames are sent by the bench; command frames (`cmd_*`) are what it takes, with "
           "the end-to-end protection described on the [CAN page](../can.md).\n"]
    out.append(_table(("id", "frame", "bytes", "cycle [ms]", "sender", "what"),
                      ((f"0x{m.frame_id:03X}", f"`{m.name}`", m.length, m.cycle_time or "", ", ".join(m.senders),
                        _text((m.comment or "").split(". ")[0])) for m in sorted(db.messages, key=lambda m: m.frame_id))))
    for m in sorted(db.messages, key=lambda m: m.frame_id):
        out.append(f"## 0x{m.frame_id:03X} `{m.name}`\n")
        if m.comment:
            out.append(_text(m.comment) + "\n")
        rows = []
        for s in m.signals:
            rng = "" if s.minimum is None and s.maximum is None else f"{s.minimum:g} .. {s.maximum:g}"
            choices = "; ".join(f"{int(k)} {v}" for k, v in (s.choices or {}).items())
            rows.append((f"`{s.name}`", f"{s.start}|{s.length}", f"{s.scale:g}", f"{s.offset:g}", rng,
                         s.unit or "", _text(choices), _text(s.comment or "")))
        out.append(_table(("signal", "start bit\\|length", "scale", "offset", "range", "unit", "values", "what"),
                          rows))
    return "\n".join(out)


# ------------------------------------------------------------------------------ experiments

def experiments_page() -> str:
    out = ["# Shipped experiments\n",
           "The experiment files under `bench/experiments/` as shipped (`bench experiments` lists them; "
           "`bench run NAME` runs one). The [experiments page](../experiments.md) says what each shows.\n"]
    for name in shipped():
        path = SHIPPED_DIR / f"{name}.toml"
        data = config.load_toml(path)
        exp = data.get("experiment", {})
        out.append(f"## `{name}`\n")
        if exp.get("description"):
            out.append(_text(exp["description"]) + "\n")
        out.append(f"Kind `{exp.get('kind', 'stationary')}`.\n")
        out.append("```toml\n" + path.read_text(encoding="utf-8").strip() + "\n```\n")
    return "\n".join(out)


def render_all() -> dict[str, str]:
    return {"reference/cli.md": cli_page(), "reference/parameters.md": parameters_page(),
            "reference/signals.md": signals_page(), "reference/can.md": can_page(),
            "reference/experiments.md": experiments_page()}


def on_files(files: Any, config: Any) -> Any:  # mkdocs event: add the generated pages
    for path, text in render_all().items():
        files.append(File.generated(config, path, content=text))
    return files
