"""Kill a real `rsv scan` process mid-sweep; what it recorded until then loads."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from rsv_drake.recording.sweep_log import read_sweep_log


@pytest.mark.slow
def test_killed_scan_keeps_its_recording(tmp_path):
    out = tmp_path / "scan"
    proc = subprocess.Popen(
        [sys.executable, "-m", "rsv_drake.cli", "scan", "--segmenter", "oracle", "--out", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    frames = out / "recording" / "frames.rec"
    deadline = time.monotonic() + 400
    try:
        # Wait until the sweep has recorded a few seconds of frames (~257 KB each with mask).
        while time.monotonic() < deadline:
            if frames.exists() and frames.stat().st_size > 80 * 260_000:
                break
            assert proc.poll() is None, "the scan ended before it recorded anything"
            time.sleep(0.5)
        else:
            pytest.fail("the scan recorded nothing within the time limit")
        before = frames.stat().st_size
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    log = read_sweep_log(out / "recording")
    # Everything flushed before the kill loads (at most the record being written is cut).
    assert len(log.images) >= 60
    assert log.ignored_bytes["frames"] < 300_000
    assert sum(im.nbytes for im in log.images) <= before
    assert np.all(np.diff(log.frame_times) > 0)
    assert log.pose_times.size > 100 and np.all(np.isfinite(log.X_WP))
    assert any(e["kind"] == "recording_start" for e in log.events)
