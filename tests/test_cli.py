import subprocess
import sys

from rsv_drake.cli import build_parser, main
from rsv_drake.errors import RsvError


def test_help_lists_subcommands():
    text = build_parser().format_help()
    assert "demo" in text


def _demo_raising(exc: BaseException, monkeypatch) -> int:
    """``main(["demo"])`` where the command raises ``exc``."""

    def command(args):
        raise exc

    parser = build_parser()
    args = parser.parse_args(["demo"])
    monkeypatch.setattr(args, "func", command, raising=False)
    monkeypatch.setattr("rsv_drake.cli.build_parser", lambda: _Fixed(args))
    return main(["demo"])


class _Fixed:
    def __init__(self, args):
        self._args = args

    def parse_args(self, argv):
        return self._args


def test_rsv_error_is_one_line_and_exit_2(capsys, monkeypatch):
    assert _demo_raising(RsvError("bad thing: do the other thing"), monkeypatch) == 2
    err = capsys.readouterr().err.strip()
    assert err == "rsv demo: error: bad thing: do the other thing"


def test_sigterm_is_one_line_and_exit_143(capsys, monkeypatch):
    from rsv_drake.apps.studies.executors import Terminated

    assert _demo_raising(Terminated("SIGTERM"), monkeypatch) == 143
    assert capsys.readouterr().err.strip() == "rsv demo: terminated (SIGTERM)"


def test_a_refused_path_is_one_line_and_a_bug_keeps_its_traceback(capsys, monkeypatch, tmp_path):
    import pytest

    a_file = tmp_path / "notes.txt"
    a_file.write_text("keep\n")
    try:
        (a_file / "out").mkdir(parents=True)
    except OSError as exc:
        refused = exc
    assert _demo_raising(refused, monkeypatch) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"rsv demo: error: {a_file / 'out'}: ")
    assert "give a path through directories" in err[0] and a_file.read_text() == "keep\n"
    try:
        a_file.mkdir()
    except OSError as exc:
        exists = exc
    assert _demo_raising(exists, monkeypatch) == 2
    assert "a file is where a directory must go" in capsys.readouterr().err
    # an OSError that names no path is not the user's input: it is raised as it was
    with pytest.raises(OSError, match="device lost"):
        _demo_raising(OSError(5, "device lost"), monkeypatch)


def test_a_json_path_that_cannot_be_a_file_is_refused_before_the_command_runs(capsys, tmp_path):
    dose = ["dose", "--volume-ml", "20", "--dose-gy", "150", "--uptake-percent", "50"]
    dose += ["--teff-days", "5.5", "--json"]
    assert main([*dose, str(tmp_path)]) == 2
    err = capsys.readouterr()
    assert f"--json {tmp_path} is a directory: give a file name" in err.err
    assert "activity" not in err.out.lower()  # refused before the command ran
    a_file = tmp_path / "a.txt"
    a_file.write_text("keep\n")
    assert main([*dose, str(a_file / "x.json")]) == 2
    assert f"lies below the file {a_file}" in capsys.readouterr().err
    assert a_file.read_text() == "keep\n"
    assert main([*dose, str(tmp_path / "new" / "dose.json")]) == 0  # a new folder is fine
    assert (tmp_path / "new" / "dose.json").is_file()


def test_seeds_are_checked_by_the_parser(capsys):
    import pytest

    for bad, says in (("-1", "from 0 to 4294967295, got -1"), ("x", "whole number, got 'x'")):
        with pytest.raises(SystemExit) as stop:
            build_parser().parse_args(["scan", "--seed", bad])
        assert stop.value.code == 2 and says in capsys.readouterr().err
    assert build_parser().parse_args(["scan", "--seed", "4294967295"]).seed == 2**32 - 1


def test_console_script_help_runs():
    out = subprocess.run(
        [sys.executable, "-m", "rsv_drake.cli", "--help"], capture_output=True, text=True
    )
    assert out.returncode == 0 and "usage: rsv" in out.stdout
