"""``bench`` as a library (README "As a library", bench/api.py): a run folder comes back as a Run,
and bad input is a ConfigError before anything is written."""

from __future__ import annotations

import pytest

import bench
from bench.config import ConfigError


def test_run_returns_the_run_folder_and_load_run_reads_it_again(tmp_path):
    run = bench.run("step_up", overrides={"engine.wall_wetting.tau_s": 0.5}, out=tmp_path / "r", duration_s=3.0)
    assert run.outcome == "completed" and run.experiment == "step_up"
    assert run.info["configuration"]["engine"]["wall_wetting"]["tau_s"] == 0.5
    df = run.to_dataframe()
    assert df.index.name == "time_s" and df.index[-1] == pytest.approx(3.0, abs=0.06)
    assert df["engine.speed_rpm"].between(1900, 2100).all()  # the dyno holds 2000 rpm
    again = bench.load_run(run.run_dir)
    assert again.summary == run.summary and again.files == run.files


@pytest.mark.parametrize("kwargs, says", [
    ({"duration_s": "abc"}, "--duration 'abc': a number is expected"),
    ({"rate_Hz": "fast"}, "--rate 'fast': a number is expected"),
    ({"no_such_option": 1}, "bench.run: unknown option(s) no_such_option; the options are "),
    ({"write_files": False}, "write_files is not an option of bench.run"),
    ({"overrides": {"engine.no_such_key": 1}}, "engine.no_such_key"),
])
def test_bad_input_is_a_config_error_before_anything_is_written(kwargs, says, tmp_path):
    with pytest.raises(ConfigError) as e:
        bench.run("step_up", out=tmp_path / "r", **kwargs)
    assert says in str(e.value)
    assert not (tmp_path / "r").exists()
