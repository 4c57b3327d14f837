"""The documentation lists what the package ships: every experiment in the Experiments page's table,
every subcommand in the Commands page's table, and the generated reference pages hold every
subcommand, `--set` key, signal, CAN frame and shipped experiment (a new one that the docs do not
mention is found here, not by a user)."""

from __future__ import annotations

import importlib.util
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from bench.cli.__main__ import SUBCOMMANDS, build_parser
from bench.experiments import shipped

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def _page(name: str) -> str:
    return (DOCS / name).read_text(encoding="utf-8")


def test_every_shipped_experiment_is_in_the_experiments_table():
    rows = [line for line in _page("experiments.md").splitlines() if line.startswith("| `")]
    named = {n for line in rows for n in re.findall(r"`([a-z0-9_]+)`", line.split("|")[1])}
    missing = sorted(set(shipped()) - named)
    assert not missing, f"experiments shipped but not in docs/experiments.md's table: {missing}"


def test_every_subcommand_is_in_the_commands_table():
    rows = [line for line in _page("commands.md").splitlines() if line.startswith("| `bench ")]
    named = {m for line in rows for m in re.findall(r"`bench ([a-z]+)", line)}
    missing = sorted(set(SUBCOMMANDS) - named)
    assert not missing, f"subcommands not in docs/commands.md's table: {missing}"


def test_every_page_in_the_nav_exists():
    nav = re.findall(r":\s*([\w./-]+\.md)\s*$", (ROOT / "mkdocs.yml").read_text(encoding="utf-8"), re.M)
    generated = {"reference/cli.md", "reference/parameters.md", "reference/signals.md", "reference/can.md",
                 "reference/experiments.md"}
    missing = sorted(p for p in nav if p not in generated and not (DOCS / p).is_file())
    assert not missing, f"mkdocs.yml's nav names pages that do not exist: {missing}"


# ---- the generated reference pages (docs/hooks.py needs mkdocs: pip install -e '.[docs]')

needs_mkdocs = pytest.mark.skipif(importlib.util.find_spec("mkdocs") is None,
                                  reason="mkdocs is not installed (pip install -e '.[docs]')")


@pytest.fixture(scope="module")
def pages():
    spec = importlib.util.spec_from_file_location("docs_hooks", DOCS / "hooks.py")
    hooks = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(hooks)
    return hooks.render_all()


def _commands(parser, path=("bench",)):
    import argparse

    yield " ".join(path)
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _commands(sub, (*path, name))


@needs_mkdocs
def test_cli_reference_has_every_command_and_option(pages):
    import argparse

    page = pages["reference/cli.md"]
    for command in _commands(build_parser()):
        assert f"`{command}`" in page, f"{command} is not in the CLI reference"
    run = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)).choices["run"]
    for action in run._actions:
        if action.help == argparse.SUPPRESS:
            continue  # a hidden option (not in --help either)
        for opt in action.option_strings:
            if opt not in ("-h", "--help"):
                assert f"`{opt}" in page, f"bench run {opt} is not in the CLI reference"


@needs_mkdocs
def test_cli_reference_shows_no_rest_markup(pages):
    assert "``" not in pages["reference/cli.md"].replace("```", "")
    help_text = subprocess.run([sys.executable, "-m", "bench.cli", "can", "--help"], capture_output=True,
                               text=True, check=True).stdout
    assert "``" not in help_text and "bench can dbc prints the path" in help_text


@needs_mkdocs
def test_parameter_reference_has_every_key_with_unit_range_default(pages):
    from bench.params import all_keys

    page = pages["reference/parameters.md"]
    rows = {m.group(1): m.group(0) for m in re.finditer(r"^\| `([^`]+)` \|.*$", page, re.M)}
    missing = sorted(set(all_keys()) - set(rows))
    assert not missing, f"--set keys missing from the parameter reference: {missing[:10]}"
    cells = rows["engine.wall_wetting.tau_s"].split(" | ")
    assert cells[2] == "s" and cells[3].startswith(("[", "(")) and cells[4] == "`1`", cells


@needs_mkdocs
def test_signal_can_and_experiment_pages_are_complete(pages):
    import cantools

    from bench import signals

    for s in signals.SIGNALS:
        assert f"`{s.name}`" in pages["reference/signals.md"], s.name
    db = cantools.database.load_file(str(ROOT / "bench" / "can" / "bench.dbc"))
    for m in db.messages:
        assert f"0x{m.frame_id:03X} `{m.name}`" in pages["reference/can.md"], m.name
        for sig in m.signals:
            assert f"`{sig.name}`" in pages["reference/can.md"], (m.name, sig.name)
    for name in shipped():
        assert f"## `{name}`" in pages["reference/experiments.md"], name


@needs_mkdocs
def test_site_builds_with_warnings_as_errors(tmp_path):
    mkdocs = shutil.which("mkdocs", path=str(Path(sys.executable).parent))
    cmd = [mkdocs] if mkdocs else [sys.executable, "-m", "mkdocs"]
    done = subprocess.run([*cmd, "build", "--strict", "--site-dir", str(tmp_path / "site")], cwd=ROOT,
                          capture_output=True, text=True, env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})
    assert done.returncode == 0, done.stderr[-3000:]
    assert (tmp_path / "site" / "reference" / "parameters" / "index.html").is_file()
