"""``bench experiments``: list the shipped experiments, one line each."""

from __future__ import annotations

import argparse
from bench.experiments import describe, shipped


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    return sub.add_parser("experiments", help="list the shipped experiments",
                          description="List the shipped experiments with one line each.")


def main(args: argparse.Namespace) -> int:
    ships = shipped()
    width = max(len(n) for n in ships)
    for name, path in ships.items():
        print(f"{name:<{width}}  {describe(path)}")
    return 0
