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
    from rsv_drake.studies.executors import Terminated

    assert _demo_raising(Terminated("SIGTERM"), monkeypatch) == 143
    assert capsys.readouterr().err.strip() == "rsv demo: terminated (SIGTERM)"


def test_console_script_help_runs():
    out = subprocess.run(
        [sys.executable, "-m", "rsv_drake.cli", "--help"], capture_output=True, text=True
    )
    assert out.returncode == 0 and "usage: rsv" in out.stdout
