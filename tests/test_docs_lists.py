"""The README's tables list what the package ships: every experiment in the Experiments table and
every subcommand in the Commands table (a new experiment or command that the README does not
mention is found here, not by a user)."""

from __future__ import annotations

import re
from pathlib import Path

from bench.cli.__main__ import SUBCOMMANDS
from bench.experiments import shipped

README = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")


def _section(title: str) -> str:
    start = README.index(f"\n## {title}\n")
    end = README.find("\n## ", start + 1)
    return README[start:end]


def test_every_shipped_experiment_is_in_the_experiments_table():
    rows = [line for line in _section("Experiments").splitlines() if line.startswith("| `")]
    named = {n for line in rows for n in re.findall(r"`([a-z0-9_]+)`", line.split("|")[1])}
    missing = sorted(set(shipped()) - named)
    assert not missing, f"experiments shipped but not in README's Experiments table: {missing}"


def test_every_subcommand_is_in_the_commands_table():
    rows = [line for line in _section("Commands").splitlines() if line.startswith("| `bench ")]
    named = {m for line in rows for m in re.findall(r"`bench ([a-z]+)", line)}
    missing = sorted(set(SUBCOMMANDS) - named)
    assert not missing, f"subcommands not in README's Commands table: {missing}"
