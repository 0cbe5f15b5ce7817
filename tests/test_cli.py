import subprocess
import sys

from rsv_drake.cli import build_parser, main
from rsv_drake.errors import RsvError


def test_help_lists_subcommands():
    text = build_parser().format_help()
    assert "demo" in text


def test_rsv_error_is_one_line_and_exit_2(capsys, monkeypatch):
    def boom(args):
        raise RsvError("bad thing: do the other thing")

    parser = build_parser()
    args = parser.parse_args(["demo"])
    monkeypatch.setattr(args, "func", boom, raising=False)
    monkeypatch.setattr("rsv_drake.cli.build_parser", lambda: _Fixed(parser, args))
    assert main(["demo"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "rsv demo: error: bad thing: do the other thing"


def test_sigterm_is_one_line_and_exit_143(capsys, monkeypatch):
    from rsv_drake.studies.executors import Terminated

    def killed(args):
        raise Terminated("SIGTERM")

    parser = build_parser()
    args = parser.parse_args(["demo"])
    monkeypatch.setattr(args, "func", killed, raising=False)
    monkeypatch.setattr("rsv_drake.cli.build_parser", lambda: _Fixed(parser, args))
    assert main(["demo"]) == 143
    assert capsys.readouterr().err.strip() == "rsv demo: terminated (SIGTERM)"


class _Fixed:
    def __init__(self, parser, args):
        self._args = args

    def parse_args(self, argv):
        return self._args


def test_console_script_help_runs():
    out = subprocess.run(
        [sys.executable, "-m", "rsv_drake.cli", "--help"], capture_output=True, text=True
    )
    assert out.returncode == 0 and "usage: rsv" in out.stdout
