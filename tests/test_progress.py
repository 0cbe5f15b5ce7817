"""The progress line: redrawn in place on a terminal, one line per update (throttled) in logs."""

import io

from rsv_drake.progress import PROGRESS_EVERY_ENV, ProgressLine


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_a_terminal_redraws_one_line_and_ends_it():
    out = _Terminal()
    line = ProgressLine(stream=out)
    line.show("t = 10.0 s")
    line.show("t = 5.0 s")
    line.close()
    assert out.getvalue() == "\rt = 10.0 s\rt = 5.0 s \n"


def test_a_log_gets_whole_lines_throttled_and_the_last_update(monkeypatch):
    monkeypatch.delenv(PROGRESS_EVERY_ENV, raising=False)
    out = io.StringIO()
    line = ProgressLine(stream=out, every_s=3600.0)
    for k in range(5):
        line.show(f"step {k}")
    line.close()
    assert out.getvalue() == "step 0\nstep 4\n"


def test_the_environment_asks_for_every_update_in_a_log(monkeypatch):
    monkeypatch.setenv(PROGRESS_EVERY_ENV, "0")
    out = io.StringIO()
    line = ProgressLine(stream=out, every_s=3600.0)
    for k in range(3):
        line.show(f"step {k}")
    line.close()
    assert out.getvalue() == "step 0\nstep 1\nstep 2\n"


def test_disabled_prints_nothing():
    out = _Terminal()
    line = ProgressLine(stream=out, enabled=False)
    line.show("x")
    line.close()
    assert out.getvalue() == ""
