"""The README is a front door that tells the truth: short, its two set-up commands as CI runs them,
its links into docs/ alive, and every command block marked runnable runs as written.

A block is marked runnable by the line ``<!-- runnable -->`` right before its fence (```sh or
```python). The blocks run in order, in one fresh temporary folder (the README's ``logs/...`` paths
land there), with ``.venv`` in that folder pointing at the environment running the tests: so
``.venv/bin/bench ...`` runs exactly as a user types it after the set-up command."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")
MAX_LINES = 200
SETUP_COMMANDS = (
    "python3 -m venv .venv && .venv/bin/pip install -e . && .venv/bin/bench run",
    "python3 -m venv .venv && .venv/bin/pip install -e '.[test]' && .venv/bin/pytest -q",
)
MARKER = "<!-- runnable -->"
# a block's limit: the first run of a fresh checkout compiles the loop (numba), a minute or more on
# a small shared machine; a block that hangs fails here instead of holding the suite
BLOCK_TIMEOUT_S = 600

_BLOCK = re.compile(r"^" + re.escape(MARKER) + r"\n```(sh|python)\n(.*?)\n```$", re.M | re.S)


def runnable_blocks(text: str = README) -> list[tuple[str, str]]:
    return [(m.group(1), m.group(2)) for m in _BLOCK.finditer(text)]


def test_readme_is_at_most_200_lines():
    n = len(README.splitlines())
    assert n <= MAX_LINES, f"README.md has {n} lines; the front door holds at most {MAX_LINES} (move reference to docs/)"


def test_readme_gives_the_two_setup_commands_first():
    first_block = re.search(r"```sh\n(.*?)\n```", README, re.S).group(1).splitlines()
    assert first_block == list(SETUP_COMMANDS)


def test_ci_runs_the_readme_test_command():
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    assert SETUP_COMMANDS[1] in ci.splitlines()


def test_every_marker_precedes_a_block():
    assert README.count(MARKER) == len(runnable_blocks()), (
        f"a {MARKER!r} line is not followed directly by a ```sh or ```python block")
    assert len(runnable_blocks()) >= 3


def test_every_link_into_docs_exists():
    links = re.findall(r"\]\(((?:docs/)[^)#\s]+)(?:#[^)]*)?\)", README)
    assert links, "the README links into docs/"
    missing = sorted({link for link in links if not (ROOT / link).is_file()})
    assert not missing, f"README links to files that do not exist: {missing}"


def test_no_path_outside_the_checkout():
    assert "../shared" not in README and "/work/" not in README


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    venv_bin = Path(sys.prefix) / "bin"
    if not (venv_bin / "bench").exists():
        pytest.skip(f"the tests do not run in a virtual environment with bench installed ({sys.prefix})")
    d = tmp_path_factory.mktemp("readme")
    (d / ".venv").symlink_to(Path(sys.prefix), target_is_directory=True)
    return {"dir": d, "done": 0}


def _run_block(kind: str, text: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "MPLBACKEND": "Agg"}
    if kind == "sh":
        cmd = ["bash", "-e", "-o", "pipefail", "-c", text]
    else:
        cmd = [str(cwd / ".venv" / "bin" / "python"), "-c", text]
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=BLOCK_TIMEOUT_S,
                          stdin=subprocess.DEVNULL)


@pytest.mark.parametrize("index", range(len(runnable_blocks())))
def test_runnable_block_succeeds(index, workdir):
    blocks = runnable_blocks()
    # blocks build on each other (a run, then its review): run every earlier one first, once
    while workdir["done"] <= index:
        kind, text = blocks[workdir["done"]]
        done = _run_block(kind, text, workdir["dir"])
        assert done.returncode == 0, (
            f"README runnable block {workdir['done'] + 1} exited {done.returncode}:\n{text}\n"
            f"--- stdout\n{done.stdout[-2000:]}\n--- stderr\n{done.stderr[-2000:]}")
        workdir["done"] += 1
