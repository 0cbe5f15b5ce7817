"""The status loop's thread on SCHED_FIFO, its workers back on the default scheduler."""

import os
import threading

import pytest

from rsv_drake.errors import RsvError
from rsv_drake.hardware.priority import (
    check_priority,
    current_policy,
    set_realtime_priority,
)
from rsv_drake.worker import Worker


def _in_a_thread(fn):
    """fn() in a new thread (the test's own thread keeps its scheduler): its value or error."""
    out = {}

    def run():
        try:
            out["value"] = fn()
        except BaseException as exc:  # handed back to the test
            out["error"] = exc

    t = threading.Thread(target=run)
    t.start()
    t.join(timeout=30)
    if "error" in out:
        raise out["error"]
    return out["value"]


def _fifo_allowed() -> bool:
    def probe():
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        except (OSError, AttributeError):
            return False
        return True

    return _in_a_thread(probe)


def test_a_loop_on_sched_fifo_starts_its_workers_on_the_default_scheduler():
    if not _fifo_allowed():
        pytest.skip("this machine refuses SCHED_FIFO (not root, rtprio 0)")

    def loop_thread():
        assert set_realtime_priority(20, what="robot.realtime_priority")
        loop = current_policy()
        w = Worker("test (worker)")  # its thread inherits SCHED_FIFO 20, then leaves it
        try:
            w.submit(current_policy)
            worker = w.result(wait=True)[0]
        finally:
            w.close()
        return loop, worker

    loop, worker = _in_a_thread(loop_thread)
    assert loop == "SCHED_FIFO 20"
    assert worker == "SCHED_OTHER 0"


def test_priority_zero_leaves_the_thread_as_it_is_and_bad_ones_are_one_line():
    assert _in_a_thread(lambda: (set_realtime_priority(0), current_policy())) == (
        False,
        "SCHED_OTHER 0",
    )
    for bad in (-1, 100, 2.5, True):
        with pytest.raises(RsvError, match=r"robot.realtime_priority must be an integer in \[0"):
            check_priority(bad, "robot.realtime_priority")


def test_realtime_priority_is_a_hardware_flag_and_a_scenario_field(tmp_path, capsys):
    from rsv_drake.cli import main
    from rsv_drake.errors import DefinitionError
    from rsv_drake.scenario import as_hardware, load_scenario

    assert main(["scan", "--realtime-priority", "10", "--out", str(tmp_path / "x")]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].endswith("--realtime-priority go with --hardware")
    assert not (tmp_path / "x").exists()
    hw = as_hardware(load_scenario())
    hw.robot.realtime_priority = 120
    with pytest.raises(DefinitionError, match="robot.realtime_priority must be an integer"):
        hw.validate()
