"""The shipped drive cycles against the regulations' published figures, and a fresh clone (no
../shared beside it) that runs every shipped experiment."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from bench.hybrid.cycle import NAMED, SHIPPED_DIR, load_cycle
from bench.hybrid.params import CycleParams

MI_M = 1609.344
# cycle -> (duration s, distance m, max speed km/h) as the regulation publishes them
# (40 CFR 86 App. I / 600 App. I for the EPA schedules, UNECE GTR 15 Annex 1, UNECE R83 Annex 4a)
PUBLISHED = {
    "FTP75": (1874.0, 11.04 * MI_M, 91.2),
    "UDDS": (1369.0, 7.45 * MI_M, 91.2),
    "US06": (600.0, 8.01 * MI_M, 129.2),
    "HWFET": (765.0, 10.26 * MI_M, 96.4),
    "WLTC3B": (1800.0, 23266.0, 131.3),
    "WLTC3A": (1800.0, 23194.0, 131.3),
    "WLTC2": (1800.0, 22649.0, 123.1),
    "NEDC": (1179.0, 11013.0, 120.0),
}


@pytest.mark.parametrize("name", sorted(PUBLISHED))
def test_shipped_cycle_is_the_published_table(name):
    duration_s, distance_m, vmax_kmh = PUBLISHED[name]
    c = load_cycle(CycleParams(name=name))
    assert Path(c.source).resolve().parent == SHIPPED_DIR
    assert c.duration_s == duration_s
    assert c.distance_m == pytest.approx(distance_m, rel=3e-3)  # the miles are published to 0.01 mi
    assert c.speed_mps.max() * 3.6 == pytest.approx(vmax_kmh, abs=0.5)


def test_every_named_cycle_ships_and_its_source_is_named():
    sources = (SHIPPED_DIR / "SOURCES.md").read_text(encoding="utf-8")
    for file in set(NAMED.values()):
        assert (SHIPPED_DIR / file).is_file(), file
        assert file in sources, f"{file} has no source in SOURCES.md"


def test_the_default_cycle_is_wltc_class_3b():
    assert load_cycle(CycleParams()).source == load_cycle(CycleParams(name="WLTC3B")).source


def test_every_shipped_experiment_runs_without_shared_data(tmp_path):
    """What a fresh clone has: every shipped experiment runs (a few steps each, one process), and no
    file beside the checkout (../shared, where the team's data live) is opened. An audit hook records
    every path the process opens; a named drive cycle or any other data must come from the package."""
    root = Path(__file__).resolve().parents[1]
    outside = str(root.parent / "shared")
    script = (
        "import sys\n"
        f"OUTSIDE = {outside!r}\n"
        "opened = []\n"
        "def hook(event, args):\n"
        "    if event == 'open' and isinstance(args[0], (str, bytes)):\n"
        "        p = args[0] if isinstance(args[0], str) else args[0].decode(errors='replace')\n"
        "        if p.startswith(OUTSIDE): opened.append(p)\n"
        "sys.addaudithook(hook)\n"
        "from bench.experiments import shipped\n"
        "from bench.params import load_params\n"
        "from bench.run_config import RunConfig\n"
        "from bench.runner import run_experiment\n"
        "bad = []\n"
        "for name in shipped():\n"
        "    r = run_experiment(load_params(name, []), RunConfig(write_files=False, duration_s=0.02, rate_Hz=50.0))\n"
        "    print(name, r.outcome, flush=True)\n"
        "    if r.outcome != 'completed': bad.append((name, r.reason))\n"
        "if opened: bad.append(('opened outside the package', sorted(set(opened))))\n"
        "sys.exit(f'failed: {bad}' if bad else 0)\n")
    env = {k: v for k, v in os.environ.items() if k != "BENCH_DRIVE_CYCLES"}
    proc = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=900)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    from bench.experiments import shipped

    assert proc.stdout.count(" completed") == len(shipped())
