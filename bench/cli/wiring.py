"""``bench wiring [EXPERIMENT]``: the bench's connection table, in step order (SPEC 17).

Builds the parts the experiment's configuration wants (the registry, ``bench/parts.py``), checks
the connections by signal name and prints, per part in step order, each input with the signal and
part it comes from (marked when it is the value of the step before) and each output with the parts
that read it, and the events the part can raise. ``--json`` prints the same as JSON.
"""

from __future__ import annotations

import argparse
import json
from bench.assembly import wiring_for
from bench.params import load_params


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("wiring", help="print the bench's connection table (parts, inputs <- sources, outputs) in step order",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("experiment", nargs="?", default="tes_rising",
                   help="a shipped experiment's name or a TOML file (default: tes_rising)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a parameter")
    p.add_argument("--params", action="append", default=[], metavar="FILE.toml", help="parameter file(s)")
    p.add_argument("--json", action="store_true", help="print the table as JSON")
    return p


def main(args: argparse.Namespace) -> int:
    params = load_params(args.experiment, args.set, args.params)
    w = wiring_for(params)
    if args.json:
        print(json.dumps({
            "experiment": params.experiment.name,
            "order": [p.name for p in w.order],
            "parts": [{**p.describe(), "inputs": [{"input": c.input.name, "signal": c.input.signal,
                                                    "from": c.source.part, "same_step": c.input.feedthrough}
                                                   for c in w.inputs_of(p.name)]} for p in w.order],
        }, indent=2))
        return 0
    n_conn = len(w.connections)
    print(f"bench wiring, experiment {params.experiment.name}: {len(w.order)} parts, {n_conn} connections; "
          f"step order: {' -> '.join(p.name for p in w.order)}")
    print(w.table())
    return 0
