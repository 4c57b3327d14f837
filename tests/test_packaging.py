"""Packaging: the distribution's own name, the import package and console script ``bench``, py.typed,
the LICENSE; units in ``Run.to_dataframe()`` and in the sweep parquet's schema metadata."""

from __future__ import annotations

import json
import tomllib
from importlib import metadata
from pathlib import Path

import pyarrow.parquet as pq
import pytest

import bench
from bench import signals as catalogue
from bench.daq.run_folder import DISTRIBUTION, package_versions
from bench.sweep import grid
from bench.sweep.execute import code_version

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_distribution_name_import_package_and_console_script():
    project = PYPROJECT["project"]
    assert project["name"] == DISTRIBUTION == "tes-bench"  # "bench" on the public index is another project
    assert project["scripts"] == {"bench": "bench.cli.__main__:entry"}
    dist = metadata.distribution(DISTRIBUTION)  # the installed distribution is this one
    assert dist.version == bench.__version__ == project["version"]
    assert "bench" in (dist.read_text("top_level.txt") or "bench").split()
    assert any(ep.name == "bench" and ep.value == "bench.cli.__main__:entry" for ep in dist.entry_points
               if ep.group == "console_scripts")
    assert package_versions()["bench"] == bench.__version__


def test_py_typed_and_license_ship():
    assert (ROOT / "bench" / "py.typed").is_file()
    assert "py.typed" in PYPROJECT["tool"]["setuptools"]["package-data"]["bench"]
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License") and PYPROJECT["project"]["license"] == {"text": "MIT"}


def test_dataframe_carries_the_catalogue_units(tmp_path):
    df = bench.run("step_up", out=tmp_path / "r", duration_s=0.5).to_dataframe()
    units = df.attrs["units"]
    unit_of = {s.name: s.unit for s in catalogue.SIGNALS}
    assert set(df.columns) <= set(units) and units["time_s"] == "s"
    assert all(units[c] == unit_of[c] for c in df.columns)
    assert units["engine.torque_Nm"] == "Nm" and units["engine.speed_rpm"] == "rpm"


def test_sweep_parquet_schema_has_units_and_code_version(tmp_path):
    cols = ["point", "engine.wall_wetting.tau_s", "torque_max_Nm", "bag_co_pct", "stalled", "engine.lambda:min",
            "engine.torque_Nm:integral@0:1", "outcome", "reason"]
    rows = [{"point": 0, "engine.wall_wetting.tau_s": 0.2, "torque_max_Nm": 50.0, "bag_co_pct": 1.0, "stalled": 0,
             "engine.lambda:min": 0.9, "engine.torque_Nm:integral@0:1": 40.0, "outcome": "completed", "reason": None}]
    grid.write_tables(tmp_path, rows, cols)
    meta = pq.read_schema(tmp_path / "sweep.parquet").metadata
    units = json.loads(meta[b"units"])
    assert units == {"engine.wall_wetting.tau_s": "s", "torque_max_Nm": "Nm", "bag_co_pct": "%", "stalled": "-",
                     "engine.lambda:min": "-", "engine.torque_Nm:integral@0:1": "Nm s"}
    assert meta[b"code_version"].decode() == code_version()
    assert meta[b"bench_version"].decode() == bench.__version__
    assert pq.read_table(tmp_path / "sweep.parquet").to_pylist() == [rows[0] | {"reason": None}]


@pytest.mark.parametrize("name", ["tes-bench"])
def test_the_name_is_free_on_the_public_index_where_the_list_is_here(name):
    listing = Path("/work/.library/env/packages/pypi.tsv")
    if not listing.is_file():
        pytest.skip("the public index's name list is not on this machine")
    names = {line.split("\t", 1)[0].lower().replace("_", "-").replace(".", "-") for line in listing.open()}
    assert name not in names and "bench" in names
