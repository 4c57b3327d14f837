"""The bench as data: parts plus a connection table by signal name, checked when it is built.

:func:`compile_wiring` takes the parts (in registry order) and

* finds the producer of every signal: a part's output fields (``signals``) and its bundles; a
  signal produced by two parts is an error naming both;
* connects every input to its producer; an input whose signal nobody produces is an error naming
  the part, the input and the signal (and the nearest signals there are); an output nobody reads
  is fine;
* orders the steps: an input with ``feedthrough`` needs its producer's value of this step (the
  producer steps first); one without reads the value of the step before (the reader steps
  first, before the producer overwrites it). Among parts free to go, the registry order decides.
  Constraints that cannot all hold are an algebraic loop: an error naming the parts in it.

:meth:`Wiring.table` is what ``bench wiring`` prints: every part in step order, each input with
its source, each output.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass

from bench import signals as catalogue  # (BY_NAME read at each call: a test or plug-in may add signals)
from bench.component import Component, Input
from bench.config import ConfigError


class WiringError(ConfigError):
    """A bench whose connection table cannot work: the message names the parts and signals."""


@dataclass(frozen=True)
class Source:
    """Where a signal comes from: a part, and the output field (scalar) or bundle attribute."""

    part: str
    field: str
    bundle: bool = False


@dataclass(frozen=True)
class Connection:
    part: str
    input: Input
    source: Source


class Wiring:
    def __init__(self, parts: list[Component], sources: dict[str, Source], connections: list[Connection],
                 order: list[Component]) -> None:
        self.parts = {p.name: p for p in parts}
        self.sources = sources
        self.connections = connections
        self.order = order

    def inputs_of(self, part: str) -> list[Connection]:
        return [c for c in self.connections if c.part == part]

    def readers_of(self, signal: str) -> list[str]:
        return [c.part for c in self.connections if c.input.signal == signal]

    def table(self) -> str:
        """The connection table in step order: part, inputs <- source, outputs."""
        lines: list[str] = []
        for k, p in enumerate(self.order, start=1):
            lines.append(f"{k:2d}. {p.name} ({type(p).__name__})")
            for c in self.inputs_of(p.name):
                when = "" if c.input.feedthrough else "  [value of the step before]"
                lines.append(f"      in   {c.input.name:<22s} <- {c.input.signal:<34s} ({c.source.part}){when}")
            for f, sig in p.signals.items():
                readers = self.readers_of(sig)
                lines.append(f"      out  {sig:<34s}" + (f" -> {', '.join(readers)}" if readers else ""))
            for attr, sig in p.bundles.items():
                readers = self.readers_of(sig)
                lines.append(f"      out  {sig:<34s} (record {attr})" + (f" -> {', '.join(readers)}" if readers else ""))
            if p.events:
                lines.append(f"      events: {', '.join(p.events)}")
        return "\n".join(line.rstrip() for line in lines)


def _check_catalogue(parts: list[Component]) -> None:
    for p in parts:
        declared = [("output", sig) for sig in p.signals.values()] + [("bundle", sig) for sig in p.bundles.values()]
        declared += [(f"input {i.name!r}", i.signal) for i in p.inputs]
        for what, sig in declared:
            if sig not in catalogue.BY_NAME:
                near = difflib.get_close_matches(sig, list(catalogue.BY_NAME), n=3)
                raise WiringError(f"bench wiring: part {p.name!r} ({type(p).__name__}) names {what} signal {sig!r}, "
                                  "which is not in the signal catalogue (bench/signals.py)"
                                  + (f"; nearest: {', '.join(near)}" if near else ""))
            if catalogue.BY_NAME[sig].bundle != (what == "bundle") and not what.startswith("input"):
                kind = "a bundle (a record)" if catalogue.BY_NAME[sig].bundle else "a scalar"
                raise WiringError(f"bench wiring: part {p.name!r} publishes {sig!r} as {what}, but the catalogue "
                                  f"has it as {kind}")


def compile_wiring(parts: list[Component]) -> Wiring:
    _check_catalogue(parts)
    names = [p.name for p in parts]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise WiringError(f"bench wiring: part name(s) used twice: {', '.join(sorted(dup))}")
    sources: dict[str, Source] = {}
    for p in parts:
        outs = [(sig, Source(p.name, f)) for f, sig in p.signals.items()]
        outs += [(sig, Source(p.name, attr, bundle=True)) for attr, sig in p.bundles.items()]
        for sig, src in outs:
            if sig in sources:
                raise WiringError(f"bench wiring: signal {sig!r} has two sources: parts {sources[sig].part!r} "
                                  f"and {p.name!r}")
            sources[sig] = src
    connections = []
    for p in parts:
        for inp in p.inputs:
            src = sources.get(inp.signal)
            if src is None:
                near = difflib.get_close_matches(inp.signal, list(sources), n=3)
                raise WiringError(f"bench wiring: input {inp.name!r} of part {p.name!r} reads signal {inp.signal!r}, "
                                  f"which no part of this bench produces"
                                  + (f" (nearest: {', '.join(near)})" if near else ""))
            if src.part == p.name:
                raise WiringError(f"bench wiring: part {p.name!r} reads its own output {inp.signal!r}; "
                                  "keep it in the part's state instead")
            connections.append(Connection(p.name, inp, src))
    return Wiring(parts, sources, connections, _step_order(parts, connections))


def _step_order(parts: list[Component], connections: list[Connection]) -> list[Component]:
    """Topological order of 'steps before' constraints, registry order among the free parts."""
    rank = {p.name: i for i, p in enumerate(parts)}
    before: dict[str, set[str]] = {p.name: set() for p in parts}  # part -> parts that must step before it
    why: dict[tuple[str, str], str] = {}
    for c in connections:
        first, then = (c.source.part, c.part) if c.input.feedthrough else (c.part, c.source.part)
        before[then].add(first)
        why[(first, then)] = c.input.signal
    done: list[str] = []
    left = dict(before)
    while left:
        free = [n for n, deps in left.items() if not (deps - set(done))]
        if not free:
            loop = sorted(left, key=rank.get)
            edges = [f"{a} before {b} ({why[(a, b)]})" for (a, b) in why if a in left and b in left]
            raise WiringError(f"bench wiring: algebraic loop among parts {', '.join(loop)}: "
                              + "; ".join(edges))
        n = min(free, key=rank.get)
        done.append(n)
        del left[n]
    by_name = {p.name: p for p in parts}
    return [by_name[n] for n in done]
