"""Bad input, second round: each class a case of the second probe found (wrong types in the API,
numpy scalars, a closed pipe or a full standard output, deep TOML, a changed experiment kind,
unreachable demands, unbounded windows and grids). Each case gets a clear error or a named
warning, and nothing is lost."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import bench
from bench.config import ConfigError

BENCH = [sys.executable, "-m", "bench.cli"]


# ---- the library: wrong types are ConfigErrors, numpy scalars are numbers, nested tables are keys

@pytest.mark.parametrize("call, says", [
    (lambda t: bench.run(123, out=t / "r"), "experiment must be a shipped experiment's name or a TOML file's path"),
    (lambda t: bench.run("step_up", out=123), "out must be a path"),
    (lambda t: bench.load_run(5), "path must be a run folder's path"),
    (lambda t: bench.run("step_up", overrides="engine.wall_wetting.tau_s=0.5", out=t / "r"),
     "overrides must be a mapping of --set keys to values"),
    (lambda t: bench.run("step_up", overrides=["engine.wall_wetting.tau_s=0.5"], out=t / "r"),
     "overrides must be a mapping"),
    (lambda t: bench.run("step_up", overrides={"engine": {"no_such": 1}}, out=t / "r"), "engine.no_such"),
    (lambda t: bench.run("step_up", params_files=[3], out=t / "r"), "params_files entry must be a path"),
])
def test_api_wrong_types_are_config_errors(call, says, tmp_path):
    with pytest.raises(ConfigError) as e:
        call(tmp_path)
    assert says in str(e.value)
    assert not (tmp_path / "r").exists()


def test_api_takes_numpy_scalars_nested_tables_and_one_params_file(tmp_path):
    pf = tmp_path / "p.toml"
    pf.write_text("[engine.wall_wetting]\nx = 0.3\n")
    run = bench.run("step_up", overrides={"engine": {"wall_wetting": {"tau_s": np.float32(0.5)}}},
                    params_files=str(pf), out=tmp_path / "r", duration_s=np.float64(0.2), rate_Hz=np.int64(20))
    assert run.outcome == "completed"
    ww = run.info["configuration"]["engine"]["wall_wetting"]
    assert ww["tau_s"] == 0.5 and ww["x"] == 0.3


# ---- standard output: a reader that went away, a full device

def test_a_closed_pipe_ends_quietly_with_sigpipes_code(tmp_path):
    r, w = os.pipe()
    os.close(r)
    try:
        p = subprocess.run([*BENCH, "wiring"], stdout=w, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    finally:
        os.close(w)
    assert p.returncode == 141, p.stderr
    assert "Traceback" not in p.stderr and "BrokenPipe" not in p.stderr


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="no /dev/full here")
def test_a_full_standard_output_is_one_error_line(tmp_path):
    with open("/dev/full", "w") as full:
        p = subprocess.run([*BENCH, "experiments"], stdout=full, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    assert p.returncode == 1
    assert p.stderr.strip() == "bench experiments: error: cannot write to standard output: No space left on device"
