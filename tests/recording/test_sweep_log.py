import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from rsv_drake.errors import FileFormatError, RsvError
from rsv_drake.recording.sweep_log import SweepLogWriter, read_sweep_log


def _pose(i):
    X = np.eye(4)
    X[:3, 3] = [0.5, 0.001 * i, 0.1]
    return X


def test_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    imgs = rng.integers(0, 255, (5, 40, 30), dtype=np.uint8)
    with SweepLogWriter(tmp_path / "scan") as w:
        for i in range(5):
            mask = (imgs[i] > 128).astype(np.uint8)
            assert w.add_frame(i / 30, lobe=i // 3, image=imgs[i], mask=mask)
            w.add_pose(i / 30 + 0.001, i // 3, _pose(i), np.arange(7) * 0.1, np.ones(6), True)
        assert not w.add_frame(4 / 30, 1, imgs[4])  # duplicate time ignored
        w.add_event(0.2, "first_end", lobe=0)
    log = read_sweep_log(tmp_path / "scan")
    assert np.array_equal(np.stack(log.images), imgs)
    assert np.array_equal(log.masks[2], (imgs[2] > 128).astype(np.uint8))
    assert np.allclose(log.frame_times, np.arange(5) / 30)
    assert log.frame_lobes.tolist() == [0, 0, 0, 1, 1]
    assert np.allclose(log.X_WP[3], _pose(3)) and log.q.shape == (5, 7)
    assert log.events == [{"t": 0.2, "kind": "first_end", "lobe": 0}]
    assert log.ignored_bytes == {"frames": 0, "poses": 0, "events": 0}


def test_never_overwrites_an_existing_recording(tmp_path):
    SweepLogWriter(tmp_path / "scan").close()
    with pytest.raises(RsvError, match="already holds a recording"):
        SweepLogWriter(tmp_path / "scan")


def test_truncated_tail_is_ignored_and_counted(tmp_path):
    with SweepLogWriter(tmp_path / "scan") as w:
        for i in range(3):
            w.add_frame(i, 0, np.full((8, 8), i, np.uint8))
    path = tmp_path / "scan" / "frames.rec"
    data = path.read_bytes()
    path.write_bytes(data[:-10])
    log = read_sweep_log(tmp_path / "scan")
    assert len(log.images) == 2 and log.ignored_bytes["frames"] > 0


def test_missing_recording_is_a_clear_error(tmp_path):
    with pytest.raises(FileFormatError, match="holds no recording"):
        read_sweep_log(tmp_path)


def test_crash_mid_sweep_loses_at_most_the_last_second(tmp_path):
    """Kill a writing process with SIGKILL; everything it wrote more than 1 s earlier loads."""
    out = tmp_path / "scan"
    script = textwrap.dedent(
        f"""
        import time, numpy as np, sys
        from rsv_drake.recording.sweep_log import SweepLogWriter
        w = SweepLogWriter({str(out)!r}, sync_period_s=0.5)
        t0 = time.monotonic()
        i = 0
        while True:
            w.add_frame(i / 30, 0, np.full((64, 64), i % 255, np.uint8))
            w.add_pose(i / 30, 0, np.eye(4), np.zeros(7), np.zeros(6), True)
            if i == 30:
                print("ready", flush=True)
            i += 1
            time.sleep(1 / 30)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "ready"
    time.sleep(1.5)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    log = read_sweep_log(out)
    # About 2.5 s of frames were produced; at least those older than 1 s must be there.
    assert len(log.images) >= 30 + 15
    assert np.all(np.diff(log.frame_times) > 0)
    assert np.array_equal(log.images[-1], np.full((64, 64), (len(log.images) - 1) % 255))


def test_sync_period_must_be_positive_and_inf_syncs_at_close_only(tmp_path, monkeypatch):
    with pytest.raises(RsvError, match="sync_period_s must be positive"):
        SweepLogWriter(tmp_path / "bad", sync_period_s=0.0)
    assert not (tmp_path / "bad").exists()
    synced = []
    real = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (synced.append(fd), real(fd)))
    with SweepLogWriter(tmp_path / "scan", sync_period_s=float("inf")) as w:
        for i in range(50):
            w.add_pose(i * 0.005, 0, _pose(i), np.zeros(7), np.zeros(6), True)
        time.sleep(0.01)
        w.add_pose(1.0, 0, _pose(0), np.zeros(7), np.zeros(6), True)
        assert synced == []  # flushed to the OS per record, never synced before closing
        assert read_sweep_log(tmp_path / "scan").pose_times.size == 51  # readable meanwhile
    assert len(synced) == 3  # one per stream, at close
