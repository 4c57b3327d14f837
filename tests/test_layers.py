"""The layer contracts of pyproject.toml ([tool.importlinter], docs/layers.md) hold: lint-imports,
run as CI runs it, keeps every contract (layers, forbidden imports, no import circles)."""

import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LINT = Path(sys.executable).with_name("lint-imports")


def test_lint_imports_keeps_every_contract():
    out = subprocess.run([str(LINT), "--no-cache"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-6000:] + out.stderr[-2000:]
    assert "0 broken" in out.stdout


def test_contracts_name_every_package_of_bench():
    """Each module or package directly under bench/ sits in one layer (a new one must be placed)."""
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    layers = next(c for c in cfg["contracts"] if c["type"] == "layers")["layers"]
    placed = {m.strip() for layer in layers for m in layer.replace("|", ":").split(":")}
    pkg = ROOT / "bench"
    here = {f"bench.{p.stem}" for p in pkg.glob("*.py") if p.name != "__init__.py"}
    here |= {f"bench.{p.name}" for p in pkg.iterdir() if (p / "__init__.py").exists()}
    assert here - placed == set(), f"not in any layer of [tool.importlinter]: {sorted(here - placed)}"
    assert placed - here == set(), f"named in a layer but not in bench/: {sorted(placed - here)}"


def test_a_circle_between_two_modules_breaks_the_contract(tmp_path):
    """The circle contract is real: a package whose two modules import each other fails it."""
    pkg = tmp_path / "toy"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from toy import b\n")
    (pkg / "b.py").write_text("def f():\n    from toy import a  # (inside a function: still an import)\n")
    (tmp_path / "toy.toml").write_text('[tool.importlinter]\nroot_package = "toy"\n\n[[tool.importlinter.contracts]]\n'
                                       'name = "no circles"\ntype = "acyclic_siblings"\nancestors = ["toy"]\n')
    out = subprocess.run([str(LINT), "--no-cache", "--config", "toy.toml"], cwd=tmp_path, capture_output=True,
                         text=True, timeout=120, env={"PYTHONPATH": str(tmp_path), "PATH": "/usr/bin:/bin"})
    assert out.returncode == 1, out.stdout + out.stderr
    assert "BROKEN" in out.stdout, out.stdout
