"""Where a sweep's points run (bench.sweep.execute): the same rows point by
point in this process, on local worker processes and on Dask (a LocalCluster of processes, and
once a ``dask scheduler`` + ``dask worker`` started as subprocesses on loopback); a failed point is
a row; --resume runs only the points not finished; Ctrl-C on a real ``bench sweep grid`` keeps the
finished points and --resume completes the sweep. Real bench runs, short (1-2 s simulated)."""

from __future__ import annotations

import io
import json
import multiprocessing
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bench.cli.__main__ import main
from bench.config import ConfigError
from bench.sweep import Point, SweepInterrupted, run_points, workers
from bench.sweep.execute import Progress, check_scheduler, resolve_jobs
from bench.sweep.grid import GridTask, Metric, grid_points, parse_axis, parse_metric
from bench.sweep.store import RowStore

BENCH = [sys.executable, "-m", "bench.cli.__main__"]
METRICS = tuple(parse_metric(m) for m in ("lambda_min", "lambda_max", "torque_final_Nm", "lambda_rms_dev",
                                          "engine.lambda:mean@0.5:1.5"))


def grid_task(**kw) -> GridTask:
    return GridTask("step_up", METRICS, sets=("experiment.step_time_s=0.5",), duration_s=1.5, **kw)


def tau_points(n: int = 4) -> list[Point]:
    return grid_points([parse_axis(f"engine.wall_wetting.tau_s=0.25:1:{n}")])


class Flaky:
    """A task whose odd points raise; counts its runs (this process only) and setups."""

    def __init__(self) -> None:
        self.runs: list[int] = []
        self.setups = 0

    def setup(self) -> None:
        self.setups += 1

    def run(self, point: Point) -> dict:
        self.runs.append(point.index)
        if point.index % 2:
            raise ValueError(f"point {point.index} is odd")
        return {"y": point.values["x"] * 2.0, "pid": 0}


def _strip(rows):
    return [{k: v for k, v in r.items() if k != "traceback"} for r in rows]


@pytest.mark.parametrize("method", ["fork", "forkserver"])
def test_jobs_1_and_jobs_2_give_the_same_rows(method, monkeypatch):
    if method not in multiprocessing.get_all_start_methods():
        pytest.skip(f"no {method} on this platform")
    monkeypatch.setenv("BENCH_SWEEP_START", method)  # (a fork while single-threaded, else a forkserver)
    task, pts = grid_task(), tau_points(4)
    serial = run_points(task, pts, jobs=1)
    parallel = run_points(task, pts, jobs=2)
    assert [r["outcome"] for r in serial] == ["completed"] * 4
    assert _strip(serial) == _strip(parallel)  # bit for bit, in point order
    # the wall-wetting time constant moves the lean excursion: the rows are not all alike
    assert len({r["lambda_max"] for r in serial}) == 4


def test_a_failing_point_is_a_row_on_workers_too():
    pts = [Point(i, {"x": float(i)}) for i in range(5)]
    for jobs in (1, 2):
        rows = run_points(Flaky(), pts, jobs=jobs)
        assert [r["point"] for r in rows] == list(range(5))
        assert [r["outcome"] for r in rows] == ["completed", "failed", "completed", "failed", "completed"]
        assert rows[1]["reason"] == "ValueError: point 1 is odd" and rows[1]["x"] == 1.0
        assert rows[4]["y"] == 8.0 and rows[4]["reason"] is None


class Dies:
    """A task whose point 2 ends its worker process (as a crash or the out-of-memory killer would)."""

    def setup(self) -> None:
        pass

    def run(self, point: Point) -> dict:
        if point.index == 2:
            os._exit(3)
        return {"y": point.values["x"]}


def test_a_worker_that_dies_makes_its_point_a_failed_row_and_the_sweep_goes_on():
    rows = run_points(Dies(), [Point(i, {"x": float(i)}) for i in range(6)], jobs=2)
    assert [r["outcome"] for r in rows] == ["completed", "completed", "failed", "completed", "completed", "completed"]
    assert rows[2]["reason"] == "the worker process running this point died (exit code 3)"
    assert [r.get("y") for r in rows] == [0.0, 1.0, None, 3.0, 4.0, 5.0]


def test_resume_runs_only_the_points_not_finished(tmp_path):
    pts = [Point(i, {"x": float(i)}) for i in range(6)]
    store = RowStore(tmp_path)
    first = Flaky()
    run_points(first, pts[:4], jobs=1, on_row=store.append)  # as if stopped after four points
    assert first.runs == [0, 1, 2, 3]
    again = Flaky()
    rows = run_points(again, pts, jobs=1, done=store.load(), on_row=store.append)
    assert again.runs == [4, 5]  # the finished (and the failed) points are not run again
    assert [r["point"] for r in rows] == list(range(6))
    assert [r["point"] for r in store.load()] == list(range(6))
    # rows of another sweep in the folder: refused, not mixed in
    other = [Point(i, {"x": float(i) + 0.5}) for i in range(6)]
    with pytest.raises(ConfigError, match="another sweep"):
        run_points(Flaky(), other, jobs=1, done=store.load())


def test_workers_stay_set_up_between_rounds():
    task = Flaky()
    with workers(task, jobs=1) as w:
        a = w.run([Point(0, {"x": 1.0})])
        b = w.run([Point(1, {"x": 2.0}), Point(2, {"x": 3.0})])
    assert task.setups == 1
    assert [r["point"] for r in a + b] == [0, 1, 2]


def test_execution_options_are_checked():
    with pytest.raises(ConfigError, match="whole number >= 1"):
        resolve_jobs(0)
    assert resolve_jobs(None) >= 1
    with pytest.raises(ConfigError, match="tcp://HOST:PORT"):
        check_scheduler("127.0.0.1:8786")
    with pytest.raises(ConfigError, match="leave out --jobs"):
        run_points(Flaky(), [Point(0, {"x": 1.0})], jobs=2, scheduler="tcp://127.0.0.1:1")


def test_progress_bar_has_an_eta_on_a_terminal():
    buf = io.StringIO()
    bar = Progress(10, 2, enabled=True, label="grid", stream=buf, tty=True, every_s=0.0)
    time.sleep(0.01)
    bar.add({"outcome": "completed"})
    bar.add({"outcome": "failed"})
    text = buf.getvalue()
    assert text.startswith("\rgrid ") and "4/10 points (40 %), 1 failed" in text and "ETA " in text
    plain = io.StringIO()
    bar = Progress(3, 0, enabled=True, stream=plain, tty=False)
    for _ in range(3):
        bar.add({"outcome": "completed"})
    assert plain.getvalue().count("\n") == 1 and "3/3 points (100 %)" in plain.getvalue()  # the final line only


# ---------------------------------------------------------------------------------- Dask
def test_dask_local_cluster_of_processes_gives_the_same_rows():
    distributed = pytest.importorskip("distributed")
    task, pts = grid_task(), tau_points(3)
    serial = run_points(task, pts, jobs=1)
    with distributed.LocalCluster(processes=True, n_workers=2, threads_per_worker=1, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        on_dask = run_points(task, pts, jobs=None, scheduler=cluster.scheduler_address)
        failing = run_points(Flaky(), [Point(i, {"x": float(i)}) for i in range(3)], jobs=None,
                             scheduler=cluster.scheduler_address)
    assert _strip(on_dask) == _strip(serial)
    assert [r["outcome"] for r in failing] == ["completed", "failed", "completed"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_no_scheduler_at_the_address_is_an_error_that_leaves_nothing(tmp_path, capsys, monkeypatch):
    pytest.importorskip("distributed")
    from bench.sweep.execute import DaskRunner

    monkeypatch.setattr(DaskRunner, "CONNECT_S", 1.0)
    out = tmp_path / "sweep"
    address = f"tcp://127.0.0.1:{_free_port()}"  # (nothing listens there)
    assert main(["sweep", "grid", "step_up", "engine.wall_wetting.tau_s=0.5,1", "--duration-s", "1",
                 "--scheduler", address, "--quiet", "--out", str(out)]) == 2
    assert f"--scheduler {address}: no Dask scheduler answered" in capsys.readouterr().err
    assert not out.exists()


def _sigint_default() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)  # (a background job inherits SIGINT ignored)


def test_dask_scheduler_and_worker_subprocesses_give_the_local_rows(tmp_path):
    pytest.importorskip("distributed")
    dask = Path(sys.executable).with_name("dask")
    if not dask.exists():
        pytest.skip("the dask command is not installed next to this Python")
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    procs = [subprocess.Popen([str(dask), "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tmp_path)]
    try:
        procs.append(subprocess.Popen([str(dask), "worker", address, "--nworkers", "1", "--nthreads", "1",
                                       "--host", "127.0.0.1", "--no-dashboard", "--no-nanny"],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tmp_path))
        args = ["sweep", "grid", "step_up", "engine.wall_wetting.tau_s=0.25:1:3", "--duration-s", "1.5",
                "--set", "experiment.step_time_s=0.5", "--metric", "lambda_max", "--metric",
                "engine.lambda:mean@0.5:1.5", "--quiet"]
        assert main([*args, "--jobs", "1", "--out", str(tmp_path / "local")]) == 0  # (in this process)
        remote = subprocess.run([*BENCH, *args, "--scheduler", address, "--out", str(tmp_path / "dask")],
                                capture_output=True, text=True, timeout=180)
        assert remote.returncode == 0, remote.stderr
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
    a = (tmp_path / "local" / "sweep.csv").read_text()
    b = (tmp_path / "dask" / "sweep.csv").read_text()
    assert a == b and a.count("\n") == 4
    assert json.loads((tmp_path / "dask" / "sweep.json").read_text())["scheduler"] == address


# ---------------------------------------------------------------------------------- Ctrl-C
def _wait_for_rows(proc: subprocess.Popen, out: Path, n: int) -> None:
    """Until the sweep in ``proc`` has ``n`` finished rows (it must still be running then)."""
    rows = out / "rows.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if rows.is_file() and rows.read_text().count("\n") >= n:
            break
        time.sleep(0.02)
    assert proc.poll() is None, "the sweep ended before the signal could stop it"


def test_ctrl_c_keeps_finished_points_and_resume_completes_the_sweep(tmp_path):
    out = tmp_path / "sweep"
    n = 12
    # points of ~0.3 s each (a 60 s step at 0.5 ms), so the signal lands mid-sweep
    args = ["sweep", "grid", "step_up", f"engine.wall_wetting.tau_s=0.25:1:{n}", "--duration-s", "60", "--dt",
            "0.0005", "--metric", "lambda_max", "--jobs", "2", "--quiet", "--out", str(out)]
    proc = subprocess.Popen([*BENCH, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_sigint_default)
    _wait_for_rows(proc, out, 2)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    kept = RowStore(out).load()
    assert 2 <= len(kept) < n
    assert "--resume" in err and f"{len(kept)} of {n} points finished" in err
    meta = json.loads((out / "sweep.json").read_text())
    assert meta["complete"] is False and meta["finished"] == len(kept)
    assert (out / "sweep.csv").read_text().count("\n") == len(kept) + 1  # the finished rows are in the table too
    res = subprocess.run([*BENCH, *args, "--resume"], capture_output=True, text=True, timeout=180)
    assert res.returncode == 0, res.stderr
    final = RowStore(out).load()
    assert sorted(r["point"] for r in final) == list(range(n))  # each point once: the kept ones were not run again
    assert final[:len(kept)] == kept
    meta = json.loads((out / "sweep.json").read_text())
    assert meta["complete"] is True and meta["completed"] == n


def test_sigterm_stops_a_sweep_in_this_process_like_ctrl_c(tmp_path):
    out = tmp_path / "sweep"
    n = 6
    # --jobs 1: the points run in the command's process, whose run (bench.runner) takes the signal
    proc = subprocess.Popen([*BENCH, "sweep", "grid", "step_up", f"engine.wall_wetting.tau_s=0.25:1:{n}",
                             "--duration-s", "60", "--dt", "0.0005", "--metric", "lambda_max", "--jobs", "1",
                             "--quiet", "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for_rows(proc, out, 1)
    proc.terminate()
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err  # 128 + SIGTERM (SPEC 15/17)
    kept = RowStore(out).load()
    assert 1 <= len(kept) < n and all(r["outcome"] == "completed" for r in kept)  # the point in flight is no row
    assert f"{len(kept)} of {n} points finished" in err
