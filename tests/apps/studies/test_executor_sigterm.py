"""SIGTERM (a batch scheduler's time limit, ``kill``) stops a local pool and its workers.

Python dies at SIGTERM without running ``finally`` blocks, so before this a killed ``rsv ablation``
left its spawned workers running their scans to the end, unseen.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from rsv_drake.apps.studies.executors import Terminated, sigterm_interrupts

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")


def test_sigterm_raises_inside_the_block_and_the_handler_is_restored():
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(Terminated):
        with sigterm_interrupts():
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)  # the handler runs between bytecodes; never reached
    assert signal.getsignal(signal.SIGTERM) is before


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie that nobody has reaped yet is gone too
        return Path(f"/proc/{pid}/status").read_text().split("State:")[1].split()[0] != "Z"
    except (OSError, IndexError):
        return True


def _wait_for(predicate, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.1)
    return predicate()


def test_sigterm_terminates_the_pool_workers(tmp_path):
    (tmp_path / "slow_job.py").write_text(
        textwrap.dedent(
            """
            import os, time
            from pathlib import Path

            def job(j):
                Path(j["pid_file"]).write_text(str(os.getpid()))
                time.sleep(300)
                return {}, {}
            """
        )
    )
    jobs = [{"pid_file": str(tmp_path / f"{n}.pid")} for n in ("a", "b")]
    (tmp_path / "driver.py").write_text(
        textwrap.dedent(
            f"""
            import sys
            sys.path.insert(0, {str(tmp_path)!r})
            from slow_job import job
            from rsv_drake.apps.studies.executors import LocalPoolExecutor, Terminated

            if __name__ == "__main__":  # spawned workers import this file again
                try:
                    LocalPoolExecutor(2).run(job, {jobs!r}, lambda *a: None)
                except Terminated:
                    print("terminated", flush=True)
                    sys.exit(143)
            """
        )
    )
    driver = subprocess.Popen(
        [sys.executable, str(tmp_path / "driver.py")], stdout=subprocess.PIPE, text=True
    )
    pid_files = [Path(j["pid_file"]) for j in jobs]
    try:

        def started() -> bool:
            return driver.poll() is not None or all(p.exists() and p.read_text() for p in pid_files)

        assert _wait_for(started, 120) and driver.poll() is None, "the workers did not start"
        workers = [int(p.read_text()) for p in pid_files]
        assert all(_alive(pid) for pid in workers)
        driver.send_signal(signal.SIGTERM)
        out, _ = driver.communicate(timeout=60)
        assert driver.returncode == 143 and "terminated" in out
        assert _wait_for(lambda: not any(_alive(pid) for pid in workers), 20), (
            "pool workers outlived the SIGTERM"
        )
    finally:  # leave no sleeping process behind, whatever failed
        if driver.poll() is None:
            driver.kill()
        for p in pid_files:
            if p.exists() and p.read_text() and _alive(int(p.read_text())):
                os.kill(int(p.read_text()), signal.SIGKILL)
