"""Nothing lost on races, full disks, damaged files and kills.

* an output folder is claimed by one process: a second ``bench run`` (review, compare, validate,
  sweep, map) into it is refused before it writes, so two runs never mix their files;
* sweep rows are appended whole and durably: a full disk is an error (exit 1) that keeps every
  finished row, a partial last line is repaired by ``--resume``, points that failed for a reason of
  the machine run again on ``--resume``;
* ``review``/``compare`` and ``xcp a2l -o`` on a full disk leave no partial file;
* a damaged MDF4 data block is said (how much of the log could be read);
* replayed calibration entries outside the run are an error naming them;
* sweep workers and ``bench serve``'s viewer die with a SIGKILLed parent.

A full disk is a small tmpfs filled up (needs root to mount; skipped with the reason otherwise).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bench.cli.__main__ import main

BENCH = [sys.executable, "-m", "bench.cli.__main__"]
PAGE = 4096  # tmpfs allocates whole pages


def _axis(n: int) -> str:
    return f"engine.wall_wetting.tau_s=0.25:1:{n}"


def _grid(n: int) -> list[str]:
    """A quick grid sweep of ``n`` points (0.2 s step_up runs)."""
    return ["sweep", "grid", "step_up", _axis(n), "--duration-s", "0.2", "--set", "experiment.step_time_s=0.1",
            "--metric", "lambda_max", "--quiet"]


# ---------------------------------------------------------------------------------- fixtures
class Disk:
    """A small tmpfs at ``path``; ``fill(pages)`` leaves that many pages free, ``free()`` frees it."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.filler = path / "filler"

    def fill(self, pages: int) -> None:
        self.filler.unlink(missing_ok=True)
        st = os.statvfs(self.path)
        with open(self.filler, "wb") as fh:
            fh.write(b"\0" * (st.f_bavail * st.f_frsize - pages * PAGE))

    def free(self) -> None:
        self.filler.unlink(missing_ok=True)


@pytest.fixture
def disk(tmp_path):
    mnt = tmp_path / "disk"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mnt)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs to fill up ({r.stderr.strip() or r.returncode}; needs root)")
    try:
        yield Disk(mnt)
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    """A real 10 s step_up run folder (20 Hz log: 201 logger records)."""
    out = tmp_path_factory.mktemp("nothing_lost") / "run"
    assert main(["run", "step_up", "--duration", "10", "--quiet", "--out", str(out)]) == 0
    return out


def _rows(path: Path) -> list[dict]:
    """rows.jsonl, every line a whole JSON row (else the test fails)."""
    data = path.read_bytes()
    assert data.endswith(b"\n"), f"{path} ends in a partial line: {data[-40:]!r}"
    return [json.loads(line) for line in data.decode().splitlines()]


# ---------------------------------------------------------------------------------- claims
def test_two_runs_into_one_out_at_once_one_proceeds_the_other_is_refused(tmp_path):
    out = tmp_path / "race"
    cmd = [*BENCH, "run", "step_up", "--duration", "2", "--quiet", "--out", str(out)]
    for _ in range(2):  # (the race has two outcomes for the loser; both must be clean)
        if out.exists():
            for f in out.iterdir():
                f.unlink()
            out.rmdir()
        procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
        res = [(p.pid, *p.communicate(timeout=600), p.returncode) for p in procs]
        assert sorted(r[3] for r in res) == [0, 2], res
        winner = next(r for r in res if r[3] == 0)
        loser = next(r for r in res if r[3] == 2)
        assert f"--out {out}" in loser[2] and "Traceback" not in loser[2]
        assert "holds this folder" in loser[2] or "not empty" in loser[2], loser[2]
        doc = json.loads((out / "run.json").read_text())
        assert doc["outcome"] == "completed" and doc["process"]["pid"] == winner[0]  # the winner's run, whole
        lines = (out / "measurement.csv").read_text().splitlines()
        t = np.array([float(x.split(",", 1)[0]) for x in lines[1:]])
        assert len(lines) == 2 * 20 + 2 and np.all(np.diff(t) > 0)  # one run's rows: 0..2 s at 20 Hz, in order
        assert len({x.count(",") for x in lines}) == 1


@pytest.fixture
def holder(tmp_path):
    """Another process holding a folder's claim (as a running command does) until the test ends."""
    procs = []

    def hold(path: Path) -> int:
        p = subprocess.Popen([sys.executable, "-c", "import sys; from bench.claims import claim_dir; "
                              f"claim_dir({str(path)!r}); print('held', flush=True); sys.stdin.read()"],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        assert p.stdout.readline().strip() == "held"
        procs.append(p)
        return p.pid

    yield hold
    for p in procs:
        p.kill()
        p.wait()


@pytest.mark.parametrize("command", ["run", "review", "compare", "validate", "sweep grid", "map"])
def test_a_folder_another_process_holds_is_refused_before_anything_is_written(command, holder, recorded, tmp_path,
                                                                               capsys):
    out = tmp_path / "out"
    pid = holder(out)
    args = {"run": ["run", "step_up", "--duration", "0.5", "--quiet"],
            "review": ["review", str(recorded)],
            "compare": ["compare", str(recorded), str(recorded)],
            "validate": ["validate", str(recorded / "measurement.mf4")],
            "sweep grid": [*_grid(2), "--jobs", "1"],
            "map": ["map", "--speeds-rpm", "2000", "3000", "--throttles-deg", "20", "40", "60", "--jobs", "1",
                    "--quiet"]}[command]
    assert main([*args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"{out}: process {pid} holds this folder" in err and "Traceback" not in err
    assert list(out.iterdir()) == []  # nothing of the refused command


def test_a_dangling_symlink_out_is_named(tmp_path, capsys):
    link = tmp_path / "link"
    link.symlink_to(tmp_path / "gone" / "here")
    assert main(["run", "step_up", "--duration", "0.5", "--quiet", "--out", str(link)]) == 2
    err = capsys.readouterr().err
    assert f"--out {link}: a symbolic link to {tmp_path / 'gone' / 'here'}, which does not exist" in err
    assert "File exists" not in err


@pytest.mark.parametrize("command", ["run", "review", "sweep grid"])
def test_an_out_name_over_255_bytes_is_a_clear_error(command, recorded, tmp_path, capsys):
    out = tmp_path / ("x" * 300)
    args = {"run": ["run", "step_up", "--duration", "0.5", "--quiet"], "review": ["review", str(recorded)],
            "sweep grid": [*_grid(2), "--jobs", "1"]}[command]
    assert main([*args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "is 300 bytes long; a file or folder name may have at most 255 bytes" in err and "Traceback" not in err


# ---------------------------------------------------------------------------------- sweeps
@pytest.mark.parametrize("jobs", [1, 2])
def test_a_full_disk_during_a_sweep_keeps_every_finished_row_and_resume_finishes(jobs, disk):
    out = disk.path / "sweep"
    n = 60  # ~130-byte rows: more than the one page left for rows.jsonl holds
    disk.fill(2)  # sweep.json and one page of rows
    args = [*BENCH, *_grid(n), "--jobs", str(jobs), "--out", str(out)]
    r = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert r.returncode == 1, r.stderr
    assert "Traceback" not in r.stderr and "No space left on device" in r.stderr and "--resume" in r.stderr
    kept = _rows(out / "rows.jsonl")  # whole rows only
    assert 5 < len(kept) < n and all(k["outcome"] == "completed" for k in kept)
    assert f"the {len(kept)} row(s) before it are kept" in r.stderr
    disk.free()
    r = subprocess.run([*args, "--resume"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    rows = _rows(out / "rows.jsonl")
    assert rows[:len(kept)] == kept and sorted(x["point"] for x in rows) == list(range(n))  # none run twice


def test_a_partial_last_row_is_cut_off_and_said_and_resume_works_twice(tmp_path, capsys):
    out = tmp_path / "sweep"
    args = [*_grid(4), "--jobs", "1", "--out", str(out)]
    assert main(args) == 0
    path = out / "rows.jsonl"
    lines = path.read_bytes().splitlines(keepends=True)
    path.write_bytes(b"".join(lines[:2]) + lines[2][:25])  # killed while writing the third row
    capsys.readouterr()
    assert main([*args, "--resume"]) == 0
    err = capsys.readouterr().err
    assert f"{path}: its last line was cut off (25 bytes" in err and "removed" in err
    rows = _rows(path)
    assert sorted(r["point"] for r in rows) == [0, 1, 2, 3] and len(rows) == 4
    assert main([*args, "--resume"]) == 0  # (main: "line 3 is not a JSON row; the file is damaged")
    assert _rows(path) == rows


def test_points_that_failed_for_a_full_disk_run_again_on_resume(disk, capsys):
    # --keep-runs: each point writes a run folder (a 64 KiB reserve first), which does not fit; the
    # rows and tables (a page each) do
    out = disk.path / "sweep"
    args = [*_grid(3), "--jobs", "1", "--keep-runs", "--out", str(out)]
    disk.fill(8)
    assert main(args) == 1
    err = capsys.readouterr().err
    assert "3 point(s) failed for a reason of the machine" in err and "--resume" in err
    rows = _rows(out / "rows.jsonl")
    assert [r["outcome"] for r in rows] == ["failed"] * 3 and all(r["rerun_on_resume"] for r in rows)
    disk.free()
    assert main([*args, "--resume"]) == 0
    assert "3 point(s) had failed for a reason of the machine" in capsys.readouterr().err
    table = (out / "sweep.csv").read_text().splitlines()
    assert len(table) == 4 and all(line.split(",")[-2] == "completed" for line in table[1:])
    assert sorted(p.name for p in (out / "runs").iterdir()) == ["point-00000", "point-00001", "point-00002"]


def test_only_an_os_error_marks_a_row_for_a_rerun():
    from bench.sweep import RERUN_KEY, Point, run_one

    class Task:
        def __init__(self, exc):
            self.exc = exc

        def run(self, point):
            raise self.exc

    disk_full = run_one(Task(OSError(28, "No space left on device")), Point(0, {"x": 1}))
    physics = run_one(Task(ValueError("the engine stalled")), Point(1, {"x": 2}))
    assert disk_full["outcome"] == physics["outcome"] == "failed"
    assert disk_full.get(RERUN_KEY) is True and RERUN_KEY not in physics


@pytest.mark.parametrize("command", ["map", "sweep border"])
def test_map_and_border_on_a_full_disk_are_clear_errors(command, disk, capsys):
    out = disk.path / "out"
    disk.fill(1)  # map.json / sweep.json fits, nothing after it
    args = {"map": ["map", "--speeds-rpm", "2000", "3000", "--throttles-deg", "20", "40", "60", "--jobs", "1",
                    "--quiet", "--settle-max-s", "3", "--no-plot"],
            "sweep border": ["sweep", "border", "--tau-s", "0.5", "--freq-Hz", "0.5", "1", "--tol-Hz", "0.5",
                             "--jobs", "1", "--quiet"]}[command]
    rc = main([*args, "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 1, err
    assert "No space left on device" in err and "Traceback" not in err and "--resume" in err


# ---------------------------------------------------------------------------------- partial files
@pytest.mark.parametrize("command", ["review", "compare"])
def test_review_and_compare_on_a_full_disk_leave_no_partial_rrd(command, recorded, disk, capsys):
    out = disk.path / "out"
    disk.fill(8)
    args = ["review", str(recorded)] if command == "review" else ["compare", str(recorded), str(recorded)]
    assert main([*args, "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert f"bench {command}: error: writing {out / (command + '.rrd')}" in err
    assert not [p.name for p in out.iterdir() if ".rrd" in p.name]


def test_xcp_a2l_on_a_full_disk_leaves_no_partial_file(disk, capsys):
    pytest.importorskip("pyxcp")
    target = disk.path / "bench.a2l"
    disk.fill(1)  # the A2L is larger than a page
    assert main(["xcp", "a2l", "-o", str(target)]) == 2
    assert "No space left on device" in capsys.readouterr().err
    assert sorted(p.name for p in disk.path.iterdir()) == ["filler"]
    disk.free()
    assert main(["xcp", "a2l", "-o", str(target)]) == 0 and target.stat().st_size > PAGE


# ---------------------------------------------------------------------------------- damaged MDF4
def _damage(src: Path, dst: Path) -> None:
    """4 KB of garbage a third of the way into the file's DT (data) block."""
    data = bytearray(src.read_bytes())
    i = data.find(b"##DT")
    (length,) = struct.unpack_from("<Q", data, i + 8)
    at = i + 24 + (length - 24) // 3
    data[at:at + 4096] = np.random.default_rng(1).integers(0, 256, 4096, dtype=np.uint8).tobytes()
    dst.write_bytes(bytes(data))


@pytest.mark.parametrize("command", ["review", "validate"])
def test_a_damaged_mdf4_data_block_is_said(command, recorded, tmp_path, capsys):
    bad = tmp_path / "damaged.mf4"
    _damage(recorded / "measurement.mf4", bad)
    assert main([command, str(bad), "--out", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out
    notes = [line for line in out.splitlines() if "logger 20 Hz" in line]
    assert notes, f"no word of the damage:\n{out}"
    note = notes[0]
    assert f"{bad}: damaged MDF4 data" in note and "holds 201 records by its header but only the first" in note
    read = int(note.split("only the first ")[1].split()[0])
    assert 10 < read < 201 and "this log is incomplete" in note
    if command == "review":
        summary = json.loads((tmp_path / "out" / "summary.json").read_text())
        assert any("damaged MDF4 data" in n for n in summary["notes"])
        assert summary["rows"] == read  # what was read is what the note says


def test_an_undamaged_mdf4_has_no_damage_note(recorded):
    from asammdf import MDF

    from bench.review.logs import mdf_damage

    with MDF(str(recorded / "measurement.mf4")) as mdf:
        assert mdf_damage(mdf, recorded / "measurement.mf4") == []


# ---------------------------------------------------------------------------------- replay
def _with_calibration(src: Path, dst: Path, entries: list[dict]) -> Path:
    """A copy of run folder ``src`` whose run.json records the calibration ``entries``."""
    dst.mkdir()
    doc = json.loads((src / "run.json").read_text())
    doc["calibration"] = entries
    (dst / "run.json").write_text(json.dumps(doc))
    return dst


def _change(t_s: float, new: float = 0.5) -> dict:
    return {"t_s": t_s, "name": "engine.wall_wetting.tau_s", "old": 1.0, "new": new, "how": "SHORT_DOWNLOAD"}


@pytest.mark.parametrize("t_s, duration, says", [
    (-5.0, "10", "#1 engine.wall_wetting.tau_s at t = -5 s (before the start)"),
    (1e6, "10", "#1 engine.wall_wetting.tau_s at t = 1e+06 s (after the end); run for at least 1e+06 s"),
    (8.0, "5", "#1 engine.wall_wetting.tau_s at t = 8 s (after the end); run for at least 8 s (--duration)"),
])
def test_replay_entries_outside_the_run_are_an_error_naming_them(t_s, duration, says, recorded, tmp_path, capsys):
    rec = _with_calibration(recorded, tmp_path / "rec", [_change(2.0), _change(t_s, 0.25)])
    assert main(["run", "step_up", "--quiet", "--duration", duration, "--out", str(tmp_path / "rep"),
                 "--replay-calibration", str(rec)]) == 2
    err = capsys.readouterr().err
    assert f"--replay-calibration {rec}: 1 of 2 recorded change(s) lie outside this run (0 .. {duration} s)" in err
    assert says in err and not (tmp_path / "rep").exists()


def test_replay_calibration_takes_the_run_json_file_itself(recorded, tmp_path):
    rec = _with_calibration(recorded, tmp_path / "rec", [_change(2.0)])
    rep = tmp_path / "rep"
    assert main(["run", "step_up", "--quiet", "--duration", "10", "--out", str(rep),
                 "--replay-calibration", str(rec / "run.json")]) == 0
    applied = json.loads((rep / "run.json").read_text())["calibration"]
    assert [(e["t_s"], e["name"], e["new"]) for e in applied] == [(2.0, "engine.wall_wetting.tau_s", 0.5)]


# ---------------------------------------------------------------------------------- orphans
def _children(pid: int) -> list[int]:
    """Every live descendant of ``pid`` (from /proc)."""
    kids: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                f = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if f[0] not in "ZX":
                kids.setdefault(int(f[1]), []).append(int(d.name))
    out, todo = [], [pid]
    while todo:
        for c in kids.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] not in "ZX"
    except OSError:
        return False


def _survivors(pids: list[int], within_s: float = 15.0) -> list[int]:
    """The processes of ``pids`` still alive ``within_s`` after their parent was killed (killed
    now, so a failing test leaves none behind)."""
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline and any(_alive(p) for p in pids):
        time.sleep(0.05)
    left = [p for p in pids if _alive(p)]
    for p in left:
        os.kill(p, signal.SIGKILL)
    return left


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the parent-death signal is Linux's")
@pytest.mark.parametrize("command, method", [("sweep grid", "fork"), ("sweep grid", "forkserver"), ("map", "fork")])
def test_workers_die_with_a_sigkilled_parent(command, method, tmp_path):
    args = {"sweep grid": ["sweep", "grid", "step_up", _axis(20), "--duration-s", "60", "--dt", "0.0005",
                           "--metric", "lambda_max"],
            # (points long enough that the workers are still running when the parent is killed)
            "map": ["map", "--speeds-rpm", "1500", "2000", "2500", "3000", "--throttles-deg", "20", "40", "60",
                    "--average-s", "300"]}[command]
    proc = subprocess.Popen([*BENCH, *args, "--jobs", "2", "--quiet", "--out", str(tmp_path / "out")],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env=dict(os.environ, BENCH_SWEEP_START=method))
    try:
        deadline = time.monotonic() + 600  # (a first run compiles the bench first)
        workers: list[int] = []
        while time.monotonic() < deadline and proc.poll() is None:
            workers = _children(proc.pid)
            if len(workers) >= 2:  # (forkserver: the server, then its workers)
                time.sleep(1.0)
                again = _children(proc.pid)
                workers = again if len(again) >= 2 else workers
                break
            time.sleep(0.05)
        assert proc.poll() is None and len(workers) >= 2, "the workers did not start"
    finally:
        proc.kill()
        proc.wait()
    left = _survivors(workers)
    assert not left, f"workers {left} outlived their SIGKILLed parent"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _listening(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return True
    except OSError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the parent-death signal is Linux's")
def test_the_viewer_dies_with_a_sigkilled_bench_serve_and_frees_its_ports():
    from bench.cli.serve import rerun_cli_path

    try:
        rerun_cli_path()
    except Exception as e:  # noqa: BLE001
        pytest.skip(str(e))
    port, web = _free_port(), _free_port()
    proc = subprocess.Popen([*BENCH, "serve", "--port", str(port), "--web-port", str(web)],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        for _ in range(50):  # (the viewer's own log lines come first; this line once both ports listen)
            if "Rerun server on 127.0.0.1" in proc.stdout.readline():
                break
        viewer = _children(proc.pid)
        assert viewer and _listening(port) and _listening(web)
    finally:
        proc.kill()
        proc.wait()
    left = _survivors(viewer)
    assert not left, f"the viewer {left} outlived its SIGKILLed bench serve"
    deadline = time.monotonic() + 10.0  # (the kernel closes the sockets as the last holder's exit completes)
    while (_listening(port) or _listening(web)) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _listening(port) and not _listening(web)
