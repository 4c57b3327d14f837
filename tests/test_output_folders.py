"""``--out`` of bench review, compare, validate and tes report: an earlier output there is not
silently replaced (as bench run --out: refused without --overwrite; --overwrite replaces only an
earlier output of the same command), and compare's map errors name --map-a / --map-b."""

from __future__ import annotations

import pytest

from bench.cli.__main__ import main


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("runs") / "sine"
    assert main(["run", "sine_load", "--duration", "6", "--out", str(d), "--quiet", "--rerun", "off"]) == 0
    return d


COMMANDS = {  # command line (OUT: the output folder), the file that marks its output
    "review": (["review", "RUN", "--out", "OUT"], "summary.json"),
    "compare": (["compare", "RUN", "RUN", "--out", "OUT"], "compare.json"),
    "validate": (["validate", "RUN", "--out", "OUT"], "metrics.json"),
}


@pytest.mark.parametrize("command", list(COMMANDS))
def test_an_earlier_output_is_replaced_only_with_overwrite(command, run, tmp_path, capsys):
    argv, marker = COMMANDS[command]
    out = tmp_path / "out"
    argv = [str(run) if a == "RUN" else str(out) if a == "OUT" else a for a in argv]
    assert main(argv) == 0
    (out / "stale.txt").write_text("from the earlier output")
    capsys.readouterr()
    assert main(argv) == 2  # refused: nothing there is touched
    err = capsys.readouterr().err
    assert f"bench {command}: error: --out {out}: the folder exists and is not empty" in err and "--overwrite" in err
    assert (out / "stale.txt").is_file()
    assert main(argv + ["--overwrite"]) == 0  # an earlier output of this command: cleared, written anew
    assert (out / marker).is_file() and not (out / "stale.txt").exists()
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("not an output of bench")
    assert main([other.as_posix() if a == str(out) else a for a in argv] + ["--overwrite"]) == 2
    err = capsys.readouterr().err
    assert f"--overwrite only replaces an earlier bench {command} output (a folder with {marker})" in err
    assert [p.name for p in other.iterdir()] == ["notes.txt"]


def test_tes_report_does_not_replace_another_folders_plots_without_overwrite(tmp_path, capsys):
    run = tmp_path / "tes"
    assert main(["run", "tes_rising", "--duration", "3", "--out", str(run), "--quiet", "--rerun", "off"]) == 0
    assert main(["tes", "report", str(run)]) == 0
    assert main(["tes", "report", str(run)]) == 0  # RUN_DIR's own plots, drawn again from its own data
    plots = tmp_path / "plots"
    assert main(["tes", "report", str(run), "--out", str(plots)]) == 0
    made = (plots / "tes_loop.png").stat().st_mtime_ns
    capsys.readouterr()
    assert main(["tes", "report", str(run), "--out", str(plots)]) == 2
    assert "holds the plots of an earlier report (tes_loop.png, tes_valve.png, tes_report.html)" in capsys.readouterr().err
    assert (plots / "tes_loop.png").stat().st_mtime_ns == made
    assert main(["tes", "report", str(run), "--out", str(plots), "--no-plots"]) == 0
    assert main(["tes", "report", str(run), "--out", str(plots), "--overwrite"]) == 0


def test_compare_names_the_map_option_of_the_log(run, tmp_path, capsys):
    foreign = tmp_path / "foreign.csv"
    foreign.write_text("a,b\n1,2\n2,3\n")
    for argv, says in (([str(foreign), str(run)], "give a column map with --map-a (shipped:"),
                       ([str(run), str(foreign)], "give a column map with --map-b (shipped:"),
                       ([str(foreign), str(run), "--map-a", "nosuchmap"], "--map-a nosuchmap: no shipped map"),
                       ([str(run), str(foreign), "--map-b", str(tmp_path)], f"--map-b {tmp_path}: is a folder")):
        assert main(["compare", *argv, "--out", str(tmp_path / "c")]) == 2
        err = capsys.readouterr().err
        assert says in err and "--map " not in err, err
    assert not (tmp_path / "c").exists()
